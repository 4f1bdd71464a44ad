"""Sweeps on the engine: shared upstream computed once, seeded random, successive halving,
resuming a killed sweep, and the same results on a Dask LocalCluster."""

import os
import signal
import time

import pytest
from conftest import REPO, TOY, TOY_PARAMS, Workspace, require

SCORE = """
    import time

    from pipeline import stage
    from toy.common import bump

    @stage("score", inputs=["gen"], params=["score"], outputs=["loss.txt"])
    def score(ctx):
        bump(ctx)
        p = ctx.params.table("score")
        time.sleep(p["sleep"])
        x = int(ctx.input("gen", "x.txt").read_text())
        loss = (p["a"] - 3.0) ** 2 + (p["b"] + 1.0) ** 2 + 1.0 / p["epochs"] + 0 * x
        (ctx.out / "loss.txt").write_text(repr(loss))
        ctx.metrics({"loss": loss, "nested": {"loss": loss}})
"""

PARAMS = TOY_PARAMS + """
    [score]
    a = 0.0
    b = 0.0
    epochs = 1
    sleep = 0.0
"""

GRID = """
name = "toy-grid"
target = "score"
strategy = "grid"
parallel = 2
objective = { stage = "score", metric = "nested.loss", goal = "min" }
[space]
"score.a" = { choices = [1.0, 3.0, 5.0] }
"score.b" = { range = [-1.0, 1.0], points = 2 }
"""


@pytest.fixture
def sws(tmp_path):
    w = Workspace(tmp_path / "ws")
    for rel, text in TOY.items():
        w.write(rel, text)
    w.write("toy/score.py", SCORE)
    w.write("toy/registry.py", "import toy.gen, toy.square, toy.total, toy.side, toy.score"
                               "  # noqa: F401\n")
    w.params(PARAMS)
    return w


def _results(ws, name):
    import pyarrow.parquet as pq

    rows = pq.read_table(ws.root / "artifacts" / "sweeps" / name / "results.parquet").to_pylist()
    return sorted(rows, key=lambda r: r["variant"])


def test_grid_computes_each_variant_once_and_the_shared_upstream_once(sws):
    sws.write("grid.toml", GRID)
    r = sws.mfm("sweep", "grid.toml", timeout=300)
    rows = _results(sws, "toy-grid")
    assert len(rows) == 6 and all(row["status"] == "ok" for row in rows)
    assert sws.count("score") == 6
    assert sws.count("gen") == 1                      # shared through the run-cache
    best = min(rows, key=lambda row: row["objective"])
    assert (best["score.a"], best["score.b"]) == (3.0, -1.0)
    assert "Best:" in r.stderr + (sws.root / "artifacts/sweeps/toy-grid/results.md").read_text()
    shown = sws.mfm("sweep", "--show", "toy-grid")
    assert "| variant |" in shown.stdout and best["variant"] in shown.stdout
    # the workspace's own run is untouched by the sweep
    assert not (sws.root / "artifacts" / "mfm.lock").exists()
    # running it again computes nothing
    sws.mfm("sweep", "grid.toml")
    assert sws.count("score") == 6 and sws.count("gen") == 1


def test_random_with_the_same_seed_picks_the_same_variants(sws, tmp_path):
    spec = """
name = "toy-random-{n}"
target = "score"
strategy = "random"
samples = 5
seed = 7
objective = {{ stage = "score", metric = "loss" }}
[space]
"score.a" = {{ range = [0.0, 6.0] }}
"score.b" = {{ log_range = [0.01, 10.0] }}
"""
    sws.write("r1.toml", spec.format(n=1))
    sws.write("r2.toml", spec.format(n=2))
    sws.mfm("sweep", "r1.toml", timeout=300)
    sws.mfm("sweep", "r2.toml", timeout=300)
    a, b = _results(sws, "toy-random-1"), _results(sws, "toy-random-2")
    assert [r["variant"] for r in a] == [r["variant"] for r in b]
    assert len({(r["score.a"], r["score.b"]) for r in a}) == 5
    assert sws.count("score") == 5                     # the second sweep restored every variant


def test_successive_halving_keeps_the_best_of_a_known_optimum(sws):
    sws.write("h.toml", """
name = "toy-halving"
target = "score"
strategy = "halving"
samples = 8
seed = 1
objective = { stage = "score", metric = "loss", goal = "min" }
[space]
"score.a" = { choices = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0] }
[halving]
budget = "score.epochs"
min = 1
max = 8
eta = 2
""")
    sws.mfm("sweep", "h.toml", timeout=300)
    rows = _results(sws, "toy-halving")
    rungs = {}
    for r in rows:
        rungs.setdefault(r["rung"], []).append(r)
    assert [len(rungs[k]) for k in sorted(rungs)] == [8, 4, 2, 1]
    assert [rungs[k][0]["budget"] for k in sorted(rungs)] == [1, 2, 4, 8]
    (final,) = rungs[max(rungs)]
    assert final["score.a"] == 3.0


def test_a_killed_sweep_resumes_without_recomputing_finished_variants(sws):
    sws.write("slow.toml", GRID.replace('name = "toy-grid"', 'name = "toy-slow"')
              .replace("parallel = 2", 'parallel = 1\nset = { "score.sleep" = 0.6 }'))
    p = sws.popen("sweep", "slow.toml")
    deadline = time.time() + 120
    results = sws.root / "artifacts" / "sweeps" / "toy-slow" / "results.parquet"
    while time.time() < deadline:
        if results.exists() and len(_results(sws, "toy-slow")) >= 2:
            break
        time.sleep(0.1)
    os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    finished = len(_results(sws, "toy-slow"))
    assert 2 <= finished < 6
    ran_before = sws.count("score")
    sws.mfm("sweep", "slow.toml", timeout=300)
    assert len(_results(sws, "toy-slow")) == 6
    # finished variants are not recomputed; at most the one in flight when killed reruns
    assert sws.count("score") <= ran_before + (6 - finished)
    assert sws.count("score") >= 6


def test_the_same_sweep_on_a_dask_local_cluster_gives_the_same_results(sws):
    distributed = require("distributed")
    sws.write("grid.toml", GRID)
    sws.mfm("sweep", "grid.toml", timeout=300)
    local = {r["variant"]: r["objective"] for r in _results(sws, "toy-grid")}
    sws.write("grid2.toml", GRID.replace('name = "toy-grid"', 'name = "toy-grid-dask"'))
    import shutil

    shutil.rmtree(sws.root / "artifacts" / "cache")      # compute everything again on Dask
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       dashboard_address=None)
    try:
        sws.mfm("sweep", "grid2.toml", "--executor", f"dask://{cluster.scheduler_address}",
                timeout=300)
    finally:
        cluster.close()
    dask = {r["variant"]: r["objective"] for r in _results(sws, "toy-grid-dask")}
    assert dask == local


def test_every_shipped_sweep_loads_and_sweeps_keys_params_toml_has():
    """sweeps/*.toml: each spec parses, and every swept or fixed key names a param of the
    project's params.toml (a renamed param would otherwise fail only hours into a sweep)."""
    import tomllib

    from pipeline.sweep import Spec

    params = tomllib.loads((REPO / "params.toml").read_text())

    def has(key: str) -> bool:
        node = params
        for part in key.split("."):
            if not isinstance(node, dict) or part not in node:
                return False
            node = node[part]
        return True

    specs = sorted((REPO / "sweeps").glob("*.toml"))
    assert len(specs) >= 4
    for path in specs:
        spec = Spec.load(path)
        keys = [d.key for d in spec.space] + list(spec.fixed)
        assert all(has(k) for k in keys), (path.name, [k for k in keys if not has(k)])
        assert spec.points(), path.name
    grid = Spec.load(REPO / "sweeps" / "sensor-nonidealities.toml").points()
    assert len(grid) == 4 and {"tactile.sensor.drift_counts": 0.0,
                               "tactile.sensor.pressure_coupling_counts_per_n": 0.0} in grid
