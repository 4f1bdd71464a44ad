"""The training kernels on a real paper fold (issue 34, item 3): epochs of the direction CNN on
fold 1 of a paper tactile.images@ch3, under the kernels the stages ran before 2026-12-24
(`conv_grad = "onednn"`, deterministic mode's NaN fill on) and under the stages' kernels now
(params.toml's `conv_grad`, the fill off as pipeline.context.configure_torch sets it), in
turn in one process, so a slower or faster machine hits both alike. benchmarks/bench_kernels.py
measures the same on synthetic batches; this is the check on the data, batches, test-set
evaluation and Adam of the stage itself (stages/tactile/cnn.py, train_direction).

Reported: each epoch's seconds, the median over the rounds of the ratio within a round (the
previous kernels' epoch over the current's), and the CPU model. Needs a paper-profile
tactile.images@ch3 (`mfm run tactile.images@ch3 --profile paper`); skipped with a note when it
is missing. Usage: python benchmarks/bench_fold_kernels.py [--images DIR] [--rounds N]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

from bench_precision_fold import _not_paper
from common import REPO, write_result

sys.path.insert(0, str(REPO))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=Path, default=REPO / "artifacts" / "tactile.images@ch3")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    out: dict = {"benchmark": "fold_kernels"}
    why = _not_paper(args.images)
    if why:
        out["skipped"] = why
        write_result("fold_kernels", out)
        return
    from pipeline.process import pin_isa

    pin_isa("portable")                          # before torch is loaded, as a stage does
    from pipeline.context import configure_torch
    from pipeline.params import load_params

    torch = configure_torch(1, 12345)
    import torch.utils.deterministic as det

    from stages.tactile.cnn import TactileCNN, TrainConfig, train_direction
    from stages.tactile.steps.cnn import load_images

    c = load_params(REPO / "params.toml", "paper").values
    x, y, rows = load_images(args.images, c["tactile.cnn.channels"], c["tactile.cnn.sensor"])
    test = rows["fold"] == 0
    xt, yt = torch.from_numpy(x[~test]), torch.from_numpy(y[~test])
    xs, ys = torch.from_numpy(x[test]), torch.from_numpy(y[test])
    scale = float(xt.std()) or 1.0
    variants = {"previous": ("onednn", True), "stages": (c["tactile.cnn.conv_grad"], False)}
    secs: dict[str, list[float]] = {k: [] for k in variants}
    for r in range(args.rounds):
        for name, (grad, fill) in variants.items():
            det.fill_uninitialized_memory = fill
            torch.manual_seed(r)
            g = torch.Generator().manual_seed(r)
            net = TactileCNN(in_channels=x.shape[1])
            net.scale.fill_(scale)
            cfg = TrainConfig(lr=c["tactile.cnn.lr"], weight_decay=c["tactile.cnn.weight_decay"],
                              batch_size=c["tactile.cnn.batch_size"], epochs=1,
                              memory_format=c["tactile.cnn.memory_format"], conv_grad=grad)
            t = time.perf_counter()
            train_direction(net, xt, yt, xs, ys, cfg, g)
            secs[name].append(time.perf_counter() - t)
    det.fill_uninitialized_memory = False
    out.update({
        "images": {"train": int(len(xt)), "test": int(len(xs))}, "rounds": args.rounds,
        "variants": {k: {"conv_grad": v[0], "nan_fill": v[1]} for k, v in variants.items()},
        "epoch_s": {k: [round(s, 1) for s in v] for k, v in secs.items()},
        "speed_ratio_stages_over_previous": round(statistics.median(
            a / b for a, b in zip(secs["previous"], secs["stages"], strict=True)), 3),
        "note": "one thread, isa portable, one epoch each, the variants in turn in one process"})
    write_result("fold_kernels", out)


if __name__ == "__main__":
    main()
