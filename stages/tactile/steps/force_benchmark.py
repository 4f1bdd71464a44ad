"""``tactile.force_benchmark@ch3``: the ICRA 2019 force network on our test frames (Figure 3.5).

For exactly the frames of tactile.images (same trials, same 41 steps, same folds), the tared
electrodes of the instrumented face's BioTac go through the pretrained network; its 3-D force
is projected into the contact plane (stages/tactile/force_net.py, 30 degree contact angle) and
its direction compared with the labels, as our CNN's is. Tare: the network was trained on raw
minus the no-contact baseline, so the tare here is the mean of the first frames after the
``grasp`` event, while the fingers are still open (not the stable-grasp baseline the CNN uses).

The checkpoint is a raw input (param tactile.force_benchmark.checkpoint; README: where to get
it). When it is absent the stage says so in its log and metrics and runs the retrained variant
(tactile.force_retrain) alone; it never fails for that. A checkpoint that is present but
corrupt is an error. Outputs: by_direction.parquet and error_rate_curve.parquet (models
"icra19", "retrained" and our "cnn", per fold and over all folds), predictions.parquet (per
frame and network: the force and its in-plane angle).
"""

from __future__ import annotations

from pipeline import MFMError, stage


@stage("tactile.force_benchmark", foreach=["ch3"],
       inputs=["tactile.trials@{item}", "tactile.images@{item}", "tactile.cnn@{item}",
               "tactile.force_retrain"],
       params=["tactile.force_benchmark", "tactile.protocol.{item}.contact_angle_deg",
               "tactile.images.window_end"],
       deps=["param:tactile.force_benchmark.checkpoint"],
       outputs=["by_direction.parquet", "error_rate_curve.parquet", "predictions.parquet"])
def force_benchmark(ctx) -> None:
    """Run the pretrained ICRA 2019 network on the test frames and compare directions."""
    import math

    import numpy as np

    from stages.tactile.evaluation import (
        abs_direction_error,
        angle_error_deg,
        by_model,
        error_by_direction,
        error_rate_at,
        error_rate_curves,
    )
    from stages.tactile.force_net import estimate_forces, in_plane_angle
    from stages.tactile.steps.io import read_table, write_table

    P = ctx.item
    b = ctx.params.table("tactile.force_benchmark")
    models, note = _models(ctx, P, b)
    tared, pdc_t, gated, idx, sel, no_pdc = _test_frames(ctx, P, b)
    contact = math.radians(ctx.params[f"tactile.protocol.{P}.contact_angle_deg"])
    label = idx["label_angle"][sel]
    fold = idx["fold"][sel]
    cnn = read_table(ctx.input(f"tactile.cnn@{P}", "predictions.parquet"))
    err_c = abs_direction_error(cnn["sin"], cnn["cos"], cnn["label_angle"])
    results = [("cnn", err_c, cnn["label_angle"], cnn["fold"])]
    preds = {k: [] for k in ("model", "fold", "trial_id", "session_file", "step", "label_angle",
                             "fx", "fy", "fz", "in_plane_angle", "abs_error_deg")}
    metrics = {"pretrained": "used" if "icra19" in models else "missing",
               "pdc_gate": (f"tared PDC > {b['pdc_gate']:g}" if not no_pdc else
                            f"tared PDC > {b['pdc_gate']:g}, except the sessions without PDC "
                            f"({', '.join(sorted(no_pdc))}): not gated"),
               "frames": int(len(label)),
               "median_error_deg_cnn": float(np.median(err_c))}
    proximal = (np.degrees(label) >= 125) & (np.degrees(label) <= 235)
    for name, model in models.items():
        force = estimate_forces(model, tared)
        force[gated & (pdc_t <= float(b["pdc_gate"]))] = 0.0   # the network's own PDC gate
        # the network's force is the fingertip's on the object (along the gripper's motion):
        # the label convention (object against a fixed gripper) is the opposite direction
        angle = np.mod(in_plane_angle(force, contact) + math.pi, 2 * math.pi)
        err = np.abs(angle_error_deg(angle, label))
        results.append((name, err, label, fold))
        for k, v in (("model", np.full(len(angle), name)), ("fold", fold),
                     ("trial_id", idx["trial_id"][sel]),
                     ("session_file", idx["session_file"][sel]), ("step", idx["step"][sel]),
                     ("label_angle", label), ("fx", force[:, 0]), ("fy", force[:, 1]),
                     ("fz", force[:, 2]), ("in_plane_angle", angle), ("abs_error_deg", err)):
            preds[k].append(v)
        metrics[f"median_error_deg_{name}"] = float(np.median(err))
        metrics[f"mean_error_deg_{name}_proximal_125_235"] = (
            float(err[proximal].mean()) if proximal.any() else float("nan"))
        metrics[f"error_rate_{name}_at"] = {f"u{u:g}": float(error_rate_at(err, u)[0])
                                            for u in (5.0, 10.0, 15.0)}
    us = np.arange(0.0, 180.0 + 1e-9, float(b["curve_step_deg"]))
    write_table(ctx.out / "error_rate_curve.parquet",
                by_model([(name, error_rate_curves(err, fo, us)) for name, err, _, fo in results]))
    write_table(ctx.out / "by_direction.parquet",
                by_model([(name, error_by_direction(err, lab, fo))
                          for name, err, lab, fo in results]))
    write_table(ctx.out / "predictions.parquet", {k: np.concatenate(v) for k, v in preds.items()})
    if note:
        metrics["note"] = note
    ctx.metrics(metrics)


def _models(ctx, P: str, b: dict) -> tuple[dict, str | None]:
    """The retrained network, and the pretrained one where its checkpoint is (else a note
    that says where to get it)."""
    from safetensors.numpy import load_file

    from stages.tactile.force_net import CheckpointError, build_model, read_checkpoint

    ckpt = ctx.deps[b["checkpoint"]]
    source = "https://github.com/balakumar-s/biotac_force_net (tf_models/icra19/momentum/" \
             "checkpoints, BSD licence)"
    models = {"retrained": build_model(load_file(str(ctx.input(
        "tactile.force_retrain", "models/retrained.safetensors"))))}
    note = None
    if (ckpt / "model.ckpt.index").exists():
        try:
            models = {"icra19": build_model(read_checkpoint(ckpt)), **models}
        except CheckpointError as e:
            raise MFMError(f"tactile.force_benchmark@{P}: {e}") from None
    else:
        # the param as written (workspace-relative by default), never the absolute path: an
        # output must not depend on where the workspace lies
        note = (f"no ICRA 2019 checkpoint in {b['checkpoint']}: only the retrained variant "
                f"runs; get "
                f"model.ckpt.index and model.ckpt.data-00000-of-00001 from {source}")
        ctx.log.warning(note)
    return models, note


def _test_frames(ctx, P: str, b: dict) -> tuple:
    """The first sensor's tared electrodes and PDC over each test trial's image window (the
    images' frames), whether each frame is PDC-gated, and the images' index rows used."""
    import numpy as np

    from stages.tactile.steps.io import load, read_table
    from stages.tactile.trials import lacks

    tr = ctx.input(f"tactile.trials@{P}")
    rows = read_table(tr / "trials.parquet")
    el, pdc, t_ns, trow = load(tr, "electrodes", "pdc", "time_ns", "trial_row")
    idx = read_table(ctx.input(f"tactile.images@{P}", "index.parquet"))
    sel = idx["sensor"] == 0
    steps = int(idx["step"].max()) + 1
    key = {(f, int(t)): i for i, (f, t) in enumerate(zip(rows["session_file"], rows["trial_id"],
                                                         strict=True))}
    starts = np.searchsorted(trow, np.arange(len(rows["trial_id"]) + 1))
    n_tare = int(b["tare_frames"])
    # the images' window: its last frame at the release or at the motion's end (tactile.images)
    end_at = ("t_release" if ctx.params["tactile.images.window_end"] == "release"
              else "t_perturbation_end")
    # a session without PDC (absent_fields) holds zeros there: the network's PDC gate would
    # zero every force, so its frames are not gated
    no_pdc = set(lacks(rows, "pdc"))
    tared, pdc_t, gated = [], [], []
    trials = list(dict.fromkeys(zip(idx["session_file"][sel], idx["trial_id"][sel],
                                    strict=True)))
    for f, tid in trials:
        r = key[(f, int(tid))]
        a, z = starts[r], starts[r + 1]
        tare = el[a:a + n_tare, 0].astype(np.float64).mean(axis=0)
        tare_p = pdc[a:a + n_tare, 0].astype(np.float64).mean()
        end = a + int(np.searchsorted(t_ns[a:z], rows[end_at][r], side="right"))
        if end - a < steps:
            raise MFMError(f"tactile.force_benchmark@{P}: {f} trial {tid}: fewer than {steps} "
                           f"frames before the images' window ends ({end_at})")
        tared.append(el[end - steps:end, 0] - tare)
        pdc_t.append(pdc[end - steps:end, 0] - tare_p)
        gated.append(np.full(steps, f not in no_pdc))
    tared = np.concatenate(tared).astype(np.float32)
    pdc_t = np.concatenate(pdc_t)
    gated = np.concatenate(gated)
    return tared, pdc_t, gated, idx, sel, no_pdc
