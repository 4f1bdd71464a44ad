"""Engine speed: status on a big up-to-date workspace, cold hashing, per-stage overhead.

Targets (issue 2): `mfm status` on 2,000 files / 500 MB under 0.5 s and at least 20x faster than
the first (cold) status; cold hashing at least 80% of `sha256sum` on the same files, measured in
the same run; engine overhead per no-op stage under 20 ms. Prints one JSON document and writes
it to benchmarks/results/bench_engine.json. Usage: python benchmarks/bench_engine.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

from common import REPO, mfm_command, write_result

sys.path.insert(0, str(REPO))

BIG = """
    import os
    from pipeline import stage

    N_STAGES, N_FILES, SIZE = {n_stages}, {n_files}, {size}

    @stage("big", foreach=[str(i) for i in range(N_STAGES)], outputs=["data/"])
    def big(ctx):
        (ctx.out / "data").mkdir()
        for j in range(N_FILES):
            with open(ctx.out / "data" / f"f{{j:04d}}.bin", "wb") as f:
                f.write(os.urandom(SIZE))
"""

NOOP = """
    from pipeline import stage

    @stage("noop", foreach=[str(i) for i in range({n})], outputs=["o"])
    def noop(ctx):
        (ctx.out / "o").write_text(ctx.item)
"""


def make_ws(root: Path, stages: str) -> Path:
    (root / "bench").mkdir(parents=True)
    (root / "bench" / "__init__.py").write_text("")
    (root / "bench" / "stages.py").write_text(textwrap.dedent(stages))
    (root / "params.toml").write_text('seed = 0\nthreads = 1\n[mfm]\nregistry = "bench.stages"\n')
    return root


# The installed console script, as a user runs it; bytecode caching on as on a user's machine
# (a PYTHONDONTWRITEBYTECODE=1 environment recompiles the engine at every start).
MFM = mfm_command()
ENV = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
ENV["PYTHONPATH"] = str(REPO)


def mfm(ws: Path, *args: str, check: bool = True) -> float:
    t = time.perf_counter()
    r = subprocess.run([*MFM, *args], cwd=ws, env=ENV, capture_output=True, text=True)
    dt = time.perf_counter() - t
    if check and r.returncode != 0:
        raise SystemExit(f"mfm {' '.join(args)} failed:\n{r.stdout}\n{r.stderr}")
    return dt


def median_of(n: int, fn) -> float:
    return statistics.median(fn() for _ in range(n))


def try_drop_page_cache() -> bool:
    try:
        os.sync()
        with open("/proc/sys/vm/drop_caches", "w") as f:
            f.write("1\n")
        return True
    except OSError:
        return False


def bench_status(tmp: Path, n_stages: int, n_files: int, size: int) -> dict:
    ws = make_ws(tmp / "big", BIG.format(n_stages=n_stages, n_files=n_files, size=size))
    mfm(ws, "run")
    files = sorted(str(p) for p in (ws / "artifacts" / "cache").rglob("*.bin"))
    total = sum(os.path.getsize(f) for f in files)
    stat_cache = ws / "artifacts" / ".mfm" / "stat-cache.json"

    def cold(drop: bool) -> float:
        stat_cache.unlink()
        if drop:
            try_drop_page_cache()
        return mfm(ws, "status")

    # The first status on a fresh machine (or after a reboot): no stat cache, and the files
    # not in the page cache. Also measured with the page cache warm, to show both.
    dropped = try_drop_page_cache()
    cold_s = median_of(3, lambda: cold(dropped))
    cold_warm_pages_s = median_of(3, lambda: cold(False))
    mfm(ws, "status")  # settles the stat cache
    warm_s = median_of(7, lambda: mfm(ws, "status"))
    startup_s = median_of(7, lambda: mfm(ws, "--help"))

    # in-process: the engine's own time, without interpreter start-up
    from pipeline.runner import Engine
    from pipeline.workspace import Layout

    def in_process(cold: bool) -> float:
        if cold:
            stat_cache.unlink()
        t = time.perf_counter()
        eng = Engine(Layout.at(ws), lock_defaults=True)
        eng.status()
        return time.perf_counter() - t

    cold_in = median_of(3, lambda: in_process(True))  # page cache warm here
    in_process(False)
    warm_in = median_of(7, lambda: in_process(False))

    # hashing throughput: our hasher vs sha256sum on the very same files
    from pipeline.hashing import StatCache, sha256_file

    def ours() -> float:
        t = time.perf_counter()
        StatCache(None).files(files)
        return time.perf_counter() - t

    def ours_one_thread() -> float:
        t = time.perf_counter()
        for f in files:
            sha256_file(f)
        return time.perf_counter() - t

    def coreutils() -> float:
        t = time.perf_counter()
        subprocess.run(["xargs", "-0", "sha256sum"], input="\0".join(files).encode(),
                       stdout=subprocess.DEVNULL, check=True)
        return time.perf_counter() - t

    sums = median_of(3, coreutils)
    mine = median_of(3, ours)
    mine1 = median_of(3, ours_one_thread)
    shutil.rmtree(ws, ignore_errors=True)
    return {
        "files": len(files),
        "megabytes": round(total / 1e6, 1),
        "page_cache_dropped_before_cold": dropped,
        "status_cold_cli_s": round(cold_s, 4),
        "status_cold_page_cache_warm_cli_s": round(cold_warm_pages_s, 4),
        "status_warm_cli_s": round(warm_s, 4),
        "cli_startup_s": round(startup_s, 4),
        "status_cold_over_warm_cli": round(cold_s / warm_s, 1),
        "status_cold_in_process_s": round(cold_in, 4),
        "status_warm_in_process_s": round(warm_in, 4),
        "status_cold_over_warm_in_process": round(cold_in / warm_in, 1),
        "hash_sha256sum_MBps": round(total / 1e6 / sums, 1),
        "hash_mfm_MBps": round(total / 1e6 / mine, 1),
        "hash_mfm_one_thread_MBps": round(total / 1e6 / mine1, 1),
        "hash_mfm_over_sha256sum": round(sums / mine, 2),
        "hash_mfm_one_thread_over_sha256sum": round(sums / mine1, 2),
    }


def bench_overhead(tmp: Path, n: int) -> dict:
    def run_time(k: int) -> tuple[float, float]:
        ws = make_ws(tmp / f"noop{k}", NOOP.format(n=k))
        t_run = mfm(ws, "run")
        t_status = median_of(3, lambda: mfm(ws, "status"))
        shutil.rmtree(ws, ignore_errors=True)
        return t_run, t_status

    runs1, runsn = [], []
    for _ in range(3):
        runs1.append(run_time(1))
        runsn.append(run_time(n))
    run1 = statistics.median(r[0] for r in runs1)
    runn = statistics.median(r[0] for r in runsn)
    st1 = statistics.median(r[1] for r in runs1)
    stn = statistics.median(r[1] for r in runsn)
    return {
        "noop_stages": n,
        "run_1_stage_s": round(run1, 4),
        "run_n_stages_s": round(runn, 4),
        "overhead_per_noop_stage_ms": round((runn - run1) / (n - 1) * 1000, 2),
        "status_per_up_to_date_stage_ms": round((stn - st1) / (n - 1) * 1000, 3),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="200 files / 50 MB instead of 2,000/500")
    args = ap.parse_args()
    n_stages, n_files = (10, 200) if not args.quick else (2, 100)
    size = 250_000
    with tempfile.TemporaryDirectory(prefix="mfm-bench-") as d:
        tmp = Path(d)
        status = bench_status(tmp, n_stages, n_files, size)
        overhead = bench_overhead(tmp, 50)
    result = {
        "benchmark": "engine",
        "machine": {"cpus": os.cpu_count(), "python": sys.version.split()[0]},
        "status": status,
        "overhead": overhead,
        "targets": {
            "status_warm_under_0.5s": status["status_warm_cli_s"] < 0.5,
            "status_20x_faster_than_cold_cli": status["status_cold_over_warm_cli"] >= 20,
            "status_20x_faster_than_cold_in_process":
                status["status_cold_over_warm_in_process"] >= 20,
            "hashing_at_least_80pct_of_sha256sum": status["hash_mfm_over_sha256sum"] >= 0.8,
            "noop_overhead_under_20ms": overhead["overhead_per_noop_stage_ms"] < 20,
        },
    }
    write_result("bench_engine", result)


if __name__ == "__main__":
    main()
