"""The Chapter 3 networks on synthetic tasks with known answers, eq. 3.4, metrics, determinism."""

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from stages.tactile.cnn import (  # noqa: E402
    TactileCNN,
    TrainConfig,
    angle_error_deg,
    direction_targets,
    error_rate_at,
    predict,
    to_angle,
    train_direction,
    train_mve,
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
    from stages.tactile.cnn import z_value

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
    n = 1600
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
    train_mve(mean_net, var_net, x, y, cfg, variance_epochs=5, joint_epochs=1, generator=g)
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
