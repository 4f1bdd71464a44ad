"""``tactile.images@ch3``: the tactile images of the selected trials (Chapter 3.3.2).

Per selected trial, the 41 frames of the last 410 ms of the perturbation, both sensors, through
stages/tactile/images.py. The window ends at the release (``tactile.images.window_end``): a
20 mm perturbation at 6 cm/s moves for only 0.39 s, so 410 ms ending where the motion ends
would reach back before its onset (docs/tactile-prep.md). Outputs images.npy (K, 20, 20)
float32, the electrode changes in counts interpolated (0 outside the electrodes' convex hull),
and index.parquet, one row per image: trial, session file, fold, sensor (0 = the instrumented
face's digit), step (0..40), the label angle and its sin and cos. The metrics give, per speed,
the fraction of frames whose shear is under 10 % of the trial's final shear and the earliest
frame's time after the onset.
"""

from __future__ import annotations

from pipeline import MFMError, stage


def image_frames(ctx, sel: dict, base) -> tuple[list, dict, list]:
    """The electrode changes behind the images: per selected trial and sensor, the (steps, 19)
    frames of the last ``tactile.images.steps`` frames up to the release (or the motion's end,
    ``tactile.images.window_end``), the index rows (trial, session file, fold, sensor, step,
    label angle, sin, cos) in the order images.npy holds them, and per trial its row in the
    baseline's trials table and the baseline rows of its frames (a slice). tactile.linear uses
    the same frames."""
    import numpy as np

    from stages.tactile.steps.io import load, read_table

    P = ctx.item
    rows = read_table(base / "trials.parquet")
    d_el, t_rel, trow = load(base, "delta_electrodes", "t_rel", "trial_row")
    steps = int(ctx.params["tactile.images.steps"])
    to_release = ctx.params["tactile.images.window_end"] == "release"
    key = {(f, int(t)): i for i, (f, t) in enumerate(zip(rows["session_file"], rows["trial_id"],
                                                         strict=True))}
    starts = np.searchsorted(trow, np.arange(len(rows["trial_id"]) + 1))
    frames, spans = [], []
    idx = {k: [] for k in ("trial_id", "session_file", "fold", "sensor", "step", "label_angle",
                           "sin", "cos")}
    for j in range(len(sel["trial_id"])):
        r = key[(sel["session_file"][j], int(sel["trial_id"][j]))]
        a, z = starts[r], starts[r + 1]
        if to_release:  # the baseline's frames run to the release
            end = z - a
        else:
            dur = (rows["t_perturbation_end"][r] - rows["t_perturbation_start"][r]) / 1e9
            end = int(np.searchsorted(t_rel[a:z], dur + 1e-6, side="right"))
        if end < steps:
            raise MFMError(f"tactile.images@{P}: {sel['session_file'][j]} trial "
                           f"{sel['trial_id'][j]} has {end} frames up to the window's end, "
                           f"fewer than {steps} (tactile.baseline.{P}.lead_s too short?)")
        spans.append((r, slice(a + end - steps, a + end)))
        block = d_el[spans[-1][1]]  # (steps, 2, 19)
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
    return frames, idx, spans


def shear_coverage(ctx, sel: dict, base, spans: list) -> dict:
    """Per speed: the fraction of image frames whose shear change is under 10 % of the trial's
    final one (tactile.labels' shear_change), and the earliest frame's time after the onset."""
    import numpy as np

    from stages.tactile.steps.io import load, read_table

    speeds = read_table(base / "trials.parquet")["speed"]
    dw, t_rel = load(base, "delta_wrench", "t_rel")
    out: dict[str, dict] = {}
    for j, (r, span) in enumerate(spans):
        speed = float(speeds[r])
        shear = np.hypot(dw[span, 0], dw[span, 1])
        final = max(float(sel["shear_change"][j]), 1e-9)
        o = out.setdefault(f"{speed:g}", {"frames": 0, "under": 0, "first_s": np.inf})
        o["frames"] += len(shear)
        o["under"] += int((shear < 0.1 * final).sum())
        o["first_s"] = min(o["first_s"], float(t_rel[span.start]))
    return {s: {"frames_under_10pct_shear": o["under"] / o["frames"],
                "earliest_frame_after_onset_s": round(o["first_s"], 4)}
            for s, o in sorted(out.items())}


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
    base = ctx.input(f"tactile.baseline@{P}")
    frames, idx, spans = image_frames(ctx, sel, base)
    imager = TactileImager(int(p["size"]))
    imgs = imager(np.concatenate(frames))
    np.save(ctx.out / "images.npy", imgs)
    write_table(ctx.out / "index.parquet", idx)
    ctx.metrics({"images": int(len(imgs)), "trials": int(len(sel["trial_id"])),
                 "steps_per_trial": int(p["steps"]), "pixels_inside_hull": int(imager.inside.sum()),
                 "pixel_abs_max": float(np.abs(imgs).max()), "window_end": p["window_end"],
                 "by_speed": shear_coverage(ctx, sel, base, spans)})
