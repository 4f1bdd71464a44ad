"""``tactile.baseline@P``: subtract each trial's stable-grasp baseline (Chapters 2.2, 3.3.2).

Chapter 3: the mean of the 3 s of stable grasp before the perturbation; Chapter 2: the initial
static grasp, likewise (window lengths are params). A trial whose baseline window is not
covered by frames or is not static (largest per-electrode std above a bound) is a bad trial.
Outputs, for the frames from ``lead_s`` before the perturbation to the release:
delta_electrodes.npy (M, 2, 19), delta_pdc.npy (M, 2), delta_wrench.npy (M, 6) float32,
t_rel.npy (M,) seconds from the perturbation's start, trial_row.npy (M,), and trials.parquet
(the kept trials with their baseline statistics).
"""

from __future__ import annotations

from pipeline import MFMError, stage


@stage("tactile.baseline", foreach=["ch2", "ch3"], inputs=["tactile.trials@{item}"],
       params=["tactile.baseline.{item}", "tactile.trials.on_bad_trial",
               "tactile.trials.max_bad_fraction"],
       outputs=["trials.parquet", "delta_electrodes.npy", "delta_pdc.npy", "delta_wrench.npy",
                "t_rel.npy", "trial_row.npy"])
def baseline(ctx) -> None:
    """Subtract the stable-grasp baseline of every trial."""
    import numpy as np

    from stages.tactile.prep import baseline_stats, baseline_window, subtract_baseline
    from stages.tactile.steps.io import load, read_table, write_table

    P = ctx.item
    src = ctx.input(f"tactile.trials@{P}")
    b = ctx.params.table(f"tactile.baseline.{P}")
    mode = ctx.params["tactile.trials.on_bad_trial"]
    rows = read_table(src / "trials.parquet")
    el, pdc, wr, t_ns, trow = load(src, "electrodes", "pdc", "wrench", "time_ns", "trial_row")
    win_ns, lead_ns = int(b["window_s"] * 1e9), int(b["lead_s"] * 1e9)
    need = int(b["window_s"] / 0.01 * b["min_coverage"])
    starts = np.searchsorted(trow, np.arange(len(rows["trial_id"]) + 1))
    keep, dropped, spreads, counts = [], [], [], []
    out = {k: [] for k in ("el", "pdc", "wr", "t", "row")}
    for r in range(len(rows["trial_id"])):
        a, z = starts[r], starts[r + 1]
        t = t_ns[a:z]
        p0 = int(rows["t_perturbation_start"][r])
        lo = max(p0 - win_ns, int(rows["t_baseline_start"][r]))
        m = baseline_window(t, lo, p0)
        name = f"{rows['session_file'][r]} trial {rows['trial_id'][r]}"
        if m.sum() < need:
            dropped.append({"trial": name, "reason": f"baseline too short: {int(m.sum())} frames "
                            f"of stable grasp, need {need} (tactile.baseline.{P}.window_s)"})
            continue
        base_el, spread = baseline_stats(el[a:z][m])
        if spread > b["max_spread"]:
            dropped.append({"trial": name, "reason": f"baseline not static: an electrode's std "
                            f"is {spread:.1f} counts > {b['max_spread']} "
                            f"(tactile.baseline.{P}.max_spread)"})
            continue
        base_pdc, _ = baseline_stats(pdc[a:z][m])
        base_wr, _ = baseline_stats(wr[a:z][m])
        sel = (t >= p0 - lead_ns) & (t <= int(rows["t_release"][r]))
        # electrodes: the impedance change, baseline - raw (raw counts fall under compression),
        # so compression is positive as in the dissertation's images; PDC and wrench: raw - base
        out["el"].append(-subtract_baseline(el[a:z][sel], base_el))
        out["pdc"].append(subtract_baseline(pdc[a:z][sel], base_pdc))
        out["wr"].append(subtract_baseline(wr[a:z][sel], base_wr))
        out["t"].append(((t[sel] - p0) / 1e9).astype(np.float32))
        out["row"].append(np.full(int(sel.sum()), len(keep), np.int32))
        keep.append(r)
        spreads.append(spread)
        counts.append(int(m.sum()))
    total = len(rows["trial_id"])
    if dropped and mode == "fail":
        raise MFMError(f"tactile.baseline@{P}: {dropped[0]['trial']}: {dropped[0]['reason']}"
                       + (f" (and {len(dropped) - 1} more)" if len(dropped) > 1 else ""))
    if len(dropped) > ctx.params["tactile.trials.max_bad_fraction"] * total:
        raise MFMError(f"tactile.baseline@{P}: {len(dropped)} of {total} trials have a bad "
                       f"baseline; first: {dropped[0]['trial']}: {dropped[0]['reason']}")
    kept = {k: v[keep] for k, v in rows.items()}
    kept["baseline_frames"] = np.array(counts, np.int64)
    kept["baseline_spread"] = np.array(spreads, np.float64)
    write_table(ctx.out / "trials.parquet", kept)
    for name, key in (("delta_electrodes", "el"), ("delta_pdc", "pdc"),
                      ("delta_wrench", "wr"), ("t_rel", "t"), ("trial_row", "row")):
        np.save(ctx.out / f"{name}.npy", np.concatenate(out[key]))
    ctx.metrics({"trials": len(keep), "dropped": len(dropped), "dropped_trials": dropped,
                 "baseline_spread_max": float(max(spreads)),
                 "baseline_spread_median": float(np.median(spreads))})
