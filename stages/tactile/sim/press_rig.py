"""Calibration presses in PyBullet: a BioTac pressed by hand onto a plate on a force/torque sensor.

What a lab records to check a BioTac against a reference force (the public recording behind
docs/sources.md, BioTac 3; the ICRA 2019 network's own training data): the fingertip pressed by
hand onto a flat plate that sits on a force/torque sensor, over the pad and now and then the tip,
with normal forces up to about 10 N and some shear in every direction, each press held and
released, with a separate no-contact recording per finger.

The scene: a plate (the F/T sensor's cap) on a fixed joint whose joint force/torque sensor is the
reference, and a fingertip (the testbed's sphere, its soft normal contact) moved by a hand. The
hand is a person's: it brings the finger down onto the plate under position control, then
presses with a force (the press profile's normal force straight down and its shear along the
plate), then lifts the finger off again. As in the testbed (stages/tactile/sim/testbed.py) the
solver carries the normal contact and the skin model (stages/tactile/sim/skin.py) everything
tangential, applied equal and opposite to the fingertip and the plate, so the F/T sensor measures
both. The BioTac model (stages/tactile/sim/biotac.py) reads the contact state every 10 ms, with
the contact where the press landed: on the pad (the cylinder's underside, a contact angle of 0
and a place along it) or on the tip (a contact angle between the finger and the plate).

Frames. World: the plate's top face is z = 0, its normal +z; the F/T sensor's frame is the
world's (the reference is the load applied to the sensor: a press reads F_z < 0). A press with the
finger heading psi in the plate plane and the contact angle phi maps the sensor frame's
(distal in-plane, lateral, -contact normal) onto the world's ((cos psi, sin psi, 0),
(-sin psi, cos psi, 0), +z) (module biotac: the contact normal (sin phi, 0, -cos phi) points into
the plate).
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass, field

import numpy as np

from stages.tactile.sim.biotac import BioTacModel, BioTacParams, SensorInstance
from stages.tactile.sim.skin import SkinContact, SkinParams

SITES = ("pad", "tip")


@dataclass
class RigConfig:
    physics_hz: int = 500
    fingertip_radius: float = 0.0075        # the testbed's fingertip sphere
    finger_mass: float = 0.05
    skin_normal_stiffness: float = 3000.0   # N/m (docs/biotac-model.md: 5 N squeezes 1.7 mm)
    skin_normal_damping: float = 40.0
    skin: SkinParams = field(default_factory=SkinParams)
    plate_size: float = 0.06                # a 6 cm cap on the sensor
    plate_thickness: float = 0.005
    hover_m: float = 0.004                  # the finger's height above the plate between presses
    approach_s: float = 0.15                # down onto the plate (and up again), position control
    hand_stiffness: float = 400.0           # N/m: the hand's position servo between presses
    hand_damping: float = 8.0               # N s/m: the hand's damping (moving and pressing)
    wrench_hz: int = 100
    ft_noise_n: float = 1.0 / 320.0         # Nano17-class resolution (Fx, Fy)
    ft_noise_nm: float = 1.0 / 64000.0


@dataclass
class PressSpec:
    """One press: where it lands, how hard, and its timing (seconds)."""

    site: str                   # "pad" or "tip"
    contact_angle_deg: float    # 0 on the pad; between the finger and the plate on the tip
    offset_mm: tuple[float, float]  # the contact moved (lateral, distal) on the skin
    heading_deg: float          # the finger's direction in the plate plane
    normal_n: float             # the peak normal force
    shear_n: tuple[float, float]  # the peak shear (world x, y), in proportion to the normal
    rest_s: float               # hovering before it
    rise_s: float
    hold_s: float
    fall_s: float
    wobble: float = 0.0         # a hand's hold is not flat: relative amplitude ...
    wobble_hz: float = 1.0      # ... at this frequency

    def shape(self, t: float) -> float:
        """The press profile at ``t`` from the start of the force phase: a raised-cosine rise,
        a hold (with the hand's wobble), a raised-cosine fall; 0 outside."""
        if t <= 0.0:
            return 0.0
        if t < self.rise_s:
            return 0.5 - 0.5 * math.cos(math.pi * t / self.rise_s)
        t -= self.rise_s
        if t < self.hold_s:
            return 1.0 + self.wobble * math.sin(2 * math.pi * self.wobble_hz * t)
        t -= self.hold_s
        if t < self.fall_s:
            return 0.5 + 0.5 * math.cos(math.pi * t / self.fall_s)
        return 0.0


@dataclass
class PressProtocol:
    """The calibration presses of one finger (params ``tactile.protocol.presses``)."""

    fingers: list[str]
    presses: int
    pad_fraction: float
    normal_n: tuple[float, float]
    shear_ratio_max: float
    shear_max_n: float
    tip_angle_deg: tuple[float, float]
    pad_distal_mm: tuple[float, float]
    lateral_mm: float
    heading_jitter_deg: float
    rise_s: tuple[float, float]
    hold_s: tuple[float, float]
    fall_s: tuple[float, float]
    rest_s: tuple[float, float]
    wobble_max: float
    no_contact_s: float

    @classmethod
    def from_params(cls, t: dict) -> PressProtocol:
        def pair(k: str) -> tuple[float, float]:
            return (float(t[k][0]), float(t[k][1]))

        return cls(fingers=list(t["fingers"]), presses=int(t["presses"]),
                   pad_fraction=float(t["pad_fraction"]), normal_n=pair("normal_n"),
                   shear_ratio_max=float(t["shear_ratio_max"]),
                   shear_max_n=float(t["shear_max_n"]), tip_angle_deg=pair("tip_angle_deg"),
                   pad_distal_mm=pair("pad_distal_mm"), lateral_mm=float(t["lateral_mm"]),
                   heading_jitter_deg=float(t["heading_jitter_deg"]), rise_s=pair("rise_s"),
                   hold_s=pair("hold_s"), fall_s=pair("fall_s"), rest_s=pair("rest_s"),
                   wobble_max=float(t["wobble_max"]), no_contact_s=float(t["no_contact_s"]))

    def finger_presses(self, rng: np.random.Generator) -> list[PressSpec]:
        """One finger's presses in the order a person makes them: each site, force, shear
        direction and timing drawn afresh; the finger's heading is the person's grip, with a
        few degrees of jitter from press to press."""
        heading = float(rng.uniform(0.0, 360.0))
        out = []
        for _ in range(self.presses):
            site = "pad" if rng.uniform() < self.pad_fraction else "tip"
            if site == "pad":
                angle = 0.0
                offset = (float(rng.uniform(-self.lateral_mm, self.lateral_mm)),
                          float(rng.uniform(*self.pad_distal_mm)))
            else:
                angle = float(rng.uniform(*self.tip_angle_deg))
                offset = (float(rng.uniform(-self.lateral_mm, self.lateral_mm)) / 2, 0.0)
            normal = float(rng.uniform(*self.normal_n))
            shear = min(self.shear_max_n, normal * float(rng.uniform(0.0, self.shear_ratio_max)))
            d = float(rng.uniform(0.0, 2 * math.pi))
            out.append(PressSpec(
                site=site, contact_angle_deg=angle, offset_mm=offset,
                heading_deg=heading + float(rng.normal(0.0, self.heading_jitter_deg)),
                normal_n=normal, shear_n=(shear * math.cos(d), shear * math.sin(d)),
                rest_s=float(rng.uniform(*self.rest_s)), rise_s=float(rng.uniform(*self.rise_s)),
                hold_s=float(rng.uniform(*self.hold_s)), fall_s=float(rng.uniform(*self.fall_s)),
                wobble=float(rng.uniform(0.0, self.wobble_max)),
                wobble_hz=float(rng.uniform(0.5, 2.0))))
        return out


@dataclass
class FingerLog:
    """One finger's session: times in seconds from its start."""

    t: np.ndarray               # (n,) the BioTac's 100 Hz frames (and the wrench's, at 100 Hz)
    frames: dict[str, np.ndarray]   # electrodes (n, 19), pdc, pac (n, 22), tdc, tac
    wrench_t: np.ndarray
    wrench: np.ndarray          # (m, 6) the load applied to the F/T sensor, its frame
    applied: np.ndarray         # (m, 3) the force the fingertip applied to the plate (truth)
    no_contact: dict[str, np.ndarray]   # the separate no-contact recording's frames
    presses: list[dict]         # per press: its spec, its force phase (start, end) and landing


def sensor_axes(contact_angle_deg: float, heading_deg: float) -> np.ndarray:
    """R (3, 3): a vector in the BioTac's frame -> the world (F/T) frame, for a press with
    this contact angle and heading (module docstring, Frames)."""
    phi, psi = math.radians(contact_angle_deg), math.radians(heading_deg)
    sensor = np.array([[math.cos(phi), 0.0, math.sin(phi)],        # distal in the contact plane
                       [0.0, 1.0, 0.0],                             # lateral
                       [-math.sin(phi), 0.0, math.cos(phi)]]).T     # minus the contact normal
    world = np.array([[math.cos(psi), math.sin(psi), 0.0],
                      [-math.sin(psi), math.cos(psi), 0.0],
                      [0.0, 0.0, 1.0]]).T
    return world @ sensor.T


def _plate_urdf(cfg: RigConfig) -> str:
    s, t = cfg.plate_size, cfg.plate_thickness

    def inertial(m: float) -> str:
        return (f'<inertial><mass value="{m}"/><inertia ixx="1e-5" iyy="1e-5" izz="1e-5" '
                f'ixy="0" ixz="0" iyz="0"/></inertial>')

    return f"""<?xml version="1.0"?>
<robot name="ft_plate">
<link name="ft_base">{inertial(0.0)}</link>
<link name="plate">{inertial(0.05)}
<collision><origin xyz="0 0 {-t / 2}"/><geometry><box size="{s} {s} {t}"/></geometry></collision>
</link>
<joint name="ft_sensor" type="fixed"><parent link="ft_base"/><child link="plate"/>
<origin xyz="0 0 0"/></joint>
</robot>
"""


def _finger_urdf(cfg: RigConfig) -> str:
    r, m = cfg.fingertip_radius, cfg.finger_mass
    return f"""<?xml version="1.0"?>
<robot name="fingertip"><link name="tip"><inertial><mass value="{m}"/><inertia ixx="2e-6"
 iyy="2e-6" izz="2e-6" ixy="0" ixz="0" iyz="0"/></inertial>
<collision><geometry><sphere radius="{r}"/></geometry></collision></link></robot>
"""


class PressRig:
    """One PyBullet client with the plate and the fingertip; each finger's session starts from
    the saved rest state, so it never depends on the fingers simulated before it."""

    def __init__(self, cfg: RigConfig):
        import pybullet as p

        self.p, self.cfg = p, cfg
        self.cid = p.connect(p.DIRECT)
        pc = {"physicsClientId": self.cid}
        self.dt = 1.0 / cfg.physics_hz
        p.resetSimulation(**pc)
        p.setGravity(0, 0, 0, **pc)     # the hand holds the finger; the sensor is tared
        p.setPhysicsEngineParameter(fixedTimeStep=self.dt, numSubSteps=1,
                                    deterministicOverlappingPairs=1, **pc)
        folder = tempfile.mkdtemp(prefix="mfm-presses-")
        paths = []
        for name, text in (("plate.urdf", _plate_urdf(cfg)), ("tip.urdf", _finger_urdf(cfg))):
            paths.append(os.path.join(folder, name))
            with open(paths[-1], "w") as f:
                f.write(text)
        self.plate = p.loadURDF(paths[0], useFixedBase=True,
                                flags=p.URDF_USE_INERTIA_FROM_FILE, **pc)
        self.z0 = cfg.fingertip_radius + cfg.hover_m
        self.tip = p.loadURDF(paths[1], basePosition=[0.0, 0.0, self.z0],
                              flags=p.URDF_USE_INERTIA_FROM_FILE, **pc)
        for path in paths:
            os.remove(path)
        os.rmdir(folder)
        p.changeDynamics(self.tip, -1, contactStiffness=cfg.skin_normal_stiffness,
                         contactDamping=cfg.skin_normal_damping, lateralFriction=0.0,
                         spinningFriction=0.0, rollingFriction=0.0, linearDamping=0.0,
                         angularDamping=0.0, **pc)
        p.changeDynamics(self.plate, 0, lateralFriction=0.0, spinningFriction=0.0,
                         rollingFriction=0.0, **pc)
        p.enableJointForceTorqueSensor(self.plate, 0, True, **pc)
        self.state = p.saveState(**pc)

    def run_finger(self, presses: list[PressSpec], sensor: SensorInstance,
                   rng: np.random.Generator, ft_bias: np.ndarray, no_contact_s: float,
                   sensor_params: BioTacParams | None = None) -> FingerLog:
        """Every press of one finger in turn, and the finger's no-contact recording first."""
        self.p.restoreState(self.state, physicsClientId=self.cid)
        model = BioTacModel(sensor, 0.0, np.random.default_rng(rng.integers(2**63)),
                            sensor_params)
        n_nc = int(round(no_contact_s / 0.01))
        nc = model.frames(np.zeros(n_nc), np.zeros((n_nc, 2)), np.zeros(n_nc),
                          np.zeros(n_nc, bool))
        acc = _Samples()
        skin = SkinContact(self.cfg.skin)
        for spec in presses:
            acc.segments.append((len(acc.bt_in), spec))
            acc.presses.append(self._press(spec, skin, acc))
        frames = _sensor_frames(model, sensor, np.array(acc.bt_in), acc.segments)
        m = len(acc.wrench)
        noise = np.hstack([rng.normal(0.0, self.cfg.ft_noise_n, (m, 3)),
                           rng.normal(0.0, self.cfg.ft_noise_nm, (m, 3))])
        w = np.array(acc.wrench) + noise + ft_bias
        if not np.isfinite(w).all() or np.abs(w[:, :3]).max() > 100.0:
            raise RuntimeError(f"presses: simulation diverged (max force "
                               f"{np.abs(w[:, :3]).max():.1f} N)")
        return FingerLog(np.array(acc.t), frames, np.array(acc.w_t), w, np.array(acc.applied),
                         nc, acc.presses)

    def _hand(self, t: float, spec: PressSpec, pos, vel, home: tuple[float, float]
              ) -> tuple[float, float, float]:
        """The hand's force on the finger at ``t`` from the start of the press's rest:
        position control while hovering, coming down and lifting off (toward ``home`` in the
        plate plane), force control while pressing."""
        cfg = self.cfg
        kh, ch, touch, a = cfg.hand_stiffness, cfg.hand_damping, cfg.fingertip_radius, \
            cfg.approach_s
        t_down = spec.rest_s + a
        t_force_end = t_down + spec.rise_s + spec.hold_s + spec.fall_s
        if t_down <= t < t_force_end:
            s = spec.shape(t - t_down)
            return (spec.shear_n[0] * s - ch * vel[0], spec.shear_n[1] * s - ch * vel[1],
                    -spec.normal_n * s - ch * vel[2])
        if t < spec.rest_s:
            z_t = touch + cfg.hover_m
        elif t < t_down:                    # coming down, to just short of the plate
            z_t = touch + cfg.hover_m * (1.0 - (t - spec.rest_s) / a) - 0.0002
        else:                               # lifting off
            z_t = touch + min(1.0, (t - t_force_end) / a) * cfg.hover_m
        return (kh * (home[0] - pos[0]) - ch * vel[0], kh * (home[1] - pos[1]) - ch * vel[1],
                kh * (z_t - pos[2]) - ch * vel[2])

    def _press(self, spec: PressSpec, skin: SkinContact, acc: _Samples) -> dict:
        """One press at the physics rate: the hand, the skin's shear applied equal and
        opposite to the fingertip and the plate, the F/T joint and the contact state sampled.
        Returns the press's force phase (start, end; seconds of the session) and its spec."""
        p, cfg, pc = self.p, self.cfg, {"physicsClientId": self.cid}
        dt = self.dt
        r_s = sensor_axes(spec.contact_angle_deg, spec.heading_deg)
        lat_w, dist_w = r_s[:2, 1], r_s[:2, 0]
        t_down = spec.rest_s + cfg.approach_s
        t_force_end = t_down + spec.rise_s + spec.hold_s + spec.fall_s
        home = p.getBasePositionAndOrientation(self.tip, **pc)[0][:2]
        bt_every = int(round(0.01 / dt))
        w_every = max(1, int(round(1.0 / (cfg.wrench_hz * dt))))
        k0 = acc.steps
        for j in range(int(round((t_force_end + cfg.approach_s) / dt))):
            pos, _ = p.getBasePositionAndOrientation(self.tip, **pc)
            vel, _ = p.getBaseVelocity(self.tip, **pc)
            contacts = p.getContactPoints(self.tip, self.plate, **pc)
            n_f = sum(c[9] for c in contacts)
            fx, fy, fz = self._hand(j * dt, spec, pos, vel, home)
            if j * dt >= t_force_end and n_f > 0.0:
                fx = fy = 0.0               # lifting off the plate: only the skin acts
            sx, sy = skin.step((pos[0], pos[1]), n_f, dt)
            tx, ty = (sx, sy) if n_f > 0.0 and contacts else (0.0, 0.0)
            if n_f > 0.0 and contacts:
                p.applyExternalForce(self.plate, 0, (-tx, -ty, 0.0), contacts[0][6],
                                     p.WORLD_FRAME, **pc)
            p.applyExternalForce(self.tip, -1, (fx + tx, fy + ty, fz), pos, p.WORLD_FRAME, **pc)
            p.stepSimulation(**pc)
            acc.steps += 1
            k = acc.steps
            if k % w_every == 0:
                r = p.getJointState(self.plate, 0, **pc)[2]
                # the joint's reaction on the plate: the load on the sensor is minus it
                acc.w_t.append(k * dt)
                acc.wrench.append([-x for x in r])
                acc.applied.append([-tx, -ty, -n_f])
            if k % bt_every == 0:
                acc.t.append(k * dt)
                shx, shy = skin.shift
                acc.bt_in.append((n_f, shx * lat_w[0] + shy * lat_w[1],
                                  shx * dist_w[0] + shy * dist_w[1], skin.slip_speed))
        return {"t_force": (k0 * dt + t_down, k0 * dt + t_force_end), "spec": spec}


@dataclass
class _Samples:
    """What one finger's session samples, press after press."""

    steps: int = 0
    t: list = field(default_factory=list)           # BioTac frame times
    bt_in: list = field(default_factory=list)       # (normal, lateral, distal shift, slip)
    w_t: list = field(default_factory=list)
    wrench: list = field(default_factory=list)
    applied: list = field(default_factory=list)
    segments: list = field(default_factory=list)    # (first BioTac frame, press)
    presses: list = field(default_factory=list)


def _sensor_frames(model: BioTacModel, sensor: SensorInstance, x: np.ndarray,
                   segments: list[tuple[int, PressSpec]]) -> dict[str, np.ndarray]:
    """The BioTac's frames from the sampled contact states, each press with its contact
    place (angle and offset); the model's state (lag, noise) runs on across the presses."""
    out: dict[str, list] = {f: [] for f in ("electrodes", "pdc", "pac", "tdc", "tac")}
    bounds = [s[0] for s in segments] + [len(x)]
    for (i0, spec), i1 in zip(segments, bounds[1:], strict=True):
        model.contact_angle = math.radians(spec.contact_angle_deg)
        model.sensor = SensorInstance(sensor.baseline, sensor.gain, sensor.pdc0, sensor.pac0,
                                      sensor.tdc0, sensor.tac0, np.array(spec.offset_mm))
        seg = x[i0:i1]
        f = model.frames(seg[:, 0], seg[:, 1:3], seg[:, 3], seg[:, 0] > 0.0)
        for name in out:
            out[name].append(f[name])
    return {name: np.concatenate(v) for name, v in out.items()}
