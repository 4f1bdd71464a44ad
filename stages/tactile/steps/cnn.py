"""``tactile.cnn@ch3``: the direction CNN, one model per cross-validation fold (3.3.3, 3.3.5).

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


def fold_jobs(ctx, c: dict, images, **per_fold) -> tuple[list[int], list[dict], str]:
    """(folds, one job per fold, device) for a network stage: the images, the fold, the
    tactile.cnn settings, threads and the fold's seed, and ``per_fold`` (a name -> function of
    the fold, or a value for every fold)."""
    from stages.tactile.steps.io import read_table

    folds = sorted(set(read_table(images / "index.parquet")["fold"].tolist()))
    train, device = training_setup(ctx, c)
    jobs = [{"images": images, "fold": f, "channels": c["channels"], "sensor": c["sensor"],
             "train": train, "threads": ctx.threads, "seed": ctx.seed(f"fold-{f}") % 2**31,
             "device": device, **{k: v(f) if callable(v) else v for k, v in per_fold.items()}}
            for f in folds]
    return folds, jobs, device


def save_fold_models(out, folds: list[int], results: list[dict]) -> None:
    """models/fold-N.safetensors (N = fold + 1) from each fold worker's ``state``."""
    (out / "models").mkdir()
    for f, r in zip(folds, results, strict=True):
        save_weights(out / "models" / f"fold-{f + 1}.safetensors", r["state"])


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
    train = {k: c[k] for k in ("lr", "weight_decay", "batch_size", "epochs", "precision")}
    return train, device


def save_weights(path, state: dict) -> None:
    import numpy as np
    from safetensors.numpy import save_file

    save_file({k: np.ascontiguousarray(v) for k, v in sorted(state.items())}, str(path))


@stage("tactile.cnn", foreach=["ch3"], inputs=["tactile.images@{item}"],
       params=["tactile.cnn"],
       outputs=["models/", "train_history.parquet", "test_history.parquet",
                "predictions.parquet"])
def cnn(ctx) -> None:
    """Train the direction CNN of every fold and predict its test images."""
    import numpy as np

    from stages.tactile.steps.io import write_table

    c = ctx.params.table("tactile.cnn")
    images = ctx.input(f"tactile.images@{ctx.item}")
    folds, jobs, device = fold_jobs(ctx, c, images)
    results = ctx.map(train_fold, jobs, desc=f"tactile.cnn@{ctx.item} folds")
    _, rows = image_rows(images, c["channels"], c["sensor"])
    save_fold_models(ctx.out, folds, results)
    hist, test_hist, preds = [], [], []
    for f, r in zip(folds, results, strict=True):
        hist += [(f, i, v) for i, v in enumerate(r["batch_mse"])]
        test_hist += [(f, e, v) for e, v in enumerate(r["test_mse"])]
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
    ctx.metrics({"folds": len(folds), "test_mse_final": [r["test_mse"][-1] for r in results],
                 "precision": c["precision"], "device": device,
                 "iterations_per_fold": len(results[0]["batch_mse"]),
                 "images": int(len(rows["fold"]))})
