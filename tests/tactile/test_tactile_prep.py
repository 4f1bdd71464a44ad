"""Tactile preprocessing: fast decoding, validation of bad logs, labels, undersampling, images."""

import math
import shutil

import numpy as np
import pytest
from conftest import rewrite_mcap as rewrite  # edit(topic, time, payload) -> payload | None

from stages.logs import cdr
from stages.logs.mcap_io import RawLogWriter
from stages.logs.reader import LogError, decode_biotac, decode_generic, decode_wrench, scan_mcap
from stages.tactile.prep import angle_bins, object_angle, shear_angle, stratified_folds
from stages.tactile.prep import undersample as pick
from stages.tactile.sim.record import TOPICS
from stages.tactile.trials import Ingest, Limits, read_session


@pytest.fixture
def session(tiny_ch3):
    return tiny_ch3.root / "data_raw" / "tactile" / "ch3" / "session-01.mcap"


# -- the fast path against mcap-ros2-support ----------------------------------------------------


def test_fast_cdr_path_equals_the_generic_decoder_on_every_message(session):
    scan = scan_mcap(session)
    for topic in ("/biotac/left", "/biotac/right"):
        td = scan.topics[topic]
        fast = decode_biotac(td.payloads)
        ref = decode_generic(td.schema, scan.schemas[td.schema], td.payloads)
        assert len(ref) == len(fast["pdc"]) > 1000
        np.testing.assert_array_equal(fast["electrodes"], [m.electrodes for m in ref])
        np.testing.assert_array_equal(fast["pac"], [m.pac for m in ref])
        for f in ("pdc", "tdc", "tac"):
            np.testing.assert_array_equal(fast[f], [getattr(m, f) for m in ref])
        np.testing.assert_array_equal(
            fast["stamp"], [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in ref])
    td = scan.topics["/object/wrench"]
    fast = decode_wrench(td.payloads)
    ref = decode_generic(td.schema, scan.schemas[td.schema], td.payloads)
    np.testing.assert_array_equal(fast["wrench"], [
        [m.wrench.force.x, m.wrench.force.y, m.wrench.force.z, m.wrench.torque.x,
         m.wrench.torque.y, m.wrench.torque.z] for m in ref])


def test_scan_matches_the_mcap_library_message_for_message(session):
    from mcap.reader import make_reader

    scan = scan_mcap(session)
    with open(session, "rb") as f:
        ref: dict[str, list] = {}
        for _, ch, msg in make_reader(f, validate_crcs=True).iter_messages(log_time_order=False):
            ref.setdefault(ch.topic, []).append((msg.log_time, msg.data))
    assert set(ref) == set(scan.topics)
    for topic, msgs in ref.items():
        assert [t for t, _ in msgs] == scan.topics[topic].log_time.tolist()
        assert [d for _, d in msgs] == scan.topics[topic].payloads


# -- bad inputs -----------------------------------------------------------------------------------


def events_of(path):
    scan = scan_mcap(path, {"/trial/events"})
    td = scan.topics["/trial/events"]
    evs = decode_generic(td.schema, scan.schemas[td.schema], td.payloads)
    spans = {}
    for e in evs:
        t = e.header.stamp.sec * 10**9 + e.header.stamp.nanosec
        spans.setdefault(e.trial_id, {})[e.event] = t
    return spans


def read(path):
    """read_session returns the good trials and one error per bad trial; whether an error fails
    the stage or quarantines its trial is tactile.trials' decision (tested in
    tests/tactile/test_session_faults.py)."""
    return read_session(path, Ingest(), Limits())


def kept_ids(data):
    return [r["trial_id"] for r in data.rows]


def test_a_clean_log_loses_nothing(session):
    data, errors = read(session)
    assert errors == [] and kept_ids(data) == [0, 1, 2]
    assert data.electrodes.shape[1:] == (2, 19) and len(data.time_ns) == len(data.wrench)


def test_truncated_file_keeps_the_trials_before_the_cut(session, tmp_path):
    spans = events_of(session)
    cut = tmp_path / "cut.mcap"
    raw = session.read_bytes()
    cut.write_bytes(raw[: int(len(raw) * 0.6)])
    data, errors = read(cut)
    assert errors, "a cut file must be reported"
    assert all("file truncated" in e.what and "cut.mcap" in str(e) for e in errors)
    # what survives the cut, by the mcap library's own streaming reader
    from mcap.reader import NonSeekingReader

    last = 0
    with open(cut, "rb") as f:
        try:
            for _, _, msg in NonSeekingReader(f).iter_messages(log_time_order=False):
                last = max(last, msg.log_time)
        except Exception:  # noqa: BLE001 - the reader stops with some error at the cut
            pass
    complete = sorted(t for t, d in spans.items() if d["release"] <= last)
    assert complete and kept_ids(data) == complete
    assert {e.trial for e in errors} - {None} == {t for t, d in spans.items()
                                                  if d["grasp"] <= last and t not in complete}
    # and the file itself is named as cut (what a trial recorded only after the cut loses)
    whole = [e for e in errors if e.trial is None]
    assert len(whole) == 1 and "any trial recorded after it is lost" in whole[0].what


def test_file_cut_between_two_records_is_still_a_cut(session, tmp_path):
    """A cut that lands exactly on a record boundary leaves no partial record: only the
    missing footer shows it. Every complete trial is kept, and the file is reported."""
    from mcap.reader import make_reader

    with open(session, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    c = chunks[len(chunks) // 2]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(session.read_bytes()[: c.chunk_start_offset + c.chunk_length])
    data, errors = read(cut)
    assert errors and any(e.trial is None and "file truncated at byte" in e.what for e in errors)
    assert kept_ids(data)  # the trials before the cut survive


def test_flipped_byte_quarantines_only_the_trials_of_that_chunk(session, tmp_path):
    from mcap.reader import make_reader

    with open(session, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) >= 2
    victim = chunks[-1]
    raw = bytearray(session.read_bytes())
    raw[victim.chunk_start_offset + victim.chunk_length // 2] ^= 0xFF
    bad = tmp_path / "flip.mcap"
    bad.write_bytes(bytes(raw))
    data, errors = read(bad)
    spans = events_of(session)
    hit = {tid for tid, d in spans.items() if d["grasp"] <= victim.message_end_time
           and victim.message_start_time <= d["release"]}
    assert hit and hit != {0, 1, 2}
    assert all("corrupt chunk" in e.what and "flip.mcap" in str(e) for e in errors)
    named = {e.trial for e in errors if e.trial is not None}
    spans_lost = [e for e in errors if e.trial is None]
    assert len(spans_lost) == 1 and spans_lost[0].time_ns == victim.message_start_time
    # a trial is either named or wholly inside the reported span; no other trial is lost
    inside = {t for t, d in spans.items() if d["grasp"] >= victim.message_start_time
              and d["release"] <= victim.message_end_time}
    assert named | inside == hit
    assert set(kept_ids(data)) == {0, 1, 2} - hit


def test_missing_topic_is_named(session, tmp_path):
    bad = tmp_path / "missing.mcap"
    scan = scan_mcap(session)
    with open(bad, "wb") as f:
        w = RawLogWriter(f, {t: TOPICS[t] for t in scan.topics if t != "/object/wrench"})
        w.finish()
    with pytest.raises(LogError, match=r"missing.mcap, topic /object/wrench: missing topic"):
        read(bad)


def test_unknown_topic_is_named(session, tmp_path):
    bad = tmp_path / "unknown.mcap"
    with open(bad, "wb") as f:
        w = RawLogWriter(f, {**TOPICS, "/camera/image": "geometry_msgs/msg/WrenchStamped"})
        w.finish()
    with pytest.raises(LogError, match=r"topic /camera/image: unknown topic"):
        read(bad)


def test_nan_values_quarantine_their_trial_only(session, tmp_path):
    spans = events_of(session)
    a, b = spans[1]["baseline_start"], spans[1]["release"]

    def edit(topic, t, p):
        if topic == "/object/wrench" and a < t < b and (t // 10**6) % 97 == 0:
            return cdr.wrench_stamped(t, "ft_sensor", [float("nan")] * 6)
        return p

    bad = tmp_path / "nan.mcap"
    rewrite(session, bad, edit)
    data, errors = read(bad)
    assert [e.trial for e in errors] == [1]
    assert "NaN" in errors[0].what and errors[0].topic == "/object/wrench"
    assert kept_ids(data) == [0, 2]


def test_a_time_gap_quarantines_its_trial(session, tmp_path):
    spans = events_of(session)
    mid = (spans[2]["baseline_start"] + spans[2]["baseline_end"]) // 2

    def edit(topic, t, p):
        return None if topic.startswith("/biotac") and mid <= t < mid + 200_000_000 else p

    bad = tmp_path / "gap.mcap"
    rewrite(session, bad, edit)
    data, errors = read(bad)
    assert [e.trial for e in errors] == [2]
    assert "gap of 0.2" in errors[0].what and errors[0].time_ns is not None
    assert kept_ids(data) == [0, 1]


def test_duplicate_trial_ids_are_named(session, tmp_path):
    def edit(topic, t, p):
        if topic == "/trial/events":
            scan_ev = decode_generic("mfm_msgs/msg/TrialEvent", _schema("mfm_msgs/msg/TrialEvent"),
                                     [p])[0]
            if scan_ev.trial_id == 2:
                return cdr.trial_event(t, "ft_sensor", scan_ev.event, 1, scan_ev.session,
                                       scan_ev.replicate, scan_ev.commanded_angle,
                                       scan_ev.speed, scan_ev.distance, scan_ev.grip_level,
                                       scan_ev.grip_force)
        return p

    bad = tmp_path / "dup.mcap"
    rewrite(session, bad, edit)
    data, errors = read(bad)
    assert [e.trial for e in errors] == [1] and "duplicate trial id 1" in errors[0].what
    assert kept_ids(data) == [0]


def test_a_trial_without_its_events(session, tmp_path):
    spans = events_of(session)

    def edit(topic, t, p):
        return None if topic == "/trial/events" and t == spans[0]["perturbation_end"] else p

    bad = tmp_path / "noevent.mcap"
    rewrite(session, bad, edit)
    data, errors = read(bad)
    assert [e.trial for e in errors] == [0] and "missing perturbation_end" in errors[0].what
    assert kept_ids(data) == [1, 2]


def test_the_stage_fails_on_a_bad_trial_or_quarantines_it(tiny_ch3, tmp_path):
    from conftest import TINY_CH3, project_workspace

    ws = project_workspace(tmp_path / "q")
    raw = ws.root / "data_raw" / "tactile" / "ch3"
    raw.mkdir(parents=True)
    src = tiny_ch3.root / "data_raw" / "tactile" / "ch3"
    shutil.copy(src / "session-02.mcap", raw / "session-02.mcap")
    spans = events_of(src / "session-01.mcap")
    a, b = spans[1]["baseline_start"], spans[1]["release"]
    rewrite(src / "session-01.mcap", raw / "session-01.mcap",
            lambda topic, t, p: cdr.wrench_stamped(t, "ft_sensor", [math.inf] * 6)
            if topic == "/object/wrench" and a < t < b else p)
    r = ws.mfm("run", "tactile.trials@ch3", "--profile", "paper", *TINY_CH3, check=False)
    assert r.returncode == 1
    assert "session-01.mcap, topic /object/wrench, trial 1" in r.stderr
    ws.mfm("run", "tactile.trials@ch3", "--profile", "paper", *TINY_CH3, "--set",
           'tactile.trials.on_bad_trial="quarantine"', "--set",
           "tactile.trials.max_bad_fraction=0.2")
    m = ws.lock()["stages"]["tactile.trials@ch3"]["metrics"]
    assert m["trials"] == 5 and m["dropped"] == 1
    assert m["dropped_trials"][0]["trial"] == 1 and "NaN" in m["dropped_trials"][0]["reason"]
    r = ws.mfm("run", "tactile.trials@ch3", "--profile", "paper", *TINY_CH3, "--set",
               'tactile.trials.on_bad_trial="quarantine"', check=False)
    assert r.returncode == 1 and "more than tactile.trials.max_bad_fraction" in r.stderr


def _schema(name):
    from stages.logs.schemas import SCHEMAS

    return SCHEMAS[name]


# -- labels, undersampling, folds ---------------------------------------------------------------


@pytest.mark.parametrize("deg", [0, 10, 80, 90, 100, 170, 180, 190, 260, 270, 280, 350])
def test_labels_from_synthetic_shear_in_every_quadrant(deg):
    a = math.radians(deg)
    fx, fy = 3.0 * math.cos(a), 3.0 * math.sin(a)
    gripper = float(shear_angle(np.array([fx]), np.array([fy]))[0])
    assert gripper == pytest.approx(math.radians(deg) % (2 * math.pi), abs=1e-12)
    obj = float(object_angle(np.array([gripper]))[0])
    assert obj == pytest.approx(math.radians((deg + 180) % 360), abs=1e-12)


def test_undersampling_equalises_bins_and_folds_are_disjoint_and_stratified():
    rng = np.random.default_rng(0)
    angles = np.mod(rng.normal(0, 0.3, 3000) + rng.integers(0, 36, 3000) * math.radians(10)
                    + rng.uniform(0, 0.2, 3000) * (rng.uniform(size=3000) < 0.5),
                    2 * math.pi)
    bins = angle_bins(angles, 36)
    idx = pick(bins, 36, 1560, np.random.default_rng(1))
    counts = np.bincount(bins[idx], minlength=36)
    assert len(set(counts)) == 1 and counts[0] == min(np.bincount(bins).min(), 1560 // 36)
    assert len(set(idx)) == len(idx)
    folds = stratified_folds(bins[idx], 5, np.random.default_rng(2))
    sizes = np.bincount(folds, minlength=5)
    assert sizes.max() - sizes.min() <= 1 and sizes.sum() == len(idx)
    for f in range(5):
        per_bin = np.bincount(bins[idx][folds == f], minlength=36)
        assert per_bin.max() - per_bin.min() <= 1  # every fold has every bin
    again = pick(bins, 36, 1560, np.random.default_rng(1))
    np.testing.assert_array_equal(idx, again)


# -- images -------------------------------------------------------------------------------------


def _scipy_images(values):
    from scipy.interpolate import CloughTocher2DInterpolator

    from stages.tactile.images import LAYOUT_XY, pixel_centres

    gx, gy = pixel_centres()
    out = CloughTocher2DInterpolator(LAYOUT_XY, values.T, fill_value=0.0, tol=1e-12,
                                     maxiter=10_000)(gx.ravel(), gy.ravel())
    return out.reshape(20, 20, -1).transpose(2, 0, 1)


def test_images_equal_scipy_clough_tocher_on_random_frames():
    from stages.tactile.images import TactileImager

    values = np.random.default_rng(3).normal(0, 400, (200, 19))
    ours, ref = TactileImager()(values), _scipy_images(values)
    assert np.abs(ours - ref).max() <= 1e-6 * np.abs(ref).max()


def test_images_equal_scipy_on_simulated_frames(session):
    from stages.tactile.images import TactileImager

    data, _ = read(session)
    frames = data.electrodes[::25, 0, :].astype(float)
    frames = frames - data.electrodes[:50, 0, :].mean(axis=0)
    ours, ref = TactileImager()(frames), _scipy_images(frames)
    assert np.abs(ours - ref).max() <= 1e-6 * np.abs(ref).max()
    inside = TactileImager().inside
    assert (ours.reshape(len(ours), -1)[:, ~inside] == 0).all()
