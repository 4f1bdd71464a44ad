"""`mfm verify`, `mfm diff`, `mfm show`, `mfm dag`, dry runs."""

import json

VERIFY_STAGES = """
    import time
    from pipeline import stage

    @stage("det", params=["n"], outputs=["a.txt", "sub/b.txt"])
    def det(ctx):
        rng = ctx.rng("draw").numpy
        draws = rng.integers(0, 100, ctx.params["n"])
        (ctx.out / "a.txt").write_text(" ".join(str(v) for v in draws))
        (ctx.out / "sub").mkdir()
        (ctx.out / "sub" / "b.txt").write_text("fixed")

    @stage("downstream", inputs=["det"], outputs=["c.txt"])
    def downstream(ctx):
        (ctx.out / "c.txt").write_text(ctx.input("det", "a.txt").read_text()[::-1])

    @stage("stamp", outputs=["fixed.txt", "when.txt"])
    def stamp(ctx):
        (ctx.out / "fixed.txt").write_text("same every time")
        (ctx.out / "when.txt").write_text(repr(time.time()))
"""


def _setup(ws):
    ws.write("toy/v.py", VERIFY_STAGES)
    ws.write("toy/registry.py", "import toy.v  # noqa\n")
    ws.params("n = 5\n")


def test_verify_passes_on_deterministic_stages(empty_ws):
    ws = empty_ws
    _setup(ws)
    ws.mfm("run")
    r = ws.mfm("verify", "det", "downstream")
    assert "ok    det: 2 files identical" in r.stdout
    assert "ok    downstream: 1 files identical" in r.stdout
    assert "verify: all outputs identical" in r.stdout
    assert not (ws.root / "artifacts" / ".mfm" / "verify").exists() or not any(
        (ws.root / "artifacts" / ".mfm" / "verify").iterdir())


def test_verify_fails_naming_the_file_that_differs(empty_ws):
    ws = empty_ws
    _setup(ws)
    ws.mfm("run")
    r = ws.mfm("verify", check=False)
    assert r.returncode == 1
    assert "FAIL  stamp: 1 of 2 files differ" in r.stdout
    assert "when.txt: sha256" in r.stdout and "fixed.txt" not in r.stdout
    assert "ok    det" in r.stdout


def test_verify_refuses_a_stale_workspace(empty_ws):
    ws = empty_ws
    _setup(ws)
    ws.mfm("run")
    ws.params("n = 6\n")
    r = ws.mfm("verify", check=False)
    assert r.returncode == 2 and "not up to date" in r.stderr


def test_rng_is_seeded_by_profile_seed_stage_and_name(empty_ws):
    from pipeline.context import derive_seed

    assert derive_seed(0, "s", "fold-1") == derive_seed(0, "s", "fold-1")
    assert len({derive_seed(0, "s", "fold-1"), derive_seed(1, "s", "fold-1"),
                derive_seed(0, "t", "fold-1"), derive_seed(0, "s", "fold-2")}) == 4
    ws = empty_ws
    _setup(ws)
    ws.mfm("run", "det")
    first = ws.out("det", "a.txt").read_text()
    ws.params("n = 5\nseed = 7\n")
    ws.mfm("run", "det")
    assert ws.out("det", "a.txt").read_text() != first
    ws.params("n = 5\n")
    ws.mfm("run", "det")
    assert ws.out("det", "a.txt").read_text() == first


def test_diff_against_another_lock(empty_ws, tmp_path):
    ws = empty_ws
    ws.write("toy/m.py", """
        from pipeline import stage

        @stage("m", params=["lr"], outputs=["o"])
        def m(ctx):
            (ctx.out / "o").write_text("x")
            ctx.metrics({"loss": ctx.params["lr"] * 10})
    """)
    ws.write("toy/registry.py", "import toy.m  # noqa\n")
    ws.params("lr = 0.5\n")
    ws.mfm("run")
    old = tmp_path / "old.lock"
    old.write_text((ws.root / "artifacts" / "mfm.lock").read_text())
    ws.mfm("run", "--set", "lr=0.25")
    r = ws.mfm("diff", str(old))
    assert "m: lr" in r.stdout and "m: loss" in r.stdout and "-2.5" in r.stdout


def test_dry_run_changes_nothing(ws):
    r = ws.mfm("run", "--dry-run")
    assert "would run     gen: never run" in r.stderr
    assert not (ws.root / "artifacts" / "mfm.lock").exists()
    assert ws.count("gen") == 0


def test_show_and_dag(ws):
    ws.mfm("run")
    r = ws.mfm("show", "gen")
    assert "gen.n = 3" in r.stdout and "n = 3" in r.stdout and "metrics:" in r.stdout
    d = ws.mfm("dag")
    assert "total  <-  square@p, square@q" in d.stdout
    m = ws.mfm("dag", "--mermaid")
    assert m.stdout.startswith("flowchart TD")


def test_cli_reports_graph_errors_without_traceback(empty_ws):
    ws = empty_ws
    ws.write("toy/c.py", """
        from pipeline import stage

        @stage("a", inputs=["b"], outputs=["o"])
        def a(ctx): pass

        @stage("b", inputs=["a"], outputs=["o"])
        def b(ctx): pass
    """)
    ws.write("toy/registry.py", "import toy.c  # noqa\n")
    ws.params("")
    r = ws.mfm("status", check=False)
    assert r.returncode == 2 and "cycle" in r.stderr and "Traceback" not in r.stderr
    ws.params("x = 1\n")
    r = ws.mfm("run", "--set", "y=2", check=False)
    assert r.returncode == 2 and "--set y: unknown params key" in r.stderr


def test_lock_is_json(ws):
    ws.mfm("run")
    assert json.loads((ws.root / "artifacts" / "mfm.lock").read_text())["version"] == 1
