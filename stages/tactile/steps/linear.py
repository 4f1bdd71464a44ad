"""``tactile.linear@ch3``: the simplest baseline beside the direction CNN (Table 3.1, Fig. 3.5).

Least squares from the electrode changes behind each image (the 19 of the CNN's sensor, or the
38 of both with ``tactile.cnn.channels = "both"``) plus a constant to the label's (sin, cos),
fitted per fold on the other folds' frames as the CNN is trained; the estimate is the direction
of the fitted (sin, cos). The frames are the images' own (tactile.images' image_frames, checked
against its index), so both models see the same data. Outputs predictions.parquet with the
CNN's columns and row order, which tactile.evaluate treats as it treats the CNN's.
"""

from __future__ import annotations

from pipeline import stage


def fit_direction(x_train, y_train, x_test):
    """(sin, cos) of x_test from the least-squares affine map fitted on (x_train, y_train)."""
    import numpy as np

    a = np.column_stack([x_train, np.ones(len(x_train))])
    w, *_ = np.linalg.lstsq(a, y_train, rcond=None)
    return np.column_stack([x_test, np.ones(len(x_test))]) @ w


@stage("tactile.linear", foreach=["ch3"],
       inputs=["tactile.undersample@{item}", "tactile.baseline@{item}", "tactile.images@{item}"],
       params=["tactile.images.steps", "tactile.images.window_end", "tactile.cnn.channels",
               "tactile.cnn.sensor"],
       outputs=["predictions.parquet"])
def linear(ctx) -> None:
    """Fit the linear direction baseline of every fold and predict its test frames."""
    import numpy as np

    from pipeline import MFMError
    from stages.tactile.evaluation import direction_targets
    from stages.tactile.steps.cnn import image_rows
    from stages.tactile.steps.images import image_frames
    from stages.tactile.steps.io import read_table, write_table

    P = ctx.item
    sel = read_table(ctx.input(f"tactile.undersample@{P}", "selection.parquet"))
    frames, idx, _ = image_frames(ctx, sel, ctx.input(f"tactile.baseline@{P}"))
    el = np.concatenate(frames).astype(np.float64)          # (K, 19), images.npy's order
    images = ctx.input(f"tactile.images@{P}")
    try:  # the CNN's rows and channels, from the images' own index
        picks, rows = image_rows(images, ctx.params["tactile.cnn.channels"],
                                 int(ctx.params["tactile.cnn.sensor"]))
    except ValueError as e:
        raise MFMError(str(e)) from None
    made = read_table(images / "index.parquet")
    for k in ("trial_id", "sensor", "step"):
        if not np.array_equal(np.asarray(idx[k]), made[k]):
            raise MFMError(f"tactile.linear@{P}: the frames behind tactile.images@{P} differ "
                           f"from this selection's ({k}); rerun tactile.images@{P}")
    x = np.concatenate([el[p] for p in picks], axis=1)      # (N, 19 x channels)
    y = direction_targets(rows["label_angle"]).astype(np.float64)
    est = np.zeros((len(x), 2))
    folds = sorted(set(rows["fold"].tolist()))
    for f in folds:
        test = rows["fold"] == f
        est[test] = fit_direction(x[~test], y[~test], x[test])
    order = np.concatenate([np.nonzero(rows["fold"] == f)[0] for f in folds])
    write_table(ctx.out / "predictions.parquet", {
        "row": order, "fold": rows["fold"][order], "trial_id": rows["trial_id"][order],
        "session_file": rows["session_file"][order], "step": rows["step"][order],
        "label_angle": rows["label_angle"][order], "sin": est[order, 0].astype(np.float32),
        "cos": est[order, 1].astype(np.float32)})
    ctx.metrics({"folds": len(folds), "frames": int(len(x)), "features": int(x.shape[1]) + 1})
