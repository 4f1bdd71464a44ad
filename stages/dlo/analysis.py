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


def tension_deficit(t: np.ndarray, f: np.ndarray, grasp: np.ndarray, controller: str,
                    kp: float, f_star: float, f_ref: np.ndarray | None = None,
                    v_ref: np.ndarray | None = None, free_length: float | None = None
                    ) -> dict:
    """Where a proportional tension loop's mean force error comes from (docs/dlo.md, "Why the
    post runs hold the tension low"), each term in N, means over the samples given.

    A proportional loop moves the hand only from an error, so every steady motion the task needs
    costs a steady error. With f_hat the measured pull's direction and v_out = -v . f_hat the
    hand's speed away from where the DLO pulls (a hand circling a post against a pull that
    trails behind it, toward where the DLO leaves the post, moves away from the pull without
    changing the DLO's length; a DLO whose free length shrinks draws the hand in, v_out < 0):

    - FT (u = k_P (f - f*)): along f_hat, |f| - f* . f_hat = -v_out / k_P, so
      |f| - f* = f* (cos delta - 1) - v_out / k_P, delta the offset angle. ``lag_n`` is the
      first term, ``outward_n`` the second; ``a_priori_lag_n`` the first from the gain and the
      reference alone: the hand circles at v_t = L0 |d f_hat*/dt| (the reference's own turn
      rate times the free length), which needs a tangential error f* sin delta = v_t / k_P,
      so the term is f* (sqrt(1 - (v_t / (k_P f*))^2) - 1).
    - FVT (the hand moves at x* along x_hat* - u_f f_hat, u_f = k_P (f* - |f|)): along f_hat,
      v_out = x* (u_f - x_hat* . f_hat) / n, n ~ 1, so |f| - f* = -(x_hat* . f_hat) / k_P
      - v_out / (x* k_P). ``direction_n`` is the first term (the desired velocity pointing
      toward where the DLO pulls: an open-loop circle off the post's axis), ``outward_n`` the
      second.

    ``predicted_n`` is the sum of the terms, ``measured_n`` the mean of |f| - f*; the D term and
    the force filter are left out (zero mean in a steady run). ``grasp`` (n, 3): the hand's
    position in the frame of ``f``; the hand's velocity is its central difference."""
    t, f, grasp = (np.asarray(a, float) for a in (t, f, grasp))
    mag = np.linalg.norm(f, axis=1)
    f_hat = f / np.maximum(mag, 1e-12)[:, None]
    v = np.gradient(grasp, t, axis=0)
    v_out = -(v * f_hat).sum(axis=1)
    out = {"controller": controller, "measured_n": float((mag - f_star).mean()),
           "v_out_mm_s": float(1e3 * v_out.mean())}
    ref = {"FT": ("f_ref", f_ref), "FVT": ("v_ref", v_ref)}.get(controller)
    if ref is not None and (ref[1] is None or not np.isfinite(ref[1]).all()
                            or not np.linalg.norm(ref[1], axis=1).all()):
        raise ValueError(f"{controller}: {ref[0]} must be given, finite and non-zero on every "
                         "sample (select the active steps first)")
    if controller == "FT":
        r_hat = f_ref / np.linalg.norm(f_ref, axis=1, keepdims=True)
        lag = float((f_star * ((f_hat * r_hat).sum(axis=1) - 1.0)).mean())
        terms = {"lag_n": lag, "outward_n": float((-v_out / kp).mean())}
        if free_length is not None:
            v_t = free_length * np.linalg.norm(np.gradient(r_hat, t, axis=0), axis=1)
            s = np.clip(v_t / (kp * f_star), 0.0, 1.0)
            terms["a_priori_lag_n"] = float((f_star * (np.sqrt(1.0 - s**2) - 1.0)).mean())
            terms["v_t_mm_s"] = float(1e3 * v_t.mean())
    elif controller == "FVT":
        speed = np.linalg.norm(v_ref, axis=1)
        x_hat = v_ref / speed[:, None]
        terms = {"direction_n": float((-(x_hat * f_hat).sum(axis=1) / kp).mean()),
                 "outward_n": float((-v_out / (speed * kp)).mean())}
    else:
        raise ValueError(f"controller {controller!r}: expected 'FT' or 'FVT'")
    out.update(terms)
    out["predicted_n"] = terms.get("lag_n", 0.0) + terms.get("direction_n", 0.0) \
        + terms["outward_n"]
    return out
