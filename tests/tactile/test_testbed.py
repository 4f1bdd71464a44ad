"""The tactile testbed: commanded vs actual direction, grip force, bounded and repeatable."""

import math

import numpy as np
import pytest
from conftest import require

require("pybullet")
#: one xdist worker for the module: its 36-trial fixture (about 9 s) is built once, not per worker
pytestmark = pytest.mark.xdist_group("testbed")

from quasistatic import compliance_between_tips, predicted_angle_error  # noqa: E402

from stages.tactile.sim.biotac import SensorInstance  # noqa: E402
from stages.tactile.sim.testbed import Testbed, TestbedConfig, TrialSpec, timeline  # noqa: E402


@pytest.fixture(scope="module")
def bench():
    tb = Testbed(TestbedConfig(contact_angle_deg=30.0))
    rng = np.random.default_rng(0)
    sensors = (SensorInstance.draw(rng), SensorInstance.draw(rng))
    trials = {}
    for k, deg in enumerate(range(0, 360, 10)):
        spec = TrialSpec(trial_id=k, session=0, replicate=0, angle=math.radians(deg),
                         speed=0.04, distance=0.02, grip_force=5.0 + (k % 6), grip_level="range",
                         seed=1000 + k)
        trials[deg] = (spec, tb.run_trial(spec, sensors, np.zeros(6)))
    return tb, sensors, trials


def test_direction_error_is_what_the_arms_compliance_and_the_skin_predict(bench):
    """The measured shear's direction differs from the commanded one by what a quasi-static
    model of the arm's compliance and the skin's stick/slip predicts (tests/quasistatic.py):
    measured on 36 directions at 2, 4 and 6 cm/s, the two agreed to 3.5 deg at most (RMS
    1.5-1.8 deg) while the errors themselves span about -12 to +16 deg."""
    tb, _, trials = bench
    sim = np.degrees([log.diagnostics["angle_error"] for _, log in trials.values()])
    c = compliance_between_tips(tb)
    ref = np.degrees([predicted_angle_error(tb, spec.angle, spec.grip_force, spec.distance, c)
                      for spec, _ in trials.values()])
    assert sim.std() > 5.0 and ref.std() > 5.0   # the compliance does turn the shear
    assert np.abs(sim - ref).max() < 5.0
    assert np.sqrt(np.mean((sim - ref) ** 2)) < 2.5


def test_compliance_comes_from_an_anisotropic_arm(bench):
    tb, _, _ = bench
    eig = np.linalg.eigvalsh(tb.cartesian_stiffness)
    assert eig.min() > 0 and eig.max() / eig.min() > 2


def test_grip_force_is_held_and_nothing_explodes(bench):
    tb, _, trials = bench
    for spec, log in trials.values():
        assert np.isfinite(log.wrench).all() and np.isfinite(log.joint_q).all()
        assert log.diagnostics["max_force"] < 50.0
        # the F/T sensor's normal axis carries the commanded grip during the baseline
        assert log.diagnostics["grip_force_measured"] == pytest.approx(-spec.grip_force, rel=0.05)
        # the skin slides: the shear sits between the kinetic and the static friction limit
        mu_k, mu_s = tb.cfg.skin.mu_kinetic, tb.cfg.skin.mu_static
        assert 0.9 * mu_k * spec.grip_force < log.diagnostics["shear_change"]
        assert log.diagnostics["shear_change"] < mu_s * spec.grip_force + 1.0


def test_phases_and_rates(bench):
    tb, _, trials = bench
    spec, log = trials[0]
    ev = dict(timeline(tb.cfg, spec))
    assert ev["perturbation_start"] - ev["baseline_start"] >= 3.0
    assert len(log.biotac_t) == pytest.approx(log.duration * 100, abs=1)
    assert len(log.wrench_t) == pytest.approx(log.duration * tb.cfg.wrench_hz, abs=1)
    base = (log.biotac_t > ev["baseline_start"] + 0.3) & (log.biotac_t < ev["baseline_end"])
    e = log.electrodes[0][base].astype(float)
    assert e.std(axis=0).max() < 15  # a stable baseline: noise only


def test_same_seed_same_trial(bench):
    tb, sensors, trials = bench
    spec, log = trials[120]
    again = tb.run_trial(spec, sensors, np.zeros(6))
    np.testing.assert_array_equal(again.wrench, log.wrench)
    np.testing.assert_array_equal(again.electrodes, log.electrodes)
