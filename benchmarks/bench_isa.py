"""The cost of the instruction-set pin (params ``isa``; pipeline/process.py), as a ratio in one
run: CNN training steps at the paper fold's shape (batch 256, 20 x 20 images, one thread) in a
fresh process pinned ``portable`` and one ``native``, alternated three times each; and whether
the two give the same weights on this CPU (on an AVX2-only CPU ATen and oneDNN run AVX2 either
way; MKL's compatible branch may move the last bits)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from common import REPO, write_result

STEPS = 30
SCRIPT = f"""
import hashlib, json, sys, time
sys.path.insert(0, {str(REPO)!r})
from pipeline.process import pin_isa, limit_threads
pin_isa(sys.argv[1])
limit_threads(1)
from pipeline.context import configure_torch
torch = configure_torch(1, 0)
from stages.tactile.cnn import TactileCNN
m = TactileCNN()
g = torch.Generator().manual_seed(1)
x = torch.randn(256, 1, 20, 20, generator=g)
y = torch.nn.functional.normalize(torch.randn(256, 2, generator=g), dim=1)
opt = torch.optim.Adam(m.parameters(), 1e-3)
for i in range({STEPS} + 3):
    if i == 3:
        t0 = time.perf_counter()   # the first steps warm the kernels up
    opt.zero_grad()
    loss = ((m(x) - y) ** 2).mean()
    loss.backward()
    opt.step()
dt = (time.perf_counter() - t0) / {STEPS}
h = hashlib.sha256(b"".join(p.detach().numpy().tobytes() for p in m.parameters())).hexdigest()
print(json.dumps({{"step_s": dt, "weights": h,
                  "capability": torch.backends.cpu.get_cpu_capability()}}))
"""


def one(level: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in (
        "ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA", "DNNL_MAX_CPU_ISA", "MKL_CBWR")}
    r = subprocess.run([sys.executable, "-c", SCRIPT, level], capture_output=True, text=True,
                       env=env, check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> int:
    runs: dict[str, list[dict]] = {"portable": [], "native": []}
    for _ in range(3):
        for level in ("native", "portable"):
            runs[level].append(one(level))
    best = {k: min(r["step_s"] for r in v) for k, v in runs.items()}
    write_result("bench_isa", {
        "steps": STEPS,
        "step_s_best": {k: round(v, 4) for k, v in best.items()},
        "portable_over_native": round(best["portable"] / best["native"], 3),
        "same_weights": runs["portable"][0]["weights"] == runs["native"][0]["weights"],
        "repeatable": all(len({r["weights"] for r in v}) == 1 for v in runs.values()),
        "torch_capability": {k: v[0]["capability"] for k, v in runs.items()},
        "note": "best of 3 alternated fresh processes per level; the ratio is the pin's cost on "
                "this CPU kind",
    })
    return 0


if __name__ == "__main__":
    sys.exit(main())
