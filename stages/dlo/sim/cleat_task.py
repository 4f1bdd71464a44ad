"""The boat cleat task on the DLO testbed (4.5.2): the demonstration, the four phases with FVT
stage 1 and the regrip, and the horns' geometry; each run returns a
:class:`~stages.dlo.sim.tasks.RunLog`."""

from __future__ import annotations

import math
import time

import numpy as np

from stages.dlo.analysis import horn_wraps, is_figure_eight
from stages.dlo.controllers import (
    FVTController,
    velocity_profile,
)
from stages.dlo.sim.tasks import NAN3, RunLog
from stages.dlo.sim.testbed import DLO, DLOTestbed, RobotConfig, Scene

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
