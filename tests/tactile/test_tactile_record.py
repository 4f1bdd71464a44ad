"""The tactile raw logs: CDR encoders vs mcap-ros2-support, and a tiny recording end to end."""

import hashlib
import io
import math
import random

import pytest
from conftest import TINY_CH3, project_workspace, require

from stages.logs import cdr
from stages.logs.mcap_io import RawLogWriter
from stages.logs.schemas import SCHEMAS

mcap_ros2 = require("mcap_ros2")


def _reference_encoder(msgtype):
    from mcap_ros2._dynamic import serialize_dynamic

    return serialize_dynamic(msgtype, SCHEMAS[msgtype])[msgtype]


def test_cdr_encoders_match_mcap_ros2_byte_for_byte():
    rnd = random.Random(0)
    for _ in range(50):
        stamp = rnd.randrange(10**18)
        sec, nsec = divmod(stamp, 10**9)
        frame = rnd.choice(["left", "right", "ft_sensor", "", "wam_base_x"])
        header = {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": frame}
        pac = [rnd.randrange(4096) for _ in range(22)]
        el = [rnd.randrange(4096) for _ in range(19)]
        pdc, tdc, tac = (rnd.randrange(4096) for _ in range(3))
        ref = _reference_encoder("mfm_msgs/msg/BioTac")(
            {"header": header, "pdc": pdc, "tdc": tdc, "tac": tac, "pac": pac, "electrodes": el})
        assert cdr.biotac(stamp, frame, pdc, tdc, tac, pac, el) == ref
        w = [rnd.uniform(-20, 20) for _ in range(6)]
        ref = _reference_encoder("geometry_msgs/msg/WrenchStamped")({
            "header": header, "wrench": {"force": dict(zip("xyz", w[:3], strict=True)),
                                         "torque": dict(zip("xyz", w[3:], strict=True))}})
        assert cdr.wrench_stamped(stamp, frame, w) == ref
        names = [f"j{i}" * rnd.randrange(1, 4) for i in range(rnd.randrange(0, 9))]
        vals = [[rnd.uniform(-3, 3) for _ in names] for _ in range(3)]
        ref = _reference_encoder("sensor_msgs/msg/JointState")({
            "header": header, "name": names, "position": vals[0], "velocity": vals[1],
            "effort": vals[2]})
        assert cdr.joint_state(stamp, frame, names, *vals) == ref
        ev = {"header": header, "event": rnd.choice(["grasp", "perturbation_end"]),
              "trial_id": rnd.randrange(2**32), "session": rnd.randrange(2**16),
              "replicate": rnd.randrange(2**16), "commanded_angle": rnd.uniform(0, 6.3),
              "speed": rnd.uniform(0, 0.1), "distance": 0.02, "grip_level": "low",
              "grip_force": 4.0}
        ref = _reference_encoder("mfm_msgs/msg/TrialEvent")(ev)
        assert cdr.trial_event(stamp, frame, ev["event"], ev["trial_id"], ev["session"],
                               ev["replicate"], ev["commanded_angle"], ev["speed"],
                               ev["distance"], ev["grip_level"], ev["grip_force"]) == ref


@pytest.mark.parametrize("n", [0, 1, 7])
@pytest.mark.parametrize("frame", ["left", "right", "ft_sensor", "", "wam_base_x"])
def test_columnar_encoders_match_mcap_ros2_and_the_one_message_encoders(n, frame):
    """cdr.*_many lay out n messages at once: each must be what mcap-ros2-support encodes."""
    import numpy as np

    rng = np.random.default_rng(n + len(frame))
    stamps = rng.integers(0, 2**31 * 10**9, n)
    pdc, tdc, tac = (rng.integers(-2**15, 2**15, n, dtype=np.int16) for _ in range(3))
    pac, el = rng.integers(0, 4096, (n, 22)), rng.integers(0, 4096, (n, 19)).astype(np.int16)
    w = rng.normal(0.0, 10.0, (n, 6))
    names = [f"joint_{i}" * (i % 3 + 1) for i in range(9)]
    q, qd, tau = (rng.normal(0.0, 2.0, (n, 9)) for _ in range(3))
    bt = cdr.biotac_many(stamps, frame, pdc, tdc, tac, pac, el)
    ws = cdr.wrench_stamped_many(stamps, frame, w)
    js = cdr.joint_state_many(stamps, frame, names, q, qd, tau)
    empty = cdr.joint_state_many(stamps, frame, [], np.zeros((n, 0)), np.zeros((n, 0)),
                                 np.zeros((n, 0)))
    assert len(bt) == len(ws) == len(js) == len(empty) == n
    enc = {t: _reference_encoder(t) for t in ("mfm_msgs/msg/BioTac", "sensor_msgs/msg/JointState",
                                              "geometry_msgs/msg/WrenchStamped")}
    for k in range(n):
        sec, nsec = divmod(int(stamps[k]), 10**9)
        header = {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": frame}
        assert bt[k] == enc["mfm_msgs/msg/BioTac"]({
            "header": header, "pdc": int(pdc[k]), "tdc": int(tdc[k]), "tac": int(tac[k]),
            "pac": pac[k].tolist(), "electrodes": el[k].tolist()})
        assert bt[k] == cdr.biotac(int(stamps[k]), frame, int(pdc[k]), int(tdc[k]),
                                   int(tac[k]), pac[k].tolist(), el[k].tolist())
        assert ws[k] == enc["geometry_msgs/msg/WrenchStamped"]({
            "header": header, "wrench": {"force": dict(zip("xyz", w[k, :3], strict=True)),
                                         "torque": dict(zip("xyz", w[k, 3:], strict=True))}})
        assert js[k] == enc["sensor_msgs/msg/JointState"]({
            "header": header, "name": names, "position": q[k].tolist(),
            "velocity": qd[k].tolist(), "effort": tau[k].tolist()})
        assert empty[k] == cdr.joint_state(int(stamps[k]), frame, [], [], [], [])


def test_columnar_encoders_refuse_what_struct_would():
    """A value outside its CDR type, a float where an integer belongs, a short row: named."""
    import numpy as np

    ok = np.zeros((2, 22), np.int64), np.zeros((2, 19), np.int64)
    with pytest.raises(ValueError, match=r"pdc: values 0\.\.40000 outside int16"):
        cdr.biotac_many([0, 1], "left", [0, 40000], [0, 0], [0, 0], *ok)
    with pytest.raises(ValueError, match="tdc: float64 values, expected integers"):
        cdr.biotac_many([0, 1], "left", [0, 0], [0.5, 0.0], [0, 0], *ok)
    with pytest.raises(ValueError, match=r"electrodes: \(2, 18\) values, expected 2 x 19"):
        cdr.biotac_many([0, 1], "left", [0, 0], [0, 0], [0, 0], ok[0], np.zeros((2, 18), int))
    with pytest.raises(ValueError, match="header.stamp.sec: values .* outside int32"):
        cdr.wrench_stamped_many([2**31 * 10**9], "ft", np.zeros((1, 6)))


@pytest.mark.parametrize("chunk_size", [300, 4096, 1024 * 1024])
def test_write_many_gives_the_bytes_of_mcaps_add_message(chunk_size, monkeypatch):
    """RawLogWriter.write_many against mcap's own Writer.add_message (through ``write``), byte
    for byte: chunks that close inside a batch, a channel first seen mid-chunk, channels first
    seen out of their id order, batches of one, ``write`` between batches, out-of-order times,
    metadata before the messages."""
    import mcap.writer

    topics = {"/a": "geometry_msgs/msg/WrenchStamped", "/b": "mfm_msgs/msg/TrialEvent",
              "/c": "geometry_msgs/msg/WrenchStamped"}
    rnd = random.Random(chunk_size)
    batches = []
    for k in range(12):
        size = rnd.choice([1, 5, 40, 300])
        pool = ["/c", "/b"] if k < 2 else list(topics)    # first seen: not in id order
        batches.append([(rnd.choice(pool), rnd.randrange(10**9, 10**12),
                         bytes(rnd.randrange(256) for _ in range(rnd.randrange(0, 120))))
                        for _ in range(size)])
    batches[0][:2] = [("/c", 7, b"c"), ("/b", 8, b"b")]
    real = mcap.writer.Writer
    monkeypatch.setattr(mcap.writer, "Writer",
                        lambda *a, **kw: real(*a, chunk_size=chunk_size, **kw))

    def written(bulk: bool) -> bytes:
        buf = io.BytesIO()
        w = RawLogWriter(buf, topics)
        assert w._bulk                          # the installed mcap has the state it reads
        w.metadata("session", {"n": 1})
        for k, batch in enumerate(batches):
            if k % 4 == 3:
                w.write("/b", 5, b"between")
            if bulk:
                w.write_many(batch)
            else:
                for topic, stamp, data in batch:
                    w.write(topic, stamp, data)
        w.finish()
        return buf.getvalue()

    one, many = written(False), written(True)
    assert len(one) > 2000 and one == many


def test_writer_output_reads_back_with_crc_validation():
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    buf = io.BytesIO()
    w = RawLogWriter(buf, {"/w": "geometry_msgs/msg/WrenchStamped"})
    w.metadata("session", {"protocol": "x", "n": 3})
    for k in range(100):
        w.write("/w", k * 1000, cdr.wrench_stamped(k * 1000, "ft", [k, 0, 0, 0, 0, 0]))
    w.finish()
    buf.seek(0)
    reader = make_reader(buf, decoder_factories=[DecoderFactory()], validate_crcs=True)
    xs = [m.wrench.force.x for _, _, _, m in reader.iter_decoded_messages()]
    assert xs == list(range(100))
    assert reader.get_header().profile == "ros2"
    meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert meta == {"session": {"n": "3", "protocol": "x"}}


@pytest.fixture
def tiny(tiny_ch3):
    return tiny_ch3


def _decode(path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()], validate_crcs=True)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        msgs = [(ch.topic, msg.log_time, ros) for _, ch, msg, ros in
                reader.iter_decoded_messages(log_time_order=False)]
        schemas = {ch.topic: sc.name for sc, ch, _ in reader.iter_messages()}
    return meta, msgs, schemas


def test_sessions_hold_the_declared_topics_rates_and_trials(tiny):
    from stages.tactile.sim.record import TOPICS

    folder = tiny.root / "data_raw" / "tactile" / "ch3"
    files = sorted(p.name for p in folder.iterdir())
    assert files == ["session-01.mcap", "session-02.mcap"]
    for s, name in enumerate(files, 1):
        meta, msgs, schemas = _decode(folder / name)
        assert schemas == TOPICS
        assert meta["session"]["protocol"] == "ch3" and meta["session"]["session"] == str(s)
        events = [m for t, _, m in msgs if t == "/trial/events"]
        trials = sorted({e.trial_id for e in events})
        assert trials == [0, 1, 2] and len(events) == 6 * 3
        assert sorted({round(math.degrees(e.commanded_angle)) for e in events}) == [0, 120, 240]
        for tid in trials:
            ev = {e.event: e.header.stamp.sec + e.header.stamp.nanosec * 1e-9
                  for e in events if e.trial_id == tid}
            assert ev["perturbation_start"] - ev["baseline_start"] >= 3.0
            t0, t1 = ev["grasp"], ev["release"]

            def count(topic, t0=t0, t1=t1, msgs=msgs):
                return sum(1 for t, lt, _ in msgs if t == topic and t0 * 1e9 <= lt < t1 * 1e9)

            assert count("/biotac/left") == pytest.approx((t1 - t0) * 100, abs=2)
            assert count("/biotac/right") == count("/biotac/left")
            assert count("/object/wrench") == pytest.approx((t1 - t0) * 500, abs=2)
            assert count("/wam/joint_states") == pytest.approx((t1 - t0) * 100, abs=2)
        times = [lt for _, lt, _ in msgs]
        assert times == sorted(times)
        b = next(m for t, _, m in msgs if t == "/biotac/left")
        assert len(b.electrodes) == 19 and len(b.pac) == 22 and b.header.frame_id == "left"


def test_same_seed_gives_byte_identical_files(tiny, tmp_path):
    again = project_workspace(tmp_path / "again")
    again.mfm("run", "tactile.record@ch3", "--profile", "paper", "--workers", "1", *TINY_CH3,
              timeout=600)
    for name in ("session-01.mcap", "session-02.mcap"):
        a = (tiny.root / "data_raw/tactile/ch3" / name).read_bytes()
        b = (again.root / "data_raw/tactile/ch3" / name).read_bytes()
        assert hashlib.sha256(a).hexdigest() == hashlib.sha256(b).hexdigest()


def test_recording_reports_the_compliance_spread(tiny):
    """The stage's direction-error metrics are those the quasi-static model of the arm's
    compliance and the skin's stick/slip predicts for the trials it recorded (their commanded
    angles, distances and grips from /trial/events; tests/quasistatic.py: the model and the
    testbed agree to 3.5 deg per trial, tests/tactile/test_testbed.py)."""
    require("pybullet")
    import numpy as np
    from quasistatic import compliance_between_tips, predicted_angle_error

    from stages.tactile.sim.testbed import Testbed, TestbedConfig

    tb = Testbed(TestbedConfig())
    c = compliance_between_tips(tb)
    ref = []
    for path in sorted((tiny.root / "data_raw" / "tactile" / "ch3").iterdir()):
        _, msgs, _ = _decode(path)
        specs = {m.trial_id: m for t, _, m in msgs if t == "/trial/events"}
        ref += [predicted_angle_error(tb, e.commanded_angle, e.grip_force, e.distance, c)
                for e in specs.values()]
    ref = np.degrees(ref)
    m = tiny.lock()["stages"]["tactile.record@ch3"]["metrics"]
    assert m["trials"] == 6 == len(ref)
    assert m["angle_error_deg_abs_max"] == pytest.approx(np.abs(ref).max(), abs=3.5)
    assert m["angle_error_deg_std"] == pytest.approx(ref.std(), abs=3.5)
    assert m["angle_error_deg_mean"] == pytest.approx(ref.mean(), abs=3.5)
    assert 5.0 * 0.95 <= m["grip_force_n_min"] <= m["grip_force_n_max"] <= 10.0 * 1.05


def test_files_source_refuses_to_invent_data(tmp_path):
    ws = project_workspace(tmp_path / "files")
    r = ws.mfm("run", "tactile.record@ch2", "--set", 'tactile.record.source="files"',
               check=False)
    assert r.returncode == 1
    log = (ws.root / "artifacts" / "logs" / "tactile.record@ch2.log").read_text()
    assert 'source = "files" but data_raw/tactile/ch2/ holds no logs' in log


def test_the_non_idealities_through_the_record_stage(tiny, tmp_path):
    """The contact residual on (the pressure coupling is tested on the model: it moves the
    rest level from the first touch, which would hide the first trial's pristine start), the
    same tiny protocol: the session metadata name the
    non-idealities, every other stream is the ideal recording's, a session's first trial
    starts from the pristine rest level and every later one where the previous release left it
    (std 209 counts: docs/biotac-model.md; the end of one trial is the start of the next),
    constant through the trial's 3 s baseline, which
    tactile.baseline accepts for every trial."""
    import json

    import numpy as np

    on = project_workspace(tmp_path / "on")
    on.mfm("run", "tactile.baseline@ch3", "--profile", "paper", "--workers", "2", *TINY_CH3,
           "--set", "tactile.sensor.drift_counts=209.0", timeout=600)
    first, later, ends = [], [], []
    for name in ("session-01.mcap", "session-02.mcap"):
        meta_on, msgs_on, _ = _decode(on.root / "data_raw/tactile/ch3" / name)
        meta_off, msgs_off, _ = _decode(tiny.root / "data_raw/tactile/ch3" / name)
        stated = json.loads(meta_on["session"]["biotac_nonidealities"])
        assert stated == {"drift_counts": 209.0, "pressure_coupling_counts_per_n": 0.0}
        assert "biotac_nonidealities" not in meta_off["session"]
        for topic in ("/object/wrench", "/wam/joint_states", "/trial/events"):
            a = [(t, repr(m)) for tp, t, m in msgs_on if tp == topic]
            assert a == [(t, repr(m)) for tp, t, m in msgs_off if tp == topic], topic
        for side in ("left", "right"):
            e_on = np.array([m.electrodes for tp, _, m in msgs_on if tp == f"/biotac/{side}"])
            e_off = np.array([m.electrodes for tp, _, m in msgs_off if tp == f"/biotac/{side}"])
            t = np.array([lt for tp, lt, _ in msgs_on if tp == f"/biotac/{side}"])
            starts = np.flatnonzero(np.diff(t, prepend=0) > 1e9)   # each trial's first frame
            d = e_on.astype(float) - e_off
            for i, k in enumerate(starts):                         # its first 0.1 s: at rest
                shift = d[k:k + 10].mean(axis=0)
                (first if i == 0 else later).append(shift)
                if i:                  # where the previous trial's release left it: its end
                    ends.append((d[k - 5:k].mean(axis=0), shift))
    assert np.abs(first).max() < 3.0                  # rounding: the same pristine rest
    assert 130 < np.std(later) < 300
    for end, start in ends:                  # the same offset, but for the last of the lag
        assert np.corrcoef(end, start)[0, 1] > 0.99 and np.abs(end - start).max() < 40
    m = on.lock()["stages"]["tactile.baseline@ch3"]["metrics"]
    assert m["dropped"] == 0 and m["trials"] == 6 and m["baseline_spread_max"] < 25.0, m
