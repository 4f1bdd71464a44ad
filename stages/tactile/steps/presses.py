"""``tactile.presses``: the ICRA 2019 network on presses against a force/torque reference.

Two kinds of press recording, read by one rule (stages/tactile/presses.py): the simulated
calibration presses of ``tactile.record_presses`` (always; data_raw/tactile/presses-sim/) and a
lab's own, ingested by ``mfm ingest`` into ``tactile.presses.folder`` (docs/ingest.md; none is
fine). For every recording and finger: the pretrained network's 3-D force on each usable frame
against the reference sensor's, after the rotation between the two frames fitted on one half and
tested on the other, with every decision the data forced said in the result (the tare of each
contact, the gate, the split, the sign convention), the error on the frames that land on the
pad and on the tip (Lin's contact point), and the sensor's own figures of docs/sources.md,
BioTac 3 (stages/tactile/sensor_stats.py) beside the real fingers'. Without the checkpoint the
network is not evaluated (said), the sensor's figures still are.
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


def evaluate_recording(path, model, p: dict, log_to) -> dict:
    """One press recording: every finger's network errors (when ``model``) and figures."""
    from stages.logs.reader import LogError
    from stages.tactile.force_net import estimate_forces
    from stages.tactile.presses import (
        contact_frames,
        evaluate_finger,
        on_tip,
        read_presses,
        sensor_figures,
    )

    try:
        log = read_presses(path)
    except LogError as e:
        raise MFMError(f"tactile.presses: {e}") from None
    rec = {"file": path.name, "source": log.meta.get("source", ""),
           "ft_sign_stated": log.meta.get("ft_sign", ""), "contacts": len(log.contacts),
           "absent_fields": log.meta.get("absent_fields", "none"),
           "force_level": log.rest_level[1], "fingers": {}}
    kw = dict(min_force_n=p["min_force_n"], pdc_gate=p["pdc_gate"])
    for finger in log.fingers:
        fr = contact_frames(log, finger, **kw)          # once, for the network and the figures
        tip = on_tip(fr.electrodes)
        if model is not None:
            res = evaluate_finger(
                log, finger, lambda e, _pdc, net=model: estimate_forces(net, e.astype("float32")),
                min_contacts=p["min_contacts"], sign_margin_deg=p["sign_margin_deg"],
                frames=fr, tip=tip, **kw)
        else:
            res = {"note": "not evaluated: no ICRA 2019 checkpoint", "warnings": []}
        res["sensor"] = sensor_figures(log, finger, frames=fr, tip=tip, **kw)
        rec["fingers"][finger] = res
        for w in res["warnings"]:
            log_to.warning("%s %s", path.name, w)
        log_to.info("%s %s: %s", path.name, finger,
                    {k: v for k, v in res.items() if k not in ("conventions", "tares", "sensor")})
    return rec


@stage("tactile.presses", inputs=["tactile.record_presses"],
       params=["tactile.presses", "tactile.force_benchmark.checkpoint"],
       deps=["param:tactile.presses.folder", "param:tactile.force_benchmark.checkpoint"],
       outputs=["results.json"])
def presses(ctx) -> None:
    """Evaluate the pretrained force network on the simulated and every ingested press
    recording; the sensor's figures of each finger."""
    import json

    from stages.tactile.force_net import CheckpointError, build_model, read_checkpoint

    p = ctx.params.table("tactile.presses")
    folder = ctx.deps[p["folder"]]
    lab = sorted(folder.glob("*.mcap")) if folder.is_dir() else []
    sim = sorted(ctx.input("tactile.record_presses", "tactile/presses-sim").glob("*.mcap"))
    result: dict = {"recordings": [], "simulated": [], "folder": p["folder"]}
    ckpt = ctx.deps[ctx.params["tactile.force_benchmark.checkpoint"]]
    model = None
    if (ckpt / "model.ckpt.index").exists():
        try:
            model = build_model(read_checkpoint(ckpt))
        except CheckpointError as e:
            raise MFMError(f"tactile.presses: {e}") from None
    else:
        result["note"] = (f"no ICRA 2019 checkpoint in "
                          f"{ctx.params['tactile.force_benchmark.checkpoint']}: the network is "
                          f"not evaluated on the {len(sim)} simulated and {len(lab)} lab press "
                          f"recordings (the sensor's figures are)")
        ctx.log.warning(result["note"])
    metrics: dict = {}
    for kind, files in (("simulated", sim), ("recordings", lab)):
        for f in files:
            rec = evaluate_recording(f, model, p, ctx.log)
            result[kind].append(rec)
            metrics |= finger_metrics(rec) if kind == "recordings" else {
                f"sim {k}": v for k, v in finger_metrics(rec).items()}
    (ctx.out / "results.json").write_text(json.dumps(result, indent=1, sort_keys=True,
                                                     default=float) + "\n")
    ctx.metrics({"recordings": len(result["recordings"]), "simulated": len(result["simulated"]),
                 **metrics})
