"""The run-cache as a store: objects stored once, gc, push/pull to a folder, corrupt objects
refused; the command line lists the workspace's own commands."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from conftest import RECORDING, TOY_PARAMS, Workspace, toy

ALL = ["gen", "square@p", "square@q", "total", "side"]


def objects(ws: Workspace) -> list[Path]:
    return sorted((ws.root / "artifacts/cache/objects").glob("*/*"))


def test_identical_files_are_stored_once(tmp_path):
    ws = toy(tmp_path / "ws")
    ws.mfm("run")
    # square@p and square@q differ; gen's x.txt and side's w.txt too: one object per content
    hashes = {e["hash"] for st in ws.lock()["stages"].values() for e in st["outputs"].values()}
    assert {p.name for p in objects(ws)} == hashes
    ws.params(TOY_PARAMS.replace('word = "hello"', 'word = "3"'))   # side now writes "3" ...
    ws.mfm("run", "side")
    w = ws.out("side", "w.txt")
    x = ws.out("gen", "x.txt")
    assert w.read_text() == x.read_text() == "3"
    assert os.stat(w).st_ino == os.stat(x).st_ino     # ... the same bytes as gen's: one file
    assert ws.mfm("status").returncode == 0


def test_gc_drops_what_no_lock_references(tmp_path):
    ws = toy(tmp_path / "ws")
    ws.mfm("run")
    ws.params(TOY_PARAMS.replace("n = 3", "n = 4"))
    ws.mfm("run")                                   # the n = 3 entries are now unreferenced
    cache = ws.root / "artifacts/cache"
    before = sorted(p.name for p in cache.glob("*.json"))
    dry = ws.mfm("gc", "--dry-run")
    assert "would remove 4 cache entries" in dry.stdout
    assert sorted(p.name for p in cache.glob("*.json")) == before
    r = ws.mfm("gc")
    assert "removed 4 cache entries" in r.stdout
    assert len(list(cache.glob("*.json"))) == len(before) - 4
    keep = {e["hash"] for st in ws.lock()["stages"].values() for e in st["outputs"].values()}
    assert {p.name for p in objects(ws)} == keep
    assert ws.mfm("status").returncode == 0
    r = ws.mfm("run")
    assert ws.counts(*ALL) == {"gen": 2, "square@p": 2, "square@q": 2, "total": 2, "side": 1}
    assert "up to date" in r.stdout


def test_push_pull_restores_without_running(tmp_path):
    a = toy(tmp_path / "a")
    a.mfm("run")
    remote = tmp_path / "share"
    r = a.mfm("push", str(remote))
    assert "5 entries" in r.stdout
    b = toy(tmp_path / "b")
    r = b.mfm("pull", str(remote))
    assert "5 entries" in r.stdout
    r = b.mfm("run")
    assert b.counts(*ALL) == dict.fromkeys(ALL, 0)      # nothing ran: all restored
    assert "restored" in r.stdout
    assert b.out("total", "sum.txt").read_text() == a.out("total", "sum.txt").read_text()
    assert "0 objects sent" in a.mfm("push", str(remote)).stdout   # nothing new


def test_pull_refuses_a_corrupt_object(tmp_path):
    a = toy(tmp_path / "a")
    a.mfm("run")
    remote = tmp_path / "share"
    a.mfm("push", str(remote))
    digest = a.lock()["stages"]["total"]["outputs"]["sum.txt"]["hash"]
    obj = remote / "objects" / digest[:2] / digest
    os.chmod(obj, 0o644)
    obj.write_text("tampered")
    b = toy(tmp_path / "b")
    r = b.mfm("pull", str(remote), check=False)
    assert r.returncode == 2
    assert f"object {obj} of entry" in r.stderr and "is corrupt" in r.stderr
    assert not list((b.root / "artifacts/cache").glob(".pull-*"))
    key = a.lock()["stages"]["total"]["key"]
    assert not (b.root / "artifacts/cache" / f"{key}.json").exists()
    b.mfm("run")
    assert b.count("total") == 1 and b.count("gen") == 0   # pulled upstream, total recomputed


def test_push_pull_carries_raw_logs(tmp_path):
    a = toy(tmp_path / "a")
    a.write("toy/rec.py", RECORDING)
    a.write("toy/registry.py", "import toy.rec  # noqa\n")
    a.params("rec.n = 1\n")
    a.mfm("run")
    remote = tmp_path / "share"
    a.mfm("push", str(remote))
    b = toy(tmp_path / "b")
    shutil.copytree(a.root / "toy", b.root / "toy", dirs_exist_ok=True)
    b.params("rec.n = 1\n")
    b.mfm("pull", str(remote))
    assert (b.root / "data_raw/sim/session.txt").read_text() == "recorded 1"
    b.mfm("run")
    assert b.count("record") == 0 and b.count("use") == 0


def test_remote_must_be_a_folder(tmp_path):
    a = toy(tmp_path / "a")
    a.mfm("run")
    r = a.mfm("push", "s3://bucket/cache", check=False)
    assert r.returncode == 2 and "only a directory is supported" in r.stderr


def test_help_lists_the_workspace_commands(tmp_path):
    ws = toy(tmp_path / "ws")
    ws.write("toy/cmd.py", '''
        def main(argv):
            """Say hello to the lab."""
            return 0
    ''')
    ws.write("params.toml", (ws.root / "params.toml").read_text().replace(
        '[mfm]\n', '[mfm]\ncommands = { hello = "toy.cmd:main" }\n'))
    r = ws.mfm("--help")
    assert "gc" in r.stdout and "push" in r.stdout and "pull" in r.stdout
    assert "hello     Say hello to the lab." in r.stdout


def test_gc_links_entries_from_before_the_object_store(tmp_path):
    ws = toy(tmp_path / "ws")
    ws.mfm("run")
    cache = ws.root / "artifacts/cache"
    shutil.rmtree(cache / "objects")          # as a cache written before the object store
    x = ws.out("gen", "x.txt")
    assert os.stat(x).st_nlink == 1
    total = ws.out("total", "sum.txt")
    os.chmod(total, 0o644)
    total.write_text("tampered")              # a damaged entry must not become an object
    r = ws.mfm("gc")
    assert "5 kept entries share the object store" in r.stdout
    assert os.stat(x).st_nlink == 2
    digest = ws.lock()["stages"]["total"]["outputs"]["sum.txt"]["hash"]
    assert not (cache / "objects" / digest[:2] / digest).exists()
    r = ws.mfm("run")
    assert ws.count("total") == 2 and ws.count("gen") == 1   # only the damaged stage reruns
