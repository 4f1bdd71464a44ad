"""Bags and tables -> arrays, as the mapping names the signals.

Bags are read with ``rosbags`` (ROS 1 ``.bag`` files; ROS 2 bag folders in sqlite3 or MCAP
storage), which decodes each message from the definition stored in the bag; a type the bag
does not define can be given as ``.msg`` text under ``[types]`` in the mapping. Tables are read
with numpy. Nothing is checked for plausibility here (write.py does that); what cannot be read
at all (a missing topic, field or column, a type without a definition) is an
:class:`IngestError` naming the file and the topic, field or column, with what is there.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stages.ingest.mapping import FORCE_UNITS, TIME_UNITS, IngestError, Mapping


@dataclass
class Stream:
    """One BioTac's frames."""

    where: str                          # "file, topic /x" or "file" (for errors)
    time_ns: np.ndarray                 # (n,) int64
    electrodes: np.ndarray              # (n, 19) float64 (tables may hold NaN)
    pdc: np.ndarray | None = None       # (n,)
    tdc: np.ndarray | None = None
    tac: np.ndarray | None = None
    pac: np.ndarray | None = None       # (n, 22)
    columns: dict = field(default_factory=dict)  # signal -> the column names (tables)
    row: np.ndarray | None = None       # each frame's source row, once rows were dropped
    header: bool = False                # tables: the file has a header row (row labels)

    def source_row(self, i: int) -> int:
        """The 0-based row (message) of the source that frame ``i`` came from."""
        return int(self.row[i]) if self.row is not None else int(i)


@dataclass
class Recording:
    """Everything read from one source (a bag, or a folder of tables)."""

    source: Path
    biotacs: dict[str, Stream]
    wrench_where: str
    wrench_t: np.ndarray                # (m,) int64 ns
    wrench: np.ndarray                  # (m, 6) N, N m, as the sensor reports (unit-scaled)
    events: list[dict]                  # {time_ns, trial_id, event (ours), attributes...}
    baselines: dict[str, Stream] = field(default_factory=dict)
    files: list[Path] = field(default_factory=list)   # every file read (provenance)
    joints: list[tuple] = field(default_factory=list)  # (t_ns, names, position, velocity, effort)
    cleaning: list[dict] = field(default_factory=list)  # dropout / spike rows per stream
    wrench_header: bool = False         # tables: the force file has a header row


# --- bags -------------------------------------------------------------------------------------


def _get(msg: object, path: str):
    for part in path.split("."):
        msg = msg[int(part)] if part.isdigit() else getattr(msg, part)
    return msg


def _getter(path: str):
    """``_get`` for one path, parsed once (it runs for every message of a topic)."""
    from operator import attrgetter, itemgetter

    steps = [itemgetter(int(p)) if p.isdigit() else attrgetter(p) for p in path.split(".")]
    if len(steps) == 1:
        return steps[0]

    def get(msg: object):
        for step in steps:
            msg = step(msg)
        return msg

    return get


def bag_paths(src: Path) -> tuple[list[Path], list[Path]]:
    """What AnyReader opens for ``src``, and every file to hash for provenance."""
    if src.is_dir():
        if not (src / "metadata.yaml").is_file():
            raise IngestError(src, "a folder that is not a ROS 2 bag (no metadata.yaml); expected "
                                   "a ROS 1 .bag file or a ROS 2 bag folder")
        files = sorted(p for p in src.iterdir() if p.is_file())
        return [src], files
    if src.suffix == ".bag":
        return [src], [src]
    if src.suffix in (".db3", ".mcap") and (src.parent / "metadata.yaml").is_file():
        return [src.parent], sorted(p for p in src.parent.iterdir() if p.is_file())
    raise IngestError(src, "expected a ROS 1 .bag file or a ROS 2 bag folder (with "
                           "metadata.yaml beside its .db3 or .mcap)")


def _typestore_extras(m: Mapping) -> dict:
    from rosbags.typesys import get_types_from_msg

    typs: dict = {}
    for name, rel in m.types.items():
        p = (m.path.parent / rel)
        try:
            typs.update(get_types_from_msg(p.read_text(), name))
        except OSError as e:
            raise IngestError(m.path, f"types.{name}: cannot read {rel} ({e.strerror})") from None
        except Exception as e:  # rosbags' parser errors
            raise IngestError(m.path, f"types.{name}: not a valid .msg definition ({e})") from None
    return typs


class _Fields:
    """One topic's mapped fields, taken out of each message as the bag streams by (the message
    objects are not kept: memory is what the arrays hold), with the first bad message named."""

    def __init__(self, src: Path, topic: str, stamp: str):
        self.src, self.topic, self.stamp = src, topic, stamp
        self.getters: dict[str, tuple] = {}       # name -> (getter, path, width)
        self.values: dict[str, list] = {}
        self.shapes: dict[str, tuple] = {}
        self.t_log: list[int] = []
        self.t: list[int] = []

    def want(self, name: str, path: str, width: int | None) -> None:
        self.getters[name] = (_getter(path), path, width)
        self.values[name] = []

    def add(self, t_log: int, msg: object) -> None:
        at = f"topic {self.topic}: the message at log time {t_log / 1e9:.3f} s"
        if self.stamp == "log":
            self.t.append(int(t_log))
        else:
            try:
                st = msg.header.stamp
                self.t.append(int(st.sec) * 1_000_000_000 + int(st.nanosec))
            except AttributeError:
                raise IngestError(self.src, f"topic {self.topic}: the messages have no "
                                            f"header.stamp (set time.stamp = \"log\" to use the "
                                            f"bag's receive times)") from None
        self.t_log.append(int(t_log))
        for name, (get, path, width) in self.getters.items():
            try:
                v = get(msg)
            except (AttributeError, IndexError, TypeError) as e:
                raise IngestError(self.src, f"topic {self.topic}: no field {path!r} in its "
                                            f"messages ({type(msg).__name__}: {e})") from None
            try:
                arr = np.asarray(v, np.float64)
            except (ValueError, TypeError) as e:
                raise IngestError(self.src, f"{at}: field {path!r} is not numeric ({e})"
                                  ) from None
            first = self.shapes.setdefault(name, arr.shape)
            if arr.shape != first:
                raise IngestError(self.src, f"{at}: field {path!r}: the messages hold different "
                                            f"numbers of values ({first} before, {arr.shape} "
                                            f"here)")
            if width is None and arr.ndim != 0:
                raise IngestError(self.src, f"topic {self.topic}: field {path!r}: expected one "
                                            f"number per message, got {arr.shape}")
            if width is not None and arr.shape != (width,):
                got = "one number" if arr.ndim == 0 else f"{arr.shape[0]} values"
                raise IngestError(self.src, f"topic {self.topic}: field {path!r}: expected "
                                            f"{width} values per message, got {got}")
            self.values[name].append(arr)

    def array(self, name: str) -> np.ndarray:
        v = self.values[name]
        return np.stack(v) if v else np.zeros((0,))

    def times(self) -> np.ndarray:
        return np.array(self.t, np.int64)


def read_bag(src: Path, m: Mapping) -> Recording:
    """Read the mapped topics of one bag, message by message."""
    open_paths, files = bag_paths(src)
    fields = _wanted_fields(src, m)
    events, joints = _stream_bag(src, m, open_paths, fields)
    return _bag_recording(src, m, fields, events, joints, files)


def _wanted_fields(src: Path, m: Mapping) -> dict[str, _Fields]:
    """Per topic, the fields the mapping names (each BioTac's signals, the wrench's axes)."""
    fields: dict[str, _Fields] = {}

    def on(topic: str) -> _Fields:
        return fields.setdefault(topic, _Fields(src, topic, m.time.stamp))

    for b in m.biotacs:
        f = on(b.topic)
        f.want(f"{b.name}.electrodes", str(b.electrodes), 19)
        for name in ("pdc", "tdc", "tac"):
            if getattr(b, name):
                f.want(f"{b.name}.{name}", getattr(b, name), None)
        if b.pac:
            f.want(f"{b.name}.pac", b.pac, 22)
    w = m.wrench
    fw = on(w.topic)
    for a in "xyz":
        fw.want(f"force.{a}", f"{w.force}.{a}", None)
        if w.torque:
            fw.want(f"torque.{a}", f"{w.torque}.{a}", None)
    return fields


def _open_bag(src: Path, m: Mapping, open_paths: list[Path]):
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.typesys import Stores, get_typestore

    extras = _typestore_extras(m)
    default = get_typestore(Stores.ROS2_HUMBLE)
    if extras:
        default.register(extras)
    try:
        reader = AnyReader(open_paths, default_typestore=default)
        reader.open()
    except AnyReaderError as e:
        raise IngestError(src, f"cannot open the bag ({e})") from None
    if extras:
        try:
            reader.typestore.register(extras)
        except Exception as e:
            reader.close()
            raise IngestError(m.path, f"[types]: {e}") from None
    return reader


def _check_bag_topics(src: Path, reader, wanted: set[str]) -> None:
    topics = reader.topics
    for t in sorted(wanted):
        if t not in topics:
            raise IngestError(src, f"topic {t}: missing (the bag has "
                                   f"{', '.join(sorted(topics)) or 'no topics'})")
        typ = topics[t].msgtype
        if typ not in reader.typestore.fielddefs:
            raise IngestError(src, f"topic {t}: message type {typ} has no definition in the "
                                   f"bag or the mapping (add it under [types] as \"{typ}\" = "
                                   f"\"path/to/{typ.split('/')[-1]}.msg\")")


def _stream_bag(src: Path, m: Mapping, open_paths: list[Path], fields: dict[str, _Fields]
                ) -> tuple[list[dict], list[tuple]]:
    """One pass over the bag's wanted messages: the fields taken out of each, the trial events
    and joint states turned into plain records."""
    events_topic = m.trials.topic if m.trials.source == "events" else None
    wanted = set(fields) | ({events_topic} if events_topic else set()) | (
        {m.joint_topic} if m.joint_topic else set())
    events: list[dict] = []
    joints: list[tuple] = []
    reader = _open_bag(src, m, open_paths)
    try:
        _check_bag_topics(src, reader, wanted)
        conns = [c for c in reader.connections if c.topic in wanted]
        ev_stamps = _Fields(src, events_topic or "", m.time.stamp)
        js_stamps = _Fields(src, m.joint_topic or "", m.time.stamp)
        for c, t_log, raw in reader.messages(connections=conns):
            try:
                msg = reader.deserialize(raw, c.msgtype)
            except Exception as e:
                raise IngestError(src, f"topic {c.topic}: cannot decode a {c.msgtype} at "
                                       f"log time {t_log / 1e9:.3f} s ({e})") from None
            if c.topic in fields:
                fields[c.topic].add(t_log, msg)
            if c.topic == events_topic:
                ev_stamps.add(t_log, msg)
                events.append(_event(src, f"topic {c.topic}", m,
                                     lambda k, x=msg: _get(x, k), ev_stamps.t[-1]))
            if c.topic == m.joint_topic:
                js_stamps.add(t_log, msg)
                joints.append(_joint_state(src, m, js_stamps.t[-1], msg))
    finally:
        reader.close()
    return events, joints


def _joint_state(src: Path, m: Mapping, t_ns: int, msg) -> tuple:
    try:
        return (t_ns, [str(n) for n in msg.name],
                *(np.asarray(getattr(msg, k), float) for k in ("position", "velocity",
                                                              "effort")))
    except AttributeError as e:
        raise IngestError(src, f"topic {m.joint_topic}: not a sensor_msgs/JointState ({e})"
                          ) from None


def _bag_recording(src: Path, m: Mapping, fields: dict[str, _Fields], events: list[dict],
                   joints: list[tuple], files: list[Path]) -> Recording:
    biotacs = {}
    for b in m.biotacs:
        f = fields[b.topic]
        if not f.t:
            raise IngestError(src, f"topic {b.topic}: no messages")
        s = Stream(where=f"{src.name}, topic {b.topic}", time_ns=f.times(),
                   electrodes=f.array(f"{b.name}.electrodes"))
        for name in ("pdc", "tdc", "tac", "pac"):
            if f"{b.name}.{name}" in f.values:
                setattr(s, name, f.array(f"{b.name}.{name}"))
        biotacs[b.name] = s
    w = m.wrench
    fw = fields[w.topic]
    if not fw.t:
        raise IngestError(src, f"topic {w.topic}: no messages")
    scale = FORCE_UNITS[w.unit]
    n = len(fw.t)
    force = [fw.array(f"force.{a}") * scale for a in "xyz"]
    torque = ([fw.array(f"torque.{a}") for a in "xyz"] if w.torque
              else [np.zeros(n) for _ in range(3)])
    return Recording(source=src, biotacs=biotacs, wrench_where=f"{src.name}, topic {w.topic}",
                     wrench_t=fw.times(), wrench=np.stack([*force, *torque], axis=1),
                     events=events, files=files, joints=joints)


def _event(src: Path, where: str, m: Mapping, get, t_ns: int) -> dict:
    """One trial event in our terms, from a message or a table row."""
    tr = m.trials
    theirs = {v: k for k, v in tr.names.items()}
    fields = {"event": "event", "trial_id": "trial_id", **tr.fields}
    out: dict = {"time_ns": t_ns}
    for ours in ("event", "trial_id", "session", "replicate", "commanded_angle", "speed",
                 "distance", "grip_level", "grip_force"):
        if ours in tr.defaults and ours not in tr.fields:
            out[ours] = tr.defaults[ours]
            continue
        name = fields.get(ours, ours)
        try:
            out[ours] = get(name)
        except (AttributeError, IndexError, KeyError, TypeError):
            if ours in ("event", "trial_id", "commanded_angle", "speed", "distance"):
                raise IngestError(src, f"{where}: no {name!r} in the trial events (map it with "
                                       f"trials.fields.{ours} or give trials.defaults.{ours})"
                                  ) from None
            out[ours] = {"session": 0, "replicate": 0, "grip_level": "range",
                         "grip_force": float("nan")}[ours]
    ev = str(out["event"])
    out["event"] = theirs.get(ev, ev)
    if tr.angle_unit == "deg":
        out["commanded_angle"] = np.radians(float(out["commanded_angle"]))
    return out


# --- tables -----------------------------------------------------------------------------------


@dataclass
class Table:
    path: Path
    names: list[str]
    blocks: list[np.ndarray]            # (rows, columns) float64, in blocks of rows
    ns_time: np.ndarray | None = None   # the time column parsed exactly (time.unit = "ns")
    header: bool = False                # its first row named the columns

    @property
    def rows(self) -> int:
        return sum(len(b) for b in self.blocks)

    def take(self, cols: list[int] | int) -> np.ndarray:
        """Columns ``cols`` (a list: (rows, len) ; an int: (rows,)), copied out of the blocks:
        the whole table never exists in one piece."""
        return np.concatenate([b[:, cols] for b in self.blocks])


BLOCK_ROWS = 16384


# kept whole: the per-line hot loop of the table reader; helpers per line cost a call per
# row on tables of millions of rows (benchmarks/bench_ingest.py)
def read_table(path: Path, m: Mapping, cache: dict) -> Table:  # noqa: C901, PLR0915
    """A numeric table with a header row of names (or numbered columns), read line by line
    into blocks of rows: the memory held is the parsed numbers (8 bytes a cell, never the text,
    never a second copy), and the first bad row stops the read there."""
    if path in cache:
        return cache[path]
    if not path.is_file():
        raise IngestError(path, "missing (named by the mapping)")
    delim = m.delimiter if m.delimiter is not None else ("," if path.suffix == ".csv" else None)
    split = (lambda ln: ln.split(delim)) if delim else str.split
    names: list[str] | None = None
    ncol = tcol = None
    blocks: list[np.ndarray] = []
    ns_blocks: list[np.ndarray] = []
    data = ns = None
    n = j = 0                           # rows read; rows in the current block
    header = m.header
    with open(path) as f:
        for ln in f:
            if not ln.strip() or ln.lstrip().startswith("#"):
                continue
            if header == "auto":
                header = not all(_is_float(c) for c in split(ln.rstrip("\r\n")))
            if names is None and header:
                names = [c.strip().strip('"') for c in split(ln.rstrip("\r\n"))]
                if names and all(_is_float(c) for c in names):
                    shown = ", ".join(names[:6]) + (" ..." if len(names) > 6 else "")
                    raise IngestError(path, f"row 1 holds numbers ({shown}), not column names: "
                                            f"a table without a header row needs header = "
                                            f"false in the mapping (its columns are then "
                                            f"numbered from 1, e.g. electrodes = \"1:19\")")
                continue
            cells = split(ln.rstrip("\r\n"))
            if ncol is None:
                names = names or []
                ncol = len(names) if names else len(cells)
                # integer ns since an epoch (about 1.6e18) do not survive float64: parse exactly
                tcol = (names.index(str(m.time.column)) if m.time.unit == "ns" and names
                        and str(m.time.column) in names else None)
            row = n + (2 if header else 1)
            if len(cells) != ncol:
                raise IngestError(path, f"row {row}: {len(cells)} columns, expected {ncol}")
            if data is None or j == len(data):
                data, j = np.empty((BLOCK_ROWS, ncol)), 0
                blocks.append(data)
                if tcol is not None:
                    ns = np.zeros(BLOCK_ROWS, np.int64)
                    ns_blocks.append(ns)
            try:
                data[j] = [float(c) if c.strip() else np.nan for c in cells]
            except ValueError:
                bad = next(c for c in cells if c.strip() and not _is_float(c))
                raise IngestError(path, f"row {row}: {bad.strip()!r} is not a number") from None
            if ns is not None:
                try:
                    ns[j] = int(cells[tcol])
                except ValueError:
                    raise IngestError(path, f"row {row}: time {cells[tcol].strip()!r} is not "
                                            f"whole nanoseconds (time.unit = \"ns\")") from None
            n += 1
            j += 1
    if data is None:
        raise IngestError(path, "empty table")
    if not names:
        names = [str(k + 1) for k in range(ncol)]
    blocks[-1] = blocks[-1][:j]
    ns_time = None
    if ns_blocks:
        ns_blocks[-1] = ns_blocks[-1][:j]
        ns_time = np.concatenate(ns_blocks)
    t = Table(path, names, blocks, ns_time, header=bool(header))
    cache[path] = t
    return t


def _is_float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def columns(spec, width: int | None, table: Table, key: str) -> list[int]:
    """Column indexes for a spec: a name or 1-based number, a list of them, "a:b" (1-based,
    inclusive), or a pattern with {k} for k = 1..width."""
    if isinstance(spec, str) and "{k}" in spec:
        if width is None:
            raise IngestError(table.path, f"{key} = {spec!r}: a {{k}} pattern needs a vector")
        spec = [spec.replace("{k}", str(k)) for k in range(1, width + 1)]
    elif isinstance(spec, str) and ":" in spec:
        a, _, b = spec.partition(":")
        try:
            spec = list(range(int(a), int(b) + 1))
        except ValueError:
            raise IngestError(table.path, f"{key} = {spec!r}: expected \"first:last\" column "
                                          f"numbers") from None
    if not isinstance(spec, list):
        spec = [spec]
    out = []
    for c in spec:
        if isinstance(c, int):
            if not 1 <= c <= len(table.names):
                raise IngestError(table.path, f"{key}: column {c} does not exist (the table has "
                                              f"{len(table.names)} columns)")
            out.append(c - 1)
        elif str(c) in table.names:
            out.append(table.names.index(str(c)))
        else:
            shown = ", ".join(table.names[:30]) + (" ..." if len(table.names) > 30 else "")
            raise IngestError(table.path, f"{key}: missing column {c!r} (the table has {shown})")
    if width is not None and len(out) != width:
        raise IngestError(table.path, f"{key}: expected {width} columns, got {len(out)}")
    if width is None and len(out) != 1:
        raise IngestError(table.path, f"{key}: expected one column, got {len(out)}")
    return out


def _times(table: Table, m: Mapping, ref: tuple[Path, np.ndarray] | None,
           own_clock: bool = False) -> np.ndarray:
    """Row times (ns): the time column, the stated rate, or the reference table's rows (a
    no-contact file, ``own_clock``, without either: the frames' median spacing from 0)."""
    tm = m.time
    if tm.column is not None and (str(tm.column) in table.names or isinstance(tm.column, int)):
        (c,) = columns(tm.column, None, table, "time.column")
        if table.ns_time is not None:
            return table.ns_time
        t = table.take(c)
        if not np.isfinite(t).all():
            r = int(np.argmax(~np.isfinite(t)))
            raise IngestError(table.path, f"row {r + 1 + table.header}: missing time (column "
                                          f"{tm.column!r})")
        return np.round(t * TIME_UNITS[tm.unit]).astype(np.int64)
    n = table.rows
    if tm.rate_hz is not None and ref is not None and len(ref[1]) != n and not own_clock:
        raise IngestError(table.path, f"{n} rows, but {ref[0].name} has {len(ref[1])}: the rows "
                                      f"do not match (with time.rate_hz every file's rows are "
                                      f"the same samples)")
    if tm.rate_hz is not None:
        return np.round((tm.start_s + np.arange(n) / tm.rate_hz) * 1e9).astype(np.int64)
    if own_clock and ref is not None and len(ref[1]) > 1:
        return (np.arange(n) * int(np.median(np.diff(ref[1])))).astype(np.int64)
    if ref is None:
        raise IngestError(table.path, f"missing time column {tm.column!r} (the table has "
                                      f"{', '.join(table.names[:20])})")
    rpath, rt = ref
    if len(rt) != n:
        raise IngestError(table.path, f"{n} rows, but {rpath.name} (whose time column it shares) "
                                      f"has {len(rt)}: the rows do not match")
    return rt


def read_event_table(path: Path, m: Mapping) -> list[dict]:
    """Trial events from a table: one row per event, a time column, the event's name, its
    trial and the mapped attributes (text allowed)."""
    if not path.is_file():
        raise IngestError(path, "missing (named by trials.file)")
    delim = m.delimiter if m.delimiter is not None else ("," if path.suffix == ".csv" else None)
    rows = [ln for ln in path.read_text().splitlines()
            if ln.strip() and not ln.lstrip().startswith("#")]
    if not rows:
        raise IngestError(path, "empty table")
    split = (lambda ln: [c.strip().strip('"') for c in ln.split(delim)]) if delim else str.split
    names = split(rows[0])
    tcol = m.trials.fields.get("time", "time")
    if tcol not in names:
        raise IngestError(path, f"missing column {tcol!r} (the event times; the table has "
                                f"{', '.join(names)})")
    out = []
    for i, ln in enumerate(rows[1:], start=2):
        cells = split(ln)
        if len(cells) != len(names):
            raise IngestError(path, f"row {i}: {len(cells)} columns, expected {len(names)}")
        row = dict(zip(names, cells, strict=True))

        def get(k: str, row=row, i=i):
            v = row[k]
            if k in (m.trials.fields.get("event", "event"), m.trials.fields.get(
                    "grip_level", "grip_level")):
                return v
            try:
                return int(v) if k == m.trials.fields.get("trial_id", "trial_id") else float(v)
            except ValueError:
                raise IngestError(path, f"row {i}: column {k!r}: {v!r} is not a number") from None

        try:
            t_ns = (int(row[tcol]) if m.time.unit == "ns" else
                    int(round(float(row[tcol]) * TIME_UNITS[m.time.unit])))
        except ValueError:
            raise IngestError(path, f"row {i}: time {row[tcol]!r} is not a number") from None
        out.append(_event(path, f"row {i}", m, get, t_ns))
    return out


def read_tables(src: Path, m: Mapping) -> Recording:
    """Read the mapped columns of a folder of tables."""
    if not src.is_dir():
        raise IngestError(src, "expected the folder holding the mapping's tables")
    cache: dict = {}
    ref: tuple[Path, np.ndarray] | None = None
    biotacs, baselines = {}, {}

    def rel(p: Path) -> str:
        """A file by its path relative to SRC: two sessions' folders hold files of one name."""
        return f"{src.name}/{p.relative_to(src).as_posix()}" if p.is_relative_to(src) else str(p)

    def stream(b, file: str, what: str) -> Stream:
        nonlocal ref
        tab = read_table(src / file, m, cache)
        t = _times(tab, m, ref, own_clock=what == "baseline")
        if ref is None and what == "frames":
            ref = (tab.path, t)
        cols = columns(b.electrodes, 19, tab, f"biotac {b.name}: electrodes")
        s = Stream(where=rel(tab.path), time_ns=t, electrodes=tab.take(cols),
                   header=tab.header)
        s.columns["electrodes"] = [tab.names[i] for i in cols]
        for name in ("pdc", "tdc", "tac"):
            spec = getattr(b, name)
            if spec is not None:
                (c,) = columns(spec, None, tab, f"biotac {b.name}: {name}")
                setattr(s, name, tab.take(c))
                s.columns[name] = [tab.names[c]]
        if b.pac is not None:
            s.pac = tab.take(columns(b.pac, 22, tab, f"biotac {b.name}: pac"))
        return s

    for b in m.biotacs:
        biotacs[b.name] = stream(b, b.file, "frames")
        if b.baseline_file:
            baselines[b.name] = stream(b, b.baseline_file, "baseline")
    w = m.wrench
    tab = read_table(src / w.file, m, cache)
    wt = _times(tab, m, ref)
    f = tab.take(columns(w.force, 3, tab, "wrench.force")) * FORCE_UNITS[w.unit]
    tq = (tab.take(columns(w.torque, 3, tab, "wrench.torque")) if w.torque is not None
          else np.zeros((len(f), 3)))
    events = []
    if m.trials.source == "events":
        events = read_event_table(src / m.trials.file, m)
        cache[src / m.trials.file] = None
    for k in cache:     # the columns are taken: the whole tables need not stay in memory
        cache[k] = None
    return Recording(source=src, biotacs=biotacs, wrench_where=rel(tab.path), wrench_t=wt,
                     wrench=np.hstack([f, tq]), events=events, baselines=baselines,
                     files=sorted(cache), wrench_header=tab.header)
