"""Training kernels on the paper fold's shape (issue 34, item 3): what the CPU path gains from
channels_last, from turning off deterministic mode's NaN fill of new tensors, from the
convolutions' gradients as oneDNN matrix products (tactile.cnn.conv_grad = "gemm": conv3's, as
the stages run, and on conv2 and conv3 or on all three layers, measured and not used), from
torch.compile (inductor's CPU code), and from a larger test-time batch.

Every figure is a ratio against the bare loop timed in the same run, interleaved (rounds of
each variant in turn), at the stage's settings: one thread, deterministic algorithms, batch 256,
one input channel, Adam. A variant is worth keeping at >= 1.1x. torch.compile's compile time is
reported beside its ratio, with what it costs a paper fold (2,985 training steps: 15 epochs
of 199 batches, ~50,800 training images at 256) and the ten fold processes of a rebuild (each
compiles anew; inductor's on-disk cache makes a second run's compile shorter).
Results in benchmarks/results/kernels.json, the CPU model beside every absolute time.

The kernels run under the instruction-set pin the stages run under (`--isa portable`, the
params' default: ATen and oneDNN at AVX2, MKL_CBWR = COMPATIBLE; pipeline/process.py), or
with each library's own dispatch (`--isa native`, results/kernels-native.json). The gradient
products are oneDNN's (stages/tactile/cnn.py, `_mm`), held at AVX2 by the same pin as its
convolutions; MKL's products, under the pin's compatible branch, were 0.66x (docs/cnn.md).
"""

from __future__ import annotations

import statistics
import sys
import time
import types

from common import REPO, write_result

sys.path.insert(0, str(REPO))

BATCH, STEPS, ROUNDS = 256, 10, 20   # short rounds, interleaved: a neighbour's burst hits
#                                     every variant of its round alike
PREDICT_ROUNDS = 5                   # each round 12,800 images at each batch size
FOLD_STEPS = 15 * 199


def _on_layers(layers: tuple[int, ...]):
    """TactileCNN._conv with the matrix-product gradients on conv ``layers`` (1-3) instead of
    conv3 alone (conv3 with its input gradient by product, the others with oneDNN's)."""
    def _conv(self, conv, x, gemm_input):
        import torch

        from stages.tactile.cnn import _GemmGradConv

        if (any(conv is getattr(self, f"conv{i}") for i in layers) and torch.is_grad_enabled()
                and conv.weight.requires_grad):
            return _GemmGradConv.apply(x, conv.weight, conv.bias, conv, conv is self.conv3)
        return conv(x)
    return _conv


def paired(a: list[float], b: list[float]) -> float:
    return statistics.median(x / y for x, y in zip(a, b, strict=True))


def main() -> None:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--isa", choices=("portable", "native"), default="portable",
                    help="the params' isa the kernels run under (default: portable, as the "
                         "stages run)")
    isa = ap.parse_args().isa
    from pipeline.process import pin_isa

    pin_isa(isa)                                # before torch is loaded, as a stage does
    import torch

    from stages.tactile.cnn import TactileCNN, mse_loss, predict

    torch.set_num_threads(1)
    torch.use_deterministic_algorithms(True)
    torch.manual_seed(0)
    x = torch.randn(BATCH * STEPS, 1, 20, 20) * 300
    y = torch.nn.functional.normalize(torch.randn(BATCH * STEPS, 2), dim=1)

    def stepper(model, layout=torch.contiguous_format, fill=True):
        opt = torch.optim.Adam(model.parameters(), lr=1e-4, weight_decay=1e-3)
        xs = [x[i:i + BATCH].contiguous(memory_format=layout) for i in range(0, len(x), BATCH)]
        ys = [y[i:i + BATCH] for i in range(0, len(y), BATCH)]

        def run() -> float:
            # deterministic mode's NaN fill of every new tensor: on in the bare loop (torch's
            # default), off where the stages run (pipeline.context.configure_torch)
            torch.utils.deterministic.fill_uninitialized_memory = fill
            t = time.perf_counter()
            for xb, yb in zip(xs, ys, strict=True):
                loss = mse_loss(model(xb), yb)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
            return STEPS / (time.perf_counter() - t)
        return run

    def net(conv_grad="onednn", layout=torch.contiguous_format, layers=None):
        m = TactileCNN().to(memory_format=layout)
        m.conv_grad = conv_grad
        if layers is not None:                  # the matrix-product gradients on these layers
            m._conv = types.MethodType(_on_layers(layers), m)
        return m

    cl = torch.channels_last
    variants = {"bare": stepper(net()),
                "channels_last": stepper(net(layout=cl), cl),
                "channels_last+no_nan_fill": stepper(net(layout=cl), cl, fill=False),
                # what the stages run (params.toml): conv3's gradients by matrix products
                "channels_last+gemm_grad+no_nan_fill": stepper(net("gemm", cl), cl, fill=False),
                # the matrix products on other layers too: measured, not used
                "channels_last+gemm_grad_conv2_conv3+no_nan_fill": stepper(
                    net("gemm", cl, (2, 3)), cl, fill=False),
                "channels_last+gemm_grad_all+no_nan_fill": stepper(
                    net("gemm", cl, (1, 2, 3)), cl, fill=False)}
    compile_s, compile_error = None, None
    try:
        compiled = torch.compile(net())
        run = stepper(compiled)
        t = time.perf_counter()
        run()                                   # the first pass compiles forward and backward
        compile_s = time.perf_counter() - t
        variants["torch.compile"] = run
    except Exception as e:  # noqa: BLE001 - a compiler missing or refusing is a result too
        compile_error = f"{type(e).__name__}: {str(e).splitlines()[0][:300]}"
    for run in variants.values():
        run()                                   # warm
    rates: dict[str, list[float]] = {k: [] for k in variants}
    for _ in range(ROUNDS):
        for k, run in variants.items():
            rates[k].append(run())
    med = {k: statistics.median(v) for k, v in rates.items()}
    doc = {"isa": isa, "threads": 1, "batch": BATCH, "steps_per_round": STEPS, "rounds": ROUNDS,
           "steps_per_s_median": {k: round(v, 1) for k, v in med.items()},
           # each ratio the median over the rounds of the ratio within a round (paired)
           "ratio_to_bare": {k: round(paired(v, rates["bare"]), 3) for k, v in rates.items()},
           "gemm_grad_ratio_to_channels_last_no_nan_fill": round(paired(
               rates["channels_last+gemm_grad+no_nan_fill"],
               rates["channels_last+no_nan_fill"]), 3),
           "stages_ratio_to_channels_last": round(paired(
               rates["channels_last+gemm_grad+no_nan_fill"], rates["channels_last"]), 3),
           "torch_compile_s": None if compile_s is None else round(compile_s, 1),
           "torch_compile_error": compile_error, "torch": torch.__version__}
    if compile_s is not None:
        saved = FOLD_STEPS / med["bare"] - FOLD_STEPS / med["torch.compile"]
        doc["torch_compile_net_s_per_paper_fold"] = round(saved - compile_s, 1)

    # test-time batch: the images of a test fold (63,468 / 5 at the paper scale) through predict
    m = TactileCNN()
    xt = torch.randn(12_800, 1, 20, 20) * 300
    pred: dict[int, list[float]] = {b: [] for b in (256, 2048, 8192)}
    for b in pred:
        predict(m, xt[:b], batch_size=b)
    for _ in range(PREDICT_ROUNDS):
        for b in pred:
            t = time.perf_counter()
            predict(m, xt, batch_size=b)
            pred[b].append(len(xt) / (time.perf_counter() - t))
    pm = {b: statistics.median(v) for b, v in pred.items()}
    doc["predict_images_per_s_median"] = {str(b): round(v) for b, v in pm.items()}
    doc["predict_ratio_to_2048"] = {str(b): round(v / pm[2048], 3) for b, v in pm.items()}
    write_result("kernels" if isa == "portable" else "kernels-native", doc)


if __name__ == "__main__":
    main()
