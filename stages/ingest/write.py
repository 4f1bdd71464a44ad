"""Check what was read, write it in the raw layout with its provenance, all or nothing.

Checks (each an :class:`IngestError` naming the file, the topic or column, and the row or time):
times present and strictly increasing in every stream, 19 electrodes (sources.py), no NaN and
no value outside or at the rails of the 12-bit counts (a saturated electrode or PDC), a finite
force below the sensor's stated range, and trial events that tactile.trials accepts. Every
output is written to artifacts/tmp first, read back with the pipeline's own reader, and only
then moved into data_raw/; an output that exists is never overwritten, and when one of several
outputs fails none is kept.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stages.ingest.mapping import IngestError, Mapping
from stages.ingest.segment import Contact, rest_level, segment
from stages.ingest.sources import Recording, Stream

PERTURBATION_TOPICS = {
    "/biotac/left": "mfm_msgs/msg/BioTac",
    "/biotac/right": "mfm_msgs/msg/BioTac",
    "/object/wrench": "geometry_msgs/msg/WrenchStamped",
    "/trial/events": "mfm_msgs/msg/TrialEvent",
}
PRESS_WRENCH, PRESS_EVENTS = "/ft/wrench", "/press/events"


def _where(s_where: str, table: bool, header: bool, i: int, t_ns: int) -> str:
    at = f"row {i + 1 + int(header)}" if table else f"t={t_ns / 1e9:.3f} s"
    return f"{s_where}, {at}"


def check_times(where: str, t: np.ndarray, table: bool, header: bool) -> None:
    if len(t) == 0:
        raise IngestError(where, "no samples")
    back = np.nonzero(np.diff(t) <= 0)[0]
    if len(back):
        i = int(back[0]) + 1
        raise IngestError(_where(where, table, header, i, int(t[i])),
                          f"time does not increase ({t[i - 1] / 1e9:.6f} s, then "
                          f"{t[i] / 1e9:.6f} s; {len(back)} such places; expected strictly "
                          f"increasing times)")


def check_counts(s: Stream, name: str, v: np.ndarray, m: Mapping, table: bool) -> None:
    """Raw 12-bit counts: finite, inside 0-4095 and not at a rail (saturated)."""
    lo, hi = m.saturation
    vv = v.reshape(len(v), -1)
    if len(s.columns.get(name, [])) == vv.shape[1]:      # tables: the column names
        labels = [f"{name} {c}" for c in s.columns[name]]
    elif vv.shape[1] == 1:
        labels = [name]
    else:                                                   # electrodes 1-19 (biotac.md)
        labels = [f"electrode {k + 1}" for k in range(vv.shape[1])]
    outside = np.isfinite(vv) & ((vv < 0) | (vv > 4095))
    for what, bad in (("NaN or missing", ~np.isfinite(vv)),
                      ("outside the 12-bit counts 0-4095", outside),
                      (f"saturated (at the rail {lo} or {hi})", (vv <= lo) | (vv >= hi))):
        rows = np.nonzero(bad.any(axis=1))[0]
        if len(rows):
            i = int(rows[0])
            k = int(np.argmax(bad[i]))
            raise IngestError(_where(s.where, table, m.header, i, int(s.time_ns[i])),
                              f"{labels[k]} is {what} ({vv[i, k]:g}; {len(rows)} frames "
                              f"like it)")


def check(rec: Recording, m: Mapping) -> None:
    table = m.kind == "table"
    for streams in (rec.biotacs, rec.baselines):
        for s in streams.values():
            check_times(s.where, s.time_ns, table, m.header)
            check_counts(s, "electrodes", s.electrodes, m, table)
            if s.pdc is not None:
                check_counts(s, "pdc", s.pdc, m, table)
    check_times(rec.wrench_where, rec.wrench_t, table, m.header)
    bad = np.nonzero(~np.isfinite(rec.wrench).all(axis=1))[0]
    if len(bad):
        i = int(bad[0])
        raise IngestError(_where(rec.wrench_where, table, m.header, i, int(rec.wrench_t[i])),
                          f"NaN or missing force/torque ({len(bad)} samples like it)")
    if m.wrench.range_n is not None:
        sat = np.nonzero((np.abs(rec.wrench[:, :3]) >= m.wrench.range_n).any(axis=1))[0]
        if len(sat):
            i = int(sat[0])
            raise IngestError(_where(rec.wrench_where, table, m.header, i, int(rec.wrench_t[i])),
                              f"force saturated (a component at or beyond wrench.range_n = "
                              f"{m.wrench.range_n} N; {len(sat)} samples like it)")


def provenance(rec: Recording, m: Mapping) -> dict[str, str]:
    """The ``ingest`` metadata record: source files' hashes and the mapping, no machine paths."""
    files = []
    for p in rec.files:
        h = hashlib.sha256()
        with open(p, "rb") as f:
            for block in iter(lambda f=f: f.read(1 << 20), b""):
                h.update(block)
        rel = p.relative_to(rec.source) if p.is_relative_to(rec.source) else Path(p.name)
        files.append({"file": rel.as_posix() if rec.source.is_dir() else p.name,
                      "sha256": h.hexdigest(), "bytes": p.stat().st_size})
    from importlib.metadata import PackageNotFoundError, version

    try:
        rb = version("rosbags")
    except PackageNotFoundError:
        rb = "not installed"
    return {"tool": "mfm ingest", "reader": f"rosbags {rb}" if m.kind == "bag" else "numpy",
            "source_name": rec.source.name, "sources": json.dumps(files, sort_keys=True),
            "mapping_file": m.path.name, "mapping": m.text,
            "mapping_sha256": hashlib.sha256(m.text.encode()).hexdigest()}


def _int_counts(v: np.ndarray | None, n: int, width: int | None = None) -> np.ndarray:
    if v is None:
        return np.zeros((n,) if width is None else (n, width), np.int64)
    return np.rint(v).astype(np.int64)


def _biotac_msgs(topic: str, frame: str, s: Stream) -> list[tuple[int, str, bytes]]:
    from stages.logs import cdr

    n = len(s.time_ns)
    el, pdc = _int_counts(s.electrodes, n, 19), _int_counts(s.pdc, n)
    tdc, tac, pac = _int_counts(s.tdc, n), _int_counts(s.tac, n), _int_counts(s.pac, n, 22)
    return [(int(s.time_ns[i]), topic, cdr.biotac(int(s.time_ns[i]), frame, int(pdc[i]),
                                                   int(tdc[i]), int(tac[i]), pac[i].tolist(),
                                                   el[i].tolist())) for i in range(n)]


def _wrench_msgs(topic: str, frame: str, t: np.ndarray, w: np.ndarray
                 ) -> list[tuple[int, str, bytes]]:
    from stages.logs import cdr

    return [(int(t[i]), topic, cdr.wrench_stamped(int(t[i]), frame, w[i].tolist()))
            for i in range(len(t))]


def absent_fields(rec: Recording) -> str:
    out = sorted({f for s in rec.biotacs.values() for f in ("pdc", "tdc", "tac", "pac")
                  if getattr(s, f) is None})
    return ", ".join(out) or "none"


def in_ft_frame(rec: Recording, m: Mapping) -> np.ndarray:
    """The wrench with the mapping's rotation and sign: the load applied to the sensor."""
    r = np.asarray(m.wrench.rotation, float)
    sign = 1.0 if m.wrench.sign == "applied" else -1.0
    return sign * np.hstack([rec.wrench[:, :3] @ r.T, rec.wrench[:, 3:] @ r.T])


def _write(path: Path, topics: dict[str, str], metadata: dict[str, dict],
           msgs: list[tuple[int, str, bytes]]) -> None:
    from stages.logs.mcap_io import RawLogWriter

    order = {t: k for k, t in enumerate(topics)}
    msgs.sort(key=lambda x: (x[0], order[x[1]]))
    with open(path, "wb") as f:
        w = RawLogWriter(f, topics)
        for name, rec in metadata.items():
            w.metadata(name, rec)
        for t, topic, data in msgs:
            w.write(topic, t, data)
        w.finish()


def _rate(t: np.ndarray) -> float:
    return round(float(1e9 / np.median(np.diff(t))), 3) if len(t) > 1 else float("nan")


def write_session(rec: Recording, m: Mapping, session: int, path: Path) -> dict:
    """A perturbation recording as ``session-NN.mcap`` (docs/raw-logs.md)."""
    from stages.logs import cdr

    if not rec.events:
        raise IngestError(rec.source, f"no trial events on {m.trials.topic or m.trials.file}")
    msgs = []
    for (_name, s), topic, frame in zip(rec.biotacs.items(), ("/biotac/left", "/biotac/right"),
                                        ("left", "right"), strict=True):
        msgs += _biotac_msgs(topic, frame, s)
    msgs += _wrench_msgs("/object/wrench", "ft_sensor", rec.wrench_t, in_ft_frame(rec, m))
    topics = dict(PERTURBATION_TOPICS)
    if rec.joints:
        topics["/wam/joint_states"] = "sensor_msgs/msg/JointState"
        check_times(f"{rec.source.name}, topic {m.joint_topic}",
                    np.array([j[0] for j in rec.joints], np.int64), False, False)
        msgs += [(t, "/wam/joint_states", cdr.joint_state(t, "wam_base", names, pos.tolist(),
                                                          vel.tolist(), eff.tolist()))
                 for t, names, pos, vel, eff in rec.joints]
    trials = set()
    for ev in rec.events:
        try:
            tid = int(ev["trial_id"])
            msg = cdr.trial_event(int(ev["time_ns"]), "ft_sensor", str(ev["event"]), tid,
                                  session - 1, int(ev["replicate"]), float(ev["commanded_angle"]),
                                  float(ev["speed"]), float(ev["distance"]),
                                  str(ev["grip_level"]), float(ev["grip_force"]))
        except (ValueError, TypeError, OverflowError) as e:
            raise IngestError(rec.source, f"trial event at t={ev['time_ns'] / 1e9:.3f} s: {e}"
                              ) from None
        trials.add(tid)
        msgs.append((int(ev["time_ns"]), "/trial/events", msg))
    meta = {"session": {
        "protocol": m.protocol, "session": session, "trials": len(trials), "seed": "none",
        "source": m.source, "simulator": "none (real recording)", "biotac_model": "real sensor",
        "contact_angle_deg": m.contact_angle_deg, "ft_sensor": m.wrench.frame,
        "wrench_rate_hz": _rate(rec.wrench_t), "joint_rate_hz": "none",
        "absent_fields": absent_fields(rec)}, "ingest": provenance(rec, m)}
    if rec.joints:
        meta["session"]["joint_rate_hz"] = _rate(np.array([j[0] for j in rec.joints]))
    _write(path, topics, meta, msgs)
    return {"trials": len(trials), "frames": len(next(iter(rec.biotacs.values())).time_ns)}


@dataclass
class Segmented:
    contacts: list[Contact]
    fingers: list[str]


def segment_presses(rec: Recording, m: Mapping) -> Segmented:
    """Contacts from the force (on its own clock) or the PDC, and the finger of each."""
    tr = m.trials
    kw = dict(threshold=tr.threshold, release=tr.release, min_contact_s=tr.min_contact_s,
              min_gap_s=tr.min_gap_s, tare_s=tr.tare_s, guard_s=tr.guard_s)
    rises = {}
    for name, s in rec.biotacs.items():
        if s.pdc is not None:
            rises[name] = (s.time_ns, s.pdc - rest_level(s.time_ns, s.pdc, tr.rest_s))
    try:
        if tr.source == "force":
            f = rec.wrench[:, :3]
            sig = np.linalg.norm(f - rest_level(rec.wrench_t, f, tr.rest_s), axis=1)
            contacts = segment(rec.wrench_t, sig, **kw)
        else:
            if not rises:
                raise IngestError(m.path, "trials.from = \"pdc\" but no [[biotac]] maps a pdc")
            if tr.sensor is not None and tr.sensor not in rises:
                raise IngestError(m.path, f"trials.sensor = {tr.sensor!r}: not a [[biotac]] "
                                          f"with a pdc ({', '.join(rises)})")
            names = [tr.sensor] if tr.sensor else list(rises)
            t0 = rises[names[0]][0]
            sig = np.max([np.interp(t0, *rises[n]) for n in names], axis=0)
            contacts = segment(t0, sig, **kw)
    except ValueError as e:
        raise IngestError(m.path, f"[trials]: {e}") from None
    if not contacts:
        raise IngestError(rec.source, f"no contact found (trials.from = {tr.source!r}, threshold "
                                      f"{tr.threshold} above the level of the first "
                                      f"{tr.rest_s} s)")
    fingers = []
    for c in contacts:
        if len(rec.biotacs) == 1 or not rises:
            fingers.append(next(iter(rec.biotacs)) if len(rec.biotacs) == 1 else "")
            continue
        best, score = "", -np.inf
        for name, (t, r) in rises.items():
            inside = (t >= c.start_ns) & (t <= c.end_ns)
            v = float(np.median(r[inside])) if inside.any() else -np.inf
            if v > score:
                best, score = name, v
        fingers.append(best)
    return Segmented(contacts, fingers)


def write_presses(rec: Recording, m: Mapping, path: Path) -> dict:
    """A press recording: every BioTac, the F/T sensor and the contacts found."""
    from stages.logs import cdr

    seg = segment_presses(rec, m)
    topics = {f"/biotac/{n}": "mfm_msgs/msg/BioTac" for n in rec.biotacs}
    topics |= {f"/biotac/{n}/no_contact": "mfm_msgs/msg/BioTac" for n in rec.baselines}
    topics |= {PRESS_WRENCH: "geometry_msgs/msg/WrenchStamped",
               PRESS_EVENTS: "mfm_msgs/msg/ContactEvent"}
    msgs = []
    for n, s in rec.biotacs.items():
        msgs += _biotac_msgs(f"/biotac/{n}", n, s)
    for n, s in rec.baselines.items():
        msgs += _biotac_msgs(f"/biotac/{n}/no_contact", n, s)
    msgs += _wrench_msgs(PRESS_WRENCH, m.wrench.frame, rec.wrench_t, in_ft_frame(rec, m))
    for k, (c, finger) in enumerate(zip(seg.contacts, seg.fingers, strict=True)):
        marks = [(c.start_ns, "contact_start"), (c.end_ns, "contact_end")]
        if c.tare:
            marks = [(c.tare[0], "no_contact_start"), (c.tare[1], "no_contact_end"), *marks]
        for t, ev in marks:
            msgs.append((t, PRESS_EVENTS, cdr.contact_event(t, m.wrench.frame, ev, k, finger)))
    tr = m.trials
    meta = {"presses": {
        "source": m.source, "fingers": json.dumps(list(rec.biotacs)),
        "ft_frame": m.wrench.frame, "ft_sign": m.wrench.sign, "force_unit": "N",
        "biotac_rate_hz": _rate(next(iter(rec.biotacs.values())).time_ns),
        "wrench_rate_hz": _rate(rec.wrench_t), "contacts": len(seg.contacts),
        "segmented_from": tr.source, "threshold": tr.threshold,
        "release": tr.threshold / 2 if tr.release is None else tr.release,
        "min_contact_s": tr.min_contact_s, "tare_s": tr.tare_s, "guard_s": tr.guard_s,
        "absent_fields": absent_fields(rec),
        "no_contact_recordings": json.dumps(sorted(rec.baselines))},
        "ingest": provenance(rec, m)}
    _write(path, topics, meta, msgs)
    return {"contacts": len(seg.contacts),
            "tared": sum(c.tare is not None for c in seg.contacts),
            "frames": len(next(iter(rec.biotacs.values())).time_ns)}


def read_back(path: Path, m: Mapping) -> list[str]:
    """Read an output with the pipeline's own reader; raise on what it refuses, return warnings."""
    from stages.logs.reader import LogError, scan_mcap

    try:
        if m.experiment == "perturbation":
            from stages.tactile.trials import Ingest, Limits, read_session

            data, errs = read_session(path, Ingest(), Limits())
            if not data.rows:
                raise IngestError(m.path, f"no trial passes tactile.trials' checks (first: "
                                          f"{errs[0].what if errs else 'none'})")
            return [e.what if e.trial is None else f"trial {e.trial}: {e.what}" for e in errs]
        scan = scan_mcap(path)
        if scan.damage():
            raise IngestError(path, scan.damage())
        return []
    except LogError as e:
        raise IngestError(m.path, f"the written log is refused by the pipeline's reader: "
                                  f"{e.what}" + (f" (topic {e.topic})" if e.topic else "")
                          + (f" (trial {e.trial})" if e.trial is not None else "")) from None


def commit(pairs: list[tuple[Path, Path]]) -> None:
    """Move every finished temporary file into place; on any failure keep none of them."""
    done: list[Path] = []
    try:
        for tmp, final in pairs:
            final.parent.mkdir(parents=True, exist_ok=True)
            if final.exists():
                raise IngestError(final, "exists already (raw data are never overwritten)")
            os.replace(tmp, final)
            done.append(final)
    except BaseException:
        for f in done:
            f.unlink(missing_ok=True)
        raise
