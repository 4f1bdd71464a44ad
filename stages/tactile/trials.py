"""Raw tactile session logs -> validated per-trial time series on the BioTac clock.

For each session file: the two BioTac streams, the object's wrench and the trial events, as
the ``[tactile.ingest]`` mapping names them (so a lab's bag with other topic names or another
BioTac message type needs no code change). Every trial keeps its frames from ``grasp`` to
``release``; the wrench is averaged over each 10 ms BioTac frame. Anything wrong is a
:class:`~stages.logs.reader.LogError` naming file, topic, trial and time; per-trial problems
can instead quarantine just that trial (``on_bad_trial = "quarantine"``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stages.logs.reader import FAST, LogError, McapScan, decode_generic, scan_mcap

EVENTS = ("grasp", "baseline_start", "baseline_end", "perturbation_start", "perturbation_end",
          "release")


@dataclass
class Ingest:
    """Which topic and field hold each signal (the ``tactile.ingest`` params table)."""

    biotac_topics: tuple[str, str] = ("/biotac/left", "/biotac/right")
    electrodes_field: str = "electrodes"
    pdc_field: str = "pdc"
    wrench_topic: str = "/object/wrench"
    events_topic: str = "/trial/events"
    ignore_topics: tuple[str, ...] = ("/wam/joint_states",)

    @classmethod
    def from_params(cls, t: dict) -> Ingest:
        return cls(biotac_topics=tuple(t["biotac_topics"]), electrodes_field=t["electrodes_field"],
                   pdc_field=t["pdc_field"], wrench_topic=t["wrench_topic"],
                   events_topic=t["events_topic"], ignore_topics=tuple(t["ignore_topics"]))

    @property
    def required(self) -> tuple[str, ...]:
        return (*self.biotac_topics, self.wrench_topic, self.events_topic)


@dataclass
class Limits:
    max_gap_s: float = 0.05
    max_force_n: float = 100.0
    frame_s: float = 0.01


@dataclass
class SessionTrials:
    """The kept trials of one session and the frames of each, concatenated."""

    rows: list[dict]                       # one per kept trial
    electrodes: np.ndarray                 # (N, 2, 19) int16
    pdc: np.ndarray                        # (N, 2) int16
    wrench: np.ndarray                     # (N, 6) float64, mean over each frame
    time_ns: np.ndarray                    # (N,) int64
    trial_row: np.ndarray                  # (N,) int32: index into rows
    dropped: list[dict] = field(default_factory=list)  # {file, trial, reason}
    messages: int = 0
    session_meta: dict = field(default_factory=dict)   # the file's "session" metadata record
    event_sessions: list[int] = field(default_factory=list)  # session ids the events carry


def _get(msg: object, path: str):
    for part in path.split("."):
        msg = msg[int(part)] if part.isdigit() else getattr(msg, part)
    return msg


def _biotac(scan: McapScan, topic: str, ingest: Ingest) -> dict[str, np.ndarray]:
    td = scan.topics[topic]
    fast = FAST.get(td.schema) if (ingest.electrodes_field, ingest.pdc_field) == (
        "electrodes", "pdc") else None
    out = fast(td.payloads) if fast else None
    if out is None:
        msgs = decode_generic(td.schema, scan.schemas[td.schema], td.payloads)
        try:
            el = np.array([list(_get(m, ingest.electrodes_field)) for m in msgs], dtype=np.int64)
            pdc = np.array([_get(m, ingest.pdc_field) for m in msgs], dtype=np.int64)
        except (AttributeError, IndexError, TypeError) as e:
            raise LogError(scan.path, f"cannot read {ingest.electrodes_field!r} / "
                                      f"{ingest.pdc_field!r} from {td.schema} ({e}); set "
                                      f"tactile.ingest.*_field", topic=topic) from None
        if el.ndim != 2 or el.shape[1] != 19:
            raise LogError(scan.path, f"expected 19 electrode values per message, got "
                                      f"{el.shape[1:] or 'none'}", topic=topic)
        out = {"electrodes": el, "pdc": pdc}
    out["time"] = td.log_time
    return out


def _wrench(scan: McapScan, topic: str) -> tuple[np.ndarray, np.ndarray]:
    td = scan.topics[topic]
    out = FAST[td.schema](td.payloads) if td.schema in FAST else None
    if out is None:
        msgs = decode_generic(td.schema, scan.schemas[td.schema], td.payloads)
        w = np.array([[m.wrench.force.x, m.wrench.force.y, m.wrench.force.z, m.wrench.torque.x,
                       m.wrench.torque.y, m.wrench.torque.z] for m in msgs], dtype=float)
        return td.log_time, w.reshape(-1, 6)
    return td.log_time, out["wrench"]


def _events(scan: McapScan, topic: str) -> list:
    td = scan.topics[topic]
    return decode_generic(td.schema, scan.schemas[td.schema], td.payloads)


def _backwards(t: np.ndarray) -> np.ndarray:
    """Log times (ns) of every sample that does not come strictly after the one before."""
    return t[np.nonzero(np.diff(t) <= 0)[0] + 1]


def _nearest(t: np.ndarray, query: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index of the sample of sorted ``t`` nearest each query time, and the distance."""
    if len(t) == 0:
        return np.zeros(len(query), np.int64), np.full(len(query), np.iinfo(np.int64).max)
    j = np.searchsorted(t, query)
    j0, j1 = np.clip(j - 1, 0, len(t) - 1), np.clip(j, 0, len(t) - 1)
    pick = np.where(np.abs(t[j0] - query) <= np.abs(t[j1] - query), j0, j1)
    return pick, np.abs(t[pick] - query)


def read_session(path: str | Path, ingest: Ingest, limits: Limits) -> tuple[
        SessionTrials, list[LogError]]:
    """Read one session; return its good trials and one error per bad trial (or file)."""
    path = Path(path)
    scan = scan_mcap(path, set(ingest.required))
    n_msgs = sum(len(td.payloads) for td in scan.topics.values())
    for topic in ingest.required:
        if topic not in scan.all_topics:
            raise LogError(path, f"missing topic (expected {', '.join(ingest.required)}; "
                                 f"the file has {', '.join(sorted(scan.all_topics)) or 'none'})",
                           topic=topic)
    known = set(ingest.required) | set(ingest.ignore_topics)
    for topic in sorted(scan.all_topics):
        if topic not in known:
            raise LogError(path, f"unknown topic (expected {', '.join(sorted(known))}; add it "
                                 f"to tactile.ingest.ignore_topics to skip it)", topic=topic)
    # events -> trials
    events = _events(scan, ingest.events_topic)
    by_trial: dict[int, dict[str, int]] = {}
    info: dict[int, object] = {}
    dup: set[int] = set()
    for ev in events:
        t = ev.header.stamp.sec * 1_000_000_000 + ev.header.stamp.nanosec
        d = by_trial.setdefault(ev.trial_id, {})
        if ev.event in d:
            dup.add(ev.trial_id)
        d[ev.event] = t
        info.setdefault(ev.trial_id, ev)
    bad: dict[int, LogError] = {}
    for tid in sorted(dup):
        bad[tid] = LogError(path, f"duplicate trial id {tid} (its events appear more than once)",
                            topic=ingest.events_topic, trial=tid,
                            time_ns=min(by_trial[tid].values()))
    for tid, d in sorted(by_trial.items()):
        missing = [e for e in EVENTS if e not in d]
        near = [(t0, t1, why) for t0, t1, why in scan.damaged if t1 >= min(d.values())]
        if missing and tid not in bad and near:
            t0, t1, why = near[0]
            bad[tid] = LogError(path, f"{why} between t={t0 / 1e9:.3f} and {t1 / 1e9:.3f} s "
                                      f"(this trial's {', '.join(missing)} events are lost)",
                                topic=ingest.events_topic, trial=tid, time_ns=t0)
        elif missing and tid not in bad and scan.truncated_at_ns is not None:
            bad[tid] = LogError(path, f"file truncated at t={scan.truncated_at_ns / 1e9:.3f} s, "
                                      f"before this trial ended (its {', '.join(missing)} "
                                      f"events are lost; expected a complete MCAP)",
                                topic=ingest.events_topic, trial=tid,
                                time_ns=scan.truncated_at_ns)
        elif missing and tid not in bad:
            bad[tid] = LogError(path, f"trial without its events: missing {', '.join(missing)}",
                                topic=ingest.events_topic, trial=tid,
                                time_ns=min(d.values()))
        elif tid not in bad and any(d[a] > d[b] for a, b in zip(EVENTS, EVENTS[1:],
                                                                strict=False)):
            bad[tid] = LogError(path, "trial events out of order", topic=ingest.events_topic,
                                trial=tid, time_ns=d["grasp"])
    spans = {tid: (d["grasp"], d["release"]) for tid, d in by_trial.items() if tid not in bad}

    def trial_at(t_ns: int) -> int | None:
        for tid, (a, b) in spans.items():
            if a <= t_ns <= b:
                return tid
        return None

    def flag(t_ns: int, err: LogError, whole: bool = False) -> None:
        """Attach an error to the trial at t_ns, or to the file when no trial holds it."""
        tid = trial_at(t_ns)
        if tid is None:
            if whole:
                raise err
            return
        if tid not in bad:
            bad[tid] = LogError(path, err.what, topic=err.topic, trial=tid, time_ns=t_ns)

    if scan.truncated_at_ns is not None:
        for tid, (_a, b) in spans.items():
            if b > scan.truncated_at_ns and tid not in bad:
                bad[tid] = LogError(path, f"file truncated at t={scan.truncated_at_ns / 1e9:.3f}"
                                          f" s, before this trial ended (expected a complete "
                                          f"MCAP with a footer)", trial=tid,
                                    time_ns=scan.truncated_at_ns)
    lost_spans: list[LogError] = []
    if scan.truncated_at_ns is not None:  # whatever was recorded after the cut is lost
        lost_spans.append(LogError(path, f"{scan.cut()}: any trial recorded after it is lost",
                                   time_ns=scan.truncated_at_ns))
    for t0, t1, why in scan.damaged:
        for tid, (a, b) in spans.items():
            if a <= t1 and t0 <= b and tid not in bad:
                bad[tid] = LogError(path, f"{why} between t={t0 / 1e9:.3f} and "
                                          f"{t1 / 1e9:.3f} s", trial=tid, time_ns=t0)
        # trials whose events were all in the damaged chunk cannot be named: report the span
        lost_spans.append(LogError(path, f"{why} between t={t0 / 1e9:.3f} and {t1 / 1e9:.3f} s:"
                                         f" any trial recorded only there is lost",
                                   time_ns=t0))
    streams = [_biotac(scan, topic, ingest) for topic in ingest.biotac_topics]
    wt, wv = _wrench(scan, ingest.wrench_topic)
    if scan.truncated_at_ns is None and not scan.damaged:   # a damaged file lost some of it
        check_metadata(path, dict(scan.metadata.get("session", {})), ingest, limits,
                       [s["time"] for s in streams], wt, None if dup else len(by_trial))
    for topic, t in [(tp, s["time"]) for tp, s in zip(ingest.biotac_topics, streams,
                                                       strict=True)] + [(ingest.wrench_topic, wt)]:
        for when in _backwards(t):  # every one: each lands in its own trial (or the file)
            flag(int(when), LogError(path, "time goes backwards (expected strictly increasing "
                                           "log times)", topic=topic, time_ns=int(when)),
                 whole=True)
    for topic, s in zip(ingest.biotac_topics, streams, strict=True):
        for name in ("electrodes", "pdc"):
            v = s[name]
            vv = v.reshape(len(v), -1)
            wrong = np.nonzero(((vv < 0) | (vv > 4095)).any(axis=1))[0]
            for k in wrong[:1]:
                flag(int(s["time"][k]), LogError(path, f"{name} out of range (expected 12-bit "
                                                       f"counts 0-4095, got {vv[k].min()}.."
                                                       f"{vv[k].max()})", topic=topic))
            for k in wrong[1:]:
                flag(int(s["time"][k]), LogError(path, f"{name} out of range", topic=topic))
    not_finite = ~np.isfinite(wv).all(axis=1)
    too_big = np.abs(np.where(np.isfinite(wv), wv, 0.0)[:, :3]).max(axis=1) > limits.max_force_n
    for k in np.nonzero(not_finite | too_big)[0]:
        what = ("NaN or infinite wrench values" if not_finite[k] else
                f"force above {limits.max_force_n} N (tactile.trials.max_force_n)")
        flag(int(wt[k]), LogError(path, what, topic=ingest.wrench_topic))
    # per trial: frames on sensor 1's clock, sensor 2 matched, wrench averaged per frame
    rows, el_out, pdc_out, w_out, t_out, row_out = [], [], [], [], [], []
    absent = absent_fields(scan.metadata.get("session", {}))
    frame_ns = int(limits.frame_s * 1e9)
    gap_ns = int(limits.max_gap_s * 1e9)
    t_a, t_b = streams[0]["time"], streams[1]["time"]
    csum = np.vstack([np.zeros((1, 6)), np.cumsum(np.where(np.isfinite(wv), wv, 0.0), axis=0)])
    for tid in sorted(spans):
        if tid in bad:
            continue
        a, b = spans[tid]
        ia0, ia1 = np.searchsorted(t_a, [a, b], side="left")
        ta = t_a[ia0:ia1]
        err = None
        if len(ta) < 2:
            err = LogError(path, "no BioTac frames in the trial", topic=ingest.biotac_topics[0],
                           trial=tid, time_ns=a)
        else:
            edges = np.concatenate([[a], ta, [b]])
            gaps = np.diff(edges)
            k = int(np.argmax(gaps))
            if gaps[k] > gap_ns:
                err = LogError(path, f"gap of {gaps[k] / 1e9:.3f} s in the BioTac stream "
                                     f"(tactile.trials.max_gap_s = {limits.max_gap_s})",
                               topic=ingest.biotac_topics[0], trial=tid, time_ns=int(edges[k]))
        if err is None:
            jb, off = _nearest(t_b, ta)
            if off.max() > frame_ns // 2:
                k = int(np.argmax(off))
                err = LogError(path, "the second BioTac has no frame within 5 ms of the first's",
                               topic=ingest.biotac_topics[1], trial=tid, time_ns=int(ta[k]))
        if err is None:
            lo = np.searchsorted(wt, ta - frame_ns, side="right")
            hi = np.searchsorted(wt, ta, side="right")
            empty = hi <= lo
            if empty.any():
                k = int(np.argmax(empty))
                err = LogError(path, "no wrench sample in a 10 ms BioTac frame",
                               topic=ingest.wrench_topic, trial=tid, time_ns=int(ta[k]))
            else:
                w_mean = (csum[hi] - csum[lo]) / (hi - lo)[:, None]
        if err is not None:
            bad[tid] = err
            continue
        ev = info[tid]
        d = by_trial[tid]
        row = {"session_file": path.name, "trial_id": int(tid), "session": int(ev.session),
               "replicate": int(ev.replicate), "commanded_angle": float(ev.commanded_angle),
               "speed": float(ev.speed), "distance": float(ev.distance),
               "grip_level": str(ev.grip_level), "grip_force": float(ev.grip_force),
               **{f"t_{e}": int(d[e]) for e in EVENTS}, "frames": int(len(ta)),
               "absent_fields": absent}
        el = np.stack([streams[0]["electrodes"][ia0:ia1], streams[1]["electrodes"][jb]], axis=1)
        pdc = np.stack([streams[0]["pdc"][ia0:ia1], streams[1]["pdc"][jb]], axis=1)
        el_out.append(el.astype(np.int16))
        pdc_out.append(pdc.astype(np.int16))
        w_out.append(w_mean)
        t_out.append(ta)
        row_out.append(np.full(len(ta), len(rows), np.int32))
        rows.append(row)

    def cat(parts, shape, dtype):
        return np.concatenate(parts) if parts else np.zeros((0, *shape), dtype)

    data = SessionTrials(
        rows=rows, electrodes=cat(el_out, (2, 19), np.int16), pdc=cat(pdc_out, (2,), np.int16),
        wrench=cat(w_out, (6,), float), time_ns=cat(t_out, (), np.int64),
        trial_row=cat(row_out, (), np.int32), messages=n_msgs,
        session_meta=dict(scan.metadata.get("session", {})),
        event_sessions=sorted({int(ev.session) for ev in events}))
    errs = [bad[t] for t in sorted(bad)] + lost_spans
    data.dropped = [{"file": path.name, "trial": e.trial, "reason": e.what} for e in errs]
    return data, errs


#: How far a session's stated rates may lie from its stamps.
RATE_TOLERANCE = 0.02


def _rate_hz(t: np.ndarray) -> float:
    return 1e9 / float(np.median(np.diff(t))) if len(t) > 1 else float("nan")


def check_metadata(path: Path, meta: dict, ingest: Ingest, limits: Limits,
                   biotac_t: list[np.ndarray], wrench_t: np.ndarray,
                   n_trials: int | None) -> None:
    """A session's metadata against its own data (the fields the stages rely on): the trial
    count against the trial events, the wrench rate against the wrench's stamps, and the BioTac
    frames against the frame the trials are cut in (``limits.frame_s``). A LogError names the
    field, the data and what was expected."""
    if "trials" in meta and n_trials is not None:    # None: duplicate ids, said per trial
        try:
            stated = int(meta["trials"])
        except ValueError:
            raise LogError(path, f"its metadata's trials = {meta['trials']!r} is not a "
                                 f"number") from None
        if stated != n_trials:
            raise LogError(path, f"its metadata says {stated} trials, but its trial events "
                                 f"hold {n_trials} (a session edited or copied together from "
                                 f"others?)", topic=ingest.events_topic)
    if "wrench_rate_hz" in meta and len(wrench_t) > 1:
        try:
            stated_hz = float(meta["wrench_rate_hz"])
        except ValueError:
            stated_hz = float("nan")
        got = _rate_hz(wrench_t)
        if np.isfinite(stated_hz) and not abs(got - stated_hz) <= RATE_TOLERANCE * stated_hz:
            raise LogError(path, f"the wrench's stamps come at {got:.1f} Hz, but the session's "
                                 f"metadata says wrench_rate_hz = {meta['wrench_rate_hz']} "
                                 f"(expected within {RATE_TOLERANCE:.0%})",
                           topic=ingest.wrench_topic)
    for topic, t in zip(ingest.biotac_topics, biotac_t, strict=True):
        got = _rate_hz(t)
        want = 1.0 / limits.frame_s
        if len(t) > 1 and not abs(got - want) <= RATE_TOLERANCE * want:
            raise LogError(path, f"the BioTac frames come at {got:.1f} Hz, but the trials are "
                                 f"cut in {limits.frame_s * 1e3:g} ms frames ({want:g} Hz, the "
                                 f"sensor's rate; docs/raw-logs.md)", topic=topic)


def absent_fields(session_meta: dict) -> str:
    """The BioTac fields a session lacks (its ``absent_fields`` metadata, written by ``mfm
    ingest``; a real recording without PDC holds zeros there), sorted and comma-separated, ""
    when it has all of them."""
    a = str(session_meta.get("absent_fields", "none"))
    return "" if a in ("", "none") else ", ".join(sorted(x.strip() for x in a.split(",")))


def lacks(rows: dict, field: str) -> list[str]:
    """The session files of a trials table whose recordings lack ``field`` (e.g. "pdc")."""
    absent = rows.get("absent_fields")
    if absent is None:
        return []
    return sorted({str(f) for f, a in zip(rows["session_file"], absent, strict=True)
                   if field in str(a).split(", ")})


def angle_wrap(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap radians to [-pi, pi)."""
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi
