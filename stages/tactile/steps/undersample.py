"""``tactile.undersample@ch3``: equalise the measured angles over the contact plane, 5 folds.

Arm compliance bends the actual directions away from the commanded 10-degree grid (3.3.1), so
the trials are undersampled until every angle bin holds the same count (as many as the emptiest
bin, at most target_trials / n_bins), seeded, with the bins centred on the directions 0, 30, ...
deg (``bin_edges = "centred"``) or starting at 0 (``"from_zero"``), and dealt into folds
stratified by bin: each test fold is 20 % of the trials with the same angle distribution.
Output selection.parquet (the selected trials with their bin and fold); the histograms before
and after are in the metrics.
"""

from __future__ import annotations

from pipeline import MFMError, stage


@stage("tactile.undersample", foreach=["ch3"], inputs=["tactile.labels@{item}"],
       params=["tactile.undersample"], outputs=["selection.parquet"])
def undersample(ctx) -> None:
    """Undersample to a uniform angle distribution and assign stratified folds."""
    import math

    import numpy as np

    from stages.tactile.prep import angle_bins, stratified_folds
    from stages.tactile.prep import undersample as pick
    from stages.tactile.steps.io import read_table, take, write_table

    u = ctx.params.table("tactile.undersample")
    lab = read_table(ctx.input(f"tactile.labels@{ctx.item}", "labels.parquet"))
    n_bins = int(u["n_bins"])
    shift = math.pi / n_bins if u["bin_edges"] == "centred" else 0.0  # half a bin
    bins = angle_bins(lab["label_angle"] + shift, n_bins)
    rng = ctx.rng("undersample").numpy
    idx = pick(bins, n_bins, int(u["target_trials"]), rng)
    if len(idx) == 0:
        empty = [b for b in range(n_bins) if not (bins == b).any()]
        raise MFMError(f"tactile.undersample@{ctx.item}: bins {empty[:8]} of {n_bins} hold no "
                       f"trial, so a uniform subset is empty; use fewer bins "
                       f"(tactile.undersample.n_bins) or record more trials")
    folds = stratified_folds(bins[idx], int(u["n_folds"]), ctx.rng("folds").numpy)
    sel = take(lab, idx)
    sel["bin"] = bins[idx]
    sel["fold"] = folds
    sel["label_row"] = idx
    write_table(ctx.out / "selection.parquet", sel)
    before = np.bincount(bins, minlength=n_bins)
    after = np.bincount(bins[idx], minlength=n_bins)
    # how many trials a uniform subset keeps with other equal bins (edges from 0 and shifted by
    # half a bin): the dissertation's 1,560 = n x (its emptiest bin) for its own n and data
    sizes = {}
    for n in (6, 8, 10, 12, 15, 18, 20, 24, 30, 36, 40, 60, 72):
        half = math.pi / n
        sizes[str(n)] = {
            "edges_from_0": n * int(np.bincount(angle_bins(lab["label_angle"], n),
                                                minlength=n).min()),
            "edges_shifted_half_bin": n * int(np.bincount(
                angle_bins(lab["label_angle"] + half, n), minlength=n).min())}
    ctx.metrics({"trials_before": int(len(bins)), "trials_after": int(len(idx)),
                 "uniform_subset_sizes": sizes,
                 "per_bin": int(after[0]), "n_bins": n_bins, "bin_edges": u["bin_edges"],
                 "hist_before": before.tolist(), "hist_after": after.tolist(),
                 "fold_sizes": np.bincount(folds, minlength=int(u["n_folds"])).tolist()})
