"""The Chapter 3 networks: a CNN that regresses the direction (sin, cos) of a perturbation from
one tactile image, and an MVE network that estimates the variance of that estimate.

Read top to bottom: the network (3.3.3), the losses (eqs. 3.2 and 3.3), the training loop and
the three MVE phases (3.3.4). Plain torch, no framework; everything a real robot needs to load
the weights and run them is here. The uncertainty of eq. 3.4 and the angular metrics are numpy
(stages/tactile/evaluation.py).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F


@dataclass
class TrainConfig:
    lr: float = 1e-4
    weight_decay: float = 1e-3
    batch_size: int = 256
    epochs: int = 15
    precision: str = "fp32"   # "fp32" (reproducible) or "bf16" (autocast; native bf16 CPUs)
    # the networks' activations in memory: "channels_last" (NHWC: 1.16x the training step of
    # "contiguous" NCHW on an AMD EPYC, benchmarks/bench_kernels.py) or "contiguous"
    memory_format: str = "channels_last"
    # how training computes the convolutions' gradients: "gemm" (conv3's weight and input
    # gradients as oneDNN matrix products over its patches, conv1's and conv2's by oneDNN's
    # convolution backward: 1.14x the fp32 step under the portable pin, AMD EPYC,
    # benchmarks/bench_kernels.py) or "onednn" (autograd's own convolution backward for all
    # three: the published run before 2026-12-24). The forward pass, and every prediction, is
    # the same in both.
    conv_grad: str = "gemm"


MEMORY_FORMATS = ("channels_last", "contiguous")
CONV_GRADS = ("gemm", "onednn")


def prepare(cfg: TrainConfig, *nets: nn.Module):
    """Put ``nets`` in the config's memory format and gradient path for training; the torch
    memory format their inputs take."""
    if cfg.conv_grad not in CONV_GRADS:
        raise ValueError(f"conv_grad = {cfg.conv_grad!r}: expected one of {', '.join(CONV_GRADS)}")
    for net in nets:
        net.conv_grad = cfg.conv_grad
    return in_memory_format(cfg, *nets)


def in_memory_format(cfg: TrainConfig, *nets: nn.Module):
    """Put ``nets`` in the config's memory format; the torch format their inputs take."""
    if cfg.memory_format not in MEMORY_FORMATS:
        raise ValueError(f"memory_format = {cfg.memory_format!r}: expected one of "
                         f"{', '.join(MEMORY_FORMATS)}")
    fmt = getattr(torch, cfg.memory_format + ("_format" if cfg.memory_format == "contiguous"
                                              else ""))
    for net in nets:
        net.to(memory_format=fmt)
    return fmt


# -- precision and device ---------------------------------------------------------------------

PRECISIONS = ("fp32", "bf16")
BF16_FLAGS = ("amx_bf16", "avx512_bf16")


def bf16_unsupported() -> str | None:
    """Why bf16 training would not run natively on this CPU, or None when it would (the CPU
    has AMX or AVX-512 BF16; elsewhere autocast emulates bf16 and is slower than fp32)."""
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((ln.split(":", 1)[1].split() for ln in f if ln.startswith("flags")), [])
    except OSError:
        flags = []
    if any(fl in flags for fl in BF16_FLAGS):
        return None
    if not flags and torch.ops.mkldnn._is_mkldnn_bf16_supported():
        return None
    return ("this CPU has neither AMX nor AVX-512 BF16 (no native bf16: autocast would emulate "
            "it, slower than fp32)")


def check_precision(precision: str) -> None:
    """ValueError unless ``precision`` can run here."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision {precision!r}: expected one of {', '.join(PRECISIONS)}")
    if precision == "bf16":
        why = bf16_unsupported()
        if why:
            raise ValueError(f"precision \"bf16\": {why}; use \"fp32\"")


def autocast(precision: str, device: str = "cpu"):
    """The context the forward passes and losses of training run in: nothing for fp32, bf16
    autocast for bf16 (weights, gradients and Adam's state stay fp32)."""
    if precision == "fp32":
        return contextlib.nullcontext()
    return torch.autocast(device_type=torch.device(device).type, dtype=torch.bfloat16)


def resolve_device(device: str) -> str:
    """"cpu", "cuda" (an error without one) or "auto" (CUDA when present, else the CPU). On
    CUDA the deterministic settings are on: cuDNN's benchmark off, deterministic algorithms
    (set by the stage context), and the cuBLAS workspace that determinism needs."""
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device not in ("cpu", "cuda"):
        raise ValueError(f"device {device!r}: expected \"auto\", \"cpu\" or \"cuda\"")
    if device == "cuda":
        import os

        if not torch.cuda.is_available():
            raise ValueError("device \"cuda\": torch sees no CUDA device here")
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
        torch.backends.cudnn.benchmark = False
        torch.backends.cudnn.deterministic = True
    return device


# -- the convolutions' gradients by matrix products ---------------------------------------------


def patches(x: torch.Tensor, conv: nn.Conv2d, out_hw: tuple[int, int]) -> torch.Tensor:
    """The input patches each output pixel of ``conv`` sees, one row per (image, row, column)
    of the output, ordered (kernel row, kernel column, channel): what the weight multiplies."""
    (k, _), (s, _), (p, _) = conv.kernel_size, conv.stride, conv.padding
    xh = F.pad(x.permute(0, 2, 3, 1), (0, 0, p, p, p, p))         # N, H, W, C (padded)
    n, _, _, c = xh.shape
    sn, sh, sw, sc = xh.stride()
    oh, ow = out_hw
    return xh.as_strided((n, oh, ow, k, k, c), (sn, s * sh, s * sw, sh, sw, sc)
                         ).reshape(n * oh * ow, k * k * c)


def _onednn_ok(*ts: torch.Tensor) -> bool:
    """Whether oneDNN's float32 CPU kernels take these tensors: float32 on the CPU, outside
    autocast, in a torch built with oneDNN (``_mm``, ``addmm`` and conv3's gradient path)."""
    return (all(t.device.type == "cpu" and t.dtype == torch.float32 for t in ts)
            and torch.backends.mkldnn.is_available() and not torch.is_autocast_enabled("cpu"))


def _mm(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a @ b``; in float32 on the CPU by oneDNN's matrix product (its inner-product
    primitive, which copies a transposed ``a`` before the product but takes a transposed ``b``
    as it is), not MKL's. Under ``isa =
    "portable"`` MKL runs its compatible branch (MKL_CBWR), 2-4x slower at these shapes, while
    oneDNN's JIT kernels are pinned to AVX2 as its convolutions are (pipeline/process.py): as
    fast as MKL's own dispatch (conv3's weight product 16.6 ms against 42.5, AMD EPYC, one
    thread) under the same pin as every other kernel of the step. Elsewhere the plain product."""
    if _onednn_ok(a, b):
        return torch.ops.mkldnn._linear_pointwise(a, b.t(), None, "none", [], "")
    return a @ b


class _Addmm(torch.autograd.Function):
    """``add + x @ w`` with the product and both its gradients by ``_mm`` (oneDNN's)."""

    @staticmethod
    def forward(ctx, add, x, w):
        ctx.save_for_backward(x, w)
        ctx.add_shape = add.shape
        return _mm(x, w).add_(add)

    @staticmethod
    def backward(ctx, g):
        x, w = ctx.saved_tensors
        grad_x = _mm(g, w.t()) if ctx.needs_input_grad[1] else None
        grad_w = None
        if ctx.needs_input_grad[2]:
            # x^T g with the narrower of the two as the transposed first operand, which oneDNN
            # copies (one thread, AMD EPYC: 9.3 against 13.6 ms on Conv_2's (8192, 512) input,
            # 2.2 against 6.4 ms on Conv's (65536, 8) the other way round)
            grad_w = _mm(g.t(), x).t() if x.shape[1] > g.shape[1] else _mm(x.t(), g)
        grad_add = g.sum_to_size(ctx.add_shape) if ctx.needs_input_grad[0] else None
        return grad_add, grad_x, grad_w


def addmm(add: torch.Tensor, x: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """``torch.addmm(add, x, w)`` (``add`` a bias row or a full (n, out) term), in float32 on
    the CPU with the product and its gradients by oneDNN (``_mm``): under ``isa = "portable"``
    torch.addmm and its backward run MKL's compatible branch, about a third of oneDNN's speed
    (benchmarks/bench_force_retrain.py). Elsewhere (autocast, CUDA, other dtypes) torch.addmm."""
    if _onednn_ok(add, x, w):
        return _Addmm.apply(add, x, w)
    return torch.addmm(add, x, w)


class _GemmGradConv(torch.autograd.Function):
    """``conv``'s forward as it is (oneDNN); its backward as matrix products (``_mm``): the
    weight gradient is grad_out^T @ patches, the bias gradient grad_out's sum, and the input
    gradient either oneDNN's (``gemm_input=False``) or grad_out @ W scattered back over the
    patches.

    Why: at conv3's shapes (batch 256 of 5 x 5 inputs to 2 x 2 outputs, 128 -> 256 channels,
    4 x 4 kernels) oneDNN's convolution backward runs at about half its forward's speed on one
    core (weight gradient ~33 ms, input gradient ~26 ms on an AMD EPYC), the matrix products
    at ~19 and ~16 ms. At conv2's and conv1's shapes the patch matrix (26 MB for conv2 at
    batch 256) costs more to gather than the product saves, so the network uses this for conv3
    only (TactileCNN._conv; measured per layer in benchmarks/bench_kernels.py). The two agree
    up to rounding (tests/tactile/test_cnn.py, against autograd's convolution in float64)."""

    @staticmethod
    def forward(ctx, x, weight, bias, conv, gemm_input):
        ctx.save_for_backward(x, weight)
        ctx.conv, ctx.gemm_input = conv, gemm_input
        return F.conv2d(x, weight, bias, conv.stride, conv.padding)

    @staticmethod
    def backward(ctx, grad_out):
        x, weight = ctx.saved_tensors
        conv = ctx.conv
        n, c_out, oh, ow = grad_out.shape
        c_in, k, s, p = x.shape[1], conv.kernel_size[0], conv.stride[0], conv.padding[0]
        g = grad_out.permute(0, 2, 3, 1).reshape(n * oh * ow, c_out)
        grad_w = _mm(g.t(), patches(x, conv, (oh, ow))).view(c_out, k, k, c_in).permute(0, 3, 1, 2)
        grad_x = None
        if ctx.needs_input_grad[0]:
            if ctx.gemm_input:
                cols = _mm(g, weight.permute(0, 2, 3, 1).reshape(c_out, k * k * c_in)
                           ).view(n, oh, ow, k, k, c_in)
                h, w = x.shape[2:]
                xp = grad_out.new_zeros(n, h + 2 * p, w + 2 * p, c_in)
                for i in range(k):
                    for j in range(k):
                        xp[:, i: i + s * oh: s, j: j + s * ow: s] += cols[:, :, :, i, j]
                grad_x = xp[:, p: p + h, p: p + w].permute(0, 3, 1, 2)
            else:
                grad_x = torch.ops.aten.convolution_backward(
                    grad_out, x, weight, None, list(conv.stride), list(conv.padding),
                    list(conv.dilation), False, [0, 0], conv.groups, [True, False, False])[0]
        return grad_x, grad_w, g.sum(0), None, None


# -- the network ---------------------------------------------------------------------------------


class TactileCNN(nn.Module):
    """20 x 20 image(s) -> 2 outputs. conv 64 4x4/2, conv 128 4x4/2 + BN, conv 256 4x4/2 + BN,
    leaky ReLU after each, padding 1 (20 -> 10 -> 5 -> 2: 1,024 features), one linear layer.

    ``head="direction"``: the outputs are normalised to a unit (sin, cos) vector;
    ``head="variance"``: an exponential makes them positive variances (the MVE network).
    ``scale`` divides the input (the training images' standard deviation, stored with the
    weights so the network takes raw electrode-change images).
    """

    def __init__(self, in_channels: int = 1, head: str = "direction"):
        super().__init__()
        if head not in ("direction", "variance"):
            raise ValueError(f"head {head!r}: expected 'direction' or 'variance'")
        self.head = head
        self.conv1 = nn.Conv2d(in_channels, 64, 4, stride=2, padding=1)
        self.conv2 = nn.Conv2d(64, 128, 4, stride=2, padding=1)
        self.bn2 = nn.BatchNorm2d(128)
        self.conv3 = nn.Conv2d(128, 256, 4, stride=2, padding=1)
        self.bn3 = nn.BatchNorm2d(256)
        self.fc = nn.Linear(256 * 2 * 2, 2)
        self.register_buffer("scale", torch.ones(()))
        self.conv_grad = "onednn"      # how training computes the gradients (TrainConfig sets it)

    def _conv(self, conv: nn.Conv2d, x: torch.Tensor, gemm_input: bool) -> torch.Tensor:
        if (self.conv_grad == "gemm" and conv is self.conv3 and torch.is_grad_enabled()
                and conv.weight.requires_grad and _onednn_ok(x)):
            return _GemmGradConv.apply(x, conv.weight, conv.bias, conv, gemm_input)
        return conv(x)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x / self.scale
        # conv3's gradients by matrix products under "gemm" (_GemmGradConv: where they gain)
        x = F.leaky_relu(self._conv(self.conv1, x, False))
        x = F.leaky_relu(self.bn2(self._conv(self.conv2, x, False)))
        x = F.leaky_relu(self.bn3(self._conv(self.conv3, x, True)))
        out = self.fc(x.flatten(1))
        if self.head == "direction":
            return F.normalize(out, dim=1)   # (sin, cos) on the unit circle
        return torch.exp(out)                # (var_sin, var_cos) > 0


# -- losses ---------------------------------------------------------------------------------------


def mse_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Eq. 3.2, averaged over the batch and the two outputs."""
    return ((pred - target) ** 2).mean()


def mve_loss(mean: torch.Tensor, var: torch.Tensor, target: torch.Tensor,
             beta: float = 0.0) -> torch.Tensor:
    """Eq. 3.3 (the Gaussian negative log-likelihood up to a constant), averaged per value.

    ``beta > 0`` weights each term by var**beta (not differentiated): the beta-NLL of Seitzer
    et al. 2022, which stops the 1/var factor from letting the lowest-variance samples drive
    the mean network."""
    nll = 0.5 * (torch.log(var) + (target - mean) ** 2 / var)
    if beta:
        nll = nll * var.detach() ** beta
    return nll.mean()


# -- training -------------------------------------------------------------------------------------


def iterate_batches(n: int, batch_size: int, generator: torch.Generator):
    """Shuffled index batches over all images (trials and time steps mixed), one epoch."""
    order = torch.randperm(n, generator=generator)
    for i in range(0, n, batch_size):
        yield order[i: i + batch_size]


@torch.no_grad()
def predict(model: nn.Module, images: torch.Tensor, batch_size: int = 256) -> torch.Tensor:
    """The model's outputs on ``images`` in eval mode, ``batch_size`` at a time (256: 1.36x the
    images per second of 2048 on an AMD EPYC, benchmarks/bench_kernels.py; the last bits
    depend on it)."""
    model.eval()
    return torch.cat([model(images[i: i + batch_size]) for i in range(0, len(images),
                                                                       batch_size)])


def train_direction(model: TactileCNN, x: torch.Tensor, y: torch.Tensor, x_test: torch.Tensor,
                    y_test: torch.Tensor, cfg: TrainConfig, generator: torch.Generator
                    ) -> tuple[list[float], list[float]]:
    """Adam on the MSE (eq. 3.2). Returns the training-batch MSE per iteration and the test
    MSE per epoch (Figure 3.4)."""
    fmt = prepare(cfg, model)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    batch_mse, test_mse = [], []
    for _ in range(cfg.epochs):
        model.train()
        for idx in iterate_batches(len(x), cfg.batch_size, generator):
            with autocast(cfg.precision, x.device.type):
                out = model(x[idx].contiguous(memory_format=fmt))
            loss = mse_loss(out.float(), y[idx])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            batch_mse.append(loss.item())
        test_mse.append(float(mse_loss(predict(model, x_test), y_test)))
    return batch_mse, test_mse


class FrozenOutputs:
    """A frozen (eval-mode) network's outputs on fixed images, looked up by index batch.

    Computed once per batch size the epoch loop uses, each image inside a batch of exactly that
    size (the last one padded with other images): the CPU kernels, and with them the last bits,
    depend on the batch size but not on the other images of the batch, so ``frozen[idx]``
    equals ``net(x[idx])`` bit for bit at a fraction of the cost."""

    def __init__(self, net: nn.Module, x: torch.Tensor):
        self.net, self.x = net, x
        self.by_size: dict[int, torch.Tensor] = {}

    @torch.no_grad()
    def _at(self, size: int) -> torch.Tensor:
        self.net.eval()
        out = []
        for i in range(0, len(self.x), size):
            chunk = self.x[i: i + size]
            if len(chunk) < size:
                chunk = torch.cat([chunk, self.x[: size - len(chunk)]])
            out.append(self.net(chunk)[: min(size, len(self.x) - i)])
        return torch.cat(out)

    def __getitem__(self, idx: torch.Tensor) -> torch.Tensor:
        n = len(idx)
        if n not in self.by_size:
            self.by_size[n] = self._at(n)
        return self.by_size[n][idx]


def train_mve(mean_net: TactileCNN, var_net: TactileCNN, x: torch.Tensor, y: torch.Tensor,
              cfg: TrainConfig, variance_epochs: int, joint_epochs: int,
              generator: torch.Generator, *, joint_lr_factor: float,
              joint_beta: float) -> list[float]:
    """Phases 2 and 3 of Nix and Weigend, after the mean network's own training (phase 1):
    the variance network alone with the mean frozen, on eq. 3.3; then both jointly, at
    ``joint_lr_factor`` times the learning rate and with eq. 3.3 weighted by var**joint_beta
    (the beta-NLL; 0 is eq. 3.3 as printed, under which the 1/var factor of the most certain
    samples pulled the mean network off and every variance grew: params.toml uses 0.5 and a
    tenth of the learning rate). The variance output's bias starts at log(MSE) of the trained
    mean (Sluijterman et al.)."""
    fmt = prepare(cfg, mean_net, var_net)
    x = x.contiguous(memory_format=fmt)
    frozen = FrozenOutputs(mean_net, x)  # phase 2's mean: computed once, not every epoch
    with torch.no_grad():
        resid = ((predict(mean_net, x) - y) ** 2).mean(dim=0)
        var_net.fc.weight.mul_(0.01)
        var_net.fc.bias.copy_(torch.log(resid.clamp_min(1e-8)))
    losses = []
    for phase, epochs in (("variance", variance_epochs), ("joint", joint_epochs)):
        joint = phase == "joint"
        params = list(var_net.parameters()) + (list(mean_net.parameters()) if joint else [])
        opt = torch.optim.Adam(params, lr=cfg.lr * (joint_lr_factor if joint else 1.0),
                               weight_decay=cfg.weight_decay)
        for _ in range(epochs):
            var_net.train()
            mean_net.train(phase == "joint")
            for idx in iterate_batches(len(x), cfg.batch_size, generator):
                with autocast(cfg.precision, x.device.type):
                    mean = mean_net(x[idx]) if joint else frozen[idx]
                    var = var_net(x[idx])
                loss = mve_loss(mean.float(), var.float(), y[idx], joint_beta if joint else 0.0)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                losses.append(loss.item())
    return losses
