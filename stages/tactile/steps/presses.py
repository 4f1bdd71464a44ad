"""``tactile.presses``: the ICRA 2019 network on a lab's real presses (docs/ingest.md).

For every press recording in ``tactile.presses.folder`` (written by ``mfm ingest``) and every
finger in it: the pretrained network's 3-D force on each usable frame against the reference
sensor's, after the rotation between the two frames fitted on one half and tested on the
other, with every decision the data forced said in the result (the tare of each contact, the
gate, the split, the sign convention; stages/tactile/presses.py). Without press recordings the
stage writes an empty result and the report says nothing of it; without the checkpoint it says
so and evaluates nothing.
"""

from __future__ import annotations

from pipeline import MFMError, stage


def finger_metrics(rec: dict) -> dict:
    """What ``mfm show`` lists per recording and finger."""
    out = {}
    for finger, r in rec["fingers"].items():
        m = {"contacts": r.get("contacts"), "frames_fit": r.get("frames_fit"),
             "frames_test": r.get("frames_test"), "gate": r.get("gate"),
             "split": r.get("split"),
             "tares": sorted({t["tare"] for t in r.get("tares", [])})}
        if "median_deg" in r:
            m.update(median_deg=round(r["median_deg"], 2),
                     baseline_median_deg=round(r["baseline_mean_direction_median_deg"], 2),
                     magnitude_ratio=round(r["magnitude_ratio_median"], 3),
                     sign_used=r["sign_used"], sign_stated=rec["ft_sign_stated"])
        if "note" in r:
            m["note"] = r["note"]
        out[f"{rec['file']} {finger}"] = m
    return out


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
    from stages.tactile.presses import evaluate_finger, read_presses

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
    metrics: dict = {}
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
               "absent_fields": log.meta.get("absent_fields", "none"),
               "force_level": log.rest_level[1], "fingers": {}}
        for finger in log.fingers:
            res = evaluate_finger(
                log, finger, lambda e, _pdc, net=model: estimate_forces(net, e.astype("float32")),
                min_force_n=p["min_force_n"], pdc_gate=p["pdc_gate"],
                min_contacts=p["min_contacts"], sign_margin_deg=p["sign_margin_deg"])
            rec["fingers"][finger] = res
            for w in res["warnings"]:
                ctx.log.warning("%s %s", f.name, w)
            ctx.log.info("%s %s: %s", f.name, finger,
                         {k: v for k, v in res.items() if k not in ("conventions", "tares")})
        result["recordings"].append(rec)
        metrics |= finger_metrics(rec)
    (ctx.out / "results.json").write_text(json.dumps(result, indent=1, sort_keys=True) + "\n")
    ctx.metrics({"recordings": len(result["recordings"]), **metrics})
