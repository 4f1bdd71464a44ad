"""Are the machine's cores independent? The plan (`mfm dag --critical-path`) predicts N cores as
N times one core's work; that holds only if two training processes do not slow each other
(shared caches, memory bandwidth, SMT siblings behind the virtual CPUs).

A paper training step of the direction CNN (batch 256 of 20 x 20 images, one thread, the stages'
kernels and instruction-set pin) is timed in one process alone, then in as many processes at
once as there are cores (at most 4), then alone again. Reported: each run's median step in ms,
and the ratio alone / together (1.0: independent cores; 0.5: two processes share one core).
Usage: python benchmarks/bench_cores.py [--steps N]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys

from common import REPO, write_result

STEP = """
import sys, time
sys.path.insert(0, {repo!r})
from pipeline.process import pin_isa
pin_isa("portable")
from pipeline.context import configure_torch
torch = configure_torch(1, 1)
from stages.tactile.cnn import TactileCNN, TrainConfig, mse_loss, prepare
net = TactileCNN()
fmt = prepare(TrainConfig(), net)
g = torch.Generator().manual_seed(0)
x = torch.randn(256, 1, 20, 20, generator=g).contiguous(memory_format=fmt)
y = torch.nn.functional.normalize(torch.randn(256, 2, generator=g), dim=1)
opt = torch.optim.Adam(net.parameters(), lr=1e-4)
ts = []
for k in range({steps} + 5):
    t = time.perf_counter()
    loss = mse_loss(net(x), y)
    opt.zero_grad()
    loss.backward()
    opt.step()
    if k >= 5:
        ts.append(time.perf_counter() - t)
ts.sort()
print(ts[len(ts) // 2])
"""


def run(copies: int, steps: int) -> list[float]:
    code = STEP.format(repo=str(REPO), steps=steps)
    procs = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
             for _ in range(copies)]
    out = [p.communicate()[0] for p in procs]
    if any(p.returncode for p in procs):
        raise SystemExit("a step process failed")
    return [1e3 * float(o) for o in out]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=60)
    args = ap.parse_args()
    copies = max(1, min(4, os.cpu_count() or 1))
    first = run(1, args.steps)[0]
    together = run(copies, args.steps)
    last = run(1, args.steps)[0]
    alone = statistics.mean([first, last])
    write_result("cores", {
        "benchmark": "cores", "copies": copies, "steps": args.steps,
        "alone_ms": [round(first, 1), round(last, 1)],
        "together_ms": [round(t, 1) for t in together],
        "alone_over_together": round(alone / statistics.mean(together), 3)})


if __name__ == "__main__":
    main()
