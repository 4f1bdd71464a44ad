"""Fault injection: every kind of input a user can get wrong, and every way a run can be cut.

Each fault asserts the named error and the exit code, that nothing good was lost or replaced
(the current artifacts and the lock stay as they were), that `mfm status` tells the truth, and
that the fix plus a rerun recovers. The copy-elsewhere checks (outputs that depend on where a
workspace lies) are in test_smoke_pipeline.py, on the smoke workspace itself.

Sections: DLO logs; tactile sessions; params; the run lock and signals; threads; the engine's
own code in the keys; the lock file and a read-only workspace; edits that keep the mtime;
`mfm replay`; the library entry points.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import (
    REPO,
    SMOKE_ARGS,
    TINY_CH3,
    Workspace,
    copy_workspace,
    project_workspace,
    rewrite_mcap,
    stretch_time,
)


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def outputs_of(ws: Workspace, stage: str) -> dict[str, str]:
    """{file: sha256} of a stage's current view (what a user reads)."""
    view = ws.root / "artifacts" / stage
    return {p.relative_to(view).as_posix(): sha(p) for p in sorted(view.rglob("*"))
            if p.is_file()}


@pytest.fixture(scope="module")
def dlo_ws(smoke, tmp_path_factory):
    """A copy of the smoke workspace; each test restores what it damages."""
    return copy_workspace(smoke, tmp_path_factory.mktemp("faults") / "ws")


def _replace_raw(path: Path, data: bytes) -> bytes:
    """Overwrite a raw log (recorded files are read-only) and return its old bytes."""
    old = path.read_bytes()
    os.chmod(path, 0o644)
    path.write_bytes(data)
    return old


# -- DLO logs ------------------------------------------------------------------------------------


def _dlo_fault(ws: Workspace, rel: str, damage, expect: str, tmp_path: Path):
    """Damage one DLO log; the run must fail naming it, keep every current output, tell the
    truth in status, and recover once the file is put back."""
    path = ws.root / "data_raw" / rel
    before = {s: outputs_of(ws, s) for s in ("dlo.analysis", "report")}
    lock_before = ws.lock()["stages"]["dlo.analysis"]["key"]
    original = path.read_bytes()
    damaged = tmp_path / "damaged.mcap"
    damage(path, damaged)
    _replace_raw(path, damaged.read_bytes())
    try:
        r = ws.mfm("run", *SMOKE_ARGS, check=False, timeout=600)
        assert r.returncode == 1, r.stderr
        assert path.name in r.stderr and expect in r.stderr, r.stderr
        assert "Traceback" not in r.stderr
        assert {s: outputs_of(ws, s) for s in before} == before       # nothing good replaced
        assert ws.lock()["stages"]["dlo.analysis"]["key"] == lock_before
        st = ws.mfm("status", check=False)
        assert st.returncode == 1
        assert f"{rel} changed" in st.stdout and "dlo.analysis: input dlo.record@" in st.stdout
    finally:
        _replace_raw(path, original)
    assert ws.mfm("status").returncode == 0                           # put back: all current
    r = ws.mfm("run", *SMOKE_ARGS)
    assert " ran" not in r.stdout.splitlines()[-1], r.stdout           # nothing recomputed
    assert ws.lock()["stages"][f"dlo.record@{rel.split('/')[1]}"]["key"] is not None


def test_dlo_truncated_log(dlo_ws, tmp_path):
    def cut(src, dst):
        dst.write_bytes(src.read_bytes()[: src.stat().st_size // 2])

    _dlo_fault(dlo_ws, "dlo/post/ft-rope.mcap", cut, "file truncated at byte", tmp_path)


def test_dlo_flipped_byte_in_a_chunk(dlo_ws, tmp_path):
    from mcap.reader import make_reader

    def flip(src, dst):
        data = bytearray(src.read_bytes())
        with open(src, "rb") as f:
            c = make_reader(f).get_summary().chunk_indexes[1]
        data[c.chunk_start_offset + c.chunk_length // 2] ^= 0xFF
        dst.write_bytes(bytes(data))

    _dlo_fault(dlo_ws, "dlo/post/fvt-fishing_line.mcap", flip, "corrupt chunk", tmp_path)


def test_dlo_cleat_run_without_its_phase_markers(dlo_ws, tmp_path):
    def drop(src, dst):
        rewrite_mcap(src, dst, lambda topic, t, p: p, drop_topics=("/dlo/phase",))

    _dlo_fault(dlo_ws, "dlo/cleat/fvt-rope.mcap", drop, "no /dlo/phase markers", tmp_path)


def test_dlo_nan_force_and_time_going_backwards(dlo_ws, tmp_path):
    import struct

    from stages.logs.reader import _aligned, _header_end

    def nan(src, dst):
        seen = []

        def edit(topic, t, p):
            if topic == "/dlo/control":
                seen.append(t)
                if len(seen) == 700:  # TensionControl: header, 2 flag bytes, then force.x
                    off = _aligned(_header_end(p) + 2, 8)
                    return p[:off] + struct.pack("<d", float("nan")) + p[off + 8:]
            return p
        rewrite_mcap(src, dst, edit)

    _dlo_fault(dlo_ws, "dlo/post/fvt-rope.mcap", nan, "non-finite force", tmp_path)

    def backwards(src, dst):
        n = [0]

        def edit(topic, t, p):
            if topic == "/dlo/control":
                n[0] += 1
                if n[0] == 900:
                    return (t - 10_000_000, p)   # this step logged 10 ms too early
            return p
        rewrite_mcap(src, dst, edit)

    _dlo_fault(dlo_ws, "dlo/post/ft-fishing_line.mcap", backwards, "out of order", tmp_path)


def test_dlo_quarantine_leaves_the_bad_run_out_and_says_so(dlo_ws, tmp_path):
    ws = copy_workspace(dlo_ws, tmp_path / "q")
    path = ws.root / "data_raw" / "dlo" / "post" / "ft-fishing_line.mcap"
    _replace_raw(path, path.read_bytes()[:-5000])
    ws.mfm("run", *SMOKE_ARGS, "--set", 'dlo.analysis.on_bad_run="quarantine"', timeout=600)
    view = ws.root / "artifacts" / "dlo.analysis"
    table = json.loads((view / "table41.json").read_text())
    q = json.loads((view / "quarantined.json").read_text())
    assert "ft-fishing_line" not in table and len(table) == 3
    assert [x["run"] for x in q] == ["ft-fishing_line"] and "truncated" in q[0]["reason"]
    assert str(ws.root) not in (view / "quarantined.json").read_text()
    md = (ws.root / "artifacts" / "report" / "index.md").read_text()
    assert "quarantined: file truncated" in md
    # dlo.stability needs the FT rope run's gains: damaged, it fails by name (no quarantine)
    rope = ws.root / "data_raw" / "dlo" / "post" / "ft-rope.mcap"
    _replace_raw(rope, rope.read_bytes()[:-5000])
    r = ws.mfm("run", *SMOKE_ARGS, "--set", 'dlo.analysis.on_bad_run="quarantine"',
               check=False, timeout=600)
    assert r.returncode == 1 and "stage dlo.stability failed: LogError:" in r.stderr
    assert "ft-rope.mcap: file truncated" in r.stderr and "Traceback" not in r.stderr


def test_dlo_stability_names_a_log_without_joint_states(dlo_ws, tmp_path):
    """4.4.3's Jacobians come from the logged joint angles: a run without them fails by name."""
    ws = copy_workspace(dlo_ws, tmp_path / "j")
    path = ws.root / "data_raw" / "dlo" / "post" / "ft-rope.mcap"
    stripped = tmp_path / "stripped.mcap"
    rewrite_mcap(path, stripped, lambda topic, t, p: p, drop_topics=("/wam/joint_states",))
    _replace_raw(path, stripped.read_bytes())
    r = ws.mfm("run", *SMOKE_ARGS, check=False, timeout=600)
    # dlo.analysis reads them for its joint-limit diagnostics and fails first, by name
    assert r.returncode == 1 and "stage dlo.analysis failed" in r.stderr, r.stderr
    assert "ft-rope.mcap" in r.stderr and "no /wam/joint_states topic" in r.stderr
    assert "Traceback" not in r.stderr
    # quarantined there, the run is still refused by dlo.stability: the rope is 4.4.3's case
    r = ws.mfm("run", *SMOKE_ARGS, "--set", 'dlo.analysis.on_bad_run="quarantine"',
               check=False, timeout=600)
    assert r.returncode == 1 and "stage dlo.stability failed: LogError:" in r.stderr, r.stderr
    assert "ft-rope.mcap" in r.stderr and "no /wam/joint_states topic" in r.stderr
    assert "Traceback" not in r.stderr


def test_dlo_missing_expected_run(dlo_ws, tmp_path):
    ws = copy_workspace(dlo_ws, tmp_path / "m")
    (ws.root / "data_raw" / "dlo" / "post" / "fvt-rope.mcap").unlink()
    r = ws.mfm("run", "dlo.analysis", "--profile", "smoke", "--set",
               'dlo.record.source="files"', check=False)
    assert r.returncode == 1 and "fvt-rope.mcap: missing" in r.stderr


def test_dlo_stamps_at_another_rate_than_the_metadata_says(dlo_ws, tmp_path):
    """Stamps spaced for 250 Hz under control_hz = 500: every rise time would double."""
    def slow(src, dst):
        rewrite_mcap(src, dst, stretch_time(2.0))

    _dlo_fault(dlo_ws, "dlo/post/ft-rope.mcap", slow, "the control steps are 4.000 ms apart "
               "(250.0 Hz), but the run's metadata says control_hz = 500", tmp_path)


@pytest.mark.parametrize("meta, expect", [
    ({"control_hz": 250}, "(500.0 Hz), but the run's metadata says control_hz = 250"),
    ({"duration_s": 20.0}, "but the run's metadata says duration_s = 20.0"),
    ({"task": "cleat"}, "the run's metadata says task = 'cleat', but it lies in "
                        "data_raw/dlo/post/"),
    ({"controller": "FVT"}, "the run's metadata says controller = 'FVT', but the file is "
                            "named for 'ft'"),
])
def test_dlo_metadata_that_contradicts_the_run(dlo_ws, tmp_path, meta, expect):
    def lie(src, dst):
        rewrite_mcap(src, dst, lambda topic, t, p: p, metadata={"run": meta})

    _dlo_fault(dlo_ws, "dlo/post/ft-rope.mcap", lie, expect, tmp_path)


def test_cleat_metadata_at_another_rate(dlo_ws, tmp_path):
    """The cleat's "FVT active 9.0 of 10.4 s" counts steps at the stated rate."""
    def lie(src, dst):
        rewrite_mcap(src, dst, lambda topic, t, p: p, metadata={"run": {"control_hz": 1000}})

    _dlo_fault(dlo_ws, "dlo/cleat/fvt-rope.mcap", lie, "but the run's metadata says "
               "control_hz = 1000", tmp_path)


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
    _replace_raw(path, (tmp_path / "lie.mcap").read_bytes())
    r = _trials(tiny)
    assert r.returncode == 1 and expect in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
    assert outputs_of(tiny, "tactile.trials@ch3") == before
    _replace_raw(path, original)
    assert _trials(tiny).returncode == 0


def test_biotac_frames_at_another_rate_are_refused(tiny, tmp_path):
    raw = tiny.root / "data_raw" / "tactile" / "ch3"
    path = raw / "session-01.mcap"
    rewrite_mcap(path, tmp_path / "slow.mcap", stretch_time(2.0))
    _replace_raw(path, (tmp_path / "slow.mcap").read_bytes())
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
    _replace_raw(src, edited.read_bytes())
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


# -- params --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def project(tmp_path_factory):
    return project_workspace(tmp_path_factory.mktemp("params") / "ws")


@pytest.mark.parametrize("setting, expected", [
    ("tactile.cnn.batch_size=-1", "expected an int in [1, 1048576]"),
    ("tactile.cnn.batch_size=0", "expected an int in [1, 1048576]"),
    ("tactile.images.size=0", "expected an int in [4, 256]"),
    ("tactile.images.size=-3", "expected an int in [4, 256]"),
    ("tactile.cnn.epochs=0", "expected an int in [1, 100000]"),
    ("tactile.trials.max_bad_fraction=1.5", "expected a number in [0, 1]"),
    ("tactile.hmm.covariance=spherical", 'expected one of "full", "diag"'),
    ("wam.joint_kp=[1.0, 2.0]", "expected a list of 7 values"),
    ("dlo.record.start_time=yesterday", "expected an ISO 8601 time"),
    ("tactile.force_benchmark.checkpoint=/etc", "/etc lacks model.ckpt.index"),
    ("tactile.force_benchmark.checkpoint=.", "lacks model.ckpt.index"),
    ("tactile.force_benchmark.checkpoint=params.toml", "is not a folder"),
])
def test_a_param_out_of_range_stops_every_command_before_anything_runs(project, setting,
                                                                        expected):
    key, value = setting.split("=", 1)
    for cmd in ("run", "status"):
        r = project.mfm(cmd, "--profile", "smoke", "--set", setting, check=False)
        assert r.returncode == 2, r.stderr
        assert f"params {key} = " in r.stderr and expected in r.stderr, r.stderr
        assert "(--set)" in r.stderr and "Traceback" not in r.stderr
    assert not (project.root / "artifacts" / "mfm.lock").exists()      # nothing ran
    assert not (project.root / "data_raw").exists()


def test_a_profile_value_out_of_range_names_the_profile(empty_ws):
    empty_ws.write("toy/s.py", """
        from pipeline import stage

        @stage("s", params=["a.n"], outputs=["o.txt"])
        def s(ctx):
            (ctx.out / "o.txt").write_text(str(ctx.params["a.n"]))
    """)
    empty_ws.write("toy/registry.py", "import toy.s  # noqa\n")
    empty_ws.params('[a]\nn = 3\n[mfm.ranges.a]\nn = "int [1, 10]"\n'
                    '[profile.tiny]\na.n = 0\n')
    r = empty_ws.mfm("run", "--profile", "tiny", check=False)
    assert r.returncode == 2 and "params a.n = 0 ([profile.tiny] of params.toml)" in r.stderr
    empty_ws.mfm("run")  # the base value is fine


def test_every_numeric_param_of_the_project_declares_a_range():
    import tomllib

    from pipeline.params import ENGINE_RANGES, flatten, load_params

    doc = tomllib.loads((REPO / "params.toml").read_text())
    ranges = {**ENGINE_RANGES, **flatten(doc["mfm"]["ranges"])}
    values = load_params(REPO / "params.toml").values
    numeric = [k for k, v in values.items() if isinstance(v, int | float | list)
               and not (isinstance(v, list) and v and isinstance(v[0], str))]
    assert [k for k in numeric if k not in ranges] == []
    assert [k for k in values if k not in ranges] == []   # strings and bools too
    for profile in ("smoke", "paper"):
        load_params(REPO / "params.toml", profile)         # both profiles within their ranges


def test_range_specs_against_hand_worked_cases(tmp_path):
    from pipeline.params import Range

    r = Range("float (0, 1]")
    assert [r.problem(v, None) is None for v in (0.0, 1e-9, 1.0, 1.5, float("nan"))] == \
        [False, True, True, False, False]
    r = Range("int [1, inf)")
    assert r.problem(1, None) is None and r.problem(0, None) and r.problem(2.0, None)
    assert Range("bool").problem(True, None) is None and Range("bool").problem(1, None)
    r = Range("list[str] FT|FVT len >= 1")
    assert r.problem(["FT"], None) is None and r.problem([], None) and r.problem(["PI"], None)
    (tmp_path / "ck").mkdir()
    r = Range("dir? holding a b")
    assert r.problem("missing", tmp_path) is None and "lacks a, b" in r.problem("ck", tmp_path)
    (tmp_path / "ck" / "a").write_text("")
    (tmp_path / "ck" / "b").write_text("")
    assert r.problem("ck", tmp_path) is None
    with pytest.raises(ValueError):
        Range("float [0, 1] len 3")


# -- the run lock, killed runs and signals -------------------------------------------------------

SLOW = """
    import os, time
    from pathlib import Path
    from pipeline import stage

    def nap(i):
        Path(os.environ["MFM_PIDS"], f"worker-{os.getpid()}").write_text("")
        time.sleep(float(os.environ.get("MFM_NAP", "60")))
        return i

    @stage("slow", outputs=["done.txt"])
    def slow(ctx):
        Path(os.environ["MFM_PIDS"], f"stage-{os.getpid()}").write_text("")
        ctx.map(nap, [1, 2])
        (ctx.out / "done.txt").write_text("finished")

    @stage("quick", outputs=["q.txt"])
    def quick(ctx):
        (ctx.out / "q.txt").write_text("q")
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is dead for our purpose
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


def _start_slow(ws: Workspace, pids: Path, nap: float = 60, preexec=None):
    import subprocess
    import sys

    ws.write("toy/slow.py", SLOW)
    ws.write("toy/registry.py", "import toy.slow  # noqa\n")
    ws.params("")
    pids.mkdir()
    env = {**os.environ, "PYTHONPATH": str(REPO), "MFM_PIDS": str(pids), "MFM_NAP": str(nap)}
    proc = subprocess.Popen([sys.executable, "-m", "pipeline", "run", "slow", "--workers", "2"],
                            cwd=ws.root, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True, preexec_fn=preexec)
    deadline = time.time() + 60
    while len(list(pids.glob("worker-*"))) < 2:
        assert time.time() < deadline and proc.poll() is None, proc.communicate()
        time.sleep(0.1)
    return proc, [int(p.name.split("-")[1]) for p in pids.iterdir()]


def _all_gone(pids: list[int], within: float = 15.0) -> bool:
    deadline = time.time() + within
    while time.time() < deadline:
        if not any(_alive(p) for p in pids):
            return True
        time.sleep(0.1)
    return False


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_killing_mfm_kills_its_stage_and_workers_and_frees_the_lock(empty_ws, tmp_path, sig):
    ws = empty_ws
    proc, children = _start_slow(ws, tmp_path / "pids")
    os.kill(proc.pid, sig)
    _out, err = proc.communicate(timeout=30)
    assert proc.returncode == (-sig if sig == signal.SIGKILL else 128 + sig), err
    if sig == signal.SIGTERM:
        assert "stopped by signal 15" in err and "interrupted: stopped slow" in err
    assert _all_gone(children), "stage process or pool workers outlived mfm"
    tmp = ws.root / "artifacts" / "tmp"
    assert sig == signal.SIGKILL or not tmp.exists() or not any(tmp.iterdir())
    r = ws.mfm("run", "quick")                 # the lock is free at once
    if sig == signal.SIGKILL:
        assert "taking over the run lock left by a run that did not finish" in r.stderr
    assert "slow" not in ws.lock()["stages"]   # nothing of the killed stage was kept
    assert ws.mfm("status", "slow", check=False).returncode == 1


def test_killing_the_stage_process_kills_its_pool_workers(empty_ws, tmp_path):
    ws = empty_ws
    proc, _ = _start_slow(ws, tmp_path / "pids")
    stage_pid = int(next((tmp_path / "pids").glob("stage-*")).name.split("-")[1])
    workers = [int(p.name.split("-")[1]) for p in (tmp_path / "pids").glob("worker-*")]
    os.kill(stage_pid, signal.SIGKILL)
    _out, err = proc.communicate(timeout=60)
    assert proc.returncode == 1 and "stage slow failed: killed by signal 9" in err
    assert _all_gone(workers)


def test_a_run_under_nohup_survives_the_hangup(empty_ws, tmp_path):
    """`nohup mfm run ... &` (SIGHUP ignored) must not be stopped when the terminal closes:
    neither the engine nor its stage processes may undo the ignore."""
    ws = empty_ws
    proc, _ = _start_slow(ws, tmp_path / "pids", nap=3,
                          preexec=lambda: signal.signal(signal.SIGHUP, signal.SIG_IGN))
    os.killpg(proc.pid, signal.SIGHUP)          # the whole session, as a closing terminal does
    _out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert ws.out("slow", "done.txt").read_text() == "finished"


def test_a_second_run_is_refused_naming_the_live_holder(empty_ws, tmp_path):
    ws = empty_ws
    proc, children = _start_slow(ws, tmp_path / "pids")
    try:
        r = ws.mfm("run", "quick", check=False)
        assert r.returncode == 2 and f"pid {proc.pid}" in r.stderr
    finally:
        os.kill(proc.pid, signal.SIGTERM)
        proc.communicate(timeout=30)
    assert _all_gone(children)


# -- threads ---------------------------------------------------------------------------------

THREADS = """
    import json
    import numpy  # noqa: F401 - loaded by the engine before it forks, as the project's are
    from pipeline import stage

    def pools(_):
        import threadpoolctl
        import torch
        return {"blas": [p["num_threads"] for p in threadpoolctl.threadpool_info()],
                "torch": torch.get_num_threads()}

    @stage("threads", outputs=["t.json"])
    def threads(ctx):
        here = pools(None)
        workers = ctx.map(pools, [0, 1])
        (ctx.out / "t.json").write_text(json.dumps({"stage": here, "workers": workers}))
"""


def test_the_thread_count_is_enforced_in_the_stage_and_its_workers(empty_ws):
    ws = empty_ws
    ws.write("toy/thr.py", THREADS)
    ws.write("toy/registry.py", "import toy.thr  # noqa\n")
    ws.params("threads = 1\n")
    # the engine's own process may use more threads: the limit must hold in the stage anyway
    env = dict.fromkeys(("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"), "2")
    ws.mfm("run", "--workers", "2", env=env)
    got = json.loads(ws.out("threads", "t.json").read_text())
    for where in [got["stage"], *got["workers"]]:
        assert where["blas"] and set(where["blas"]) == {1}, got
        assert where["torch"] == 1, got
    assert ws.lock()["stages"]["threads"]["env"]["threads"] == 1


# -- the engine's own code is part of the keys ------------------------------------------------


def test_editing_engine_code_that_shapes_outputs_reruns_stages(ws):
    shutil.copytree(REPO / "pipeline", ws.root / "pipeline",
                    ignore=shutil.ignore_patterns("__pycache__"))
    ws.mfm("run")
    ctx = ws.root / "pipeline" / "context.py"
    text = ctx.read_text()
    seed_line = 'f"{profile_seed}\\x00{stage}\\x00{name}"'
    assert seed_line in text
    ctx.write_text(text.replace(seed_line, 'f"{profile_seed}/{stage}/{name}"'))
    st = ws.mfm("status", check=False)
    assert st.returncode == 1 and "code changed: pipeline/context.py" in st.stdout
    ctx.write_text((REPO / "pipeline" / "context.py").read_text())
    assert ws.mfm("status").returncode == 0
    sched = ws.root / "pipeline" / "runner.py"   # when things run, not what they compute
    sched.write_text(sched.read_text() + "\n\ndef unused_helper():\n    return None\n")
    assert ws.mfm("status").returncode == 0


# -- the lock file, a read-only workspace, a damaged raw record ---------------------------------


@pytest.mark.parametrize("content", ["{garbage", "[]", '{"stages": []}', '{"stages": {"x": 3}}',
                                     '{"version": 99, "stages": {}}'])
def test_a_damaged_lock_file_is_a_usage_error(ws, content):
    ws.mfm("run")
    lock = ws.root / "artifacts" / "mfm.lock"
    lock.write_text(content)
    for cmd in (("status",), ("run",), ("verify",), ("show", "gen")):
        r = ws.mfm(*cmd, check=False)
        assert r.returncode == 2, (cmd, r.stderr)
        assert "mfm.lock" in r.stderr and "move it away" in r.stderr and "Traceback" not in \
            r.stderr
    lock.unlink()
    before = ws.counts("gen", "side")
    r = ws.mfm("run")                              # a fresh lock: the cache restores everything
    assert ws.counts("gen", "side") == before and "restored" in r.stdout


def test_status_in_a_workspace_it_cannot_write(ws):
    ws.mfm("run")
    internal = ws.root / "artifacts" / ".mfm"
    shutil.rmtree(internal)
    internal.write_text("not a folder")            # nothing can be written below it
    r = ws.mfm("status")
    assert "all 5 stages up to date" in r.stdout and "cannot save the hash cache" in r.stderr
    r = ws.mfm("run", check=False)
    assert r.returncode == 2 and "cannot take the run lock" in r.stderr


# -- edits that keep size and mtime -------------------------------------------------------------

DEPS = """
    from pipeline import stage

    @stage("reader", deps=["inputs/data.txt"], outputs=["copy.txt"])
    def reader(ctx):
        (ctx.out / "copy.txt").write_text(ctx.deps["inputs/data.txt"].read_text())
"""


def test_checksum_sees_an_edit_that_kept_size_and_mtime(empty_ws):
    ws = empty_ws
    ws.write("toy/d.py", DEPS)
    ws.write("toy/registry.py", "import toy.d  # noqa\n")
    ws.params("")
    data = ws.write("inputs/data.txt", "abcdef\n")
    old = os.stat(data)
    time.sleep(0.05)
    ws.mfm("run")
    with open(data, "r+") as f:       # same inode, same size, mtime put back: stat sees nothing
        f.write("ABCDEF\n")
    os.utime(data, ns=(old.st_atime_ns, old.st_mtime_ns))
    assert ws.mfm("status").returncode == 0                       # the documented blind spot
    st = ws.mfm("status", "--checksum", check=False)
    assert st.returncode == 1 and "reader: dep inputs/data.txt changed" in st.stdout
    v = ws.mfm("verify", check=False)                              # verify always rehashes
    assert v.returncode == 2 and "not up to date (reader)" in v.stderr
    ws.mfm("run", "--checksum")
    assert ws.out("reader", "copy.txt").read_text() == "ABCDEF\n"
    assert ws.mfm("verify").returncode == 0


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


# -- benchmark results the report quotes ----------------------------------------------------------


def test_the_report_quotes_bench_results_with_their_cpu_and_names_a_broken_one(smoke, tmp_path):
    """A latency comes from `make bench` where its result exists (with the CPU); a result file
    that is not the benchmark's JSON is a named error, and the report already built stays."""
    ws = copy_workspace(smoke, tmp_path / "ws")
    res = ws.root / "benchmarks" / "results"
    res.mkdir(parents=True, exist_ok=True)
    (res / "bench_hmm.json").write_text(json.dumps(
        {"cpu": "Test CPU 9000", "streaming": {"ours_update_ms_median": 0.25}}))
    ws.mfm("run", *SMOKE_ARGS, "report")
    md = (ws.root / "artifacts" / "report" / "index.md").read_text()
    row = next(line for line in md.splitlines() if line.startswith("| HMM latency"))
    assert "0.00025" in row and "Test CPU 9000" in row
    cnn = next(line for line in md.splitlines() if line.startswith("| CNN latency"))
    assert "run `make bench`" in cnn
    before = (ws.root / "artifacts" / "report" / "index.md").read_bytes()
    (res / "bench_hmm.json").write_text('{"cpu": "x", "streaming": {}}')
    r = ws.mfm("run", *SMOKE_ARGS, "report", check=False)
    assert r.returncode == 1
    assert ("benchmarks/results/bench_hmm.json: expected bench_hmm's JSON with "
            "streaming.ours_update_ms_median") in r.stdout + r.stderr
    assert (ws.root / "artifacts" / "report" / "index.md").read_bytes() == before
