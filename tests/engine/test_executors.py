"""ctx.map over local processes and over a Dask cluster."""

from conftest import require

MAP_STAGES = """
    from pipeline import stage

    def square(x):
        return x * x

    @stage("mapped", outputs=["r.txt"])
    def mapped(ctx):
        out = ctx.map(square, range(20))
        (ctx.out / "r.txt").write_text(" ".join(map(str, out)))
"""


def _setup(ws):
    ws.write("toy/mp.py", MAP_STAGES)
    ws.write("toy/registry.py", "import toy.mp  # noqa\n")
    ws.params("")


def test_map_over_local_processes_keeps_order(empty_ws):
    ws = empty_ws
    _setup(ws)
    ws.mfm("run", "--workers", "2", "--jobs", "2")
    assert ws.out("mapped", "r.txt").read_text() == " ".join(str(i * i) for i in range(20))


def test_map_serial_with_one_worker(empty_ws):
    ws = empty_ws
    _setup(ws)
    ws.mfm("run", "--workers", "1")
    assert ws.out("mapped", "r.txt").read_text().split()[-1] == "361"


def test_map_on_a_dask_local_cluster(empty_ws):
    distributed = require("distributed", reason="the dask extra is not installed")
    ws = empty_ws
    _setup(ws)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None,
                                  processes=True) as cluster:
        address = cluster.scheduler_address.removeprefix("tcp://")
        ws.mfm("run", "--executor", f"dask://{address}")
        with distributed.Client(cluster) as client:
            assert len(client.scheduler_info()["workers"]) == 2
    assert ws.out("mapped", "r.txt").read_text() == " ".join(str(i * i) for i in range(20))


def test_unknown_executor_is_an_error(empty_ws):
    ws = empty_ws
    _setup(ws)
    r = ws.mfm("run", "--executor", "ray://x", "--workers", "2", check=False)
    assert r.returncode == 1
    assert "expected 'process' or dask://HOST:PORT" in (
        ws.root / "artifacts" / "logs" / "mapped.log").read_text()


IMAP_STAGES = """
    import time
    from pipeline import stage

    def slow_echo(x):
        time.sleep(0.05 * (x % 3))
        return x

    @stage("streamed", outputs=["r.txt"])
    def streamed(ctx):
        seen = list(ctx.imap(slow_echo, range(30), window=4))
        (ctx.out / "r.txt").write_text(" ".join(map(str, seen)))
"""


def test_imap_streams_in_order_with_a_bounded_window(empty_ws):
    ws = empty_ws
    ws.write("toy/im.py", IMAP_STAGES)
    ws.write("toy/registry.py", "import toy.im  # noqa\n")
    ws.params("")
    ws.mfm("run", "--workers", "2", "--jobs", "2")
    assert ws.out("streamed", "r.txt").read_text() == " ".join(map(str, range(30)))
