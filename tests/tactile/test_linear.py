"""The linear direction baseline (tactile.linear) against analytic cases."""

import numpy as np

from stages.tactile.evaluation import direction_targets, to_angle
from stages.tactile.steps.linear import fit_direction


def test_an_exactly_affine_relation_is_recovered():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(300, 19))
    w, b = rng.normal(size=(19, 2)), rng.normal(size=2)
    y = x @ w + b
    got = fit_direction(x[:200], y[:200], x[200:])
    np.testing.assert_allclose(got, y[200:], rtol=1e-9, atol=1e-9)


def test_direction_from_a_linear_sensor_with_noise():
    """Electrodes that respond linearly to the (sin, cos) of the shear, plus noise: the fitted
    direction's median error shrinks with the noise (and is near zero without it)."""
    rng = np.random.default_rng(1)
    ang = rng.uniform(0, 2 * np.pi, 2000)
    y = direction_targets(ang).astype(np.float64)
    gain = rng.normal(size=(2, 19)) * 50.0
    errs = []
    for noise in (0.0, 5.0, 20.0):
        x = y @ gain + rng.normal(0, noise, (2000, 19)) + 30.0
        est = to_angle(fit_direction(x[:1500], y[:1500], x[1500:]))
        d = np.degrees(np.abs((est - ang[1500:] + np.pi) % (2 * np.pi) - np.pi))
        errs.append(float(np.median(d)))
    assert errs[0] < 1e-6 and errs[0] < errs[1] < errs[2]
