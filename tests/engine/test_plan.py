"""The run's plan (pipeline/plan.py, `mfm dag --critical-path`): the replay of the scheduler on
recorded stage costs, checked against schedules worked out by hand, and the work and map size
each stage run records in the lock."""

from __future__ import annotations

import pytest
from conftest import Workspace

from pipeline.dag import build_graph
from pipeline.plan import Cost, cost_of, critical_path, priorities, simulate
from pipeline.registry import StageDecl, expand


def _graph():
    """a (10 s) -> b (40 s of work in 4 items) -> d (5 s) <- c (20 s)."""
    def f(ctx):
        pass

    specs = [("a", []), ("b", ["a"]), ("c", []), ("d", ["b", "c"])]
    g = build_graph(expand({n: StageDecl(name=n, func=f, inputs=tuple(i), outputs=("o",))
                            for n, i in specs}, {}))
    costs = {"a": Cost(10, 1, True), "b": Cost(40, 4, True), "c": Cost(20, 1, True),
             "d": Cost(5, 1, True)}
    return g, costs


def test_priorities_and_the_critical_path():
    g, costs = _graph()
    assert priorities(g.stages, g.order, costs) == {"a": 25, "b": 15, "c": 25, "d": 5}
    assert critical_path(g.stages, g.order, costs) == ["a", "b", "d"]


@pytest.mark.parametrize("tokens, wall, spans", [
    # one core: a, then c (longer path than b), then b's four items, then d: the total work
    (1, 75, {"a": (0, 10), "c": (10, 30), "b": (30, 70), "d": (70, 75)}),
    # two: a and c at once; b's first item on a's token at 10, a second on c's at 20, and its
    # last item alone from 30 to 40; d at 40
    (2, 45, {"a": (0, 10), "c": (0, 20), "b": (10, 40), "d": (40, 45)}),
    # four: b's map takes the two idle tokens at 10 and c's at 20
    (4, 35, {"a": (0, 10), "c": (0, 20), "b": (10, 30), "d": (30, 35)}),
])
def test_the_replayed_schedule_is_the_one_worked_out_by_hand(tokens, wall, spans):
    g, costs = _graph()
    got, got_spans = simulate(g.stages, g.order, costs, tokens)
    assert got == pytest.approx(wall)
    assert got_spans == {k: pytest.approx(v) for k, v in spans.items()}


def test_without_recorded_times_the_longest_chain_of_stages_goes_first():
    """A rebuild from nothing has no times: the root of the longest chain (a -> b -> d) ranks
    above a root with one dependent (c) and above the topological order; one timed stage
    outweighs any number of untimed ones."""
    g, _ = _graph()
    unknown = {n: Cost(0.0, 1, False) for n in g.order}
    level = priorities(g.stages, g.order, unknown)
    assert level["a"] > level["c"] > level["d"] and level["a"] > level["b"]
    assert level["a"] == pytest.approx(3e-3) and level["c"] == pytest.approx(2e-3)
    level = priorities(g.stages, g.order, {**unknown, "c": Cost(1.0, 1, True)})
    assert level["c"] > level["a"]


def test_cost_from_a_lock_entry():
    assert cost_of(None) == Cost(0.0, 1, False)
    assert cost_of({"wall_time_s": None}) == Cost(0.0, 1, False)
    assert cost_of({"wall_time_s": 12.0}) == Cost(12.0, 1, True)       # an older lock
    assert cost_of({"wall_time_s": 5.0, "work_s": 19.5, "map_items": 4}) == Cost(19.5, 4, True)
    assert Cost(19.5, 4, True).wall(2) == pytest.approx(9.75)
    assert Cost(30.0, 3, True).wall(2) == pytest.approx(20.0)          # two rounds of 10 s


TIMED = """
    import time
    from pipeline import stage

    def nap(s):
        time.sleep(s)
        return s

    @stage("a", outputs=["o"])
    def a(ctx):
        time.sleep(0.4)
        (ctx.out / "o").write_text("a")

    @stage("b", inputs=["a"], outputs=["o"])
    def b(ctx):
        (ctx.out / "o").write_text(str(ctx.map(nap, [0.4] * 4)))

    @stage("c", outputs=["o"])
    def c(ctx):
        time.sleep(0.8)
        (ctx.out / "o").write_text("c")

    @stage("d", inputs=["b", "c"], outputs=["o"])
    def d(ctx):
        (ctx.out / "o").write_text("d")
"""


def test_a_run_records_its_work_and_the_plan_reads_it(empty_ws):
    ws: Workspace = empty_ws
    ws.write("toy/timed.py", TIMED)
    ws.write("toy/registry.py", "import toy.timed  # noqa\n")
    ws.params("")
    ws.mfm("run", "--jobs", "2", "--workers", "4")
    st = ws.lock()["stages"]
    assert st["b"]["map_items"] == 4 and st["a"]["map_items"] == 0
    assert 1.6 <= st["b"]["work_s"] < 2.4, st["b"]      # four items of 0.4 s, on two cores
    assert st["b"]["wall_time_s"] < st["b"]["work_s"]
    assert 0.4 <= st["a"]["work_s"] < 0.8
    r = ws.mfm("dag", "--critical-path")
    assert "nothing to run" in r.stdout                  # all up to date
    r = ws.mfm("dag", "--critical-path", "--all", "-j", "1")   # as if from nothing
    assert "a rebuild from nothing" in r.stdout and "4 would run" in r.stdout
    ws.write("toy/timed.py", TIMED.replace('write_text("a")', 'write_text("a2")'))
    r = ws.mfm("dag", "--critical-path", "-j", "1", "-j", "4")
    out = r.stdout
    assert "4 would run" in out, out            # one module: its edit reruns all four
    chain = [line.split()[0] for line in out.splitlines() if line.startswith("    ")]
    assert chain == ["a", "b", "d"], out
    one = float(out.split("1 core ")[1].split()[0])
    assert one == pytest.approx(sum(st[n]["work_s"] for n in "abcd"), abs=0.02)
    # four cores: a beside c, then three of b's items beside c and the fourth after: two rounds
    four = float(out.split("4 cores ")[1].split()[0])
    assert four == pytest.approx(st["a"]["work_s"] + st["b"]["work_s"] / 2 + st["d"]["work_s"],
                                 abs=0.05)
    # the run's ETA is the same replay: at its first stage nothing has run, so one core's
    # prediction is the total work
    r = ws.mfm("run", "--jobs", "1")
    eta = [line for line in (r.stdout + r.stderr).splitlines() if "ETA ~" in line]
    assert eta and f"ETA ~{one:.0f} s on 1 core from" in eta[0], eta
    secs = float(eta[0].split("ETA ~")[1].split()[0])
    assert abs(secs - sum(st[n]["work_s"] for n in "abcd")) <= 0.5 + 1e-9, eta   # rounded


ORDERED = """
    from pipeline import stage

    def _stage(name, inputs):
        @stage(name, inputs=inputs, outputs=["o"])
        def run(ctx):
            (ctx.out / "o").write_text(name)

    _stage("a", [])
    _stage("b", ["a"])
    _stage("d", ["b", "c"])
    _stage("c", [])
"""


def _times(ws: Workspace, doc) -> None:
    import json

    ws.write("params.toml", '[mfm]\nregistry = "toy.registry"\ntimes = "times.json"\n')
    ws.write("times.json", doc if isinstance(doc, str) else json.dumps(doc))


def _ran(out: str) -> list[str]:
    """The stages in the order the run started them ("[k/n] running NAME: ...")."""
    return [line.split()[2].rstrip(":") for line in out.splitlines()
            if line.startswith("[") and "] running " in line]


def test_a_fresh_workspace_is_ordered_and_planned_by_the_times_file(empty_ws):
    """No lock (a fresh clone): the stages the times file ([mfm] times) has timed for this
    profile order the run and the plan; without it the longest chain of stages goes first."""
    ws: Workspace = empty_ws
    ws.write("toy/ordered.py", ORDERED)
    ws.write("toy/registry.py", "import toy.ordered  # noqa\n")
    ws.params("")
    r = ws.mfm("run", "--jobs", "1")
    assert _ran(r.stdout + r.stderr) == ["a", "b", "c", "d"], r.stdout + r.stderr
    import shutil

    shutil.rmtree(ws.root / "artifacts")            # a fresh clone again: no lock, no cache
    times = {"version": 1, "profile": "default", "measured": {"commit": "abc1234", "cpu": "X"},
             "stages": {"a": {"wall_time_s": 1.0, "work_s": 1.0, "map_items": 0},
                        "b": {"wall_time_s": 2.0, "work_s": 2.0, "map_items": 0},
                        "c": {"wall_time_s": 30.0, "work_s": 30.0, "map_items": 0}}}
    _times(ws, times)
    r = ws.mfm("dag", "--critical-path", "--all", "-j", "1", "-j", "2")
    out = r.stdout
    assert "timed by the lock's last recorded run of each stage and, for the 3 it has not " \
           "timed, times.json (the published rebuild's times: commit abc1234, cpu X)" in out, out
    assert "no recorded time (counted as 0): d" in out, out
    assert "1 core 33.00 s" in out and "2 cores 30.00 s" in out, out     # c beside a, b
    r = ws.mfm("run", "--jobs", "1")
    assert _ran(r.stdout + r.stderr) == ["c", "a", "b", "d"], r.stdout + r.stderr
    st = ws.lock()["stages"]
    assert all(st[n]["wall_time_s"] < 30 for n in "abcd")    # the lock's own times from now on
    r = ws.mfm("dag", "--critical-path", "--all")
    assert "times.json" not in r.stdout, r.stdout


def test_a_times_file_of_another_profile_is_not_used_and_a_broken_one_is_named(empty_ws):
    ws: Workspace = empty_ws
    ws.write("toy/ordered.py", ORDERED)
    ws.write("toy/registry.py", "import toy.ordered  # noqa\n")
    other = {"version": 1, "profile": "paper", "stages": {
        "c": {"wall_time_s": 30.0, "work_s": 30.0, "map_items": 0}}}
    _times(ws, other)
    r = ws.mfm("dag", "--critical-path", "--all")
    assert "times.json" not in r.stdout and "no recorded time" in r.stdout, r.stdout
    for bad, said in (("{not json", "not a stage-times file"),
                      ('{"version": 7, "stages": {}}', "not a version-1 stage-times file"),
                      ({"version": 1, "profile": "default",
                        "stages": {"c": {"wall_time_s": -1, "work_s": 3}}}, "stage 'c'")):
        _times(ws, bad)
        r = ws.mfm("run", check=False)
        assert r.returncode != 0 and "times.json" in r.stderr and said in r.stderr, r.stderr
        assert "Traceback" not in r.stderr
    assert not (ws.root / "artifacts" / "mfm.lock").exists() or not ws.lock().get("stages")


def test_a_times_file_written_from_a_lock_is_read_back_with_the_same_costs(tmp_path):
    """times_doc keeps what cost_of reads, and an entry from before the engine recorded work
    (wall time only) becomes one read_times accepts, its work its wall time; other profiles'
    entries and untimed ones are left out."""
    import json

    from pipeline.plan import read_times, times_doc

    lock = {"stages": {
        "a": {"profile": "paper", "wall_time_s": 5.0, "work_s": 19.5, "map_items": 4},
        "old": {"profile": "paper", "wall_time_s": 12.0},
        "smoke": {"profile": "smoke", "wall_time_s": 1.0, "work_s": 1.0, "map_items": 0},
        "untimed": {"profile": "paper", "wall_time_s": None}}}
    path = tmp_path / "times.json"
    path.write_text(json.dumps(times_doc(lock, "paper", {"commit": "abc", "cpu": "X"})))
    table, note = read_times(path, "paper")
    assert sorted(table) == ["a", "old"] and note == {"commit": "abc", "cpu": "X"}
    assert {n: cost_of(e) for n, e in table.items()} == {
        n: cost_of(lock["stages"][n]) for n in ("a", "old")}
    assert read_times(path, "smoke") == ({}, {})
