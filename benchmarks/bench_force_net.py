"""ICRA 2019 network speed: batched inference over the paper profile's test frames.

Target (issue 7): all test frames of the paper profile (1,344 selected trials x 41 steps here)
in under 60 s. Needs the checkpoint (default ../shared/reference/icra19, else --checkpoint).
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
    import torch

    from stages.tactile.force_net import build_model, estimate_forces, read_checkpoint

    if not os.path.exists(os.path.join(args.checkpoint, "model.ckpt.index")):
        write_result("bench_force_net", {"benchmark": "force_net",
                                         "skipped": f"no checkpoint in {args.checkpoint}"})
        return
    torch.set_num_threads(os.cpu_count() or 1)
    t = time.perf_counter()
    model = build_model(read_checkpoint(args.checkpoint))
    load_s = time.perf_counter() - t
    rng = np.random.default_rng(0)
    tared = rng.normal(-150, 250, (args.frames, 19)).astype(np.float32)
    t = time.perf_counter()
    estimate_forces(model, tared)
    wall = time.perf_counter() - t
    write_result("bench_force_net", {
        "benchmark": "force_net", "cpus": os.cpu_count(), "frames": args.frames,
        "checkpoint_read_s": round(load_s, 3), "inference_s": round(wall, 2),
        "frames_per_s": round(args.frames / wall), "under_60s": wall < 60})


if __name__ == "__main__":
    main()
