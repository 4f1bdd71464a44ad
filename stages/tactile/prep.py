"""Baseline subtraction, labels from shear forces, undersampling and folds (Chapters 2-3).

Plain functions on arrays: the stage modules in stages/tactile/steps/ read and write files
around them; a real-time estimator can call :func:`subtract_baseline` on a live stream.
"""

from __future__ import annotations

import math

import numpy as np


def baseline_window(times_ns: np.ndarray, start_ns: int, end_ns: int) -> np.ndarray:
    """Boolean mask of the frames with start <= t < end."""
    return (times_ns >= start_ns) & (times_ns < end_ns)


def baseline_stats(values: np.ndarray) -> tuple[np.ndarray, float]:
    """(mean per channel, largest per-channel standard deviation) of baseline frames."""
    v = values.reshape(len(values), -1).astype(np.float64)
    return v.mean(axis=0).reshape(values.shape[1:]), float(v.std(axis=0).max())


def subtract_baseline(values: np.ndarray, baseline: np.ndarray) -> np.ndarray:
    """Changes from the baseline, float32 (per electrode, per sensor)."""
    return (values.astype(np.float64) - baseline).astype(np.float32)


def shear_angle(delta_fx: np.ndarray, delta_fy: np.ndarray) -> np.ndarray:
    """Eq. 3.1 with the four-quadrant arctangent, in [0, 2 pi): the direction of the change in
    shear along the distoproximal (x) and radioulnar (y) axes."""
    return np.mod(np.arctan2(delta_fy, delta_fx), 2 * math.pi)


def object_angle(gripper_angle: np.ndarray) -> np.ndarray:
    """The data move the gripper against a fixed object; the labels describe the handheld
    object moving against a fixed gripper: the opposite direction (+180 degrees)."""
    return np.mod(gripper_angle + math.pi, 2 * math.pi)


def wrap(a: np.ndarray) -> np.ndarray:
    """Radians to [-pi, pi)."""
    return np.mod(np.asarray(a) + math.pi, 2 * math.pi) - math.pi


def angle_bins(angles: np.ndarray, n_bins: int) -> np.ndarray:
    """Bin index of each angle (rad, [0, 2 pi)) in ``n_bins`` equal sectors from 0."""
    return np.minimum((np.mod(angles, 2 * math.pi) / (2 * math.pi) * n_bins).astype(int),
                      n_bins - 1)


def undersample(bins: np.ndarray, n_bins: int, target: int, rng: np.random.Generator
                ) -> np.ndarray:
    """Indices of a subset with the same count in every bin: as many as the emptiest bin has,
    and no more than ``target / n_bins`` per bin. Sorted, seeded by ``rng``."""
    counts = np.bincount(bins, minlength=n_bins)
    per_bin = int(min(counts.min(), target // n_bins))
    keep = []
    for b in range(n_bins):
        members = np.nonzero(bins == b)[0]
        keep.append(rng.choice(members, size=per_bin, replace=False))
    return np.sort(np.concatenate(keep)) if keep else np.zeros(0, int)


def stratified_folds(bins: np.ndarray, n_folds: int, rng: np.random.Generator) -> np.ndarray:
    """A fold per item: within each bin the items are shuffled and dealt out in turn, so every
    fold gets the same share of every bin (each test fold is 1/n_folds of the data)."""
    folds = np.empty(len(bins), dtype=np.int64)
    start = 0
    for b in np.unique(bins):
        members = rng.permutation(np.nonzero(bins == b)[0])
        folds[members] = (np.arange(len(members)) + start) % n_folds
        start += len(members)  # carry the deal on, so fold sizes stay within one of each other
    return folds
