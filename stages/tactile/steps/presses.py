"""``tactile.presses``: the ICRA 2019 network on a lab's real presses (docs/ingest.md).

For every press recording in ``tactile.presses.folder`` (written by ``mfm ingest``) and every
finger in it: the pretrained network's 3-D force on each usable frame against the reference
sensor's, after the rotation between the two frames fitted on one half of the contacts, for
both sign conventions of the reference (stages/tactile/presses.py). Without press recordings
the stage writes an empty result and the report says nothing of it; without the checkpoint it
says so and evaluates nothing.
"""

from __future__ import annotations

from pipeline import MFMError, stage


@stage("tactile.presses", params=["tactile.presses", "tactile.force_benchmark.checkpoint"],
       deps=["param:tactile.presses.folder", "param:tactile.force_benchmark.checkpoint"],
       outputs=["results.json"])
def presses(ctx) -> None:
    """Evaluate the pretrained force network on every ingested press recording."""
    import json

    from stages.logs.reader import LogError
    from stages.tactile.force_net import (
        CheckpointError,
        build_model,
        estimate_forces,
        read_checkpoint,
    )
    from stages.tactile.presses import contact_frames, evaluate, read_presses

    p = ctx.params.table("tactile.presses")
    folder = ctx.deps[p["folder"]]
    files = sorted(folder.glob("*.mcap")) if folder.is_dir() else []
    result: dict = {"recordings": [], "folder": p["folder"]}
    ckpt = ctx.deps[ctx.params["tactile.force_benchmark.checkpoint"]]
    if files and not (ckpt / "model.ckpt.index").exists():
        result["note"] = (f"{len(files)} press recordings but no ICRA 2019 checkpoint in "
                          f"{ctx.params['tactile.force_benchmark.checkpoint']}: nothing evaluated")
        ctx.log.warning(result["note"])
        files = []
    model = None
    for f in files:
        if model is None:
            try:
                model = build_model(read_checkpoint(ckpt))
            except CheckpointError as e:
                raise MFMError(f"tactile.presses: {e}") from None
        try:
            log = read_presses(f)
        except LogError as e:
            raise MFMError(f"tactile.presses: {e}") from None
        rec = {"file": f.name, "source": log.meta.get("source", ""),
               "ft_sign_stated": log.meta.get("ft_sign", ""), "contacts": len(log.contacts),
               "fingers": {}}
        for finger in log.fingers:
            fr, notes = contact_frames(log, finger, p["min_force_n"], p["pdc_gate"])
            force = estimate_forces(model, fr["electrodes"].astype("float32"), fr["pdc"],
                                    pdc_gate=p["pdc_gate"]).astype(float)
            res = evaluate(force, fr["reference"], fr["contact"])
            res["notes"] = notes
            rec["fingers"][finger] = res
            ctx.log.info("%s %s: %s", f.name, finger, {k: v for k, v in res.items()
                                                      if k != "conventions"})
        result["recordings"].append(rec)
    (ctx.out / "results.json").write_text(json.dumps(result, indent=1, sort_keys=True) + "\n")
    ctx.metrics({"recordings": len(result["recordings"])})
