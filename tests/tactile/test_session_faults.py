"""Fault injection on tactile sessions, `mfm replay` and the library entry points: a copied,
renumbered, deleted, lying or damaged session is a named error with nothing current replaced."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest
from conftest import (
    TINY_CH3,
    copy_workspace,
    outputs_of,
    replace_raw,
    rewrite_mcap,
    stretch_time,
)

# -- tactile sessions ----------------------------------------------------------------------------


@pytest.fixture
def tiny(tiny_ch3, tmp_path):
    """A copy of the tiny ch3 recording (2 sessions of 3 trials) with its lock."""
    return copy_workspace(tiny_ch3, tmp_path / "tiny")


def _trials(ws, *extra, check=False):
    return ws.mfm("run", "tactile.trials@ch3", "--profile", "paper", *TINY_CH3, *extra,
                  check=check, timeout=300)


def test_session_copied_under_another_name_is_refused(tiny):
    raw = tiny.root / "data_raw" / "tactile" / "ch3"
    _trials(tiny, check=True)
    before = outputs_of(tiny, "tactile.trials@ch3")
    shutil.copy(raw / "session-02.mcap", raw / "session-03.mcap")
    r = tiny.mfm("run", "tactile.trials@ch3", "--profile", "paper", *[
        a.replace("sessions=2", "sessions=3") for a in TINY_CH3], check=False, timeout=300)
    assert r.returncode == 1
    assert "session-03.mcap is byte for byte the same file as session-02.mcap" in r.stderr
    assert outputs_of(tiny, "tactile.trials@ch3") == before
    (raw / "session-03.mcap").unlink()
    st = tiny.mfm("status", "tactile.trials@ch3", "--profile", "paper", *TINY_CH3)
    assert st.returncode == 0, st.stdout


def test_session_number_disagreeing_with_its_file_name(tiny):
    raw = tiny.root / "data_raw" / "tactile" / "ch3"
    os.rename(raw / "session-02.mcap", raw / "session-03.mcap")
    r = _trials(tiny)
    assert r.returncode == 1
    assert ("session-03.mcap: the session number differs between the file name (3), the "
            "session metadata (2)") in r.stderr


@pytest.mark.parametrize("meta, expect", [
    ({"protocol": "ch2"}, "session-02.mcap: its metadata says protocol ch2, but it lies in the "
                          "ch3 folder"),
    ({"contact_angle_deg": 50.0}, "session-02.mcap: its metadata says contact_angle_deg = 50.0, "
                                  "but the protocol's is 30"),
    ({"trials": 24}, "session-02.mcap, topic /trial/events: its metadata says 24 trials, but "
                     "its trial events hold 3"),
    ({"wrench_rate_hz": 250}, "the wrench's stamps come at 500.0 Hz, but the session's metadata "
                              "says wrench_rate_hz = 250"),
])
def test_a_session_whose_metadata_contradicts_it_or_its_folder(tiny, tmp_path, meta, expect):
    """A Chapter 2 session copied over a Chapter 3 one (its metadata says protocol ch2, a 50 deg
    contact angle, 24 trials), or stated rates the stamps do not have: refused by name, nothing
    current replaced."""
    raw = tiny.root / "data_raw" / "tactile" / "ch3"
    _trials(tiny, check=True)
    before = outputs_of(tiny, "tactile.trials@ch3")
    path = raw / "session-02.mcap"
    original = path.read_bytes()
    rewrite_mcap(path, tmp_path / "lie.mcap", lambda topic, t, p: p, metadata={"session": meta})
    replace_raw(path, (tmp_path / "lie.mcap").read_bytes())
    r = _trials(tiny)
    assert r.returncode == 1 and expect in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
    assert outputs_of(tiny, "tactile.trials@ch3") == before
    replace_raw(path, original)
    assert _trials(tiny).returncode == 0


def test_biotac_frames_at_another_rate_are_refused(tiny, tmp_path):
    raw = tiny.root / "data_raw" / "tactile" / "ch3"
    path = raw / "session-01.mcap"
    rewrite_mcap(path, tmp_path / "slow.mcap", stretch_time(2.0))
    replace_raw(path, (tmp_path / "slow.mcap").read_bytes())
    r = _trials(tiny)
    assert r.returncode == 1
    assert "session-01.mcap" in r.stderr and "Hz, but the session's metadata says " \
        "wrench_rate_hz = 500" in r.stderr, r.stderr


def test_deleted_session_is_an_error_not_a_smaller_dataset(tiny):
    raw = tiny.root / "data_raw" / "tactile" / "ch3"
    (raw / "session-02.mcap").unlink()
    r = _trials(tiny, "--set", 'tactile.record.source="files"')
    assert r.returncode == 1 and "session(s) 2 missing (expected sessions 1-2" in r.stderr
    st = tiny.mfm("status", "--profile", "paper", *TINY_CH3, check=False)
    assert "tactile/ch3/session-02.mcap missing" in st.stdout


def test_every_backwards_timestamp_is_caught_not_only_the_first(tiny, tmp_path):
    """Swapped frames in two trials: with quarantine both trials go, not just the first."""
    from stages.logs.reader import decode_generic, scan_mcap

    raw = tiny.root / "data_raw" / "tactile" / "ch3"
    src = raw / "session-01.mcap"
    scan = scan_mcap(src, {"/trial/events"})
    td = scan.topics["/trial/events"]
    spans: dict[int, dict[str, int]] = {}
    for e in decode_generic(td.schema, scan.schemas[td.schema], td.payloads):
        spans.setdefault(e.trial_id, {})[e.event] = e.header.stamp.sec * 10**9 + \
            e.header.stamp.nanosec
    targets = {spans[tid]["perturbation_start"] for tid in (1, 2)}
    edited = tmp_path / "swapped.mcap"

    def edit(topic, t, p):
        if topic == "/biotac/left" and any(0 <= t - x < 10_000_000 for x in targets):
            return (t + 15_000_000, p)  # lands after the next frame: time goes backwards there
        return p

    rewrite_mcap(src, edited, edit)
    replace_raw(src, edited.read_bytes())
    _trials(tiny, "--set", 'tactile.trials.on_bad_trial="quarantine"', "--set",
            "tactile.trials.max_bad_fraction=0.5", check=True)
    m = tiny.lock()["stages"]["tactile.trials@ch3"]["metrics"]
    dropped = {(d["file"], d["trial"]) for d in m["dropped_trials"]}
    assert dropped == {("session-01.mcap", 1), ("session-01.mcap", 2)}
    assert all("time goes backwards" in d["reason"] for d in m["dropped_trials"])


def test_dangling_symlink_in_data_raw_is_a_named_error(tiny):
    raw = tiny.root / "data_raw" / "tactile" / "ch3"
    (raw / "session-09.mcap").symlink_to(raw / "gone.mcap")
    for cmd in ("status", "run"):
        r = tiny.mfm(cmd, "tactile.trials@ch3", "--profile", "paper", *TINY_CH3, check=False)
        assert r.returncode == 2, r.stderr
        assert "session-09.mcap: a symbolic link to" in r.stderr and "does not exist" in r.stderr
        assert "Traceback" not in r.stderr


# -- mfm replay -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def replay_inputs(smoke, tmp_path_factory):
    d = tmp_path_factory.mktemp("replay")
    ws = copy_workspace(smoke, d / "ws")
    session = ws.root / "data_raw" / "tactile" / "ch3" / "session-01.mcap"
    return ws, session, d


def _replay(ws, *args):
    return ws.mfm("replay", *args, check=False, timeout=300)


def test_replay_refuses_damaged_logs_unless_told(replay_inputs):
    from mcap.reader import make_reader

    ws, session, d = replay_inputs
    data = session.read_bytes()
    cut = d / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    r = _replay(ws, str(cut))
    assert r.returncode == 2 and "file truncated at byte" in r.stderr and "Traceback" not in \
        r.stderr
    r = _replay(ws, str(cut), "--allow-damaged")
    assert r.returncode == 0 and "replaying the complete part" in r.stderr
    with open(session, "rb") as f:
        c = make_reader(f).get_summary().chunk_indexes[1]
    flipped = bytearray(data)
    flipped[c.chunk_start_offset + c.chunk_length // 2] ^= 0xFF
    (d / "crc.mcap").write_bytes(bytes(flipped))
    r = _replay(ws, str(d / "crc.mcap"))
    assert r.returncode == 2 and "corrupt chunk" in r.stderr
    (d / "tiny.mcap").write_bytes(data[:100])
    r = _replay(ws, str(d / "tiny.mcap"))
    assert r.returncode == 2 and "tiny.mcap" in r.stderr and "Traceback" not in r.stderr
    (d / "text.mcap").write_text("hello")
    r = _replay(ws, str(d / "text.mcap"))
    assert r.returncode == 2 and "not an MCAP file" in r.stderr


def test_replay_refuses_a_model_file_that_differs_from_its_run(replay_inputs):
    ws, session, _d = replay_inputs
    r = _replay(ws, str(session))
    assert r.returncode == 0 and "matches run-cache entry" in r.stdout
    model = (ws.root / "artifacts" / "tactile.mve@ch3" / "models" / "fold-1.safetensors")
    real = model.resolve()
    good = real.read_bytes()
    os.chmod(real, 0o644)
    bad = bytearray(good)
    bad[-64] ^= 0x40                                  # a weight's bytes, not the header
    real.write_bytes(bytes(bad))
    try:
        r = _replay(ws, str(session))
        assert r.returncode == 2 and "differs from the" in r.stderr and "Traceback" not in \
            r.stderr
        st = ws.mfm("status", check=False)               # and status says so as well
        assert st.returncode == 1 and "output modified: models/fold-1.safetensors" in st.stdout
    finally:
        real.write_bytes(good)
        os.chmod(real, 0o444)
    assert ws.mfm("status").returncode == 0


# -- the library entry points -------------------------------------------------------------------


def test_the_image_maker_refuses_nan_and_a_wrong_electrode_count():
    from stages.tactile.images import TactileImager

    imager = TactileImager()
    x = np.zeros((4, 19))
    x[2, 5] = np.nan
    with pytest.raises(ValueError, match=r"1 of 76 values are NaN or infinite.*\(2, 5\)"):
        imager(x)
    with pytest.raises(ValueError, match=r"expected shape \(\.\.\., 19\).*got shape \(4, 18\)"):
        imager(np.zeros((4, 18)))
    assert imager(np.zeros((4, 19))).shape == (4, 20, 20)


def test_the_force_net_refuses_bad_electrodes():
    from stages.tactile.force_net import estimate_forces

    with pytest.raises(ValueError, match="NaN or infinite"):
        estimate_forces(None, np.full((3, 19), np.nan))
    with pytest.raises(ValueError, match=r"got shape \(3, 18\)"):
        estimate_forces(None, np.zeros((3, 18)))
    with pytest.raises(ValueError, match="pdc_tared: expected shape \\(3,\\)"):
        estimate_forces(None, np.zeros((3, 19)), np.zeros(2))


def test_the_real_time_estimator_refuses_a_bad_frame():
    import torch

    from stages.tactile.cnn import TactileCNN
    from stages.tactile.realtime import DirectionEstimator

    torch.manual_seed(0)
    est = DirectionEstimator(TactileCNN(in_channels=1, head="direction").eval(),
                             baseline_frames=2)
    with pytest.raises(ValueError, match=r"expected shape \(19,\).*got shape \(18,\)"):
        est.update(0, np.zeros(18))
    with pytest.raises(ValueError, match="NaN"):
        est.update(1, np.full(19, np.nan))
    assert est.update(2, np.full(19, 2000)).angle_deg is None  # still collecting its baseline
