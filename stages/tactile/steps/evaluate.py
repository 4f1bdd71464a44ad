"""``tactile.evaluate@ch3``: Tables 3.1 and 3.2, Figure 3.5 data, calibration, robustness.

From the test-fold predictions of tactile.cnn (Table 3.1, Figure 3.5) and tactile.mve
(Table 3.2). Outputs:
  error_rate_curve.parquet  fold (-1 = all folds), u in degrees (0-30), error rate P(|err| > u)
  by_direction.parquet      fold (-1 = all), 10-degree bin of the label, mean |error| (3.5a)
  table_3_1.parquet         fold (-1 = average of folds), error rate at u = 5, 10, 15 degrees
  table_3_2.parquet         fold (-1 = average), MVE uncertainty at 80/90/95/99 % confidence and
                            the empirical coverage of each interval
  robustness.parquet        the Table 3.1 rates and median error by speed and by grip force
"""

from __future__ import annotations

from pipeline import stage


@stage("tactile.evaluate", foreach=["ch3"],
       inputs=["tactile.cnn@{item}", "tactile.mve@{item}", "tactile.baseline@{item}"],
       params=["tactile.evaluate"],
       outputs=["error_rate_curve.parquet", "by_direction.parquet", "table_3_1.parquet",
                "table_3_2.parquet", "robustness.parquet"])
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
    trials = read_table(ctx.input(f"tactile.baseline@{P}", "trials.parquet"))
    est = to_angle(np.stack([cnn["sin"], cnn["cos"]], axis=1))
    err = np.abs(angle_error_deg(est, cnn["label_angle"]))
    folds = sorted(set(cnn["fold"].tolist()))
    us = np.arange(0.0, 30.0 + 1e-9, float(e["curve_step_deg"]))
    write_table(ctx.out / "error_rate_curve.parquet", error_rate_curves(err, cnn["fold"], us))
    by_dir = error_by_direction(err, cnn["label_angle"], cnn["fold"])
    write_table(ctx.out / "by_direction.parquet", by_dir)
    table_u = [float(u) for u in e["table_uncertainties_deg"]]
    t31 = {"fold": [], **{f"u{u:g}": [] for u in table_u}}
    per_fold = []
    for f in folds:
        r = error_rate_at(err[cnn["fold"] == f], np.array(table_u))
        per_fold.append(r)
        t31["fold"].append(f + 1)
        for u, v in zip(table_u, r, strict=True):
            t31[f"u{u:g}"].append(float(v))
    t31["fold"].append(-1)
    for k, u in enumerate(table_u):
        t31[f"u{u:g}"].append(float(np.mean([p[k] for p in per_fold])))
    write_table(ctx.out / "table_3_1.parquet", t31)
    # Table 3.2 from the MVE networks' own (joint-trained) mean and variance
    mest = np.stack([mve["sin"], mve["cos"]], axis=1)
    merr = np.abs(angle_error_deg(to_angle(mest), mve["label_angle"]))
    confs = [float(c) for c in e["confidences"]]
    t32 = {"fold": [], **{f"c{int(round(c * 100))}": [] for c in confs},
           **{f"coverage{int(round(c * 100))}": [] for c in confs}}
    unc = {c: uncertainty_deg(mve["sin"], mve["cos"], mve["var_sin"], mve["var_cos"], c)
           for c in confs}
    for f in [*folds, -1]:
        m = mve["fold"] == f if f >= 0 else np.ones(len(merr), bool)
        t32["fold"].append(f + 1 if f >= 0 else -1)
        for c in confs:
            if f >= 0:
                t32[f"c{int(round(c * 100))}"].append(float(unc[c][m].mean()))
                t32[f"coverage{int(round(c * 100))}"].append(float((merr[m] <= unc[c][m]).mean()))
            else:
                vals = [float(unc[c][mve["fold"] == g].mean()) for g in folds]
                cov = [float((merr[mve["fold"] == g] <= unc[c][mve["fold"] == g]).mean())
                       for g in folds]
                t32[f"c{int(round(c * 100))}"].append(float(np.mean(vals)))
                t32[f"coverage{int(round(c * 100))}"].append(float(np.mean(cov)))
    write_table(ctx.out / "table_3_2.parquet", t32)
    # robustness slices: speed and grip force, joined from the trials table
    key = {(s, int(t)): i for i, (s, t) in enumerate(zip(trials["session_file"],
                                                          trials["trial_id"], strict=True))}
    ti = np.array([key[(s, int(t))] for s, t in zip(cnn["session_file"], cnn["trial_id"],
                                                     strict=True)])
    speed = trials["speed"][ti]
    grip = trials["grip_force"][ti]
    rob = {"slice": [], "value": [], "images": [], "median_error_deg": [],
           **{f"u{u:g}": [] for u in table_u}}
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
        for u, r in zip(table_u, error_rate_at(err[m], np.array(table_u)), strict=True):
            rob[f"u{u:g}"].append(float(r))
    write_table(ctx.out / "robustness.parquet", rob)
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
        "calibration_uncertainty_90pct_vs_10pct_error_deg": [c90, res10],
        "mve_median_error_deg": float(np.median(merr)),
    })
