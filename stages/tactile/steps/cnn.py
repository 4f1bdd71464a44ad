"""``tactile.cnn@ch3``: the direction CNN, one model per cross-validation fold (3.3.3, 3.3.5).

Each fold trains in a stage of its own (``tactile.cnn_fold@1`` .. ``@n_folds``), so the folds
share the run's cores with every other stage and the MVE fold that needs fold k starts as soon
as fold k is done; ``tactile.cnn@ch3`` gathers them. A fold's seed is the one the single
five-fold stage gave it (derived from the name ``tactile.cnn@ch3``), so the split left every
network's bits as they were.

Each fold trains on the images of the other folds (80 %) and predicts its own (20 %). Outputs:
models/fold-N.safetensors (weights and the input scale), train_history.parquet (fold,
iteration, training-batch MSE), test_history.parquet (fold, epoch, test MSE) for Figure 3.4,
and predictions.parquet (every test image: fold, trial, step, label and estimated sin/cos).
"""

from __future__ import annotations

from pipeline import stage


def image_rows(folder, channels: str, sensor: int):
    """(image indices per channel, index rows of the first channel) of tactile.images' outputs.

    channels "one": sensor ``sensor``'s image; "both": the two sensors as two channels."""
    import numpy as np

    from stages.tactile.steps.io import read_table, take

    idx = read_table(folder / "index.parquet")
    if channels == "one":
        picks = [np.nonzero(idx["sensor"] == sensor)[0]]
    elif channels == "both":
        picks = [np.nonzero(idx["sensor"] == s)[0] for s in (0, 1)]
    else:
        raise ValueError(f"tactile.cnn.channels = {channels!r}: expected \"one\" or \"both\"")
    return picks, take(idx, picks[0])


def load_images(folder, channels: str, sensor: int):
    """(x (N, C, 20, 20) float32, y (N, 2), index rows) from tactile.images' outputs."""
    import numpy as np

    from stages.tactile.evaluation import direction_targets

    picks, rows = image_rows(folder, channels, sensor)
    imgs = np.load(folder / "images.npy", mmap_mode="r")
    x = np.stack([np.asarray(imgs[p]) for p in picks], axis=1)
    return x.astype(np.float32), direction_targets(rows["label_angle"]), rows


def fold_setup(job: dict):
    """In a fold worker: torch configured for the job (threads, deterministic, its seed), a
    generator with that seed, the device, and the images split into the fold's training part
    and its test part. Returns (torch, generator, device, x, y, rows, test mask)."""
    from pipeline.context import configure_torch
    from stages.tactile.cnn import resolve_device

    torch = configure_torch(job["threads"], job["seed"])
    g = torch.Generator()
    g.manual_seed(job["seed"])
    dev = resolve_device(job["device"])  # in this worker too: CUDA's deterministic settings
    x, y, rows = load_images(job["images"], job["channels"], job["sensor"])
    return torch, g, dev, x, y, rows, rows["fold"] == job["fold"]


#: the chapter whose images the networks train on, and the stage whose name the folds' seeds
#: come from (the seeds of the single five-fold stage the folds were split out of, so each
#: fold's network is the same bits as before the split)
CHAPTER = "ch3"


def fold_of(ctx, images) -> int:
    """The 0-based fold of a per-fold stage (``@1`` is fold 0), checked against the images."""
    from pipeline import MFMError
    from stages.tactile.steps.io import read_table

    f = int(ctx.item) - 1
    folds = sorted(set(read_table(images / "index.parquet")["fold"].tolist()))
    if f not in folds:
        raise MFMError(f"{ctx.name}: tactile.images@{CHAPTER} has no images of fold {f + 1} "
                       f"(its folds: {', '.join(str(k + 1) for k in folds)}); "
                       f"tactile.undersample.n_folds and the images disagree")
    return f


def fold_job(ctx, c: dict, images, fold: int, seed_stage: str, **extra) -> tuple[dict, str]:
    """(the job of one fold, device) for a network fold stage: the images, the fold, the
    tactile.cnn settings, threads, and the fold's seed as stage ``seed_stage`` derives it."""
    from pipeline.context import derive_seed

    train, device = training_setup(ctx, c)
    seed = derive_seed(int(ctx.params["seed"]), seed_stage, f"fold-{fold}") % 2**31
    return ({"images": images, "fold": fold, "channels": c["channels"], "sensor": c["sensor"],
             "train": train, "threads": ctx.threads, "seed": seed, "device": device, **extra},
            device)


def fold_inputs(ctx, images, fold_stage: str) -> tuple[list[int], list]:
    """(the folds of the images, each fold's output folder of ``fold_stage``) for a gather
    stage; an error names a fold whose stage is missing (n_folds smaller than the folds)."""
    from pipeline import MFMError
    from stages.tactile.steps.io import read_table

    folds = sorted(set(read_table(images / "index.parquet")["fold"].tolist()))
    dirs = []
    for f in folds:
        try:
            dirs.append(ctx.input(f"{fold_stage}@{f + 1}"))
        except MFMError:
            raise MFMError(f"{ctx.name}: the images have fold {f + 1} but there is no "
                           f"{fold_stage}@{f + 1} (tactile.undersample.n_folds and the images "
                           f"disagree)") from None
    return folds, dirs


def save_arrays(out, arrays: dict) -> None:
    """One .npy per array (np.save is byte-stable; an .npz carries the zip's clock)."""
    import numpy as np

    for k, v in arrays.items():
        np.save(out / f"{k}.npy", np.asarray(v), allow_pickle=False)


def load_arrays(folder, names) -> dict:
    import numpy as np

    return {k: np.load(folder / f"{k}.npy", allow_pickle=False) for k in names}


def fold_device(dirs) -> str:
    """The device the fold stages trained on (each states it in its metrics)."""
    import json

    from pipeline.child import METRICS_FILE

    devices = {json.loads((d / METRICS_FILE).read_text())["device"] for d in dirs}
    return devices.pop() if len(devices) == 1 else "mixed: " + ", ".join(sorted(devices))


def train_fold(job: dict) -> dict:
    """Worker: train and test one fold's direction CNN."""
    import numpy as np

    from stages.tactile.cnn import TactileCNN, TrainConfig, predict, train_direction

    torch, g, dev, x, y, rows, test = fold_setup(job)
    xt, yt = torch.from_numpy(x[~test]).to(dev), torch.from_numpy(y[~test]).to(dev)
    xv, yv = torch.from_numpy(x[test]).to(dev), torch.from_numpy(y[test]).to(dev)
    model = TactileCNN(in_channels=x.shape[1], head="direction")
    model.scale.fill_(float(xt.std()) or 1.0)
    model.to(dev)
    batch_mse, test_mse = train_direction(model, xt, yt, xv, yv, TrainConfig(**job["train"]), g)
    pred = predict(model, xv).cpu().numpy()
    model.cpu()
    return {"state": {k: v.detach().numpy().copy() for k, v in model.state_dict().items()},
            "batch_mse": batch_mse, "test_mse": test_mse, "pred": pred,
            "test_rows": np.nonzero(test)[0]}


def training_setup(ctx, c: dict) -> tuple[dict, str]:
    """(TrainConfig fields, device) from the tactile.cnn params, or an MFMError saying why
    the precision or the device cannot run here."""
    from pipeline import MFMError
    from stages.tactile.cnn import check_precision, resolve_device

    try:
        check_precision(c["precision"])
        device = resolve_device(c["device"])
    except ValueError as e:
        raise MFMError(f"{ctx.name}: tactile.cnn.{e}") from None
    train = {k: c[k] for k in ("lr", "weight_decay", "batch_size", "epochs", "precision",
                               "memory_format", "conv_grad")}
    return train, device


def save_weights(path, state: dict) -> None:
    import numpy as np
    from safetensors.numpy import save_file

    save_file({k: np.ascontiguousarray(v) for k, v in sorted(state.items())}, str(path))


FOLD_ARRAYS = ("batch_mse", "test_mse", "pred", "test_rows")


@stage("tactile.cnn_fold", foreach="tactile.undersample.n_folds",
       inputs=[f"tactile.images@{CHAPTER}"], params=["tactile.cnn"],
       outputs=["model.safetensors", *(f"{k}.npy" for k in FOLD_ARRAYS)])
def cnn_fold(ctx) -> None:
    """Train one fold's direction CNN and predict its test images (one stage per fold, so an
    MVE fold starts as soon as its own CNN fold is done, and the folds share the cores with
    every other stage)."""
    c = ctx.params.table("tactile.cnn")
    images = ctx.input(f"tactile.images@{CHAPTER}")
    job, device = fold_job(ctx, c, images, fold_of(ctx, images), f"tactile.cnn@{CHAPTER}")
    r = train_fold(job)
    save_weights(ctx.out / "model.safetensors", r["state"])
    save_arrays(ctx.out, {k: r[k] for k in FOLD_ARRAYS})
    ctx.metrics({"fold": job["fold"] + 1, "test_mse_final": r["test_mse"][-1],
                 "precision": c["precision"], "device": device,
                 "iterations": len(r["batch_mse"])})


@stage("tactile.cnn", foreach=[CHAPTER], inputs=["tactile.images@{item}", "tactile.cnn_fold"],
       params=["tactile.cnn"],
       outputs=["models/", "train_history.parquet", "test_history.parquet",
                "predictions.parquet"])
def cnn(ctx) -> None:
    """The folds' direction CNNs together: their models and every test image's prediction."""
    import shutil

    import numpy as np

    from stages.tactile.steps.io import write_table

    c = ctx.params.table("tactile.cnn")
    images = ctx.input(f"tactile.images@{ctx.item}")
    folds, dirs = fold_inputs(ctx, images, "tactile.cnn_fold")
    results = [load_arrays(d, FOLD_ARRAYS) for d in dirs]
    _, rows = image_rows(images, c["channels"], c["sensor"])
    (ctx.out / "models").mkdir()
    for f, d in zip(folds, dirs, strict=True):
        shutil.copyfile(d / "model.safetensors", ctx.out / "models" / f"fold-{f + 1}.safetensors")
    hist, test_hist, preds = [], [], []
    for f, r in zip(folds, results, strict=True):
        hist += [(f, i, float(v)) for i, v in enumerate(r["batch_mse"])]
        test_hist += [(f, e, float(v)) for e, v in enumerate(r["test_mse"])]
        preds.append((r["test_rows"], r["pred"]))
    write_table(ctx.out / "train_history.parquet",
                {"fold": [h[0] for h in hist], "iteration": [h[1] for h in hist],
                 "batch_mse": [h[2] for h in hist]})
    write_table(ctx.out / "test_history.parquet",
                {"fold": [h[0] for h in test_hist], "epoch": [h[1] for h in test_hist],
                 "test_mse": [h[2] for h in test_hist]})
    order = np.concatenate([p[0] for p in preds])
    est = np.concatenate([p[1] for p in preds])
    write_table(ctx.out / "predictions.parquet", {
        "row": order, "fold": rows["fold"][order], "trial_id": rows["trial_id"][order],
        "session_file": rows["session_file"][order], "step": rows["step"][order],
        "label_angle": rows["label_angle"][order], "sin": est[:, 0], "cos": est[:, 1]})
    device = fold_device(dirs)
    ctx.metrics({"folds": len(folds),
                 "test_mse_final": [float(r["test_mse"][-1]) for r in results],
                 "precision": c["precision"], "device": device,
                 "iterations_per_fold": len(results[0]["batch_mse"]),
                 "images": int(len(rows["fold"]))})
