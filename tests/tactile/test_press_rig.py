"""The simulated calibration presses (issue 35, item 1) and the sensor's figures on them (item 2).

References: statics (a press held still loads the plate with exactly the force the hand pushes
with, and the F/T joint reads the load the fingertip applies), Lin's contact point (docs/sources.md,
BioTac 4) for where a press landed, analytic series for the figures (an AR(1)'s lag-1
autocorrelation, a linear response's slope), and the press stage reading the simulated layout
as it reads a lab's ingested one."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import project_workspace, require
from scipy.stats import spearmanr

from stages.tactile.sensor_stats import REAL, finger_statistics, press_figures, rest_figures, within

require("pybullet")

from stages.tactile.force_net import contact_point  # noqa: E402
from stages.tactile.sim.biotac import SensorInstance  # noqa: E402
from stages.tactile.sim.press_rig import (  # noqa: E402
    PressProtocol,
    PressRig,
    RigConfig,
    sensor_axes,
)

PROTOCOL = dict(fingers=["a"], presses=24, pad_fraction=0.7, normal_n=(2.0, 10.0),
                shear_ratio_max=0.7, shear_max_n=4.0, tip_angle_deg=(15.0, 45.0),
                pad_distal_mm=(-12.0, -2.0), lateral_mm=2.0, heading_jitter_deg=5.0,
                rise_s=(0.3, 0.8), hold_s=(0.5, 2.0), fall_s=(0.3, 0.8), rest_s=(0.8, 1.5),
                wobble_max=0.1, no_contact_s=5.0)


@pytest.fixture(scope="module")
def session():
    """One finger's presses on a noise-free F/T sensor (its bias and noise off)."""
    rig = PressRig(RigConfig(ft_noise_n=0.0, ft_noise_nm=0.0))
    rng = np.random.default_rng(1)
    presses = PressProtocol(**PROTOCOL).finger_presses(rng)
    log = rig.run_finger(presses, SensorInstance.draw(rng), rng, np.zeros(6), 5.0)
    return presses, log


def holds(log):
    for rec in log.presses:
        s, a = rec["spec"], rec["t_force"][0]
        k = (log.wrench_t > a + s.rise_s + 0.2) & (log.wrench_t < a + s.rise_s + s.hold_s)
        yield s, a, k


def test_sensor_axes_put_the_contact_normal_into_the_plate():
    for phi, psi in ((0.0, 0.0), (30.0, 75.0), (45.0, -120.0)):
        r = sensor_axes(phi, psi)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)
        n = np.array([math.sin(math.radians(phi)), 0.0, -math.cos(math.radians(phi))])
        np.testing.assert_allclose(r @ n, [0.0, 0.0, -1.0], atol=1e-12)
        d = np.array([math.cos(math.radians(phi)), 0.0, math.sin(math.radians(phi))])
        np.testing.assert_allclose(r @ d, [math.cos(math.radians(psi)),
                                           math.sin(math.radians(psi)), 0.0], atol=1e-12)


def test_the_plate_force_equals_the_applied_force_and_the_hands_push(session):
    """Held still, the fingertip is in equilibrium: the F/T joint reads the load the fingertip
    applies (the solver's normal contact plus the skin's shear), which is the hand's push."""
    _, log = session
    for s, a, k in holds(log):
        assert k.sum() > 20
        np.testing.assert_allclose(log.wrench[k, :3], log.applied[k], atol=0.05)
        shape = np.array([s.shape(t - a) for t in log.wrench_t[k]])
        push = np.stack([s.shear_n[0] * shape, s.shear_n[1] * shape, -s.normal_n * shape], 1)
        assert np.abs(log.wrench[k, :3] - push).max() < 0.02 * s.normal_n
    assert np.abs(log.wrench[:, :3]).max() < 1.6 * 10.0     # nothing rings past the protocol
    before = log.wrench_t < log.presses[0]["t_force"][0]
    assert np.abs(log.wrench[before, :3]).max() < 1e-6        # hovering: no load


def test_the_presses_land_where_they_were_commanded(session):
    """Lin's contact point (from the electrodes alone) follows the commanded contact: its x is
    in the order of the commanded place along the finger, on the tip for a tip press at a
    steep angle, on the pad for a pad press well along it."""
    _, log = session
    base = np.median(log.no_contact["electrodes"].astype(float), axis=0)
    x, commanded, steep, far = [], [], [], []
    for s, a, _ in holds(log):
        k = int(np.searchsorted(log.t, a + s.rise_s + s.hold_s / 2))
        x.append(contact_point((log.frames["electrodes"][k] - base)[None])[0, 0] * 1000)
        phi = math.radians(s.contact_angle_deg)
        commanded.append(5.5 * math.sin(phi) + s.offset_mm[1] * math.cos(phi))
        steep.append(s.site == "tip" and s.contact_angle_deg >= 25.0)
        far.append(s.site == "pad" and s.offset_mm[1] <= -4.0)
    x, steep, far = np.array(x), np.array(steep), np.array(far)
    assert steep.sum() >= 3 and far.sum() >= 5
    assert (x[steep] > 0).all() and (x[far] < 0).all()
    assert spearmanr(x, commanded).statistic > 0.85


def test_rest_figures_against_an_ar1_series():
    rng = np.random.default_rng(0)
    rho, std, n = 0.5, 5.5, 20000
    e = rng.normal(0.0, std * math.sqrt(1 - rho * rho), (n, 19))
    x = np.empty_like(e)
    x[0] = rng.normal(0.0, std, 19)
    for k in range(1, n):
        x[k] = rho * x[k - 1] + e[k]
    f = rest_figures(2500.0 + x)
    assert f["rest_noise_lag1"] == pytest.approx(rho, abs=0.02)
    assert f["rest_noise_std_counts"] == pytest.approx(std, rel=0.03)
    # an AR(1)'s difference has std sqrt(2 (1 - rho)) std
    assert f["rest_noise_diff_std_counts"] == pytest.approx(std * math.sqrt(2 * (1 - rho)),
                                                            rel=0.03)


def test_press_figures_against_a_linear_response():
    """Counts falling by 200/N on electrode 0 and 100/N on the others: the slopes and the
    largest change are the analytic ones."""
    f = np.linspace(0.5, 10.0, 400)
    ref = np.stack([0.3 * f, 0.0 * f, -f], axis=1)       # shear 0.3 |F_n|
    mag = np.linalg.norm(ref, axis=1)
    gains = np.full(19, -100.0)
    gains[0] = -200.0
    tared = mag[:, None] * gains[None, :]
    out = press_figures(tared, ref, np.zeros(len(f), np.int64))
    assert out["steepest_slope_counts_per_n"] == pytest.approx(-200.0)
    assert out["sum_abs_slope_counts_per_n"] == pytest.approx(200.0 + 18 * 100.0)
    assert out["largest_rising_slope_counts_per_n"] == pytest.approx(-100.0)
    low = (mag >= 2) & (mag <= 5)
    assert out["largest_change_2_5n_counts"] == pytest.approx(200 * np.median(mag[low]))
    assert out["shear_max_n"] == pytest.approx(3.0)
    assert out["contact_diff_std_counts"] > 0


def test_within_a_factor_of_the_real_range():
    assert within(5.0, (5.0, 5.9)) and within(8.8, (5.0, 5.9)) and not within(8.9, (5.0, 5.9))
    assert within(3.4, (5.0, 5.9)) and not within(3.3, (5.0, 5.9))
    assert within(-500.0, (-367.0, -182.0)) and within(-122.0, (-367.0, -182.0))
    assert not within(-100.0, (-367.0, -182.0)) and not within(-600.0, (-367.0, -182.0))
    assert within(-1e9, (-np.inf, 50.0)) and not within(80.0, (-np.inf, 50.0))
    assert not within(float("nan"), (0.0, 1.0))


def test_every_real_figure_is_computed(session):
    _, log = session
    base = np.median(log.no_contact["electrodes"].astype(float), axis=0)
    contact = np.zeros(len(log.t), np.int64)
    ref = np.array([log.wrench[np.searchsorted(log.wrench_t, t)][:3] for t in log.t])
    use = np.linalg.norm(ref, axis=1) > 0.3
    out = finger_statistics(log.frames["electrodes"], log.no_contact["electrodes"],
                            log.frames["electrodes"][use] - base, ref[use], contact[use])
    assert set(out) == set(REAL) and all(np.isfinite(v) for v in out.values())


def press_ws(tmp_path, *extra: str, presses: int = 5, fingers: tuple[str, ...] = ("index",)):
    ws = project_workspace(tmp_path / "ws")
    args = ("--profile", "smoke", "--set",
            f"tactile.protocol.presses.fingers={json.dumps(list(fingers))}",
            "--set", f"tactile.protocol.presses.presses={presses}", *extra)
    return ws, args


def test_the_simulated_layout_reads_back_through_the_press_stage_without_a_checkpoint(
        tmp_path):
    from stages.tactile.presses import read_presses

    ws, args = press_ws(tmp_path, "--set", 'tactile.force_benchmark.checkpoint="none"',
                        fingers=("index", "thumb"))
    r = ws.mfm("run", *args, "tactile.presses", timeout=600)
    folder = ws.root / "data_raw" / "tactile" / "presses-sim"
    assert sorted(p.name for p in folder.glob("*.mcap")) == ["index.mcap", "thumb.mcap"]
    log = read_presses(folder / "index.mcap")
    assert log.fingers == ["index"] and len(log.contacts) == 5
    assert all(c["tare"] is not None for c in log.contacts)       # a rest before each
    assert "index" in log.no_contact and log.meta["absent_fields"] == "none"
    assert log.meta["biotac_rate_hz"] == "100.0"
    res = json.loads(ws.out("tactile.presses", "results.json").read_text())
    assert res["recordings"] == [] and len(res["simulated"]) == 2
    assert "not evaluated" in res["note"] and "no ICRA 2019 checkpoint" in res["note"]
    fig = res["simulated"][0]["fingers"]["index"]["sensor"]
    assert set(REAL) <= set(fig) and fig["frames"] > 100
    # the stage's own check: every press found as one contact, each landing where commanded
    show = ws.mfm("show", *args, "tactile.record_presses").stdout
    assert '"contacts_found": 5' in show and '"presses": 5' in show
    assert "Traceback" not in r.stderr


def test_the_press_stage_on_simulated_presses_with_the_network(checkpoint, tmp_path):
    ws, args = press_ws(tmp_path, "--set", f'tactile.force_benchmark.checkpoint="{checkpoint}"',
                        presses=8)
    ws.mfm("run", *args, "tactile.presses", timeout=600)
    res = json.loads(ws.out("tactile.presses", "results.json").read_text())
    for rec in res["simulated"]:
        (finger,) = rec["fingers"]
        r = rec["fingers"][finger]
        assert r["split"].startswith("by contact") and r["frames_test"] > 100
        assert 0.0 < r["median_deg"] < 90.0
        assert set(r["by_site"]) == {"pad", "tip"}
        assert r["by_site"]["pad"]["frames"] + r["by_site"]["tip"]["frames"] == r["frames_test"]


def test_a_files_only_workspace_without_press_logs_says_where_they_go(tmp_path):
    ws, args = press_ws(tmp_path, "--set", 'tactile.record.source="files"')
    r = ws.mfm("run", *args, "tactile.record_presses", check=False)
    assert r.returncode != 0
    assert 'tactile.record.source = "files" but data_raw/tactile/presses-sim/ holds no logs' \
        in r.stderr + r.stdout
    assert not (ws.root / "data_raw" / "tactile" / "presses-sim").exists()


@pytest.mark.parametrize("lie, expect", [
    ({"biotac_rate_hz": "50"}, "index.mcap, topic /biotac/index: its stamps come at 100.0 Hz "
                               "(median spacing), but the recording's metadata says "
                               "biotac_rate_hz = 50"),
    ({"contacts": "9"}, "index.mcap, topic /press/events: its metadata says 9 contacts, but its "
                        "contact events hold 5"),
    ({"absent_fields": "pdc"}, "index.mcap, topic /biotac/index: its metadata says the PDC is "
                               "absent, but the frames hold PDC values"),
    ("stretched", "stamps come at 50.0 Hz (median spacing), but the recording's metadata says "
                  "biotac_rate_hz = 100"),
])
def test_a_press_recording_that_contradicts_its_metadata_is_refused(tmp_path, lie, expect):
    """A press log whose stated rates, contact count or absent fields the data contradict:
    refused by name (file, topic, what was expected), nothing current replaced."""
    from conftest import outputs_of, replace_raw, rewrite_mcap, stretch_time

    ws, args = press_ws(tmp_path, "--set", 'tactile.force_benchmark.checkpoint="none"')
    ws.mfm("run", *args, "tactile.presses", timeout=600)
    before = outputs_of(ws, "tactile.presses")
    path = ws.root / "data_raw" / "tactile" / "presses-sim" / "index.mcap"
    if lie == "stretched":
        rewrite_mcap(path, tmp_path / "lie.mcap", stretch_time(2.0))
    else:
        rewrite_mcap(path, tmp_path / "lie.mcap", lambda topic, t, p: p,
                     metadata={"presses": lie})
    original = replace_raw(path, (tmp_path / "lie.mcap").read_bytes())
    r = ws.mfm("run", *args, "tactile.presses", check=False, timeout=600)
    assert r.returncode == 1 and expect in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
    assert outputs_of(ws, "tactile.presses") == before
    replace_raw(path, original)
    assert ws.mfm("run", *args, "tactile.presses", timeout=600).returncode == 0
