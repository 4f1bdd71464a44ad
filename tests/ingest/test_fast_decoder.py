"""The table-driven fast decoder (stages/logs/reader.py, ``LAYOUTS``) against mcap-ros2-support's
generic decoder, on random messages of every layout, and on none."""

import random

import numpy as np
import pytest
from conftest import require

from stages.logs import cdr
from stages.logs.reader import FAST, LAYOUTS, decode_fixed, decode_generic
from stages.logs.schemas import SCHEMAS

require("mcap_ros2")


def _message(schema: str, rnd: random.Random, frame: str) -> tuple[bytes, dict]:
    """One random message of ``schema``: its CDR bytes and the values it holds, by field."""
    stamp = rnd.randrange(10**18)
    if schema == "mfm_msgs/msg/BioTac":
        v = {"pdc": rnd.randrange(-2**15, 2**15), "tdc": rnd.randrange(4096),
             "tac": rnd.randrange(4096), "pac": [rnd.randrange(4096) for _ in range(22)],
             "electrodes": [rnd.randrange(4096) for _ in range(19)]}
        data = cdr.biotac(stamp, frame, v["pdc"], v["tdc"], v["tac"], v["pac"], v["electrodes"])
    elif schema == "geometry_msgs/msg/WrenchStamped":
        v = {"wrench": [rnd.uniform(-50, 50) for _ in range(6)]}
        data = cdr.wrench_stamped(stamp, frame, v["wrench"])
    elif schema == "mfm_msgs/msg/TensionControl":
        vals = [rnd.uniform(-20, 20) for _ in range(21)]
        v = {"phase": rnd.randrange(4), "active": rnd.random() < 0.5}
        i = 0
        for name, _, count in LAYOUTS[schema][2:]:
            v[name] = vals[i] if count == 1 else vals[i:i + count]
            i += count
        data = cdr.tension_control(stamp, frame, v["phase"], v["active"], vals)
    elif schema == "geometry_msgs/msg/PoseStamped":
        v = {"position": [rnd.uniform(-1, 1) for _ in range(3)],
             "orientation": [rnd.uniform(-1, 1) for _ in range(4)]}
        data = cdr.pose_stamped(stamp, frame, v["position"], v["orientation"])
    else:
        raise AssertionError(f"no random messages for {schema}")
    return data, {"stamp": stamp, **v}


def _generic_values(schema: str, m) -> dict:
    """The fields of a generically decoded message, named as LAYOUTS names them."""
    if schema == "geometry_msgs/msg/WrenchStamped":
        w = m.wrench
        return {"wrench": [w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z]}
    if schema == "geometry_msgs/msg/PoseStamped":
        p, o = m.pose.position, m.pose.orientation
        return {"position": [p.x, p.y, p.z], "orientation": [o.x, o.y, o.z, o.w]}
    return {name: getattr(m, name) for name, _, _ in LAYOUTS[schema]}


@pytest.mark.parametrize("frame", ["", "f", "ff", "fff", "ffff", "fffff"])  # every padding
@pytest.mark.parametrize("schema", sorted(LAYOUTS))
def test_every_layout_decodes_as_the_generic_decoder_does(schema, frame):
    rnd = random.Random(schema + frame)
    payloads, truth = [], []
    for _ in range(25):
        data, v = _message(schema, rnd, frame)
        payloads.append(data)
        truth.append(v)
    fast = FAST[schema](payloads)
    ref = decode_generic(schema, SCHEMAS[schema], payloads)
    assert set(fast) == {"stamp", *(name for name, _, _ in LAYOUTS[schema])}
    np.testing.assert_array_equal(
        fast["stamp"], [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in ref])
    np.testing.assert_array_equal(fast["stamp"], [t["stamp"] for t in truth])
    for name, _, count in LAYOUTS[schema]:
        want = [_generic_values(schema, m)[name] for m in ref]
        np.testing.assert_array_equal(fast[name], want, err_msg=f"{schema} {name}")
        np.testing.assert_array_equal(fast[name], [t[name] for t in truth])
        assert fast[name].shape == ((25, count) if count > 1 else (25,))


@pytest.mark.parametrize("schema", sorted(LAYOUTS))
def test_no_messages_give_empty_columns_of_the_right_shape(schema):
    out = decode_fixed(schema, [])
    assert out["stamp"].dtype == np.int64 and out["stamp"].shape == (0,)
    for name, dtype, count in LAYOUTS[schema]:
        assert out[name].shape == ((0, count) if count > 1 else (0,)), name
        assert out[name].dtype == (np.dtype(bool) if dtype == "bool" else np.dtype(dtype))


def test_payloads_of_different_lengths_are_not_a_fixed_layout():
    a = cdr.wrench_stamped(1, "a", [0.0] * 6)
    b = cdr.wrench_stamped(1, "abcdefgh", [0.0] * 6)
    assert len(a) != len(b)
    assert decode_fixed("geometry_msgs/msg/WrenchStamped", [a, b]) is None


def test_equal_lengths_with_different_frame_ids_fall_back_to_the_generic_decoder():
    """"ff" and "fffff" give TensionControl payloads of one length (the padding before the
    float64 fields absorbs the difference) whose fields lie at different offsets."""
    a = cdr.tension_control(1, "ff", 1, True, [1.0] * 21)
    b = cdr.tension_control(2, "fffff", 2, False, [2.0] * 21)
    assert len(a) == len(b)
    assert decode_fixed("mfm_msgs/msg/TensionControl", [a, b]) is None
