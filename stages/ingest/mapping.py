"""The mapping file of ``mfm ingest``: which topic, field or column is which signal.

Every key is checked when the file is read, so a typo fails before any recording is opened;
the error names the mapping file and the key. docs/ingest.md shows one mapping per kind of
recording (ROS 1 bag, ROS 2 bag, text tables).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

KINDS = ("bag", "table")
EXPERIMENTS = ("perturbation", "presses")
TRIALS_FROM = ("events", "force", "pdc")
SIGNS = ("applied", "reaction")
TIME_UNITS = {"s": 1e9, "ms": 1e6, "us": 1e3, "ns": 1.0}
FORCE_UNITS = {"N": 1.0, "mN": 1e-3, "lbf": 4.4482216152605, "kgf": 9.80665}
EVENT_FIELDS = ("session", "replicate", "commanded_angle", "speed", "distance", "grip_level",
                "grip_force")
OUR_EVENTS = ("grasp", "baseline_start", "baseline_end", "perturbation_start",
              "perturbation_end", "release")


class IngestError(Exception):
    """A problem with a recording or its mapping; the message says where and what was expected."""

    named_error = True

    def __init__(self, where: str | Path, what: str):
        self.where, self.what = str(where), what
        super().__init__(f"{where}: {what}")

    def __reduce__(self):  # raised in a worker process, re-raised in the command
        return (IngestError, (self.where, self.what))


@dataclass
class BioTacMap:
    name: str
    electrodes: str | list              # bag: a field path; table: columns (list, "a:b", "x{k}")
    pdc: str | None = None
    tdc: str | None = None
    tac: str | None = None
    pac: str | None = None
    topic: str | None = None            # bags
    file: str | None = None             # tables
    baseline_file: str | None = None    # tables: a no-contact recording of this sensor


@dataclass
class WrenchMap:
    force: str | list                   # bag: the path of a Vector3 (or of a Wrench: ".force")
    torque: str | list | None = None
    topic: str | None = None
    file: str | None = None
    unit: str = "N"
    sign: str | None = None             # required: "applied" (the force on it) or "reaction"
    frame: str = "ft_sensor"
    rotation: list = field(default_factory=lambda: [[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]])
    range_n: float | None = None        # |F| component at or beyond this: saturated


@dataclass
class TimeMap:
    stamp: str = "header"               # bags: "header" (header.stamp) or "log" (receive time)
    column: str | int | None = None     # tables: a time column ...
    rate_hz: float | None = None        # ... or a stated rate
    unit: str = "s"
    start_s: float = 0.0                # tables with a rate: the first row's time


@dataclass
class TrialsMap:
    source: str = "events"              # "events", "force" or "pdc"
    topic: str | None = None            # events from a topic ...
    file: str | None = None             # ... or a table (columns time, trial_id, event, ...)
    fields: dict = field(default_factory=dict)   # our name -> their field/column
    names: dict = field(default_factory=dict)    # our event name -> theirs
    defaults: dict = field(default_factory=dict)  # constant attributes the events lack
    angle_unit: str = "rad"
    # segmentation (source "force" or "pdc")
    threshold: float = 0.5              # N (force) or counts (pdc) above the no-contact level
    release: float | None = None        # hysteresis: the contact ends below this (threshold / 2)
    min_contact_s: float = 0.2
    min_gap_s: float = 0.1
    tare_s: float = 0.2                 # the no-contact window before each contact
    guard_s: float = 0.05               # between that window and the contact
    rest_s: float | None = None         # a stated rest: the first seconds hold no contact
    #                                     (checked; without it the force's level is the
    #                                     sensor's own zero: recordings need not start at rest)
    sensor: str | None = None           # pdc: which sensor (default: the largest rise)


@dataclass
class Mapping:
    path: Path
    text: str
    kind: str
    experiment: str
    source: str
    biotacs: list[BioTacMap]
    wrench: WrenchMap
    time: TimeMap
    trials: TrialsMap
    protocol: str | None = None
    contact_angle_deg: float | None = None
    first_session: int = 1
    name: str | None = None             # presses: the output's name (default: the source's)
    delimiter: str | None = None        # tables: "," or None (any whitespace); default by suffix
    header: bool | str = True           # tables: the first row names the columns; "auto":
    #                                     each table by its first row (names or numbers)
    joint_topic: str | None = None      # bags: a sensor_msgs/JointState to carry along
    types: dict = field(default_factory=dict)  # "pkg/msg/Type" -> .msg file (relative to mapping)
    ignore_topics: list = field(default_factory=list)
    saturation: tuple[int, int] = (0, 4095)     # electrode/PDC counts at a rail: saturated
    dropouts: str = "refuse"            # rows of zero electrodes (a serial dropout): or "drop"
    spikes: str = "flag"                # isolated one-sample spikes: warn, or "drop" the rows
    spike_counts: float = 500.0         # a spike: this far from both neighbours, which agree


def _take(d: dict, cls, where: str, path: Path):
    """Build dataclass ``cls`` from table ``d``, refusing unknown keys by name."""
    known = set(cls.__dataclass_fields__)
    unknown = sorted(set(d) - known)
    if unknown:
        raise IngestError(path, f"[{where}]: unknown key(s) {', '.join(unknown)} (expected "
                                f"{', '.join(sorted(known))})")
    try:
        return cls(**d)
    except TypeError as e:
        raise IngestError(path, f"[{where}]: {e}") from None


def _choice(path: Path, key: str, value, allowed) -> None:
    if value not in allowed:
        raise IngestError(path, f"{key} = {value!r}: expected one of "
                                f"{', '.join(map(repr, allowed))}")


def load_mapping(path: str | Path) -> Mapping:
    """Read and check a mapping file: every key known, every choice one of its values, the
    experiment's and the source kind's requirements, a proper rotation."""
    path = Path(path)
    try:
        text = path.read_text()
        raw = tomllib.loads(text)
    except OSError as e:
        raise IngestError(path, f"cannot read the mapping file ({e.strerror})") from None
    except tomllib.TOMLDecodeError as e:
        raise IngestError(path, f"not valid TOML ({e})") from None
    raw = dict(raw)
    for key in ("kind", "experiment"):
        if key not in raw:
            raise IngestError(path, f"missing key {key!r}")
    biot = raw.pop("biotac", None)
    if not isinstance(biot, list) or not biot:
        raise IngestError(path, "missing [[biotac]] tables (one per sensor)")
    biotacs = [_take(dict(b), BioTacMap, f"biotac {i + 1}", path) for i, b in enumerate(biot)]
    if "wrench" not in raw:
        raise IngestError(path, "missing [wrench] table (the force/torque sensor)")
    wrench = _take(dict(raw.pop("wrench")), WrenchMap, "wrench", path)
    time = _take(dict(raw.pop("time", {})), TimeMap, "time", path)
    trials_raw = dict(raw.pop("trials", {}))
    if "from" in trials_raw:
        trials_raw["source"] = trials_raw.pop("from")
    trials = _take(trials_raw, TrialsMap, "trials", path)
    m = _take({**raw, "path": path, "text": text, "biotacs": biotacs, "wrench": wrench,
               "time": time, "trials": trials, "source": raw.get("source", "")},
              Mapping, "top level", path)
    if isinstance(m.saturation, list):
        m.saturation = tuple(m.saturation)
    for check in (_check_choices, _check_names, _check_experiment, _check_rotation,
                  _check_source_kind, _check_events):
        check(m)
    return m


def _check_choices(m: Mapping) -> None:
    path, wrench, time, trials = m.path, m.wrench, m.time, m.trials
    _choice(path, "kind", m.kind, KINDS)
    _choice(path, "experiment", m.experiment, EXPERIMENTS)
    _choice(path, "trials.from", trials.source, TRIALS_FROM)
    if wrench.sign is None:
        raise IngestError(path, "[wrench]: missing key 'sign': state whether the sensor reports "
                                "the force applied to it (sign = \"applied\") or its reaction "
                                "(sign = \"reaction\"); drivers differ and the pipeline never "
                                "guesses (docs/ingest.md)")
    _choice(path, "wrench.sign", wrench.sign, SIGNS)
    if m.header not in (True, False, "auto"):
        raise IngestError(path, f"header = {m.header!r}: expected true, false or \"auto\"")
    _choice(path, "dropouts", m.dropouts, ("refuse", "drop"))
    _choice(path, "spikes", m.spikes, ("flag", "drop"))
    if not m.spike_counts > 0:
        raise IngestError(path, f"spike_counts = {m.spike_counts}: expected > 0 (counts)")
    if trials.rest_s is not None and not trials.rest_s > 0:
        raise IngestError(path, f"trials.rest_s = {trials.rest_s}: expected > 0 seconds (or "
                                f"leave it out: the force's level is then the sensor's zero)")
    _choice(path, "wrench.unit", wrench.unit, tuple(FORCE_UNITS))
    _choice(path, "time.unit", time.unit, tuple(TIME_UNITS))
    _choice(path, "trials.angle_unit", trials.angle_unit, ("rad", "deg"))
    if not m.source:
        raise IngestError(path, "missing key 'source' (the lab or dataset the recording is "
                                "from; it goes into the output's metadata)")


def _check_names(m: Mapping) -> None:
    path, biotacs = m.path, m.biotacs
    names = [b.name for b in biotacs]
    if len(set(names)) != len(names):
        raise IngestError(path, f"[[biotac]] names repeat: {names}")
    for b in biotacs:
        if not b.name.replace("_", "").isalnum():
            raise IngestError(path, f"[[biotac]] name {b.name!r}: expected letters, digits, _")


def _check_experiment(m: Mapping) -> None:
    """A perturbation recording: a protocol, two sensors, trial events, a contact angle; a
    press recording: segmented from its signal."""
    path, trials, biotacs = m.path, m.trials, m.biotacs
    if m.experiment == "perturbation":
        if m.protocol not in ("ch2", "ch3"):
            raise IngestError(path, f"protocol = {m.protocol!r}: a perturbation recording needs "
                                    f"protocol = \"ch2\" or \"ch3\" (its data_raw folder)")
        if len(biotacs) != 2:
            raise IngestError(path, f"a perturbation recording needs exactly two [[biotac]] "
                                    f"tables (the instrumented face's digit first), got "
                                    f"{len(biotacs)}")
        if trials.source != "events":
            raise IngestError(path, "a perturbation recording is delimited by its trial events "
                                    "(trials.from = \"events\")")
        if m.contact_angle_deg is None:
            raise IngestError(path, "missing key 'contact_angle_deg' (the angle of the object's "
                                    "faces, Chapter 2/3: 30 deg)")
    elif trials.source == "events":
        raise IngestError(path, "a press recording is segmented from its signal "
                                "(trials.from = \"force\" or \"pdc\")")
    if m.first_session < 1:
        raise IngestError(path, f"first_session = {m.first_session}: sessions count from 1")


def _check_rotation(m: Mapping) -> None:
    path, wrench = m.path, m.wrench
    rot = wrench.rotation
    try:
        ok = len(rot) == 3 and all(len(r) == 3 for r in rot)
    except TypeError:
        ok = False
    if not ok:
        raise IngestError(path, "wrench.rotation: expected a 3 x 3 list of rows")
    import numpy as np

    r = np.asarray(rot, float)
    if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
        raise IngestError(path, "wrench.rotation: expected a proper rotation (orthonormal rows, "
                                "determinant +1); a sign flip of the whole force is "
                                "wrench.sign = \"reaction\"")


def _check_source_kind(m: Mapping) -> None:
    """A bag names topics; tables name files and exactly one clock (a column or a rate)."""
    path, wrench, time, trials, biotacs = m.path, m.wrench, m.time, m.trials, m.biotacs
    if m.kind == "bag":
        for b in biotacs:
            if not b.topic:
                raise IngestError(path, f"[[biotac]] {b.name}: missing key 'topic'")
        if not wrench.topic:
            raise IngestError(path, "[wrench]: missing key 'topic'")
        _choice(path, "time.stamp", time.stamp, ("header", "log"))
        if trials.source == "events" and not (trials.topic or trials.file):
            raise IngestError(path, "[trials]: missing key 'topic' (the trial event topic)")
    else:
        for b in biotacs:
            if not b.file:
                raise IngestError(path, f"[[biotac]] {b.name}: missing key 'file'")
        if not wrench.file:
            raise IngestError(path, "[wrench]: missing key 'file'")
        if (time.column is None) == (time.rate_hz is None):
            raise IngestError(path, "[time]: give exactly one of 'column' (a time column) and "
                                    "'rate_hz' (a stated rate)")
        if time.rate_hz is not None and not time.rate_hz > 0:
            raise IngestError(path, f"time.rate_hz = {time.rate_hz}: expected > 0")
        if trials.source == "events" and not trials.file:
            raise IngestError(path, "[trials]: missing key 'file' (the trial event table)")


def _check_events(m: Mapping) -> None:
    path, trials = m.path, m.trials
    for k in trials.names:
        if k not in OUR_EVENTS:
            raise IngestError(path, f"trials.names.{k}: expected one of {', '.join(OUR_EVENTS)}")
    for k in list(trials.fields) + list(trials.defaults):
        if k not in (*EVENT_FIELDS, "event", "trial_id", "time"):
            raise IngestError(path, f"trials: unknown event attribute {k!r} (expected "
                                    f"{', '.join(('event', 'trial_id', 'time', *EVENT_FIELDS))})")
