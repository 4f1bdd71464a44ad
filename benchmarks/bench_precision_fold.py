"""One cross-validation fold of the direction CNN trained in fp32 and in bf16, side by side.

Issue 17's check of the `precision` param: on a CPU with native bf16 (AMX or AVX-512 BF16),
bf16 must train at least 1.4x faster and give Table 3.1 within 1 percentage point of fp32.
Both trainings run at once, one thread each (the tactile.cnn stage's settings: same seed, same
batches, the paper profile's epochs), on the images of a tactile.images@ch3 output folder.
Reported: wall time of each, their ratio, and the fold's error rates at 5 / 7.5 / 10 / 15 deg
and median error for both. Needs a paper-profile tactile.images@ch3 (`mfm run
tactile.images@ch3 --profile paper`); skipped with a note when the folder is missing or the CPU
has no native bf16. Usage: python benchmarks/bench_precision_fold.py [--images DIR] [--fold K]
[--epochs E] [--seed S]   (run two seeds: fp32 itself moves between seeds, and a bf16 gap means
something only against that spread)
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from common import REPO, write_result

sys.path.insert(0, str(REPO))


def train(job: dict) -> dict:
    import numpy as np

    from stages.tactile.evaluation import angle_error_deg, error_rate_at, to_angle
    from stages.tactile.steps.cnn import train_fold

    t = time.perf_counter()
    r = train_fold(job)
    wall = time.perf_counter() - t
    from stages.tactile.steps.cnn import image_rows

    _, rows = image_rows(job["images"], job["channels"], job["sensor"])
    truth = rows["label_angle"][r["test_rows"]]
    err = np.abs(angle_error_deg(to_angle(r["pred"]), truth))
    rates = error_rate_at(err, [5.0, 7.5, 10.0, 15.0])
    return {"wall_s": round(wall, 1), "test_images": int(len(err)),
            "error_rate_pct_5_7.5_10_15": [round(100 * float(v), 2) for v in rates],
            "median_error_deg": round(float(np.median(err)), 3),
            "final_test_mse": r["test_mse"][-1]}


def _not_paper(images: Path) -> str | None:
    """Why ``images`` is not a paper-profile tactile.images output (from its workspace's lock,
    when it is an artifacts/ view), or None."""
    import json

    if not (images / "images.npy").exists():
        return f"no tactile images in {images}"
    lock = images.parent / "mfm.lock"
    if lock.exists():
        entry = json.loads(lock.read_text()).get("stages", {}).get(images.name, {})
        if entry.get("profile") not in (None, "paper"):
            return f"{images} holds {entry.get('profile')}-profile images, not the paper's"
    return None


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--images", type=Path, default=REPO / "artifacts" / "tactile.images@ch3")
    ap.add_argument("--fold", type=int, default=1, help="1-based, as the report numbers folds")
    ap.add_argument("--epochs", type=int, default=15)
    ap.add_argument("--seed", type=int, default=12345, help="the same for both trainings")
    args = ap.parse_args()
    from pipeline.params import load_params
    from stages.tactile.cnn import bf16_unsupported

    out: dict = {"benchmark": "precision_fold", "cpus": os.cpu_count()}
    why = bf16_unsupported() or _not_paper(args.images)
    if why:
        out["skipped"] = why
        write_result("bench_precision_fold", out)
        return
    c = load_params(REPO / "params.toml", "paper").values
    base = {"images": args.images, "fold": args.fold - 1,
            "channels": c["tactile.cnn.channels"], "sensor": c["tactile.cnn.sensor"],
            "threads": 1, "seed": args.seed, "device": "cpu"}
    jobs = {p: {**base, "train": {"lr": c["tactile.cnn.lr"],
                                  "weight_decay": c["tactile.cnn.weight_decay"],
                                  "batch_size": c["tactile.cnn.batch_size"],
                                  "epochs": args.epochs, "precision": p}}
            for p in ("fp32", "bf16")}
    with ProcessPoolExecutor(max_workers=2) as pool:
        res = dict(zip(jobs, pool.map(train, jobs.values()), strict=True))
    fp, bf = res["fp32"], res["bf16"]
    diff = [round(b - a, 2) for a, b in zip(fp["error_rate_pct_5_7.5_10_15"],
                                            bf["error_rate_pct_5_7.5_10_15"], strict=True)]
    out.update({"fold": args.fold, "epochs": args.epochs, "seed": args.seed, "fp32": fp,
                "bf16": bf,
                "bf16_speedup": round(fp["wall_s"] / bf["wall_s"], 3),
                "bf16_minus_fp32_pp": diff,
                "within_1pp": all(abs(d) <= 1.0 for d in diff),
                "note": "both trainings ran at the same time, one thread each"})
    write_result("bench_precision_fold", out)


if __name__ == "__main__":
    main()
