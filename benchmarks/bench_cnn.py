"""CNN speed: training throughput against a bare loop, and real-time latency of one frame.

Targets (issue 6): our training loop at least 85 % of the throughput of a bare forward+backward
loop over in-memory tensors of the same model and batch, in the same run; one frame through
image + CNN + MVE on one thread: median and p99 (aim: p99 under 1 ms), against the
dissertation's 1.8 ms per time step and the 10 ms sample period.
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np
from common import REPO, write_result

sys.path.insert(0, str(REPO))

N, BATCH = 12_800, 256


def main() -> None:
    import torch

    from stages.tactile.cnn import TactileCNN, TrainConfig, mse_loss, train_direction
    from stages.tactile.realtime import DirectionEstimator

    torch.set_num_threads(1)
    torch.use_deterministic_algorithms(True)
    g = torch.Generator()
    g.manual_seed(0)
    x = torch.randn(N, 1, 20, 20) * 300
    y = torch.nn.functional.normalize(torch.randn(N, 2), dim=1)
    xt, yt = x[:512], y[:512]

    def bare() -> float:
        m = TactileCNN()
        opt = torch.optim.Adam(m.parameters(), lr=1e-4, weight_decay=1e-3)
        batches = [(x[i:i + BATCH], y[i:i + BATCH]) for i in range(0, N, BATCH)]
        t = time.perf_counter()
        for xb, yb in batches:
            loss = mse_loss(m(xb), yb)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        return N / (time.perf_counter() - t)

    def ours() -> float:
        m = TactileCNN()
        t = time.perf_counter()
        train_direction(m, x, y, xt, yt, TrainConfig(batch_size=BATCH, epochs=1), g)
        return N / (time.perf_counter() - t)

    bare(), ours()  # warm-up
    runs_bare, runs_ours = [], []
    for _ in range(3):  # interleaved, so both see the same machine load
        runs_bare.append(bare())
        runs_ours.append(ours())
    ib, io = float(np.median(runs_bare)), float(np.median(runs_ours))
    # one frame through image + CNN + MVE
    torch.manual_seed(0)
    est = DirectionEstimator(TactileCNN(), TactileCNN(head="variance"), baseline_frames=1,
                             gate_threshold=0.0)
    rng = np.random.default_rng(0)
    est.update(0, 2500 + rng.normal(0, 5, 19))
    lat = []
    for k in range(1, 2001):
        r = est.update(k, 2500 + rng.normal(0, 300, 19))
        lat.append(r.latency_ms)
    lat = np.array(lat[100:])
    write_result("bench_cnn", {
        "benchmark": "cnn", "cpus": os.cpu_count(), "threads": 1,
        "training": {"images": N, "batch": BATCH, "bare_loop_images_per_s": round(ib),
                     "ours_images_per_s": round(io), "ours_over_bare": round(io / ib, 3),
                     "at_least_85pct": io / ib >= 0.85, "dtype": "float32"},
        "realtime_frame": {"median_ms": round(float(np.median(lat)), 3),
                           "p99_ms": round(float(np.percentile(lat, 99)), 3),
                           "p99_under_1ms": float(np.percentile(lat, 99)) < 1.0,
                           "dissertation_ms": 1.8, "sample_period_ms": 10.0},
    })


if __name__ == "__main__":
    main()
