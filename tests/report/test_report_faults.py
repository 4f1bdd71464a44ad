"""The report quotes `make bench` results with their CPU, and names a broken one."""

from __future__ import annotations

import json

from conftest import (
    SMOKE_ARGS,
    copy_workspace,
)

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
