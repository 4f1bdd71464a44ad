"""The boat cleat task on the DLO testbed (4.5.2): the demonstration, the four phases with FVT
stage 1 and the regrip, and the horns' geometry; each run returns a
:class:`~stages.dlo.sim.tasks.RunLog`."""

from __future__ import annotations

import math
import time

import numpy as np

from stages.dlo.analysis import cleat_passes, hitch_part, is_figure_eight
from stages.dlo.controllers import (
    FVTController,
    velocity_profile,
)
from stages.dlo.sim.tasks import NAN3, RunLog
from stages.dlo.sim.testbed import DLO, DLOTestbed, RobotConfig, Scene

CLEAT_PHASES = ["phase1", "phase2", "phase3", "phase4"]


def cleat_layout(scene: Scene, cleat: dict) -> dict:
    """Key points of the cleat task (world frame). The turns round the stem lie in a plane
    parallel to the board, ``wrap_depth`` in front of it (behind the bar, which stands
    ``cleat_gap`` off the board); the rope's standing part is tied off in that plane beside the
    bottom horn (``anchor_yz``, relative to the cleat's middle), and the hand starts below the
    cleat (``start_yz``) with the rope hanging slack."""
    y, zc = scene.cleat_centre
    x = scene.board_x - cleat["wrap_depth"]
    ay, az = cleat["anchor_yz"]
    sy, sz = cleat["start_yz"]
    return {"x": x, "x_face": scene.board_x - cleat["face_depth"], "y": y, "zc": zc,
            "anchor": np.array([x, y + ay, zc + az]), "start": np.array([x, y + sy, zc + sz])}


def cleat_paths(scene: Scene, cleat: dict, rope_radius: float) -> dict[str, np.ndarray]:
    """The paths the grasp point takes for a cleat hitch (world frame; y is the robot's left).

    ``phase1``, the turn round the base with the rope taut: from the start, out to where the
    rope comes taut below the cleat, then round the cleat in the turns' plane (behind the bar:
    the hand passes beside the horns and over the top horn's tip, never between a horn and the
    board) from ``turn_deg[0]`` to ``turn_deg[1]`` about the cleat's middle (0 = the robot's
    left, counterclockwise seen from the robot), where the rope of ``rope_to_hand`` is taut as
    it wraps the stem (``taut_turn``): the rope hooks the bottom horn (passes behind it) and
    wraps behind the top horn. ``phase3``, after the regrip: out in
    front of the bar at the top horn's side, down across the bar's face to the bottom horn's
    other side (the eight's crossing), back to the turns' plane below the bottom horn's tip
    and under it, and up beside it: the rope passes behind the bottom horn a second time, in
    the other direction. ``phase4``: on round the bottom horn (``phase4_sweep_deg`` about the
    stem's bottom face, in the turns' plane; negative: clockwise seen from the robot),
    tightening the hitch."""
    lay = cleat_layout(scene, cleat)
    x, xf, y, zc = lay["x"], lay["x_face"], lay["y"], lay["zc"]
    rad = math.radians

    def line(p: np.ndarray, q: np.ndarray, n: int = 30) -> np.ndarray:
        return p + np.linspace(0.0, 1.0, n)[:, None] * (q - p)

    def at(xx: float, yz) -> np.ndarray:
        return np.array([xx, y + yz[0], zc + yz[1]])

    # the rope's centreline wraps the stem at its own radius off the faces
    w, h = scene.cleat_stem_width / 2 + rope_radius, scene.cleat_stem_height / 2 + rope_radius
    stem = np.array([[-w, -h], [w, -h], [w, h], [-w, h]])      # counterclockwise from the robot
    anchor = lay["anchor"][1:] - np.array([y, zc])
    # the person keeps the rope taut: the path asks for turn_pull_m more rope than there is
    turn = np.array([at(x, yz) for yz in taut_turn(
        anchor, stem, cleat["rope_to_hand"] + cleat["turn_pull_m"],
        *(rad(a) for a in cleat["turn_deg"]))])
    phase1 = np.concatenate([line(lay["start"], turn[0])[:-1], turn])
    regrip = turn[-1] + np.array([0.0, 0.0, -cleat["slide_m"]])
    yz3 = np.asarray(cleat["phase3_yz"], float).reshape(-1, 2)
    pts3 = [regrip] + [at(xf if k < 2 else x, yz) for k, yz in enumerate(yz3)]
    legs = [line(p, q)[:-1] for p, q in zip(pts3[:-1], pts3[1:], strict=True)]
    phase3 = np.concatenate(legs + [pts3[-1:]])
    # phase 4 goes on round the bottom horn: about the stem's bottom face, in the turns' plane
    pivot = np.array([y, zc - scene.cleat_stem_height / 2])
    d = pts3[-1][1:] - pivot
    a4 = math.atan2(d[1], d[0]) + np.linspace(0.0, rad(cleat["phase4_sweep_deg"]), 40)
    r4 = float(np.hypot(*d))
    phase4 = np.stack([np.full_like(a4, x), pivot[0] + r4 * np.cos(a4),
                       pivot[1] + r4 * np.sin(a4)], axis=1)
    return {"phase1": phase1, "phase3": phase3, "phase4": phase4}


def wrapped_length(anchor: np.ndarray, corners: np.ndarray, hand: np.ndarray) -> float:
    """Length of a taut rope in a plane from ``anchor`` to ``hand`` that wraps a convex polygon
    counterclockwise (``corners`` in counterclockwise order from the first the rope meets): each
    corner in turn is wrapped while it lies to the right of the straight line on to the hand."""
    p, total = np.asarray(anchor, float), 0.0
    hand = np.asarray(hand, float)
    for c in corners:
        d, e = hand - p, c - p
        if d[0] * e[1] - d[1] * e[0] >= 0.0:        # the corner is left of the line: free
            break
        total += float(np.hypot(*e))
        p = c
    return total + float(np.hypot(*(hand - p)))


def taut_turn(anchor: np.ndarray, corners: np.ndarray, length: float, a0: float, a1: float,
              n: int = 160) -> np.ndarray:
    """Where a hand holding a rope of ``length`` taut goes as it carries the rope round a convex
    polygon (the stem, in the turns' plane): for angles a0..a1 about the polygon's centre (the
    origin; counterclockwise), the distance at which the wrapped rope is just taut. (n, 2)."""
    from scipy.optimize import brentq

    out = []
    for a in np.linspace(a0, a1, n):
        u = np.array([math.cos(a), math.sin(a)])

        def f(r: float, u: np.ndarray = u) -> float:
            return wrapped_length(anchor, corners, r * u) - length

        r_lo = float(np.linalg.norm(corners, axis=1).max()) + 0.01
        if f(r_lo) > 0:
            raise ValueError(f"dlo.cleat: a rope of {length} m cannot reach round the stem at "
                             f"{math.degrees(a):.0f} deg (rope_to_hand too short)")
        out.append(brentq(f, r_lo, 2.0 * length + float(np.hypot(*anchor))) * u)
    return np.array(out)


def demonstration(scene: Scene, cleat: dict, rope_radius: float, rng: np.random.Generator,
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
    for name, pts in cleat_paths(scene, cleat, rope_radius).items():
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


# kept whole: the four phases of 4.5.2 in one simulation loop with shared state (the rope,
# the controller, the regrip); split, every phase would take and hand back the whole state
def run_cleat(dlo: DLO, robot: RobotConfig, scene: Scene, cleat: dict, demo: dict,  # noqa: PLR0915
              seed: int) -> RunLog:
    """The four phases of 4.5.2 with the FVT controller and the rope.

    Phase 1: the feedforward velocity of the demonstration (Algorithm 1, gamma_1) until the
    tension first exceeds ``activate_n``, then FVT stage 1. Phase 2: loosen the grip (the rope
    stays held where the hand held it), pay ``slide_m`` out of the coiled tail, slide the hand
    down to it and regrip. Phase 3: the second wrap, feedforward only (gamma_3). Phase 4: FVT
    stage 2 (gamma_4) tightens the rope. The rope's centreline is logged (``RunLog.shapes``)
    and its passes round the cleat measured at the end (``cleat_passes``)."""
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
                            derivative_tau=cleat.get("derivative_tau", 0.0),
                            force_tau=robot.force_tau)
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
        geo = cleat_geometry(scene)
        log.info["cleat_geometry"] = geo
        # the testbed's hand has no collision shape: how close the grasp point came to the bar
        # and to the board says how much room a real hand round the rope needs
        g = np.array([r[-3:] for r in log.rows])
        log.info["hand_clearance_m"] = bar_clearance(g, geo)
        log.info["hand_board_clearance_m"] = float((scene.board_x - g[:, 0]).min())
        passes = cleat_passes(hitch_part(log.shapes[-1][1], tb.grasp_world()), geo)
        log.info["cleat_passes"] = passes
        log.info["figure_eight"] = is_figure_eight(passes)
        return log
    finally:
        tb.close()


def cleat_geometry(scene: Scene) -> dict:
    """Where the cleat is, for the wrap analysis (recorded in the run's metadata, so the
    analysis needs no simulator)."""
    return {"centre_yz": list(scene.cleat_centre), "bar_x": scene.cleat_bar_x,
            "bar_radius": scene.cleat_bar_radius, "length": scene.cleat_length,
            "stem_height": scene.cleat_stem_height, "stem_width": scene.cleat_stem_width,
            "board_x": scene.board_x}


def bar_clearance(points: np.ndarray, geo: dict) -> float:
    """The closest approach of points (n, 3) to the cleat's bar (a capped cylinder), m."""
    pts = np.asarray(points, float)
    yc, zc = geo["centre_yz"]
    radial = np.hypot(pts[:, 0] - geo["bar_x"], pts[:, 1] - yc) - geo["bar_radius"]
    along = np.abs(pts[:, 2] - zc) - geo["length"] / 2
    d = np.where(along > 0, np.hypot(np.maximum(radial, 0.0), along), radial)
    return float(d.min())
