"""The BioTac model alone, against the sensor facts of docs/sources.md, BioTac and symmetry."""

import math

import numpy as np
import pytest

from stages.tactile.sim.biotac import (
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
    from stages.tactile.electrodes import ELECTRODE_POS_MM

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
    from stages.tactile.electrodes import ELECTRODE_POS_MM
    from stages.tactile.sim.biotac import contact_frame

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
    """docs/sources.md, BioTac 3: under 2-5 N the largest change has a median of about
    800-1,300 counts and the mean absolute change is about 250-350; under 5-10.5 N the largest
    is 900-1,500."""
    low = [change(angle, f) for f in np.linspace(2, 5, 13)]
    assert 800 <= np.median([c.max() for c in low]) <= 1300
    assert 230 <= np.median([np.abs(c).mean() for c in low]) <= 370
    high = [change(angle, f).max() for f in np.linspace(5, 10.5, 12)]
    assert 900 <= min(high) and max(high) <= 1500


def rest_frames(seed, n=6000):
    rng = np.random.default_rng(seed)
    model = BioTacModel(SensorInstance.draw(rng), ANGLES[0], rng)
    out = model.frames(np.zeros(n), np.zeros((n, 2)), np.zeros(n), np.zeros(n, bool))
    return model, out["electrodes"].astype(float)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_rest_noise_matches_real_sensors(seed):
    """docs/sources.md, BioTac 3, a resting electrode at 100 Hz: std 5.0-5.9 counts, lag-1
    autocorrelation 0.46-0.56, sample-to-sample difference std 5.2-5.7 (the model lands inside
    these ranges)."""
    _, e = rest_frames(seed)
    e = e - e.mean(axis=0)
    std = e.std(axis=0)
    lag1 = (e[1:] * e[:-1]).mean(axis=0) / e.var(axis=0)
    diff = np.diff(e, axis=0).std(axis=0)
    assert 5.0 <= np.median(std) <= 5.9 and np.all((std > 4.5) & (std < 6.5))
    assert 0.46 <= np.median(lag1) <= 0.56 and np.all((lag1 > 0.4) & (lag1 < 0.62))
    assert 5.2 <= np.median(diff) <= 5.7
    assert e.shape[1] == 19


def test_rest_noise_continues_across_calls():
    """A stream of one-sample calls carries the noise's state: the same autocorrelation."""
    rng = np.random.default_rng(7)
    model = BioTacModel(SensorInstance.draw(rng), ANGLES[0], rng)
    e = np.array([model.frame(0.0, np.zeros(2), 0.0, False)["electrodes"] for _ in range(3000)],
                 dtype=float)
    e -= e.mean(axis=0)
    lag1 = (e[1:] * e[:-1]).mean(axis=0) / e.var(axis=0)
    assert 0.4 < np.median(lag1) < 0.6


def test_baselines_in_the_real_range():
    _, e = rest_frames(4, n=200)
    assert e.min() >= 1900 and e.max() <= 3400  # baselines of 2,000-3,300 counts


def press_slopes(seed, angle, offset_mm=(0.0, 0.0), params=None):
    """A press from 0 to 6 N held 1 s at each of 31 levels, streamed through the whole model
    (a sensor's gains, the lag, the noise); least-squares slopes of the raw counts against |F|
    over 2-5 N, as measured on the real fingers."""
    rng = np.random.default_rng(seed)
    sensor = SensorInstance.draw(rng)
    sensor.contact_offset_mm = np.asarray(offset_mm, dtype=float)
    model = BioTacModel(sensor, angle, rng, params)
    levels = np.linspace(0.0, 6.0, 31)
    force = np.repeat(levels, 100)
    out = model.frames(force, np.zeros((len(force), 2)), np.zeros(len(force)),
                       np.ones(len(force), bool))
    settled = np.tile(np.arange(100) >= 50, len(levels))  # past the viscoelastic creep
    use = settled & (force >= 2.0) & (force <= 5.0)
    raw = out["electrodes"][use].astype(float)
    return np.polyfit(force[use], raw, 1)[0]


# the dissertation's grasps put the contact on the tip (30 and 50 deg); the real presses landed
# on the pad (the cylinder's underside): the sensitivity must hold at both
CONTACTS = [(ANGLES[0], (0.0, 0.0)), (ANGLES[1], (0.0, 0.0)), (0.0, (0.0, -5.0))]


@pytest.mark.parametrize("angle,offset", CONTACTS)
@pytest.mark.parametrize("seed", [11, 12, 13])
def test_press_sensitivity_matches_real_fingers(seed, angle, offset):
    """docs/sources.md, BioTac 3 (tolerance x1.5): the steepest electrode falls by 180-370
    counts per N over 2-5 N, the sum of |slope| over the 19 electrodes is 1,100-2,000 counts
    per N, and no electrode rises with force by more than 50 counts per N."""
    slope = press_slopes(seed, angle, offset)
    assert -370 * 1.5 <= slope.min() <= -180 / 1.5
    assert 1100 / 1.5 <= np.abs(slope).sum() <= 2000 * 1.5
    assert slope.max() <= 50 * 1.5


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


# --- non-idealities (docs/biotac-model.md, "Non-idealities"), each off at 0 -------------------

RESIDUAL = BioTacParams(drift_counts=209.0)


def presses_and_rests(params, seed, presses=12, rest_s=5.0):
    """A finger's no-contact recording (rest_s), then presses of 3 N for 1 s, each followed by
    rest_s unloaded, streamed through one model."""
    rng = np.random.default_rng(seed)
    model = BioTacModel(SensorInstance.draw(rng), 0.0, rng, params)
    r, p = int(rest_s * 100), 100
    force = np.concatenate([np.zeros(r)] + [np.r_[np.full(p, 3.0), np.zeros(r)]] * presses)
    out = model.frames(force, np.zeros((len(force), 2)), np.zeros(len(force)), force > 0)
    rests = [slice(0, r)] + [slice(r + k * (p + r) + p, r + (k + 1) * (p + r))
                             for k in range(presses)]
    return out["electrodes"].astype(float), rests


def test_an_unloaded_finger_sits_where_real_ones_do_after_contacts():
    """docs/sources.md, BioTac 3: an unloaded finger sits 50-400 counts from a baseline taken
    earlier in the session. The offset of each rest after a press (its last second, past the
    lag) from the no-contact recording's level: the middle half of them inside 50-400."""
    offsets = []
    for seed in (21, 22, 23):
        e, rests = presses_and_rests(RESIDUAL, seed)
        base = e[rests[0]].mean(axis=0)
        offsets += [np.abs(e[r][-100:].mean(axis=0) - base) for r in rests[1:]]
    q25, q50, q75 = np.percentile(np.concatenate(offsets), [25, 50, 75])
    assert 50 <= q25 and q75 <= 400 and 100 <= q50 <= 200


@pytest.mark.parametrize("seed", [31, 32])
def test_the_rests_keep_the_real_rest_noise_with_the_residual_on(seed):
    """The offsets come with the contacts, not with time: every rest window, the no-contact
    recording's and those between presses (past the lag), still has the real fingers' rest
    noise (std 5.0-5.9, lag-1 0.46-0.56; docs/sources.md, BioTac 3): a drift in time fast
    enough to reach 50-400 counts within a session would not (a random walk of that size gave
    std 10 and lag-1 0.85 on the simulated presses' 5 s no-contact recordings)."""
    from stages.tactile.sensor_stats import rest_figures

    e, rests = presses_and_rests(RESIDUAL, seed)
    for r in rests:
        f = rest_figures(e[r][50:])
        assert 5.0 <= f["rest_noise_std_counts"] <= 5.9, f
        assert 0.40 <= f["rest_noise_lag1"] <= 0.62, f


def test_the_residual_is_all_that_changes_and_comes_at_releases():
    """Against the construction: the same presses with and without it differ by a constant
    per rest (the same offset from one release to the next press's end), zero before the first
    release, with the skin's lag at each release; the other streams are the same."""
    kw = {"noise_std": 0.0, "drift_std_per_s": 0.0}
    e_on, rests = presses_and_rests(BioTacParams(drift_counts=209.0, **kw), 4, presses=4)
    e_off, _ = presses_and_rests(BioTacParams(**kw), 4, presses=4)
    d = e_on - e_off
    assert np.abs(d[rests[0]]).max() == 0.0                 # pristine until the first release
    levels = []
    for r in rests[1:]:
        settled = d[r][100:]                                # 1 s: past the 80 ms lag
        assert np.abs(settled - settled[0]).max() <= 1.0    # constant (rounding)
        levels.append(settled[0])
    levels = np.array(levels)
    assert np.all(np.abs(np.diff(levels, axis=0)).max(axis=1) > 30)   # a new one each release
    assert 120 < levels.std() < 300
    k = rests[1].start                                      # the first release: a lag, no jump
    a = 1.0 - math.exp(-0.01 / BioTacParams().lag_tau_s)
    np.testing.assert_allclose(d[k], a * levels[0], atol=1.0)


def test_rest_offsets_at_trial_starts():
    from stages.tactile.sim.record import _rest_offsets

    (x,) = _rest_offsets(RESIDUAL, np.random.default_rng(8), 2000, 1)   # 1,999 trials
    assert x.shape == (2000, 19) and np.all(x[0] == 0.0)     # the session starts pristine
    assert abs(x[1:].std() / 209.0 - 1.0) < 0.05
    assert abs(np.corrcoef(x[1:-1].ravel(), x[2:].ravel())[0, 1]) < 0.05   # memoryless
    assert _rest_offsets(BioTacParams(), np.random.default_rng(8), 20, 2) is None


def test_the_fluid_pressure_inflates_the_skin_over_every_electrode():
    """The coupling adds c x gain x the pressure's force (PDC counts x 100 Pa x 1.5 cm^2) to
    every electrode's counts: its difference to the same press without it, in closed form."""
    c = 25.0
    kw = {"noise_std": 0.0, "drift_std_per_s": 0.0, "pdc_noise_std": 0.0}
    force = np.repeat(np.linspace(0.0, 6.0, 13), 50)
    outs = []
    for coupling in (0.0, c):
        rng = np.random.default_rng(9)
        sensor = SensorInstance.draw(rng)
        model = BioTacModel(sensor, 0.0, rng, BioTacParams(
            pressure_coupling_counts_per_n=coupling, **kw))
        outs.append(model.frames(force, np.zeros((len(force), 2)), np.zeros(len(force)),
                                 np.ones(len(force), bool)))
    pdc_n = (outs[1]["pdc"] - sensor.pdc0) * P.pdc_pa_per_count * P.pdc_area_m2
    rise = outs[1]["electrodes"].astype(float) - outs[0]["electrodes"]
    # raw counts are clipped at the core and rounded: compare where neither bites
    ok = outs[0]["electrodes"] > 50
    np.testing.assert_allclose(rise[ok], (c * sensor.gain[None, :] * pdc_n[:, None])[ok],
                               atol=1.6)
    assert np.array_equal(outs[0]["pdc"], outs[1]["pdc"])


@pytest.mark.parametrize("angle,offset", CONTACTS)
def test_with_the_coupling_no_electrode_rises_more_than_real_ones(angle, offset):
    """docs/sources.md, BioTac 3: no electrode rises with force by more than 50 counts per N
    (x1.5 as above), and the press facts still hold with the coupling the params suggest."""
    slope = press_slopes(11, angle, offset, BioTacParams(pressure_coupling_counts_per_n=25.0))
    assert 0.0 < slope.max() <= 50
    assert -370 * 1.5 <= slope.min() <= -180 / 1.5
    assert 1100 / 1.5 <= np.abs(slope).sum() <= 2000 * 1.5
