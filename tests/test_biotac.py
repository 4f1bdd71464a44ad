"""The BioTac model alone, against the sensor facts of ../shared/facts/biotac.md and symmetry."""

import math

import numpy as np
import pytest

from stages.tactile.biotac import (
    LATERAL_MIRROR,
    BioTacModel,
    BioTacParams,
    SensorInstance,
    electrode_deformation,
    impedance_change,
)

P = BioTacParams()
ANGLES = [math.radians(30), math.radians(50)]


def change(angle, force, shift=(0.0, 0.0), offset=(0.0, 0.0)):
    return impedance_change(P, electrode_deformation(P, angle, force, np.array(shift),
                                                     np.array(offset)))


def test_electrode_table_is_laterally_symmetric():
    from stages.tactile.biotac import ELECTRODE_POS_MM

    mirrored = ELECTRODE_POS_MM[LATERAL_MIRROR] * np.array([1, -1, 1])
    np.testing.assert_allclose(mirrored, ELECTRODE_POS_MM)


@pytest.mark.parametrize("angle", ANGLES)
@pytest.mark.parametrize("shift_mm", [0.5, 2.0, 4.0])
def test_lateral_shift_pattern_is_mirrored_for_the_opposite_direction(angle, shift_mm):
    plus = change(angle, 6.0, (shift_mm / 1000, 0.0))
    minus = change(angle, 6.0, (-shift_mm / 1000, 0.0))
    np.testing.assert_allclose(minus, plus[LATERAL_MIRROR], atol=1e-9)
    assert np.abs(plus - minus).max() > 50  # and the two directions are distinguishable


@pytest.mark.parametrize("angle", ANGLES)
@pytest.mark.parametrize("direction_deg", range(0, 360, 45))
def test_small_shift_change_flips_sign_with_direction(angle, direction_deg):
    d = math.radians(direction_deg)
    s = 0.2e-3 * np.array([math.cos(d), math.sin(d)])
    rest = change(angle, 6.0)
    a, b = change(angle, 6.0, s) - rest, change(angle, 6.0, -s) - rest
    assert np.corrcoef(a, b)[0, 1] < -0.95


def test_leading_side_compresses_trailing_side_bulges():
    from stages.tactile.biotac import ELECTRODE_POS_MM, contact_frame

    n, lat, dist = contact_frame(ANGLES[0])
    centre = 5.5 * n
    u = np.stack([(ELECTRODE_POS_MM - centre) @ lat, (ELECTRODE_POS_MM - centre) @ dist], 1)
    for direction in np.radians(np.arange(0, 360, 30)):
        d = np.array([math.cos(direction), math.sin(direction)])
        delta = change(ANGLES[0], 5.0, 3e-3 * d) - change(ANGLES[0], 5.0)
        ahead = u @ d
        assert delta[ahead > 2].mean() > 0 > delta[ahead < -2].mean()


@pytest.mark.parametrize("angle", ANGLES)
def test_pressing_harder_raises_electrodes_under_the_contact_and_saturates(angle):
    forces = [0.5, 1, 2, 4, 8, 16, 32]
    under = np.array([change(angle, f)[6:10].max() for f in forces])  # electrodes 7-10
    assert np.all(np.diff(under) > 0)
    steps = np.diff(under) / np.diff(forces)
    assert np.all(np.diff(steps) < 0)  # concave: each newton adds less
    assert under[-1] < P.compress_max and under[-1] - under[-2] < 0.02 * under[-1]


@pytest.mark.parametrize("angle", ANGLES)
def test_magnitudes_match_real_sensor_facts(angle):
    """biotac.md 3: under 2-5 N the largest change has a median of about 800-1,300 counts and
    the mean absolute change is about 250-350; under 5-10.5 N the largest is 900-1,500."""
    low = [change(angle, f) for f in np.linspace(2, 5, 13)]
    assert 800 <= np.median([c.max() for c in low]) <= 1300
    assert 230 <= np.median([np.abs(c).mean() for c in low]) <= 370
    high = [change(angle, f).max() for f in np.linspace(5, 10.5, 12)]
    assert 900 <= min(high) and max(high) <= 1500


def test_noise_at_rest_matches_its_parameter():
    rng = np.random.default_rng(1)
    model = BioTacModel(SensorInstance.draw(rng), ANGLES[0], rng)
    n = 4000
    out = model.frames(np.zeros(n), np.zeros((n, 2)), np.zeros(n), np.zeros(n, bool))
    e = out["electrodes"].astype(float)
    # sample-to-sample differences remove the baseline and the slow drift
    std = np.diff(e, axis=0).std(axis=0) / math.sqrt(2)
    assert np.all(np.abs(std - P.noise_std) < 0.35)
    assert e.min() >= 1900 and e.max() <= 3400  # baselines of 2,000-3,300 counts


def test_outputs_are_12_bit_counts_with_the_driver_layout():
    rng = np.random.default_rng(2)
    model = BioTacModel(SensorInstance.draw(rng), ANGLES[0], rng)
    f = model.frame(40.0, np.array([0.004, 0.0]), 0.2)
    assert f["electrodes"].shape == (19,) and f["pac"].shape == (22,)
    assert f["electrodes"].dtype == np.int16
    assert 0 <= f["electrodes"].min() and f["electrodes"].max() <= 4095
    assert f["pdc"] > model.sensor.pdc0 + 100  # pressing raises the fluid pressure
    assert f["electrodes"][6:10].mean() < model.sensor.baseline[6:10].mean() - 300  # counts fall


def test_viscoelastic_lag():
    rng = np.random.default_rng(3)
    p = BioTacParams(noise_std=0.0, drift_std_per_s=0.0)
    model = BioTacModel(SensorInstance.draw(rng), ANGLES[0], rng, p)
    n = 100
    out = model.frames(np.full(n, 5.0), np.zeros((n, 2)), np.zeros(n), np.ones(n, bool))
    e7 = model.sensor.baseline[6] - out["electrodes"][:, 6].astype(float)  # impedance change
    final = e7[-1]
    assert p.fast_fraction * final * 0.95 < e7[0] < 0.9 * final  # a jump, then a creep
    k63 = np.argmax(e7 - e7[0] > 0.63 * (final - e7[0]))
    assert abs(k63 * 0.01 - p.lag_tau_s) < 0.02


def test_sessions_and_sensors_differ():
    rng = np.random.default_rng(4)
    a, b = SensorInstance.draw(rng), SensorInstance.draw(rng)
    assert np.abs(a.baseline - b.baseline).mean() > 100
    day2 = a.for_session(rng)
    drift = np.abs(day2.baseline - a.baseline)
    assert 1 < drift.mean() < 60 and np.abs(day2.gain / a.gain - 1).max() < 0.15
