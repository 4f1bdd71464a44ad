"""Chapter 3 in the report: the CNN and MVE (Tables 3.1/3.2, Figures 3.2-3.5), the counts,
the benchmark."""

from __future__ import annotations

from pathlib import Path

from stages.report.model import (
    Report,
    Table,
    bench,
    compare,
    fmt,
    read_json,
    read_table,
)


def chapter3(ctx, rep: Report, pub: dict, out: Path) -> None:
    ev = ctx.input("tactile.evaluate@ch3")
    m = read_json(ev / "metrics.json")
    body = rep.section("Chapter 3: CNN direction regression and MVE uncertainty (5-fold CV)")
    _table_3_1(rep, body, pub, ev, m)
    _table_3_2(rep, body, pub, ev)
    _summary(ctx, rep, body, pub, m)
    _counts(ctx, rep, body, pub["ch3_counts"])
    _image_window(ctx, rep, body)
    _robustness(rep, body, pub, ev, m)
    _benchmark(ctx, rep, body, pub, m)
    _figures(ctx, body, ev, out)


def _table_3_1(rep: Report, body: list, pub: dict, ev: Path, m: dict) -> None:
    """Table 3.1 by fold beside the published one, the linear baseline's average row."""
    t31 = read_table(ev / "table_3_1.parquet")
    p31 = pub["table_3_1"]
    t = Table("table_3_1", p31["source"], ["fold", "5 deg", "10 deg", "15 deg",
                                            "published 5 / 10 / 15"])
    for i, fold in enumerate(t31["fold"]):
        row = [float(t31[c][i]) for c in ("u5", "u10", "u15")]
        pubrow = p31["average"] if fold == -1 else p31["folds"][int(fold) - 1]
        t.add("average" if fold == -1 else str(int(fold)), *(fmt(x, 2, True) for x in row),
              " / ".join(fmt(x, 2, True) for x in pubrow))
        rep.numbers.setdefault("table_3_1", {})[
            "average" if fold == -1 else f"fold {int(fold)}"] = {"ours": row, "published": pubrow}
    lin = read_table(ev / "linear_table_3_1.parquet")
    lin_avg = [float(lin[c][list(lin["fold"]).index(-1)]) for c in ("u5", "u10", "u15")]
    t.add("linear baseline, average", *(fmt(x, 2, True) for x in lin_avg), "-")
    rep.numbers["table_3_1"]["linear baseline average"] = lin_avg
    body.append(("table", t))
    avg = [float(t31[c][list(t31["fold"]).index(-1)]) for c in ("u5", "u10", "u15")]
    body.append(("text", f"Reading: at 10 deg our average error rate is {fmt(avg[1], 2, True)} "
                 f"against the published {fmt(p31['average'][1], 2, True)} (difference "
                 f"{fmt(avg[1] - p31['average'][1], 2, True)}); at 5 deg "
                 f"{fmt(avg[0], 2, True)} against {fmt(p31['average'][0], 2, True)}."))
    body.append(("text", "The linear baseline (tactile.linear): least squares from the same "
                 "frames' electrode changes (the CNN's sensor) plus a constant to (sin, cos), "
                 "per fold as the CNN; its median error "
                 f"{fmt(float(m['linear_median_error_deg']), 1)} deg against the CNN's "
                 f"{fmt(float(m['median_error_deg']), 1)} deg. What the CNN adds is the gap "
                 "between the two rows."))


def _table_3_2(rep: Report, body: list, pub: dict, ev: Path) -> None:
    """Table 3.2 by fold with the coverage, and the intervals around the primary CNN."""
    t32 = read_table(ev / "table_3_2.parquet")
    p32 = pub["table_3_2"]
    t = Table("table_3_2", p32["source"] + "; coverage = fraction of test images inside",
              ["fold", "80%", "90%", "95%", "99%", "coverage 80/90/95/99",
               "published 80 / 90 / 95 / 99"])
    for i, fold in enumerate(t32["fold"]):
        row = [float(t32[c][i]) for c in ("c80", "c90", "c95", "c99")]
        cov = [float(t32[c][i]) for c in ("coverage80", "coverage90", "coverage95",
                                           "coverage99")]
        pubrow = p32["average"] if fold == -1 else p32["folds"][int(fold) - 1]
        t.add("average" if fold == -1 else str(int(fold)), *(fmt(x, 1) for x in row),
              " / ".join(fmt(x, 2, True) for x in cov), " / ".join(fmt(x, 1) for x in pubrow))
        rep.numbers.setdefault("table_3_2", {})[
            "average" if fold == -1 else f"fold {int(fold)}"] = {
            "ours_deg": row, "coverage": cov, "published_deg": pubrow}
    prim = read_table(ev / "table_3_2_primary.parquet")
    ip = list(prim["fold"]).index(-1)
    row = [float(prim[c][ip]) for c in ("c80", "c90", "c95", "c99")]
    cov = [float(prim[c][ip]) for c in ("coverage80", "coverage90", "coverage95", "coverage99")]
    t.add("average, around the primary CNN", *(fmt(x, 1) for x in row),
          " / ".join(fmt(x, 2, True) for x in cov), " / ".join(fmt(x, 1) for x in p32["average"]))
    rep.numbers["table_3_2"]["average around the primary CNN"] = {
        "ours_deg": row, "coverage": cov, "published_deg": p32["average"]}
    body.append(("table", t))
    body.append(("text", "The rows by fold and 'average' centre the intervals (eq. 3.4) on the "
                 "MVE network's own mean, retrained jointly with the variance in its third "
                 "phase; 3.3.4 words the interval around the primary network's estimate (Table "
                 "3.1's CNN), which the row 'around the primary CNN' does with the same "
                 "variances. The widths differ only through the angle's propagation; the "
                 "coverage shows which mean the variances describe."))
    ia = list(t32["fold"]).index(-1)
    body.append(("text", f"Reading: our average 90% uncertainty is {fmt(float(t32['c90'][ia]), 1)}"
                 f" deg against the published {fmt(p32['average'][1], 1)} deg; the 90% interval "
                 f"holds {fmt(float(t32['coverage90'][ia]), 2, True)} of the test images "
                 f"(a calibrated model: 90%)."))


def _summary(ctx, rep: Report, body: list, pub: dict, m: dict) -> None:
    """3.4's headline numbers: error rates, uncertainties, the median error, the latency."""
    p32 = pub["table_3_2"]
    p = pub["ch3"]
    t = Table("ch3_summary", p["source"], ["quantity", "ours", "published", "difference",
                                           "reading"])
    # the published point is 7.5 deg (tactile.evaluate.error_rate_point_deg names the run's)
    at = m.get("error_rate_at_7_5_deg")
    compare(rep, t, "ch3", "error rate at 7.5 deg", float("nan") if at is None else float(at),
            p["error_rate_at_7_5_deg"], "15-degree angular resolution" if at is not None else
            "not computed: this run's tactile.evaluate.error_rate_point_deg is not 7.5",
            pct=True)
    compare(rep, t, "ch3", "error rate at 10 deg", float(m["table_3_1_average"]["u10"]),
            p["error_rate_at_10_deg"], "20-degree angular resolution", pct=True)
    compare(rep, t, "ch3", "uncertainty at 20% error rate (deg)",
            float(m["uncertainty_at_20pct_error_deg"]), p["uncertainty_at_20pct_error_deg"])
    compare(rep, t, "ch3", "uncertainty at 10% error rate (deg)",
            float(m["uncertainty_at_10pct_error_deg"]), p["uncertainty_at_10pct_error_deg"])
    c90 = float(m["table_3_2_average"]["c90"])
    compare(rep, t, "ch3", "MVE uncertainty at 90% confidence (deg)", c90,
            p32["average"][1], "calibration: should match the 10% error-rate uncertainty "
            f"({fmt(float(m['uncertainty_at_10pct_error_deg']), 1)} deg here)")
    compare(rep, t, "ch3", "median angular error (deg)", float(m["median_error_deg"]),
            p["median_error_deg"])
    lat, reading = bench(ctx, "cnn", ("realtime_frame", "median_ms"),
                          "one frame through the image maker, the CNN and the MVE, median")
    compare(rep, t, "ch3", "CNN latency per frame (s)", lat, p["cnn_latency_s"], reading,
            digits=5)
    body.append(("table", t))



def _robustness(rep: Report, body: list, pub: dict, ev: Path, m: dict) -> None:
    """3.4.3's slices (speed, grip force) and the verdict on them."""
    rob = read_table(ev / "robustness.parquet")
    t = Table("robustness", "Robustness (3.4.3): the CNN's errors by perturbation speed and by "
              "grip force (3.4.3 discusses robustness to grip, object and contact angle in "
              "prose only; these are the slices our data allow)",
              ["slice", "value", "images", "median error (deg)", "error rate at 5 / 10 / 15 deg",
               "linear baseline: median (deg), 5 / 10 / 15 deg"])
    for i in range(len(rob["slice"])):
        name = {"speed_m_s": "speed (m/s)", "grip_force_n_from": "grip force from (N)"}.get(
            str(rob["slice"][i]), str(rob["slice"][i]))
        t.add(name, fmt(float(rob["value"][i]), 2), str(int(rob["images"][i])),
              fmt(float(rob["median_error_deg"][i]), 1),
              " / ".join(fmt(float(rob[c][i]), 2, True) for c in ("u5", "u10", "u15")),
              fmt(float(rob["linear_median_error_deg"][i]), 1) + ", " + " / ".join(
                  fmt(float(rob[f"linear_{c}"][i]), 2, True) for c in ("u5", "u10", "u15")))
    rep.numbers["robustness"] = {k: [v.item() if hasattr(v, "item") else v for v in vals]
                                 for k, vals in rob.items()}
    body.append(("table", t))
    verdicts = m.get("robustness_verdicts", {})
    if verdicts:
        t = Table("robustness_verdict", "3.4.3's verdict on our slices: a slicing matters when a "
                  "slice's median error differs from the overall median by more than twice the "
                  "standard deviation of the median over the folds",
                  ["quantity", "ours", "published", "difference", "reading"])
        for name, v in verdicts.items():
            label = {"speed_m_s": "perturbation speed", "grip_force_n_from": "grip force"}.get(
                name, name)
            compare(rep, t, "robustness_verdict", label, v["verdict"],
                    pub["ch3"]["speed_grip_verdict"],
                    f"largest slice difference {fmt(v['max_abs_diff_deg'], 2)} deg, fold "
                    f"spread {fmt(v['fold_spread_deg'], 2)} deg")
        body.append(("table", t))



def _benchmark(ctx, rep: Report, body: list, pub: dict, m: dict) -> None:
    """The ICRA 2019 network (pretrained, retrained) beside our CNN on the same frames."""
    p = pub["ch3"]
    fb = ctx.input("tactile.force_benchmark@ch3")
    fm = read_json(fb / "metrics.json")
    t = Table("benchmark", "Benchmark against the ICRA 2019 force network (3.3.5, Figure 3.5): "
              "in-plane direction of its 3-D force estimate vs our CNN, same test frames",
              ["model", "median error (deg)", "error rate at 5 / 10 / 15 deg", "note"])
    t.add("our CNN", fmt(float(fm["median_error_deg_cnn"]), 1),
          " / ".join(fmt(float(m["table_3_1_average"][k]), 2, True) for k in
                     ("u5", "u10", "u15")), "")
    if fm.get("pretrained") == "used":
        t.add("ICRA 2019, pretrained", fmt(float(fm["median_error_deg_icra19"]), 1),
              " / ".join(fmt(float(fm["error_rate_icra19_at"][k]), 2, True) for k in
                         ("u5", "u10", "u15")), "the published checkpoint")
    else:
        t.add("ICRA 2019, pretrained", "not run", "not run",
              "checkpoint absent: see README (balakumar-s/biotac_force_net, "
              "tf_models/icra19/momentum/checkpoints) and set "
              "tactile.force_benchmark.checkpoint")
    t.add("ICRA 2019 architecture, retrained", fmt(float(fm["median_error_deg_retrained"]), 1),
          " / ".join(fmt(float(fm["error_rate_retrained_at"][k]), 2, True) for k in
                     ("u5", "u10", "u15")), "trained on the simulated force dataset")
    rep.numbers["benchmark"] = {k: v for k, v in fm.items()}
    rep.numbers["benchmark"]["published_icra19_median_error_3d_deg"] = p[
        "icra19_median_error_3d_deg"]
    body.append(("table", t))
    body.append(("text", "The published figure compares directions on the real data: the "
                 "dissertation gives no number for the benchmark's error rates, only Figure "
                 f"3.5; Sundaralingam et al. report a {p['icra19_median_error_3d_deg']} deg "
                 "median error of the 3-D force direction on their own data."))



def _figures(ctx, body: list, ev: Path, out: Path) -> None:
    """Figures 3.2/3.3 (images), 3.4 (losses), 3.5 (by direction, error rate)."""
    import numpy as np

    from stages.report import figures

    fb = ctx.input("tactile.force_benchmark@ch3")
    # figures 3.2/3.3, 3.4, 3.5
    imgs = np.load(ctx.input("tactile.images@ch3", "images.npy"), mmap_mode="r")
    idx = read_table(ctx.input("tactile.images@ch3", "index.parquet"))
    steps = np.asarray(idx["step"])
    last = np.flatnonzero(steps == steps.max())
    ang = np.degrees(np.asarray(idx["label_angle"])[last])
    picks = [int(last[np.argmin(np.abs((ang - a + 180) % 360 - 180))]) for a in (0, 90, 180,
                                                                                  270)]
    figures.tactile_images([np.asarray(imgs[i]) for i in picks],
                           [f"label {np.degrees(idx['label_angle'][i]):.0f} deg" for i in picks],
                           out / "figures" / "fig3_2_tactile_images.png")
    body.append(("figure", "fig3_2_tactile_images.png", "Figures 3.2/3.3: tactile images at "
                 "the end of perturbations in four directions, and one interpolated surface."))
    cnn = ctx.input("tactile.cnn@ch3")
    tr = read_table(cnn / "train_history.parquet")
    te = read_table(cnn / "test_history.parquet")
    # the histories number folds from 0, the tables (and the dissertation) from 1
    train = {int(f) + 1: (np.asarray(tr["iteration"])[tr["fold"] == f],
                          np.asarray(tr["batch_mse"])[tr["fold"] == f]) for f in set(tr["fold"])}
    test = {int(f) + 1: (np.asarray(te["epoch"])[te["fold"] == f],
                         np.asarray(te["test_mse"])[te["fold"] == f]) for f in set(te["fold"])}
    figures.loss_curves(train, test, out / "figures" / "fig3_4_loss.png")
    body.append(("figure", "fig3_4_loss.png", "Figure 3.4: training-batch MSE per iteration "
                 "and test MSE per epoch, per fold."))
    by_dir = _model_curves(ev / "by_direction.parquet", fb / "by_direction.parquet",
                           "direction_deg", "mean_abs_error_deg",
                           ev / "linear_by_direction.parquet")
    figures.by_direction(by_dir, out / "figures" / "fig3_5a_by_direction.png",
                         "stimulus direction (deg)", "mean absolute error (deg)",
                         "Figure 3.5a: error by direction (folds thin, mean thick)")
    curves = _model_curves(ev / "error_rate_curve.parquet", fb / "error_rate_curve.parquet",
                           "u_deg", "error_rate", ev / "linear_error_rate_curve.parquet")
    figures.by_direction(curves, out / "figures" / "fig3_5b_error_rate.png",
                         "uncertainty u (deg)", "error rate (%)",
                         "Figure 3.5b: error rate vs uncertainty", percent=True, xlim=(0, 30))
    body.append(("figure", "fig3_5a_by_direction.png", "Figure 3.5a: average error by stimulus "
                 "direction, our CNN, the linear baseline and the ICRA 2019 network (pretrained "
                 "where present, retrained)."))
    body.append(("figure", "fig3_5b_error_rate.png", "Figure 3.5b: error rate over "
                 "uncertainty, folds thin and average thick."))


def _counts(ctx, rep: Report, body: list, p: dict) -> None:
    """The dataset's sizes against 3.3.1-3.3.3's."""
    import numpy as np

    und = read_json(ctx.input("tactile.undersample@ch3") / "metrics.json")
    cnn = ctx.input("tactile.cnn@ch3")
    cm = read_json(cnn / "metrics.json")
    pred = read_table(cnn / "predictions.parquet")
    folds = np.asarray(pred["fold"])
    images = len(folds)  # every image of the CNN's channel is tested once
    train = float(np.mean([images - (folds == f).sum() for f in sorted(set(folds.tolist()))]))
    epochs = len(set(read_table(cnn / "test_history.parquet")["epoch"].tolist()))
    t = Table("ch3_counts", p["source"], ["quantity", "ours", "published", "difference",
                                          "reading"])
    compare(rep, t, "ch3_counts", "trials recorded", float(und["trials_before"]),
            float(p["trials_recorded"]), "sessions x replicates x 36 directions x speeds",
            digits=0)
    compare(rep, t, "ch3_counts", "trials kept by undersampling", float(und["trials_after"]),
            float(p["trials_kept"]), f"{und['n_bins']} angle bins of {und['per_bin']}",
            digits=0)
    sizes = und.get("uniform_subset_sizes", {})
    alt = ", ".join(f"{n}: {v['edges_from_0']}"
                    for n, v in sorted(sizes.items(), key=lambda kv: int(kv[0]))
                    if p["trials_kept"] % int(n) == 0)
    if alt:
        compare(rep, t, "ch3_counts", "trials a uniform subset keeps with n equal bins", alt,
                None, "n: kept (bins from 0 deg); 1,560 = n x (the emptiest bin) needs n among "
                "those that divide it; see undersample's metrics for shifted bins", digits=0)
    compare(rep, t, "ch3_counts", "images (one sensor)", float(images), float(p["images"]),
            "41 a trial", digits=0)
    compare(rep, t, "ch3_counts", "training images per fold", train,
            float(p["training_images_per_fold"]), "mean over the folds", digits=0)
    compare(rep, t, "ch3_counts", "iterations per epoch",
            float(cm["iterations_per_fold"]) / max(epochs, 1), float(p["iterations_per_epoch"]),
            "training images / batch size, rounded up", digits=0)
    body.append(("table", t))


def _image_window(ctx, rep: Report, body: list) -> None:
    """Where the images' frames lie in the perturbation, per speed (docs/tactile-prep.md)."""
    m = read_json(ctx.input("tactile.images@ch3") / "metrics.json")
    t = Table("image_window", "The 41 image frames per trial (3.3.2), ending at the "
              f"{m['window_end'].replace('_', ' ')}: where they lie in the perturbation",
              ["speed (m/s)", "earliest frame after the onset (s)",
               "frames under 10% of the final shear"])
    for speed, v in m["by_speed"].items():
        t.add(speed, fmt(v["earliest_frame_after_onset_s"], 2),
              fmt(v["frames_under_10pct_shear"], 1, True))
    rep.numbers["image_window"] = m["by_speed"]
    body.append(("table", t))


def _model_curves(cnn_path: Path, bench_path: Path, x: str, y: str, linear_path: Path) -> dict:
    """Per model ("cnn" and "linear" from the evaluation, the others from the benchmark), per
    fold: (x, y)."""
    import numpy as np

    out = {"cnn": _curves(read_table(cnn_path), x, y),
           "linear": _curves(read_table(linear_path), x, y)}
    bench = read_table(bench_path)
    models = np.asarray(bench["model"])
    for model in sorted(set(models.tolist()) - {"cnn"}):
        out[model] = _curves({k: np.asarray(v)[models == model] for k, v in bench.items()}, x, y)
    return out


def _curves(tab: dict, x: str, y: str) -> dict:
    import numpy as np

    folds = np.asarray(tab["fold"])
    return {int(f): (np.asarray(tab[x])[folds == f], np.asarray(tab[y])[folds == f])
            for f in sorted(set(folds.tolist()))}
