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
    """Cross-validated error rates, angular resolution, uncertainty and coverage: reads the
    predictions, calls the maths of stages/tactile/evaluation.py, writes the tables."""
    import numpy as np

    from stages.tactile import evaluation as ev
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
    if not np.array_equal(np.sort(mve["row"]), np.sort(cnn["row"])):
        raise MFMError(f"tactile.evaluate@{P}: tactile.mve@{P} and tactile.cnn@{P} predicted "
                       f"different images")
    us = np.arange(0.0, 30.0 + 1e-9, float(e["curve_step_deg"]))
    table_u = [float(u) for u in e["table_uncertainties_deg"]]
    confs = [float(c) for c in e["confidences"]]
    point = float(e["error_rate_point_deg"])

    # Table 3.1 and Figure 3.5, of the CNN and of the linear baseline on the same frames
    t31 = {}
    err = {}
    for prefix, pred in (("", cnn), ("linear_", lin)):
        err[prefix] = ev.abs_direction_error(pred["sin"], pred["cos"], pred["label_angle"])
        write_table(ctx.out / f"{prefix}error_rate_curve.parquet",
                    ev.error_rate_curves(err[prefix], pred["fold"], us))
        write_table(ctx.out / f"{prefix}by_direction.parquet",
                    ev.error_by_direction(err[prefix], pred["label_angle"], pred["fold"]))
        t31[prefix] = ev.table_3_1(err[prefix], pred["fold"], table_u)
        write_table(ctx.out / f"{prefix}table_3_1.parquet", t31[prefix])
    # Table 3.2: the MVE's variance around its own jointly trained mean (phase 3), and around
    # the primary CNN's estimate (3.3.4: "the estimated variance of the point estimate from
    # the primary NN"), both shown
    merr = ev.abs_direction_error(mve["sin"], mve["cos"], mve["label_angle"])
    t32 = ev.table_3_2(mve["sin"], mve["cos"], mve["var_sin"], mve["var_cos"], merr, mve["fold"],
                       confs)
    at = ev.reorder(mve["row"], cnn["row"])
    t32p = ev.table_3_2(cnn["sin"], cnn["cos"], mve["var_sin"][at], mve["var_cos"][at], err[""],
                        cnn["fold"], confs)
    write_table(ctx.out / "table_3_2_primary.parquet", t32p)
    write_table(ctx.out / "table_3_2.parquet", t32)
    # robustness slices: speed and grip force, joined from the trials table
    key = {(s, int(t)): i for i, (s, t) in enumerate(zip(trials["session_file"],
                                                          trials["trial_id"], strict=True))}
    ti = np.array([key[(s, int(t))] for s, t in zip(cnn["session_file"], cnn["trial_id"],
                                                     strict=True)])
    rob = ev.robustness(err[""], err["linear_"], trials["speed"][ti], trials["grip_force"][ti],
                        table_u, [float(g) for g in e["grip_slices_n"]])
    write_table(ctx.out / "robustness.parquet", rob)
    res10 = ev.uncertainty_at_error_rate(err[""], 0.10)
    res20 = ev.uncertainty_at_error_rate(err[""], 0.20)
    c90 = t32["c90"][-1] if "c90" in t32 else float("nan")
    ctx.metrics({
        "images": int(len(err[""])),
        "median_error_deg": float(np.median(err[""])),
        "table_3_1_average": {f"u{u:g}": t31[""][f"u{u:g}"][-1] for u in table_u},
        "uncertainty_at_10pct_error_deg": res10, "angular_resolution_at_10pct_deg": 2 * res10,
        "uncertainty_at_20pct_error_deg": res20, "angular_resolution_at_20pct_deg": 2 * res20,
        f"error_rate_at_{point:g}_deg".replace(".", "_"): float(ev.error_rate_at(err[""],
                                                                               point)[0]),
        "table_3_2_average": {k: v[-1] for k, v in t32.items() if k != "fold"},
        "table_3_2_primary_average": {k: v[-1] for k, v in t32p.items() if k != "fold"},
        "calibration_uncertainty_90pct_vs_10pct_error_deg": [c90, res10],
        "mve_median_error_deg": float(np.median(merr)),
        "linear_median_error_deg": float(np.median(err["linear_"])),
        "robustness_verdicts": ev.slice_verdicts(rob, err[""], cnn["fold"]),
        "linear_table_3_1_average": {f"u{u:g}": t31["linear_"][f"u{u:g}"][-1] for u in table_u},
    })
