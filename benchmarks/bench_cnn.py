"""CNN speed: training throughput, precision, the MVE's frozen mean, and real-time latency.

Every figure is a ratio of two things timed in this run, interleaved (the machine is shared):
- our training loop against a bare forward+backward loop of the same model and batch (issue 6:
  at least 85 %);
- the training step at batch 256, one thread: bf16 autocast and channels_last fp32 against
  fp32 (issue 17: bf16 at least 1.4x where the CPU has native bf16; elsewhere bf16 is refused
  by the stages and not timed here);
- MVE phase 2 with the frozen mean network's outputs computed once against rerunning the mean
  network on every batch (issue 17);
- one frame through the real-time path (FastNets: image + CNN + MVE in numpy) against the same
  frame through the two torch models (the 0.72 ratio docs/cnn.md quoted), and the path's
  median and p99 latency (aim: p99 under 1 ms; the dissertation 1.8 ms, the sample period
  10 ms).
The CPU model is recorded beside every absolute time.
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
    precision = bench_precision(torch, x, y)
    mve = bench_mve_phase2(torch, x, y)
    fast = bench_fastnets(torch)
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
        "precision": precision, "mve_phase2": mve, "realtime_fastnets_vs_torch": fast,
        "training": {"images": N, "batch": BATCH, "bare_loop_images_per_s": round(ib),
                     "ours_images_per_s": round(io), "ours_over_bare": round(io / ib, 3),
                     "at_least_85pct": io / ib >= 0.85, "dtype": "float32"},
        "realtime_frame": {"median_ms": round(float(np.median(lat)), 3),
                           "p99_ms": round(float(np.percentile(lat, 99)), 3),
                           "p99_under_1ms": float(np.percentile(lat, 99)) < 1.0,
                           "dissertation_ms": 1.8, "sample_period_ms": 10.0},
    })


def _step_rate(torch, model, x, y, precision: str, steps: int = 30) -> float:
    """Images per second of the training step (forward, loss, backward, Adam) at BATCH."""
    from stages.tactile.cnn import autocast, mse_loss

    opt = torch.optim.Adam(model.parameters(), lr=1e-4, weight_decay=1e-3)
    xs = [x[i * BATCH:(i + 1) * BATCH] for i in range(steps)]
    ys = [y[i * BATCH:(i + 1) * BATCH] for i in range(steps)]
    t = time.perf_counter()
    for xb, yb in zip(xs, ys, strict=True):
        with autocast(precision):
            out = model(xb)
        loss = mse_loss(out.float(), yb)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return steps * BATCH / (time.perf_counter() - t)


def bench_precision(torch, x, y) -> dict:
    from stages.tactile.cnn import TactileCNN, bf16_unsupported

    why = bf16_unsupported()
    variants = {"fp32": (False, "fp32"), "channels_last_fp32": (True, "fp32")}
    if why is None:
        variants["bf16"] = (False, "bf16")
    rates: dict[str, list[float]] = {k: [] for k in variants}
    models = {}
    for k, (cl, _p) in variants.items():
        m = TactileCNN()
        models[k] = m.to(memory_format=torch.channels_last) if cl else m
    for k, (cl, p) in variants.items():  # warm-up
        xx = x.contiguous(memory_format=torch.channels_last) if cl else x
        _step_rate(torch, models[k], xx, y, p, steps=5)
    for _ in range(3):
        for k, (cl, p) in variants.items():
            xx = x.contiguous(memory_format=torch.channels_last) if cl else x
            rates[k].append(_step_rate(torch, models[k], xx, y, p))
    med = {k: float(np.median(v)) for k, v in rates.items()}
    out = {f"{k}_images_per_s": round(v) for k, v in med.items()}
    out["channels_last_over_fp32"] = round(med["channels_last_fp32"] / med["fp32"], 3)
    if "bf16" in med:
        out["bf16_over_fp32"] = round(med["bf16"] / med["fp32"], 3)
        out["bf16_at_least_1.4x"] = med["bf16"] / med["fp32"] >= 1.4
    else:
        out["bf16"] = f"not timed: {why}"
    out["batch"] = BATCH
    return out


def bench_mve_phase2(torch, x, y, epochs: int = 5) -> dict:
    """Phase 2 over 5,120 images for ``epochs`` epochs: the frozen mean network's outputs
    computed once and looked up (ours, the table's cost included) against rerunning the mean
    network on every batch (before); the same batches."""
    from stages.tactile.cnn import FrozenOutputs, TactileCNN, iterate_batches, mve_loss

    n = 20 * BATCH
    xs, ys = x[:n], y[:n]
    mean_net, var_net = TactileCNN().eval(), TactileCNN(head="variance")
    opt = torch.optim.Adam(var_net.parameters(), lr=1e-4)

    def phase(lookup: bool, n_epochs: int) -> float:
        g = torch.Generator()
        g.manual_seed(0)
        t = time.perf_counter()
        frozen = FrozenOutputs(mean_net, xs) if lookup else None
        for _ in range(n_epochs):
            for idx in iterate_batches(n, BATCH, g):
                if lookup:
                    mean = frozen[idx]
                else:
                    with torch.no_grad():
                        mean = mean_net(xs[idx])
                loss = mve_loss(mean, var_net(xs[idx]), ys[idx])
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
        return time.perf_counter() - t

    phase(True, 1), phase(False, 1)
    before, ours = [], []
    for _ in range(3):
        before.append(phase(False, epochs))
        ours.append(phase(True, epochs))
    b, o = float(np.median(before)), float(np.median(ours))
    return {"images": n, "epochs": epochs, "rerun_mean_s": round(b, 3),
            "frozen_once_s": round(o, 3), "speedup": round(b / o, 3)}


def bench_fastnets(torch) -> dict:
    """The same 500 frames through FastNets (both networks in numpy) and the torch models."""
    from stages.tactile.cnn import TactileCNN
    from stages.tactile.realtime import FastNets

    torch.manual_seed(0)
    mean_net, var_net = TactileCNN().eval(), TactileCNN(head="variance").eval()
    fast = FastNets([mean_net, var_net])
    imgs = np.random.default_rng(1).normal(0, 300, (500, 1, 20, 20)).astype(np.float32)

    def run_fast() -> float:
        t = time.perf_counter()
        for im in imgs:
            fast(im)
        return (time.perf_counter() - t) / len(imgs) * 1e3

    def run_torch() -> float:
        t = time.perf_counter()
        with torch.no_grad():
            for im in imgs:
                xb = torch.from_numpy(im[None])
                mean_net(xb), var_net(xb)
        return (time.perf_counter() - t) / len(imgs) * 1e3

    run_fast(), run_torch()
    f, tt = [], []
    for _ in range(5):
        f.append(run_fast())
        tt.append(run_torch())
    fm, tm = float(np.median(f)), float(np.median(tt))
    out = fast(imgs[0])
    with torch.no_grad():
        ref = mean_net(torch.from_numpy(imgs[:1]))[0].numpy()
    return {"frames": len(imgs), "fastnets_ms_per_frame": round(fm, 4),
            "torch_ms_per_frame": round(tm, 4), "fastnets_over_torch": round(fm / tm, 3),
            "max_abs_diff_direction": float(np.abs(out[0] - ref).max())}


if __name__ == "__main__":
    main()
