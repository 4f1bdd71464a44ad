"""``tactile.hmm@ch2``: Chapter 2's sector HMMs under 5-fold (one session per fold) CV.

Each fold trains 12 sector HMMs (Appendix A) on the other sessions' first 500 ms, then scores
every test trial's preceding-250 ms window at every 10 ms step under all 12 models (each window
starting where the model is by then, ``tactile.hmm.window_start``), from the
perturbation's start to the trial's end (the release: the 500 ms figures read the first 50
steps; the beta rule may decide later, as the dissertation's 700 ms demonstration did). Outputs:
  error_over_time.parquet   step, time_s, error rate over all folds, first 500 ms (Figure 2.3)
  sector_errors.parquet     per sector at 500 ms: errors and trials averaged over folds, the
                            rate (the numbers of Figure 2.2b)
  traces.npy                (12 true sectors, 12 models, 50 steps) mean window log-likelihood
                            of the test trials of each sector (the curves of 2.3.0.1)
  beta.parquet              the beta decision rule per beta (2.3.0.2): median, mean and 90th
                            percentile latency, fraction decided before the trial's end,
                            accuracy of the decisions, fraction decided correctly
  predictions.parquet       per test trial: fold, true sector, estimate at 500 ms
  models/fold-N.safetensors the 12 fitted models of each fold
Sectors are numbered 1-12 counterclockwise from 0 degrees, in the object's frame (the
commanded gripper direction + 180 degrees, as the Chapter 3 labels).
"""

from __future__ import annotations

from pipeline import MFMError, stage


def run_fold(job: dict) -> dict:
    """Worker: train the 12 models of one fold and score its test trials."""
    import numpy as np

    from stages.tactile.hmm_experiment import train_models, window_logliks

    x, y, test = job["x"], job["y"], job["test"]
    h = job["hmm"]
    models = train_models(x[~test], y[~test], h["sectors"], h["n_states"], h["covariance"],
                          h["n_iter"], h["tol"], h["cov_floor"], job["seed"])
    ll = window_logliks(models, job["trials"], h["window"], job["frames"], h["window_start"])
    return {"ll": ll.astype(np.float64), "models": [m.state_dict() for m in models],
            "iterations": [len(m.history) for m in models]}


@stage("tactile.hmm", foreach=["ch2"], inputs=["tactile.hmm_features@{item}"],
       params=["tactile.hmm"],
       outputs=["error_over_time.parquet", "sector_errors.parquet", "traces.npy",
                "beta.parquet", "predictions.parquet", "models/"])
def hmm(ctx) -> None:
    """Train and cross-validate the sector HMMs; simulate real-time classification."""
    import numpy as np
    from safetensors.numpy import save_file

    from stages.tactile.hmm_experiment import beta_rule, error_rate_over_time, leads, sectors
    from stages.tactile.prep import object_angle
    from stages.tactile.steps.io import read_table, write_table

    P = ctx.item
    h = ctx.params.table("tactile.hmm")
    src = ctx.input(f"tactile.hmm_features@{P}")
    x = np.load(src / "features.npy").astype(np.float64)
    whole = np.load(src / "trials.npy").astype(np.float64)
    idx = read_table(src / "index.parquet")
    frames = np.asarray(idx["frames"])
    if h["angle_source"] == "commanded":
        angle = object_angle(idx["commanded_angle"])
    elif h["angle_source"] == "measured":
        angle = idx["label_angle"]
    else:
        raise MFMError(f"tactile.hmm.angle_source = {h['angle_source']!r}: expected "
                       f"\"commanded\" or \"measured\"")
    n_sec = int(h["sectors"])
    y = sectors(angle, n_sec)
    folds = np.unique(idx["session"])
    if len(folds) < 2:
        raise MFMError(f"tactile.hmm@{P}: the trials come from {len(folds)} session(s); "
                       f"session folds need at least 2")
    jobs = []
    for f in folds:
        test = np.asarray(idx["session"] == f)
        jobs.append({"x": x, "y": y, "test": test, "trials": whole[test],
                     "frames": frames[test], "hmm": dict(h),
                     "seed": ctx.seed(f"fold-{int(f)}") % (2**31)})
    results = ctx.map(run_fold, jobs, desc=f"tactile.hmm@{P} folds")
    t_steps = x.shape[1]  # the 500 ms the models train on and the figures read
    ll_all = np.zeros((len(y), n_sec, whole.shape[1]))
    fold_of = np.zeros(len(y), int)
    (ctx.out / "models").mkdir()
    for f, job, res in zip(folds, jobs, results, strict=True):
        ll_all[job["test"]] = res["ll"]
        fold_of[job["test"]] = int(f)
        tensors = {f"sector{s + 1}.{k}": np.ascontiguousarray(v)
                   for s, m in enumerate(res["models"]) for k, v in m.items()}
        save_file(tensors, str(ctx.out / "models" / f"fold-{int(f) + 1}.safetensors"))
    ll = ll_all[:, :, :t_steps]
    err_t = error_rate_over_time(ll, y)
    step_s = 0.01
    write_table(ctx.out / "error_over_time.parquet", {
        "step": np.arange(t_steps), "time_s": (np.arange(t_steps) + 1) * step_s,
        "error_rate": err_t})
    pred = ll[:, :, -1].argmax(axis=1)
    errors = np.zeros((len(folds), n_sec))
    counts = np.zeros((len(folds), n_sec))
    for i, f in enumerate(folds):
        m = fold_of == f
        for s in range(n_sec):
            ms = m & (y == s)
            counts[i, s] = ms.sum()
            errors[i, s] = (pred[ms] != s).sum()
    rate = errors.sum(axis=0) / np.maximum(counts.sum(axis=0), 1)
    write_table(ctx.out / "sector_errors.parquet", {
        "sector": np.arange(1, n_sec + 1), "errors_mean": errors.mean(axis=0),
        "trials_mean": counts.mean(axis=0), "error_rate": rate})
    traces = np.stack([ll[y == s].mean(axis=0) if (y == s).any()
                       else np.full((n_sec, t_steps), np.nan) for s in range(n_sec)])
    np.save(ctx.out / "traces.npy", traces.astype(np.float64))
    betas = beta_rule(ll_all, y, list(h["betas"]), step_s)
    lead_max = leads(ll_all).max(axis=1)  # the largest lead each trial reaches
    write_table(ctx.out / "beta.parquet", {k: [b[k] for b in betas] for k in betas[0]})
    write_table(ctx.out / "predictions.parquet", {
        "trial_id": idx["trial_id"], "session_file": idx["session_file"], "fold": fold_of,
        "sector": y + 1, "estimate_500ms": pred + 1, "correct": pred == y})
    ctx.metrics({
        "error_rate_500ms": float((pred != y).mean()),
        "error_rate_250ms": float(err_t[min(24, t_steps - 1)]),
        "sector_error_rate_500ms": [float(r) for r in rate],
        "sector_error_rate_max": float(rate.max()),
        "sector_with_max_error": int(rate.argmax() + 1),
        "folds": int(len(folds)),
        "window_start": h["window_start"],
        "em_iterations_max": int(max(max(r["iterations"]) for r in results)),
        "scored_s_median": float(np.median(frames) * step_s),
        "lead_max_median": float(np.median(lead_max)),
        "lead_max_p90": float(np.percentile(lead_max, 90)),
        "beta": betas,
    })
