"""Fault injection on the engine: params out of range, killed runs and signals, the thread count,
the engine's own code in the keys, a damaged lock, a read-only workspace, edits that keep the
mtime."""

from __future__ import annotations

import json
import os
import shutil
import signal
import time
from pathlib import Path

import pytest
from conftest import (
    REPO,
    SLOW,
    Workspace,
    all_gone,
    project_workspace,
)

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

def _start_slow(ws: Workspace, pids: Path, nap: float = 60, preexec=None):
    import subprocess
    import sys

    ws.write("toy/slow.py", SLOW)
    ws.write("toy/registry.py", "import toy.slow  # noqa\n")
    ws.params("")
    pids.mkdir()
    env = {**os.environ, "PYTHONPATH": str(REPO), "MFM_PIDS": str(pids), "MFM_NAP": str(nap)}
    proc = subprocess.Popen([sys.executable, "-m", "pipeline", "run", "slow", "--workers", "2",
                             "--jobs", "2"],
                            cwd=ws.root, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True, preexec_fn=preexec)
    deadline = time.time() + 60
    while len(list(pids.glob("worker-*"))) < 2:
        assert time.time() < deadline and proc.poll() is None, proc.communicate()
        time.sleep(0.1)
    return proc, [int(p.name.split("-")[1]) for p in pids.iterdir()]


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_killing_mfm_kills_its_stage_and_workers_and_frees_the_lock(empty_ws, tmp_path, sig):
    ws = empty_ws
    proc, children = _start_slow(ws, tmp_path / "pids")
    os.kill(proc.pid, sig)
    _out, err = proc.communicate(timeout=30)
    assert proc.returncode == (-sig if sig == signal.SIGKILL else 128 + sig), err
    if sig == signal.SIGTERM:
        assert "stopped by signal 15" in err and "interrupted: stopped slow" in err
    assert all_gone(children), "stage process or pool workers outlived mfm"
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
    assert all_gone(workers)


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
    assert all_gone(children)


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
