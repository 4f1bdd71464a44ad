"""A BioTac's figures on calibration presses, the same way for a real sensor and the simulated one.

The figures of docs/sources.md, BioTac 3 were computed from a public recording of three real
fingers pressed by hand onto a force/torque sensor. ``finger_statistics`` computes each of them
from a press recording (stages/tactile/presses.py), so a lab's own presses and the simulated
presses of ``tactile.record_presses`` are read by one rule, and ``REAL`` holds the real fingers'
figures to set beside them. Definitions (where the source leaves a choice, the one made here):

- |F| is the reference force's magnitude, tared like the electrodes (per contact);
  "shear" is its component in the F/T sensor's x-y plane (the plate lies on the sensor's top).
- A "change" is a tared electrode: its count minus the contact's tare (the no-contact window
  before it, else the no-contact recording); slopes are least-squares slopes of the tared counts
  against |F| over the frames with 2 <= |F| <= 5 N (the tare removes the drift between contacts
  that raw counts carry; within one contact the two slopes are the same).
- Rest figures come from the finger's no-contact recording: per electrode, then the median over
  the 19.
"""

from __future__ import annotations

import numpy as np

#: The real fingers (docs/sources.md, BioTac 3), as (low, high) over the three fingers or the
#: stated range; "about" figures are given as stated.
REAL: dict[str, tuple[float, float]] = {
    "rest_baseline_min_counts": (2000.0, 2000.0),
    "rest_baseline_max_counts": (3300.0, 3300.0),
    "rest_noise_std_counts": (5.0, 5.9),
    "rest_noise_lag1": (0.46, 0.56),
    "rest_noise_diff_std_counts": (5.2, 5.7),
    "contact_diff_std_counts": (8.0, 10.0),
    "largest_change_2_5n_counts": (800.0, 1300.0),
    "mean_abs_change_2_5n_counts": (250.0, 350.0),
    "largest_change_5_10n_counts": (900.0, 1500.0),
    "steepest_slope_counts_per_n": (-367.0, -182.0),
    "sum_abs_slope_counts_per_n": (1109.0, 1988.0),
    "largest_rising_slope_counts_per_n": (-np.inf, 50.0),
    "shear_max_n": (4.0, 4.0),
    "shear_median_n": (1.0, 1.4),
    "raw_min_counts": (260.0, 260.0),
    "raw_max_counts": (3470.0, 3470.0),
}
#: The pretrained ICRA 2019 network on the same real presses (docs/sources.md, BioTac 3): median
#: 3-D direction error per finger, and the fitting half's mean direction as the baseline.
REAL_NETWORK: dict[str, tuple[float, float]] = {
    "median_deg": (10.6, 12.4),
    "baseline_median_deg": (16.0, 17.0),
}
#: What each figure is, for the report and docs/biotac-model.md.
LABELS = {
    "rest_baseline_min_counts": "lowest electrode baseline at rest (counts)",
    "rest_baseline_max_counts": "highest electrode baseline at rest (counts)",
    "rest_noise_std_counts": "rest noise, std (counts)",
    "rest_noise_lag1": "rest noise, lag-1 autocorrelation at 100 Hz",
    "rest_noise_diff_std_counts": "rest noise, sample-to-sample difference std (counts)",
    "contact_diff_std_counts": "in contact, sample-to-sample difference std (counts)",
    "largest_change_2_5n_counts": "largest change of an electrode, median over 2-5 N (counts)",
    "mean_abs_change_2_5n_counts": "mean |change| over the 19, median over 2-5 N (counts)",
    "largest_change_5_10n_counts": "largest change of an electrode, median over 5-10.5 N",
    "steepest_slope_counts_per_n": "steepest electrode's slope over 2-5 N (counts/N)",
    "sum_abs_slope_counts_per_n": "sum of |slope| over the 19, 2-5 N (counts/N)",
    "largest_rising_slope_counts_per_n": "largest rising slope (counts/N)",
    "shear_max_n": "largest shear (N)",
    "shear_median_n": "median shear in contact (N)",
    "raw_min_counts": "lowest raw value (counts)",
    "raw_max_counts": "highest raw value (counts)",
}
#: The tolerance the simulated sensor is held to: within x1.5 of the real figure's range.
FACTOR = 1.5


def within(value: float, real: tuple[float, float], factor: float = FACTOR) -> bool:
    """Whether ``value`` lies within ``factor`` of the real range on either side (a signed
    range, e.g. a falling slope, is widened the same way away from zero and toward it; a
    one-sided bound only on its side)."""
    lo, hi = real
    if not np.isfinite(value):
        return False

    def widen(x: float, up: bool) -> float:
        if not np.isfinite(x):
            return x
        grow = x >= 0 if up else x < 0
        return x * factor if grow else x / factor

    return widen(lo, up=False) <= value <= widen(hi, up=True)


def _lag1(x: np.ndarray) -> float:
    x = x - x.mean()
    d = float(x @ x)
    return float(x[:-1] @ x[1:] / d) if d > 0 else float("nan")


def rest_figures(no_contact: np.ndarray) -> dict[str, float]:
    """From a no-contact recording's electrodes (n, 19)."""
    x = np.asarray(no_contact, float)
    return {"rest_baseline_min_counts": float(np.median(x, axis=0).min()),
            "rest_baseline_max_counts": float(np.median(x, axis=0).max()),
            "rest_noise_std_counts": float(np.median(x.std(axis=0))),
            "rest_noise_lag1": float(np.median([_lag1(x[:, i]) for i in range(x.shape[1])])),
            "rest_noise_diff_std_counts": float(np.median(np.diff(x, axis=0).std(axis=0)))}


def press_figures(tared: np.ndarray, reference: np.ndarray, contact: np.ndarray
                  ) -> dict[str, float]:
    """From a finger's usable contact frames: tared electrodes (n, 19), the tared reference
    (n, 3) and each frame's contact id (frames in time order)."""
    e = np.asarray(tared, float)
    f = np.linalg.norm(reference, axis=1)
    out: dict[str, float] = {}
    same = contact[1:] == contact[:-1]
    d = np.diff(e, axis=0)[same]
    out["contact_diff_std_counts"] = float(np.median(d.std(axis=0))) if len(d) > 1 else np.nan
    low, high = (f >= 2.0) & (f <= 5.0), (f > 5.0) & (f <= 10.5)
    big = np.abs(e).max(axis=1)
    out["largest_change_2_5n_counts"] = float(np.median(big[low])) if low.any() else np.nan
    out["mean_abs_change_2_5n_counts"] = (float(np.median(np.abs(e[low]).mean(axis=1)))
                                          if low.any() else np.nan)
    out["largest_change_5_10n_counts"] = float(np.median(big[high])) if high.any() else np.nan
    if low.sum() >= 10 and np.ptp(f[low]) > 0:
        x = f[low] - f[low].mean()
        slopes = x @ (e[low] - e[low].mean(axis=0)) / (x @ x)
        out |= {"steepest_slope_counts_per_n": float(slopes.min()),
                "sum_abs_slope_counts_per_n": float(np.abs(slopes).sum()),
                "largest_rising_slope_counts_per_n": float(slopes.max())}
    else:
        out |= dict.fromkeys(("steepest_slope_counts_per_n", "sum_abs_slope_counts_per_n",
                              "largest_rising_slope_counts_per_n"), np.nan)
    shear = np.hypot(reference[:, 0], reference[:, 1])
    out["shear_max_n"] = float(shear.max()) if len(shear) else np.nan
    out["shear_median_n"] = float(np.median(shear)) if len(shear) else np.nan
    return out


def finger_statistics(raw: np.ndarray, no_contact: np.ndarray | None, tared: np.ndarray,
                      reference: np.ndarray, contact: np.ndarray) -> dict[str, float]:
    """Every figure of ``REAL`` for one finger (the rest figures are nan without a no-contact
    recording)."""
    out = (rest_figures(no_contact) if no_contact is not None and len(no_contact) > 2
           else dict.fromkeys(("rest_baseline_min_counts", "rest_baseline_max_counts",
                               "rest_noise_std_counts", "rest_noise_lag1",
                               "rest_noise_diff_std_counts"), np.nan))
    out |= press_figures(tared, reference, contact)
    out["raw_min_counts"] = float(np.min(raw))
    out["raw_max_counts"] = float(np.max(raw))
    return {k: out[k] for k in REAL}
