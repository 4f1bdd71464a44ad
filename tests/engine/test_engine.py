"""The run-cache, change detection, status, failures and crashes, on toy stages."""

from __future__ import annotations

import json
import os
import signal
import time

import pytest
from conftest import RECORDING, REPO, TOY, Workspace

from pipeline.runner import Engine
from pipeline.workspace import Layout

ALL = ("gen", "square@p", "square@q", "total", "side")


def ran(ws, before):
    """The stages whose body ran since ``before`` (a counts() snapshot)."""
    after = ws.counts(*ALL)
    return {s for s in ALL if after[s] > before[s]}


def test_first_run_runs_everything_then_nothing(ws):
    ws.mfm("run")
    assert ws.counts(*ALL) == dict.fromkeys(ALL, 1)
    assert ws.out("total", "sum.txt").read_text() == str(2 * (3 * 3 + 1))
    r = ws.mfm("run")
    assert ws.counts(*ALL) == dict.fromkeys(ALL, 1)
    assert "5 up to date" in r.stdout
    assert ws.mfm("status").returncode == 0


def test_params_change_reruns_exactly_declarers_and_dependents(ws):
    ws.mfm("run")
    before = ws.counts(*ALL)
    ws.params(TOY_PARAMS_WITH(offset=2))
    st = ws.mfm("status", check=False)
    assert st.returncode == 1
    assert "square@p: params square.offset: 1 -> 2" in st.stdout
    ws.mfm("run")
    assert ran(ws, before) == {"square@p", "square@q", "total"}


def test_unrelated_params_change_reruns_nothing(ws):
    ws.mfm("run")
    before = ws.counts(*ALL)
    ws.params(TOY_PARAMS_WITH(unrelated=6))
    assert ws.mfm("status").returncode == 0
    ws.mfm("run")
    assert ran(ws, before) == set()


def test_set_override_reruns_declarers(ws):
    ws.mfm("run")
    before = ws.counts(*ALL)
    ws.mfm("run", "--set", "side.word=bye")
    assert ran(ws, before) == {"side"}
    assert ws.out("side", "w.txt").read_text() == "bye"
    # status defaults to the last run's profile and overrides
    assert ws.mfm("status").returncode == 0
    assert ws.mfm("status", "--set", "side.word=hello", check=False).returncode == 1


def test_editing_a_stage_module_reruns_it_not_others(ws):
    ws.mfm("run")
    before = ws.counts(*ALL)
    p = ws.root / "toy" / "side.py"
    p.write_text(p.read_text().replace('ctx.params["side.word"]', 'ctx.params["side.word"] * 2'))
    st = ws.mfm("status", check=False)
    assert "side: code changed: toy/side.py" in st.stdout
    ws.mfm("run")
    assert ran(ws, before) == {"side"}


def test_editing_a_shared_local_module_reruns_its_importers(ws):
    ws.mfm("run")
    before = ws.counts(*ALL)
    p = ws.root / "toy" / "common.py"
    p.write_text(p.read_text() + "\n\ndef unused():\n    return 1\n")
    ws.mfm("run")
    assert ran(ws, before) == set(ALL)


def test_comment_only_edit_does_not_rerun(ws):
    ws.mfm("run")
    before = ws.counts(*ALL)
    p = ws.root / "toy" / "side.py"
    p.write_text("# a comment that changes nothing\n" + p.read_text())
    ws.mfm("run")
    assert ran(ws, before) == set()


def test_revert_restores_from_the_run_cache(ws):
    ws.mfm("run")
    ws.params(TOY_PARAMS_WITH(n=4))
    ws.mfm("run")
    before = ws.counts(*ALL)
    ws.params(TOY_PARAMS_WITH(n=3))
    r = ws.mfm("run")
    assert ran(ws, before) == set()  # nothing recomputed ...
    assert "4 restored" in r.stdout
    assert ws.out("total", "sum.txt").read_text() == "20"  # ... yet the old results are back
    assert ws.mfm("status").returncode == 0


def test_profiles_share_the_run_cache(ws):
    ws.mfm("run", "--profile", "smoke")
    ws.mfm("run", "--profile", "paper")
    before = ws.counts(*ALL)
    ws.mfm("run", "--profile", "smoke")
    assert ran(ws, before) == set()
    assert ws.lock()["profile"] == "smoke"


def test_hand_edited_output_is_reported_and_rebuilt(ws):
    ws.mfm("run")
    f = ws.out("square@p", "y.txt")
    os.chmod(f, 0o644)
    f.write_text("p 999")
    st = ws.mfm("status", check=False)
    assert st.returncode == 1 and "square@p: output modified: y.txt" in st.stdout
    before = ws.counts(*ALL)
    ws.mfm("run")
    assert ran(ws, before) == {"square@p"}  # same output again, so total stays up to date
    assert ws.out("square@p", "y.txt").read_text() == "p 10"
    assert ws.mfm("status").returncode == 0


def test_deleted_output_is_reported_and_rebuilt(ws):
    ws.mfm("run")
    os.remove(ws.out("total", "parts/q.txt"))
    st = ws.mfm("status", check=False)
    assert "total: output missing: parts/q.txt" in st.stdout
    ws.mfm("run")
    assert ws.out("total", "parts/q.txt").read_text() == "10"


def test_deleted_view_is_restored_without_rerun(ws):
    ws.mfm("run")
    os.remove(ws.root / "artifacts" / "side")
    before = ws.counts(*ALL)
    ws.mfm("run")
    assert ran(ws, before) == set() and ws.out("side", "w.txt").read_text() == "hello"


def test_up_to_date_status_reads_no_file_contents(ws):
    ws.mfm("run")
    ws.mfm("status")  # the first status after a run may hash what the run wrote
    eng = Engine(Layout.at(ws.root), lock_defaults=True)
    decisions = eng.status()
    assert {d.state for d in decisions} == {"up to date"}
    assert eng.cache.reads == 0


def test_inputs_are_hashed_before_a_stage_runs(ws):
    """The key is computed from the input as it was when the stage started (DVC #11058)."""
    ws.mfm("run")
    lock = ws.lock()
    assert lock["stages"]["total"]["inputs"] == {
        "square@p": lock["stages"]["square@p"]["outputs_hash"],
        "square@q": lock["stages"]["square@q"]["outputs_hash"],
    }


def test_lock_records_params_hashes_and_environment(ws):
    ws.mfm("run")
    raw = (ws.root / "artifacts" / "mfm.lock").read_text()
    lock = json.loads(raw)
    assert raw == json.dumps(lock, sort_keys=True, indent=1) + "\n"  # sorted keys
    e = lock["stages"]["gen"]
    assert e["params"] == {"gen.n": 3, "seed": 0, "threads": 1, "isa": "portable"}
    assert set(e["outputs"]) == {"x.txt", "metrics.json"}
    assert e["metrics"] == {"n": 3}
    assert e["wall_time_s"] >= 0 and e["peak_memory_mb"] > 0
    assert {"python", "torch", "numpy", "threads", "cpu_flags"} <= set(e["env"])
    from importlib import metadata

    from pipeline.lockfile import OUTPUT_PACKAGES

    for dist in OUTPUT_PACKAGES:        # what a stage ran with, as the runner wrote it
        assert e["env"][dist] == metadata.version(dist)
    import hashlib

    assert e["outputs"]["x.txt"]["hash"] == hashlib.sha256(b"3").hexdigest()


def test_stage_reads_only_declared_params(empty_ws):
    ws = empty_ws
    ws.write("toy/s.py", """
        from pipeline import stage

        @stage("s", params=["a"], outputs=["o"])
        def s(ctx):
            (ctx.out / "o").write_text(str(ctx.params["b"]))
    """)
    ws.write("toy/registry.py", "import toy.s  # noqa\n")
    ws.params("a = 1\nb = 2\n")
    r = ws.mfm("run", check=False)
    assert r.returncode == 1
    log = (ws.root / "artifacts" / "logs" / "s.log").read_text()
    assert "reads params key 'b' but did not declare it" in log


def test_undeclared_and_missing_outputs_fail_the_stage(empty_ws):
    ws = empty_ws
    ws.write("toy/s.py", """
        from pipeline import stage

        @stage("extra", outputs=["a"])
        def extra(ctx):
            (ctx.out / "a").write_text("1")
            (ctx.out / "b").write_text("2")

        @stage("missing", outputs=["a", "c"])
        def missing(ctx):
            (ctx.out / "a").write_text("1")
    """)
    ws.write("toy/registry.py", "import toy.s  # noqa\n")
    ws.params("")
    r = ws.mfm("run", "--keep-going", check=False)
    assert r.returncode == 1
    assert "stage extra wrote undeclared file(s) b" in r.stderr
    assert "stage missing did not write declared output(s) c" in r.stderr
    assert not (ws.root / "artifacts" / "extra").exists()


# --- failures, crashes, locking ------------------------------------------------------------

FAILING = """
    import os, signal, time
    from pathlib import Path
    from pipeline import stage

    MODE = Path(__file__).with_name("mode").read_text().strip()

    @stage("base", outputs=["b.txt"])
    def base(ctx):
        (ctx.out / "b.txt").write_text("base")

    @stage("flaky", inputs=["base"], outputs=["big.bin", "done.txt"])
    def flaky(ctx):
        with open(ctx.out / "big.bin", "wb") as f:
            f.write(b"x" * 100_000)
            f.flush()
            if MODE == "raise":
                raise RuntimeError("boom in flaky")
            if MODE == "kill":
                os.kill(os.getpid(), signal.SIGKILL)
            if MODE == "hang":
                Path(ctx.root, "started").write_text("1")
                time.sleep(60)
        (ctx.out / "done.txt").write_text("ok")

    @stage("after", inputs=["flaky"], outputs=["a.txt"])
    def after(ctx):
        (ctx.out / "a.txt").write_text("after")

    @stage("independent", outputs=["i.txt"])
    def independent(ctx):
        time.sleep(0.5)
        (ctx.out / "i.txt").write_text("i")
"""


@pytest.fixture
def failing(empty_ws):
    ws = empty_ws
    ws.write("toy/f.py", FAILING)
    ws.write("toy/mode", "ok")
    ws.write("toy/registry.py", "import toy.f  # noqa\n")
    ws.params("")
    return ws


def _snapshot(ws):
    art = ws.root / "artifacts"
    lock = (art / "mfm.lock").read_text() if (art / "mfm.lock").exists() else None
    cache = sorted(p.name for p in (art / "cache").iterdir()) if (art / "cache").exists() else []
    return lock, cache


@pytest.mark.parametrize("mode", ["raise", "kill"])
def test_failing_stage_leaves_nothing_and_next_run_completes(failing, mode):
    ws = failing
    ws.mfm("run", "base")
    lock0, cache0 = _snapshot(ws)
    ws.write("toy/mode", mode)
    r = ws.mfm("run", "--jobs", "1", check=False)  # `independent` would run beside it
    assert r.returncode == 1
    assert "stage flaky failed" in r.stderr and "flaky.log" in r.stderr
    if mode == "raise":
        assert "RuntimeError: boom in flaky" in r.stderr
        assert "boom in flaky" in (ws.root / "artifacts/logs/flaky.log").read_text()
    else:
        assert "killed by signal 9" in r.stderr
    assert not (ws.root / "artifacts" / "flaky").exists()
    assert not (ws.root / "artifacts" / "after").exists()
    lock1, cache1 = _snapshot(ws)
    assert cache1 == cache0 and lock1 == lock0  # no half-written entry, lock untouched
    assert not any((ws.root / "artifacts" / "tmp").glob("flaky*"))
    ws.write("toy/mode", "ok")
    ws.mfm("run")
    assert ws.out("after", "a.txt").read_text() == "after"


def test_sigkill_of_the_whole_run_mid_write(failing):
    ws = failing
    ws.mfm("run", "base")
    lock0, cache0 = _snapshot(ws)
    ws.write("toy/mode", "hang")
    p = ws.popen("run", "flaky")
    deadline = time.time() + 30
    while not (ws.root / "started").exists():
        assert time.time() < deadline and p.poll() is None
        time.sleep(0.05)
    os.killpg(p.pid, signal.SIGKILL)  # the engine and its stage process
    p.wait()
    assert _snapshot(ws) == (lock0, cache0)
    assert not (ws.root / "artifacts" / "flaky").exists()
    ws.write("toy/mode", "ok")
    r = ws.mfm("run")
    assert "flaky" in r.stdout and ws.out("after", "a.txt").read_text() == "after"
    assert not (ws.root / "artifacts" / "tmp").exists() or not any(
        (ws.root / "artifacts" / "tmp").iterdir())


def test_failure_stops_dependents_keep_going_finishes_independent(failing):
    ws = failing
    ws.write("toy/mode", "raise")
    r = ws.mfm("run", "--keep-going", check=False)
    assert r.returncode == 1
    assert ws.out("independent", "i.txt").read_text() == "i"
    assert "after" in r.stdout and "skipped" in r.stdout
    assert not (ws.root / "artifacts" / "after").exists()


def test_second_concurrent_run_is_refused(failing):
    ws = failing
    ws.write("toy/mode", "hang")
    p = ws.popen("run", "flaky")
    try:
        deadline = time.time() + 30
        while not (ws.root / "started").exists():
            assert time.time() < deadline and p.poll() is None
            time.sleep(0.05)
        t = time.perf_counter()
        r = ws.mfm("run", "independent", check=False)
        assert time.perf_counter() - t < 10  # refused at once, not queued
        assert r.returncode == 2
        assert "another mfm run holds" in r.stderr and f"pid {p.pid}" in r.stderr
    finally:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()


# --- parallelism ---------------------------------------------------------------------------

SLOW = """
    import time
    from pipeline import stage

    for _name in ("slow_a", "slow_b"):
        def _make(name):
            @stage(name, outputs=["out.txt"])
            def body(ctx):
                t0 = time.time()
                time.sleep(1.5)
                (ctx.out / "out.txt").write_text(name)
                with open(ctx.root / "spans", "a") as f:
                    f.write(f"{t0} {time.time()}\\n")
            return body
        _make(_name)

    @stage("join", inputs=["slow_a", "slow_b"], outputs=["j.txt"])
    def join(ctx):
        (ctx.out / "j.txt").write_text(ctx.input("slow_a", "out.txt").read_text()
                                       + ctx.input("slow_b", "out.txt").read_text())
"""


def test_jobs_2_runs_independent_stages_concurrently(empty_ws, tmp_path):
    from conftest import toy_workspace

    results = {}
    for jobs in (1, 2):
        ws = toy_workspace(tmp_path / f"ws{jobs}", "slow", SLOW)
        ws.mfm("run", "--jobs", str(jobs))
        spans = sorted(tuple(map(float, line.split()))
                       for line in (ws.root / "spans").read_text().splitlines())
        overlap = spans[0][1] > spans[1][0]
        results[jobs] = (overlap, {n: e["outputs"] for n, e in ws.lock()["stages"].items()})
    assert results[2][0], "with --jobs 2 the two slow stages did not overlap"
    assert not results[1][0]
    assert results[1][1] == results[2][1]  # same outputs, byte for byte


# --- recording stages ----------------------------------------------------------------------



@pytest.fixture
def rec(ws):
    ws.write("toy/rec.py", RECORDING)
    ws.write("toy/registry.py", "import toy.rec  # noqa\n")
    ws.params("rec.n = 1\n")
    return ws


def test_recording_stage_is_frozen_once_present(rec):
    ws = rec
    ws.mfm("run")
    raw = ws.root / "data_raw" / "sim" / "session.txt"
    assert raw.read_text() == "recorded 1" and ws.count("record") == 1
    ws.params("rec.n = 2\n")  # would change the recording: but raw data is never overwritten
    r = ws.mfm("run")
    assert ws.count("record") == 1 and raw.read_text() == "recorded 1"
    assert "frozen" in r.stdout
    st = ws.mfm("status")
    assert "recorded with other code or params; frozen" in st.stdout
    ws.mfm("run", "--force")  # --force without naming the recording stage leaves it alone
    assert ws.count("record") == 1 and raw.read_text() == "recorded 1"


def test_recording_force_named_keeps_the_old_data(rec):
    ws = rec
    ws.mfm("run")
    ws.params("rec.n = 2\n")
    ws.mfm("run", "record", "--force")
    raw = ws.root / "data_raw" / "sim" / "session.txt"
    assert raw.read_text() == "recorded 2" and ws.count("record") == 2
    kept = list((ws.root / "data_raw" / ".superseded").rglob("session.txt"))
    assert [k.read_text() for k in kept] == ["recorded 1"]
    before = ws.count("use")
    ws.mfm("run")
    assert ws.count("use") == before + 1  # the new raw data flows downstream


def test_recording_writes_only_missing_outputs(rec):
    ws = rec
    ws.mfm("run")
    raw = ws.root / "data_raw" / "sim" / "session.txt"
    raw.write_text("real robot log")  # a lab drops its own log in place
    os.remove(ws.root / "data_raw" / "sim" / "more" / "a.txt")
    ws.mfm("run")
    assert raw.read_text() == "real robot log"  # never overwritten
    assert (ws.root / "data_raw" / "sim" / "more" / "a.txt").exists()  # the missing one recorded
    assert ws.out("use", "u.txt").read_text() == "real robot log"


def test_external_raw_data_is_taken_as_given(rec):
    ws = rec
    (ws.root / "data_raw" / "sim" / "more").mkdir(parents=True)
    (ws.root / "data_raw" / "sim" / "session.txt").write_text("lab log")
    (ws.root / "data_raw" / "sim" / "more" / "x").write_text("x")
    ws.mfm("run")
    assert ws.count("record") == 0
    assert ws.out("use", "u.txt").read_text() == "lab log"
    assert "raw data not recorded by this pipeline" in ws.mfm("status").stdout


# --- helpers ---------------------------------------------------------------------------------


def TOY_PARAMS_WITH(**changes):
    from conftest import TOY_PARAMS

    text = TOY_PARAMS
    repl = {"offset": ("offset = 1", "offset = {}"), "n": ("n = 3", "n = {}"),
            "unrelated": ("unrelated = 5", "unrelated = {}")}
    for k, v in changes.items():
        old, new = repl[k]
        text = text.replace(old, new.format(v))
    return text


def test_code_version_dep_makes_a_stage_stale_after_a_commit(empty_ws):
    """A stage that states the code version (the report) declares deps=["code:version"]: it is
    up to date until the next commit, then stale with the two versions named, and its rerun
    states the new one; a stage without the dep is untouched."""
    import subprocess

    ws = empty_ws
    ws.write("toy/s.py", """
        from pathlib import Path

        from pipeline import stage
        from pipeline.hashing import CODE_VERSION, code_version

        @stage("stamp", deps=[CODE_VERSION], outputs=["v"])
        def stamp(ctx):
            (ctx.out / "v").write_text(code_version(Path(__file__).resolve().parent))

        @stage("plain", outputs=["p"])
        def plain(ctx):
            (ctx.out / "p").write_text("p")
    """)
    ws.write("toy/registry.py", "import toy.s  # noqa\n")
    ws.params("")
    ws.write(".gitignore", "artifacts/\ncounts/\n__pycache__/\n")

    def git(*args):
        return subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args],
                              cwd=ws.root, check=True, capture_output=True, text=True).stdout

    git("init", "-q")
    git("add", "-A")
    git("commit", "-q", "-m", "one")
    first = git("rev-parse", "--short", "HEAD").strip()
    ws.mfm("run")
    assert ws.out("stamp", "v").read_text() == first
    assert ws.mfm("status").returncode == 0
    ws.write("notes.txt", "x")
    git("add", "notes.txt")
    git("commit", "-q", "-m", "two")
    second = git("describe", "--always", "--dirty", "--tags").strip()
    st = ws.mfm("status", check=False)
    assert st.returncode == 1
    assert f"stamp: code version {first}" in st.stdout and f"-> {second}" in st.stdout
    assert "plain" not in st.stdout   # status lists the stale stages only
    ws.mfm("run")
    assert ws.out("stamp", "v").read_text() == second


PROVENANCE_STAGE = """
    import json
    from pipeline import stage

    @stage("prov", inputs=["total", "side"], outputs=["upstream.json"])
    def prov(ctx):
        rec = {n: {k: (ctx.upstream[n] or {}).get(k) for k in ("key", "outputs_hash")}
               for n in ("total", "side")}
        (ctx.out / "upstream.json").write_text(json.dumps(rec, sort_keys=True))
"""


def test_a_stage_is_told_its_inputs_keys_and_hashes_and_verify_replays_them(ws):
    """ctx.upstream: each declared input's key and outputs' hash as this run's lock records
    them; `mfm verify` reruns the stage with the verified run's records, so it matches."""
    ws.write("toy/prov.py", PROVENANCE_STAGE)
    ws.write("toy/registry.py", "import toy.gen, toy.square, toy.total, toy.side, toy.prov\n")
    ws.mfm("run")
    lock = ws.lock()["stages"]
    got = json.loads(ws.out("prov", "upstream.json").read_text())
    assert got == {n: {"key": lock[n]["key"], "outputs_hash": lock[n]["outputs_hash"]}
                   for n in ("total", "side")}
    r = ws.mfm("verify", "prov", "total")
    assert "ok    prov: 1 files identical" in r.stdout, r.stdout
    # a changed input reaches the stage through the lock of the run that changed it
    ws.mfm("run", "--set", "side.word=bye")
    got = json.loads(ws.out("prov", "upstream.json").read_text())
    assert got["side"]["key"] == ws.lock()["stages"]["side"]["key"] != lock["side"]["key"]


def test_a_param_declared_for_one_variant_reruns_only_that_one(tmp_path):
    """``params=["KEY@ITEM"]``: only that variant declares KEY (the cleat's table is not the
    post recording's): changing it reruns that variant alone."""
    ws = Workspace(tmp_path / "ws")
    ws.write("toy/common.py", TOY["toy/common.py"])
    ws.write("toy/var.py", """
        from pipeline import stage
        from toy.common import bump

        @stage("var", foreach=["p", "q"], params=["shared.n", "only.x@q"], outputs=["v.txt"])
        def var(ctx):
            bump(ctx)
            (ctx.out / "v.txt").write_text(str(sorted(ctx.params)))
    """)
    ws.write("toy/registry.py", "import toy.var  # noqa\n")
    ws.params("[shared]\nn = 1\n[only]\nx = 1\n")
    ws.mfm("run")
    assert "only.x" not in ws.out("var@p", "v.txt").read_text()
    assert "only.x" in ws.out("var@q", "v.txt").read_text()
    ws.params("[shared]\nn = 1\n[only]\nx = 2\n")
    ws.mfm("run")
    assert ws.counts("var@p", "var@q") == {"var@p": 1, "var@q": 2}


def test_configure_torch_is_deterministic_without_the_nan_fill():
    """A stage's torch (ctx.torch, and a worker's configure_torch): deterministic algorithms
    on, their NaN fill of new tensors off (a memset of every buffer that no byte of ours
    depends on: docs/cnn.md), the thread count and the seed set. In a process of its own, so
    the suite's torch keeps its settings."""
    import subprocess
    import sys

    code = ("import sys; sys.path.insert(0, sys.argv[1])\n"
            "from pipeline.process import pin_isa; pin_isa('portable')\n"
            "from pipeline.context import configure_torch\n"
            "t = configure_torch(1, 5)\n"
            "import torch.utils.deterministic as d\n"
            "a = t.rand(3)\n"
            "t.manual_seed(5)\n"
            "print(t.are_deterministic_algorithms_enabled(), d.fill_uninitialized_memory, "
            "t.get_num_threads(), bool(t.equal(a, t.rand(3))))\n")
    out = subprocess.run([sys.executable, "-c", code, str(REPO)], capture_output=True,
                         text=True, check=True).stdout.split()
    assert out == ["True", "False", "1", "True"]
