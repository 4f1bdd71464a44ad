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
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stages.ingest.mapping import IngestError, Mapping
from stages.ingest.segment import Contact, rest_level, segment
from stages.ingest.sources import Recording, Stream
from stages.tactile.presses import DRIFT_COUNTS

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
    else:                                   # electrodes 1-19 (docs/sources.md, BioTac)
        labels = [f"electrode {k + 1}" for k in range(vv.shape[1])]
    outside = np.isfinite(vv) & ((vv < 0) | (vv > 4095))
    for what, bad in (("NaN or missing", ~np.isfinite(vv)),
                      ("outside the 12-bit counts 0-4095", outside),
                      (f"saturated (at the rail {lo} or {hi})", (vv <= lo) | (vv >= hi))):
        rows = np.nonzero(bad.any(axis=1))[0]
        if len(rows):
            i = int(rows[0])
            k = int(np.argmax(bad[i]))
            at = _where(s.where, table, s.header, s.source_row(i), int(s.time_ns[i]))
            raise IngestError(at, f"{labels[k]} is {what} ({vv[i, k]:g}; {len(rows)} frames "
                                  f"like it)")


#: A row of a BioTac stream where at least this many of the 19 electrodes read exactly 0 is a
#: dropout (a serial link that lost frames writes zeros; a BioTac in use reads about 260-3,470
#: counts, docs/sources.md, BioTac 3).
DROPOUT_ZEROS = 10
#: A contact's finger changes its electrodes by more than this in all (sum of |change| over
#: the 19; rest noise is about 5 counts an electrode, docs/sources.md, BioTac 3).
MIN_CHANGE_COUNTS = 200.0


def _take_rows(s: Stream, keep: np.ndarray) -> None:
    s.row = (np.arange(len(s.time_ns)) if s.row is None else s.row)[keep]
    for name in ("time_ns", "electrodes", "pdc", "tdc", "tac", "pac"):
        v = getattr(s, name)
        if v is not None:
            setattr(s, name, v[keep])


def _runs(rows: np.ndarray, label) -> str:
    """ "rows 12-74, 90" for sorted indexes (labels from ``label(i)``), the first few runs."""
    if not len(rows):
        return ""
    cuts = np.nonzero(np.diff(rows) > 1)[0]
    starts, ends = np.r_[rows[0], rows[cuts + 1]], np.r_[rows[cuts], rows[-1]]
    parts = [label(a) if a == b else f"{label(a)}-{label(b)}"
             for a, b in zip(starts[:4], ends[:4], strict=True)]
    return ", ".join(parts) + (" ..." if len(starts) > 4 else "")


def spikes(el: np.ndarray, counts: float) -> np.ndarray:
    """Rows where some electrode jumps ``counts`` away from both neighbours, which agree with
    each other within half of it (a one-sample spike, not a press: a press's onset stays)."""
    x = el.astype(float)
    if len(x) < 3:
        return np.zeros(len(x), bool)
    mid, prev, nxt = x[1:-1], x[:-2], x[2:]
    up = (mid - prev > counts) & (mid - nxt > counts)
    down = (prev - mid > counts) & (nxt - mid > counts)
    agree = np.abs(nxt - prev) < counts / 2
    hit = ((up | down) & agree).any(axis=1)
    return np.r_[False, hit, False]


def clean(s: Stream, m: Mapping, table: bool) -> tuple[dict, list[str]]:
    """Dropout rows (refused, or dropped with ``dropouts = "drop"``) and isolated spikes
    (flagged, or dropped with ``spikes = "drop"``) of one BioTac stream; what was done, for the
    provenance, and the warnings."""
    def label(i: int) -> str:
        return (f"{s.source_row(i) + 1 + int(s.header)}" if table
                else f"{s.time_ns[i] / 1e9:.3f} s")

    done = {"stream": s.where, "dropout_rows_dropped": 0, "spike_rows_dropped": 0,
            "spike_rows_flagged": 0}
    warnings: list[str] = []
    el = s.electrodes
    drop = np.nonzero((el == 0).sum(axis=1) >= DROPOUT_ZEROS)[0]
    if len(drop):
        i = int(drop[0])
        if m.dropouts == "refuse":
            k = int((el[i] == 0).sum())
            raise IngestError(_where(s.where, table, s.header, i, int(s.time_ns[i])),
                              f"a dropout: {k} of 19 electrodes read 0 ({len(drop)} rows like "
                              f"it: {'rows' if table else 'at'} {_runs(drop, label)}); a BioTac "
                              f"reads about 260-3,470 counts, and zeros are frames its serial "
                              f"link lost. Set dropouts = \"drop\" in the mapping to leave "
                              f"these rows out (the output's provenance counts them)")
        keep = np.ones(len(el), bool)
        keep[drop] = False
        _take_rows(s, keep)
        done["dropout_rows_dropped"] = int(len(drop))
    sp = np.nonzero(spikes(s.electrodes, m.spike_counts))[0]
    if len(sp):
        i = int(sp[0])
        x = s.electrodes[i - 1: i + 2].astype(float)
        k = int(np.argmax(np.abs(x[1] - (x[0] + x[2]) / 2)))
        what = (f"{len(sp)} isolated spike row{'s' if len(sp) > 1 else ''} "
                f"({'row' if table else 'at'} {label(i)}: electrode {k + 1} reads "
                f"{x[1, k]:g} between {x[0, k]:g} and {x[2, k]:g}"
                + (f"; all: {_runs(sp, label)})" if len(sp) > 1 else ")"))
        if m.spikes == "drop":
            keep = np.ones(len(s.electrodes), bool)
            keep[sp] = False
            _take_rows(s, keep)
            done["spike_rows_dropped"] = int(len(sp))
        else:
            done["spike_rows_flagged"] = int(len(sp))
            warnings.append(f"{s.where}: {what}, kept; spikes = \"drop\" in the mapping "
                            f"leaves such rows out")
    return done, warnings


def check(rec: Recording, m: Mapping) -> list[str]:
    """Every check of the module docstring; dropout and spike rows cleaned as the mapping
    says (recorded in ``rec.cleaning``). Returns the warnings."""
    table = m.kind == "table"
    warnings: list[str] = []
    rec.cleaning = []
    for streams in (rec.biotacs, rec.baselines):
        for s in streams.values():
            check_times(s.where, s.time_ns, table, s.header)
            done, w = clean(s, m, table)
            if any(v for k, v in done.items() if k != "stream"):
                rec.cleaning.append(done)
            warnings += w
            if not len(s.time_ns):
                raise IngestError(s.where, "no frames left once the dropout rows are dropped")
            check_counts(s, "electrodes", s.electrodes, m, table)
            if s.pdc is not None:
                check_counts(s, "pdc", s.pdc, m, table)
    check_times(rec.wrench_where, rec.wrench_t, table, rec.wrench_header)
    bad = np.nonzero(~np.isfinite(rec.wrench).all(axis=1))[0]
    if len(bad):
        i = int(bad[0])
        raise IngestError(_where(rec.wrench_where, table, rec.wrench_header, i,
                                 int(rec.wrench_t[i])),
                          f"NaN or missing force/torque ({len(bad)} samples like it)")
    if m.wrench.range_n is not None:
        sat = np.nonzero((np.abs(rec.wrench[:, :3]) >= m.wrench.range_n).any(axis=1))[0]
        if len(sat):
            i = int(sat[0])
            raise IngestError(_where(rec.wrench_where, table, rec.wrench_header, i,
                                 int(rec.wrench_t[i])),
                              f"force saturated (a component at or beyond wrench.range_n = "
                              f"{m.wrench.range_n} N; {len(sat)} samples like it)")
    return warnings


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
            "mapping_sha256": hashlib.sha256(m.text.encode()).hexdigest(),
            "cleaning": json.dumps(rec.cleaning, sort_keys=True)}


def _int_counts(v: np.ndarray | None, n: int, width: int | None = None) -> np.ndarray:
    if v is None:
        return np.zeros((n,) if width is None else (n, width), np.int64)
    return np.rint(v).astype(np.int64)


def _biotac_msgs(topic: str, frame: str, s: Stream, block: int = 4096
                 ) -> Iterator[tuple[int, str, bytes]]:
    """The stream's messages, made block by block as the writer takes them."""
    from stages.logs import cdr

    n = len(s.time_ns)
    for a in range(0, n, block):
        b = min(n, a + block)

        def part(v, width=None, a=a, b=b):
            return _int_counts(None if v is None else v[a:b], b - a, width)

        el, pdc, tdc, tac = part(s.electrodes, 19), part(s.pdc), part(s.tdc), part(s.tac)
        stamps = s.time_ns[a:b]
        msgs = cdr.biotac_many(stamps, frame, pdc, tdc, tac, part(s.pac, 22), el)
        yield from zip(stamps.tolist(), [topic] * len(msgs), msgs, strict=True)


def _wrench_msgs(topic: str, frame: str, t: np.ndarray, w: np.ndarray
                 ) -> Iterator[tuple[int, str, bytes]]:
    from stages.logs import cdr

    stamps = np.asarray(t, np.int64)
    return zip(stamps.tolist(), [topic] * len(t), cdr.wrench_stamped_many(stamps, frame, w),
               strict=True)


def absent_fields(rec: Recording) -> str:
    out = sorted({f for s in rec.biotacs.values() for f in ("pdc", "tdc", "tac", "pac")
                  if getattr(s, f) is None})
    return ", ".join(out) or "none"


def in_ft_frame_vec(f: np.ndarray, m: Mapping) -> np.ndarray:
    """One force (3,) as ``in_ft_frame`` writes the reference."""
    sign = 1.0 if m.wrench.sign == "applied" else -1.0
    return sign * (np.asarray(m.wrench.rotation, float) @ f)


def in_ft_frame(rec: Recording, m: Mapping) -> np.ndarray:
    """The wrench with the mapping's rotation and sign: the load applied to the sensor."""
    r = np.asarray(m.wrench.rotation, float)
    sign = 1.0 if m.wrench.sign == "applied" else -1.0
    return sign * np.hstack([rec.wrench[:, :3] @ r.T, rec.wrench[:, 3:] @ r.T])


def _write(path: Path, topics: dict[str, str], metadata: dict[str, dict],
           streams: list[Iterable[tuple[int, str, bytes]]]) -> None:
    """The log from ``streams``, each in time order (a topic's messages, made as they are
    written: memory is the arrays they come from), merged by (time, topic order)."""
    import heapq
    import itertools

    from stages.logs.mcap_io import RawLogWriter

    order = {t: k for k, t in enumerate(topics)}
    with open(path, "wb") as f:
        w = RawLogWriter(f, topics)
        for name, rec in metadata.items():
            w.metadata(name, rec)
        merged = heapq.merge(*streams, key=lambda x: (x[0], order[x[1]]))
        while batch := [(topic, t, data) for t, topic, data in itertools.islice(merged, 4096)]:
            w.write_many(batch)
        w.finish()


def _rate(t: np.ndarray) -> float:
    return round(float(1e9 / np.median(np.diff(t))), 3) if len(t) > 1 else float("nan")


def write_session(rec: Recording, m: Mapping, session: int, path: Path) -> dict:
    """A perturbation recording as ``session-NN.mcap`` (docs/raw-logs.md)."""
    from stages.logs import cdr

    if not rec.events:
        raise IngestError(rec.source, f"no trial events on {m.trials.topic or m.trials.file}")
    msgs: list = []
    streams: list = [msgs]
    for (_name, s), topic, frame in zip(rec.biotacs.items(), ("/biotac/left", "/biotac/right"),
                                        ("left", "right"), strict=True):
        streams.append(_biotac_msgs(topic, frame, s))
    streams.append(_wrench_msgs("/object/wrench", "ft_sensor", rec.wrench_t,
                                in_ft_frame(rec, m)))
    topics = dict(PERTURBATION_TOPICS)
    if rec.joints:
        topics["/wam/joint_states"] = "sensor_msgs/msg/JointState"
        check_times(f"{rec.source.name}, topic {m.joint_topic}",
                    np.array([j[0] for j in rec.joints], np.int64), False, False)
        streams.append([(t, "/wam/joint_states", cdr.joint_state(
            t, "wam_base", names, pos.tolist(), vel.tolist(), eff.tolist()))
            for t, names, pos, vel, eff in rec.joints])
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
    msgs.sort(key=lambda x: x[0])
    _write(path, topics, meta, streams)
    return {"trials": len(trials), "frames": len(next(iter(rec.biotacs.values())).time_ns)}


@dataclass
class Segmented:
    contacts: list[Contact]
    fingers: list[str]
    level: np.ndarray                   # the force at rest (3,): the sensor's zero or stated
    level_name: str
    warnings: list[str]


def force_rest(rec: Recording, m: Mapping) -> tuple[np.ndarray, str, list[str]]:
    """The force's no-contact level: the sensor's own zero, unless the mapping states that the
    first ``trials.rest_s`` seconds are at rest (then checked: far from zero is said)."""
    tr = m.trials
    if tr.rest_s is None:
        return np.zeros(3), "sensor zero", []
    level = rest_level(rec.wrench_t, rec.wrench[:, :3], tr.rest_s)
    name = f"stated rest (the first {tr.rest_s:g} s)"
    warnings = []
    if np.linalg.norm(level) > tr.threshold:
        warnings.append(f"{rec.wrench_where}: the stated rest (trials.rest_s = {tr.rest_s:g}) "
                        f"reads |F| = {np.linalg.norm(level):.2f} N, more than the contact "
                        f"threshold ({tr.threshold:g}) from the sensor's zero: contacts are "
                        f"found and tared against it as stated; if the fingertip touched the "
                        f"sensor then, leave rest_s out (the level is then the sensor's zero)")
    for name_f, s in rec.biotacs.items():
        base = rec.baselines.get(name_f)
        first = s.time_ns <= s.time_ns[0] + int(tr.rest_s * 1e9)
        if base is not None and first.any():
            d = float(np.median(np.abs(np.median(s.electrodes[first], axis=0)
                                       - np.median(base.electrodes, axis=0))))
            if d > DRIFT_COUNTS:
                warnings.append(f"{s.where}: in the stated rest (the first {tr.rest_s:g} s) "
                                f"the electrodes are {d:.0f} counts (median) from the "
                                f"no-contact recording {base.where}: was {name_f} at rest?")
    return level, name, warnings


def _pdc_rises(rec: Recording, m: Mapping) -> tuple[dict, list[str]]:
    """Each PDC above its no-contact level: the stated rest, else the finger's no-contact
    recording, else the recording's lowest PDC (its 1st percentile: pressing raises it)."""
    rises, notes = {}, []
    for name, s in rec.biotacs.items():
        if s.pdc is None:
            continue
        base = rec.baselines.get(name)
        if m.trials.rest_s is not None:
            lvl = rest_level(s.time_ns, s.pdc, m.trials.rest_s)
        elif base is not None and base.pdc is not None:
            lvl = float(np.median(base.pdc))
        else:
            lvl = float(np.percentile(s.pdc, 1))
            notes.append(f"{s.where}: the PDC's no-contact level taken as its lowest (the 1st "
                         f"percentile, {lvl:.0f} counts): no no-contact recording with PDC and "
                         f"no stated rest")
        rises[name] = (s.time_ns, s.pdc - lvl)
    return rises, notes


def _electrode_level(s: Stream, base: Stream | None, outside: np.ndarray) -> np.ndarray:
    """A finger's electrodes at no contact: its no-contact recording, else its frames outside
    every contact (at least 10), else its median (a finger mostly at rest)."""
    if base is not None:
        return np.median(base.electrodes, axis=0)
    if outside.sum() >= 10:
        return np.median(s.electrodes[outside], axis=0)
    return np.median(s.electrodes, axis=0)


def assign_fingers(rec: Recording, contacts: list[Contact], rises: dict) -> list[str]:
    """The finger of each contact: the largest PDC rise, or without PDC the largest electrode
    change from its no-contact level; a contact no finger responds to is refused by name."""
    names = list(rec.biotacs)
    if len(names) == 1:
        return names * len(contacts)
    if len(rises) == len(names):
        out = []
        for c in contacts:
            score = {n: (float(np.median(r[(t >= c.start_ns) & (t <= c.end_ns)]))
                         if ((t >= c.start_ns) & (t <= c.end_ns)).any() else -np.inf)
                     for n, (t, r) in rises.items()}
            out.append(max(score, key=score.get))
        return out
    levels = {}
    for n, s in rec.biotacs.items():
        inside = np.zeros(len(s.time_ns), bool)
        for c in contacts:
            inside |= (s.time_ns >= c.start_ns) & (s.time_ns <= c.end_ns)
        levels[n] = _electrode_level(s, rec.baselines.get(n), ~inside)
    out = []
    for k, c in enumerate(contacts):
        score = {}
        for n, s in rec.biotacs.items():
            inside = (s.time_ns >= c.start_ns) & (s.time_ns <= c.end_ns)
            score[n] = (float(np.median(np.abs(s.electrodes[inside] - levels[n]).sum(axis=1)))
                        if inside.any() else 0.0)
        best = max(score, key=score.get)
        if score[best] < MIN_CHANGE_COUNTS:
            raise IngestError(rec.source, f"contact {k} ({c.start_ns / 1e9:.2f}-"
                                          f"{c.end_ns / 1e9:.2f} s): no finger's electrodes "
                                          f"respond to it (the largest total change is "
                                          f"{score[best]:.0f} counts, {best}; expected at least "
                                          f"{MIN_CHANGE_COUNTS:.0f}), so it belongs to no "
                                          f"[[biotac]]: map the pressed finger's pdc, or ingest "
                                          f"the fingers one at a time")
        out.append(best)
    return out


def segment_presses(rec: Recording, m: Mapping) -> Segmented:
    """Contacts from the force (on its own clock) or the PDC, and the finger of each."""
    tr = m.trials
    kw = dict(threshold=tr.threshold, release=tr.release, min_contact_s=tr.min_contact_s,
              min_gap_s=tr.min_gap_s, tare_s=tr.tare_s, guard_s=tr.guard_s)
    level, level_name, warnings = force_rest(rec, m)
    rises, notes = _pdc_rises(rec, m)
    try:
        if tr.source == "force":
            sig = np.linalg.norm(rec.wrench[:, :3] - level, axis=1)
            contacts = segment(rec.wrench_t, sig, **kw)
            lowest = float(np.percentile(sig, 1))
            release = tr.threshold / 2 if tr.release is None else tr.release
            if lowest > release:
                warnings.append(f"{rec.wrench_where}: the force never comes back to the "
                                f"{level_name} (99 % of it lies {lowest:.2f} N or more away, "
                                f"above the release level {release:g}): the fingertip never "
                                f"leaves the sensor, or the sensor was not zeroed (then state "
                                f"a rest with trials.rest_s); each contact without a no-contact "
                                f"window is tared from the finger's no-contact recording")
        else:
            if not rises:
                raise IngestError(m.path, "trials.from = \"pdc\" but no [[biotac]] maps a pdc "
                                          "(a recording without PDC: trials.from = \"force\")")
            if tr.sensor is not None and tr.sensor not in rises:
                raise IngestError(m.path, f"trials.sensor = {tr.sensor!r}: not a [[biotac]] "
                                          f"with a pdc ({', '.join(rises)})")
            names = [tr.sensor] if tr.sensor else list(rises)
            t0 = rises[names[0]][0]
            sig = np.max([np.interp(t0, *rises[n]) for n in names], axis=0)
            contacts = segment(t0, sig, **kw)
            warnings += notes
    except ValueError as e:
        raise IngestError(m.path, f"[trials]: {e}") from None
    if not contacts:
        raise IngestError(rec.source, f"no contact found (trials.from = {tr.source!r}, threshold "
                                      f"{tr.threshold} above the "
                                      f"{level_name if tr.source == 'force' else 'PDC at rest'})")
    fingers = assign_fingers(rec, contacts, rises)
    warnings += plausibility(rec, contacts, fingers, level)
    return Segmented(contacts, fingers, level, level_name, warnings)


def plausibility(rec: Recording, contacts: list[Contact], fingers: list[str],
                 level: np.ndarray) -> list[str]:
    """Mix-ups a user makes, said before anything is kept: a no-contact recording that is not
    this finger's (stages/tactile/presses.py: ``no_contact_mismatch``), a finger whose electrodes
    do not respond to the force (``sensitivity``: was it pressed?)."""
    from stages.tactile.presses import (
        MIN_SENSITIVITY,
        frame_reference,
        mismatch_text,
        no_contact_mismatch,
        sensitivity,
    )

    out = []
    for n, s in rec.biotacs.items():
        ref, _ = frame_reference(rec.wrench_t, rec.wrench[:, :3], s.time_ns, 10_000_000)
        base = rec.baselines.get(n)
        if base is not None:
            d = no_contact_mismatch(s.electrodes, ref, base.electrodes, level)
            if d["mismatch"]:
                out.append(f"{base.where}: its electrodes and {s.where}'s lowest-force frames "
                           f"{mismatch_text(d)}: is it {n}'s no-contact recording?")
        which = np.full(len(s.time_ns), -1)
        for k, (c, f) in enumerate(zip(contacts, fingers, strict=True)):
            if f == n:
                which[(s.time_ns >= c.start_ns) & (s.time_ns <= c.end_ns)] = k
        inside = which >= 0
        if inside.sum() >= 10:
            sens = sensitivity(s.electrodes[inside], ref[inside] - level)
            if sens < MIN_SENSITIVITY:
                out.append(f"{s.where}: {n}'s electrodes do not respond to the force (the sum "
                           f"of |slope| of counts against |F| is {sens:.0f} counts per N over "
                           f"its {int(inside.sum())} contact frames; a pressed BioTac's is "
                           f"1,100-2,000): was {n} pressed, and is this its file? "
                           f"tactile.presses will not evaluate it")
    return out


def write_presses(rec: Recording, m: Mapping, path: Path,
                  made_by: tuple[str, dict] | None = None) -> dict:
    """A press recording: every BioTac, the F/T sensor and the contacts found. ``made_by``
    (record name, record) replaces the ``ingest`` provenance record for a recording that was
    not read from a lab's files (the simulated presses of ``tactile.record_presses``)."""
    from stages.logs import cdr

    seg = segment_presses(rec, m)
    topics = {f"/biotac/{n}": "mfm_msgs/msg/BioTac" for n in rec.biotacs}
    topics |= {f"/biotac/{n}/no_contact": "mfm_msgs/msg/BioTac" for n in rec.baselines}
    topics |= {PRESS_WRENCH: "geometry_msgs/msg/WrenchStamped",
               PRESS_EVENTS: "mfm_msgs/msg/ContactEvent"}
    msgs: list = []
    streams: list = [_biotac_msgs(f"/biotac/{n}", n, s) for n, s in rec.biotacs.items()]
    streams += [_biotac_msgs(f"/biotac/{n}/no_contact", n, s) for n, s in rec.baselines.items()]
    streams += [_wrench_msgs(PRESS_WRENCH, m.wrench.frame, rec.wrench_t, in_ft_frame(rec, m)),
                msgs]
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
        "force_level": seg.level_name,
        "absent_fields": absent_fields(rec),
        "no_contact_recordings": json.dumps(sorted(rec.baselines))}}
    name, record = made_by or ("ingest", provenance(rec, m))
    meta[name] = record
    if tr.rest_s is not None:   # the reference is written in the sensor's frame, sign applied
        meta["presses"]["force_rest_level_n"] = json.dumps(
            np.round(in_ft_frame_vec(seg.level, m), 9).tolist())
    msgs.sort(key=lambda x: x[0])
    _write(path, topics, meta, streams)
    return {"contacts": len(seg.contacts),
            "tared": sum(c.tare is not None for c in seg.contacts),
            "frames": len(next(iter(rec.biotacs.values())).time_ns),
            "warning_list": seg.warnings}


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
        scan = scan_mcap(path, set())     # CRCs and structure; no payload kept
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
