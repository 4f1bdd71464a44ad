"""The post task on the DLO testbed (4.5.1): wrapping around the post, and the P-only probes
that Ziegler-Nichols tuning (stages/dlo/tuning.py) bisects on. The cleat task (4.5.2) is in
stages/dlo/sim/cleat_task.py.

Each run returns a :class:`RunLog` (one row per 2 ms control step, everything the controller
saw and did); stages/dlo/sim/record.py turns it into an MCAP file.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from stages.dlo.controllers import (
    FTController,
    FVTController,
    ft_cone_reference,
    fvt_circle_velocity,
)
from stages.dlo.sim.testbed import DLO, POST_TASK, DLOTestbed, RobotConfig, Scene

NAN3 = (math.nan, math.nan, math.nan)
SHAPE_EVERY_S = 0.5
STOP_CHECK_S = 1.0      # how often run_post asks its stop(log) whether to end the run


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
             derivative_tau: float = 0.0, stop=None) -> RunLog:
    """Wrap the DLO around the post for ``duration`` s with the FT or FVT controller.

    The controller takes over at t = 0 from the settled, barely taut DLO: the force reference
    steps to f* (the step response of Figure 4.11) while the circular reference starts.
    ``stop(log)``, called every STOP_CHECK_S of the run, ends it early when True (a tuning
    probe whose verdict is in: ``log.info["stopped_at_s"]``); the steps before are those of
    the whole run."""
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
            ctl = FTController(kp, kd, dt=dt, v_max=robot.v_max, derivative_tau=derivative_tau,
                               force_tau=robot.force_tau)
        elif controller == "FVT":
            vref = fvt_circle_velocity(geo.speed, geo.omega, t)
            ctl = FVTController(kp, kd, dt=dt, v_max=robot.v_max, derivative_tau=derivative_tau,
                                force_tau=robot.force_tau)
        else:
            raise ValueError(f"controller {controller!r}: expected 'FT' or 'FVT'")
        step = tb.read()
        log.events.append((0.0, "wrap", "start"))
        wall = time.perf_counter()
        zero3 = (0.0, 0.0, 0.0)
        check = max(1, int(round(STOP_CHECK_S / dt)))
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
            if stop is not None and (k + 1) % check == 0 and stop(log):
                log.info["stopped_at_s"] = step.t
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


def post_probe(dlo: DLO, controller: str, geo: PostGeometry, robot: RobotConfig, scene: Scene,
               seed: int, seconds: float):
    """A P-only run of the step at the start of the post task, for Ziegler-Nichols.

    The probes lift the 20 cm/s limit: a loop held at the limit is a relay, which chatters at
    an amplitude set by the limit and has no ultimate gain to find."""
    import dataclasses

    unlimited = dataclasses.replace(robot, v_max=math.inf)
    dt = 1.0 / robot.control_hz

    def force_magnitude(log: RunLog) -> np.ndarray:
        return np.linalg.norm(log.array()[:, 1:4], axis=1)

    def probe(k: float, until=None):
        """``until(force magnitude so far, dt)``: end the run once it is True (ziegler_nichols'
        stop_early: the probe has rung, and nothing after enters its verdict)."""
        stop = None if until is None else (lambda log: until(force_magnitude(log), dt))
        log = run_post(dlo, controller, k, 0.0, geo, seconds, unlimited, scene, seed,
                       abort_force=6.0 * geo.f_star, stop=stop)
        return force_magnitude(log), dt, "aborted_at_s" in log.info

    return probe
