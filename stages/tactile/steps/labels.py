"""``tactile.labels@P``: perturbation angles from the shear forces (eq. 3.1).

The change of the two shear forces of the object's sensor (distoproximal x, radioulnar y)
between the baseline and the end of the perturbation gives the direction the gripper moved
against the object; the label is the opposite, the handheld object moving against a fixed
gripper (+180 degrees). Output labels.parquet, one row per trial of tactile.baseline@P: the
label angle (rad, [0, 2 pi)), its sin and cos, the commanded angle, the actual-minus-commanded
difference (both as gripper motion, rad in [-pi, pi)) and the shear change (N).
"""

from __future__ import annotations

from pipeline import stage


@stage("tactile.labels", foreach=["ch2", "ch3"], inputs=["tactile.baseline@{item}"],
       params=["tactile.labels"], outputs=["labels.parquet"])
def labels(ctx) -> None:
    """Label each trial with the direction of its measured shear."""
    import math

    import numpy as np

    from stages.tactile.prep import object_angle, shear_angle, wrap
    from stages.tactile.steps.io import load, read_table, write_table

    src = ctx.input(f"tactile.baseline@{ctx.item}")
    rows = read_table(src / "trials.parquet")
    dw, t_rel, trow = load(src, "delta_wrench", "t_rel", "trial_row")
    w = ctx.params["tactile.labels.end_window_s"]
    n = len(rows["trial_id"])
    duration = (rows["t_perturbation_end"] - rows["t_perturbation_start"]) / 1e9
    dfx, dfy = np.zeros(n), np.zeros(n)
    starts = np.searchsorted(trow, np.arange(n + 1))
    for r in range(n):
        a, z = starts[r], starts[r + 1]
        m = (t_rel[a:z] > duration[r] - w - 1e-6) & (t_rel[a:z] <= duration[r] + 1e-6)
        d = dw[a:z][m].astype(np.float64).mean(axis=0)
        dfx[r], dfy[r] = d[0], d[1]
    gripper = shear_angle(dfx, dfy)
    label = object_angle(gripper)
    diff = wrap(gripper - rows["commanded_angle"])
    write_table(ctx.out / "labels.parquet", {
        "session_file": rows["session_file"], "trial_id": rows["trial_id"],
        "session": rows["session"], "label_angle": label, "sin": np.sin(label),
        "cos": np.cos(label), "commanded_angle": rows["commanded_angle"],
        "actual_minus_commanded": diff, "shear_change": np.hypot(dfx, dfy)})
    deg = np.degrees(diff)
    hist, edges = np.histogram(deg, bins=np.arange(-45, 50, 5))
    ctx.metrics({
        "trials": n,
        "actual_minus_commanded_deg_mean": float(deg.mean()),
        "actual_minus_commanded_deg_std": float(deg.std()),
        "actual_minus_commanded_deg_abs_p95": float(np.percentile(np.abs(deg), 95)),
        "actual_minus_commanded_deg_abs_max": float(np.abs(deg).max()),
        "actual_minus_commanded_hist": {"edges_deg": edges.tolist(), "counts": hist.tolist()},
        "shear_change_n_median": float(np.median(np.hypot(dfx, dfy))),
        "end_window_s": w, "label_shift_deg": math.degrees(math.pi),
    })
