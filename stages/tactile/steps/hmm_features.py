"""``tactile.hmm_features@ch2``: the 40-dim observations of Chapter 2 (eq. 2.1).

Per trial, the first 500 ms of the perturbation (50 steps at 100 Hz): x_t = {e_1, pdc_1, e_2,
pdc_2}, the baseline-subtracted electrode and pressure changes of both sensors. Outputs
features.npy (n, 50, 40) float32 (what the models train on), trials.npy (n, T_max, 40) float32
with every frame from the perturbation's start to the release (the trial's end; NaN after it,
what the real-time windows are scored on) and index.parquet (trial, session file, session =
fold, the commanded and the label angle, speed, grip level, frames = the trial's length in
trials.npy).
"""

from __future__ import annotations

from pipeline import MFMError, stage


@stage("tactile.hmm_features", foreach=["ch2"],
       inputs=["tactile.baseline@{item}", "tactile.labels@{item}"],
       params=["tactile.hmm_features"],
       outputs=["features.npy", "trials.npy", "index.parquet"])
def hmm_features(ctx) -> None:
    """Stack the 40-dim observation sequences of every trial."""
    import numpy as np

    from stages.tactile.steps.io import load, read_table, write_table
    from stages.tactile.trials import lacks

    P = ctx.item
    steps = int(ctx.params["tactile.hmm_features.steps"])
    base = ctx.input(f"tactile.baseline@{P}")
    rows = read_table(base / "trials.parquet")
    no_pdc = lacks(rows, "pdc")
    if no_pdc:
        raise MFMError(f"tactile.hmm_features@{P}: {', '.join(no_pdc)}: the recording has no "
                       f"PDC (its absent_fields), and Chapter 2's observations (eq. 2.1) are "
                       f"the electrodes and the PDC of both sensors; nothing was trained. "
                       f"Record PDC, or use the Chapter 3 chain (its images need only the "
                       f"electrodes)")
    lab = read_table(ctx.input(f"tactile.labels@{P}", "labels.parquet"))
    d_el, d_pdc, t_rel, trow = load(base, "delta_electrodes", "delta_pdc", "t_rel", "trial_row")
    starts = np.searchsorted(trow, np.arange(len(rows["trial_id"]) + 1))
    whole = []
    for r in range(len(rows["trial_id"])):
        a, z = starts[r], starts[r + 1]
        first = int(np.searchsorted(t_rel[a:z], 0.005))  # the first frame after the start
        if z - a - first < steps:
            raise MFMError(f"tactile.hmm_features@{P}: {rows['session_file'][r]} trial "
                           f"{rows['trial_id'][r]} has {z - a - first} frames after the "
                           f"perturbation's start, fewer than {steps}")
        e, p = d_el[a:z][first:], d_pdc[a:z][first:]
        whole.append(np.concatenate([e[:, 0], p[:, :1], e[:, 1], p[:, 1:]], axis=1))
    assert (lab["trial_id"] == rows["trial_id"]).all()
    frames = np.array([len(w) for w in whole])
    trials = np.full((len(whole), int(frames.max()), 40), np.nan, np.float32)
    for i, w in enumerate(whole):
        trials[i, :len(w)] = w
    np.save(ctx.out / "features.npy", trials[:, :steps].copy())
    np.save(ctx.out / "trials.npy", trials)
    write_table(ctx.out / "index.parquet", {
        "trial_id": rows["trial_id"], "session_file": rows["session_file"],
        "session": rows["session"], "commanded_angle": rows["commanded_angle"],
        "label_angle": lab["label_angle"], "speed": rows["speed"],
        "grip_level": rows["grip_level"], "frames": frames})
    ctx.metrics({"trials": len(whole), "steps": steps, "dims": 40,
                 "trial_frames_min": int(frames.min()), "trial_frames_max": int(frames.max()),
                 "sessions": int(len(np.unique(rows["session"])))})
