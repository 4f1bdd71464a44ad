"""ICRA 2019 network speed: batched inference over the paper profile's test frames.

Target (issue 7): all test frames of the paper profile (1,344 selected trials x 41 steps here)
in under 60 s. Needs the checkpoint (default ../shared/reference/icra19, else --checkpoint).

Also the checkpoint reader's pure-Python CRC32C (issue 21, item 8), over the checkpoint's data
file, beside zlib's C CRC-32 of the same bytes (another polynomial: what a compiled CRC costs)
and as a share of the whole read: the loop stays while a checkpoint read is a small part of a
stage's time.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
from common import REPO, write_result

sys.path.insert(0, str(REPO))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--checkpoint", default=str(REPO.parent / "shared" / "reference" / "icra19"))
    ap.add_argument("--frames", type=int, default=1344 * 41)
    args = ap.parse_args()
    import zlib
    from pathlib import Path

    import torch

    from stages.tactile.force_net import build_model, crc32c, estimate_forces, read_checkpoint

    if not os.path.exists(os.path.join(args.checkpoint, "model.ckpt.index")):
        write_result("bench_force_net", {"benchmark": "force_net",
                                         "skipped": f"no checkpoint in {args.checkpoint}"})
        return
    torch.set_num_threads(os.cpu_count() or 1)
    t = time.perf_counter()
    model = build_model(read_checkpoint(args.checkpoint))
    load_s = time.perf_counter() - t
    data = b"".join(p.read_bytes() for p in sorted(Path(args.checkpoint).glob("model.ckpt.data-*")))
    crc_s, zlib_s = [], []
    for _ in range(5):
        t = time.perf_counter()
        crc32c(data)
        crc_s.append(time.perf_counter() - t)
        t = time.perf_counter()
        zlib.crc32(data)
        zlib_s.append(time.perf_counter() - t)
    crc, zc = float(np.median(crc_s)), float(np.median(zlib_s))
    rng = np.random.default_rng(0)
    tared = rng.normal(-150, 250, (args.frames, 19)).astype(np.float32)
    t = time.perf_counter()
    estimate_forces(model, tared)
    wall = time.perf_counter() - t
    write_result("bench_force_net", {
        "benchmark": "force_net", "cpus": os.cpu_count(), "frames": args.frames,
        "checkpoint_read_s": round(load_s, 3), "inference_s": round(wall, 2),
        "frames_per_s": round(args.frames / wall), "under_60s": wall < 60,
        "checkpoint_data_bytes": len(data), "crc32c_python_s_median_of_5": round(crc, 4),
        "crc32_zlib_s_median_of_5": round(zc, 5), "crc32c_python_over_zlib": round(crc / zc, 1),
        "crc32c_share_of_checkpoint_read": round(crc / load_s, 3),
        "crc32c_share_of_inference": round(crc / wall, 4)})


if __name__ == "__main__":
    main()
