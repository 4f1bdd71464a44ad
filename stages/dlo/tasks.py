"""The Chapter 4 experiments on the DLO testbed: wrapping around the post (4.5.1), Ziegler-Nichols
probing of the gains, and the figure-eight around the boat cleat (4.5.2).

Each run returns a :class:`RunLog` (one row per 2 ms control step, everything the controller
saw and did); stages/dlo/record.py turns it into an MCAP file.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from stages.dlo.analysis import horn_wraps, is_figure_eight
from stages.dlo.controllers import (
    FTController,
    FVTController,
    ft_cone_reference,
    fvt_circle_velocity,
    velocity_profile,
)
from stages.dlo.testbed import DLO, POST_TASK, DLOTestbed, RobotConfig, Scene

NAN3 = (math.nan, math.nan, math.nan)
SHAPE_EVERY_S = 0.5


@dataclass
class RunLog:
    """Per control step: t, phase index, active flag, and the TensionControl fields."""

    phases: list[str]
    rows: list[tuple] = field(default_factory=list)       # (t, phase, active, 21 floats)
    wrench: list[list[float]] = field(default_factory=list)
    joints: list[tuple[list[float], list[float], list[float]]] = field(default_factory=list)
    events: list[tuple[float, str, str]] = field(default_factory=list)
    info: dict = field(default_factory=dict)
    # the simulator's ground truth, what a camera would give: the DLO's centreline (world frame)
    # every SHAPE_EVERY_S and at each phase's end
    shapes: list[tuple[float, np.ndarray]] = field(default_factory=list)

    def shape(self, tb: DLOTestbed, force: bool = False) -> None:
        k = int(round(tb.t / tb.dt))
        if force or k % max(1, int(round(SHAPE_EVERY_S / tb.dt))) == 0:
            if not self.shapes or self.shapes[-1][0] != tb.t:
                self.shapes.append((tb.t, tb.centreline()))

    def add(self, step, phase: int, active: bool, f_ref, f_star: float, v_ref, u, u_f: float,
            v_cmd) -> None:
        self.rows.append((step.t, phase, active, *step.force, *f_ref, f_star, *v_ref, *u, u_f,
                          *v_cmd, step.inv_cond, *step.grasp))
        self.wrench.append(step.wrench_raw)
        self.joints.append((step.q, step.qd, step.tau))

    def array(self) -> np.ndarray:
        return np.array([(r[0], *r[3:]) for r in self.rows])


@dataclass
class PostGeometry:
    """The cone of eqs. 4.12-4.16 from the task's numbers: the grasp point circles at
    R = x* / omega; the cone's slant height is the initial free length L0, so
    sin(alpha) = R / L0."""

    f_star: float
    omega: float          # rad/s
    speed: float          # x*, m/s
    free_length: float    # L0, m

    @property
    def radius(self) -> float:
        return self.speed / self.omega

    @property
    def alpha(self) -> float:
        r = self.radius
        if r >= self.free_length:
            raise ValueError(f"free length {self.free_length} m must exceed the circle radius "
                             f"x*/omega = {r:.3f} m")
        return math.asin(r / self.free_length)


def post_testbed(dlo: DLO, geo: PostGeometry, robot: RobotConfig, scene: Scene,
                 seed: int) -> DLOTestbed:
    """The DLO tethered under the post near its root, hanging taut to the hand at the cone's
    start (directly below the post's axis, L0 cos(alpha) toward the robot)."""
    base = np.array(scene.post_base)
    p0 = np.array([base[0] - scene.anchor_from_base, base[1],
                   base[2] - scene.post_size / 2 - dlo.sim_radius - 0.001])
    s0 = np.array([0.0, geo.free_length * math.cos(geo.alpha),
                   -geo.free_length * math.sin(geo.alpha)])
    g0 = p0 + POST_TASK @ s0
    return DLOTestbed(dlo=dlo, length=geo.free_length, start_grasp=g0, anchor=p0, cfg=robot,
                      scene=scene, task_rot=POST_TASK.copy(), seed=seed)


def run_post(dlo: DLO, controller: str, kp: float, kd: float, geo: PostGeometry,
             duration: float, robot: RobotConfig, scene: Scene, seed: int,
             settle_s: float = 0.5, abort_force: float = math.inf,
             derivative_tau: float = 0.0) -> RunLog:
    """Wrap the DLO around the post for ``duration`` s with the FT or FVT controller.

    The controller takes over at t = 0 from the settled, barely taut DLO: the force reference
    steps to f* (the step response of Figure 4.11) while the circular reference starts."""
    tb = post_testbed(dlo, geo, robot, scene, seed)
    try:
        tb.settle(settle_s)
        dt = 1.0 / robot.control_hz
        n = int(round(duration / dt))
        t = np.arange(1, n + 1) * dt
        log = RunLog(phases=["wrap"])
        log.info = {"radius_m": geo.radius, "alpha_deg": math.degrees(geo.alpha),
                    "free_length_m": geo.free_length, "dlo_length_m": tb.length}
        if controller == "FT":
            ref = ft_cone_reference(geo.f_star, geo.free_length, geo.alpha, geo.omega, t)
            ctl = FTController(kp, kd, dt=dt, v_max=robot.v_max, derivative_tau=derivative_tau)
        elif controller == "FVT":
            vref = fvt_circle_velocity(geo.speed, geo.omega, t)
            ctl = FVTController(kp, kd, dt=dt, v_max=robot.v_max, derivative_tau=derivative_tau)
        else:
            raise ValueError(f"controller {controller!r}: expected 'FT' or 'FVT'")
        step = tb.read()
        log.events.append((0.0, "wrap", "start"))
        wall = time.perf_counter()
        zero3 = (0.0, 0.0, 0.0)
        for k in range(n):
            if controller == "FT":
                v = ctl.step(ref[k], step.force)
                u = ctl.last_u
                f_ref, v_ref, u_f = ref[k], zero3, math.nan
            else:
                v = ctl.step(geo.f_star, vref[k], step.force)
                u_f = ctl.internals["u_f"]
                fm = float(np.linalg.norm(step.force))
                u = step.force / fm * u_f if fm > 0 else np.zeros(3)
                f_ref, v_ref = NAN3, vref[k]
            prev = step
            step = tb.step(v)
            log.add(prev, 0, True, f_ref, geo.f_star, v_ref, u, u_f, v)
            log.shape(tb)
            if not math.isfinite(step.force[0]) or float(np.abs(step.force).max()) > abort_force:
                log.info["aborted_at_s"] = step.t
                break
        log.events.append((step.t, "wrap", "end"))
        log.shape(tb, force=True)
        log.info["wall_s"] = time.perf_counter() - wall
        log.info["wrap_deg"] = wrap_angle_deg(tb, scene)
        return log
    finally:
        tb.close()


def wrap_angle_deg(tb: DLOTestbed, scene: Scene) -> float:
    """How far the DLO goes around the post's axis (from the tether point to where it leaves
    the post), from the segment positions: the angle swept by consecutive segments that lie
    within one DLO radius of the post's surface."""
    pts = tb.bead_positions()
    base = np.array(scene.post_base)
    yz = pts[:, 1:] - base[1:]
    near = (np.abs(yz).max(axis=1) < scene.post_size / 2 + 2.5 * tb.dlo.sim_radius + 0.004) & (
        pts[:, 0] > base[0] - scene.post_length - 0.01)
    ang = np.unwrap(np.arctan2(yz[:, 1], yz[:, 0]))
    idx = np.flatnonzero(near)
    if len(idx) < 2:
        return 0.0
    last = idx[0]
    for i in idx[1:]:
        if i != last + 1:
            break
        last = i
    return float(abs(np.degrees(ang[last] - ang[idx[0]])))


# -- Ziegler-Nichols ------------------------------------------------------------------------


def oscillation(force_mag: np.ndarray, dt: float, window_s: float = 0.25
                ) -> tuple[float, float, float, int]:
    """Peak-to-peak of the detrended force over the last and the previous windows, the
    oscillation period and the number of zero crossings in the last window."""
    w = int(round(window_s / dt))
    last, prev = force_mag[-w:], force_mag[-2 * w: -w]

    def detrend(x: np.ndarray) -> np.ndarray:
        k = np.arange(len(x))
        return x - np.polyval(np.polyfit(k, x, 1), k)

    a, b = detrend(last), detrend(prev)
    zc = np.flatnonzero(np.diff(np.sign(a)) != 0)
    period = 2.0 * float(np.mean(np.diff(zc))) * dt if len(zc) > 2 else math.nan
    return float(np.ptp(a)), float(np.ptp(b)), period, len(zc)


def ziegler_nichols(probe, k_lo: float, k_hi: float, f_star: float, ratio: float = 1.2,
                    min_p2p_frac: float = 0.12, max_probes: int = 12,
                    window_s: float = 1.0) -> dict:
    """The ultimate gain K_u and period T_u by bisection (in log space) on the proportional
    gain. ``probe(k)`` returns the force-magnitude trace of a P-only step to f* and its time
    step. A probe is "unstable" when its force diverges (the run aborts) or, once it has
    reached 0.9 f*, oscillates without decaying: at least four zero crossings of the detrended
    force in the last ``window_s``, a peak-to-peak above ``min_p2p_frac`` f* and at least 0.9
    times that of the window before. (A saturating probe, held by the 20 cm/s limit, shows as a
    slow limit cycle rather than a divergence: hence windows of a second.)
    ZN's PD rule then gives k_P = 0.8 K_u, k_D = k_P T_u / 8."""
    history = []
    period = math.nan

    def unstable(k: float) -> bool:
        nonlocal period
        fm, dt, aborted = probe(k)
        if aborted or not np.isfinite(fm).all():
            history.append({"k": k, "verdict": "diverged"})
            return True
        reached = np.flatnonzero(fm >= 0.9 * f_star)
        if len(reached) == 0 or len(fm) - reached[0] < int(2 * window_s / dt):
            history.append({"k": k, "verdict": "slow"})
            return False
        p_last, p_prev, per, crossings = oscillation(fm[reached[0]:], dt, window_s)
        bad = p_last >= min_p2p_frac * f_star and p_last >= 0.9 * p_prev and crossings >= 4
        history.append({"k": k, "p2p_last": p_last, "p2p_prev": p_prev, "period_s": per,
                        "verdict": "sustained" if bad else "decays"})
        if bad and math.isfinite(per):
            period = per
        return bad

    if unstable(k_lo):
        raise RuntimeError(f"Ziegler-Nichols: the lowest probe gain {k_lo} is already unstable")
    if not unstable(k_hi):
        raise RuntimeError(f"Ziegler-Nichols: the highest probe gain {k_hi} is still stable "
                           f"(probes: {history})")
    n = 2
    while k_hi / k_lo > ratio and n < max_probes:
        k = math.sqrt(k_lo * k_hi)
        if unstable(k):
            k_hi = k
        else:
            k_lo = k
        n += 1
    ku = math.sqrt(k_lo * k_hi)
    if not math.isfinite(period):
        # diverging probes only: the period of the last stable probe's ringing
        period = next((h["period_s"] for h in reversed(history)
                       if math.isfinite(h.get("period_s", math.nan))), math.nan)
    return {"k_u": ku, "t_u": period, "zn_kp": 0.8 * ku,
            "zn_kd": 0.8 * ku * period / 8.0 if math.isfinite(period) else 0.0,
            "probes": history}


def post_probe(dlo: DLO, controller: str, geo: PostGeometry, robot: RobotConfig, scene: Scene,
               seed: int, seconds: float):
    """A P-only run of the step at the start of the post task, for Ziegler-Nichols.

    The probes lift the 20 cm/s limit: a loop held at the limit is a relay, which chatters at
    an amplitude set by the limit and has no ultimate gain to find."""
    import dataclasses

    unlimited = dataclasses.replace(robot, v_max=math.inf)

    def probe(k: float):
        log = run_post(dlo, controller, k, 0.0, geo, seconds, unlimited, scene, seed,
                       abort_force=6.0 * geo.f_star)
        a = log.array()
        return (np.linalg.norm(a[:, 1:4], axis=1), 1.0 / robot.control_hz,
                "aborted_at_s" in log.info)

    return probe


# -- the boat cleat (4.5.2) -------------------------------------------------------------------

CLEAT_PHASES = ["phase1", "phase2", "phase3", "phase4"]


def cleat_layout(scene: Scene, cleat: dict) -> dict:
    """Key points of the cleat task (world frame). The rope lies in a plane parallel to the
    board, ``wrap_depth`` in front of it (half way along the horns, behind their heads): its
    standing part is tied off in that plane beside the bottom horn (``anchor_yz``, relative to
    the bottom horn's centre), and the hand starts below the bottom horn (``start_yz``)."""
    y, zc = scene.cleat_centre
    zb, zt = zc - scene.cleat_horn_span / 2, zc + scene.cleat_horn_span / 2
    x = scene.board_x - cleat["wrap_depth"]
    ay, az = cleat["anchor_yz"]
    sy, sz = cleat["start_yz"]
    return {"x": x, "y": y, "zb": zb, "zt": zt,
            "anchor": np.array([x, y + ay, zb + az]), "start": np.array([x, y + sy, zb + sz])}


def cleat_paths(scene: Scene, cleat: dict) -> dict[str, np.ndarray]:
    """The paths the grasp point has to take for a figure-eight (world frame, in the rope's
    plane; y is the robot's left). With the rope taut, a straight rope from one horn cannot
    sweep past the other horn within the plane, so the hand carries the rope *through the gap*
    between the horns while the rope is still slack, and the rope comes taut only round the
    top horn (docs/dlo.md):

    ``phase1``: up the +y side of the bottom horn (hooking it), over it through the gap, to the
    -y side of the top horn and round it (through its top, a loop of radius ``loop_top``) to
    ``top_end_deg``; ``phase3`` (after the slide): round the bottom horn again in the same
    sense, up its +y side, through the gap, down its -y side and under it
    (``phase3_sweep_deg`` on a loop of radius ``phase3_radius`` opening to
    ``phase3_radius_end``; the rope slack: FVT is off);
    ``phase4``: on round the bottom horn (``phase4_sweep_deg``), tightening the eight."""
    lay = cleat_layout(scene, cleat)
    x, y, zb, zt = lay["x"], lay["y"], lay["zb"], lay["zt"]
    rad = math.radians

    def arc(cy: float, cz: float, r, a0: float, a1: float, n: int = 100) -> np.ndarray:
        a = np.linspace(a0, a1, n)
        r = r(a) if callable(r) else r
        return np.stack([np.full(n, x), cy + r * np.cos(a), cz + r * np.sin(a)], axis=1)

    def line(p: np.ndarray, q: np.ndarray, n: int = 30) -> np.ndarray:
        return p + np.linspace(0.0, 1.0, n)[:, None] * (q - p)

    rb, rt = cleat["loop_bottom"], cleat["loop_top"]
    start = lay["start"]
    lift = arc(y, zb, rb, math.atan2(-0.05, rb), rad(90))
    top = arc(y, zt, rt, rad(180), rad(cleat["top_end_deg"]))
    phase1 = np.concatenate([line(start, lift[0]), lift, line(lift[-1], top[0]), top])
    regrip = top[-1] + np.array([0.0, 0.0, -cleat["slide_m"]])
    a3 = math.atan2(regrip[2] - zb, regrip[1] - y)
    r3, r3_end = cleat["phase3_radius"], cleat["phase3_radius_end"]
    a3_end = a3 + rad(cleat["phase3_sweep_deg"])
    a_open = rad(180.0)          # past the gap and the -y side, the loop opens out

    def r_loop(a: np.ndarray) -> np.ndarray:
        return r3 + (r3_end - r3) * np.clip((a - a_open) / (a3_end - a_open), 0.0, 1.0)

    loop3 = arc(y, zb, r_loop, a3, a3_end)
    phase3 = np.concatenate([line(regrip, loop3[0], n=10), loop3])
    phase4 = arc(y, zb, r3_end, a3_end, a3_end + rad(cleat["phase4_sweep_deg"]), n=40)
    return {"phase1": phase1, "phase3": phase3, "phase4": phase4}


def demonstration(scene: Scene, cleat: dict, rng: np.random.Generator,
                  hz: float = 500.0) -> dict:
    """A synthetic hand-guided demonstration, as the arm's encoders log it while a person
    guides the hand in gravity-compensation mode: per phase, the person's gesture of the path
    the cleat needs (``cleat_paths``) drawn at ``gesture_K`` of its size about its start
    point, walked at ``demo_speed`` with uneven speed (+-35 %, slowly varying), tremor (1.5 mm)
    and drift. Algorithm 1 keeps only the directions; its gamma then stretches the gesture
    back in space (4.4.2: gamma > 1 "expands the position trajectory in space"), which is why
    the dissertation needs gamma_1 = 2.5 for a gesture that small. Phase 2 (slide and regrip) is
    not demonstrated."""
    speed = cleat["demo_speed"]
    out = {}
    for name, pts in cleat_paths(scene, cleat).items():
        pts = pts[0] + (pts - pts[0]) * cleat[f"gesture_{name[-1]}"]
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        arc_len = np.concatenate([[0.0], np.cumsum(seg)])
        n_t = int(arc_len[-1] / speed * hz) + 1
        tt = np.arange(n_t) / hz
        v = speed * (1.0 + 0.35 * np.sin(2 * math.pi * tt / 2.3 + rng.uniform(0, 2 * math.pi)))
        s = np.minimum(np.cumsum(v) / hz, arc_len[-1])
        xyz = np.stack([np.interp(s, arc_len, pts[:, k]) for k in range(3)], axis=1)
        drift = np.cumsum(rng.normal(0.0, 0.00005, xyz.shape), axis=0)
        out[name] = {"t": tt, "xyz": xyz + rng.normal(0.0, 0.0015, xyz.shape) + drift}
    return out


def run_cleat(dlo: DLO, robot: RobotConfig, scene: Scene, cleat: dict, demo: dict,
              seed: int) -> RunLog:
    """The four phases of 4.5.2 with the FVT controller and the rope.

    Phase 1: the feedforward velocity of the demonstration (Algorithm 1, gamma_1) until the
    tension first exceeds ``activate_n``, then FVT stage 1. Phase 2: loosen the grip (the rope
    stays held where the hand held it), pay ``slide_m`` out of the coiled tail, slide the hand
    down to it and regrip. Phase 3: the second wrap, feedforward only (gamma_3). Phase 4: FVT
    stage 2 (gamma_4) tightens the rope. The rope's centreline is logged (``RunLog.shapes``)
    and its wraps round the horns measured at the end (``horn_wraps``)."""
    lay = cleat_layout(scene, cleat)
    anchor, start = lay["anchor"], lay["start"]
    free = float(np.linalg.norm(start - anchor))
    rope = cleat["rope_to_hand"]
    if rope <= free:
        raise ValueError(f"dlo.cleat.rope_to_hand = {rope} m: expected more than the {free:.3f} m "
                         f"from the anchor to the hand's start")
    # the rope between anchor and hand hangs as a V of that length below the chord's middle
    from scipy.optimize import brentq

    mid, down = (anchor + start) / 2, np.array([0.0, 0.0, -1.0])
    depth = brentq(lambda d: np.linalg.norm(anchor - mid - d * down)
                   + np.linalg.norm(start - mid - d * down) - rope, 0.0, rope)
    sag = mid + depth * down
    tail = start + np.array([0.0, 0.0, -cleat["tail_m"]])
    path = np.array([anchor, sag, start, tail])
    import dataclasses

    total = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
    dlo = dataclasses.replace(dlo, segments=max(4, int(round(total / cleat["segment_length"]))))
    robot = dataclasses.replace(robot, k_joint_limits=cleat["k_joint_limits"])
    tb = DLOTestbed(dlo=dlo, length=free, start_grasp=start, anchor=anchor, cfg=robot,
                    scene=scene, task_rot=np.eye(3), seed=seed, path=path, grasp_node=2,
                    stow_tail=True)
    dt = 1.0 / robot.control_hz
    speed = cleat["speed"]
    filter_first = cleat["filter_at"] == "recorded"
    refs = {name: velocity_profile(demo[name]["xyz"], demo[name]["t"], cleat["t_sub"],
                                   robot.control_hz, int(cleat["window"]), speed,
                                   cleat[f"gamma_{name[-1]}"], filter_first=filter_first)
            for name in ("phase1", "phase3", "phase4")}
    log = RunLog(phases=list(CLEAT_PHASES))
    log.info = {"rope_length_m": None, "activated_at_s": None}
    try:
        tb.settle(cleat["settle_s"])
        log.info["rope_length_m"] = tb.length
        ctl = FVTController(cleat["kp"], cleat["kd"], dt=dt, v_max=robot.v_max,
                            derivative_tau=cleat.get("derivative_tau", 0.0))
        step = tb.read()
        zero3 = np.zeros(3)
        wall = time.perf_counter()

        def advance(phase: int, v: np.ndarray, active: bool, v_ref, u_f=math.nan, u=zero3):
            nonlocal step
            prev = step
            step = tb.step(v)
            log.add(prev, phase, active, NAN3, cleat["f_star"], v_ref, u, u_f, v)
            log.shape(tb)

        for pi, name in enumerate(CLEAT_PHASES):
            log.events.append((step.t, name, "start"))
            if name == "phase2":
                tb.release(keep_hold=True)
                target = min(len(tb.beads) - 1, tb.grip_bead + int(round(
                    cleat["slide_m"] / (2 * tb.half_segment))))
                tb.pay_out(target, np.array([0.0, 0.0, -1.0]))
                for k in range(int(cleat["slide_timeout_s"] / dt)):
                    d = tb.bead_positions()[target] - tb.grasp_world()
                    dist = float(np.linalg.norm(d))
                    if dist < 0.001:
                        break
                    # eased in like the phases' references, and out (an exponential approach):
                    # a stop within one period would read as a force spike, as a start would
                    v = d / dist * min(cleat["slide_speed"] * min(1.0, (k + 1) * dt / cleat[
                        "ramp_s"]), dist / (0.5 * cleat["ramp_s"]))
                    advance(pi, v, False, zero3)
                tb.regrip(target)
                log.info["regrip_segment"] = target
            else:
                # the motion controller eases into and out of each reference over ramp_s: a
                # 16 cm/s step in one 2 ms period would accelerate the 1.2 kg hand at 80 m/s^2,
                # and the wrist sensor would read that inertia as tension
                n_ref = len(refs[name])
                ramp = np.minimum(1.0, np.minimum(np.arange(1, n_ref + 1),
                                                  np.arange(n_ref, 0, -1)) * dt /
                                  cleat["ramp_s"])[:, None]
                ref = refs[name] * ramp
                active = name == "phase4"
                ctl.reset()
                for k in range(len(ref)):
                    if name == "phase1" and not active and np.linalg.norm(
                            step.force) > cleat["activate_n"]:
                        active = True
                        log.info["activated_at_s"] = step.t
                        log.events.append((step.t, "fvt_stage1", "start"))
                    if active:
                        v = ctl.step(cleat["f_star"], ref[k], step.force)
                        u_f = ctl.internals["u_f"]
                        fm = float(np.linalg.norm(step.force))
                        u = step.force / fm * u_f if fm > 0 else zero3
                        advance(pi, v, True, ref[k], u_f, u)
                    else:
                        advance(pi, ref[k], False, ref[k])
            log.events.append((step.t, name, "end"))
            log.shape(tb, force=True)
        log.info["wall_s"] = time.perf_counter() - wall
        log.info.update(cleat_horns(scene, tb.dlo.sim_radius))
        # the testbed's hand has no collision shape: how close the grasp point came to a horn's
        # axis says how much room a real hand round the rope needs
        g = np.array([r[-3:] for r in log.rows])
        log.info["hand_clearance_m"] = float(min(np.hypot(g[:, 1] - hy, g[:, 2] - hz).min()
                                                 for hy, hz in log.info["horns_yz"]))
        wraps = horn_wraps(log.shapes[-1][1], log.info)
        log.info["horn_wrap_deg"] = wraps
        log.info["figure_eight"] = is_figure_eight(wraps)
        return log
    finally:
        tb.close()


def cleat_horns(scene: Scene, dlo_radius: float) -> dict:
    """Where the horns are, for the wrap analysis (recorded in the run's metadata, so the
    analysis needs no simulator): their (y, z) centres, the reach within which a DLO point
    counts as on a horn, and the x range of the horns."""
    y, zc = scene.cleat_centre
    h = scene.cleat_horn_span / 2
    return {"horns_yz": [[y, zc - h], [y, zc + h]],
            "horn_reach_m": scene.cleat_horn_radius + 2.5 * dlo_radius,
            "horn_x_range": [scene.board_x - scene.cleat_horn_length - 0.02, scene.board_x]}
