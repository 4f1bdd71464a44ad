"""``tactile.evaluate@ch3``: Tables 3.1 and 3.2, Figure 3.5 data, calibration, robustness.

From the test-fold predictions of tactile.cnn (Table 3.1, Figure 3.5) and tactile.mve
(Table 3.2). Outputs:
  error_rate_curve.parquet  fold (-1 = all folds), u in degrees (0-30), error rate P(|err| > u)
  by_direction.parquet      fold (-1 = all), 10-degree bin of the label, mean |error| (3.5a)
  table_3_1.parquet         fold (-1 = average of folds), error rate at u = 5, 10, 15 degrees
  table_3_2.parquet         fold (-1 = average), MVE uncertainty at 80/90/95/99 % confidence and
                            the empirical coverage of each interval, around the MVE's own
                            jointly trained mean (its third training phase)
  table_3_2_primary.parquet the same with the MVE's variance around the primary CNN's estimate
                            (Table 3.1's), as 3.3.4 words it
  robustness.parquet        the Table 3.1 rates and median error by speed and by grip force,
                            the CNN's and (linear_*) the linear baseline's
  linear_*.parquet          the error-rate curve, by-direction errors and Table 3.1 of the
                            linear baseline (tactile.linear) on the same frames and folds
"""

from __future__ import annotations

from pipeline import MFMError, stage


@stage("tactile.evaluate", foreach=["ch3"],
       inputs=["tactile.cnn@{item}", "tactile.mve@{item}", "tactile.baseline@{item}",
               "tactile.linear@{item}"],
       params=["tactile.evaluate"],
       outputs=["error_rate_curve.parquet", "by_direction.parquet", "table_3_1.parquet",
                "table_3_2.parquet", "robustness.parquet", "linear_error_rate_curve.parquet",
                "linear_by_direction.parquet", "linear_table_3_1.parquet",
                "table_3_2_primary.parquet"])
def evaluate(ctx) -> None:
    """Cross-validated error rates, angular resolution, uncertainty and coverage."""
    import numpy as np

    from stages.tactile.cnn import (
        angle_error_deg,
        error_by_direction,
        error_rate_at,
        error_rate_curves,
        to_angle,
        uncertainty_at_error_rate,
        uncertainty_deg,
    )
    from stages.tactile.steps.io import read_table, write_table

    P = ctx.item
    e = ctx.params.table("tactile.evaluate")
    cnn = read_table(ctx.input(f"tactile.cnn@{P}", "predictions.parquet"))
    mve = read_table(ctx.input(f"tactile.mve@{P}", "predictions.parquet"))
    lin = read_table(ctx.input(f"tactile.linear@{P}", "predictions.parquet"))
    trials = read_table(ctx.input(f"tactile.baseline@{P}", "trials.parquet"))
    if not np.array_equal(lin["row"], cnn["row"]):
        raise MFMError(f"tactile.evaluate@{P}: tactile.linear@{P} predicted other frames "
                       f"than tactile.cnn@{P} ({len(lin['row'])} against {len(cnn['row'])}); "
                       f"both must come from the same selection and image settings")
    folds = sorted(set(cnn["fold"].tolist()))
    us = np.arange(0.0, 30.0 + 1e-9, float(e["curve_step_deg"]))
    table_u = [float(u) for u in e["table_uncertainties_deg"]]

    def angular(pred: dict, prefix: str) -> tuple[np.ndarray, dict]:
        """|error| per frame; writes the error-rate curve, by-direction table, Table 3.1."""
        est = to_angle(np.stack([pred["sin"], pred["cos"]], axis=1))
        err = np.abs(angle_error_deg(est, pred["label_angle"]))
        write_table(ctx.out / f"{prefix}error_rate_curve.parquet",
                    error_rate_curves(err, pred["fold"], us))
        write_table(ctx.out / f"{prefix}by_direction.parquet",
                    error_by_direction(err, pred["label_angle"], pred["fold"]))
        t31 = {"fold": [], **{f"u{u:g}": [] for u in table_u}}
        per_fold = []
        for f in folds:
            r = error_rate_at(err[pred["fold"] == f], np.array(table_u))
            per_fold.append(r)
            t31["fold"].append(f + 1)
            for u, v in zip(table_u, r, strict=True):
                t31[f"u{u:g}"].append(float(v))
        t31["fold"].append(-1)
        for k, u in enumerate(table_u):
            t31[f"u{u:g}"].append(float(np.mean([p[k] for p in per_fold])))
        write_table(ctx.out / f"{prefix}table_3_1.parquet", t31)
        return err, t31

    err, t31 = angular(cnn, "")
    lin_err, lin_t31 = angular(lin, "linear_")
    # Table 3.2: the MVE's variance around its own jointly trained mean (phase 3), and around
    # the primary CNN's estimate (3.3.4: "the estimated variance of the point estimate from
    # the primary NN"), both shown
    confs = [float(c) for c in e["confidences"]]

    def table_3_2(sin, cos, var_sin, var_cos, abs_err, fold) -> dict:
        t32 = {"fold": [], **{f"c{int(round(c * 100))}": [] for c in confs},
               **{f"coverage{int(round(c * 100))}": [] for c in confs}}
        unc = {c: uncertainty_deg(sin, cos, var_sin, var_cos, c) for c in confs}
        for f in [*folds, -1]:
            t32["fold"].append(f + 1 if f >= 0 else -1)
            for c in confs:
                groups = [fold == f] if f >= 0 else [fold == g for g in folds]
                t32[f"c{int(round(c * 100))}"].append(
                    float(np.mean([unc[c][m].mean() for m in groups])))
                t32[f"coverage{int(round(c * 100))}"].append(
                    float(np.mean([(abs_err[m] <= unc[c][m]).mean() for m in groups])))
        return t32

    mest = np.stack([mve["sin"], mve["cos"]], axis=1)
    merr = np.abs(angle_error_deg(to_angle(mest), mve["label_angle"]))
    t32 = table_3_2(mve["sin"], mve["cos"], mve["var_sin"], mve["var_cos"], merr, mve["fold"])
    if not np.array_equal(np.sort(mve["row"]), np.sort(cnn["row"])):
        raise MFMError(f"tactile.evaluate@{P}: tactile.mve@{P} and tactile.cnn@{P} predicted "
                       f"different images")
    at = np.argsort(mve["row"])[np.argsort(np.argsort(cnn["row"]))]  # mve rows in cnn order
    t32p = table_3_2(cnn["sin"], cnn["cos"], mve["var_sin"][at], mve["var_cos"][at], err,
                     cnn["fold"])
    write_table(ctx.out / "table_3_2_primary.parquet", t32p)
    write_table(ctx.out / "table_3_2.parquet", t32)
    # robustness slices: speed and grip force, joined from the trials table
    key = {(s, int(t)): i for i, (s, t) in enumerate(zip(trials["session_file"],
                                                          trials["trial_id"], strict=True))}
    ti = np.array([key[(s, int(t))] for s, t in zip(cnn["session_file"], cnn["trial_id"],
                                                     strict=True)])
    speed = trials["speed"][ti]
    grip = trials["grip_force"][ti]
    rob = {"slice": [], "value": [], "images": [], "median_error_deg": [],
           **{f"u{u:g}": [] for u in table_u}, "linear_median_error_deg": [],
           **{f"linear_u{u:g}": [] for u in table_u}}
    edges = [float(g) for g in e["grip_slices_n"]]
    slices = [("speed_m_s", float(v), speed == v) for v in sorted(set(speed.tolist()))]
    slices += [("grip_force_n_from", lo, (grip >= lo) & (grip < hi))
               for lo, hi in zip(edges[:-1], edges[1:], strict=True)]
    for name, v, m in slices:
        if not m.any():
            continue
        rob["slice"].append(name)
        rob["value"].append(v)
        rob["images"].append(int(m.sum()))
        rob["median_error_deg"].append(float(np.median(err[m])))
        rob["linear_median_error_deg"].append(float(np.median(lin_err[m])))
        for u, r in zip(table_u, error_rate_at(err[m], np.array(table_u)), strict=True):
            rob[f"u{u:g}"].append(float(r))
        for u, r in zip(table_u, error_rate_at(lin_err[m], np.array(table_u)), strict=True):
            rob[f"linear_u{u:g}"].append(float(r))
    write_table(ctx.out / "robustness.parquet", rob)
    # 3.4.3's verdict ("no meaningful impact"), measured against how much the median error
    # moves between folds anyway: a slice matters when its median differs from the overall
    # median by more than twice the folds' standard deviation of the median
    spread = float(np.std([np.median(err[cnn["fold"] == f]) for f in folds], ddof=1)) \
        if len(folds) > 1 else float("nan")
    overall = float(np.median(err))
    verdicts = {}
    for name in dict.fromkeys(rob["slice"]):
        meds = [m for s, m in zip(rob["slice"], rob["median_error_deg"], strict=True) if s == name]
        diff = max(abs(m - overall) for m in meds)
        verdicts[name] = {"max_abs_diff_deg": diff, "fold_spread_deg": spread,
                          "verdict": "no meaningful impact" if diff <= 2 * spread
                          else "an impact beyond the fold-to-fold spread"}
    res10 = uncertainty_at_error_rate(err, 0.10)
    res20 = uncertainty_at_error_rate(err, 0.20)
    c90 = t32["c90"][-1] if "c90" in t32 else float("nan")
    ctx.metrics({
        "images": int(len(err)),
        "median_error_deg": float(np.median(err)),
        "table_3_1_average": {f"u{u:g}": t31[f"u{u:g}"][-1] for u in table_u},
        "uncertainty_at_10pct_error_deg": res10, "angular_resolution_at_10pct_deg": 2 * res10,
        "uncertainty_at_20pct_error_deg": res20, "angular_resolution_at_20pct_deg": 2 * res20,
        "error_rate_at_7_5_deg": float(error_rate_at(err, 7.5)[0]),
        "table_3_2_average": {k: v[-1] for k, v in t32.items() if k != "fold"},
        "table_3_2_primary_average": {k: v[-1] for k, v in t32p.items() if k != "fold"},
        "calibration_uncertainty_90pct_vs_10pct_error_deg": [c90, res10],
        "mve_median_error_deg": float(np.median(merr)),
        "linear_median_error_deg": float(np.median(lin_err)),
        "robustness_verdicts": verdicts,
        "linear_table_3_1_average": {f"u{u:g}": lin_t31[f"u{u:g}"][-1] for u in table_u},
    })
