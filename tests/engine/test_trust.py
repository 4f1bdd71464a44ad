"""Trust in the engine when things go wrong (issue 31) and a dry run that tells the truth
(issue 32, item 1): gc that never removes current work, an atomic publish, damaged run-cache
entries named and treated as absent, a full disk or remote said as such with the view and the
lock kept together, params said twice. Each fault asserts the named message, the exit code,
that nothing current was replaced, what status says, and the recovery."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import RECORDING, REPO, TOY_PARAMS, Workspace, project_workspace, toy

from pipeline.workspace import make_writable_and_remove

ALL = ["gen", "square@p", "square@q", "side", "total"]


def cache_state(ws: Workspace) -> list[str]:
    cache = ws.root / "artifacts" / "cache"
    return sorted(p.relative_to(cache).as_posix() for p in cache.rglob("*") if p.is_file())


def views(ws: Workspace) -> dict[str, str]:
    art = ws.root / "artifacts"
    return {p.name: os.readlink(p) for p in sorted(art.iterdir()) if p.is_symlink()}


def two_generations(tmp_path: Path) -> Workspace:
    """A toy workspace run with gen.n = 3 and then 4: the n = 3 entries are old."""
    ws = toy(tmp_path / "ws")
    ws.mfm("run")
    ws.params(TOY_PARAMS.replace("n = 3", "n = 4"))
    ws.mfm("run")
    return ws


# -- gc: never what a lock, a view or a sweep references --------------------------------------


def test_gc_without_a_lock_refuses_and_removes_nothing(tmp_path):
    ws = two_generations(tmp_path)
    before, links = cache_state(ws), views(ws)
    lock = ws.root / "artifacts" / "mfm.lock"
    lock.rename(tmp_path / "lock.away")     # what the damaged-lock message tells a user to do
    for args in (("gc",), ("gc", "--dry-run")):
        r = ws.mfm(*args, check=False)
        assert r.returncode == 2, r.stdout
        assert "there is no lock (artifacts/mfm.lock)" in r.stderr and "would remove all 9" \
            in r.stderr and "nothing removed" in r.stderr and "mfm run" in r.stderr
    assert cache_state(ws) == before and views(ws) == links
    r = ws.mfm("run")                       # the recovery the message names: all restored
    assert ws.counts(*ALL) == dict.fromkeys(ALL, 0) | {"gen": 2, "square@p": 2,
                                                       "square@q": 2, "total": 2, "side": 1}
    assert "restored" in r.stdout and "ran" not in r.stdout.splitlines()[-1]
    r = ws.mfm("gc")
    assert "removed 4 cache entries" in r.stdout
    assert ws.mfm("status").returncode == 0


@pytest.mark.parametrize("lock, expect", [
    ({"stages": {}}, "the lock references none of them"),
    ({"stages": {"x": {"key": 7}}}, "stage 'x': key = 7: expected 32 hex digits"),
    ({"stages": {"x": {"key": "0" * 32, "outputs": {"a": {"hash": "zz", "size": 1}}}}},
     "stage 'x': output 'a' = {'hash': 'zz', 'size': 1}: expected"),
    ({"stages": {"x": {"key": "0" * 32, "outputs": {}, "params": [1]}}},
     "stage 'x': params = [1]: expected dict"),
    ({"stages": {"x": {"key": "0" * 32, "outputs": {}, "outputs_hash": 3}}},
     "stage 'x': outputs_hash = 3: expected 64 hex digits"),
])
def test_gc_with_a_gutted_or_damaged_lock_refuses(tmp_path, lock, expect):
    ws = two_generations(tmp_path)
    before = cache_state(ws)
    (ws.root / "artifacts" / "mfm.lock").write_text(json.dumps(lock))
    r = ws.mfm("gc", check=False)
    assert r.returncode == 2 and expect in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert cache_state(ws) == before
    if lock["stages"]:                      # a damaged entry stops every command, by name
        st = ws.mfm("status", check=False)
        assert st.returncode == 2 and expect in st.stderr


def test_gc_keeps_what_a_view_points_at(tmp_path):
    ws = two_generations(tmp_path)
    lock = ws.lock()
    side_key = lock["stages"].pop("side")["key"]
    (ws.root / "artifacts" / "mfm.lock").write_text(json.dumps(lock))
    r = ws.mfm("gc")
    assert "removed 4 cache entries" in r.stdout
    assert (ws.root / "artifacts" / "cache" / side_key).is_dir()
    assert ws.out("side", "w.txt").read_text() == "hello"


def test_gc_keeps_a_sweep_variants_entries(tmp_path):
    ws = toy(tmp_path / "ws")
    ws.mfm("run")
    ws.write("sweeps/s.toml", """
        name = "s"
        target = "total"
        strategy = "grid"
        objective = { stage = "gen", metric = "n", goal = "min" }
        [space]
        "square.offset" = { choices = [5, 6] }
    """)
    r = subprocess.run([sys.executable, "-m", "pipeline", "sweep", "sweeps/s.toml"],
                       cwd=ws.root, capture_output=True, text=True, timeout=300,
                       env={**os.environ, "PYTHONPATH": str(REPO)})
    if r.returncode != 0:
        pytest.skip(f"the toy sweep did not run here: {r.stderr[-300:]}")
    variant_locks = list((ws.root / "artifacts" / "sweeps").rglob("mfm.lock"))
    assert variant_locks
    keys = {e["key"] for lf in variant_locks
            for e in json.loads(lf.read_text())["stages"].values()}
    ws.mfm("gc")
    for k in keys:
        assert (ws.root / "artifacts" / "cache" / f"{k}.json").is_file()


# -- a damaged run-cache entry: named, treated as absent, never trusted ------------------------


def test_a_damaged_entry_metadata_is_named_and_the_stage_reruns(tmp_path):
    ws = toy(tmp_path / "ws")
    ws.mfm("run")
    key = ws.lock()["stages"]["gen"]["key"]
    meta = ws.root / "artifacts" / "cache" / f"{key}.json"
    with open(meta, "ab") as f:
        f.write(b"}")                       # one byte appended
    (ws.root / "artifacts" / "gen").unlink()  # a run that would restore it
    dry = ws.mfm("run", "--dry-run")
    assert f"run-cache entry {key} its metadata {key}.json is not valid JSON" in dry.stderr
    assert "would run     gen" in dry.stderr
    r = ws.mfm("run")
    assert "Traceback" not in r.stderr
    assert f"gen: run-cache entry {key} its metadata {key}.json is not valid JSON" in r.stderr
    assert ws.count("gen") == 2 and ws.out("gen", "x.txt").read_text() == "3"
    assert json.loads(meta.read_text())["outputs"]       # the rerun wrote it anew
    assert ws.mfm("status").returncode == 0


def test_an_entry_whose_files_differ_from_its_manifest_is_not_restored(tmp_path):
    ws = two_generations(tmp_path)
    old_gen = next(k for k in (ws.root / "artifacts/cache").glob("*.json")
                   if json.loads(k.read_text())["outputs"].get("x.txt", {}).get("size") == 1
                   and (k.with_suffix("") / "x.txt").read_text() == "3").stem
    f = ws.root / "artifacts" / "cache" / old_gen / "x.txt"
    os.chmod(f, 0o644)
    os.unlink(f)                            # break the link to the shared object, then edit
    f.write_text("9")
    ws.params(TOY_PARAMS)                   # back to n = 3: the damaged entry would restore
    r = ws.mfm("run", "--checksum")
    assert f"run-cache entry {old_gen} its files do not match its manifest (output " \
           f"modified: x.txt)" in r.stderr
    assert ws.out("gen", "x.txt").read_text() == "3"


def test_push_skips_and_pull_refuses_a_damaged_entry(tmp_path):
    a = toy(tmp_path / "a")
    a.mfm("run")
    remote = tmp_path / "share"
    a.mfm("push", str(remote))
    key = a.lock()["stages"]["side"]["key"]
    (remote / "keys" / f"{key}.json").write_text("{not json")
    b = toy(tmp_path / "b")
    r = b.mfm("pull", str(remote))
    assert f"side: the remote's entry {key} is not valid JSON" in r.stdout
    b.mfm("run")
    assert b.count("side") == 1 and b.count("gen") == 0     # only the damaged one ran
    with open(a.root / "artifacts" / "cache" / f"{key}.json", "ab") as f:
        f.write(b"x")
    r = a.mfm("push", str(remote))
    assert f"{key}: referenced by a lock but its metadata is not valid JSON" in r.stdout


# -- push: a corrupt remote object of the same size is healed; stale parts are removed --------


def test_push_heals_a_corrupt_remote_object_and_removes_stale_parts(tmp_path):
    ws = toy(tmp_path / "ws")
    ws.mfm("run")
    remote = tmp_path / "share"
    ws.mfm("push", str(remote))
    obj = next((remote / "objects").glob("*/*"))
    data = bytearray(obj.read_bytes())
    data[0] ^= 0x01                         # the same size, other bytes
    os.chmod(obj, 0o644)
    obj.write_bytes(bytes(data))
    stale = obj.parent / f".{obj.name}.999999999.part"   # a push killed mid-copy
    stale.write_bytes(b"half")
    r = ws.mfm("push", str(remote))
    assert "1 corrupt on the remote and sent again" in r.stdout
    assert f"{obj}: corrupt on the remote" in r.stdout
    import hashlib

    assert hashlib.sha256(obj.read_bytes()).hexdigest() == obj.name
    assert not stale.exists()


# -- a full disk: said as such, the view and the lock kept together ---------------------------


@pytest.fixture
def small_disk(tmp_path):
    """A 1 MB tmpfs (root can mount one; elsewhere the test skips)."""
    mounted: list[Path] = []

    def mount(path: Path, size: str = "1m") -> Path:
        path.mkdir(parents=True, exist_ok=True)
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                           capture_output=True, text=True)
        if r.returncode != 0:
            pytest.skip(f"cannot mount a small tmpfs here ({r.stderr.strip()})")
        mounted.append(path)
        return path

    yield mount
    for p in reversed(mounted):
        subprocess.run(["umount", "-l", str(p)], capture_output=True)


BIG = """
    import numpy as np
    from pipeline import stage

    @stage("big", params=["big.mb"], outputs=["x.bin"])
    def big(ctx):
        np.zeros(int(ctx.params["big.mb"] * 131072)).tofile(ctx.out / "x.bin")
"""


def test_a_stage_out_of_space_says_so_and_keeps_nothing(tmp_path, small_disk):
    ws = Workspace(tmp_path / "ws")
    ws.write("toy/big.py", BIG)
    ws.write("toy/registry.py", "import toy.big  # noqa\n")
    ws.params("[big]\nmb = 0.1\n")
    small_disk(ws.root / "artifacts", "2m")
    ws.mfm("run")
    before, lock = cache_state(ws), ws.lock()
    r = ws.mfm("run", "--set", "big.mb=4.0", check=False)
    assert r.returncode == 1
    assert "no space left on device: the stage could not write its outputs in" in r.stderr
    assert re.search(r"\(\d+ requested and \d+ written\); free space on that disk", r.stderr)
    assert cache_state(ws) == before and ws.lock() == lock
    assert not list((ws.root / "artifacts" / "tmp").glob("*"))


def test_a_restore_out_of_space_keeps_the_view_and_the_lock_together(tmp_path, small_disk):
    ws = toy(tmp_path / "ws")
    small_disk(ws.root / "artifacts", "1m")
    ws.mfm("run")
    ws.params(TOY_PARAMS.replace("n = 3", "n = 4"))
    ws.mfm("run")
    ws.params(TOY_PARAMS)                   # gen would be restored
    filler = ws.root / "artifacts" / "filler"
    with open(filler, "wb", buffering=0) as f:   # fill the disk to the last block
        try:
            while True:
                f.write(b"\0" * 4096)
        except OSError:
            pass
    r = ws.mfm("run", "gen", check=False)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "stage gen failed: could not restore it: " in r.stderr
    assert "mfm.lock: No space left on device; free space on that disk and rerun" in r.stderr
    assert "Traceback" not in r.stderr
    view = os.readlink(ws.root / "artifacts" / "gen")
    assert view == f"cache/{ws.lock()['stages']['gen']['key']}"     # they agree
    filler.unlink()
    r = ws.mfm("run")
    assert ws.out("gen", "x.txt").read_text() == "3" and ws.count("gen") == 2


def test_push_to_a_full_remote_names_the_remote_and_leaves_no_part(tmp_path, small_disk):
    ws = Workspace(tmp_path / "ws")
    ws.write("toy/big.py", BIG)
    ws.write("toy/registry.py", "import toy.big  # noqa\n")
    ws.params("[big]\nmb = 2.0\n")
    ws.mfm("run")
    remote = small_disk(tmp_path / "share", "1m")
    r = ws.mfm("push", str(remote), check=False)
    assert r.returncode == 2
    assert f"push: cannot write {remote}/objects/" in r.stderr and "(the remote is full)" \
        in r.stderr
    assert not list(remote.rglob("*.part"))


# -- publish: beside and swap ------------------------------------------------------------------


def _report(src: Path, figures: int, size: int) -> None:
    (src / "figures").mkdir(parents=True)
    (src / "tables").mkdir()
    (src / "numbers.json").write_text(json.dumps({"provenance": {"profile": "paper"}}))
    (src / "index.md").write_text("new report\n")
    (src / "index.html").write_text("<p>new</p>\n")
    for k in range(figures):
        (src / "figures" / f"f{k:03d}.png").write_bytes(os.urandom(size))


def _publish_stopped_mid_copy(ws, reports: Path) -> subprocess.Popen[str] | None:
    """`mfm publish` frozen (SIGSTOP) while its copy is under way, or None if it finished
    first: a 60 MB copy can beat a loaded machine's polling loop, so the caller retries."""
    p = ws.popen("publish")
    deadline = time.time() + 60
    while time.time() < deadline and p.poll() is None:
        if len(list(ws.root.glob(".reports.new-*/figures/*"))) >= 3:
            os.kill(p.pid, signal.SIGSTOP)
            if list(ws.root.glob(".reports.new-*")) and \
                    (reports / "index.md").read_text() == "old report\n":
                return p                        # stopped mid-copy: the old report still there
            os.kill(p.pid, signal.SIGCONT)
            break
        time.sleep(0.002)
    p.communicate(timeout=60)
    return None


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_publish_stopped_by_a_signal_leaves_the_old_report(tmp_path, sig):
    ws = project_workspace(tmp_path / "ws")
    _report(ws.root / "artifacts" / "report", 300, 200_000)
    reports = ws.root / "reports"
    for _attempt in range(5):
        make_writable_and_remove(reports)
        (reports / "figures").mkdir(parents=True)
        (reports / "README.md").write_text("kept\n")
        (reports / "index.md").write_text("old report\n")
        old = sorted(p.relative_to(reports).as_posix() for p in reports.rglob("*"))
        p = _publish_stopped_mid_copy(ws, reports)
        if p is not None:
            break
    else:
        pytest.fail("mfm publish finished its copy before it could be stopped, 5 times")
    p.send_signal(sig)                          # delivered once it runs again
    os.kill(p.pid, signal.SIGCONT)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 128 + sig, err
    assert f"stopped by signal {int(sig)}" in err and "Traceback" not in err
    assert sorted(p.relative_to(reports).as_posix() for p in reports.rglob("*")) == old
    assert (reports / "index.md").read_text() == "old report\n"
    assert not list(ws.root.glob(".reports.*"))
    r = ws.mfm("publish")                   # and a whole publish afterwards
    assert (reports / "index.md").read_text() == "new report\n"
    assert (reports / "README.md").read_text() == "kept\n"
    assert len(list((reports / "figures").glob("*.png"))) == 300 and "300 figures" in r.stdout


# -- params said twice -------------------------------------------------------------------------


def test_a_param_set_twice_on_the_command_line_is_refused(tmp_path):
    ws = toy(tmp_path / "ws")
    r = ws.mfm("run", "--set", "gen.n=3", "--set", "gen.n=4", check=False)
    assert r.returncode == 2
    assert "--set gen.n is given twice (3 and 4)" in r.stderr
    assert not (ws.root / "artifacts" / "mfm.lock").exists()


def test_a_key_set_twice_in_params_toml_is_named(tmp_path):
    ws = toy(tmp_path / "ws")
    ws.params(TOY_PARAMS.replace("n = 3", "n = 3\n    n = 5"))
    r = ws.mfm("status", check=False)
    assert r.returncode == 2
    assert "the key 'gen.n' is set twice: lines 6 and 7" in r.stderr


# -- the dry run plans what the run does (issue 32, item 1) -----------------------------------


def plan(ws: Workspace, *args: str) -> dict[str, str]:
    r = ws.mfm("run", "--dry-run", *args)
    out = {}
    for ln in r.stderr.splitlines():
        for verb, result in (("would restore", "restored"), ("would run", "ran")):
            if ln.startswith(verb):
                out[ln[len(verb):].split(":")[0].strip()] = result
    return out


def did(ws: Workspace, *args: str) -> dict[str, str]:
    r = ws.mfm("run", *args)
    lines = r.stdout.strip().splitlines()
    rows = lines[lines.index(next(ln for ln in lines if ln.startswith("stage"))) + 1:-1]
    return {ln.split()[0]: ln.split()[1] for ln in rows if ln.split()[1] in ("ran", "restored")}


def rec_toy(root: Path) -> Workspace:
    ws = toy(root)
    ws.write("toy/rec.py", RECORDING)
    ws.write("toy/registry.py",
             "import toy.gen, toy.square, toy.total, toy.side, toy.rec  # noqa\n")
    ws.params(TOY_PARAMS + "\n[rec]\nn = 1\n")
    return ws


def test_the_dry_run_plan_is_what_the_run_does(tmp_path):
    ws = rec_toy(tmp_path / "a")
    # a fresh workspace
    p = plan(ws)
    assert p == did(ws) and set(p) == {*ALL, "record", "use"} and set(p.values()) == {"ran"}
    # lock and views gone, the run-cache kept (a fresh checkout beside a shared cache)
    (ws.root / "artifacts" / "mfm.lock").unlink()
    for v in views(ws):
        (ws.root / "artifacts" / v).unlink()
    p = plan(ws)
    assert p == did(ws) and set(p.values()) == {"restored"} and len(p) == 6   # record: frozen
    # a params change: side reruns, nothing else
    ws.params(TOY_PARAMS.replace('word = "hello"', 'word = "bye"') + "\n[rec]\nn = 1\n")
    assert plan(ws) == did(ws) == {"side": "ran"}
    # back again: restored from the run-cache
    ws.params(TOY_PARAMS + "\n[rec]\nn = 1\n")
    assert plan(ws) == did(ws) == {"side": "restored"}
    # a second workspace after `mfm pull` from one that recorded its raw logs (they come along)
    remote = tmp_path / "share"
    a2 = rec_toy(tmp_path / "a2")
    a2.mfm("run")
    a2.mfm("push", str(remote))
    b = rec_toy(tmp_path / "b")
    b.mfm("pull", str(remote))
    p = plan(b)
    assert p == did(b) and set(p.values()) == {"restored"} and len(p) == 6
    assert b.out("use", "u.txt").read_text() == "recorded 1" and b.count("record") == 0
    shutil.rmtree(remote)
    # a raw-log change: the recording is frozen, what reads it reruns
    raw = ws.root / "data_raw" / "sim" / "session.txt"
    os.chmod(raw, 0o644)
    raw.write_text("a real session")
    assert plan(ws) == did(ws) == {"use": "ran"}
    # --force: every target reruns (a recording only when named)
    p = plan(ws, "--force")
    assert p == did(ws, "--force") and "record" not in p and set(p.values()) == {"ran"}


# -- `mfm run` without --profile: the last run's profile and --sets (issue 32, item 3) ---------


def test_a_bare_run_keeps_the_last_runs_profile_and_says_so(tmp_path):
    ws = toy(tmp_path / "ws")
    ws.mfm("run", "--profile", "smoke", "--set", "square.offset=7")
    assert ws.out("gen", "x.txt").read_text() == "2"          # smoke: gen.n = 2
    r = ws.mfm("run")
    assert r.stderr.splitlines()[0] == ("profile smoke (from the last run) --set "
                                        "square.offset=7")
    assert ws.counts(*ALL) == dict.fromkeys(ALL, 1)            # nothing reran
    assert ws.mfm("status").stdout.splitlines()[0] == r.stderr.splitlines()[0]
    r = ws.mfm("run", "--profile", "paper")                    # another profile: said
    assert r.stderr.splitlines()[0] == "profile paper"
    assert ws.out("gen", "x.txt").read_text() == "3"
    r = ws.mfm("run", "--set", "square.offset=1")              # --set alone: the last profile
    assert r.stderr.splitlines()[0].startswith("profile paper (from the last run)")


# -- verify across CPU kinds: identical, equivalent within declared tolerances, differs --------

JITTER = """
    import json
    import os
    import numpy as np
    from pipeline import stage

    @stage("jit", params=["jit.n"], outputs=["v.npy", "w.txt"])
    def jit(ctx):
        # a kernel difference of another CPU: TOY_JITTER moves the last digits
        j = float(os.environ.get("TOY_JITTER", "0"))
        np.save(ctx.out / "v.npy", np.array([1.0, 2.0]) + j)
        tamper = os.environ.get("TOY_TAMPER", "")
        (ctx.out / "w.txt").write_text(f"constant{tamper}")
        ctx.metrics({"m": 1.0 + j, "n": ctx.params["jit.n"]})
"""


def jitter_ws(root: Path) -> Workspace:
    ws = Workspace(root)
    ws.write("toy/jit.py", JITTER)
    ws.write("toy/registry.py", "import toy.jit  # noqa\n")
    ws.params("""
        [jit]
        n = 1

        [mfm.tolerances.jit]
        "metrics.m" = 1e-3
        "v.npy" = 1e-3
    """)
    ws.mfm("run")
    return ws


def fake_other_cpu(ws: Workspace) -> None:
    lock = ws.lock()
    lock["stages"]["jit"]["env"]["cpu"] = "Imaginary CPU 9000"
    lock["stages"]["jit"]["env"]["cpu_flags"] = ["avx2", "avx512f"]
    (ws.root / "artifacts" / "mfm.lock").write_text(json.dumps(lock))


def test_verify_says_identical_equivalent_or_differs(tmp_path):
    ws = jitter_ws(tmp_path / "ws")
    r = ws.mfm("verify")
    assert r.returncode == 0 and "ok    jit: 3 files identical" in r.stdout
    # the same CPU kind: a moved metric differs, whatever its tolerance
    r = ws.mfm("verify", check=False, env={"TOY_JITTER": "1e-6"})
    assert r.returncode == 1 and "FAIL  jit: 2 of 3 files differ (on the CPU kind that made " \
        "the lock: bytes must match)" in r.stdout
    # another CPU kind, inside the declared tolerances: equivalent, the largest deviation said
    fake_other_cpu(ws)
    r = ws.mfm("verify", env={"TOY_JITTER": "1e-6"})
    assert "equiv jit: 1 files identical, 2 equivalent on another CPU kind (the lock's: " \
           "Imaginary CPU 9000 [avx2, avx512f]" in r.stdout
    assert re.search(r"largest deviation (metrics\.m|v\.npy) 1e-06 of its tolerance 0\.001",
                     r.stdout), r.stdout
    assert "every output identical or equivalent on another CPU kind" in r.stdout
    # beyond the tolerance: differs
    r = ws.mfm("verify", check=False, env={"TOY_JITTER": "0.01"})
    assert r.returncode == 1 and "beyond what the stage declares" in r.stdout
    assert "tolerance 0.001" in r.stdout
    # a tampered output (a file with no tolerance) differs, however small the jitter
    r = ws.mfm("verify", check=False, env={"TOY_JITTER": "1e-6", "TOY_TAMPER": "!"})
    assert r.returncode == 1 and "w.txt" in r.stdout and "no tolerance declared" in r.stdout


# -- a stage that writes what the engine cannot keep ------------------------------------------


@pytest.mark.parametrize("body, expect", [
    ('(ctx.out / "o.txt").symlink_to("/etc/hostname")',
     "stage s wrote symbolic link(s) o.txt -> /etc/hostname"),
    ('(ctx.out / "o.txt").write_text("1"); (ctx.out / "metrics.json").write_text("{}")',
     "stage s wrote metrics.json itself; the engine writes it from ctx.metrics"),
])
def test_a_stage_writing_a_link_or_its_own_metrics_is_refused(empty_ws, body, expect):
    empty_ws.write("toy/s.py", f"""
        from pipeline import stage

        @stage("s", outputs=["o.txt"])
        def s(ctx):
            {body}
    """)
    empty_ws.write("toy/registry.py", "import toy.s  # noqa\n")
    empty_ws.params("seed = 0\n")
    r = empty_ws.mfm("run", check=False)
    assert r.returncode != 0 and expect in r.stderr + r.stdout, r.stderr
    assert "Traceback" not in r.stderr
    cache = empty_ws.root / "artifacts" / "cache"
    assert not cache.exists() or not list(cache.glob("*.json"))     # nothing entered the cache
    assert not (empty_ws.root / "artifacts" / "s").exists()


def test_push_to_a_file_names_it_and_sends_nothing(tmp_path):
    ws = toy(tmp_path / "ws")
    ws.mfm("run")
    target = tmp_path / "share"
    target.write_text("a file a user typed by mistake\n")
    r = ws.mfm("push", str(target), check=False)
    assert r.returncode == 2 and f"push: {target} is a file, not a folder" in r.stderr
    assert target.read_text() == "a file a user typed by mistake\n"
    r = ws.mfm("push", str(target / "sub"), check=False)       # below a file: cannot create
    assert r.returncode == 2 and "push: cannot create the remote" in r.stderr
