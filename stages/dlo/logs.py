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


def read_run(path: Path) -> dict:
    """One controller run: the TensionControl fields (t in s from the first message), the
    phase names and boundaries, and the run's metadata."""
    scan = scan_mcap(path, {CONTROL, PHASE, SHAPE})
    if CONTROL not in scan.topics:
        raise LogError(path, f"no {CONTROL} topic (mfm_msgs/msg/TensionControl) in the log; "
                       f"topics present: {sorted(scan.topics)}")
    td = scan.topics[CONTROL]
    if td.schema != "mfm_msgs/msg/TensionControl":
        raise LogError(path, f"expected mfm_msgs/msg/TensionControl, found {td.schema}",
                       topic=CONTROL)
    data = decode_tension_control(td.payloads)
    if data is None:
        raise LogError(path, "messages of unequal length (expected the fixed layout of "
                       "mfm_msgs/msg/TensionControl with frame_id 'task')", topic=CONTROL)
    if len(data["stamp"]) < 2:
        raise LogError(path, "fewer than two control steps", topic=CONTROL)
    if np.any(np.diff(data["stamp"]) <= 0):
        i = int(np.flatnonzero(np.diff(data["stamp"]) <= 0)[0])
        raise LogError(path, "control steps out of order or duplicated", topic=CONTROL,
                       time_ns=int(data["stamp"][i + 1]))
    if not np.isfinite(data["force"]).all():
        i = int(np.flatnonzero(~np.isfinite(data["force"]).all(axis=1))[0])
        raise LogError(path, "non-finite measured force", topic=CONTROL,
                       time_ns=int(data["stamp"][i]))
    run = scan.metadata.get("run", {})
    if "controller" not in run:
        raise LogError(path, "no 'run' metadata record with the controller name")
    t0 = int(data["stamp"][0])

    def since_t0(msg) -> float:
        st = msg.header.stamp
        return (st.sec * 1_000_000_000 + st.nanosec - t0) / 1e9

    events = []
    if PHASE in scan.topics:
        p = scan.topics[PHASE]
        events = [(since_t0(m), m.phase, m.event)
                  for m in decode_generic(p.schema, scan.schemas[p.schema], p.payloads)]
    shapes = []
    if SHAPE in scan.topics:      # simulated runs only: the DLO's centreline (world frame)
        sh = scan.topics[SHAPE]
        shapes = [(since_t0(m), np.array([[q.position.x, q.position.y, q.position.z]
                                          for q in m.poses]))
                  for m in decode_generic(sh.schema, scan.schemas[sh.schema], sh.payloads)]
    data["shapes"] = shapes
    data["t"] = (data["stamp"] - t0) / 1e9
    data["phases"] = json.loads(run.get("phases", '["run"]'))
    data["events"] = events
    data["meta"] = dict(run)
    data["path"] = str(path)
    return data


def read_demo(path: Path) -> dict:
    scan = scan_mcap(path, {DEMO, PHASE})
    if DEMO not in scan.topics:
        raise LogError(path, f"no {DEMO} topic (geometry_msgs/msg/PoseStamped) in the log")
    d = decode_pose(scan.topics[DEMO].payloads)
    if d is None:
        raise LogError(path, "pose messages of unequal length", topic=DEMO)
    d["t"] = (d["stamp"] - d["stamp"][0]) / 1e9
    d["meta"] = dict(scan.metadata.get("demonstration", {}))
    return d
