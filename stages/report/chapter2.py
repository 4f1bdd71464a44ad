"""Chapter 2 in the report: the sector HMMs (Table 2.x, Figure 2.2b, the beta rule's curve)."""

from __future__ import annotations

import math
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


def chapter2(ctx, rep: Report, pub: dict, out: Path) -> None:
    import numpy as np

    from stages.report import figures

    body = rep.section("Chapter 2: sector HMMs (Baum-Welch, 5-fold CV)")
    src = ctx.input("tactile.hmm@ch2")
    m = read_json(src / "metrics.json")
    sec = read_table(src / "sector_errors.parquet")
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
    bound = p["most_sectors_max_error_500ms"]
    compare(rep, t, "ch2", f"sectors at or below {100 * bound:.0f}%",
            float((rates <= bound).sum()), None, f"of {len(rates)}", digits=0)
    compare(rep, t, "ch2", "overall error rate at 500 ms", float(m["error_rate_500ms"]), None,
            "not reported as one number", pct=True)
    pred = read_table(src / "predictions.parquet")
    n_trials = len(pred["fold"])
    beta = {round(float(b["beta"])): b for b in m["beta"]}
    b_pub = beta.get(round(p["beta"]))
    lat = float(b_pub["latency_s_median"]) if b_pub and b_pub["decided_fraction"] > 0 else None
    compare(rep, t, "ch2", f"beta = {p['beta']:,.0f}: median decision latency (s)",
            lat if lat is not None else "not reached", p["beta_decision_s"],
            (f"{round(b_pub['decided_fraction'] * n_trials)} of the {n_trials} trials decide "
             "before they end" if b_pub else "not in tactile.hmm.betas")
            + "; a beta belongs to its models (the beta rule's curve below)", digits=3)
    lat, reading = bench(ctx, "hmm", ("streaming", "ours_update_ms_median"),
                          "one new 10 ms sample updates all 12 models' 250 ms window "
                          "log-likelihoods (streaming), median")
    compare(rep, t, "ch2", "HMM latency for 250 ms of data (s)", lat, p["hmm_latency_s"],
            reading, digits=5)
    compare(rep, t, "ch2", "trials", float(n_trials), float(p["trials"]),
            "5 sessions x 36 directions x 2 speeds x 2 grips x replicates", digits=0)
    compare(rep, t, "ch2", "test trials per sector and fold",
            float(np.mean(sec["trials_mean"])), float(p["test_trials_per_sector_and_fold"]),
            "mean over the sectors", digits=1)
    eot = read_table(src / "error_over_time.parquet")
    err_t, time_s = np.asarray(eot["error_rate"], float), np.asarray(eot["time_s"], float)
    low = int(err_t.argmin())
    compare(rep, t, "ch2", "lowest error rate within 500 ms", float(err_t[low]), None,
            f"at {time_s[low]:.2f} s; 2.3: the error 'decreases as time elapses after the "
            f"onset'; ours rises by {100 * (err_t[-1] - err_t[low]):.1f} points from there to "
            f"{time_s[-1]:.2f} s (tactile.hmm.window_start = {m['window_start']})",
            pct=True)
    body.append(("table", t))
    traces = np.load(src / "traces.npy")
    figures.sector_errors(rates, out / "figures" / "fig2_2b_sector_errors.png",
                          "Figure 2.2b: error rate per sector at 500 ms")
    figures.hmm_curves(time_s, err_t, traces,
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
