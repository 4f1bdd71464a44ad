"""``tactile.mve@ch3``: the MVE variance network of each fold (3.3.4, 3.3.6).

Phase 1 is the fold's direction CNN from tactile.cnn (the mean network trained alone on the
MSE, on the fold's training images). Phase 2 trains the variance network (same architecture,
exponential output) on eq. 3.3 with the mean network frozen. Phase 3 trains both jointly on
eq. 3.3 in its beta-NLL form (params joint_beta 0.5 and joint_lr_factor, a tenth of the
learning rate; joint_beta = 0 is eq. 3.3 as printed): with the plain joint NLL
the 1/var factor of the most certain images pulled the mean network off and every variance grew.
Phases 2 and 3 use the same training images as phase 1. Nix and Weigend held out a separate
subset, so the variance is not fitted to residuals the mean network has memorised; that would
cost the mean network (and Table 3.1) part of its training data. Instead the variance output
starts at log(MSE) (Sluijterman et al. 2023), and tactile.evaluate reports the empirical
coverage of each interval on the test fold, which shows whether the intervals are too narrow.
Outputs models/fold-N.safetensors (mean and variance networks), predictions.parquet (test
images: mean sin/cos and variances) and train_history.parquet (the loss per iteration).
"""

from __future__ import annotations

from pipeline import stage


def train_fold(job: dict) -> dict:
    import numpy as np
    from safetensors.numpy import load_file

    from stages.tactile.cnn import TactileCNN, TrainConfig, predict, train_mve
    from stages.tactile.steps.cnn import fold_setup

    torch, g, dev, x, y, rows, test = fold_setup(job)
    xt, yt = torch.from_numpy(x[~test]).to(dev), torch.from_numpy(y[~test]).to(dev)
    mean_net = TactileCNN(in_channels=x.shape[1], head="direction")
    mean_net.load_state_dict({k: torch.from_numpy(v) for k, v in load_file(job["cnn"]).items()})
    var_net = TactileCNN(in_channels=x.shape[1], head="variance")
    var_net.scale.copy_(mean_net.scale)
    mean_net.to(dev)
    var_net.to(dev)
    losses = train_mve(mean_net, var_net, xt, yt, TrainConfig(**job["train"]),
                       job["variance_epochs"], job["joint_epochs"], g,
                       joint_lr_factor=job["joint_lr_factor"], joint_beta=job["joint_beta"])
    xv = torch.from_numpy(x[test]).to(dev)
    mean, var = predict(mean_net, xv).cpu().numpy(), predict(var_net, xv).cpu().numpy()
    mean_net.cpu()
    var_net.cpu()
    state = {f"mean.{k}": v.detach().numpy().copy() for k, v in mean_net.state_dict().items()}
    state |= {f"var.{k}": v.detach().numpy().copy() for k, v in var_net.state_dict().items()}
    return {"state": state, "mean": mean, "var": var, "losses": losses,
            "test_rows": np.nonzero(test)[0]}


MVE_ARRAYS = ("mean", "var", "losses", "test_rows")


@stage("tactile.mve_fold", foreach="tactile.undersample.n_folds",
       inputs=["tactile.images@ch3", "tactile.cnn_fold@{item}"],
       params=["tactile.cnn", "tactile.mve"],
       outputs=["model.safetensors", *(f"{k}.npy" for k in MVE_ARRAYS)])
def mve_fold(ctx) -> None:
    """Train one fold's variance network on top of that fold's direction CNN (it starts as
    soon as the fold's CNN is done, not when all five are)."""
    from stages.tactile.steps.cnn import CHAPTER, fold_job, fold_of, save_arrays, save_weights

    c = ctx.params.table("tactile.cnn")
    m = ctx.params.table("tactile.mve")
    images = ctx.input(f"tactile.images@{CHAPTER}")
    cnn = ctx.input(f"tactile.cnn_fold@{ctx.item}", "model.safetensors")
    job, device = fold_job(
        ctx, c, images, fold_of(ctx, images), f"tactile.mve@{CHAPTER}", cnn=str(cnn),
        **{k: m[k] for k in ("variance_epochs", "joint_epochs", "joint_lr_factor",
                             "joint_beta")})
    r = train_fold(job)
    save_weights(ctx.out / "model.safetensors", r["state"])
    save_arrays(ctx.out, {k: r[k] for k in MVE_ARRAYS})
    ctx.metrics({"fold": job["fold"] + 1, "precision": c["precision"], "device": device})


@stage("tactile.mve", foreach=["ch3"], inputs=["tactile.images@{item}", "tactile.mve_fold"],
       params=["tactile.cnn", "tactile.mve"], outputs=["models/", "predictions.parquet",
                                                        "train_history.parquet"])
def mve(ctx) -> None:
    """The folds' variance networks together: their models and every test image's mean and
    variance."""
    import shutil

    import numpy as np

    from stages.tactile.steps.cnn import fold_device, fold_inputs, image_rows, load_arrays
    from stages.tactile.steps.io import write_table

    c = ctx.params.table("tactile.cnn")
    images = ctx.input(f"tactile.images@{ctx.item}")
    folds, dirs = fold_inputs(ctx, images, "tactile.mve_fold")
    results = [load_arrays(d, MVE_ARRAYS) for d in dirs]
    _, rows = image_rows(images, c["channels"], c["sensor"])
    (ctx.out / "models").mkdir()
    for f, d in zip(folds, dirs, strict=True):
        shutil.copyfile(d / "model.safetensors", ctx.out / "models" / f"fold-{f + 1}.safetensors")
    order = np.concatenate([r["test_rows"] for r in results])
    mean = np.concatenate([r["mean"] for r in results])
    var = np.concatenate([r["var"] for r in results])
    write_table(ctx.out / "predictions.parquet", {
        "row": order, "fold": rows["fold"][order], "trial_id": rows["trial_id"][order],
        "session_file": rows["session_file"][order], "label_angle": rows["label_angle"][order],
        "sin": mean[:, 0], "cos": mean[:, 1], "var_sin": var[:, 0], "var_cos": var[:, 1]})
    write_table(ctx.out / "train_history.parquet", {
        "fold": [f for f, r in zip(folds, results, strict=True) for _ in r["losses"]],
        "iteration": [i for r in results for i in range(len(r["losses"]))],
        "mve_loss": [float(v) for r in results for v in r["losses"]]})
    ctx.metrics({"folds": len(folds), "precision": c["precision"], "device": fold_device(dirs),
                 "var_sin_median": float(np.median(var[:, 0])),
                 "var_cos_median": float(np.median(var[:, 1]))})
