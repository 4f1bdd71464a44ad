"""Chapter 3's evaluation maths, as pure numpy functions (no torch, no files): the angular
metrics (Figure 3.5), Table 3.1's error rates, eq. 3.4's uncertainty and Table 3.2's intervals
and coverage, the robustness slices of 3.4.3 and their verdict.

The stage tactile.evaluate only reads the predictions, calls these and writes the tables; a lab
evaluating its own network's predictions calls them the same way. Angles are radians unless a
name says ``_deg``; an ``err`` is an absolute angular error in degrees, one per frame; a ``fold``
array holds each frame's test fold (0-based), and the tables write fold f as f + 1 and the
average (or all folds) as -1.
"""

from __future__ import annotations

import math

import numpy as np

# -- angles --------------------------------------------------------------------------------------


def direction_targets(angle: np.ndarray) -> np.ndarray:
    """(sin, cos) labels of angles (rad), float32 (n, 2)."""
    return np.stack([np.sin(angle), np.cos(angle)], axis=1).astype(np.float32)


def to_angle(sin_cos: np.ndarray) -> np.ndarray:
    return np.mod(np.arctan2(sin_cos[:, 0], sin_cos[:, 1]), 2 * math.pi)


def angle_error_deg(estimate: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Signed angular error with wrap-around, degrees in [-180, 180)."""
    d = np.asarray(estimate) - np.asarray(truth)
    return np.degrees(np.arctan2(np.sin(d), np.cos(d)))


def abs_direction_error(sin: np.ndarray, cos: np.ndarray, label_angle: np.ndarray) -> np.ndarray:
    """|error| in degrees of (sin, cos) estimates against their label angles."""
    return np.abs(angle_error_deg(to_angle(np.stack([sin, cos], axis=1)), label_angle))


# -- uncertainty (eq. 3.4) and error rates (Table 3.1, Figure 3.5) --------------------------------


def z_value(confidence: float) -> float:
    """z_{1 - alpha/2} for a two-sided interval at ``confidence`` = 1 - alpha."""
    from statistics import NormalDist

    return NormalDist().inv_cdf(0.5 + confidence / 2.0)


def uncertainty_deg(sin: np.ndarray, cos: np.ndarray, var_sin: np.ndarray, var_cos: np.ndarray,
                    confidence: float) -> np.ndarray:
    """Eq. 3.4: bounds sin +- z sigma_sin and cos +- z sigma_cos; the four angles of the bound
    combinations; the largest offset from the point estimate, in degrees."""
    z = z_value(confidence)
    theta = np.arctan2(sin, cos)
    ds, dc = z * np.sqrt(var_sin), z * np.sqrt(var_cos)
    worst = np.zeros_like(theta)
    for s in (sin - ds, sin + ds):
        for c in (cos - dc, cos + dc):
            worst = np.maximum(worst, np.abs(angle_error_deg(np.arctan2(s, c), theta)))
    return worst


def error_rate_at(abs_err_deg: np.ndarray, uncertainty_deg: float | np.ndarray) -> np.ndarray:
    """Fraction of estimates whose absolute error exceeds the uncertainty u: P(|err| > u)."""
    u = np.atleast_1d(uncertainty_deg)
    return (np.asarray(abs_err_deg)[None, :] > u[:, None]).mean(axis=1)


def uncertainty_at_error_rate(abs_err_deg: np.ndarray, rate: float) -> float:
    """The smallest u with error_rate_at(u) <= rate: at most rate * n errors exceed it."""
    e = np.sort(np.asarray(abs_err_deg))
    k = int(np.floor(rate * len(e) + 1e-9))  # how many may exceed u
    return float(e[len(e) - k - 1]) if k < len(e) else 0.0


def error_rate_curves(abs_err_deg: np.ndarray, folds: np.ndarray, us: np.ndarray) -> dict:
    """Figure 3.5b's table: error_rate_at(u) for each fold and for all folds (fold -1)."""
    out: dict[str, list] = {"fold": [], "u_deg": [], "error_rate": []}
    for f in [*sorted(set(np.asarray(folds).tolist())), -1]:
        m = folds == f if f >= 0 else np.ones(len(abs_err_deg), bool)
        out["fold"] += [f] * len(us)
        out["u_deg"] += np.asarray(us).tolist()
        out["error_rate"] += error_rate_at(abs_err_deg[m], us).tolist()
    return out


def error_by_direction(abs_err_deg: np.ndarray, label_angle: np.ndarray, folds: np.ndarray,
                       bin_deg: float = 10.0) -> dict:
    """Figure 3.5a's table: mean |error| per stimulus-direction bin, per fold and all (-1)."""
    n_bins = int(round(360.0 / bin_deg))
    bins = (np.degrees(label_angle) // bin_deg).astype(int) % n_bins
    out: dict[str, list] = {"fold": [], "direction_deg": [], "mean_abs_error_deg": []}
    for f in [*sorted(set(np.asarray(folds).tolist())), -1]:
        m = folds == f if f >= 0 else np.ones(len(abs_err_deg), bool)
        for b in range(n_bins):
            mb = m & (bins == b)
            out["fold"].append(f)
            out["direction_deg"].append(b * bin_deg + bin_deg / 2)
            out["mean_abs_error_deg"].append(float(abs_err_deg[mb].mean()) if mb.any()
                                             else float("nan"))
    return out


# -- the tables of tactile.evaluate ---------------------------------------------------------------


def table_3_1(err: np.ndarray, fold: np.ndarray, us_deg: list[float]) -> dict:
    """Table 3.1: P(|err| > u) at each u, per fold and (fold -1) the average of the folds'."""
    folds = sorted(set(np.asarray(fold).tolist()))
    table: dict[str, list] = {"fold": [], **{f"u{u:g}": [] for u in us_deg}}
    per_fold = []
    for f in folds:
        r = error_rate_at(err[fold == f], np.array(us_deg))
        per_fold.append(r)
        table["fold"].append(f + 1)
        for u, v in zip(us_deg, r, strict=True):
            table[f"u{u:g}"].append(float(v))
    table["fold"].append(-1)
    for k, u in enumerate(us_deg):
        table[f"u{u:g}"].append(float(np.mean([p[k] for p in per_fold])))
    return table


def table_3_2(sin: np.ndarray, cos: np.ndarray, var_sin: np.ndarray, var_cos: np.ndarray,
              err: np.ndarray, fold: np.ndarray, confidences: list[float]) -> dict:
    """Table 3.2: eq. 3.4's uncertainty (``c<percent>``, the mean over frames) and how often the
    error lies inside it (``coverage<percent>``), per fold and (-1) the average of the folds'.
    (sin, cos) is the point estimate the interval is drawn round, var_* the MVE's variances."""
    folds = sorted(set(np.asarray(fold).tolist()))
    table: dict[str, list] = {"fold": [], **{f"c{int(round(c * 100))}": [] for c in confidences},
                              **{f"coverage{int(round(c * 100))}": [] for c in confidences}}
    unc = {c: uncertainty_deg(sin, cos, var_sin, var_cos, c) for c in confidences}
    for f in [*folds, -1]:
        table["fold"].append(f + 1 if f >= 0 else -1)
        for c in confidences:
            groups = [fold == f] if f >= 0 else [fold == g for g in folds]
            table[f"c{int(round(c * 100))}"].append(
                float(np.mean([unc[c][m].mean() for m in groups])))
            table[f"coverage{int(round(c * 100))}"].append(
                float(np.mean([(err[m] <= unc[c][m]).mean() for m in groups])))
    return table


def reorder(rows: np.ndarray, like: np.ndarray) -> np.ndarray:
    """Indices that put the frames numbered ``rows`` in the order of ``like`` (the same set of
    frame numbers, each once): ``x[reorder(rows, like)]`` lines x up with ``like``."""
    return np.argsort(rows)[np.argsort(np.argsort(like))]


def robustness(err: np.ndarray, baseline_err: np.ndarray, speed: np.ndarray, grip: np.ndarray,
               us_deg: list[float], grip_edges_n: list[float]) -> dict:
    """3.4.3's slices: per speed and per grip-force band [lo, hi), the frames, the median error
    and Table 3.1's rates, of the model (``err``) and (``linear_*``) the baseline on the same
    frames. Empty slices are left out."""
    rob: dict[str, list] = {"slice": [], "value": [], "images": [], "median_error_deg": [],
                            **{f"u{u:g}": [] for u in us_deg}, "linear_median_error_deg": [],
                            **{f"linear_u{u:g}": [] for u in us_deg}}
    slices = [("speed_m_s", float(v), speed == v) for v in sorted(set(speed.tolist()))]
    slices += [("grip_force_n_from", lo, (grip >= lo) & (grip < hi))
               for lo, hi in zip(grip_edges_n[:-1], grip_edges_n[1:], strict=True)]
    for name, v, m in slices:
        if not m.any():
            continue
        rob["slice"].append(name)
        rob["value"].append(v)
        rob["images"].append(int(m.sum()))
        rob["median_error_deg"].append(float(np.median(err[m])))
        rob["linear_median_error_deg"].append(float(np.median(baseline_err[m])))
        for u, r in zip(us_deg, error_rate_at(err[m], np.array(us_deg)), strict=True):
            rob[f"u{u:g}"].append(float(r))
        for u, r in zip(us_deg, error_rate_at(baseline_err[m], np.array(us_deg)), strict=True):
            rob[f"linear_u{u:g}"].append(float(r))
    return rob


def slice_verdicts(rob: dict, err: np.ndarray, fold: np.ndarray) -> dict:
    """3.4.3's verdict ("no meaningful impact"), measured against how much the median error
    moves between folds anyway: a kind of slice matters when one of its medians differs from
    the overall median by more than twice the folds' standard deviation of the median."""
    folds = sorted(set(np.asarray(fold).tolist()))
    spread = float(np.std([np.median(err[fold == f]) for f in folds], ddof=1)) \
        if len(folds) > 1 else float("nan")
    overall = float(np.median(err))
    verdicts = {}
    for name in dict.fromkeys(rob["slice"]):
        meds = [m for s, m in zip(rob["slice"], rob["median_error_deg"], strict=True) if s == name]
        diff = max(abs(m - overall) for m in meds)
        verdicts[name] = {"max_abs_diff_deg": diff, "fold_spread_deg": spread,
                          "verdict": "no meaningful impact" if diff <= 2 * spread
                          else "an impact beyond the fold-to-fold spread"}
    return verdicts


def by_model(parts: list[tuple[str, dict]]) -> dict:
    """Tables of several models (each a dict of equal-length columns) as one, with a ``model``
    column in front: the long form the benchmark's curves and by-direction errors are kept in."""
    out: dict[str, list] = {"model": []}
    for name, part in parts:
        out["model"] += [name] * len(next(iter(part.values())))
        for k, v in part.items():
            out.setdefault(k, []).extend(v)
    return out
