"""Tactile recording speed and size: the paper protocols through the real recording stage.

Targets (issue 3): ch3 (2,592 trials) records in under 20 minutes on a 2-core machine, ch2
(2,160 trials) in under 15; report trials per second and MB per trial. Issue 17: the same
protocol over every worker at least 1.8x faster than with one, byte-identical
(parallel_vs_sequential). The baseline for the
ratio is the simulated robot time (how long the real robot took for the same trials).
Runs `mfm run tactile.record@P --profile paper` in a scratch workspace that links this
project's code. Usage: python benchmarks/bench_record.py [--quick] [--protocols ch3,ch2]
(--quick: 1 session with a 30-degree angle step, to check the numbers in a minute).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

from common import REPO, mfm_command, write_result

TARGET_MIN = {"ch3": 20.0, "ch2": 15.0}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--protocols", default="ch3,ch2")
    args = ap.parse_args()
    mfm = mfm_command()
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    results = {}
    with tempfile.TemporaryDirectory(prefix="mfm-bench-record-") as d:
        ws = Path(d)
        shutil.copy(REPO / "params.toml", ws / "params.toml")
        (ws / "stages").symlink_to(REPO / "stages")
        for P in args.protocols.split(","):
            sets = []
            if args.quick:
                sets = ["--set", f"tactile.protocol.{P}.sessions=1",
                        "--set", f"tactile.protocol.{P}.angle_step_deg=30.0"]
            t = time.perf_counter()
            r = subprocess.run([*mfm, "run", f"tactile.record@{P}", "--profile", "paper", *sets],
                               cwd=ws, env=env, capture_output=True, text=True)
            wall = time.perf_counter() - t
            if r.returncode != 0:
                raise SystemExit(f"recording {P} failed:\n{r.stdout}\n{r.stderr}")
            lock = json.loads((ws / "artifacts" / "mfm.lock").read_text())
            m = lock["stages"][f"tactile.record@{P}"]["metrics"]
            robot_s = m["robot_seconds"]
            results[P] = {
                "trials": m["trials"],
                "wall_s": round(wall, 1),
                "wall_min": round(wall / 60, 2),
                "trials_per_s": round(m["trials"] / wall, 2),
                "mb_per_trial": round(m["mb_per_trial"], 3),
                "megabytes": round(m["megabytes"], 1),
                "sim_s_per_trial_per_worker": round(m["sim_seconds_per_trial"], 3),
                "robot_time_s": round(robot_s, 1),
                "speed_over_robot_time": round(robot_s / wall, 1),
                "angle_error_deg_std": round(m["angle_error_deg_std"], 2),
                "target_min": TARGET_MIN[P] if not args.quick else None,
                "meets_target": (wall / 60 < TARGET_MIN[P]) if not args.quick else None,
            }
    out = {"benchmark": "record", "quick": args.quick, "cpus": os.cpu_count(),
           "results": results, "parallel_vs_one_worker": parallel_vs_sequential(mfm, env)}
    write_result("bench_record", out)


def parallel_vs_sequential(mfm: list[str], env: dict) -> dict:
    """Issue 17's target 1: a protocol recorded over every worker at least 1.8x faster than
    with one worker (one trial at a time, in the stage's own process), byte for byte the same
    files. A reduced ch3 protocol (2 sessions x 72 trials), each run in its own workspace,
    alternated twice."""
    import hashlib

    sets = ["--set", "tactile.protocol.ch3.sessions=2", "--set",
            "tactile.protocol.ch3.angle_step_deg=30.0", "--set",
            "tactile.protocol.ch3.replicates=2"]
    walls: dict[int, list[float]] = {1: [], os.cpu_count() or 1: []}
    digests: dict[int, dict[str, str]] = {}
    for _ in range(2):
        for workers in walls:
            with tempfile.TemporaryDirectory(prefix="mfm-bench-par-") as d:
                ws = Path(d)
                shutil.copy(REPO / "params.toml", ws / "params.toml")
                (ws / "stages").symlink_to(REPO / "stages")
                t = time.perf_counter()
                r = subprocess.run([*mfm, "run", "tactile.record@ch3", "--profile", "paper",
                                    "--workers", str(workers), *sets], cwd=ws, env=env,
                                   capture_output=True, text=True)
                walls[workers].append(time.perf_counter() - t)
                if r.returncode != 0:
                    raise SystemExit(f"recording failed:\n{r.stdout}\n{r.stderr}")
                folder = ws / "data_raw" / "tactile" / "ch3"
                digests[workers] = {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
                                    for p in sorted(folder.glob("*.mcap"))}
    one, many = (min(v) for v in walls.values())
    return {"trials": 144, "workers": list(walls), "one_worker_s": round(one, 1),
            "all_workers_s": round(many, 1), "speedup": round(one / many, 2),
            "at_least_1.8x": one / many >= 1.8,
            "byte_identical": len({tuple(sorted(d.items())) for d in digests.values()}) == 1}


if __name__ == "__main__":
    main()
