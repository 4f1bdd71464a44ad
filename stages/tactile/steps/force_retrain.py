"""``tactile.force_retrain``: the ICRA 2019 architecture trained on our simulated sensor.

The benchmark's "retrained" variant (stages/tactile/sim/force_data.py): a force-estimation dataset
from the BioTac model (presses and shears over the whole pad), the original's weighted loss,
Adam. It lets the benchmark run without the pretrained download and separates what the
architecture can do from what the original training data taught it. Outputs
models/retrained.safetensors (the checkpoint's variable names and layouts) and
history.parquet (loss per epoch); the held-out median 3-D angle error is in the metrics.
"""

from __future__ import annotations

from pipeline import stage


@stage("tactile.force_retrain", params=["tactile.force_retrain"],
       outputs=["models/retrained.safetensors", "history.parquet"])
def force_retrain(ctx) -> None:
    """Simulate a force dataset and train the ICRA 2019 architecture on it."""
    import numpy as np
    from safetensors.numpy import save_file

    from pipeline import MFMError
    from stages.tactile.cnn import check_precision
    from stages.tactile.force_net import build_model, estimate_forces
    from stages.tactile.sim.force_data import export_weights, random_weights, simulate, train
    from stages.tactile.steps.io import write_table

    p = ctx.params.table("tactile.force_retrain")
    try:
        check_precision(p["precision"])
    except ValueError as e:
        raise MFMError(f"tactile.force_retrain.{e}") from None
    torch = ctx.torch
    data = simulate(int(p["samples"]), ctx.rng("data").numpy)
    held = simulate(int(p["held_out"]), ctx.rng("held-out").numpy)
    model = build_model(random_weights(ctx.rng("init").numpy))
    losses = train(model, data, int(p["epochs"]), int(p["batch"]), float(p["lr"]),
                   ctx.rng("batches").torch, p["precision"])
    pred = estimate_forces(model, held["tared"])
    cos = (pred * held["force"]).sum(axis=1) / np.maximum(
        np.linalg.norm(pred, axis=1) * np.linalg.norm(held["force"], axis=1), 1e-12)
    err = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    mag = np.abs(np.linalg.norm(pred, axis=1) - np.linalg.norm(held["force"], axis=1))
    (ctx.out / "models").mkdir()
    save_file({k: np.ascontiguousarray(v) for k, v in sorted(export_weights(model).items())},
              str(ctx.out / "models" / "retrained.safetensors"))
    write_table(ctx.out / "history.parquet", {"epoch": np.arange(len(losses)),
                                              "loss": np.array(losses)})
    del torch
    ctx.metrics({"samples": int(p["samples"]), "epochs": int(p["epochs"]),
                 "held_out_median_angle_deg": float(np.median(err)),
                 "held_out_median_magnitude_error_n": float(np.median(mag)),
                 "precision": p["precision"],
                 "final_loss": float(losses[-1])})
