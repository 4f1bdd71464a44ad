"""Controller-log analysis (Table 4.1, Figures 4.8-4.12): plain functions on arrays.

Error in force magnitude = |f| - f* (N; positive when the DLO is too taut). Offset angle of the
3-D force vector = the angle between measured and reference force vectors (degrees). The 95 %
rise time of a step: from the step's onset t0 to the first time the force magnitude reaches
f0 + 0.95 (f* - f0), f0 being the magnitude at the onset. Wraps around the cleat's horns:
``cleat_passes``.
"""

from __future__ import annotations

import itertools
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


def cleat_passes(points: np.ndarray, cleat: dict) -> list[str]:
    """Where a DLO centreline goes round a horn cleat, as the sequence of its passes from the
    anchored end: ``B`` behind the bottom horn, ``T`` behind the top horn (between the horn and
    the board), ``F`` over the bar's face, each with the direction it crosses the bar in (``+``
    toward world +y, ``-`` toward -y).

    ``points`` (n, 3): the centreline in the world frame, from the anchored end to the hand.
    ``cleat``: ``centre_yz`` (the bar's middle), ``bar_x`` and ``bar_radius`` (its axis, vertical,
    and radius), ``length`` (tip to tip) and ``stem_height`` (the stem's extent along the bar). A
    point is behind a horn when it lies within the bar's width (|y - y_c| < bar_radius), behind
    the bar (x > bar_x + bar_radius) and along that horn (between the stem and the tip); over
    the face when in front of the bar (x < bar_x - bar_radius) between the tips. A pass is a run
    of such points; its direction is the sign of y from the last point before it to the first
    after it."""
    pts = np.asarray(points, float)
    yc, zc = cleat["centre_yz"]
    xb, rb = cleat["bar_x"], cleat["bar_radius"]
    half, stem = cleat["length"] / 2, cleat["stem_height"] / 2
    y, z = pts[:, 1] - yc, pts[:, 2] - zc
    band = np.abs(y) < rb
    cls = np.full(len(pts), "", dtype=object)
    cls[band & (pts[:, 0] > xb + rb) & (z > stem) & (z < half)] = "T"
    cls[band & (pts[:, 0] > xb + rb) & (z < -stem) & (z > -half)] = "B"
    cls[band & (pts[:, 0] < xb - rb) & (np.abs(z) < half)] = "F"
    out, i = [], 0
    for c, run in itertools.groupby(cls):
        j = i + len(list(run))                 # this run is points i .. j - 1
        if c:
            before, after = y[max(i - 1, 0)], y[min(j, len(pts) - 1)]
            out.append(c + ("+" if after > before else "-"))
        i = j
    return out


def hitch_part(points: np.ndarray, grasp: np.ndarray) -> np.ndarray:
    """The part of a DLO centreline (n, 3) from its anchored end to the grasp point: the rope
    beyond the hand (its tail) is not part of the hitch."""
    pts = np.asarray(points, float)
    k = int(np.argmin(np.linalg.norm(pts - np.asarray(grasp, float), axis=1)))
    return pts[: k + 1]


def is_figure_eight(passes: list[str]) -> bool:
    """A cleat hitch's figure-eight: the DLO crosses the bar's face between a pass behind one
    horn and a pass behind the other (a turn round the base alone, behind both horns with no
    crossing, is not one)."""
    behind = [(k, p[0]) for k, p in enumerate(passes) if p[0] in "BT"]
    for (k0, h0), (k1, h1) in zip(behind[:-1], behind[1:], strict=True):
        if h0 != h1 and any(p[0] == "F" for p in passes[k0 + 1:k1]):
            return True
    return False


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
