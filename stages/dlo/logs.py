"""Reading DLO controller logs (data_raw/dlo/<task>/*.mcap) into arrays, with clear errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from stages.logs.reader import (
    LogError,
    decode_generic,
    decode_pose,
    decode_tension_control,
    scan_mcap,
)

CONTROL = "/dlo/control"
PHASE = "/dlo/phase"
SHAPE = "/sim/dlo/shape"
DEMO = "/demo/pose"
JOINTS = "/wam/joint_states"
ARM_JOINTS = tuple(f"wam_j{i}" for i in range(1, 8))


def _whole(scan) -> None:
    """A DLO run is one continuous record: any cut or corrupt chunk makes it unusable."""
    why = scan.damage()
    if why:
        raise LogError(scan.path, why)


def _check_times(path: Path, topic: str, stamps: np.ndarray, what: str,
                 strict: bool = True) -> None:
    step = np.diff(stamps)
    bad = np.flatnonzero(step <= 0 if strict else step < 0)
    if len(bad):
        order = "strictly increasing" if strict else "non-decreasing"
        raise LogError(path, f"{what} out of order{' or duplicated' if strict else ''} at "
                             f"{len(bad)} place(s) (expected {order} times)", topic=topic,
                       time_ns=int(stamps[bad[0] + 1]))


def _topic(path: Path, scan, topic: str, schema: str):
    """The topic's messages, or a LogError: the topic is absent, or of another type."""
    if topic not in scan.topics:
        raise LogError(path, f"no {topic} topic ({schema}) in the log; topics present: "
                       f"{sorted(scan.all_topics)}")
    td = scan.topics[topic]
    if td.schema != schema:
        raise LogError(path, f"expected {schema}, found {td.schema}", topic=topic)
    return td


def read_run(path: Path) -> dict:
    """One controller run: the TensionControl fields (t in s from the first message), the
    phase names and boundaries, and the run's metadata.

    Checked, each failure a :class:`LogError` naming the file, topic and time: the file is
    complete (a footer, no corrupt chunk), the control topic has its type and fixed layout,
    header stamps and log times strictly increase, every value is finite except where NaN means
    "does not apply" (ALWAYS_FINITE, ACTIVE_FINITE), the run metadata names the controller,
    and a run of several phases has /dlo/phase with a start and an end for each, in order, and
    control messages only of those phases."""
    path = Path(path)
    scan = scan_mcap(path, {CONTROL, PHASE, SHAPE})
    _whole(scan)
    td = _topic(path, scan, CONTROL, "mfm_msgs/msg/TensionControl")
    data = decode_tension_control(td.payloads)
    if data is None:
        raise LogError(path, "messages of unequal lengths or frame ids (expected the fixed "
                       "layout of mfm_msgs/msg/TensionControl with frame_id 'task')",
                       topic=CONTROL)
    if len(data["stamp"]) < 2:
        raise LogError(path, "fewer than two control steps", topic=CONTROL)
    _check_times(path, CONTROL, data["stamp"], "control steps (header stamps)")
    _check_times(path, CONTROL, td.log_time, "control steps (log times)")
    run = scan.metadata.get("run", {})
    rate = check_run_metadata(path, run, data["stamp"])
    _check_finite(path, data, run.get("controller"))
    if "controller" not in run:
        raise LogError(path, "no 'run' metadata record with the controller name")
    t0 = int(data["stamp"][0])

    def since_t0(msg) -> float:
        st = msg.header.stamp
        return (st.sec * 1_000_000_000 + st.nanosec - t0) / 1e9

    phases = json.loads(run.get("phases", '["run"]'))
    events = []
    if PHASE in scan.topics:
        p = scan.topics[PHASE]
        # one phase's end and the next one's start share an instant
        _check_times(path, PHASE, p.log_time, "phase markers (log times)", strict=False)
        events = [(since_t0(m), m.phase, m.event)
                  for m in decode_generic(p.schema, scan.schemas[p.schema], p.payloads)]
    if len(phases) > 1:
        _check_phases(path, phases, events, data)
    shapes = []
    if SHAPE in scan.topics:      # simulated runs only: the DLO's centreline (world frame)
        sh = scan.topics[SHAPE]
        shapes = [(since_t0(m), np.array([[q.position.x, q.position.y, q.position.z]
                                          for q in m.poses]))
                  for m in decode_generic(sh.schema, scan.schemas[sh.schema], sh.payloads)]
    data["shapes"] = shapes
    data["t"] = (data["stamp"] - t0) / 1e9
    data["phases"] = phases
    data["events"] = events
    data["meta"] = dict(run)
    data["rate_hz"] = rate
    data["path"] = str(path)
    return data


#: How far a run's stated control rate and duration may lie from its stamps (a real loop's
#: period jitters, its mean does not drift by a percent).
RATE_TOLERANCE = 0.01


def check_run_metadata(path: Path, run: dict, stamps: np.ndarray) -> float:
    """A run's metadata against its own data and its place (a raw log that lies about itself
    would change every figure derived from it): ``control_hz`` against the control steps'
    spacing, ``duration_s`` (post runs) against their span, ``task`` against the folder,
    ``controller`` and ``dlo`` against the file's name ``<controller>-<dlo>.mcap``. Returns the
    control rate (the stamps' when the metadata states none)."""
    dt = float(np.median(np.diff(stamps))) / 1e9
    measured = 1.0 / dt
    rate = measured
    if "control_hz" in run:
        try:
            rate = float(run["control_hz"])
        except ValueError:
            raise LogError(path, f"the run's metadata control_hz = {run['control_hz']!r} is not "
                                 f"a number", topic=CONTROL) from None
        if not abs(measured - rate) <= RATE_TOLERANCE * rate:
            raise LogError(path, f"the control steps are {dt * 1e3:.3f} ms apart "
                                 f"({measured:.1f} Hz), but the run's metadata says control_hz "
                                 f"= {run['control_hz']} (expected within "
                                 f"{RATE_TOLERANCE:.0%}): the log's stamps or its metadata are "
                                 f"wrong, and every duration and rise time would be off by "
                                 f"their ratio", topic=CONTROL)
    span = (int(stamps[-1]) - int(stamps[0])) / 1e9 + 1.0 / rate
    if "duration_s" in run and len(json.loads(run.get("phases", '["run"]'))) == 1:
        stated = float(run["duration_s"])
        if not abs(span - stated) <= max(RATE_TOLERANCE * stated, 2.0 / rate):
            raise LogError(path, f"the control steps span {span:.3f} s, but the run's metadata "
                                 f"says duration_s = {run['duration_s']} (expected within "
                                 f"{RATE_TOLERANCE:.0%})", topic=CONTROL)
    folder = path.parent.name
    if folder in ("post", "cleat") and run.get("task", folder) != folder:
        raise LogError(path, f"the run's metadata says task = {run['task']!r}, but it lies in "
                             f"data_raw/dlo/{folder}/ (a run copied into the other task's "
                             f"folder?)")
    ctl, sep, dlo = path.stem.partition("-")
    if sep and folder == "post":
        for key, named in (("controller", ctl), ("dlo", dlo)):
            if key in run and str(run[key]).lower() != named.lower():
                raise LogError(path, f"the run's metadata says {key} = {run[key]!r}, but the "
                                     f"file is named for {named!r} (<controller>-<dlo>.mcap)")
    return rate


#: Fields that are NaN by design where they do not apply (docs/raw-logs.md): the FT reference
#: of an FVT step, u_f of an FT step or of an inactive one, the condition number of the first
#: step (no Jacobian yet). Everything else must be finite in every step.
ALWAYS_FINITE = ("force", "force_magnitude_reference", "velocity_reference", "u",
                 "command_velocity", "grasp_position")
ACTIVE_FINITE = {"FT": ("force_reference",), "FVT": ("u_f",)}


def _check_finite(path: Path, data: dict, controller: str | None) -> None:
    n = len(data["stamp"])
    rules = [(name, np.ones(n, bool)) for name in ALWAYS_FINITE]
    rules.append(("inverse_condition_number", np.arange(n) > 0))
    rules += [(name, data["active"]) for name in ACTIVE_FINITE.get(controller or "", ())]
    for name, where in rules:
        v = data[name].reshape(n, -1)
        bad = where & ~np.isfinite(v).all(axis=1)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise LogError(path, f"non-finite {name} in {int(bad.sum())} control step(s) "
                                 f"(expected finite values there)", topic=CONTROL,
                           time_ns=int(data["stamp"][i]))


def _check_phases(path: Path, phases: list[str], events: list, data: dict) -> None:
    """A multi-phase run (the cleat): every phase starts and ends once, in order."""
    if not events:
        raise LogError(path, f"no {PHASE} markers (mfm_msgs/msg/PhaseEvent), but the run's "
                             f"metadata declares the phases {', '.join(phases)}: expected a "
                             f"start and an end for each", topic=PHASE)
    # the declared phases' start and end markers (other markers, such as the FVT stage
    # switch inside phase 1, may come between them)
    marks = [(t, ph, ev) for t, ph, ev in events if ph in phases and ev in ("start", "end")]
    want = [(ph, ev) for ph in phases for ev in ("start", "end")]
    seen = [(ph, ev) for _t, ph, ev in marks]
    if seen != want:
        missing = [f"{ph} {ev}" for ph, ev in want if (ph, ev) not in seen]
        twice = sorted({f"{ph} {ev}" for ph, ev in seen if seen.count((ph, ev)) > 1})
        detail = (f"missing {', '.join(missing)}" if missing else
                  f"repeated {', '.join(twice)}" if twice else "out of order")
        raise LogError(path, f"phase markers {detail} (expected a start and an end of each of "
                             f"{', '.join(phases)}, in that order)", topic=PHASE)
    times = [t for t, _ph, _ev in marks]
    if any(b < a for a, b in zip(times, times[1:], strict=False)):
        raise LogError(path, "phase markers out of time order", topic=PHASE)
    bad = np.flatnonzero(data["phase"] >= len(phases))
    if len(bad):
        raise LogError(path, f"control step of phase index {int(data['phase'][bad[0]])}, but "
                             f"the run has {len(phases)} phases", topic=CONTROL,
                       time_ns=int(data["stamp"][bad[0]]))


def read_demo(path: Path) -> dict:
    path = Path(path)
    scan = scan_mcap(path, {DEMO, PHASE})
    _whole(scan)
    if DEMO not in scan.topics:
        raise LogError(path, f"no {DEMO} topic (geometry_msgs/msg/PoseStamped) in the log")
    d = decode_pose(scan.topics[DEMO].payloads)
    if d is None:
        raise LogError(path, "pose messages of unequal lengths or frame ids (expected the "
                       "fixed layout of geometry_msgs/msg/PoseStamped)", topic=DEMO)
    if len(d["stamp"]) < 2:
        raise LogError(path, "fewer than two demonstration poses", topic=DEMO)
    _check_times(path, DEMO, d["stamp"], "demonstration poses")
    for name in ("position", "orientation"):
        if not np.isfinite(d[name]).all():
            raise LogError(path, f"non-finite {name} in the demonstration", topic=DEMO)
    d["t"] = (d["stamp"] - d["stamp"][0]) / 1e9
    d["meta"] = dict(scan.metadata.get("demonstration", {}))
    return d


def read_joint_states(path: Path, names: tuple[str, ...] = ARM_JOINTS) -> dict:
    """The arm's joint positions from /wam/joint_states: ``stamp`` (n,) ns and ``position``
    (n, len(names)) rad, columns in the order of ``names`` whatever order the messages use.
    A missing topic, a message without one of the joints, unequal lengths or a non-finite
    position is a LogError naming the file, the topic and the message's time."""
    path = Path(path)
    scan = scan_mcap(path, {JOINTS})
    _whole(scan)
    td = _topic(path, scan, JOINTS, "sensor_msgs/msg/JointState")
    msgs = decode_generic(td.schema, scan.schemas[td.schema], td.payloads)
    stamp = np.empty(len(msgs), np.int64)
    pos = np.empty((len(msgs), len(names)))
    order, order_for = None, None
    for k, m in enumerate(msgs):
        stamp[k] = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
        if list(m.name) != order_for:
            missing = [n for n in names if n not in m.name]
            if missing:
                raise LogError(path, f"joint state without {', '.join(missing)}",
                               topic=JOINTS, time_ns=int(stamp[k]))
            order_for = list(m.name)
            order = [order_for.index(n) for n in names]
        if len(m.position) != len(m.name):
            raise LogError(path, f"{len(m.name)} joint names but {len(m.position)} positions",
                           topic=JOINTS, time_ns=int(stamp[k]))
        pos[k] = np.asarray(m.position, float)[order]
    if len(stamp) < 2:
        raise LogError(path, "fewer than two joint states", topic=JOINTS)
    _check_times(path, JOINTS, stamp, "joint states (header stamps)")
    bad = np.flatnonzero(~np.isfinite(pos).all(axis=1))
    if len(bad):
        raise LogError(path, "non-finite joint position (expected finite angles)", topic=JOINTS,
                       time_ns=int(stamp[bad[0]]))
    return {"stamp": stamp, "position": pos, "names": names}
