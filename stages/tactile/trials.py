"""Raw tactile session logs -> validated per-trial time series on the BioTac clock.

For each session file: the two BioTac streams, the object's wrench and the trial events, as
the ``[tactile.ingest]`` mapping names them (so a lab's bag with other topic names or another
BioTac message type needs no code change). Every trial keeps its frames from ``grasp`` to
``release``; the wrench is averaged over each 10 ms BioTac frame. Anything wrong is a
:class:`~stages.logs.reader.LogError` naming file, topic, trial and time; per-trial problems
can instead quarantine just that trial (``on_bad_trial = "quarantine"``).
"""

from __future__ import annotations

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
    return _Session(Path(path), ingest, limits).read()


class _Session:
    """One session file read in named steps: its topics, its trials from the events, what the
    file lost (a cut, corrupt chunks), the streams' checks, then each good trial's frames."""

    def __init__(self, path: Path, ingest: Ingest, limits: Limits):
        self.path, self.ingest, self.limits = path, ingest, limits
        self.scan = scan_mcap(path, set(ingest.required))
        self.by_trial: dict[int, dict[str, int]] = {}
        self.info: dict[int, object] = {}
        self.dup: set[int] = set()
        self.bad: dict[int, LogError] = {}
        self.spans: dict[int, tuple[int, int]] = {}
        self.lost_spans: list[LogError] = []

    def read(self) -> tuple[SessionTrials, list[LogError]]:
        scan, ingest = self.scan, self.ingest
        n_msgs = sum(len(td.payloads) for td in scan.topics.values())
        self._check_topics()
        events = _events(scan, ingest.events_topic)
        self._trials(events)
        self._lost()
        streams = [_biotac(scan, topic, ingest) for topic in ingest.biotac_topics]
        wt, wv = _wrench(scan, ingest.wrench_topic)
        if scan.truncated_at_ns is None and not scan.damaged:   # a damaged file lost some
            check_metadata(self.path, dict(scan.metadata.get("session", {})), ingest,
                           self.limits, [s["time"] for s in streams], wt,
                           None if self.dup else len(self.by_trial))
        self._check_streams(streams, wt, wv)
        data = self._cut(streams, wt, wv)
        data.messages = n_msgs
        data.event_sessions = sorted({int(ev.session) for ev in events})
        errs = [self.bad[t] for t in sorted(self.bad)] + self.lost_spans
        data.dropped = [{"file": self.path.name, "trial": e.trial, "reason": e.what}
                        for e in errs]
        return data, errs

    def _check_topics(self) -> None:
        path, scan, ingest = self.path, self.scan, self.ingest
        for topic in ingest.required:
            if topic not in scan.all_topics:
                raise LogError(path, f"missing topic (expected {', '.join(ingest.required)}; "
                                     f"the file has "
                                     f"{', '.join(sorted(scan.all_topics)) or 'none'})",
                               topic=topic)
        known = set(ingest.required) | set(ingest.ignore_topics)
        for topic in sorted(scan.all_topics):
            if topic not in known:
                raise LogError(path, f"unknown topic (expected {', '.join(sorted(known))}; "
                                     f"add it to tactile.ingest.ignore_topics to skip it)",
                               topic=topic)

    def _trials(self, events: list) -> None:
        """Events -> trials: each trial's event times; a duplicate id, a missing or
        out-of-order event makes the trial bad (a lost chunk or a cut is said as the cause)."""
        path, scan, topic = self.path, self.scan, self.ingest.events_topic
        by_trial, bad = self.by_trial, self.bad
        for ev in events:
            t = ev.header.stamp.sec * 1_000_000_000 + ev.header.stamp.nanosec
            d = by_trial.setdefault(ev.trial_id, {})
            if ev.event in d:
                self.dup.add(ev.trial_id)
            d[ev.event] = t
            self.info.setdefault(ev.trial_id, ev)
        for tid in sorted(self.dup):
            bad[tid] = LogError(path, f"duplicate trial id {tid} (its events appear more than "
                                      f"once)", topic=topic, trial=tid,
                                time_ns=min(by_trial[tid].values()))
        for tid, d in sorted(by_trial.items()):
            if tid in bad:
                continue
            missing = [e for e in EVENTS if e not in d]
            near = [(t0, t1, why) for t0, t1, why in scan.damaged if t1 >= min(d.values())]
            if missing and near:
                t0, t1, why = near[0]
                bad[tid] = LogError(path, f"{why} between t={t0 / 1e9:.3f} and {t1 / 1e9:.3f} "
                                          f"s (this trial's {', '.join(missing)} events are "
                                          f"lost)", topic=topic, trial=tid, time_ns=t0)
            elif missing and scan.truncated_at_ns is not None:
                bad[tid] = LogError(path, f"file truncated at t={scan.truncated_at_ns / 1e9:.3f}"
                                          f" s, before this trial ended (its "
                                          f"{', '.join(missing)} events are lost; expected a "
                                          f"complete MCAP)", topic=topic, trial=tid,
                                    time_ns=scan.truncated_at_ns)
            elif missing:
                bad[tid] = LogError(path, f"trial without its events: missing "
                                          f"{', '.join(missing)}", topic=topic, trial=tid,
                                    time_ns=min(d.values()))
            elif any(d[x] > d[y] for x, y in zip(EVENTS, EVENTS[1:], strict=False)):
                bad[tid] = LogError(path, "trial events out of order", topic=topic, trial=tid,
                                    time_ns=d["grasp"])
        self.spans = {tid: (d["grasp"], d["release"]) for tid, d in by_trial.items()
                      if tid not in bad}

    def _lost(self) -> None:
        """A cut or a corrupt chunk: the trials it reaches are bad, and the spans themselves
        are reported (a trial recorded only there cannot be named)."""
        path, scan, bad = self.path, self.scan, self.bad
        if scan.truncated_at_ns is not None:
            for tid, (_a, b) in self.spans.items():
                if b > scan.truncated_at_ns and tid not in bad:
                    bad[tid] = LogError(path, f"file truncated at t="
                                              f"{scan.truncated_at_ns / 1e9:.3f} s, before this "
                                              f"trial ended (expected a complete MCAP with a "
                                              f"footer)", trial=tid, time_ns=scan.truncated_at_ns)
            self.lost_spans.append(LogError(path, f"{scan.cut()}: any trial recorded after it "
                                                  f"is lost", time_ns=scan.truncated_at_ns))
        for t0, t1, why in scan.damaged:
            for tid, (a, b) in self.spans.items():
                if a <= t1 and t0 <= b and tid not in bad:
                    bad[tid] = LogError(path, f"{why} between t={t0 / 1e9:.3f} and "
                                              f"{t1 / 1e9:.3f} s", trial=tid, time_ns=t0)
            self.lost_spans.append(LogError(path, f"{why} between t={t0 / 1e9:.3f} and "
                                                  f"{t1 / 1e9:.3f} s: any trial recorded only "
                                                  f"there is lost", time_ns=t0))

    def _trial_at(self, t_ns: int) -> int | None:
        for tid, (a, b) in self.spans.items():
            if a <= t_ns <= b:
                return tid
        return None

    def _flag(self, t_ns: int, err: LogError, whole: bool = False) -> None:
        """Attach an error to the trial at t_ns, or to the file when no trial holds it."""
        tid = self._trial_at(t_ns)
        if tid is None:
            if whole:
                raise err
            return
        if tid not in self.bad:
            self.bad[tid] = LogError(self.path, err.what, topic=err.topic, trial=tid,
                                     time_ns=t_ns)

    def _check_streams(self, streams: list[dict], wt: np.ndarray, wv: np.ndarray) -> None:
        """Times going backwards (every one), counts outside 12 bits, a non-finite or too large
        force: each attached to its trial (a backwards time outside every trial: the file)."""
        path, ingest, flag = self.path, self.ingest, self._flag
        for topic, t in [(tp, s["time"]) for tp, s in zip(ingest.biotac_topics, streams,
                                                           strict=True)] + [
                (ingest.wrench_topic, wt)]:
            for when in _backwards(t):  # every one: each lands in its own trial (or the file)
                flag(int(when), LogError(path, "time goes backwards (expected strictly "
                                               "increasing log times)", topic=topic,
                                         time_ns=int(when)), whole=True)
        for topic, s in zip(ingest.biotac_topics, streams, strict=True):
            for name in ("electrodes", "pdc"):
                v = s[name]
                vv = v.reshape(len(v), -1)
                wrong = np.nonzero(((vv < 0) | (vv > 4095)).any(axis=1))[0]
                for k in wrong[:1]:
                    flag(int(s["time"][k]), LogError(path, f"{name} out of range (expected "
                                                           f"12-bit counts 0-4095, got "
                                                           f"{vv[k].min()}..{vv[k].max()})",
                                                     topic=topic))
                for k in wrong[1:]:
                    flag(int(s["time"][k]), LogError(path, f"{name} out of range", topic=topic))
        lim = self.limits.max_force_n
        not_finite = ~np.isfinite(wv).all(axis=1)
        too_big = np.abs(np.where(np.isfinite(wv), wv, 0.0)[:, :3]).max(axis=1) > lim
        for k in np.nonzero(not_finite | too_big)[0]:
            what = ("NaN or infinite wrench values" if not_finite[k] else
                    f"force above {lim} N (tactile.trials.max_force_n)")
            flag(int(wt[k]), LogError(path, what, topic=ingest.wrench_topic))

    def _cut(self, streams: list[dict], wt: np.ndarray, wv: np.ndarray) -> SessionTrials:
        """Each good trial's frames on sensor 1's clock, sensor 2 matched, the wrench averaged
        per frame; a trial without frames, with a gap, an unmatched sensor or a frame without
        a wrench sample becomes bad."""
        rows, el_out, pdc_out, w_out, t_out, row_out = [], [], [], [], [], []
        absent = absent_fields(self.scan.metadata.get("session", {}))
        t_a = streams[0]["time"]
        csum = np.vstack([np.zeros((1, 6)), np.cumsum(np.where(np.isfinite(wv), wv, 0.0),
                                                      axis=0)])
        for tid in sorted(self.spans):
            if tid in self.bad:
                continue
            a, b = self.spans[tid]
            ia0, ia1 = np.searchsorted(t_a, [a, b], side="left")
            ta = t_a[ia0:ia1]
            got = self._frames(tid, a, b, ta, streams[1]["time"], wt, csum)
            if isinstance(got, LogError):
                self.bad[tid] = got
                continue
            jb, w_mean = got
            ev, d = self.info[tid], self.by_trial[tid]
            rows.append({"session_file": self.path.name, "trial_id": int(tid),
                         "session": int(ev.session), "replicate": int(ev.replicate),
                         "commanded_angle": float(ev.commanded_angle),
                         "speed": float(ev.speed), "distance": float(ev.distance),
                         "grip_level": str(ev.grip_level), "grip_force": float(ev.grip_force),
                         **{f"t_{e}": int(d[e]) for e in EVENTS}, "frames": int(len(ta)),
                         "absent_fields": absent})
            el = np.stack([streams[0]["electrodes"][ia0:ia1], streams[1]["electrodes"][jb]],
                          axis=1)
            pdc = np.stack([streams[0]["pdc"][ia0:ia1], streams[1]["pdc"][jb]], axis=1)
            el_out.append(el.astype(np.int16))
            pdc_out.append(pdc.astype(np.int16))
            w_out.append(w_mean)
            t_out.append(ta)
            row_out.append(np.full(len(ta), len(rows) - 1, np.int32))

        def cat(parts, shape, dtype):
            return np.concatenate(parts) if parts else np.zeros((0, *shape), dtype)

        return SessionTrials(
            rows=rows, electrodes=cat(el_out, (2, 19), np.int16),
            pdc=cat(pdc_out, (2,), np.int16), wrench=cat(w_out, (6,), float),
            time_ns=cat(t_out, (), np.int64), trial_row=cat(row_out, (), np.int32),
            session_meta=dict(self.scan.metadata.get("session", {})))

    def _frames(self, tid: int, a: int, b: int, ta: np.ndarray, t_b: np.ndarray,
                wt: np.ndarray, csum: np.ndarray) -> tuple[np.ndarray, np.ndarray] | LogError:
        """One trial's matched second-sensor frames and mean wrench per frame, or its error."""
        path, ingest, limits = self.path, self.ingest, self.limits
        frame_ns = int(limits.frame_s * 1e9)
        if len(ta) < 2:
            return LogError(path, "no BioTac frames in the trial",
                            topic=ingest.biotac_topics[0], trial=tid, time_ns=a)
        edges = np.concatenate([[a], ta, [b]])
        gaps = np.diff(edges)
        k = int(np.argmax(gaps))
        if gaps[k] > int(limits.max_gap_s * 1e9):
            return LogError(path, f"gap of {gaps[k] / 1e9:.3f} s in the BioTac stream "
                                  f"(tactile.trials.max_gap_s = {limits.max_gap_s})",
                            topic=ingest.biotac_topics[0], trial=tid, time_ns=int(edges[k]))
        jb, off = _nearest(t_b, ta)
        if off.max() > frame_ns // 2:
            k = int(np.argmax(off))
            return LogError(path, "the second BioTac has no frame within 5 ms of the first's",
                            topic=ingest.biotac_topics[1], trial=tid, time_ns=int(ta[k]))
        lo = np.searchsorted(wt, ta - frame_ns, side="right")
        hi = np.searchsorted(wt, ta, side="right")
        empty = hi <= lo
        if empty.any():
            k = int(np.argmax(empty))
            return LogError(path, "no wrench sample in a 10 ms BioTac frame",
                            topic=ingest.wrench_topic, trial=tid, time_ns=int(ta[k]))
        return jb, (csum[hi] - csum[lo]) / (hi - lo)[:, None]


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
