"""Recordings as labs have them, written by the tests themselves (rosbags and plain text).

- :func:`ros1_from_session`: one of our simulated sessions re-recorded as a lab's ROS 1 bag
  (``biotac_sensors/BioTacHand`` with both sensors in one message, a ``WrenchStamped`` in the
  sensor's own frame that reports the reaction, and the lab's own trial marker type with other
  field and event names), so that ingesting it must give back the same trials.
- :func:`presses`: synthetic presses whose reference force is the pretrained network's force
  on the same tared frames, seen through a known rotation and sign: the press stage must find
  the rotation, the sign, and a near-zero direction error.
- :func:`ros2_presses` and :func:`table_presses` write those presses as a ROS 2 bag (custom
  fingertip type, other topic names) and as a 3-finger text-table set (electrodes and force in
  separate files with the same rows, a no-contact baseline file, no time column).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

BIOTAC_HAND = """Header header
string hand_id
biotac_sensors/BioTacData[] bt_data
biotac_sensors/BioTacTime bt_time
"""
BIOTAC_DATA = """string bt_serial
uint16 bt_position
uint16 tdc_data
uint16 tac_data
uint16 pdc_data
uint16[22] pac_data
uint16[19] electrode_data
"""
BIOTAC_TIME = """time frame_start_time
time frame_end_time
uint32 tdc_ns_offset
uint32 tac_ns_offset
uint32 pdc_ns_offset
uint32[22] pac_ns_offset
uint32[19] electrode_ns_offset
"""
MARKER = """Header header
string phase
uint32 trial
uint16 rep
float64 angle_deg
float64 speed_mps
float64 length_m
string grip
float64 grip_n
"""
BIOTAC_ALL = """Header header
sr_robot_msgs/Biotac[5] tactiles
"""
SR_BIOTAC = """int16 pac0
int16 pac1
int16 pdc
int16 tac
int16 tdc
int16[] electrodes
"""
FINGERTIP = """std_msgs/Header header
int32[] electrode_values
int32 pressure
"""
#: the lab's names for our six trial events
LAB_EVENTS = {"grasp": "CLOSE", "baseline_start": "HOLD", "baseline_end": "HOLD_END",
              "perturbation_start": "PUSH", "perturbation_end": "PUSH_END", "release": "OPEN"}
#: the lab sensor's axes in ours: x_lab = y_ft, y_lab = -x_ft, z_lab = z_ft
LAB_ROTATION = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def ros1_typestore():
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    typs = {}
    for text, name in ((BIOTAC_HAND, "biotac_sensors/msg/BioTacHand"),
                       (BIOTAC_DATA, "biotac_sensors/msg/BioTacData"),
                       (BIOTAC_TIME, "biotac_sensors/msg/BioTacTime"),
                       (MARKER, "lab_msgs/msg/TrialMarker")):
        typs.update(get_types_from_msg(text, name))
    ts.register(typs)
    return ts


def _time(ts, t_ns: int):
    return ts.types["builtin_interfaces/msg/Time"](sec=t_ns // 1_000_000_000,
                                                    nanosec=t_ns % 1_000_000_000)


def ros1_from_session(session: Path, bag: Path) -> None:
    """Our session MCAP as a lab's ROS 1 bag (see the module docstring)."""
    from rosbags.rosbag1 import Writer

    from stages.logs.reader import decode_biotac, decode_generic, decode_wrench, scan_mcap

    scan = scan_mcap(session)
    ts = ros1_typestore()
    T = ts.types
    left, right = (decode_biotac(scan.topics[t].payloads) for t in ("/biotac/left",
                                                                     "/biotac/right"))
    wr = decode_wrench(scan.topics["/object/wrench"].payloads)["wrench"]
    ev_td = scan.topics["/trial/events"]
    events = decode_generic(ev_td.schema, scan.schemas[ev_td.schema], ev_td.payloads)
    msgs = []
    zeros22, zeros19 = np.zeros(22, np.uint32), np.zeros(19, np.uint32)
    for i, t in enumerate(scan.topics["/biotac/left"].log_time.tolist()):
        j = int(np.argmin(np.abs(scan.topics["/biotac/right"].log_time - t)))
        data = [T["biotac_sensors/msg/BioTacData"](
            bt_serial=f"BT{k}", bt_position=k, tdc_data=int(s["tdc"][ii]),
            tac_data=int(s["tac"][ii]), pdc_data=int(s["pdc"][ii]),
            pac_data=np.clip(s["pac"][ii], 0, 65535).astype(np.uint16),
            electrode_data=s["electrodes"][ii].astype(np.uint16))
            for k, (s, ii) in enumerate(((left, i), (right, j)))]
        msg = T["biotac_sensors/msg/BioTacHand"](
            header=T["std_msgs/msg/Header"](seq=i, stamp=_time(ts, t), frame_id="hand"),
            hand_id="lab_hand", bt_data=data, bt_time=T["biotac_sensors/msg/BioTacTime"](
                frame_start_time=_time(ts, t - 10_000_000), frame_end_time=_time(ts, t),
                tdc_ns_offset=0, tac_ns_offset=0, pdc_ns_offset=0, pac_ns_offset=zeros22,
                electrode_ns_offset=zeros19))
        msgs.append((t, "/biotac_pub", msg, "biotac_sensors/msg/BioTacHand"))
    # the lab's sensor: its own axes (LAB_ROTATION), and it reports the reaction
    lab = -np.hstack([wr[:, :3] @ LAB_ROTATION, wr[:, 3:] @ LAB_ROTATION])
    V = T["geometry_msgs/msg/Vector3"]
    for i, t in enumerate(scan.topics["/object/wrench"].log_time.tolist()):
        f = lab[i]
        msgs.append((t, "/ft_sensor/netft_data", T["geometry_msgs/msg/WrenchStamped"](
            header=T["std_msgs/msg/Header"](seq=i, stamp=_time(ts, t), frame_id="nano17"),
            wrench=T["geometry_msgs/msg/Wrench"](force=V(x=f[0], y=f[1], z=f[2]),
                                                 torque=V(x=f[3], y=f[4], z=f[5]))),
            "geometry_msgs/msg/WrenchStamped"))
    for i, ev in enumerate(events):
        t = ev.header.stamp.sec * 1_000_000_000 + ev.header.stamp.nanosec
        msgs.append((t, "/experiment/markers", T["lab_msgs/msg/TrialMarker"](
            header=T["std_msgs/msg/Header"](seq=i, stamp=_time(ts, t), frame_id=""),
            phase=LAB_EVENTS[ev.event], trial=ev.trial_id, rep=ev.replicate,
            angle_deg=float(np.degrees(ev.commanded_angle)), speed_mps=ev.speed,
            length_m=ev.distance, grip=ev.grip_level, grip_n=ev.grip_force),
            "lab_msgs/msg/TrialMarker"))
    js_td = scan.topics["/wam/joint_states"]
    for i, (t, js) in enumerate(zip(js_td.log_time.tolist(), decode_generic(
            js_td.schema, scan.schemas[js_td.schema], js_td.payloads), strict=True)):
        msgs.append((t, "/wam/joint_states", T["sensor_msgs/msg/JointState"](
            header=T["std_msgs/msg/Header"](seq=i, stamp=_time(ts, t), frame_id="wam"),
            name=list(js.name), position=np.asarray(js.position), velocity=np.asarray(
                js.velocity), effort=np.asarray(js.effort)), "sensor_msgs/msg/JointState"))
    msgs.sort(key=lambda x: x[0])
    with Writer(bag) as w:
        conns = {}
        for topic, typ in (("/biotac_pub", "biotac_sensors/msg/BioTacHand"),
                           ("/ft_sensor/netft_data", "geometry_msgs/msg/WrenchStamped"),
                           ("/experiment/markers", "lab_msgs/msg/TrialMarker"),
                           ("/wam/joint_states", "sensor_msgs/msg/JointState")):
            conns[topic] = w.add_connection(topic, typ, typestore=ts)
        for t, topic, msg, typ in msgs:
            w.write(conns[topic], t, ts.serialize_ros1(msg, typ))


ROS1_MAPPING = """
kind = "bag"
experiment = "perturbation"
protocol = "ch3"
source = "test lab (ROS 1 re-recording of a simulated session)"
contact_angle_deg = 30.0
joint_topic = "/wam/joint_states"

[time]
stamp = "header"

[[biotac]]
name = "left"
topic = "/biotac_pub"
electrodes = "bt_data.0.electrode_data"
pdc = "bt_data.0.pdc_data"
tdc = "bt_data.0.tdc_data"
tac = "bt_data.0.tac_data"
pac = "bt_data.0.pac_data"

[[biotac]]
name = "right"
topic = "/biotac_pub"
electrodes = "bt_data.1.electrode_data"
pdc = "bt_data.1.pdc_data"
tdc = "bt_data.1.tdc_data"
tac = "bt_data.1.tac_data"
pac = "bt_data.1.pac_data"

[wrench]
topic = "/ft_sensor/netft_data"
force = "wrench.force"
torque = "wrench.torque"
frame = "nano17"
sign = "reaction"
rotation = [[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]

[trials]
from = "events"
topic = "/experiment/markers"
angle_unit = "deg"
[trials.fields]
event = "phase"
trial_id = "trial"
replicate = "rep"
commanded_angle = "angle_deg"
speed = "speed_mps"
distance = "length_m"
grip_level = "grip"
grip_force = "grip_n"
[trials.names]
""" + "".join(f'{k} = "{v}"\n' for k, v in LAB_EVENTS.items())


def ros2_from_session(session: Path, bag: Path) -> None:
    """Our session MCAP as a lab's ROS 2 bag (sqlite3 storage): our message types under the
    lab's topic names."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from stages.logs import schemas
    from stages.logs.reader import scan_mcap

    ts = get_typestore(Stores.ROS2_HUMBLE)
    for text, name in ((schemas.BIOTAC, "mfm_msgs/msg/BioTac"),
                       (schemas.TRIAL_EVENT, "mfm_msgs/msg/TrialEvent")):
        ts.register(get_types_from_msg(text, name))
    scan = scan_mcap(session)
    topics = {"/biotac/left": "/lab/finger1/biotac", "/biotac/right": "/lab/finger2/biotac",
              "/object/wrench": "/lab/nano17", "/trial/events": "/lab/trials"}
    with Writer(bag, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        conns = {t: w.add_connection(new, scan.topics[t].schema, typestore=ts)
                 for t, new in topics.items()}
        msgs = sorted((int(t), k, topic, p) for k, (topic, td) in enumerate(
            (t, scan.topics[t]) for t in topics)
            for t, p in zip(td.log_time.tolist(), td.payloads, strict=True))
        for t, _k, topic, p in msgs:
            w.write(conns[topic], t, p)     # our payloads are CDR already


ROS2_SESSION_MAPPING = """
kind = "bag"
experiment = "perturbation"
protocol = "ch3"
source = "test lab (ROS 2 re-recording of a simulated session)"
contact_angle_deg = 30.0

[[biotac]]
name = "left"
topic = "/lab/finger1/biotac"
electrodes = "electrodes"
pdc = "pdc"

[[biotac]]
name = "right"
topic = "/lab/finger2/biotac"
electrodes = "electrodes"
pdc = "pdc"

[wrench]
topic = "/lab/nano17"
force = "wrench.force"
torque = "wrench.torque"
sign = "applied"

[trials]
from = "events"
topic = "/lab/trials"
"""


def tables_from_session(session: Path, folder: Path) -> None:
    """Our session MCAP as a lab's table export: both BioTacs in one CSV on the left sensor's
    clock, the wrench (its own 500 Hz clock) and the events in their own files, integer
    nanosecond times."""
    from stages.logs.reader import decode_biotac, decode_generic, decode_wrench, scan_mcap

    scan = scan_mcap(session)
    folder.mkdir(parents=True, exist_ok=True)
    t = scan.topics["/biotac/left"].log_time
    left = decode_biotac(scan.topics["/biotac/left"].payloads)
    rt = scan.topics["/biotac/right"].log_time
    right = decode_biotac(scan.topics["/biotac/right"].payloads)
    j = np.array([int(np.argmin(np.abs(rt - x))) for x in t])
    cols = ["t_ns", *(f"{s}_e{k}" for s in ("L", "R") for k in range(1, 20)), "L_pdc", "R_pdc"]
    with open(folder / "biotac.csv", "w") as fh:
        fh.write(",".join(cols) + "\n")
        for i in range(len(t)):
            row = [int(t[i]), *left["electrodes"][i], *right["electrodes"][j[i]],
                   left["pdc"][i], right["pdc"][j[i]]]
            fh.write(",".join(str(int(v)) for v in row) + "\n")
    wt = scan.topics["/object/wrench"].log_time
    w = decode_wrench(scan.topics["/object/wrench"].payloads)["wrench"]
    with open(folder / "wrench.tsv", "w") as fh:
        fh.write("t_ns\tfx\tfy\tfz\ttx\tty\ttz\n")
        for i in range(len(wt)):
            fh.write("\t".join([str(int(wt[i])), *(repr(float(v)) for v in w[i])]) + "\n")
    td = scan.topics["/trial/events"]
    with open(folder / "events.csv", "w") as fh:
        fh.write("t_ns,trial_id,event,replicate,commanded_angle,speed,distance,grip_level,"
                 "grip_force\n")
        for ev in decode_generic(td.schema, scan.schemas[td.schema], td.payloads):
            te = ev.header.stamp.sec * 1_000_000_000 + ev.header.stamp.nanosec
            fh.write(f"{te},{ev.trial_id},{ev.event},{ev.replicate},{ev.commanded_angle!r},"
                     f"{ev.speed!r},{ev.distance!r},{ev.grip_level},{ev.grip_force!r}\n")


TABLE_SESSION_MAPPING = """
kind = "table"
experiment = "perturbation"
protocol = "ch3"
source = "test lab (a table export of a simulated session)"
contact_angle_deg = 30.0

[time]
column = "t_ns"
unit = "ns"

[[biotac]]
name = "left"
file = "biotac.csv"
electrodes = "L_e{k}"
pdc = "L_pdc"

[[biotac]]
name = "right"
file = "biotac.csv"
electrodes = "R_e{k}"
pdc = "R_pdc"

[wrench]
file = "wrench.tsv"
force = ["fx", "fy", "fz"]
torque = ["tx", "ty", "tz"]
frame = "ft_sensor"
sign = "applied"

[trials]
from = "events"
file = "events.csv"
[trials.fields]
time = "t_ns"
"""


# --- presses ----------------------------------------------------------------------------------


@dataclass
class Presses:
    """Synthetic presses (times in ns on a 100 Hz BioTac clock)."""

    fingers: list[str]
    t_ns: np.ndarray                    # (n,)
    electrodes: dict[str, np.ndarray]   # finger -> (n, 19) raw counts
    pdc: dict[str, np.ndarray]          # finger -> (n,)
    force: np.ndarray                   # (n, 3) the reference as the sensor reports it
    rest: dict[str, np.ndarray]         # finger -> (19,)
    rotation: np.ndarray                # the sensor frame -> the BioTac frame
    sign: float                         # +1: reports the force on the fingertip, -1: reaction
    contacts: list[tuple[int, int, str]]  # (first frame, last frame, finger)


def presses(fingers: list[str], n_contacts: int, seed: int, checkpoint: Path | None,
            sign: float = -1.0, estimate=None) -> Presses:
    """``estimate(tared, tared_pdc)``: the network (default: the checkpoint's)."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    if estimate is None:
        from stages.tactile.force_net import build_model, estimate_forces, read_checkpoint

        model = build_model(read_checkpoint(checkpoint))

        def estimate(tared, pdc):
            return estimate_forces(model, tared.astype(np.float32), pdc)
    rot = Rotation.from_euler("zyx", [35.0, -20.0, 50.0], degrees=True).as_matrix()
    rest = {f: rng.uniform(2200, 3200, 19).round() for f in fingers}
    pdc0 = {f: float(rng.uniform(1800, 2200)) for f in fingers}
    gap, press = 60, 70                 # frames: 0.6 s apart, 0.7 s pressed
    n = gap + n_contacts * (press + gap)
    el = {f: np.tile(rest[f], (n, 1)) for f in fingers}
    pdc = {f: np.full(n, pdc0[f]) for f in fingers}
    force_bt = np.zeros((n, 3))
    contacts = []
    for k in range(n_contacts):
        f = fingers[k % len(fingers)]
        a = gap + k * (press + gap)
        shape = np.sin(np.linspace(0, np.pi, press))           # press and release
        # the press rolls from one pattern to another: its direction changes as a hand's does
        pa, pb = rng.uniform(0.2, 1.0, (2, 19)) * (rng.uniform(0, 1, (2, 19)) < 0.6)
        w = np.linspace(0.0, 1.0, press)[:, None]
        delta = -shape[:, None] * ((1 - w) * pa + w * pb) * rng.uniform(500, 900)
        el[f][a:a + press] = (rest[f] + delta).round()
        pdc[f][a:a + press] = pdc0[f] + (shape * rng.uniform(150, 300)).round()
        tared = el[f][a:a + press] - rest[f]
        force_bt[a:a + press] = estimate(tared, pdc[f][a:a + press] - pdc0[f])
        contacts.append((a, a + press - 1, f))
    bias = np.array([0.4, -0.3, 1.1])
    force = sign * force_bt @ rot + bias      # rot.T @ f per row, then the sensor's bias
    t = (2_000_000_000 + np.arange(n) * 10_000_000).astype(np.int64)
    return Presses(fingers, t, el, pdc, force, rest, rot, sign, contacts)


def ros2_presses(p: Presses, bag: Path, storage: str = "mcap", version: int = 9) -> None:
    """The presses as a ROS 2 bag: one custom fingertip topic per finger, the F/T at 500 Hz."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    ts.register(get_types_from_msg(FINGERTIP, "lab_msgs/msg/Fingertip"))
    T = ts.types
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    msgs = []
    for f in p.fingers:
        for i, t in enumerate(p.t_ns.tolist()):
            msgs.append((t, f"/hand/{f}/tactile", T["lab_msgs/msg/Fingertip"](
                header=T["std_msgs/msg/Header"](stamp=_time(ts, t), frame_id=f),
                electrode_values=p.electrodes[f][i].astype(np.int32),
                pressure=int(p.pdc[f][i])), "lab_msgs/msg/Fingertip"))
    V = T["geometry_msgs/msg/Vector3"]
    for i, t in enumerate(p.t_ns.tolist()):
        for k in range(5):      # 500 Hz, the frame's value through its 10 ms
            ft = t - 8_000_000 + 2_000_000 * k
            fx, fy, fz = p.force[i]
            msgs.append((ft, "/nano17/wrench", T["geometry_msgs/msg/WrenchStamped"](
                header=T["std_msgs/msg/Header"](stamp=_time(ts, ft), frame_id="nano17"),
                wrench=T["geometry_msgs/msg/Wrench"](force=V(x=fx, y=fy, z=fz),
                                                     torque=V(x=0.0, y=0.0, z=0.0))),
                "geometry_msgs/msg/WrenchStamped"))
    msgs.sort(key=lambda x: x[0])
    with Writer(bag, version=version, storage_plugin=plugin) as w:
        conns = {}
        for topic, typ in sorted({(m[1], m[3]) for m in msgs}):
            conns[topic] = w.add_connection(topic, typ, typestore=ts)
        for t, topic, msg, typ in msgs:
            w.write(conns[topic], t, ts.serialize_cdr(msg, typ))


def ros1_shadow_presses(p: Presses, bag: Path) -> None:
    """The presses as a Shadow hand's ROS 1 bag: sr_robot_msgs/BiotacAll (five fingertips per
    message, ours in slots 0 and 3) and a WrenchStamped at the BioTac's rate."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    typs = get_types_from_msg(BIOTAC_ALL, "sr_robot_msgs/msg/BiotacAll")
    typs.update(get_types_from_msg(SR_BIOTAC, "sr_robot_msgs/msg/Biotac"))
    ts.register(typs)
    T = ts.types
    slots = {f: (0, 3)[k] for k, f in enumerate(p.fingers)}
    V = T["geometry_msgs/msg/Vector3"]
    with Writer(bag) as w:
        ca = w.add_connection("/rh/tactile", "sr_robot_msgs/msg/BiotacAll", typestore=ts)
        cw = w.add_connection("/ft/netft", "geometry_msgs/msg/WrenchStamped", typestore=ts)
        for i, t in enumerate(p.t_ns.tolist()):
            tips = []
            for k in range(5):
                f = next((f for f, s in slots.items() if s == k), None)
                el = (p.electrodes[f][i] if f else np.zeros(19)).astype(np.int16)
                tips.append(T["sr_robot_msgs/msg/Biotac"](
                    pac0=0, pac1=0, pdc=int(p.pdc[f][i]) if f else 0, tac=0, tdc=0,
                    electrodes=el))
            hdr = T["std_msgs/msg/Header"](seq=i, stamp=_time(ts, t), frame_id="rh")
            w.write(ca, t, ts.serialize_ros1(T["sr_robot_msgs/msg/BiotacAll"](
                header=hdr, tactiles=tips), "sr_robot_msgs/msg/BiotacAll"))
            fx, fy, fz = p.force[i]
            w.write(cw, t, ts.serialize_ros1(T["geometry_msgs/msg/WrenchStamped"](
                header=hdr, wrench=T["geometry_msgs/msg/Wrench"](
                    force=V(x=fx, y=fy, z=fz), torque=V(x=0.0, y=0.0, z=0.0))),
                "geometry_msgs/msg/WrenchStamped"))


def shadow_mapping(fingers: list[str]) -> str:
    out = ['kind = "bag"', 'experiment = "presses"', 'source = "test lab (Shadow hand)"', ""]
    for k, f in enumerate(fingers):
        slot = (0, 3)[k]
        out += ["[[biotac]]", f'name = "{f}"', 'topic = "/rh/tactile"',
                f'electrodes = "tactiles.{slot}.electrodes"', f'pdc = "tactiles.{slot}.pdc"',
                ""]
    out += ["[wrench]", 'topic = "/ft/netft"', 'force = "wrench.force"', 'frame = "ati"',
            'sign = "applied"', "", "[trials]", 'from = "force"', "threshold = 0.3",
            "rest_s = 0.3", ""]
    return "\n".join(out)


def ros2_mapping(fingers: list[str], types: str = "") -> str:
    out = ['kind = "bag"', 'experiment = "presses"', 'source = "test lab (ROS 2 presses)"', "",
           "[time]", 'stamp = "header"', ""]
    for f in fingers:
        out += ["[[biotac]]", f'name = "{f}"', f'topic = "/hand/{f}/tactile"',
                'electrodes = "electrode_values"', 'pdc = "pressure"', ""]
    out += ["[wrench]", 'topic = "/nano17/wrench"', 'force = "wrench.force"',
            'torque = "wrench.torque"', 'frame = "nano17"', 'sign = "applied"', "",
            "[trials]", 'from = "force"', "threshold = 0.3", "min_contact_s = 0.2",
            "tare_s = 0.2", "rest_s = 0.3", ""]
    return "\n".join(out) + types


def table_presses(p: Presses, folder: Path, baseline_rows: int = 50) -> None:
    """The presses as a 3-finger text-table set (see the module docstring)."""
    folder.mkdir(parents=True, exist_ok=True)
    cols = [f"{f}_e{k}" for f in p.fingers for k in range(1, 20)] + [f"{f}_pdc"
                                                                      for f in p.fingers]
    rows = np.hstack([p.electrodes[f] for f in p.fingers] + [p.pdc[f][:, None]
                                                             for f in p.fingers])
    with open(folder / "biotac.csv", "w") as fh:
        fh.write(",".join(cols) + "\n")
        for r in rows:
            fh.write(",".join(str(int(v)) for v in r) + "\n")
    with open(folder / "force.txt", "w") as fh:
        fh.write("Fx Fy Fz\n")
        for r in p.force:
            fh.write(" ".join(f"{v:.9f}" for v in r) + "\n")
    base = np.hstack([np.tile(p.rest[f], (baseline_rows, 1)) for f in p.fingers]
                     + [np.full((baseline_rows, 1), p.pdc[f][0]) for f in p.fingers])
    with open(folder / "baseline.csv", "w") as fh:
        fh.write(",".join(cols) + "\n")
        for r in base:
            fh.write(",".join(str(int(v)) for v in r) + "\n")


def table_mapping(fingers: list[str]) -> str:
    out = ['kind = "table"', 'experiment = "presses"', 'source = "test lab (3-finger tables)"',
           'name = "three_fingers"', "", "[time]", "rate_hz = 100.0", "start_s = 2.0", ""]
    for f in fingers:
        out += ["[[biotac]]", f'name = "{f}"', 'file = "biotac.csv"',
                f'electrodes = "{f}_e{{k}}"', f'pdc = "{f}_pdc"',
                'baseline_file = "baseline.csv"', ""]
    out += ["[wrench]", 'file = "force.txt"', 'force = ["Fx", "Fy", "Fz"]', 'frame = "ati"',
            'sign = "applied"', "", "[trials]", 'from = "pdc"', "threshold = 30.0",
            "min_contact_s = 0.2", "tare_s = 0.2", "rest_s = 0.3", ""]
    return "\n".join(out)


def drop_definition(bag: Path, msgtype: str) -> None:
    """Remove a type's definition from a sqlite3 ROS 2 bag, as older recorders never stored
    one (rosbag2 before Iron)."""
    import sqlite3

    (db,) = bag.glob("*.db3")
    with sqlite3.connect(db) as c:
        c.execute("DELETE FROM message_definitions WHERE topic_type = ?", (msgtype,))
        c.execute("UPDATE topics SET type_description_hash = '' WHERE type = ?", (msgtype,))


# --- presses with the warts of real lab data ----------------------------------------------------


@dataclass
class WartyPresses:
    """One finger pressed by hand on a force sensor, as labs export it
    (tests/ingest/test_presses.py): text tables with no header, no time column (100 Hz stated)
    and no PDC, the force in its own file with the same rows, a separate no-contact recording;
    the fingertip never leaves the sensor (one long contact, no rest before it). The reference
    is the network's force on the truly tared frames, seen through ``rotation`` and ``sign``
    plus the sensor's noise."""

    electrodes: np.ndarray              # (n, 19) raw counts
    force: np.ndarray                   # (n, 3) as the sensor reports it
    no_contact: np.ndarray              # (m, 19) raw counts
    baseline: np.ndarray                # (19,) the true no-contact level
    net_force: np.ndarray               # (n, 3) the network's force on the true tare
    rotation: np.ndarray
    sign: float                         # -1: the sensor reports the reaction


def ar1_noise(rng, shape: tuple, std: float = 5.0, rho: float = 0.5) -> np.ndarray:
    """Rest noise as a real BioTac's (docs/sources.md, BioTac 3: about 5 counts, lag-1
    autocorrelation about 0.5)."""
    e = rng.normal(scale=std * np.sqrt(1 - rho ** 2), size=shape)
    out = np.empty(shape)
    out[0] = rng.normal(scale=std, size=shape[1:])
    for i in range(1, shape[0]):
        out[i] = rho * out[i - 1] + e[i]
    return out


def linear_net(seed: int = 11):
    """A stand-in for the force network where no checkpoint is at hand: a fixed linear map
    from tared electrodes to a force of a few newtons."""
    w = np.random.default_rng(seed).normal(size=(19, 3)) * 0.004

    def estimate(tared: np.ndarray, _pdc=None) -> np.ndarray:
        return np.asarray(tared, float) @ w

    return estimate


def checkpoint_net(checkpoint: Path):
    from stages.tactile.force_net import build_model, estimate_forces, read_checkpoint

    model = build_model(read_checkpoint(checkpoint))
    return lambda tared, _pdc=None: estimate_forces(model, np.asarray(tared, np.float32))


def warty_presses(estimate, seed: int = 5, presses: int = 12, press_frames: int = 150,
                  sign: float = -1.0, no_contact_rows: int = 400,
                  min_force_n: float = 0.6) -> WartyPresses:
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    rot = Rotation.from_euler("zyx", [-40.0, 25.0, 70.0], degrees=True).as_matrix()
    base = rng.uniform(2200, 3200, 19).round()
    n = presses * press_frames
    # electrode patterns the network reads as a press of a newton or more even when light
    cand = rng.uniform(0.2, 1.0, (40 * presses, 19)) * (rng.uniform(0, 1, (40 * presses, 19))
                                                        < 0.6)
    strong = np.linalg.norm(estimate(-250.0 * cand), axis=1) > 1.0
    pats = cand[strong][: presses + 1]
    assert len(pats) == presses + 1, "warty_presses: too few strong electrode patterns"
    peak = rng.uniform(500, 900, presses)
    i = np.arange(n)
    k, u = i // press_frames, (i % press_frames) / press_frames
    w = 0.5 - 0.5 * np.cos(np.pi * u)          # one press's pattern flows into the next
    pat = (1 - w)[:, None] * pats[k] + w[:, None] * pats[k + 1]
    noise = ar1_noise(rng, (n, 19))
    for floor in np.arange(250.0, 700.0, 25.0):  # never at rest: the force stays above min
        amp = floor + (peak[k] - floor) * np.sin(np.pi * u) ** 2
        raw = np.rint(base - pat * amp[:, None] + noise)
        f_bt = estimate(raw - base)
        if np.linalg.norm(f_bt, axis=1).min() > min_force_n:
            break
    else:
        raise AssertionError("warty_presses: no floor keeps the force above min_force_n")
    force = sign * f_bt @ rot + rng.normal(scale=0.02, size=(n, 3))
    nc = np.rint(base + ar1_noise(rng, (no_contact_rows, 19)))
    return WartyPresses(raw, force, nc, base, f_bt, rot, sign)


def write_warty(p: WartyPresses, folder: Path, *, dropout_rows: tuple[int, int] | None = (100,
                163), spike_row: int | None = 700, recording_dropout: tuple[int, int] | None =
                (400, 405), no_contact: np.ndarray | None = None,
                electrodes: np.ndarray | None = None, no_contact_spike: int | None = None
                ) -> Path:
    """The tables as a lab exports them: ``electrodes.txt`` (19 columns, no header),
    ``force.txt`` (Fx Fy Fz, no header, the same rows), ``no_contact.txt``; a serial dropout of
    zero rows with one 3,840-count spike among them in the no-contact file, another dropout and
    one isolated spike in the recording."""
    folder.mkdir(parents=True, exist_ok=True)
    el = (p.electrodes if electrodes is None else electrodes).copy()
    nc = (p.no_contact if no_contact is None else no_contact).copy()
    if dropout_rows:
        a, b = dropout_rows
        nc[a:b] = 0
        nc[(a + b) // 2, 4] = 3840
    if recording_dropout:
        a, b = recording_dropout
        el[a:b] = 0
    if spike_row is not None:
        el[spike_row, 6] = min(el[spike_row, 6] + 1500, 4094)
    if no_contact_spike is not None:
        nc[no_contact_spike, 11] = min(nc[no_contact_spike, 11] + 1200, 4094)

    def save(name: str, rows: np.ndarray, fmt: str) -> None:
        with open(folder / name, "w") as fh:
            for r in rows:
                fh.write(" ".join(fmt.format(v) for v in r) + "\n")

    save("electrodes.txt", el, "{:.0f}")
    save("force.txt", p.force, "{:.6f}")
    save("no_contact.txt", nc, "{:.0f}")
    return folder


WARTY_MAPPING = """kind = "table"
experiment = "presses"
source = "test lab: one finger pressed by hand on a force sensor"
name = "{name}"
header = false
dropouts = "drop"

[time]
rate_hz = 100.0

[[biotac]]
name = "{name}"
file = "electrodes.txt"
electrodes = "1:19"
baseline_file = "no_contact.txt"

[wrench]
file = "force.txt"
force = [1, 2, 3]
frame = "ft"
sign = "{sign}"

[trials]
from = "force"
"""
