"""The tactile testbed in PyBullet: a WAM with a two-digit hand pinching an instrumented object.

The scene follows Chapter 3.3.0.1: a parallel-faced object 4.75 in wide with 3 x 3 in contact
faces, on a low-friction slider along the grip axis (it centres the object and shares the grip
force between the digits), a Nano17-class force/torque sensor under one face. The hand grips it
with two BioTac-sized fingertips; the arm perturbs the gripper in the contact plane.

Physics the solver is trusted with: rigid-body dynamics of the arm, the slider, soft normal contact
of the fingertips (contact stiffness ~ the BioTac's skin and fluid). Physics done here instead: the
skin's tangential spring and stick/slip (stages/tactile/sim/skin.py; the solver's friction direction
is biased; docs/sources.md, PyBullet), and the arm's joint servo: a joint-space impedance with the
gains of the WAM's position controller, so the gripper's Cartesian compliance is the arm's own, K_x
= (J K_q^-1 J^T)^-1, anisotropic and posture dependent. That compliance is why the actual
perturbation direction, as the force/torque sensor sees it, differs from the commanded one.

World frame: grip axis = y; the contact plane of the faces is x-z; the fingers point along +x.
Force/torque sensor frame (the frame of the wrench log): x = distal along the face (world +x),
y = world +z, z = out of the instrumented face toward its fingertip (world -y). A perturbation
angle theta moves the gripper along cos(theta) x_ft + sin(theta) y_ft.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass, field

import numpy as np

from stages.robot.wam import LIMITS as WAM_LIMITS
from stages.robot.wam import SERVO_KD, SERVO_KP, wam_urdf
from stages.tactile.sim.biotac import BioTacModel, BioTacParams, SensorInstance
from stages.tactile.sim.skin import SkinContact, SkinParams

INCH = 0.0254


@dataclass
class TestbedConfig:
    __test__ = False  # not a pytest test class
    contact_angle_deg: float = 30.0
    physics_hz: int = 500
    # the WAM's joint position servo (libbarrett default gains, N m/rad and N m s/rad)
    joint_kp: tuple[float, ...] = SERVO_KP
    joint_kd: tuple[float, ...] = SERVO_KD
    object_width: float = 4.75 * INCH
    face_size: float = 3.0 * INCH
    plate_thickness: float = 0.004
    object_mass: float = 0.3
    fingertip_radius: float = 0.0075
    finger_length: float = 0.09
    open_gap: float = 0.012
    skin_normal_stiffness: float = 3000.0   # N/m: 5 N squeezes the pad ~1.7 mm
    skin_normal_damping: float = 40.0
    skin: SkinParams = field(default_factory=SkinParams)
    grasp_s: float = 0.6
    baseline_s: float = 3.0
    hold_s: float = 0.2
    release_s: float = 0.3
    accel: float = 1.0                      # m/s^2 of the perturbation's velocity ramps
    wrench_hz: int = 500
    joint_hz: int = 100
    ft_noise_n: float = 1.0 / 320.0         # Nano17 resolution in Fx, Fy
    ft_noise_nm: float = 1.0 / 64000.0
    contact_scatter_mm: float = 0.4         # per-axis std of where a regrasp lands on the pad
    object_centre: tuple[float, float, float] = (0.65, 0.0, 0.2)


@dataclass
class TrialSpec:
    trial_id: int
    session: int
    replicate: int
    angle: float           # commanded perturbation angle (rad), in the sensor's x-y plane
    speed: float           # m/s
    distance: float        # m
    grip_force: float      # N per digit
    grip_level: str
    seed: int
    baseline_extra: float = 0.0  # s of stable grasp beyond the protocol's minimum


@dataclass
class TrialLog:
    """Everything a trial records, times in seconds from the trial's start."""

    biotac_t: np.ndarray
    electrodes: np.ndarray   # (2, n, 19) int16
    pdc: np.ndarray          # (2, n)
    pac: np.ndarray          # (2, n, 22)
    tdc: np.ndarray
    tac: np.ndarray
    wrench_t: np.ndarray
    wrench: np.ndarray       # (m, 6) N, N m in the F/T sensor frame
    joint_t: np.ndarray
    joint_q: np.ndarray      # (k, 9): 7 arm joints + 2 finger slides
    joint_qd: np.ndarray
    joint_tau: np.ndarray
    events: list[tuple[str, float]]
    duration: float
    diagnostics: dict[str, float]


def _hand_links(cfg: TestbedConfig) -> str:
    """URDF of the two-digit hand; the fingers slide along the palm's y (the grip axis)."""
    y0 = cfg.object_width / 2 + cfg.fingertip_radius + cfg.open_gap
    r = cfg.fingertip_radius
    tiny = ('<collision><geometry><sphere radius="0.002"/></geometry></collision>')

    def inertial(m: float, i: float) -> str:
        return (f'<inertial><mass value="{m}"/><inertia ixx="{i}" iyy="{i}" izz="{i}" '
                f'ixy="0" ixz="0" iyz="0"/></inertial>')

    links = [f'<link name="tool_root">{inertial(0.6, 1e-3)}{tiny}</link>']
    for name, sign in (("left", -1.0), ("right", 1.0)):
        links.append(
            f'<link name="finger_{name}">{inertial(0.05, 2e-6)}'
            f'<visual><geometry><sphere radius="{r}"/></geometry></visual>'
            f'<collision><geometry><sphere radius="{r}"/></geometry></collision></link>')
        links.append(
            f'<joint name="finger_{name}_slide" type="prismatic"><parent link="tool_root"/>'
            f'<child link="finger_{name}"/><origin xyz="0 {sign * y0:.6f} '
            f'{cfg.finger_length}"/><axis xyz="0 {-sign:.0f} 0"/>'
            f'<limit lower="-0.01" upper="0.04" effort="40" velocity="0.5"/>'
            f'<dynamics damping="0.5" friction="0"/></joint>')
    return "\n".join(links)


def _object_urdf(cfg: TestbedConfig) -> str:
    w, f, t = cfg.object_width, cfg.face_size, cfg.plate_thickness
    body_w = w - t
    return f"""<?xml version="1.0"?>
<robot name="instrumented_object">
<link name="obj_base"><inertial><mass value="0"/><inertia ixx="0" iyy="0" izz="0" ixy="0"
 ixz="0" iyz="0"/></inertial></link>
<link name="obj_body"><inertial><mass value="{cfg.object_mass}"/><inertia ixx="4e-4" iyy="4e-4"
 izz="4e-4" ixy="0" ixz="0" iyz="0"/></inertial>
<collision><origin xyz="0 {t / 2:.6f} 0"/><geometry><box size="{f} {body_w:.6f} {f}"/></geometry>
</collision><visual><origin xyz="0 {t / 2:.6f} 0"/><geometry><box size="{f} {body_w:.6f} {f}"/>
</geometry></visual></link>
<joint name="slider" type="prismatic"><parent link="obj_base"/><child link="obj_body"/>
<axis xyz="0 1 0"/><limit lower="-0.02" upper="0.02" effort="0" velocity="1"/>
<dynamics damping="0.2" friction="0"/></joint>
<link name="obj_plate"><inertial><mass value="0.02"/><inertia ixx="1e-5" iyy="1e-5" izz="1e-5"
 ixy="0" ixz="0" iyz="0"/></inertial>
<collision><geometry><box size="{f} {t} {f}"/></geometry></collision>
<visual><geometry><box size="{f} {t} {f}"/></geometry></visual></link>
<joint name="ft_sensor" type="fixed"><parent link="obj_body"/><child link="obj_plate"/>
<origin xyz="0 {-w / 2 + t / 2:.6f} 0"/></joint>
</robot>
"""


class Testbed:
    """One PyBullet client with the scene built once; each trial restores the saved rest state,
    so a trial's result never depends on which trials this process simulated before."""

    __test__ = False  # not a pytest test class

    def __init__(self, cfg: TestbedConfig):
        import pybullet as p

        self.p = p
        self.cfg = cfg
        self.cid = p.connect(p.DIRECT)
        self.dt = 1.0 / cfg.physics_hz
        p.resetSimulation(physicsClientId=self.cid)
        p.setGravity(0, 0, -9.81, physicsClientId=self.cid)
        p.setPhysicsEngineParameter(fixedTimeStep=self.dt, numSubSteps=1,
                                    deterministicOverlappingPairs=1, physicsClientId=self.cid)
        folder = tempfile.mkdtemp(prefix="mfm-testbed-")
        arm_path, obj_path = os.path.join(folder, "wam_hand.urdf"), os.path.join(folder, "obj.urdf")
        with open(arm_path, "w") as f:
            f.write(wam_urdf(_hand_links(cfg)))
        with open(obj_path, "w") as f:
            f.write(_object_urdf(cfg))
        flags = p.URDF_USE_INERTIA_FROM_FILE
        self.arm = p.loadURDF(arm_path, useFixedBase=True, flags=flags, physicsClientId=self.cid)
        self.obj = p.loadURDF(obj_path, basePosition=cfg.object_centre, useFixedBase=True,
                              flags=flags, physicsClientId=self.cid)
        for path in (arm_path, obj_path):
            os.remove(path)
        os.rmdir(folder)
        self.arm_joints = list(range(7))
        self.fingers = [8, 9]  # flange is joint 7
        self.ft_joint, self.plate, self.body = 1, 1, 0
        pc = {"physicsClientId": self.cid}
        # collisions: only fingertips against the object
        for link in range(-1, p.getNumJoints(self.arm, **pc)):
            p.setCollisionFilterGroupMask(self.arm, link, 0, 0, **pc)
        for tip in self.fingers:
            p.setCollisionFilterGroupMask(self.arm, tip, 1, 2, **pc)
            p.changeDynamics(self.arm, tip, contactStiffness=cfg.skin_normal_stiffness,
                             contactDamping=cfg.skin_normal_damping, lateralFriction=0.0,
                             spinningFriction=0.0, rollingFriction=0.0, **pc)
        p.setCollisionFilterGroupMask(self.obj, -1, 0, 0, **pc)
        for link in (self.body, self.plate):
            p.setCollisionFilterGroupMask(self.obj, link, 2, 1, **pc)
            p.changeDynamics(self.obj, link, lateralFriction=0.0, spinningFriction=0.0,
                             rollingFriction=0.0, **pc)
        p.enableJointForceTorqueSensor(self.obj, self.ft_joint, True, **pc)
        # the servo is ours: switch off the default velocity motors
        all_joints = self.arm_joints + self.fingers
        p.setJointMotorControlArray(self.arm, all_joints, p.VELOCITY_CONTROL,
                                    forces=[0.0] * len(all_joints), **pc)
        p.setJointMotorControl2(self.obj, 0, p.VELOCITY_CONTROL, force=0.0, **pc)
        self.q_grasp = self._grasp_pose()
        for j, q in zip(self.arm_joints, self.q_grasp, strict=True):
            p.resetJointState(self.arm, j, q, 0.0, **pc)
        for j in self.fingers:
            p.resetJointState(self.arm, j, 0.0, 0.0, **pc)
        zeros = [0.0] * 9
        jl, ja = p.calculateJacobian(self.arm, 7, [0, 0, 0], list(self.q_grasp) + [0.0, 0.0],
                                     zeros, zeros, **pc)
        self.jacobian = np.vstack([np.array(jl)[:, :7], np.array(ja)[:, :7]])
        self.jpinv = np.linalg.pinv(self.jacobian)
        jv = self.jacobian[:3]
        self.cartesian_stiffness = np.linalg.inv(jv @ np.diag(1.0 / np.array(cfg.joint_kp)) @ jv.T)
        self.state = p.saveState(**pc)

    def _grasp_pose(self) -> np.ndarray:
        """Joint angles placing the fingertips, open, on either side of the object's faces."""
        p, cfg = self.p, self.cfg
        c = np.array(cfg.object_centre)
        palm = c - np.array([cfg.finger_length, 0.0, 0.0])
        # palm axes in the world: x_p = -z, y_p = +y (grip axis), z_p = +x (toward the object)
        rot = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
        quat = _quat_from_matrix(rot)
        rest = [0.0, 0.55, 0.0, 2.1, 0.0, -1.1, 0.0]
        pc = {"physicsClientId": self.cid}
        lower = [lo for lo, _ in WAM_LIMITS] + [-0.01, -0.01]
        upper = [hi for _, hi in WAM_LIMITS] + [0.04, 0.04]
        for j, q in zip(self.arm_joints, rest, strict=True):
            p.resetJointState(self.arm, j, q, **pc)
        q = None
        for _ in range(20):
            sol = p.calculateInverseKinematics(
                self.arm, 7, palm.tolist(), quat, lowerLimits=lower, upperLimits=upper,
                jointRanges=[u - lo for u, lo in zip(upper, lower, strict=True)],
                restPoses=rest + [0.0, 0.0], maxNumIterations=200, residualThreshold=1e-10, **pc)
            q = np.array(sol[:7])
            for j, qq in zip(self.arm_joints, q, strict=True):
                p.resetJointState(self.arm, j, qq, **pc)
        pos = np.array(p.getLinkState(self.arm, 7, computeForwardKinematics=True, **pc)[4])
        if np.linalg.norm(pos - palm) > 1e-4:
            raise RuntimeError(f"testbed: no grasp pose reaches {palm} (got {pos})")
        return q

    # -- one trial ----------------------------------------------------------------------------
    # kept whole: one trial's physics loop (grasp, baseline, perturbation, release) at 500
    # Hz with the skin, the servo and the logging sharing per-step state
    def run_trial(self, spec: TrialSpec, sensors: tuple[SensorInstance, SensorInstance],  # noqa: PLR0915
                  ft_bias: np.ndarray, sensor_params: BioTacParams | None = None) -> TrialLog:
        """Grasp, hold a stable baseline, perturb along the commanded angle, release.

        The loop runs at the physics rate in plain Python floats (numpy on 7-vectors costs more
        than the arithmetic); the BioTac frames are computed in one batch at the end from the
        contact states sampled every 10 ms.
        """
        p, cfg, pc = self.p, self.cfg, {"physicsClientId": self.cid}
        rng = np.random.default_rng(spec.seed)
        p.restoreState(self.state, **pc)
        dt = self.dt
        phi = math.radians(cfg.contact_angle_deg)
        models = []
        for s in sensors:
            inst = SensorInstance(s.baseline, s.gain, s.pdc0, s.pac0, s.tdc0, s.tac0,
                                  s.contact_offset_mm
                                  + rng.normal(0.0, cfg.contact_scatter_mm, 2), s.rest_offset,
                                  s.rest_after)
            models.append(BioTacModel(inst, phi, np.random.default_rng(rng.integers(2**63)),
                                      sensor_params))
        skins = [SkinContact(cfg.skin), SkinContact(cfg.skin)]
        events = timeline(cfg, spec)
        ev = dict(events)
        t_pert0, t_pert1 = ev["perturbation_start"], ev["perturbation_end"]
        t_release = ev["release"]
        t_end = trial_duration(cfg, spec)
        ramp = spec.speed / cfg.accel
        ux, uz = math.cos(spec.angle), math.sin(spec.angle)  # world x, z
        # joint motion per metre along u (the arm's IK linearised at the grasp pose)
        dq_du = (self.jpinv @ np.array([ux, 0.0, uz, 0.0, 0.0, 0.0])).tolist()
        kp, kd, q0 = list(cfg.joint_kp), list(cfg.joint_kd), self.q_grasp.tolist()
        n_steps = int(round(t_end / dt))
        bt_every = int(round(0.01 / dt))
        w_every = max(1, int(round(1.0 / (cfg.wrench_hz * dt))))
        j_every = max(1, int(round(1.0 / (cfg.joint_hz * dt))))
        ft_noise = np.concatenate([rng.normal(0.0, cfg.ft_noise_n, (n_steps // w_every + 1, 3)),
                                   rng.normal(0.0, cfg.ft_noise_nm, (n_steps // w_every + 1, 3))],
                                  axis=1) + ft_bias
        bt_t: list[float] = []
        bt_in = ([], [])  # per sensor: (normal, lateral shift, distal shift, slip speed)
        w_t: list[float] = []
        wrench: list[list[float]] = []
        j_t, jq, jqd, jtau = [], [], [], []
        all_j = self.arm_joints + self.fingers
        arm, obj, tips = self.arm, self.obj, self.fingers
        links = (self.plate, self.body)
        zeros9 = [0.0] * 9
        slip_steps = 0
        # the calls of the step bound once, the client id passed by position where the call
        # takes it so (keyword parsing is ~0.5 us a call at 10 calls a step), both fingertips'
        # states and contacts read by one call each: the same values in the same order
        cid = self.cid
        get_joint_states, get_joint_state = p.getJointStates, p.getJointState
        inverse_dynamics, set_motors = p.calculateInverseDynamics, p.setJointMotorControlArray
        get_contacts, get_links = p.getContactPoints, p.getLinkStates
        push, step = p.applyExternalForce, p.stepSimulation
        torque, world = p.TORQUE_CONTROL, p.WORLD_FRAME
        joint_gains = list(zip(kp, q0, dq_du, kd, strict=True))
        ft_joint, grip_ramp = self.ft_joint, 0.6 * cfg.grasp_s
        tip_of = {tip: i for i, tip in enumerate(tips)}
        for k in range(n_steps):
            t = k * dt
            s_d, v_d = (0.0, 0.0) if t <= t_pert0 else _trapezoid(
                t - t_pert0, spec.distance, spec.speed, ramp)
            states = get_joint_states(arm, all_j, cid)
            q = [st[0] for st in states]
            qd = [st[1] for st in states]
            grav = inverse_dynamics(arm, q, qd, zeros9, physicsClientId=cid)
            # the arm's 7 joints: q, qd and grav go on with the two fingers'
            tau = [kp_i * (q0_i + dq_i * s_d - q_i) + kd_i * (dq_i * v_d - qd_i) + g_i
                   for (kp_i, q0_i, dq_i, kd_i), q_i, qd_i, g_i
                   in zip(joint_gains, q, qd, grav, strict=False)]
            # grip: ramp the squeeze up, hold it, open on release
            grip = spec.grip_force * min(1.0, t / grip_ramp) if t < t_release else -3.0
            set_motors(arm, all_j, torque, forces=tau + [grip + grav[7], grip + grav[8]],
                       physicsClientId=cid)
            # skin: tangential forces from our stick/slip model, equal and opposite; each
            # fingertip's contacts in the order the solver lists them (one call for both)
            per_tip: tuple[list, list] = ([], [])
            for c in get_contacts(arm, obj, physicsClientId=cid):
                per_tip[tip_of[c[3]]].append(c)
            tip_states = get_links(arm, tips, physicsClientId=cid)
            normal = [0.0, 0.0]
            for i in (0, 1):
                contacts = per_tip[i]
                n_f = 0.0
                for c in contacts:
                    n_f += c[9]
                normal[i] = n_f
                pos = tip_states[i][0]
                fx, fz = skins[i].step((pos[0], pos[2]), n_f, dt)
                if n_f > 0.0 and contacts:
                    slip_steps += skins[i].slipping
                    push(arm, tips[i], (fx, 0.0, fz), pos, world, cid)
                    push(obj, links[i], (-fx, 0.0, -fz), contacts[0][6], world, cid)
            step(cid)
            k1 = k + 1
            if k1 % w_every == 0:
                r = get_joint_state(obj, ft_joint, cid)[2]
                # the reading is the body's force on the plate: the load the fingertip applies
                # to the face is minus that. Sensor frame: x = world x, y = world z, z = -y.
                w_t.append(k1 * dt)
                wrench.append([-r[0], -r[2], r[1], -r[3], -r[5], r[4]])
            if k1 % j_every == 0:
                j_t.append(k1 * dt)
                jq.append(q)
                jqd.append(qd)
                jtau.append(tau + [grip, grip])
            if k1 % bt_every == 0:
                bt_t.append(k1 * dt)
                for i in (0, 1):
                    sx, sz = skins[i].shift
                    # the core's shift against the stuck skin (core - anchor) in each sensor's
                    # frame: sensor 1's lateral axis is world +z, sensor 2's world -z (they face
                    # each other); distal is world +x for both
                    bt_in[i].append((normal[i], sz if i == 0 else -sz, sx, skins[i].slip_speed))
        wrench_arr = np.array(wrench) + ft_noise[: len(wrench)]
        max_force = float(np.abs(wrench_arr[:, :3]).max())
        if not np.isfinite(wrench_arr).all() or max_force > 200.0:
            raise RuntimeError(f"trial {spec.trial_id}: simulation diverged (max force "
                               f"{max_force:.1f} N)")
        frames = []
        for i in (0, 1):
            x = np.array(bt_in[i])
            frames.append(models[i].frames(x[:, 0], x[:, 1:3], x[:, 3], x[:, 0] > 0.0))
        diag = _diagnostics(np.array(w_t), wrench_arr, t_pert0, t_pert1, spec)
        diag["slip_fraction"] = slip_steps / max(1, 2 * n_steps)
        diag["max_force"] = max_force
        return TrialLog(
            biotac_t=np.array(bt_t),
            electrodes=np.stack([f["electrodes"] for f in frames]),
            pdc=np.stack([f["pdc"] for f in frames]),
            pac=np.stack([f["pac"] for f in frames]),
            tdc=np.stack([f["tdc"] for f in frames]),
            tac=np.stack([f["tac"] for f in frames]),
            wrench_t=np.array(w_t), wrench=wrench_arr,
            joint_t=np.array(j_t), joint_q=np.array(jq), joint_qd=np.array(jqd),
            joint_tau=np.array(jtau), events=events, duration=t_end, diagnostics=diag)


def timeline(cfg: TestbedConfig, spec: TrialSpec) -> list[tuple[str, float]]:
    """The phase boundaries of a trial (seconds from its start), known before it runs."""
    t_base0 = cfg.grasp_s
    t_pert0 = t_base0 + cfg.baseline_s + spec.baseline_extra
    t_pert1 = t_pert0 + spec.distance / spec.speed + spec.speed / cfg.accel
    t_release = t_pert1 + cfg.hold_s
    return [("grasp", 0.0), ("baseline_start", t_base0), ("baseline_end", t_pert0),
            ("perturbation_start", t_pert0), ("perturbation_end", t_pert1),
            ("release", t_release)]


def trial_duration(cfg: TestbedConfig, spec: TrialSpec) -> float:
    return timeline(cfg, spec)[-1][1] + cfg.release_s


def _trapezoid(t: float, distance: float, speed: float, ramp: float) -> tuple[float, float]:
    """Position and speed along a trapezoidal profile of ``distance`` at ``speed``."""
    acc = speed / ramp if ramp > 0 else float("inf")
    total = distance / speed + ramp
    if t >= total:
        return distance, 0.0
    if t < ramp:
        return 0.5 * acc * t * t, acc * t
    if t > total - ramp:
        tr = total - t
        return distance - 0.5 * acc * tr * tr, acc * tr
    return 0.5 * acc * ramp * ramp + speed * (t - ramp), speed


def _diagnostics(t: np.ndarray, w: np.ndarray, t0: float, t1: float, spec: TrialSpec):
    base = w[(t > t0 - 1.0) & (t <= t0)].mean(axis=0)
    end = w[(t > t1 - 0.1) & (t <= t1)].mean(axis=0)
    d = end - base
    actual = math.atan2(d[1], d[0])
    err = (actual - spec.angle + math.pi) % (2 * math.pi) - math.pi
    return {
        "actual_angle": actual,
        "angle_error": err,
        "shear_change": float(math.hypot(d[0], d[1])),
        "grip_force_measured": float(base[2]),
    }


def _quat_from_matrix(m: np.ndarray) -> list[float]:
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        return [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s,
                0.25 * s]
    i = int(np.argmax([m[0, 0], m[1, 1], m[2, 2]]))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = math.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k]) * 2
    q = [0.0, 0.0, 0.0, 0.0]
    q[i] = 0.25 * s
    q[j] = (m[j, i] + m[i, j]) / s
    q[k] = (m[k, i] + m[i, k]) / s
    q[3] = (m[k, j] - m[j, k]) / s
    return q
