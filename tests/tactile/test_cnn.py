"""The Chapter 3 networks on synthetic tasks with known answers, eq. 3.4, metrics, determinism."""

import math

import numpy as np
import pytest
from conftest import require

torch = require("torch")

from stages.tactile.cnn import (  # noqa: E402
    TactileCNN,
    TrainConfig,
    predict,
    train_direction,
    train_mve,
)
from stages.tactile.evaluation import (  # noqa: E402
    angle_error_deg,
    direction_targets,
    error_rate_at,
    to_angle,
    uncertainty_at_error_rate,
    uncertainty_deg,
)


def field_images(angles, rng, noise=0.05):
    """A known direction field: a ramp rising along the direction, inside a disc."""
    g = np.linspace(-1, 1, 20)
    gx, gy = np.meshgrid(g, g)
    disc = (gx**2 + gy**2) <= 1.0
    imgs = (np.cos(angles)[:, None, None] * gx + np.sin(angles)[:, None, None] * gy) * disc
    imgs = imgs + rng.normal(0, noise, imgs.shape) * disc
    return torch.from_numpy((300 * imgs[:, None]).astype(np.float32))


def setup(seed):
    torch.manual_seed(seed)
    torch.use_deterministic_algorithms(True)
    torch.set_num_threads(1)
    g = torch.Generator()
    g.manual_seed(seed)
    return g


def test_architecture_matches_the_dissertation():
    m = TactileCNN()
    assert m.fc.in_features == 1024
    out = m(torch.zeros(3, 1, 20, 20) + 1)
    assert out.shape == (3, 2)
    torch.testing.assert_close(out.norm(dim=1), torch.ones(3))
    assert TactileCNN(2).conv1.in_channels == 2
    v = TactileCNN(head="variance")(torch.randn(4, 1, 20, 20))
    assert (v > 0).all()


def test_cnn_learns_a_known_direction_field():
    rng = np.random.default_rng(0)
    g = setup(0)
    a_train, a_test = rng.uniform(0, 2 * math.pi, 1000), rng.uniform(0, 2 * math.pi, 300)
    x, xt = field_images(a_train, rng), field_images(a_test, rng)
    y = torch.from_numpy(direction_targets(a_train))
    yt = torch.from_numpy(direction_targets(a_test))
    model = TactileCNN()
    model.scale.fill_(float(x.std()))
    batch_mse, test_mse = train_direction(model, x, y, xt, yt,
                                          TrainConfig(lr=2e-3, batch_size=64, epochs=6), g)
    err = np.abs(angle_error_deg(to_angle(predict(model, xt).numpy()), a_test))
    assert np.median(err) < 4.0
    assert len(test_mse) == 6 and len(batch_mse) == 6 * 16
    assert np.mean(batch_mse[-16:]) < 0.1 * np.mean(batch_mse[:4])


def test_uncertainty_of_hand_made_bounds():
    # theta = 0: sin 0, cos 1; z*sigma_sin = 0.5 and sigma_cos = 0 -> atan2(0.5, 1) = 26.565 deg
    from stages.tactile.evaluation import z_value

    z = z_value(0.9)
    assert z == pytest.approx(1.6448536, rel=1e-6)
    s = (0.5 / z) ** 2
    u = uncertainty_deg(np.array([0.0]), np.array([1.0]), np.array([s]), np.array([0.0]), 0.9)
    assert u[0] == pytest.approx(math.degrees(math.atan2(0.5, 1.0)), abs=1e-9)
    # both bounds: the worst combination is (sin + 0.5, cos - 0.5) -> 45 degrees
    u = uncertainty_deg(np.array([0.0]), np.array([1.0]), np.array([s]), np.array([s]), 0.9)
    assert u[0] == pytest.approx(45.0, abs=1e-9)
    # at 180 degrees the wrap-around must not turn a small offset into 360 - offset
    u = uncertainty_deg(np.array([0.0]), np.array([-1.0]), np.array([s]), np.array([0.0]), 0.9)
    assert u[0] == pytest.approx(26.565051177, abs=1e-6)


def test_error_rate_and_resolution_metrics():
    err = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0])
    np.testing.assert_allclose(error_rate_at(err, [0.0, 5.0, 9.5, 10.0]), [1.0, 0.5, 0.1, 0.0])
    assert uncertainty_at_error_rate(err, 0.2) == 8.0
    assert angle_error_deg(np.radians(359.0), np.radians(1.0)) == pytest.approx(-2.0)


def test_mve_recovers_a_known_variance_pattern():
    rng = np.random.default_rng(1)
    g = setup(1)
    n = 800             # seeds 1-3 give hi 0.084-0.095 (truth 0.09) and hi / lo 19-23 here
    angles = rng.uniform(0, 2 * math.pi, n)
    noisy = rng.uniform(size=n) < 0.5  # half the images carry 6x noisier labels
    x = field_images(angles, rng)
    x[noisy] += 200.0  # ... and say so by their overall brightness
    sd = np.where(noisy, 0.3, 0.05)
    y_clean = direction_targets(angles)
    y = torch.from_numpy((y_clean + rng.normal(0, 1, (n, 2)) * sd[:, None]).astype(np.float32))
    mean_net = TactileCNN()
    mean_net.scale.fill_(float(x.std()))
    cfg = TrainConfig(lr=2e-3, batch_size=128, epochs=5)
    train_direction(mean_net, x, y, x[:200], y[:200], cfg, g)
    var_net = TactileCNN(head="variance")
    var_net.scale.copy_(mean_net.scale)
    train_mve(mean_net, var_net, x, y, cfg, variance_epochs=5, joint_epochs=1, generator=g,
              joint_lr_factor=0.1, joint_beta=0.5)
    var = predict(var_net, x).numpy().mean(axis=1)
    hi, lo = np.median(var[noisy]), np.median(var[~noisy])
    assert 0.3**2 / 2.5 < hi < 0.3**2 * 2.5
    assert hi / lo > 6.0  # the pattern (36x in truth; the low-noise floor holds the mean's bias)


def test_same_seed_gives_identical_weights():
    from safetensors.numpy import save

    rng = np.random.default_rng(2)
    angles = rng.uniform(0, 2 * math.pi, 300)
    x = field_images(angles, rng)
    y = torch.from_numpy(direction_targets(angles))
    blobs = []
    for _ in range(2):
        g = setup(7)
        m = TactileCNN()
        train_direction(m, x, y, x[:50], y[:50], TrainConfig(batch_size=64, epochs=2), g)
        blobs.append(save({k: v.numpy() for k, v in sorted(m.state_dict().items())}))
    assert blobs[0] == blobs[1]


def test_the_memory_format_changes_the_layout_not_the_network():
    """channels_last (the default, for speed) and contiguous train the same network up to
    rounding: from one seed, their test predictions agree to well under a degree; an unknown
    format is refused by name."""
    import math

    import numpy as np
    import pytest
    import torch

    from stages.tactile.cnn import TactileCNN, TrainConfig, predict, train_direction
    from stages.tactile.evaluation import direction_targets

    rng = np.random.default_rng(3)
    angles = rng.uniform(0, 2 * math.pi, 300)
    x = field_images(angles, rng)
    y = torch.from_numpy(direction_targets(angles))
    out = {}
    for fmt in ("channels_last", "contiguous"):
        g = setup(11)
        m = TactileCNN()
        train_direction(m, x, y, x[:50], y[:50],
                        TrainConfig(batch_size=64, epochs=2, memory_format=fmt), g)
        p = predict(m, x[:100]).numpy()
        out[fmt] = np.degrees(np.arctan2(p[:, 0], p[:, 1]))
    diff = np.abs((out["channels_last"] - out["contiguous"] + 180) % 360 - 180)
    assert diff.max() < 0.05, diff.max()
    with pytest.raises(ValueError, match="memory_format = 'nhwc': expected one of"):
        train_direction(TactileCNN(), x, y, x[:50], y[:50], TrainConfig(memory_format="nhwc"),
                        setup(1))


# -- the frozen mean of MVE phase 2, precision and device ----------------------------------------


def _mve_reference(mean_net, var_net, x, y, cfg, variance_epochs, joint_epochs, generator, *,
                   joint_lr_factor, joint_beta):
    """MVE phases 2 and 3 the plain way: the frozen mean network rerun on every batch (the
    reference for the cached-outputs version)."""
    from stages.tactile.cnn import iterate_batches, mve_loss, prepare

    x = x.contiguous(memory_format=prepare(cfg, mean_net, var_net))  # as train_mve: the
    #                                           config's memory format and gradient path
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
            mean_net.train(joint)
            for idx in iterate_batches(len(x), cfg.batch_size, generator):
                if joint:
                    mean = mean_net(x[idx])
                else:
                    with torch.no_grad():
                        mean = mean_net(x[idx])
                loss = mve_loss(mean, var_net(x[idx]), y[idx], joint_beta if joint else 0.0)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                losses.append(loss.item())
    return losses, {k: v.clone() for k, v in var_net.state_dict().items()}


def test_frozen_mean_computed_once_gives_the_same_bits_as_rerunning_it():
    """Phase 2 reads the frozen mean network's outputs instead of rerunning it per batch: the
    same losses and weights to the bit, including the short last batch of an epoch (whose
    kernels differ from a full batch's)."""
    from stages.tactile.cnn import FrozenOutputs

    rng = np.random.default_rng(3)
    angles = rng.uniform(0, 2 * np.pi, 300)        # 300 = 256 + 44: a short last batch
    x, y = field_images(angles, rng), torch.from_numpy(direction_targets(angles))
    runs = []
    for fn in (train_mve, _mve_reference):
        g = setup(7)
        mean_net, var_net = TactileCNN(), TactileCNN(head="variance")
        mean_net.scale.fill_(float(x.std()))
        var_net.scale.copy_(mean_net.scale)
        out = fn(mean_net, var_net, x, y, TrainConfig(batch_size=256), 2, 1, g,
                 joint_lr_factor=0.1, joint_beta=0.5)
        if fn is train_mve:
            out = (out, {k: v.clone() for k, v in var_net.state_dict().items()})
        runs.append(out)
    (la, wa), (lb, wb) = runs
    assert la == lb
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    net = TactileCNN().eval()
    frozen = FrozenOutputs(net, x)
    for idx in (torch.arange(256), torch.arange(300)[-44:], torch.tensor([5, 3, 299])):
        with torch.no_grad():
            assert torch.equal(frozen[idx], net(x[idx]))


def test_precision_refuses_bf16_without_native_support(monkeypatch):
    from stages.tactile import cnn

    monkeypatch.setattr(cnn, "bf16_unsupported", lambda: "this CPU has neither AMX nor AVX")
    with pytest.raises(ValueError, match='precision "bf16": this CPU has neither AMX'):
        cnn.check_precision("bf16")
    cnn.check_precision("fp32")
    with pytest.raises(ValueError, match="expected one of fp32, bf16"):
        cnn.check_precision("fp16")


@pytest.mark.skipif(__import__("stages.tactile.cnn", fromlist=["x"]).bf16_unsupported()
                    is not None, reason="this CPU has no native bf16 (AMX or AVX-512 BF16)")
def test_bf16_training_runs_in_bf16_and_learns_like_fp32():
    rng = np.random.default_rng(0)
    angles = rng.uniform(0, 2 * np.pi, 1024)
    x, y = field_images(angles, rng), torch.from_numpy(direction_targets(angles))
    errs = {}
    for precision in ("fp32", "bf16"):
        g = setup(1)
        net = TactileCNN()
        net.scale.fill_(float(x.std()))
        losses, _ = train_direction(net, x[:768], y[:768], x[768:], y[768:],
                                    TrainConfig(lr=1e-3, epochs=4, precision=precision), g)
        err = np.abs(angle_error_deg(to_angle(predict(net, x[768:]).numpy()), angles[768:]))
        errs[precision] = (losses, float(np.median(err)))
    assert errs["fp32"][0] != errs["bf16"][0]          # autocast did change the arithmetic
    assert errs["bf16"][1] < 10 and abs(errs["bf16"][1] - errs["fp32"][1]) < 3


def test_device_auto_is_the_cpu_without_cuda(monkeypatch):
    from stages.tactile.cnn import resolve_device

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto") == "cpu" and resolve_device("cpu") == "cpu"
    with pytest.raises(ValueError, match="no CUDA device"):
        resolve_device("cuda")
    with pytest.raises(ValueError, match='expected "auto", "cpu" or "cuda"'):
        resolve_device("tpu")


# -- the convolutions' gradients by matrix products -----------------------------------------------


def test_the_gemm_gradients_equal_autograds_convolution_in_float64():
    """The weight, bias and input gradients of the matrix-product backward (both input paths)
    against autograd's own convolution backward, in float64, at the three layers' shapes and at
    a stride, padding and kernel the network does not use; contiguous and channels_last."""
    import torch
    from torch.nn import functional as F

    from stages.tactile.cnn import _GemmGradConv

    torch.manual_seed(0)
    for c_in, c_out, hw, k, s, p in [(1, 64, 20, 4, 2, 1), (64, 128, 10, 4, 2, 1),
                                     (128, 256, 5, 4, 2, 1), (3, 5, 9, 3, 1, 2)]:
        conv = torch.nn.Conv2d(c_in, c_out, k, stride=s, padding=p).double()
        for fmt in (torch.contiguous_format, torch.channels_last):
            x = torch.randn(6, c_in, hw, hw, dtype=torch.float64).contiguous(memory_format=fmt)
            x.requires_grad_(True)
            conv.to(memory_format=fmt)
            out_ref = F.conv2d(x, conv.weight, conv.bias, s, p)
            go = torch.randn_like(out_ref)
            ref = torch.autograd.grad(out_ref, (x, conv.weight, conv.bias), go)
            for gemm_input in (False, True):
                out = _GemmGradConv.apply(x, conv.weight, conv.bias, conv, gemm_input)
                assert torch.equal(out, out_ref)
                got = torch.autograd.grad(out, (x, conv.weight, conv.bias), go)
                for name, a, b in zip(("input", "weight", "bias"), got, ref, strict=True):
                    assert a.shape == b.shape, name
                    assert torch.allclose(a, b, rtol=1e-10, atol=1e-10), (name, c_in, k, s, p)


def test_the_gradient_path_is_training_only_and_onednn_is_autograds_own():
    """conv_grad changes the gradients, never the forward pass: predictions of one network are
    bitwise the same under both; "onednn" trains exactly as the plain autograd network (the
    previous bits); the two train the same network up to rounding; an unknown path is named."""
    import math

    import numpy as np
    import pytest
    import torch

    from stages.tactile.cnn import TactileCNN, TrainConfig, predict, train_direction
    from stages.tactile.evaluation import direction_targets

    rng = np.random.default_rng(5)
    angles = rng.uniform(0, 2 * math.pi, 300)
    x = field_images(angles, rng)
    y = torch.from_numpy(direction_targets(angles))
    m = TactileCNN()
    a = predict(m, x[:64])
    m.conv_grad = "gemm"
    assert torch.equal(predict(m, x[:64]), a)

    class Plain(TactileCNN):          # the network as it was: autograd's convolutions only
        def _conv(self, conv, x, gemm_input):
            return conv(x)

    out = {}
    for name, cls, grad in (("gemm", TactileCNN, "gemm"), ("onednn", TactileCNN, "onednn"),
                            ("plain", Plain, "gemm")):
        g = setup(13)
        net = cls()
        train_direction(net, x, y, x[:50], y[:50],
                        TrainConfig(batch_size=64, epochs=2, conv_grad=grad), g)
        out[name] = predict(net, x[:100]).numpy()
    assert np.array_equal(out["onednn"], out["plain"])
    deg = {k: np.degrees(np.arctan2(v[:, 0], v[:, 1])) for k, v in out.items()}
    diff = np.abs((deg["gemm"] - deg["onednn"] + 180) % 360 - 180)
    assert 0 < diff.max() < 0.05, diff.max()
    with pytest.raises(ValueError, match="conv_grad = 'mkl': expected one of"):
        train_direction(TactileCNN(), x, y, x[:50], y[:50], TrainConfig(conv_grad="mkl"),
                        setup(1))


def test_the_gradient_products_by_onednn_equal_float64():
    """``_mm`` (oneDNN's product in float32, on transposed views as the backward passes them)
    against the float64 product, at conv3's weight-gradient shape and a small odd one."""
    from stages.tactile.cnn import _mm

    g = torch.Generator().manual_seed(2)
    for rows, m, n in ((1024, 256, 2048), (37, 5, 11)):
        a, b = torch.randn(rows, m, generator=g), torch.randn(rows, n, generator=g)
        want = a.double().t() @ b.double()
        got = _mm(a.t(), b)
        assert got.dtype == torch.float32 and got.shape == (m, n)
        assert torch.allclose(got.double(), want, rtol=0, atol=1e-4 * want.abs().max())
        assert torch.equal(_mm(a.t().double(), b.double()), want)   # float64: the plain product


def test_addmm_by_onednn_and_its_gradients_equal_float64_autograd():
    """``addmm`` (the force network's layers: oneDNN's product and gradients in float32)
    against torch.addmm's autograd in float64: a bias row and a full (n, out) term, the weight
    gradient with the input wider and narrower than the output (the two arrangements it picks
    between); in float64 it is torch.addmm itself, bit for bit."""
    from stages.tactile.cnn import _onednn_ok, addmm

    g = torch.Generator().manual_seed(4)
    for n, k, m, full in ((300, 64, 8, False), (300, 8, 64, False), (41, 24, 24, True)):
        x, w = torch.randn(n, k, generator=g), torch.randn(k, m, generator=g)
        add = torch.randn(n, m, generator=g) if full else torch.randn(m, generator=g)
        go = torch.randn(n, m, generator=g)
        leaves = [t.clone().requires_grad_(True) for t in (add, x, w)]
        assert _onednn_ok(*leaves)
        out = addmm(*leaves)
        got = torch.autograd.grad(out, leaves, go)
        ref_leaves = [t.double().requires_grad_(True) for t in (add, x, w)]
        ref_out = torch.addmm(*ref_leaves)
        ref = torch.autograd.grad(ref_out, ref_leaves, go.double())
        scale = float(ref_out.abs().max())
        assert torch.allclose(out.double(), ref_out, rtol=0, atol=1e-5 * scale)
        for name, a, b in zip(("add", "x", "w"), got, ref, strict=True):
            assert a.shape == b.shape and a.dtype == torch.float32, name
            tol = 1e-5 * float(b.abs().max())
            assert torch.allclose(a.double(), b, rtol=0, atol=tol), (name, n, k)
        assert torch.equal(addmm(*ref_leaves), ref_out)          # float64: torch.addmm
