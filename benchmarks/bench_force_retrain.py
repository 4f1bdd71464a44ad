"""Training the ICRA 2019 network (tactile.force_retrain): ours against the plain torch port.

Issue 17 target: the paper stage (20,000 samples x 15 epochs, batch 256) in at most 5 minutes.
Ours (stages/tactile/force_net.py) runs every stride-2 convolution as one matrix product on an
input reordered into nested 2 x 2 x 2 blocks; the baseline is the straightforward port with
nn.Conv3d / nn.Conv2d and a concatenation, built here from the same weights. Both train on the
same batches with the stage's loss and optimiser, one thread, in alternating rounds (the
machine is shared: the ratio of the medians is the figure). Before timing, both compute the
same forward pass and gradients (relative differences printed).

Under the instruction-set pin the stages run under (`isa = "portable"`, pipeline/process.py:
MKL in its compatible branch, about a third of its own dispatch's speed at these shapes), and
beside the previous kernels of ours ("ours_mkl": torch.addmm, MKL's, and the 12-axis permute
of the grids; the stage's until 2026-12-25) against which the current ones (every product and
its gradients by oneDNN, stages.tactile.cnn.addmm, and the grids by one gather) are measured.
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np
from common import REPO, write_result

sys.path.insert(0, str(REPO))

SAMPLES, BATCH, ROUNDS = 4096, 256, 5


def conv_port(weights: dict[str, np.ndarray]):
    """The network as nn.Conv3d layers on channels-first grids (torch's kernel layout)."""
    import torch
    from torch import nn

    F = torch.nn.functional

    def conv(name, dims):
        k = weights[f"{name}/weights"]
        m = (nn.Conv3d if dims == 3 else nn.Conv2d)(k.shape[-2], k.shape[-1], 2, stride=2)
        order = (4, 3, 0, 1, 2) if dims == 3 else (3, 2, 0, 1)
        m.weight.data = torch.from_numpy(np.ascontiguousarray(k.transpose(order)))
        m.bias.data = torch.from_numpy(weights[f"{name}/biases"].copy())
        return m

    def dense(name):
        k = weights[f"{name}/weights"]
        m = nn.Linear(*k.shape)
        m.weight.data = torch.from_numpy(np.ascontiguousarray(k.T))
        m.bias.data = torch.from_numpy(weights[f"{name}/biases"].copy())
        return m

    class Norm(nn.Module):
        def __init__(self, i):
            super().__init__()
            name = "LayerNorm" if i == 0 else f"LayerNorm_{i}"
            self.g = nn.Parameter(torch.from_numpy(weights[f"{name}/gamma"].copy()))
            self.b = nn.Parameter(torch.from_numpy(weights[f"{name}/beta"].copy()))

        def forward(self, x):
            shape = (1, -1) + (1,) * (x.dim() - 2)
            return torch.relu(F.layer_norm(x, x.shape[1:], eps=1e-12) * self.g.view(shape)
                              + self.b.view(shape))

    class Net(nn.Module):
        def __init__(self):
            super().__init__()
            self.c = nn.ModuleList([conv("Conv", 3), conv("Conv_1", 3), conv("Conv_2", 3),
                                    conv("Conv_3", 3), conv("Conv_4", 2)])
            self.d = nn.ModuleList([dense("fully_connected"), dense("fully_connected_1"),
                                    dense("fully_connected_2")])
            self.n = nn.ModuleList(Norm(i) for i in range(7))

        def forward(self, el, cp):
            a = self.n[0](self.c[0](el[:, None]))
            b = self.n[1](self.c[1](cp[:, None]))
            x = self.n[2](self.c[2](torch.cat([a, b], dim=1)))
            x = self.n[3](self.c[3](x))
            x = self.n[4](self.c[4](x[..., 0]))
            x = self.n[6](self.d[1](self.n[5](self.d[0](x.flatten(1)))))
            return self.d[2](x)

    return Net().train()


def tf_gradients(net) -> dict[str, np.ndarray]:
    """The conv port's gradients under the checkpoint's names and layouts."""
    out = {}
    for m, name in zip(net.c, ("Conv", "Conv_1", "Conv_2", "Conv_3", "Conv_4"), strict=True):
        g = m.weight.grad.numpy()
        out[f"{name}/weights"] = g.transpose((2, 3, 4, 1, 0) if g.ndim == 5 else (2, 3, 1, 0))
        out[f"{name}/biases"] = m.bias.grad.numpy()
    for m, name in zip(net.d, ("fully_connected", "fully_connected_1", "fully_connected_2"),
                       strict=True):
        out[f"{name}/weights"] = m.weight.grad.numpy().T
        out[f"{name}/biases"] = m.bias.grad.numpy()
    for i, m in enumerate(net.n):
        name = "LayerNorm" if i == 0 else f"LayerNorm_{i}"
        out[f"{name}/gamma"], out[f"{name}/beta"] = m.g.grad.numpy(), m.b.grad.numpy()
    return out


def _permuted(grid, order):
    """The grids' blocked order by the 12-axis permute (the stage's until 2026-12-25)."""
    from stages.tactile.force_net import _BLOCKED

    n = len(grid)
    return grid.reshape(n, *(2,) * 11).permute(_BLOCKED).reshape(n * 256, 8)


def previous_model(weights):
    """build_model with the kernels it had until 2026-12-25: torch.addmm and the permute."""
    import torch

    from stages.tactile import cnn, force_net

    kept = cnn.addmm, force_net._blocked
    cnn.addmm = torch.addmm                     # build_model binds it when called
    try:
        model = force_net.build_model(weights)
    finally:
        cnn.addmm = kept[0]
    forward = model.forward

    def previous_forward(*a):                   # forward looks _blocked up when it runs
        force_net._blocked = _permuted
        try:
            return forward(*a)
        finally:
            force_net._blocked = kept[1]
    model.forward = previous_forward
    return model


def main() -> None:
    from pipeline.process import pin_isa

    pin_isa("portable")                         # before torch is loaded, as a stage does
    import torch

    from stages.tactile.force_net import build_model, voxelise
    from stages.tactile.sim.force_data import random_weights, simulate, weighted_loss

    torch.set_num_threads(1)
    data = simulate(SAMPLES, np.random.default_rng(0))
    el, cp = (torch.from_numpy(g) for g in voxelise(data["tared"]))
    f, nrm = torch.from_numpy(data["force"]), torch.from_numpy(data["normal"])
    w = random_weights(np.random.default_rng(1))
    models = {"ours": build_model(w).train(), "ours_mkl": previous_model(w).train(),
              "conv_port": conv_port(w)}
    # the same function: outputs and the loss's gradient on one batch
    outs, grads = {}, {}
    for k, m in models.items():
        out = m(el[:BATCH], cp[:BATCH])
        weighted_loss(out, f[:BATCH], nrm[:BATCH]).backward()
        outs[k] = out.detach().numpy()
        grads[k] = tf_gradients(m) if k == "conv_port" else {
            n: p.grad.numpy() for n, p in m.tf_variables().items()}
        m.zero_grad(set_to_none=True)
    ref = outs["conv_port"]

    def rel(k):
        return (float(np.abs(outs[k] - ref).max() / np.abs(ref).max()),
                max(float(np.abs(g - grads["conv_port"][n]).max()
                          / max(np.abs(grads["conv_port"][n]).max(), 1e-30))
                    for n, g in grads[k].items()))
    out_rel, grad_rel = rel("ours")
    out_rel_mkl, grad_rel_mkl = rel("ours_mkl")
    opts = {k: torch.optim.Adam(m.parameters(), lr=1e-3) for k, m in models.items()}
    rates: dict[str, list[float]] = {k: [] for k in models}
    for _ in range(ROUNDS):
        for k, m in models.items():
            t = time.perf_counter()
            for i in range(0, SAMPLES, BATCH):
                loss = weighted_loss(m(el[i:i + BATCH], cp[i:i + BATCH]), f[i:i + BATCH],
                                     nrm[i:i + BATCH])
                opts[k].zero_grad(set_to_none=True)
                loss.backward()
                opts[k].step()
            rates[k].append(SAMPLES / (time.perf_counter() - t))
    med = {k: float(np.median(v)) for k, v in rates.items()}
    paper = 20000 * 15
    write_result("bench_force_retrain", {
        "benchmark": "force_retrain", "isa": "portable", "cpus": os.cpu_count(), "threads": 1,
        "batch": BATCH,
        "samples_per_round": SAMPLES, "rounds": ROUNDS,
        "ours_samples_per_s_median": round(med["ours"]),
        "conv_port_samples_per_s_median": round(med["conv_port"]),
        "ours_mkl_samples_per_s_median": round(med["ours_mkl"]),
        "speedup": round(med["ours"] / med["conv_port"], 2),
        "speedup_over_ours_mkl": round(float(np.median(
            [a / b for a, b in zip(rates["ours"], rates["ours_mkl"], strict=True)])), 3),
        "paper_training_min_ours": round(paper / med["ours"] / 60, 1),
        "paper_training_min_conv_port": round(paper / med["conv_port"] / 60, 1),
        "output_max_rel_diff": out_rel, "gradient_max_rel_diff": grad_rel,
        "ours_mkl_output_max_rel_diff": out_rel_mkl, "ours_mkl_gradient_max_rel_diff": grad_rel_mkl,
    })


if __name__ == "__main__":
    main()
