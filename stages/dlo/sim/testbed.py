"""The DLO testbed in PyBullet: a WAM with a wrist force/torque sensor holding a rope or a
fishing line tethered to a cantilevered post or a boat cleat (Chapter 4.5).

The robot side is what the FT and FVT controllers expect from a real robot: every control step
(500 Hz) it reports the calibrated wrist force, and it takes an end-effector linear velocity. The
motion controller behind it is the traditional one: the velocity is resolved into joint
velocities by a damped-least-squares inverse of the 6 x 7 geometric Jacobian with the hand's
orientation held (stages.dlo.controllers.dls_joint_velocity), integrated into a desired joint
trajectory, and tracked by a joint-space impedance with the WAM's servo gains plus gravity
compensation (TORQUE_CONTROL), so the hand has the arm's own, posture-dependent compliance.

Physics choices (docs/sources.md, PyBullet):
- The DLO is a chain of capsule bodies joined by point-to-point constraints, no self-collision,
  colliding only with the environment (collision groups set explicitly). Physics runs at
  ``physics_hz`` (default 2 kHz: 4 sub-steps per control step, stepped by hand, never
  ``numSubSteps``, which breaks force readings).
- The fishing line at its true mass (0.08 g/m) tunnels through the post, so its segments carry an
  inflated mass and collision radius; its elasticity is an explicit series spring k = EA/L between
  the last segment and the hand. The braided rope keeps its true mass and radius and is
  effectively inextensible (EA about 1.2e5 N): its compliance is the arm's.
- The wrist sensor is a fixed joint between the sensor body and the hand; PyBullet's reading (the
  sensor body's wrench on the hand) becomes the sensor's report (the hand's load on the sensor)
  plus a per-run bias and white noise. The controller sees it "calibrated" as on the real robot
  (a least-squares calibration over many poses): the bias estimate is the true bias plus a
  residual, and the hand's weight is removed with its known mass.

World frame: robot base at the origin, x forward, z up. Task frame of the post (Figure 4.7b):
origin at the grasp point, y along the post axis toward the robot, z up, x = y cross z (the
robot's left, world +y). The cone reference of eqs. 4.12-4.16 and the circle of eq. 4.17 are
written in this frame.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass, field

import numpy as np

from stages.dlo.controllers import dls_joint_velocity
from stages.robot.wam import LIMITS as WAM_LIMITS
from stages.robot.wam import SERVO_KD, SERVO_KP, kinematics, wam_urdf

G = 9.81


@dataclass
class DLO:
    """A deformable linear object: its real properties and how the simulator represents it."""

    name: str
    diameter: float            # m, real
    mass_per_m: float          # kg/m, real
    youngs_modulus: float      # Pa, real
    friction: float            # Coulomb coefficient against the post/cleat
    segments: int
    sim_radius: float          # m, collision radius of the capsules
    sim_segment_mass: float    # kg; 0 = the real mass of a segment
    series_spring: bool        # model the axial elasticity as a spring k = EA/L at the hand
    spring_damping_ratio: float = 0.7

    @property
    def axial_stiffness(self) -> float:
        """EA in N."""
        return self.youngs_modulus * math.pi * self.diameter ** 2 / 4.0

    def segment_mass(self, length: float) -> float:
        seg = length / self.segments
        return self.sim_segment_mass if self.sim_segment_mass > 0 else self.mass_per_m * seg

    @classmethod
    def from_params(cls, name: str, table: dict) -> DLO:
        fields = dict(table)
        fields["segments"] = int(fields["segments"])
        return cls(name=name, **fields)


@dataclass
class Scene:
    """Where things are (world frame, metres)."""

    kind: str = "post"                        # "post" or "cleat"
    post_size: float = 0.038                  # square section
    post_length: float = 0.102                # cantilevered length
    post_base: tuple[float, float, float] = (0.832, 0.0, 0.35)   # centre of the post's root
    anchor_from_base: float = 0.012           # the tether point, on the post's underside
    # the hand's orientation, held by the motion controller: pointing forward (tool z = world
    # x), pitched down by this angle about the world y axis (0 = level)
    hand_pitch_deg: float = 0.0
    # boat cleat (4.5.2), a horn cleat on a vertical board facing the robot: a round bar (its
    # two ends are the horns) held off the board by a stem at its middle. The rope's turns go
    # round the stem, behind the horns (between them and the board); the eight's crossings lie
    # over the bar's face (docs/dlo.md)
    board_x: float = 0.80                     # the board's front face (world x)
    cleat_centre: tuple[float, float] = (0.0, 0.22)   # (y, z) of the cleat's middle
    cleat_length: float = 0.44                # the bar, tip to tip (vertical)
    cleat_bar_radius: float = 0.02
    cleat_gap: float = 0.08                   # from the board to the bar's back
    cleat_stem_height: float = 0.12           # the stem's extent along the bar
    cleat_stem_width: float = 0.04

    @property
    def cleat_bar_x(self) -> float:
        """World x of the bar's axis."""
        return self.board_x - self.cleat_gap - self.cleat_bar_radius

    @property
    def hand_rot(self) -> np.ndarray:
        """World <- hand rotation that the motion controller holds."""
        if self.hand_pitch_deg == 0.0:
            return HAND_ROT
        a = math.radians(self.hand_pitch_deg)
        pitch = np.array([[math.cos(a), 0.0, math.sin(a)], [0.0, 1.0, 0.0],
                          [-math.sin(a), 0.0, math.cos(a)]])
        return pitch @ HAND_ROT


@dataclass
class RobotConfig:
    physics_hz: int = 2000
    control_hz: int = 500
    joint_kp: tuple[float, ...] = SERVO_KP
    joint_kd: tuple[float, ...] = SERVO_KD
    sensor_length: float = 0.03               # wrist F/T sensor body
    sensor_mass: float = 0.15
    hand_length: float = 0.15                 # sensor face to the grasp point
    hand_mass: float = 1.2                    # BarrettHand with palm
    ft_noise_n: float = 1.0 / 320.0           # white noise per force axis (N, std)
    ft_noise_nm: float = 1.0 / 64000.0
    ft_bias_n: float = 0.05                   # per-run bias (std) before calibration
    ft_residual_n: float = 0.01               # what the calibration leaves of it (std)
    dls_damping: float = 0.01
    k_orientation: float = 2.0
    k_joint_limits: float = 0.0               # null-space joint-limit avoidance gain (1/s)
    v_max: float = 0.2
    force_filter_hz: float = 0.0              # the controllers' force low-pass cutoff (0: none)

    @property
    def force_tau(self) -> float:
        """Time constant of the controllers' first-order force low-pass (s; 0: none)."""
        return 1.0 / (2.0 * math.pi * self.force_filter_hz) if self.force_filter_hz > 0 else 0.0

    @property
    def tool(self) -> tuple[float, float, float]:
        return (0.0, 0.0, self.sensor_length + self.hand_length)


# world <- task rotation of the post task (columns: task axes in the world)
POST_TASK = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
# the hand points forward (tool z = world x), palm axes as in the tactile testbed
HAND_ROT = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])


def _tool_links(cfg: RobotConfig) -> str:
    def inertial(m: float, com_z: float, i: float) -> str:
        return (f'<inertial><origin xyz="0 0 {com_z}"/><mass value="{m}"/><inertia ixx="{i}" '
                f'iyy="{i}" izz="{i}" ixy="0" ixz="0" iyz="0"/></inertial>')

    tiny = '<collision><geometry><sphere radius="0.002"/></geometry></collision>'
    return "\n".join([
        f'<link name="tool_root">{inertial(cfg.sensor_mass, 0.0, 2e-4)}{tiny}</link>',
        f'<link name="hand">{inertial(cfg.hand_mass, 0.0, 4e-3)}{tiny}</link>',
        f'<joint name="ft_sensor" type="fixed"><parent link="tool_root"/><child link="hand"/>'
        f'<origin xyz="0 0 {cfg.sensor_length}"/></joint>',
    ])


def rotvec_error(r_des: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Rotation vector of R_des R^T (the orientation error that converges; docs/sources.md,
    PyBullet)."""
    e = r_des @ r.T
    c = max(-1.0, min(1.0, (e[0, 0] + e[1, 1] + e[2, 2] - 1.0) / 2.0))
    w = np.array([e[2, 1] - e[1, 2], e[0, 2] - e[2, 0], e[1, 0] - e[0, 1]])
    s = math.sqrt(max(0.0, 1.0 - c * c))
    ang = math.acos(c)
    return w * (0.5 if s < 1e-9 else ang / (2.0 * s))


@dataclass
class Step:
    """What the robot reports after a control step."""

    t: float
    wrench_raw: list[float]          # sensor frame, as the sensor reports it (N, N m)
    force: np.ndarray                # calibrated DLO pull on the hand, task frame (N)
    q: list[float]
    qd: list[float]
    tau: list[float]
    grasp: np.ndarray                # grasp point, task frame (m), from the joint encoders
    inv_cond: float                  # sigma_min / sigma_max of the 3 x 7 linear Jacobian


@dataclass
class DLOTestbed:
    """One scene with one DLO; ``step(v_task)`` advances one control period."""

    __test__ = False
    dlo: DLO
    length: float                    # tether to grasp point, m
    start_grasp: np.ndarray          # grasp point at t = 0, world
    anchor: np.ndarray               # tether point, world
    cfg: RobotConfig = field(default_factory=RobotConfig)
    scene: Scene = field(default_factory=Scene)
    task_rot: np.ndarray = field(default_factory=lambda: POST_TASK.copy())
    seed: int = 0
    path: np.ndarray | None = None   # initial DLO centreline (k, 3) from the anchor on
    grasp_node: int | None = None    # node of the path held by the hand (default: the end)
    stow_tail: bool = False          # the rope beyond the hand is coiled in it (no collisions)

    def __post_init__(self) -> None:
        import pybullet as p

        self.p = p
        cfg = self.cfg
        self.cid = p.connect(p.DIRECT)
        pc = {"physicsClientId": self.cid}
        self.pc = pc
        self.substeps = cfg.physics_hz // cfg.control_hz
        if self.substeps * cfg.control_hz != cfg.physics_hz:
            raise ValueError(f"physics_hz {cfg.physics_hz} must be a multiple of control_hz "
                             f"{cfg.control_hz}")
        self.dt = 1.0 / cfg.control_hz
        self.hand_rot = self.scene.hand_rot     # the orientation the motion controller holds
        p.resetSimulation(**pc)
        p.setGravity(0, 0, -G, **pc)
        p.setPhysicsEngineParameter(fixedTimeStep=1.0 / cfg.physics_hz, numSubSteps=1,
                                    deterministicOverlappingPairs=1, **pc)
        self.rng = np.random.default_rng(self.seed)
        self._build_arm()
        self._build_environment()
        self._build_dlo()
        bias_f = self.rng.normal(0.0, cfg.ft_bias_n, 3)
        bias_m = self.rng.normal(0.0, cfg.ft_bias_n / 20.0, 3)
        self.bias = np.concatenate([bias_f, bias_m])
        self.bias_estimate = self.bias[:3] + self.rng.normal(0.0, cfg.ft_residual_n, 3)
        self.t = 0.0
        self.attached = True
        self.hold = None                 # the loosened hand's hold on the rope (phase 2)

    # -- construction -------------------------------------------------------------------------
    def _build_arm(self) -> None:
        p, pc, cfg = self.p, self.pc, self.cfg
        folder = tempfile.mkdtemp(prefix="mfm-dlo-")
        path = os.path.join(folder, "wam.urdf")
        with open(path, "w") as f:
            f.write(wam_urdf(_tool_links(cfg)))
        self.arm = p.loadURDF(path, useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE, **pc)
        os.remove(path)
        os.rmdir(folder)
        self.joints = list(range(7))
        self.limits = np.array(WAM_LIMITS, dtype=float)
        self.hand_link = 8            # 7 = flange/tool_root, 8 = hand (after ft_sensor)
        self.ft_joint = 8
        for link in range(-1, p.getNumJoints(self.arm, **pc)):
            p.setCollisionFilterGroupMask(self.arm, link, 0, 0, **pc)
        p.enableJointForceTorqueSensor(self.arm, self.ft_joint, True, **pc)
        p.setJointMotorControlArray(self.arm, self.joints, p.VELOCITY_CONTROL,
                                    forces=[0.0] * 7, **pc)
        q = self._ik(self.start_grasp)
        for j, qq in zip(self.joints, q, strict=True):
            p.resetJointState(self.arm, j, qq, 0.0, **pc)
        self.q_des = np.array(q)
        self.qd_des = np.zeros(7)

    def _ik(self, grasp_world: np.ndarray) -> list[float]:
        """Joint angles with the grasp point at ``grasp_world`` and the hand in the scene's
        orientation (Newton iterations on our own kinematics from several seeds; of the
        postures that reach, the one farthest from its joint limits)."""
        lo = np.array([a for a, _ in WAM_LIMITS]) + 0.05
        hi = np.array([b for _, b in WAM_LIMITS]) - 0.05
        best = None
        hand = self.hand_rot
        for seed in ([0.0, 0.6, 0.0, 1.8, 0.0, -0.8, 0.0], [0.0, 0.2, 0.0, 2.4, 0.0, -1.0, 0.0],
                     [0.0, -0.3, 0.0, 2.6, 0.0, -0.6, 0.0], [0.0, 0.6, 1.0, 1.8, -1.0, -0.8, 0.0],
                     [0.0, 0.6, -1.0, 1.8, 1.0, -0.8, 0.0], [0.0, 1.0, 0.0, 1.2, 0.0, 0.5, 0.0]):
            q = np.array(seed)
            q[0] = math.atan2(grasp_world[1], grasp_world[0])
            for _ in range(600):
                pos, rot, jac = kinematics(q, self.cfg.tool)
                err = np.concatenate([grasp_world - pos, rotvec_error(hand, rot)])
                if np.linalg.norm(err) < 1e-11:
                    break
                dq = jac.T @ np.linalg.solve(jac @ jac.T + 1e-4 * np.eye(6), err)
                dq *= min(1.0, 0.2 / max(1e-12, float(np.abs(dq).max())))
                q = np.clip(q + dq, lo, hi)
            pos, rot, _ = kinematics(q, self.cfg.tool)
            e = np.linalg.norm(pos - grasp_world) + np.linalg.norm(rotvec_error(hand, rot))
            # of the postures that reach, the one farthest from its joint limits
            margin = float(np.min(np.minimum(q - lo, hi - q) / (hi - lo)))
            key = (e > 1e-9, -margin if e <= 1e-9 else e)
            if best is None or key < best[0]:
                best = (key, q)
        q = best[1]
        pos, rot, _ = kinematics(q, self.cfg.tool)
        if np.linalg.norm(pos - grasp_world) > 1e-5:
            raise RuntimeError(f"DLO testbed: the arm cannot reach {grasp_world.round(3)} "
                               f"with the hand pitched {self.scene.hand_pitch_deg:g} deg "
                               f"(got {pos.round(3)})")
        return q.tolist()

    def _static_box(self, half, pos, quat=(0, 0, 0, 1)) -> int:
        p, pc = self.p, self.pc
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(half), **pc)
        body = p.createMultiBody(0.0, col, -1, list(pos), list(quat), **pc)
        return body

    def _build_environment(self) -> None:
        p, pc, s = self.p, self.pc, self.scene
        self.env: list[int] = []
        if s.kind == "post":
            h = s.post_size / 2
            base = np.array(s.post_base)
            centre = base - np.array([s.post_length / 2, 0.0, 0.0])
            self.env.append(self._static_box((s.post_length / 2, h, h), centre))
            # the fixed structure the post is cantilevered from
            self.env.append(self._static_box((0.01, 0.1, 0.1), base + np.array([0.01, 0, 0])))
        elif s.kind == "cleat":
            y, zc = s.cleat_centre
            self.env.append(self._static_box((0.01, 0.4, s.cleat_length / 2 + 0.25),
                                             (s.board_x + 0.01, y, zc)))
            depth = s.board_x - s.cleat_bar_x                      # board to the bar's axis
            self.env.append(self._static_box(
                (depth / 2, s.cleat_stem_width / 2, s.cleat_stem_height / 2),
                (s.board_x - depth / 2, y, zc)))
            bar = p.createCollisionShape(p.GEOM_CYLINDER, radius=s.cleat_bar_radius,
                                         height=s.cleat_length, **pc)   # axis along z
            self.env.append(p.createMultiBody(0.0, bar, -1, [s.cleat_bar_x, y, zc], **pc))
        else:
            raise ValueError(f"scene kind {s.kind!r}: expected 'post' or 'cleat'")
        for b in self.env:
            p.setCollisionFilterGroupMask(b, -1, 2, 1, **pc)
            p.changeDynamics(b, -1, lateralFriction=1.0, restitution=0.0, **pc)

    def _build_dlo(self) -> None:
        p, pc, d = self.p, self.pc, self.dlo
        pts = (np.array([self.anchor, self.start_grasp]) if self.path is None
               else np.asarray(self.path, float))
        grasp_arc = None
        if self.path is not None and self.grasp_node is not None:
            grasp_arc = float(np.linalg.norm(np.diff(pts[: self.grasp_node + 1], axis=0),
                                             axis=1).sum())
        # resample the centreline into equal segments
        seg_len = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        arc = np.concatenate([[0.0], np.cumsum(seg_len)])
        total = arc[-1]
        self.length = float(total)
        n = d.segments
        s = np.linspace(0.0, total, n + 1)
        nodes = np.stack([np.interp(s, arc, pts[:, k]) for k in range(3)], axis=1)
        h = total / n / 2.0
        self.half_segment = h
        mass = d.segment_mass(total)
        radius = d.sim_radius
        col = p.createCollisionShape(p.GEOM_CAPSULE, radius=radius,
                                     height=max(2 * h - 2 * radius, 1e-4), **pc)
        self.beads: list[int] = []
        for i in range(n):
            a, b = nodes[i], nodes[i + 1]
            mid = (a + b) / 2
            quat = _quat_z_to(b - a)
            body = p.createMultiBody(mass, col, -1, mid.tolist(), quat, useMaximalCoordinates=True,
                                     **pc)
            p.setCollisionFilterGroupMask(body, -1, 1, 2, **pc)
            p.changeDynamics(body, -1, lateralFriction=d.friction, rollingFriction=0.0,
                             spinningFriction=0.0, linearDamping=0.05, angularDamping=0.05,
                             restitution=0.0, **pc)
            self.beads.append(body)
        big = 1e4
        for i in range(n - 1):
            c = p.createConstraint(self.beads[i], -1, self.beads[i + 1], -1, p.JOINT_POINT2POINT,
                                   [0, 0, 0], [0, 0, h], [0, 0, -h], **pc)
            p.changeConstraint(c, maxForce=big, **pc)
        anchor_col = p.createCollisionShape(p.GEOM_SPHERE, radius=0.001, **pc)
        self.anchor_body = p.createMultiBody(0.0, anchor_col, -1, nodes[0].tolist(), **pc)
        p.setCollisionFilterGroupMask(self.anchor_body, -1, 0, 0, **pc)
        c = p.createConstraint(self.anchor_body, -1, self.beads[0], -1, p.JOINT_POINT2POINT,
                               [0, 0, 0], [0, 0, 0], [0, 0, -h], **pc)
        p.changeConstraint(c, maxForce=big, **pc)
        self.tip_offset = [0.0, 0.0, h]
        if d.series_spring:
            self.spring_k = d.axial_stiffness / total
            m = mass
            self.spring_c = 2.0 * d.spring_damping_ratio * math.sqrt(self.spring_k * m)
            self.grip = None
            self.grip_bead = n - 1
        else:
            self.spring_k = 0.0
            if grasp_arc is None:
                self.grip_bead, local = n - 1, [0, 0, h]
            else:
                self.grip_bead = min(n - 1, int(grasp_arc / (2 * h)))
                local = [0, 0, 0]
            self.grip = p.createConstraint(self.arm, self.hand_link, self.beads[self.grip_bead],
                                           -1, p.JOINT_POINT2POINT, [0, 0, 0],
                                           [0, 0, self.cfg.hand_length], local, **pc)
            p.changeConstraint(self.grip, maxForce=big, **pc)
        if self.stow_tail and grasp_arc is not None:
            # the hand holds the excess as a coil: it weighs on the hand but cannot catch on
            # anything (pay_out lays it out when the hand lets rope through)
            for b in self.beads[self.grip_bead + 2:]:
                p.setCollisionFilterGroupMask(b, -1, 0, 0, **pc)

    # -- running ------------------------------------------------------------------------------
    def _spring(self) -> None:
        """The fishing line's series spring between its last segment and the grasp point."""
        p, pc = self.p, self.pc
        bead = self.beads[self.grip_bead]
        ls = p.getLinkState(self.arm, self.hand_link, computeLinkVelocity=1, **pc)
        pos, orn, vel, omega = ls[4], ls[5], ls[6], ls[7]
        rot = p.getMatrixFromQuaternion(orn)
        off = [rot[2] * self.cfg.hand_length, rot[5] * self.cfg.hand_length,
               rot[8] * self.cfg.hand_length]
        g = [pos[0] + off[0], pos[1] + off[1], pos[2] + off[2]]
        gv = [vel[0] + omega[1] * off[2] - omega[2] * off[1],
              vel[1] + omega[2] * off[0] - omega[0] * off[2],
              vel[2] + omega[0] * off[1] - omega[1] * off[0]]
        bpos, born = p.getBasePositionAndOrientation(bead, **pc)
        brot = p.getMatrixFromQuaternion(born)
        h = self.half_segment
        tip = [bpos[0] + brot[2] * h, bpos[1] + brot[5] * h, bpos[2] + brot[8] * h]
        bv, bw = p.getBaseVelocity(bead, **pc)
        tv = [bv[0] + bw[1] * brot[8] * h - bw[2] * brot[5] * h,
              bv[1] + bw[2] * brot[2] * h - bw[0] * brot[8] * h,
              bv[2] + bw[0] * brot[5] * h - bw[1] * brot[2] * h]
        k, c = self.spring_k, self.spring_c
        f = [k * (g[i] - tip[i]) + c * (gv[i] - tv[i]) for i in range(3)]
        p.applyExternalForce(bead, -1, f, tip, p.WORLD_FRAME, **pc)
        p.applyExternalForce(self.arm, self.hand_link, [-f[0], -f[1], -f[2]], g, p.WORLD_FRAME,
                             **pc)

    def settle(self, seconds: float) -> None:
        """Hold the arm still while the DLO comes to rest (before a run's clock starts)."""
        for _ in range(int(round(seconds / self.dt))):
            self._advance(np.zeros(3), hold=True)
        self.t = 0.0

    def _advance(self, v_task: np.ndarray, hold: bool = False) -> float:
        p, pc, cfg = self.p, self.pc, self.cfg
        pos, rot, jac = kinematics(self.q_des, cfg.tool)
        v_world = self.task_rot @ np.asarray(v_task, float)
        qdot, inv_cond = dls_joint_velocity(jac, v_world, rotvec_error(self.hand_rot, rot),
                                            cfg.k_orientation, cfg.dls_damping, self.q_des,
                                            self.limits, cfg.k_joint_limits)
        if hold:
            qdot = np.zeros(7)
        self.q_des = self.q_des + qdot * self.dt
        self.qd_des = qdot
        states = p.getJointStates(self.arm, self.joints, **pc)
        q = [st[0] for st in states]
        qd = [st[1] for st in states]
        grav = p.calculateInverseDynamics(self.arm, q, [0.0] * 7, [0.0] * 7, **pc)
        kp, kd = cfg.joint_kp, cfg.joint_kd
        qdes, qddes = self.q_des.tolist(), qdot.tolist()
        tau = [kp[i] * (qdes[i] - q[i]) + kd[i] * (qddes[i] - qd[i]) + grav[i]
               for i in range(7)]
        for _ in range(self.substeps):
            p.setJointMotorControlArray(self.arm, self.joints, p.TORQUE_CONTROL, forces=tau, **pc)
            if self.spring_k and self.attached:
                self._spring()
            p.stepSimulation(**pc)
        self._last = (q, qd, tau)
        return inv_cond

    def step(self, v_task: np.ndarray) -> Step:
        """Command a task-frame hand velocity for one control period; report the sensors."""
        inv_cond = self._advance(v_task)
        self.t += self.dt
        return self.read(inv_cond)

    def read(self, inv_cond: float = float("nan")) -> Step:
        p, pc, cfg = self.p, self.pc, self.cfg
        r = p.getJointState(self.arm, self.ft_joint, **pc)[2]
        noise = np.concatenate([self.rng.normal(0.0, cfg.ft_noise_n, 3),
                                self.rng.normal(0.0, cfg.ft_noise_nm, 3)])
        raw = -np.asarray(r) + self.bias + noise          # the hand's load on the sensor
        states = p.getJointStates(self.arm, self.joints, **pc)
        q = [st[0] for st in states]
        pos, rot, _ = kinematics(q, cfg.tool)
        f_world = rot @ (raw[:3] - self.bias_estimate) + np.array([0.0, 0.0, G * cfg.hand_mass])
        q0, qd0, tau0 = self._last if hasattr(self, "_last") else (q, [0.0] * 7, [0.0] * 7)
        return Step(t=self.t, wrench_raw=raw.tolist(), force=self.task_rot.T @ f_world,
                    q=q, qd=[st[1] for st in states], tau=list(tau0),
                    grasp=self.task_rot.T @ pos, inv_cond=inv_cond)

    def grasp_world(self) -> np.ndarray:
        pos, _, _ = kinematics([st[0] for st in self.p.getJointStates(
            self.arm, self.joints, **self.pc)], self.cfg.tool)
        return pos

    # -- regrasp (the cleat task's phase 2) ---------------------------------------------------
    def release(self, keep_hold: bool = False) -> None:
        """Open the hand. ``keep_hold``: loosen it instead (4.5.2's phase 2): the fingers still
        carry the rope where the hand held it (a world-fixed hold at that segment) while the
        hand slides along the tail; ``regrip`` closes the hand and lets the hold go."""
        p, pc = self.p, self.pc
        if keep_hold and self.grip is not None:
            pos = p.getBasePositionAndOrientation(self.beads[self.grip_bead], **pc)[0]
            col = p.createCollisionShape(p.GEOM_SPHERE, radius=0.001, **pc)
            self.hold_body = p.createMultiBody(0.0, col, -1, list(pos), **pc)
            p.setCollisionFilterGroupMask(self.hold_body, -1, 0, 0, **pc)
            self.hold = p.createConstraint(self.hold_body, -1, self.beads[self.grip_bead], -1,
                                           p.JOINT_POINT2POINT, [0, 0, 0], [0, 0, 0], [0, 0, 0],
                                           **pc)
            p.changeConstraint(self.hold, maxForce=1e4, **pc)
        if self.grip is not None:
            p.removeConstraint(self.grip, **pc)
            self.grip = None
        self.attached = False

    def bead_positions(self) -> np.ndarray:
        return np.array([self.p.getBasePositionAndOrientation(b, **self.pc)[0]
                         for b in self.beads])

    def centreline(self) -> np.ndarray:
        """The DLO's centreline (world frame, m): the anchored end, the segment joints, the far
        end; what a camera tracking the DLO would give."""
        p, pc, h = self.p, self.pc, self.half_segment
        pts = []
        for i, b in enumerate(self.beads):
            pos, orn = p.getBasePositionAndOrientation(b, **pc)
            r = p.getMatrixFromQuaternion(orn)
            ax = np.array([r[2], r[5], r[8]]) * h
            if i == 0:
                pts.append(np.asarray(pos) - ax)
            pts.append(np.asarray(pos) + ax)
        return np.array(pts)

    def pay_out(self, to_bead: int, direction: np.ndarray) -> None:
        """Let rope out of the coil in the hand (phase 2 with a stowed tail): the segments from
        the held one up to ``to_bead`` are laid straight along ``direction`` from where the rope
        is held, at rest, and collide again; the rest of the tail stays coiled beyond them."""
        p, pc, h = self.p, self.pc, self.half_segment
        d = np.asarray(direction, float) / np.linalg.norm(direction)
        start = self.grip_bead + 1
        pos, orn = p.getBasePositionAndOrientation(self.beads[self.grip_bead], **pc)
        r = p.getMatrixFromQuaternion(orn)
        joint = np.array(pos) + np.array([r[2], r[5], r[8]]) * h   # toward the tail
        quat = _quat_z_to(d)
        for k, b in enumerate(self.beads[start:], start=1):
            p.resetBasePositionAndOrientation(b, (joint + d * (2 * k - 1) * h).tolist(), quat,
                                              **pc)
            p.resetBaseVelocity(b, [0, 0, 0], [0, 0, 0], **pc)
            if start + k - 1 <= to_bead:
                p.setCollisionFilterGroupMask(b, -1, 1, 2, **pc)

    def regrip(self, bead: int) -> None:
        """Grip the DLO again at segment ``bead``, where it is now relative to the hand: the new
        constraint starts unstretched (a jump to the grasp point would snap the rope)."""
        p, pc = self.p, self.pc
        self.grip_bead = bead
        if self.dlo.series_spring:
            self.attached = True
            return
        ls = p.getLinkState(self.arm, self.hand_link, computeForwardKinematics=True, **pc)
        rot = np.array(p.getMatrixFromQuaternion(ls[5])).reshape(3, 3)
        bpos = np.array(p.getBasePositionAndOrientation(self.beads[bead], **pc)[0])
        local = (rot.T @ (bpos - np.array(ls[4]))).tolist()
        self.grip = p.createConstraint(self.arm, self.hand_link, self.beads[bead], -1,
                                       p.JOINT_POINT2POINT, [0, 0, 0], local, [0, 0, 0], **pc)
        p.changeConstraint(self.grip, maxForce=1e4, **pc)
        self.attached = True
        if self.hold is not None:
            p.removeConstraint(self.hold, **pc)
            p.removeBody(self.hold_body, **pc)
            self.hold = None

    def close(self) -> None:
        self.p.disconnect(**self.pc)


def _quat_z_to(v: np.ndarray) -> list[float]:
    """Quaternion turning +z onto v."""
    v = np.asarray(v, float) / np.linalg.norm(v)
    z = np.array([0.0, 0.0, 1.0])
    c = float(z @ v)
    if c < -0.999999:
        return [1.0, 0.0, 0.0, 0.0]
    axis = np.cross(z, v)
    s = math.sqrt((1.0 + c) * 2.0)
    return [axis[0] / s, axis[1] / s, axis[2] / s, s / 2.0]
