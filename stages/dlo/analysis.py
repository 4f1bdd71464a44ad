"""Controller-log analysis (Table 4.1, Figures 4.8-4.12): plain functions on arrays.

Error in force magnitude = |f| - f* (N; positive when the DLO is too taut). Offset angle of the
3-D force vector = the angle between measured and reference force vectors (degrees). The 95 %
rise time of a step: from the step's onset t0 to the first time the force magnitude reaches
f0 + 0.95 (f* - f0), f0 being the magnitude at the onset. Wraps around the cleat's horns:
``horn_wraps``.
"""

from __future__ import annotations

import math

import numpy as np


def force_magnitude_error(f: np.ndarray, f_star: np.ndarray | float) -> np.ndarray:
    return np.linalg.norm(np.atleast_2d(f), axis=1) - np.asarray(f_star, dtype=float)


def offset_angle_deg(f: np.ndarray, f_ref: np.ndarray) -> np.ndarray:
    f, r = np.atleast_2d(f), np.atleast_2d(f_ref)
    c = (f * r).sum(axis=1) / np.maximum(np.linalg.norm(f, axis=1) * np.linalg.norm(r, axis=1),
                                         1e-12)
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def rise_time_95(t: np.ndarray, magnitude: np.ndarray, f_star: float, t0: float) -> float:
    """Seconds from t0 until the magnitude first reaches 95 % of the step; NaN if never."""
    t, m = np.asarray(t, float), np.asarray(magnitude, float)
    after = t >= t0
    if not after.any():
        return math.nan
    f0 = m[after][0]
    level = f0 + 0.95 * (f_star - f0)
    rising = f_star >= f0
    hit = (m >= level) if rising else (m <= level)
    hit &= after
    return float(t[np.argmax(hit)] - t0) if hit.any() else math.nan


def mean_std(x: np.ndarray) -> tuple[float, float]:
    x = np.asarray(x, float)
    return float(x.mean()), float(x.std())


def horn_wraps(points: np.ndarray, horns: dict) -> list[float]:
    """How far a DLO centreline goes around each horn of a cleat, in signed degrees.

    ``points`` (n, 3): the centreline in the world frame, from the anchored end to the hand.
    ``horns``: ``horns_yz`` (the horns' (y, z) centres; their axes are along x),
    ``horn_reach_m`` (a point within this distance of an axis lies on that horn) and
    ``horn_x_range`` (the x extent of the horns). For each horn, the angle about its axis swept
    by the first consecutive run of on-horn points from the anchored end, positive
    counterclockwise as seen from the robot (looking along +x, world +y to the left). A
    figure-eight wraps the two horns in opposite senses; a plain loop round both, in the same
    sense."""
    pts = np.asarray(points, float)
    x0, x1 = horns["horn_x_range"]
    out = []
    for y, z in horns["horns_yz"]:
        d = np.stack([-(pts[:, 1] - y), pts[:, 2] - z], axis=1)   # seen from the robot
        near = (np.linalg.norm(d, axis=1) < horns["horn_reach_m"]) & (pts[:, 0] >= x0) & (
            pts[:, 0] <= x1)
        idx = np.flatnonzero(near)
        gaps = np.flatnonzero(np.diff(idx) > 1)
        run = idx[: gaps[0] + 1] if len(gaps) else idx
        if len(run) < 2:
            out.append(0.0)
            continue
        ang = np.unwrap(np.arctan2(d[run, 1], d[run, 0]))
        out.append(float(np.degrees(ang[-1] - ang[0])))
    return out


def is_figure_eight(wraps: list[float], at_least_deg: float = 90.0) -> bool:
    """Both horns wrapped at least ``at_least_deg``, in opposite senses."""
    return (len(wraps) == 2 and min(abs(w) for w in wraps) >= at_least_deg
            and wraps[0] * wraps[1] < 0)


def near_limits(q: np.ndarray, limits: np.ndarray, margin_rad: float) -> dict:
    """How often each joint comes within ``margin_rad`` of a limit: ``any_fraction`` (of the
    samples, any joint), per joint ``fraction`` and the closest approach ``closest_rad`` (negative
    beyond the limit), for joint angles q (n, joints) and limits (joints, 2)."""
    q = np.atleast_2d(np.asarray(q, float))
    lim = np.asarray(limits, float)
    room = np.minimum(q - lim[:, 0], lim[:, 1] - q)       # distance to the nearer limit
    near = room < margin_rad
    return {"any_fraction": float(near.any(axis=1).mean()),
            "fraction": near.mean(axis=0).tolist(),
            "closest_rad": room.min(axis=0).tolist()}
