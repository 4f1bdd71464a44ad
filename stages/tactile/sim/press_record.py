"""``tactile.record_presses``: simulated calibration presses, written as a lab's are ingested.

A recording stage (like ``tactile.record@ch2|ch3``): it writes data_raw/tactile/presses-sim/
only when that folder is empty and never overwrites it. Each finger of
``tactile.protocol.presses`` is a BioTac of its own (its own baselines and gains), pressed in its
own session on the press rig (stages/tactile/sim/press_rig.py), with a separate no-contact
recording before it. Its log goes through ``mfm ingest``'s own writer (the contacts found in the
force by the same rule, each with its no-contact window, the finger's checks), so
``tactile.presses`` reads a simulated press recording exactly as it reads a lab's; only the
provenance record differs ("simulation" instead of "ingest": the protocol, the seed, the
simulator's version).
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from pipeline import MFMError, stage
from stages.logs.recording import package_version, start_ns
from stages.tactile.sim.record import SENSOR_KEYS

#: The contacts are found in the force as a lab's are (docs/ingest.md, [trials]): the mapping
#: ``tactile.record_presses`` hands to the writer.
SEGMENTATION = {"threshold": 0.5, "min_contact_s": 0.2, "min_gap_s": 0.1, "tare_s": 0.2,
                "guard_s": 0.05}


def _mapping(finger: str):
    """The mapping a lab would write for this log: one BioTac, the F/T sensor's applied load in
    its own frame, contacts from the force."""
    from stages.ingest.mapping import BioTacMap, Mapping, TimeMap, TrialsMap, WrenchMap

    text = ("# written by tactile.record_presses (no file: the log is simulated)\n"
            "[trials]\nfrom = \"force\"\n"
            + "".join(f"{k} = {v}\n" for k, v in SEGMENTATION.items()))
    return Mapping(path=Path("tactile.record_presses"), text=text, kind="table",
                   experiment="presses", source=f"simulated presses ({finger})",
                   biotacs=[BioTacMap(name=finger, electrodes="simulated")],
                   wrench=WrenchMap(force="simulated", sign="applied", frame="ft_sensor"),
                   time=TimeMap(rate_hz=100.0), trials=TrialsMap(source="force", **SEGMENTATION))


def _recording(finger: str, log, t0_ns: int, nc_t0_ns: int):
    from stages.ingest.sources import Recording, Stream

    def stream(frames: dict, t_ns: np.ndarray, where: str) -> Stream:
        return Stream(where=where, time_ns=t_ns, electrodes=frames["electrodes"].astype(float),
                      pdc=frames["pdc"].astype(float), tdc=frames["tdc"].astype(float),
                      tac=frames["tac"].astype(float), pac=frames["pac"].astype(float))

    def ns(t: np.ndarray, base: int) -> np.ndarray:
        return base + np.rint(np.asarray(t) * 1e9).astype(np.int64)

    n_nc = len(log.no_contact["electrodes"])
    nc_t = ns(np.arange(1, n_nc + 1) * 0.01, nc_t0_ns)
    return Recording(source=Path(f"simulated-{finger}"),
                     biotacs={finger: stream(log.frames, ns(log.t, t0_ns), f"{finger} presses")},
                     wrench_where=f"{finger} F/T sensor", wrench_t=ns(log.wrench_t, t0_ns),
                     wrench=log.wrench, events=[],
                     baselines={finger: stream(log.no_contact, nc_t, f"{finger} no-contact")})


def landing_sites(log, frames_t_ns: np.ndarray, t0_ns: int) -> list[str]:
    """Where each press landed as the electrodes tell it (Lin's contact point, docs/sources.md,
    BioTac 4: on the tip where x > 0), at the middle of its hold, tared by the no-contact
    recording."""
    from stages.tactile.force_net import contact_point

    base = np.median(log.no_contact["electrodes"].astype(float), axis=0)
    out = []
    for rec in log.presses:
        s = rec["spec"]
        t_mid = t0_ns + int((rec["t_force"][0] + s.rise_s + s.hold_s / 2) * 1e9)
        k = min(int(np.searchsorted(frames_t_ns, t_mid)), len(frames_t_ns) - 1)
        tared = log.frames["electrodes"][k].astype(float) - base
        out.append("tip" if contact_point(tared[None])[0, 0] > 0 else "pad")
    return out


@stage("tactile.record_presses", recording=True,
       params=["tactile.protocol.presses", "tactile.sim", "tactile.record.source",
               "tactile.record.start_time", *(f"tactile.sensor.{k}" for k in SENSOR_KEYS)],
       outputs=["tactile/presses-sim/"])
def record_presses(ctx) -> None:
    """Simulate every finger's calibration presses; one press recording per finger."""
    import pybullet  # noqa: F401 - fail early, before any work, if it is missing

    from stages.ingest.write import write_presses
    from stages.tactile.sim.biotac import SensorInstance
    from stages.tactile.sim.press_rig import PressProtocol, PressRig, RigConfig
    from stages.tactile.sim.record import MODEL_VERSION, sensor_model
    from stages.tactile.sim.skin import SkinParams

    ctx.simulate_missing("tactile.record.source", "data_raw/tactile/presses-sim/",
                         "press recordings written by mfm ingest (docs/ingest.md)")
    pt = ctx.params.table("tactile.protocol.presses")
    protocol = PressProtocol.from_params(pt)
    sim = ctx.params.table("tactile.sim")
    cfg = RigConfig(physics_hz=int(sim["physics_hz"]), wrench_hz=int(pt["wrench_hz"]),
                    skin_normal_stiffness=sim["skin_normal_stiffness"],
                    skin=SkinParams(stiffness=sim["skin_stiffness"], damping=sim["skin_damping"],
                                    mu_static=sim["mu_static"], mu_kinetic=sim["mu_kinetic"]))
    rig = PressRig(cfg)
    sensor_params, nonideal = sensor_model(ctx)
    folder = ctx.out / "tactile" / "presses-sim"
    folder.mkdir(parents=True)
    metrics: dict = {}
    t_wall = time.perf_counter()
    for k, finger in enumerate(protocol.fingers):
        rng = ctx.rng(f"finger-{finger}").numpy
        sensor = SensorInstance.draw(rng)
        ft_bias = np.concatenate([rng.normal(0.0, 0.05, 3), rng.normal(0.0, 0.002, 3)])
        presses = protocol.finger_presses(rng)
        log = rig.run_finger(presses, sensor, rng, ft_bias, protocol.no_contact_s,
                             sensor_params)
        t0 = start_ns(ctx.params["tactile.record.start_time"], (k + 1) * 3600)  # an hour apart
        nc_t0 = t0 - int((protocol.no_contact_s + 60.0) * 1e9)     # a minute before
        rec = _recording(finger, log, t0, nc_t0)
        made_by = ("simulation", {
            "tool": "tactile.record_presses", "source": "simulation",
            "simulator": f"pybullet {package_version('pybullet')}",
            "biotac_model": MODEL_VERSION, **nonideal, "seed": ctx.seed(f"finger-{finger}"),
            "protocol": json.dumps(pt, sort_keys=True),
            "rig": json.dumps(dataclasses.asdict(cfg), sort_keys=True)})
        info = write_presses(rec, _mapping(finger), folder / f"{finger}.mcap", made_by=made_by)
        for w in info["warning_list"]:
            ctx.log.warning("%s: %s", finger, w)
        sites = [p.site for p in presses]
        landed = landing_sites(log, rec.biotacs[finger].time_ns, t0)
        hold = _hold_mask(log)
        metrics[finger] = {
            "presses": len(presses), "pad": sites.count("pad"), "tip": sites.count("tip"),
            "contacts_found": info["contacts"], "contacts_tared": info["tared"],
            "landed_where_commanded": sum(a == b for a, b in zip(sites, landed, strict=True)),
            "reference_minus_applied_n_max": float(np.abs(
                log.wrench[hold, :3] - log.applied[hold]).max()),
            "peak_normal_n": float(-log.wrench[:, 2].min()),
            "peak_shear_n": float(np.hypot(log.wrench[:, 0], log.wrench[:, 1]).max()),
            "frames": info["frames"]}
        if info["contacts"] != len(presses):
            raise MFMError(f"tactile.record_presses: {finger}: {len(presses)} presses but "
                           f"{info['contacts']} contacts found in its force (the rig or the "
                           f"segmentation is wrong)")
        ctx.log.info("%s: %s", finger, metrics[finger])
    ctx.metrics({"fingers": metrics, "wall_seconds": time.perf_counter() - t_wall})


def _hold_mask(log) -> np.ndarray:
    """The wrench samples inside every press's hold (settled: from 0.2 s into it)."""
    m = np.zeros(len(log.wrench_t), bool)
    for rec in log.presses:
        s, a = rec["spec"], rec["t_force"][0]
        m |= (log.wrench_t > a + s.rise_s + 0.2) & (log.wrench_t < a + s.rise_s + s.hold_s)
    return m
