"""Controller-log analysis (Table 4.1, Figures 4.8-4.12): plain functions on arrays.

Error in force magnitude = |f| - f* (N; positive when the DLO is too taut). Offset angle of the
3-D force vector = the angle between measured and reference force vectors (degrees). The 95 %
rise time of a step: from the step's onset t0 to the first time the force magnitude reaches
f0 + 0.95 (f* - f0), f0 being the magnitude at the onset.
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
