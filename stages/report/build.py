"""``report``: every table and figure of the dissertation, ours next to the published value.

Reads the outputs of the science stages and writes (in its output folder; ``mfm publish``
copies a paper-profile report to the repository's reports/):
  index.md, index.html   the tables (ours, published, difference, a one-line reading), the
                         figures and the provenance; the HTML is self-contained (figures inline)
  figures/*.png          Figures 2.2b, the HMM curves, 3.2/3.3, 3.4, 3.5a/b, 4.6, 4.8-4.12 and
                         the simulator's own checks
  tables/*.tex           booktabs tables, ready to paste
  numbers.json           every number in the report
A cell without a value says "not run" and why. A report from the smoke profile says so in its
title. Nothing here depends on the clock: the same inputs give the same bytes.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from pipeline import MFMError, stage
from pipeline.hashing import CODE_VERSION, code_version

INPUTS = ["tactile.record@ch2", "tactile.record@ch3", "tactile.trials@ch3", "tactile.labels@ch3",
          "tactile.undersample@ch3", "tactile.images@ch3", "tactile.hmm@ch2", "tactile.cnn@ch3",
          "tactile.evaluate@ch3", "tactile.force_benchmark@ch3", "dlo.record@post",
          "dlo.record@cleat", "dlo.analysis", "dlo.stability", "tactile.presses"]
PUBLISHED = Path(__file__).with_name("dissertation.toml")
# the latest `make bench` results, where they exist (the pipeline itself times nothing)
BENCH = {"hmm": "benchmarks/results/bench_hmm.json", "cnn": "benchmarks/results/bench_cnn.json"}
NOT_TIMED = "not measured here: run `make bench` (timing is machine-dependent)"


class Report:
    """Rows of comparison tables, the figures, and every number, in one place."""

    def __init__(self) -> None:
        self.sections: list[tuple[str, list]] = []   # (title, [("table", T) | ("text", s) ...])
        self.numbers: dict = {}

    def section(self, title: str) -> list:
        body: list = []
        self.sections.append((title, body))
        return body


class Table:
    def __init__(self, key: str, caption: str, columns: list[str]):
        self.key, self.caption, self.columns = key, caption, columns
        self.rows: list[list] = []

    def add(self, *cells) -> None:
        self.rows.append(list(cells))


def fmt(x, digits: int = 2, pct: bool = False) -> str:
    if x is None:
        return "-"
    if isinstance(x, str):
        return x
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, float) and not math.isfinite(x):
        return "-"
    return f"{100 * x:.{max(0, digits - 1)}f}%" if pct else f"{x:.{digits}f}"


def compare(report: Report, table: Table, group: str, name: str, ours, published,
            reading: str = "", pct: bool = False, digits: int = 2, unit: str = "") -> None:
    """A row ours | published | difference | reading, and its numbers."""
    diff = None
    if isinstance(ours, int | float) and isinstance(published, int | float) and not (
            isinstance(ours, bool)) and math.isfinite(float(ours)) and math.isfinite(
            float(published)):
        diff = float(ours) - float(published)
    table.add(name, fmt(ours, digits, pct), fmt(published, digits, pct),
              fmt(diff, digits, pct) if diff is not None else "-", reading)
    report.numbers.setdefault(group, {})[name] = {
        "ours": ours if not isinstance(ours, float) or math.isfinite(ours) else None,
        "published": published if not isinstance(published, float) or math.isfinite(
            published) else None, "difference": diff, "unit": unit or ("fraction" if pct else ""),
        "reading": reading}


def _read_table(path: Path) -> dict:
    from stages.tactile.steps.io import read_table

    return read_table(path)


def _bench(ctx, name: str, keys: tuple[str, ...], what: str):
    """(seconds, reading) from the latest `make bench` result of ``name``, or (a note, the
    benchmark to run) where there is none: a latency belongs to a CPU, so it is named."""
    path = Path(ctx.deps[BENCH[name]])
    if not path.is_file():
        return NOT_TIMED, f"benchmarks/bench_{name}.py"
    try:
        doc = json.loads(path.read_text())
        value = doc
        for k in keys:
            value = value[k]
        seconds = float(value) / 1000.0
    except (ValueError, KeyError, TypeError) as e:
        raise MFMError(f"report: {BENCH[name]}: expected bench_{name}'s JSON with "
                       f"{'.'.join(keys)} (ms); rerun make bench ({e})") from None
    return seconds, f"{what}; `make bench` on {doc.get('cpu', 'an unnamed CPU')}"


def _json(path: Path):
    return json.loads(path.read_text())


@stage("report", inputs=INPUTS, params=["report"], deps=[CODE_VERSION, *BENCH.values()],
       outputs=["index.md", "index.html", "numbers.json", "figures/", "tables/"])
def report(ctx) -> None:
    """Regenerate the dissertation's tables and figures next to the published numbers."""
    import tomllib

    from stages.report import figures, render

    figures.DPI = int(ctx.params["report.figure_dpi"])
    with open(PUBLISHED, "rb") as f:
        pub = tomllib.load(f)
    out = ctx.out
    (out / "figures").mkdir()
    (out / "tables").mkdir()
    rep = Report()
    smoke = ctx.profile != "paper"
    _chapter2(ctx, rep, pub, out)
    _chapter3(ctx, rep, pub, out)
    _chapter4(ctx, rep, pub, out)
    _presses(ctx, rep)
    _simulator_checks(ctx, rep, out)
    prov = _provenance(ctx)
    rep.numbers["provenance"] = prov
    title = ("Model-free manipulation: regenerated results" +
             (f" - {ctx.profile.upper()} PROFILE (a small test run, not the paper's scale)"
              if smoke else ""))
    render.write_all(out, title, rep, prov)
    ctx.metrics({"tables": sum(1 for _, b in rep.sections for k, *_ in b if k == "table"),
                 "figures": len(list((out / "figures").glob("*.png"))),
                 "profile": ctx.profile})


# -- Chapter 2 -----------------------------------------------------------------------------------


def _chapter2(ctx, rep: Report, pub: dict, out: Path) -> None:
    import numpy as np

    from stages.report import figures

    body = rep.section("Chapter 2: sector HMMs (Baum-Welch, 5-fold CV)")
    src = ctx.input("tactile.hmm@ch2")
    m = _json(src / "metrics.json")
    sec = _read_table(src / "sector_errors.parquet")
    p = pub["ch2"]
    t = Table("hmm", f"HMM error rates at 500 ms ({p['source']})",
              ["quantity", "ours", "published", "difference", "reading"])
    rates = np.asarray(sec["error_rate"], float)
    s8 = float(rates[7]) if len(rates) >= 8 else math.nan
    compare(rep, t, "ch2", "sector 8 error rate", s8, p["sector8_error_500ms"],
            "the dissertation's worst sector" if math.isfinite(s8) else "fewer than 8 sectors",
            pct=True)
    compare(rep, t, "ch2", "largest sector error rate", float(m["sector_error_rate_max"]),
            p["sector8_error_500ms"], f"ours is sector {m['sector_with_max_error']}", pct=True)
    most = float(np.sort(rates)[len(rates) // 2 + len(rates) // 4]) if len(rates) else math.nan
    compare(rep, t, "ch2", "75th-percentile sector error rate", most,
            p["most_sectors_max_error_500ms"], "'at most 13% for most sectors'", pct=True)
    compare(rep, t, "ch2", "sectors at or below 13%", float(m["sectors_at_most_13pct"]), None,
            f"of {len(rates)}", digits=0)
    compare(rep, t, "ch2", "overall error rate at 500 ms", float(m["error_rate_500ms"]), None,
            "not reported as one number", pct=True)
    beta = {round(float(b["beta"])): b for b in m["beta"]}
    b_pub = beta.get(round(p["beta"]))
    lat = float(b_pub["latency_s_median"]) if b_pub and b_pub["decided_fraction"] > 0 else None
    compare(rep, t, "ch2", f"beta = {p['beta']:,.0f}: median decision latency (s)",
            lat if lat is not None else "not reached", p["beta_decision_s"],
            (f"{fmt(b_pub['decided_fraction'], 1, True)} of the trials decide before they end"
             if b_pub else "not in tactile.hmm.betas") + "; a beta belongs to its models "
            "(the beta rule's curve below)", digits=3)
    lat, reading = _bench(ctx, "hmm", ("streaming", "ours_update_ms_median"),
                          "one new 10 ms sample updates all 12 models' 250 ms window "
                          "log-likelihoods (streaming), median")
    compare(rep, t, "ch2", "HMM latency for 250 ms of data (s)", lat, p["hmm_latency_s"],
            reading, digits=5)
    pred = _read_table(src / "predictions.parquet")
    compare(rep, t, "ch2", "trials", float(len(pred["fold"])), float(p["trials"]),
            "5 sessions x 36 directions x 2 speeds x 2 grips x replicates", digits=0)
    compare(rep, t, "ch2", "test trials per sector and fold",
            float(np.mean(sec["trials_mean"])), float(p["test_trials_per_sector_and_fold"]),
            "mean over the sectors", digits=1)
    body.append(("table", t))
    traces = np.load(src / "traces.npy")
    eot = _read_table(src / "error_over_time.parquet")
    figures.sector_errors(rates, out / "figures" / "fig2_2b_sector_errors.png",
                          "Figure 2.2b: error rate per sector at 500 ms")
    figures.hmm_curves(np.asarray(eot["time_s"]), np.asarray(eot["error_rate"]), traces,
                       out / "figures" / "fig2_hmm_curves.png")
    body.append(("figure", "fig2_2b_sector_errors.png", "Figure 2.2b: HMM error rate per "
                 "30-degree sector at 500 ms (5 folds)."))
    t = Table("sectors", "Figure 2.2b as numbers: errors per sector at 500 ms, averaged over "
              "the folds, and the error rate (the text gives sector 8's 23% and 'at most 13% "
              "for most sectors'; the figure's other values are not in the text)",
              ["sector", "errors (mean over folds)", "test trials (mean)", "error rate",
               "published"])
    errs, trials = np.asarray(sec["errors_mean"], float), np.asarray(sec["trials_mean"], float)
    for k, (err, n_t, rate) in enumerate(zip(errs, trials, rates, strict=True), 1):
        published = (fmt(p["sector8_error_500ms"], 2, True) if k == 8
                     else f"<= {fmt(p['most_sectors_max_error_500ms'], 2, True)} (most)")
        t.add(str(k), fmt(err, 1), fmt(n_t, 1), fmt(float(rate), 2, True), published)
    body.append(("table", t))
    body.append(("figure", "fig2_hmm_curves.png", "HMM error rate over time and log-likelihood "
                 "traces (2.3)."))
    _beta_curve(rep, body, m, p, out)


def _beta_curve(rep: Report, body: list, m: dict, p: dict, out: Path) -> None:
    """The beta rule of 2.3.0.2 over every beta of tactile.hmm.betas: latency, the fraction
    decided before the trial ends and the accuracy of those decisions."""
    from stages.report import figures

    rows = m["beta"]
    t = Table("hmm_beta", "The beta rule (2.3.0.2) on the 5-fold test trials: decide at the "
              "first 10 ms step where one model's window log-likelihood leads every other by "
              "beta; windows scored from the perturbation's start to the trial's end (median "
              f"{fmt(m['scored_s_median'], 2)} s)",
              ["beta", "median latency (s)", "90th pct latency (s)", "decided", "accuracy",
               "decided and correct"])
    for b in rows:
        t.add(f"{b['beta']:,.0f}", fmt(b["latency_s_median"], 2), fmt(b["latency_s_p90"], 2),
              fmt(b["decided_fraction"], 1, True), fmt(b["accuracy"], 1, True),
              fmt(b["correct_fraction"], 1, True))
    rep.numbers.setdefault("ch2", {})["beta_curve"] = rows
    body.append(("table", t))
    figures.beta_curve([b["beta"] for b in rows], [b["latency_s_median"] for b in rows],
                       [b["decided_fraction"] for b in rows], [b["accuracy"] for b in rows],
                       p["beta"], p["beta_decision_s"], out / "figures" / "fig2_beta_rule.png")
    body.append(("figure", "fig2_beta_rule.png", "The beta rule: median decision latency, "
                 "fraction of trials decided and accuracy of the decisions against beta; the "
                 "dissertation's demonstration point (beta 10,000 within 700 ms) marked."))
    body.append(("text", (
        "Reading: a lead is a log-likelihood ratio between two sector models on the same 250 "
        "ms window (a log Bayes factor), so it does not depend on the data's units, but it "
        "does depend on the models: it adds up 25 frames of 40 features, and it grows as the "
        "models' emission densities get narrower. Here every covariance has a floor of "
        "tactile.hmm.cov_floor (in standardised units), which bounds how narrow a density "
        "can be; models fitted with another floor, other states, another sensor's noise or "
        "another protocol give leads on another scale, so the dissertation's beta = 10,000 "
        "(chosen live for its own models) does not carry over. Ours: the largest lead a "
        f"trial reaches has median {fmt(m['lead_max_median'], 0)} (90th percentile "
        f"{fmt(m['lead_max_p90'], 0)}). What carries over is the trade-off of 2.3.0.2: a "
        "larger beta waits longer and is right more often, and fewer trials reach it.")))


# -- Chapter 3 -----------------------------------------------------------------------------------


def _chapter3(ctx, rep: Report, pub: dict, out: Path) -> None:
    import numpy as np

    from stages.report import figures

    ev = ctx.input("tactile.evaluate@ch3")
    m = _json(ev / "metrics.json")
    t31 = _read_table(ev / "table_3_1.parquet")
    t32 = _read_table(ev / "table_3_2.parquet")
    body = rep.section("Chapter 3: CNN direction regression and MVE uncertainty (5-fold CV)")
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
    lin = _read_table(ev / "linear_table_3_1.parquet")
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
    prim = _read_table(ev / "table_3_2_primary.parquet")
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
    p = pub["ch3"]
    t = Table("ch3_summary", p["source"], ["quantity", "ours", "published", "difference",
                                           "reading"])
    compare(rep, t, "ch3", "error rate at 7.5 deg", float(m["error_rate_at_7_5_deg"]),
            p["error_rate_at_7_5_deg"], "15-degree angular resolution", pct=True)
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
    lat, reading = _bench(ctx, "cnn", ("realtime_frame", "median_ms"),
                          "one frame through the image maker, the CNN and the MVE, median")
    compare(rep, t, "ch3", "CNN latency per frame (s)", lat, p["cnn_latency_s"], reading,
            digits=5)
    body.append(("table", t))

    _counts(ctx, rep, body, pub["ch3_counts"])
    _image_window(ctx, rep, body)
    rob = _read_table(ev / "robustness.parquet")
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

    fb = ctx.input("tactile.force_benchmark@ch3")
    fm = _json(fb / "metrics.json")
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

    # figures 3.2/3.3, 3.4, 3.5
    imgs = np.load(ctx.input("tactile.images@ch3", "images.npy"), mmap_mode="r")
    idx = _read_table(ctx.input("tactile.images@ch3", "index.parquet"))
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
    tr = _read_table(cnn / "train_history.parquet")
    te = _read_table(cnn / "test_history.parquet")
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

    und = _json(ctx.input("tactile.undersample@ch3") / "metrics.json")
    cnn = ctx.input("tactile.cnn@ch3")
    cm = _json(cnn / "metrics.json")
    pred = _read_table(cnn / "predictions.parquet")
    folds = np.asarray(pred["fold"])
    images = len(folds)  # every image of the CNN's channel is tested once
    train = float(np.mean([images - (folds == f).sum() for f in sorted(set(folds.tolist()))]))
    epochs = len(set(_read_table(cnn / "test_history.parquet")["epoch"].tolist()))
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
    m = _json(ctx.input("tactile.images@ch3") / "metrics.json")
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

    out = {"cnn": _curves(_read_table(cnn_path), x, y),
           "linear": _curves(_read_table(linear_path), x, y)}
    bench = _read_table(bench_path)
    models = np.asarray(bench["model"])
    for model in sorted(set(models.tolist()) - {"cnn"}):
        out[model] = _curves({k: np.asarray(v)[models == model] for k, v in bench.items()}, x, y)
    return out


def _curves(tab: dict, x: str, y: str) -> dict:
    import numpy as np

    folds = np.asarray(tab["fold"])
    return {int(f): (np.asarray(tab[x])[folds == f], np.asarray(tab[y])[folds == f])
            for f in sorted(set(folds.tolist()))}


# -- Chapter 4 -----------------------------------------------------------------------------------


def _ch4_claims(rep: Report, body: list, pc: dict, table: dict, fig) -> None:
    """4.5.1.3's claims in words, as numbers from our runs."""
    import numpy as np

    t = Table("ch4_claims", pc["source"] + ": the claims in words, from our runs",
              ["quantity", "ours", "published", "difference", "reading"])
    f_star = {n: float(r["f_star_n"]) for n, r in table.items()}
    for name in ("ft-fishing_line", "ft-rope"):
        if name in table:
            frac = abs(table[name]["force_error_mean_n"]) / f_star[name]
            compare(rep, t, "ch4_claims", f"{name}: |mean error in |f|| / f*", frac,
                    pc["ft_within_fraction"], "within 2 %: " + fmt(
                        frac <= pc["ft_within_fraction"]), pct=True)
    for ctl in ("FT", "FVT"):
        rows = [table[n] for n in (f"{ctl.lower()}-fishing_line", f"{ctl.lower()}-rope")
                if n in table]
        if len(rows) < 2:
            continue
        mean = float(np.mean([r["force_error_mean_n"] for r in rows]))
        std = float(np.mean([r["force_error_std_n"] for r in rows]))
        pm, ps = pc["dlo_averaged_error"][ctl]
        t.add(f"{ctl}: error in |f| averaged over both DLOs (N)", f"{mean:.2f} +- {std:.2f}",
              f"{pm:.1f} +- {ps:.1f}", fmt(mean - pm, 2), "the mean of the two runs' means "
              "and standard deviations")
        rep.numbers.setdefault("ch4_claims", {})[f"{ctl}_dlo_averaged_error_n"] = {
            "ours": [mean, std], "published": [pm, ps]}
        frac = abs(mean) / float(np.mean([r["f_star_n"] for r in rows]))
        compare(rep, t, "ch4_claims", f"{ctl}: |averaged mean error| / f*", frac,
                pc["mean_error_below_fraction"], "under 1 %: " + fmt(
                    frac < pc["mean_error_below_fraction"]), pct=True)
    rises = {n: r["rise_time_95_s"] for n, r in table.items()}
    slow = [f"{n} {fmt(x)} s" if math.isfinite(x) else f"{n} not reached"
            for n, x in rises.items() if not (math.isfinite(x) and x < pc["rise_time_below_s"])]
    longest = max((x for x in rises.values() if math.isfinite(x)), default=math.nan)
    compare(rep, t, "ch4_claims", "longest 95 % rise time (s)", longest,
            pc["rise_time_below_s"], "all under 0.7 s: " + (
                "yes" if not slow else "no (" + ", ".join(slow) + ")"))
    name = "fvt-fishing_line"
    if f"{name}/angle_force_command_deg" in fig:
        a_fc = np.asarray(fig[f"{name}/angle_force_command_deg"], float)
        a_dc = np.asarray(fig[f"{name}/angle_desired_command_deg"], float)
        keep = np.asarray(fig[f"{name}/t"], float) >= 1.0      # after the step
        a_fc, a_dc = a_fc[keep], a_dc[keep]
        near90 = fmt(float(np.mean(np.abs(a_fc - 90) <= 10)), 2, True)
        compare(rep, t, "ch4_claims", "Figure 4.9b: angle(f_hat, x_hat), median (deg)",
                float(np.median(a_fc)), pc["fig4_9_force_command_deg"],
                f"within 10 deg of 90 in {near90} of the time (fishing line)", digits=1)
        compare(rep, t, "ch4_claims", "Figure 4.9b: angle(x_hat*, x_hat), median (deg)",
                float(np.median(a_dc)), pc["fig4_9_desired_command_deg"],
                f"within 10 deg of 0 in {fmt(float(np.mean(a_dc <= 10)), 2, True)} of the "
                "time (fishing line)", digits=1)
    for ctl in ("FT", "FVT"):
        a, b = table.get(f"{ctl.lower()}-fishing_line"), table.get(f"{ctl.lower()}-rope")
        if not (a and b and math.isfinite(a["rise_time_95_s"])
                and math.isfinite(b["rise_time_95_s"])):
            continue
        faster = "fishing_line" if a["rise_time_95_s"] < b["rise_time_95_s"] else "rope"
        t.add(f"{ctl}: the faster-rising DLO", faster.replace("_", " "),
              pc["faster_dlo"].replace("_", " "), "same" if faster == pc["faster_dlo"]
              else "reversed", "the dissertation credits the line's lower mass and its "
              "stiffness (E = 2.7 GPa); in ours the rope is nearly inextensible (EA 1.2e5 N: "
              "the arm's compliance sets the loop) and the line a 780 N/m series spring "
              "(EA/L), so stiffness favours the rope and only mass the line")
    body.append(("table", t))


def _chapter4(ctx, rep: Report, pub: dict, out: Path) -> None:
    import numpy as np

    from stages.report import figures

    src = ctx.input("dlo.analysis")
    table = _json(src / "table41.json")
    cleat = _json(src / "cleat.json")
    quarantined = {q["run"]: q["reason"] for q in _json(src / "quarantined.json")}
    stab = _json(ctx.input("dlo.stability", "stability.json"))
    fig = np.load(src / "figures.npz")
    body = rep.section("Chapter 4: FT and FVT tension control (simulated WAM and DLOs)")
    p41 = pub["table_4_1"]
    t = Table("table_4_1", p41["source"] + "; ours: the simulated runs",
              ["controller", "DLO", "error in |f| (N)", "published", "offset angle (deg)",
               "published", "rise time (s)", "published"])
    for name in ("ft-fishing_line", "ft-rope", "fvt-fishing_line", "fvt-rope"):
        r = table.get(name)
        pr = p41[name]
        if r is None:
            why = (f"quarantined: {quarantined[name]}" if name in quarantined
                   else "not run: no log")
            t.add(*name.upper().split("-"), why, "", "", "", "", "")
            continue
        err = f"{r['force_error_mean_n']:.2f} +- {r['force_error_std_n']:.2f}"
        ang = (f"{r['offset_angle_mean_deg']:.2f} +- {r['offset_angle_std_deg']:.2f}"
               if "offset_angle_mean_deg" in r else "-")
        rise = r["rise_time_95_s"]
        rise_s = fmt(rise) if math.isfinite(rise) else "not reached"
        t.add(r["controller"], r["dlo"], err, f"{pr[0]:.2f} +- {pr[1]:.2f}", ang,
              f"{pr[2]:.2f} +- {pr[3]:.2f}" if math.isfinite(pr[2]) else "-", rise_s,
              f"{pr[4]:.2f}")
        rep.numbers.setdefault("table_4_1", {})[name] = {
            "ours": {k: v for k, v in r.items()},
            "published": {"force_error_mean_n": pr[0], "force_error_std_n": pr[1],
                          "offset_angle_mean_deg": pr[2] if math.isfinite(pr[2]) else None,
                          "offset_angle_std_deg": pr[3] if math.isfinite(pr[3]) else None,
                          "rise_time_95_s": pr[4]}}
    body.append(("table", t))
    if table:
        worst = max(table.values(), key=lambda r: abs(r["force_error_mean_n"]))
        body.append(("text", "Reading: the simulated controllers hold the tension within "
                     f"{abs(worst['force_error_mean_n']):.2f} N of f* on average (worst: "
                     f"{worst['controller']} with the {worst['dlo']}; published: within 0.22 N);"
                     " the FT offset angles and the rise times are compared row by row."))
    ta = Table("ft_axes", pub["ft_axes"]["source"] + " and the offset angle's range",
               ["DLO", "x (N)", "y (N)", "z (N)", "published x / y / z", "offset range (deg)",
                "published range"])
    for name in ("ft-fishing_line", "ft-rope"):
        r = table.get(name)
        if r is None:
            continue
        axes = [f"{r[f'axis_error_{a}_mean_n']:.2f} +- {r[f'axis_error_{a}_std_n']:.2f}"
                for a in "xyz"]
        pa = pub["ft_axes"][name]
        po = pub["ft_offset_range"][name]
        ta.add(r["dlo"], *axes, " / ".join(f"{m:.2f} +- {s:.1f}" for m, s in pa),
               f"{r['offset_angle_min_deg']:.1f} - {r['offset_angle_max_deg']:.1f}",
               f"{po[0]} - {po[1]}")
    body.append(("table", ta))
    tr = Table("rise_increase", pub["rise_time_increase"]["source"],
               ["quantity", "ours", "published", "difference", "reading"])
    for ctl in ("FT", "FVT"):
        a, b = table.get(f"{ctl.lower()}-fishing_line"), table.get(f"{ctl.lower()}-rope")
        inc = (b["rise_time_95_s"] / a["rise_time_95_s"] - 1.0) if a and b and all(
            math.isfinite(x["rise_time_95_s"]) for x in (a, b)) else "not reached"
        compare(rep, tr, "rise_time_increase", f"{ctl}: rope over fishing line", inc,
                pub["rise_time_increase"][ctl], "", pct=True)
    for name in ("ft-fishing_line", "ft-rope"):
        r = table.get(name)
        if r:
            compare(rep, tr, "fig4_8", f"{name}: r(offset, inverse condition number)",
                    r["offset_vs_inv_cond_r"], None, "Figure 4.8's claim: they move together")
    body.append(("table", tr))
    _ch4_claims(rep, body, pub["ch4_claims"], table, fig)
    tc = Table("cleat", pub["cleat"]["source"] + "; ours: the simulated figure-eight",
               ["phase", "ours (N)", "published (N)", "reading"])
    for ph in ("phase1", "phase4"):
        pm = pub["cleat"][ph]
        if f"{ph}_force_error_mean_n" in cleat:
            ours = (f"{cleat[ph + '_force_error_mean_n']:.2f} +- "
                    f"{cleat[ph + '_force_error_std_n']:.2f}")
        else:
            ours = "not run: FVT never active in this phase"
        tc.add(ph, ours, f"{pm[0]:.2f} +- {pm[1]:.2f}",
               f"FVT active {cleat.get(ph + '_active_s', 0.0):.1f} s")
    if "figure_eight" not in cleat:
        ours, reading = "not measured", ("the log has no DLO shape (simulated runs log "
                                         "/sim/dlo/shape; a real robot would need a camera)")
    else:
        ours = " / ".join(f"{x:+.0f} deg" for x in cleat["horn_wrap_deg"])
        reading = ("a figure-eight" if cleat["figure_eight"] else "not a figure-eight (that "
                   "needs both horns wrapped >= 90 deg in opposite senses; docs/dlo.md)")
    tc.add("rope around the horns (bottom, top; + counterclockwise seen from the robot)", ours,
           "a completed figure-eight", reading)
    rep.numbers["cleat"] = {"ours": cleat, "published": pub["cleat"]}
    body.append(("table", tc))
    lim_path = src / "joint_limits.json"
    if lim_path.exists():
        lim = _json(lim_path)
        tl = Table("joint_limits", "Diagnostics: how often a joint of the arm came within "
                   f"{next(iter(lim.values()))['margin_deg']:g} deg of its limit (a joint on "
                   "its limit is not moving as the controller commands, and its impulses reach "
                   "the wrist sensor)", ["run", "steps with a joint near a limit",
                                         "joints near a limit (share of steps)",
                                         "closest approach"])
        for name, row in lim.items():
            near = ", ".join(f"J{i + 1} {fmt(f, 2, True)}" for i, f in
                             enumerate(row["fraction"]) if f > 0) or "none"
            k = int(np.argmin(row["closest_deg"]))
            tl.add(name, fmt(row["any_fraction"], 2, True), near,
                   f"J{k + 1} {row['closest_deg'][k]:.1f} deg")
        rep.numbers["joint_limits"] = lim
        body.append(("table", tl))
    ts = Table("stability", "Absolute stability (circle criterion, eq. 4.10-4.11, per joint "
               "with J J^T folded into the nonlinearity, at the joint configurations of the "
               "post runs): k_max min Re G_i over frequency, worst configuration (stable if "
               "> -1), and the share of configurations that pass",
               ["DLO (k_max)", "joint", "ZN PD", "ZN PID", "controller as run", "published"])
    for dlo, d in stab["dlos"].items():
        g = d["gains"]["as_run"]
        label = "P" if g["kd"] == 0 else "PD"
        for j, r in d["joints"].items():
            ts.add(f"{dlo.replace('_', ' ')} ({d['k_max_n_per_m']:.3g} N/m)", j,
                   *(f"{r[c]['worst_kmax_re']:.3g} ({fmt(r[c]['stable_fraction'], 0, True)})"
                     for c in ("PD", "PID", "as_run")),
                   "PD stable, PID not" if dlo == "rope" else "-")
        ts.add(f"{dlo.replace('_', ' ')}: verdict", "all", *(
            "stable" if d["verdict"][c] else "not stable" for c in ("PD", "PID", "as_run")),
            f"as run: {label}, k_P {g['kp']:.3g} m/s/N")
        if "verdict_where_dominant" in d:
            ts.add(f"{dlo.replace('_', ' ')}: verdict where diagonal dominance holds "
                   f"({fmt(d['dominant_fraction'], 2, True)} of the configurations)", "all",
                   *("stable" if d["verdict_where_dominant"][c] else "not stable"
                     for c in ("PD", "PID", "as_run")), "")
    for row in stab.get("not_analysed", []):
        ts.add(row["dlo"].replace("_", " "), "-", "not analysed: " + row["reason"], "", "", "")
    rep.numbers["stability"] = {"ours": stab, "published": pub["stability"]}
    body.append(("table", ts))
    rope = stab["dlos"]["rope"]
    body.append(("text", "Reading: with the rope, ZN's PD absolutely stable on every joint at "
                 f"every configuration: {fmt(rope['verdict']['PD'])}, at those where 4.4.3's "
                 "diagonal dominance holds (no joint's share a_i b_i negative): "
                 f"{fmt(rope.get('verdict_where_dominant', {}).get('PD'))}; ZN's PID: "
                 f"{fmt(rope['verdict']['PID'])} (published: PD stable, PID not); the "
                 f"controller that ran: {fmt(rope['verdict']['as_run'])}. Where the damped "
                 "least-squares inverse drives two joints against each other (a share below "
                 "zero, another above one) the per-joint loops are not the system's and a "
                 "failing joint there says little. The criterion is sufficient, not "
                 "necessary. Units: the compensator is Cartesian (m/s per N) and the DLO's "
                 "stiffness too (N/m); joint i alone carries a share a_i b_i of the Cartesian "
                 "loop gain (a_i = (J_v^T d)_i, the torque per newton along the DLO; b_i the "
                 "joint velocity the damped least-squares inverse commands per m/s along it; "
                 "the shares sum to "
                 f"{rope['gain_share_sum'][0]:.4f}-{rope['gain_share_sum'][1]:.4f} here) and "
                 "sees the stiffness k a_i^2, so eq. 4.11 becomes Re G_i > -1/k_max with G_i = "
                 "(a_i b_i K_m C_v C_f + a_i^2) / ((J s + B) + K_m C_v) / s (docs/dlo.md)."))
    body.append(("text", "Motor parameters: the gear ratios are the WAM's (openwam); the rotor "
                 "inertia, viscous friction and velocity-loop gains are estimates stated in "
                 "params.toml ([dlo.stability]), so the margins are indicative; the PID "
                 "verdict does not depend on them (its integrator makes Re H -> -inf as "
                 "w -> 0)."))

    ny = np.load(ctx.input("dlo.stability", "nyquist.npz"))
    j1 = next(iter(rope["joints"]))
    figures.nyquist(ny["w"], {c: ny[f"rope/{j1}/{c}/re"] + 1j * ny[f"rope/{j1}/{c}/im"]
                              for c in ("PD", "PID")}, -1.0 / rope["k_max_n_per_m"],
                    out / "figures" / "fig4_6_nyquist.png")
    body.append(("figure", "fig4_6_nyquist.png", f"Figure 4.6: Nyquist plot of G(jw) of {j1} "
                 "(rope, its worst configuration) for ZN's PD and PID force compensators "
                 "against -1/k_max."))
    ft = [n for n in ("ft-fishing_line", "ft-rope") if f"{n}/t" in fig]
    fvt = [n for n in ("fvt-fishing_line", "fvt-rope") if f"{n}/t" in fig]
    f_star = float(next(iter(table.values()))["f_star_n"]) if table else 12.5
    figures.twin_series({n: fig[f"{n}/t"] for n in ft}, {n: fig[f"{n}/offset_deg"] for n in ft},
                        {n: fig[f"{n}/inv_cond"] for n in ft}, "offset angle (deg)",
                        "inverse condition number", "Figure 4.8: FT offset angle and "
                        "manipulability", out / "figures" / "fig4_8_offset.png")
    body.append(("figure", "fig4_8_offset.png", "Figure 4.8: FT controller: angular offset of "
                 "the force from its reference (blue; fishing line dotted, rope solid) and the "
                 "inverse condition number of the linear Jacobian (red)."))
    if "fvt-fishing_line/t" in fig:
        n = "fvt-fishing_line"
        figures.fvt_internals(fig[f"{n}/t"], fig[f"{n}/u_f"], fig[f"{n}/angle_force_command_deg"],
                              fig[f"{n}/angle_desired_command_deg"],
                              out / "figures" / "fig4_9_fvt_internals.png",
                              "Figure 4.9: FVT internals, fishing line")
        body.append(("figure", "fig4_9_fvt_internals.png", "Figure 4.9: the FVT's u_f and the "
                     "angles between f_hat and x_hat (blue) and x_hat* and x_hat (red)."))
    figures.twin_series({n: fig[f"{n}/t"] for n in fvt}, {n: fig[f"{n}/force_mag"] for n in fvt},
                        {n: fig[f"{n}/inv_cond"] for n in fvt}, "|f| (N)",
                        "inverse condition number", "Figure 4.10: FVT force and "
                        "manipulability", out / "figures" / "fig4_10_fvt_force.png",
                        hline=f_star)
    body.append(("figure", "fig4_10_fvt_force.png", "Figure 4.10: FVT force magnitude (blue) "
                 "against f* (green) and the inverse condition number (red)."))
    figures.step_responses({n: (fig[f"{n}/step_t"], fig[f"{n}/step_force_mag"])
                            for n in ft + fvt}, f_star, out / "figures" / "fig4_11_steps.png")
    body.append(("figure", "fig4_11_steps.png", "Figure 4.11: the force step at the start of "
                 "each run (FT red, FVT blue; fishing line dotted, rope solid)."))
    bounds = [e[0] for e in cleat["phase_bounds_s"] if e[2] == "start" and e[1] != "phase1"]
    figures.cleat_phases(fig["cleat/t"], fig["cleat/force_mag"], bounds, f_star,
                         out / "figures" / "fig4_12_cleat.png")
    body.append(("figure", "fig4_12_cleat.png", "Figure 4.12: force magnitude through the cleat "
                 "task's phases (red dotted: phase boundaries and FVT stage 1's start)."))
    shapes = {k.split("/")[-1]: fig[k] for k in fig.files if k.startswith("cleat/shape/")}
    if shapes:
        figures.cleat_shapes(shapes, fig["cleat/horns_yz"], cleat.get("horn_wrap_after_deg", {}),
                             out / "figures" / "cleat_rope.png")
        body.append(("figure", "cleat_rope.png", "The simulated rope at the end of each cleat "
                     "phase, seen from the robot (grey: the horns; o: the anchored end, x: the "
                     "free end of the tail beyond the hand): the simulator's ground truth, logged "
                     "on /sim/dlo/shape."))


# -- the simulator's own checks ------------------------------------------------------------------


def _presses(ctx, rep: Report) -> None:
    """A lab's real presses (mfm ingest): only when there are any."""
    res = _json(ctx.input("tactile.presses", "results.json"))
    if not res["recordings"] and "note" not in res:
        return
    body = rep.section("Real presses: the ICRA 2019 network against a force/torque reference")
    body.append(("text", "Each press recording ingested from a lab (docs/ingest.md): every frame "
                 "of a contact tared by the no-contact window before it; the rotation between the "
                 "reference sensor's frame and the BioTac's fitted on the even-numbered contacts "
                 "and the errors measured on the odd-numbered ones, for both sign conventions of "
                 "the reference; beside the network, the fitting half's mean direction for every "
                 "test frame (the simplest baseline)."))
    if "note" in res:
        body.append(("text", res["note"]))
    numbers = rep.numbers.setdefault("presses", {})
    for rec in res["recordings"]:
        t = Table(f"presses_{rec['file'].removesuffix('.mcap')}",
                  f"{rec['file']} ({rec['source']}; {rec['contacts']} contacts; the mapping "
                  f"states the reference's sign as '{rec['ft_sign_stated']}')",
                  ["finger", "sign", "contacts fit / test", "frames test",
                   "median error (deg)", "90th pct (deg)", "mean direction, median (deg)",
                   "|F| ratio, median", "fit median (deg)"])
        for finger, r in rec["fingers"].items():
            numbers.setdefault(rec["file"], {})[finger] = r
            if "conventions" not in r:
                t.add(finger, "-", f"{r['contacts_fit']} / {r['contacts_test']}",
                      str(r["frames_test"]), r.get("note", "-"), "-", "-", "-", "-")
                continue
            for conv, c in r["conventions"].items():
                mark = " (better fit)" if conv == r["better_fit"] else ""
                t.add(finger, conv.replace("_", " ") + mark,
                      f"{r['contacts_fit']} / {r['contacts_test']}", str(r["frames_test"]),
                      fmt(c["median_deg"], 1), fmt(c["p90_deg"], 1),
                      fmt(c["baseline_mean_direction_median_deg"], 1),
                      fmt(c["magnitude_ratio_median"], 2), fmt(c["fit_median_deg"], 1))
        body.append(("table", t))


def _simulator_checks(ctx, rep: Report, out: Path) -> None:
    import numpy as np

    from stages.report import figures

    body = rep.section("The simulators' own checks")
    lab = _read_table(ctx.input("tactile.labels@ch3", "labels.parquet"))
    sel = _read_table(ctx.input("tactile.undersample@ch3", "selection.parquet"))
    err = np.degrees(np.asarray(lab["actual_minus_commanded"], float))
    figures.scatter(np.degrees(np.asarray(lab["commanded_angle"])) % 360, err,
                    "commanded angle (deg)", "actual - commanded (deg)",
                    "Arm compliance: measured vs commanded perturbation direction",
                    out / "figures" / "sim_commanded_vs_actual.png")
    wrap = lambda a: (np.degrees(np.asarray(a, float)) + 180) % 360 - 180  # noqa: E731
    figures.histogram_pair(wrap(lab["label_angle"]), wrap(sel["label_angle"]),
                           ("all trials", "undersampled"), "label angle (deg)",
                           out / "figures" / "sim_undersampling.png")
    trials = _read_table(ctx.input("tactile.trials@ch3", "trials.parquet"))
    el = np.load(ctx.input("tactile.trials@ch3", "electrodes.npy"), mmap_mode="r")
    n0 = int(np.asarray(trials["frames"])[0])
    figures.raw_signals(np.arange(n0) * 0.01, np.asarray(el[:n0, 0, :], float),
                        out / "figures" / "sim_raw_biotac.png",
                        "A raw trial: the 19 electrodes of the left BioTac")
    t = Table("sim", "Simulator diagnostics", ["quantity", "value", "reading"])
    t.add("commanded vs measured direction, std (deg)", f"{err.std():.1f}",
          "the arm's compliance bends the perturbation")
    t.add("trials: all / undersampled", f"{len(err)} / {len(sel['label_angle'])}", "")
    rep.numbers["simulator"] = {"angle_error_std_deg": float(err.std()),
                                "trials": len(err), "undersampled": len(sel["label_angle"])}
    body.append(("table", t))
    for name, cap in (("sim_commanded_vs_actual.png", "Commanded vs measured perturbation "
                       "direction (tactile testbed)."),
                      ("sim_undersampling.png", "Label angles before and after undersampling."),
                      ("sim_raw_biotac.png", "A sample of raw BioTac signals.")):
        body.append(("figure", name, cap))


# -- provenance ----------------------------------------------------------------------------------


def _provenance(ctx) -> dict:
    import hashlib
    import json

    lock_path = ctx.root / "artifacts" / "mfm.lock"
    stages = {}
    env = {}
    if lock_path.exists():
        lock = json.loads(lock_path.read_text())
        for name in INPUTS:
            e = lock.get("stages", {}).get(name)
            if e:
                stages[name] = {"key": e.get("key"), "outputs_hash": e.get("outputs_hash")}
                env = env or e.get("env", {})
    digest = hashlib.sha256(json.dumps(stages, sort_keys=True).encode()).hexdigest()
    # what the engine keyed this stage on (deps=[CODE_VERSION]): the checkout of this file
    version = code_version(Path(__file__).resolve().parent)
    raw = {n: s["outputs_hash"] for n, s in stages.items() if ".record" in n}
    return {"profile": ctx.profile, "code_version": version, "lock_hash_inputs": digest,
            "raw_data_hashes": raw, "raw_log_dates": _log_dates(ctx),
            "environment": {k: env.get(k) for k in ("python", "numpy", "platform", "cpu")},
            "upstream": stages}


def _log_dates(ctx) -> dict:
    """The first message time of each raw-log folder (from the files' summary sections)."""
    from datetime import UTC, datetime

    from mcap.reader import make_reader

    out = {}
    for name, rel in (("tactile.record@ch2", "tactile/ch2"), ("tactile.record@ch3", "tactile/ch3"),
                      ("dlo.record@post", "dlo/post"), ("dlo.record@cleat", "dlo/cleat")):
        folder = ctx.input(name, rel)
        first = None
        for path in sorted(folder.glob("*.mcap")):
            with open(path, "rb") as f:
                try:
                    st = make_reader(f).get_summary().statistics
                except Exception:  # noqa: BLE001 - a damaged file: the trials stage reports it
                    continue
            if st and (first is None or st.message_start_time < first):
                first = st.message_start_time
        out[name] = (datetime.fromtimestamp(first / 1e9, UTC).strftime("%Y-%m-%d %H:%M:%S UTC")
                     if first is not None else "unknown")
    return out
