"""The run's core budget (pipeline/jobserver.py): stage processes and their ctx.map items share
``--jobs`` tokens; never more compute at once than the budget, a map's spare token goes back,
a killed run leaves nothing running and nothing kept, and the outputs do not depend on it."""

from __future__ import annotations

import os
import signal
import sys
import time

import pytest
from conftest import SLOW, Workspace, all_gone, toy_workspace

from pipeline.jobserver import Jobserver, Tokens


def test_tokens_are_counted_by_slot_and_reclaimed():
    js = Jobserver(3)
    assert js.take(0) and js.take(1) and js.take(1)
    assert not js.take(2), "a fourth token out of three"
    assert (js.free, js.held(0), js.held(1)) == (0, 1, 2)
    js.give(1)
    assert js.free == 1 and js.held(1) == 1
    js.give(0, 5)                      # never more than the slot holds
    assert js.free == 2 and js.held(0) == 0
    assert js.reclaim(1) == 1 and js.free == 3
    with pytest.raises(ValueError, match="at least one token"):
        Jobserver(0)


def test_tokens_across_forked_processes_never_exceed_the_budget():
    """Many processes racing for two tokens: the shared count is never overdrawn."""
    import multiprocessing

    js = Jobserver(2)
    ctx = multiprocessing.get_context("fork")
    peak = ctx.Value("i", 0)
    now = ctx.Value("i", 0)

    def worker(slot: int) -> None:
        t = Tokens(js, slot)
        for _ in range(200):
            if t.take():
                with now.get_lock():
                    now.value += 1
                    peak.value = max(peak.value, now.value)
                with now.get_lock():
                    now.value -= 1
                t.give()

    procs = [ctx.Process(target=worker, args=(s % 2,)) for s in range(6)]
    for p in procs:
        p.start()
    for p in procs:
        p.join()
    assert peak.value <= 2 and js.free == 2


#: Every compute section (a stage body outside its map, a map item) appends its span to
#: spans/<pid>-<n>: the tests count how many computed at once.
BUDGET_STAGES = """
    import os, time
    from pathlib import Path
    from pipeline import stage

    def busy(label, seconds):
        t0 = time.time()
        time.sleep(seconds)
        d = Path(os.environ["MFM_SPANS"])
        (d / f"{label}-{os.getpid()}-{t0}").write_text(f"{t0} {time.time()} {label}")

    def item(x):
        busy(f"item{x[0]}", x[1])
        return x[0] * 10

    def mapper(name, n, seconds, inputs=()):
        @stage(name, inputs=list(inputs), outputs=["r.txt"])
        def body(ctx):
            got = ctx.map(item, [(i, seconds) for i in range(n)])
            (ctx.out / "r.txt").write_text(" ".join(map(str, got)))

    def plain(name, seconds, inputs=()):
        @stage(name, inputs=list(inputs), outputs=["r.txt"])
        def body(ctx):
            busy(name, seconds)
            (ctx.out / "r.txt").write_text(name)

    mapper("a_folds", 3, 0.4)
    mapper("b_folds", 4, 0.25)
    plain("c_quick", 0.15)
    plain("d_after_c", 0.3, inputs=["c_quick"])
    mapper("e_after_a", 2, 0.2, inputs=["a_folds"])
"""


def _spans(d) -> list[tuple[float, float, str]]:
    out = []
    for p in d.iterdir():
        t0, t1, label = p.read_text().split()
        out.append((float(t0), float(t1), label))
    return sorted(out)


def _peak(spans) -> int:
    events = sorted([(t0, 1) for t0, _, _ in spans] + [(t1, -1) for _, t1, _ in spans],
                    key=lambda e: (e[0], e[1]))   # an end before a start at the same instant
    now = peak = 0
    for _, step in events:
        now += step
        peak = max(peak, now)
    return peak


def _run(tmp_path, name: str, jobs: int):
    ws = toy_workspace(tmp_path / name, "js", BUDGET_STAGES)
    spans = tmp_path / f"{name}-spans"
    spans.mkdir()
    ws.mfm("run", "--jobs", str(jobs), "--workers", "4", env={"MFM_SPANS": str(spans)})
    return ws, _spans(spans)


@pytest.mark.parametrize("jobs", [1, 2, 3])
def test_stages_and_their_maps_never_compute_more_than_the_budget(tmp_path, jobs):
    ws, spans = _run(tmp_path, f"ws{jobs}", jobs)
    assert len(spans) == 3 + 4 + 1 + 1 + 2
    assert _peak(spans) <= jobs, f"{_peak(spans)} computing at once with --jobs {jobs}"
    if jobs > 1:   # the tokens reach the maps: some map ran items side by side
        assert _peak([s for s in spans if s[2].startswith("item")]) >= 2
    assert ws.out("b_folds", "r.txt").read_text() == "0 10 20 30"


def test_the_outputs_do_not_depend_on_the_budget(tmp_path):
    locks = {}
    for jobs in (1, 3):
        ws, _ = _run(tmp_path, f"b{jobs}", jobs)
        locks[jobs] = {n: e["outputs"] for n, e in ws.lock()["stages"].items()}
    assert locks[1] == locks[3]


def test_a_map_takes_a_token_per_item_in_flight_and_gives_back_the_spare_one(tmp_path,
                                                                          monkeypatch):
    """Three items on two tokens: the map runs two at once on its stage's token and one it
    takes, and while the last item runs alone that second token is back in the pool (for the
    next ready stage: before the jobserver that core idled until the map ended)."""
    import logging
    import threading

    from pipeline.context import Context

    (tmp_path / "jsitems.py").write_text(
        "import time\n\ndef nap(s):\n    time.sleep(s)\n    return s\n")
    js = Jobserver(2)
    assert js.take(0)                      # the scheduler's token for this stage
    ctx = Context(name="folds", item=None, root=tmp_path, out=tmp_path / "out", params={},
                  inputs={}, deps={}, profile="smoke", log=logging.getLogger("t"),
                  workers=4, tokens=Tokens(js, 0))
    free, stop = [], threading.Event()

    def watch():
        while not stop.is_set():
            free.append((time.perf_counter(), js.free))
            time.sleep(0.02)

    monkeypatch.syspath_prepend(str(tmp_path))  # the workers get root on their path
    import jsitems  # noqa: F401

    t = threading.Thread(target=watch)
    try:
        t.start()
        t0 = time.perf_counter()
        got = ctx.map(sys.modules["jsitems"].nap, [1.0, 1.0, 3.0])
    finally:
        stop.set()
        t.join()
        ctx.close()
    assert got == [1.0, 1.0, 3.0]
    assert min(f for _, f in free) == 0, "the map never ran two items at once"
    last = [f for s, f in free if s - t0 > 2.5]   # the third item alone (it ends at ~4 s)
    assert last and all(f == 1 for f in last[:-3]), "the spare token was not given back"
    assert js.free == 1 and js.held(0) == 1     # the stage's own token stays with it


def test_killing_a_run_stops_every_stage_and_map_worker_and_keeps_nothing(tmp_path):
    """SIGTERM while two stages run, one of them in its map: every process of the run ends,
    nothing of either stage is kept, and a rerun computes both from scratch."""
    ws = Workspace(tmp_path / "ws")
    ws.write("toy/kill.py", SLOW + """
    @stage("plain", outputs=["p.txt"])
    def plain(ctx):
        Path(os.environ["MFM_PIDS"], f"plain-{os.getpid()}").write_text("")
        (ctx.out / "p.txt").write_text("partial")
        time.sleep(float(os.environ.get("MFM_NAP", "60")))
    """)
    ws.write("toy/registry.py", "import toy.kill  # noqa\n")
    ws.params("")
    pids = tmp_path / "pids"
    pids.mkdir()
    os.environ["MFM_PIDS"] = str(pids)
    try:
        proc = ws.popen("run", "--jobs", "4", "--workers", "2")
        deadline = time.time() + 60
        while len(list(pids.iterdir())) < 4:   # two stages and the map's two workers
            assert time.time() < deadline and proc.poll() is None, proc.communicate()
            time.sleep(0.1)
        os.kill(proc.pid, signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    finally:
        del os.environ["MFM_PIDS"]
    assert proc.returncode == 128 + signal.SIGTERM, err
    children = [int(p.name.split("-")[1]) for p in pids.iterdir()]
    assert all_gone(children), "a stage or map worker outlived the run"
    assert not (ws.root / "artifacts" / "tmp").exists() or not any(
        (ws.root / "artifacts" / "tmp").iterdir())
    if (ws.root / "artifacts" / "mfm.lock").exists():   # only the instant `quick` stage
        assert set(ws.lock()["stages"]) <= {"quick"}
    r = ws.mfm("run", "--dry-run")
    assert "would run     slow" in r.stderr and "would run     plain" in r.stderr



FOLDS = """
    import os, time
    from pathlib import Path
    from pipeline import stage

    def span(label, seconds):
        t0 = time.time()
        time.sleep(seconds)
        Path(os.environ["MFM_SPANS"], label).write_text(f"{t0} {time.time()} {label}")

    @stage("train", foreach="n_folds", outputs=["m.txt"])
    def train(ctx):
        span(f"train{ctx.item}", {"1": 0.2, "2": 1.2, "3": 3.0}[ctx.item])
        (ctx.out / "m.txt").write_text(f"model {ctx.item}")

    @stage("refine", foreach="n_folds", inputs=["train@{item}"], outputs=["r.txt"])
    def refine(ctx):
        span(f"refine{ctx.item}", 0.2)
        (ctx.out / "r.txt").write_text(ctx.input(f"train@{ctx.item}", "m.txt").read_text() + "+")

    @stage("gather", inputs=["refine"], outputs=["all.txt"])
    def gather(ctx):
        (ctx.out / "all.txt").write_text(" | ".join(
            ctx.input(f"refine@{k}", "r.txt").read_text() for k in ("1", "2", "3")))
"""


def test_a_folds_dependent_starts_before_the_other_folds_end(tmp_path):
    """Per-fold stages (a count foreach): refine@1 needs only train@1, so it runs while
    train@3 still trains; the gather waits for every fold; --jobs 1 gives the same bytes."""
    locks = {}
    for jobs in (2, 1):
        ws = toy_workspace(tmp_path / f"ws{jobs}", "folds", FOLDS, "n_folds = 3\n")
        spans = tmp_path / f"spans{jobs}"
        spans.mkdir()
        ws.mfm("run", "--jobs", str(jobs), env={"MFM_SPANS": str(spans)})
        by = {label: (t0, t1) for t0, t1, label in _spans(spans)}
        if jobs == 2:
            assert by["refine1"][0] < by["train3"][1], "refine@1 waited for every fold"
            assert _peak(_spans(spans)) <= 2
        assert ws.out("gather", "all.txt").read_text() == "model 1+ | model 2+ | model 3+"
        locks[jobs] = {n: e["outputs"] for n, e in ws.lock()["stages"].items()}
    assert locks[1] == locks[2]
