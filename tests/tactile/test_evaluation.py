"""Chapter 3's evaluation maths (stages/tactile/evaluation.py) on cases worked by hand."""

import math
from statistics import NormalDist

import numpy as np
import pytest

from stages.tactile import evaluation as ev


def test_abs_direction_error_wraps_round_zero():
    a = np.radians([359.0, 10.0, 180.0])
    lab = np.radians([1.0, 350.0, 0.0])
    np.testing.assert_allclose(ev.abs_direction_error(np.sin(a), np.cos(a), lab), [2, 20, 180],
                               atol=1e-9)


def test_table_3_1_per_fold_and_the_average_of_the_folds():
    err = np.array([1.0, 6.0, 11.0, 16.0, 2.0, 3.0, 4.0, 20.0, 30.0, 0.5])
    fold = np.array([0, 0, 0, 0, 1, 1, 1, 1, 1, 1])
    t = ev.table_3_1(err, fold, [5.0, 10.0, 15.0])
    assert t["fold"] == [1, 2, -1]
    # fold 1: 3, 2, 1 of 4 exceed 5, 10, 15; fold 2: 2, 2, 2 of 6
    np.testing.assert_allclose(t["u5"], [0.75, 2 / 6, (0.75 + 2 / 6) / 2])
    np.testing.assert_allclose(t["u10"], [0.5, 2 / 6, (0.5 + 2 / 6) / 2])
    np.testing.assert_allclose(t["u15"], [0.25, 2 / 6, (0.25 + 2 / 6) / 2])


def test_table_3_2_interval_width_and_coverage():
    """A (sin, cos) = (0, 1) estimate with only sin uncertain: eq. 3.4's bound is
    atan(z sigma), and an error inside it is covered."""
    s = 0.1
    n = 4
    sin, cos = np.zeros(n), np.ones(n)
    var_s, var_c = np.full(n, s * s), np.zeros(n)
    fold = np.array([0, 0, 1, 1])
    z = NormalDist().inv_cdf(0.95)
    width = math.degrees(math.atan(z * s))
    err = np.array([width - 1, width + 1, width - 1, width - 2])
    t = ev.table_3_2(sin, cos, var_s, var_c, err, fold, [0.9])
    assert t["fold"] == [1, 2, -1]
    np.testing.assert_allclose(t["c90"], [width] * 3, rtol=1e-12)
    np.testing.assert_allclose(t["coverage90"], [0.5, 1.0, 0.75])


def test_reorder_lines_up_two_orders_of_the_same_frames():
    rng = np.random.default_rng(0)
    like = rng.permutation(50)
    rows = rng.permutation(50)
    value = rows * 10.0                  # a value carried by each frame number
    np.testing.assert_array_equal(value[ev.reorder(rows, like)], like * 10.0)


def test_robustness_slices_by_speed_and_grip_band():
    err = np.array([1.0, 9.0, 3.0, 12.0, 6.0])
    base = np.array([2.0, 8.0, 6.0, 1.0, 7.0])
    speed = np.array([0.02, 0.02, 0.04, 0.04, 0.04])
    grip = np.array([5.0, 6.0, 7.0, 8.0, 11.0])
    r = ev.robustness(err, base, speed, grip, [5.0], [5.0, 6.5, 8.0, 9.0, 10.0])
    # grip bands [5, 6.5): frames 0, 1; [6.5, 8): frame 2; [8, 9): frame 3; [9, 10): none
    assert r["slice"] == ["speed_m_s", "speed_m_s", "grip_force_n_from", "grip_force_n_from",
                          "grip_force_n_from"]
    assert r["value"] == [0.02, 0.04, 5.0, 6.5, 8.0]
    assert r["images"] == [2, 3, 2, 1, 1]
    assert r["median_error_deg"] == [5.0, 6.0, 5.0, 3.0, 12.0]
    assert r["linear_median_error_deg"] == [5.0, 6.0, 5.0, 6.0, 1.0]
    assert r["u5"] == [0.5, 2 / 3, 0.5, 0.0, 1.0]


def test_slice_verdict_against_twice_the_fold_spread():
    err = np.array([1.0, 2.0, 3.0, 4.0])
    fold = np.array([0, 0, 1, 1])       # fold medians 1.5 and 3.5: spread std = sqrt(2)
    rob = {"slice": ["speed_m_s", "speed_m_s", "grip_force_n_from"],
           "median_error_deg": [2.5, 2.5 + 2.9, 2.5 + 2.8]}
    v = ev.slice_verdicts(rob, err, fold)
    assert v["speed_m_s"]["fold_spread_deg"] == pytest.approx(math.sqrt(2))
    assert v["speed_m_s"]["max_abs_diff_deg"] == pytest.approx(2.9)
    assert v["speed_m_s"]["verdict"] == "an impact beyond the fold-to-fold spread"  # 2.9 > 2.83
    assert v["grip_force_n_from"]["verdict"] == "no meaningful impact"                # 2.8


def test_by_model_stacks_tables_with_a_model_column():
    out = ev.by_model([("a", {"fold": [0, -1], "x": [1.0, 2.0]}),
                       ("b", {"fold": [-1], "x": [3.0]})])
    assert out == {"model": ["a", "a", "b"], "fold": [0, -1, -1], "x": [1.0, 2.0, 3.0]}
