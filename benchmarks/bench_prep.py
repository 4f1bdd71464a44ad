"""Tactile preprocessing speed: tactile images and reading the paper ch3 logs.

Targets (issue 4): images for 63,960 frames x 2 sensors in under 1 s and at least 10x faster
than scipy's fastest call (one CloughTocher2DInterpolator call with all frames as a (19, N)
value array), measured in the same run; the paper ch3 logs read into trials in under 60 s, with
messages per second for the fast path and for mcap-ros2-support's decoder in the same run.

Usage: python benchmarks/bench_prep.py [--logs DIR]   (DIR: folder of the paper ch3 session
MCAPs; default data_raw/tactile/ch3 of this workspace). Without paper logs the reading part is
skipped with a note; `python benchmarks/bench_record.py --protocols ch3` records them.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from common import REPO, write_result

sys.path.insert(0, str(REPO))


def bench_images() -> dict:
    from scipy.interpolate import CloughTocher2DInterpolator

    from stages.tactile.images import GRADIENT_TOL, LAYOUT_XY, TactileImager, pixel_centres

    n = 63_960 * 2
    values = np.random.default_rng(0).normal(0, 300, (n, 19))
    t = time.perf_counter()
    imager = TactileImager()
    build = time.perf_counter() - t
    times = []
    for _ in range(5):
        t = time.perf_counter()
        imager(values)
        times.append(time.perf_counter() - t)
    ours = min(times)
    gx, gy = pixel_centres()
    scipy_times = []
    for _ in range(len(times)):  # the same repeat count as ours, best of both
        t = time.perf_counter()
        ref = CloughTocher2DInterpolator(LAYOUT_XY, values.T, fill_value=0.0, tol=GRADIENT_TOL,
                                         maxiter=10_000)(gx.ravel(), gy.ravel())
        scipy_times.append(time.perf_counter() - t)
    scipy_s = min(scipy_times)
    err = float(np.abs(imager(values[:1000]) - ref[:, :1000].T.reshape(1000, 20, 20)).max()
                / np.abs(ref[:, :1000]).max())
    return {"frames": n, "repeats_each": len(times), "ours_best_s": round(ours, 4),
            "matrix_build_s": round(build, 4),
            "scipy_one_call_best_s": round(scipy_s, 3),
            "speedup_over_scipy": round(scipy_s / ours, 1),
            "max_rel_error_vs_scipy": err, "under_1s": ours < 1.0,
            "at_least_10x": scipy_s / ours >= 10}


def _read(path: str) -> tuple[int, int, float]:
    from stages.tactile.trials import Ingest, Limits, read_session

    t = time.perf_counter()
    data, errors = read_session(path, Ingest(), Limits())
    return data.messages, len(data.rows), time.perf_counter() - t


def bench_reading(folder: Path) -> dict:
    from stages.logs.reader import decode_generic, scan_mcap

    files = sorted(folder.glob("*.mcap"))
    t = time.perf_counter()
    with ProcessPoolExecutor(max_workers=os.cpu_count()) as pool:
        res = list(pool.map(_read, [str(f) for f in files]))
    wall = time.perf_counter() - t
    msgs = sum(r[0] for r in res)
    trials = sum(r[1] for r in res)
    # the two decoders on the same messages (10,000 BioTac and 10,000 wrench), one process
    scan = scan_mcap(files[0], {"/biotac/left", "/object/wrench"})
    from stages.logs.reader import FAST

    sample = {topic: td.payloads[:10_000] for topic, td in scan.topics.items()}
    n = sum(len(v) for v in sample.values())
    t_fast = t_gen = 0.0
    for topic, payloads in sample.items():
        schema = scan.topics[topic].schema
        t = time.perf_counter()
        FAST[schema](payloads)
        t_fast += time.perf_counter() - t
        t = time.perf_counter()
        decode_generic(schema, scan.schemas[schema], payloads)
        t_gen += time.perf_counter() - t
    return {"files": len(files), "trials": trials, "messages": msgs,
            "read_wall_s": round(wall, 2), "under_60s": wall < 60,
            "messages_per_s_end_to_end": round(msgs / wall),
            "decoded_messages_each": n, "topics": sorted(sample),
            "fast_decode_messages_per_s": round(n / t_fast),
            "mcap_ros2_decode_messages_per_s": round(n / t_gen),
            "fast_over_mcap_ros2": round(t_gen / t_fast, 1)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--logs", type=Path, default=REPO / "data_raw" / "tactile" / "ch3")
    args = ap.parse_args()
    out: dict = {"benchmark": "prep", "cpus": os.cpu_count(), "images": bench_images()}
    files = sorted(args.logs.glob("*.mcap")) if args.logs.is_dir() else []
    if files:
        out["reading"] = bench_reading(args.logs)
    else:
        out["reading"] = {"skipped": f"no MCAP files in {args.logs}"}
    write_result("bench_prep", out)


if __name__ == "__main__":
    main()
