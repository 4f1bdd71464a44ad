"""``tactile.images@ch3``: the tactile images of the selected trials (Chapter 3.3.2).

Per selected trial, the 41 frames of the last 410 ms of the perturbation (ending at its end),
both sensors, through stages/tactile/images.py. Outputs images.npy (K, 20, 20) float32, the
electrode changes in counts interpolated (0 outside the electrodes' convex hull), and
index.parquet, one row per image: trial, session file, fold, sensor (0 = the instrumented
face's digit), step (0..40), the label angle and its sin and cos.
"""

from __future__ import annotations

from pipeline import MFMError, stage


def image_frames(ctx, sel: dict, base) -> tuple[list, dict]:
    """The electrode changes behind the images: per selected trial and sensor, the (steps, 19)
    frames of the last ``tactile.images.steps`` frames up to the perturbation's end, and the
    index rows (trial, session file, fold, sensor, step, label angle, sin, cos), in the order
    images.npy holds them. tactile.linear uses the same frames."""
    import numpy as np

    from stages.tactile.steps.io import load, read_table

    P = ctx.item
    rows = read_table(base / "trials.parquet")
    d_el, t_rel, trow = load(base, "delta_electrodes", "t_rel", "trial_row")
    steps = int(ctx.params["tactile.images.steps"])
    key = {(f, int(t)): i for i, (f, t) in enumerate(zip(rows["session_file"], rows["trial_id"],
                                                         strict=True))}
    starts = np.searchsorted(trow, np.arange(len(rows["trial_id"]) + 1))
    frames, idx = [], {k: [] for k in ("trial_id", "session_file", "fold", "sensor", "step",
                                       "label_angle", "sin", "cos")}
    for j in range(len(sel["trial_id"])):
        r = key[(sel["session_file"][j], int(sel["trial_id"][j]))]
        a, z = starts[r], starts[r + 1]
        dur = (rows["t_perturbation_end"][r] - rows["t_perturbation_start"][r]) / 1e9
        end = int(np.searchsorted(t_rel[a:z], dur + 1e-6, side="right"))
        if end < steps:
            raise MFMError(f"tactile.images@{P}: {sel['session_file'][j]} trial "
                           f"{sel['trial_id'][j]} has {end} frames up to the perturbation's "
                           f"end, fewer than {steps} (tactile.baseline.{P}.lead_s too short?)")
        block = d_el[a:z][end - steps:end]  # (steps, 2, 19)
        for s in range(2):
            frames.append(block[:, s, :])
            n = steps
            idx["trial_id"] += [int(sel["trial_id"][j])] * n
            idx["session_file"] += [sel["session_file"][j]] * n
            idx["fold"] += [int(sel["fold"][j])] * n
            idx["sensor"] += [s] * n
            idx["step"] += list(range(n))
            for c in ("label_angle", "sin", "cos"):
                idx[c] += [float(sel[c][j])] * n
    return frames, idx


@stage("tactile.images", foreach=["ch3"],
       inputs=["tactile.undersample@{item}", "tactile.baseline@{item}"],
       params=["tactile.images"], outputs=["images.npy", "index.parquet"])
def images(ctx) -> None:
    """Interpolate the electrode changes of the selected trials into 20 x 20 images."""
    import numpy as np

    from stages.tactile.images import TactileImager
    from stages.tactile.steps.io import read_table, write_table

    P = ctx.item
    p = ctx.params.table("tactile.images")
    sel = read_table(ctx.input(f"tactile.undersample@{P}", "selection.parquet"))
    frames, idx = image_frames(ctx, sel, ctx.input(f"tactile.baseline@{P}"))
    imager = TactileImager(int(p["size"]))
    imgs = imager(np.concatenate(frames))
    np.save(ctx.out / "images.npy", imgs)
    write_table(ctx.out / "index.parquet", idx)
    ctx.metrics({"images": int(len(imgs)), "trials": int(len(sel["trial_id"])),
                 "steps_per_trial": int(p["steps"]), "pixels_inside_hull": int(imager.inside.sum()),
                 "pixel_abs_max": float(np.abs(imgs).max())})
