"""Chapter 4's controllers and analysis against analytic cases and textbook systems."""

import math

import numpy as np
import pytest

from stages.dlo.analysis import force_magnitude_error, offset_angle_deg, rise_time_95
from stages.dlo.controllers import (
    FTController,
    FVTController,
    dls_joint_velocity,
    ft_cone_reference,
    fvt_circle_velocity,
    velocity_profile,
)
from stages.dlo.stability import circle_criterion, loop_transfer, pd, pi, pid


def test_ft_on_a_linear_spring_converges_to_the_reference_force():
    """A DLO as a spring of stiffness k from p at the origin, slack below length L."""
    k, length, dt = 300.0, 0.5, 0.002
    ctrl = FTController(kp=0.02, kd=0.0005, dt=dt)
    x = np.array([0.3, 0.2, 0.1])
    p = np.zeros(3)
    f_star = 12.5 * np.array([-0.6, -0.8, 0.0])  # pull toward p along (-0.6, -0.8, 0)
    for _ in range(20000):  # 40 s: the lateral stiffness of a taut string is only T / L
        d = x - p
        stretch = np.linalg.norm(d) - length
        f = -k * max(stretch, 0.0) * d / np.linalg.norm(d)
        x = x + ctrl.step(f_star, f) * dt
    d = x - p
    f = -k * max(np.linalg.norm(d) - length, 0.0) * d / np.linalg.norm(d)
    np.testing.assert_allclose(f, f_star, atol=0.05)


def test_fvt_with_a_slack_dlo_moves_along_minus_f_hat():
    ctrl = FVTController(kp=0.5, kd=0.0, slack_force=0.5)
    f = np.array([0.1, -0.2, 0.05])
    u = ctrl.step(12.5, np.array([0.0, 0.0, 0.04]), f)
    np.testing.assert_allclose(u / np.linalg.norm(u), -f / np.linalg.norm(f))
    assert np.linalg.norm(u) == pytest.approx(0.04)


def test_fvt_with_zero_force_error_follows_the_desired_direction():
    ctrl = FVTController(kp=0.5, kd=0.1)
    xd = np.array([0.03, 0.0, 0.04])
    f = 12.5 * np.array([0.0, 1.0, 0.0])
    u = ctrl.step(12.5, xd, f)
    np.testing.assert_allclose(u, xd, atol=1e-12)
    assert ctrl.internals["angle_desired_command_deg"] == pytest.approx(0.0, abs=1e-6)
    assert ctrl.internals["angle_force_command_deg"] == pytest.approx(90.0)


def test_velocity_limit():
    ctrl = FTController(kp=10.0, kd=0.0, v_max=0.2)
    assert np.linalg.norm(ctrl.step(np.array([50.0, 0, 0]), np.zeros(3))) == pytest.approx(0.2)


def test_reference_generators():
    t = np.linspace(0, 30, 15001)
    f = ft_cone_reference(12.5, 0.5, math.radians(20), math.radians(8), t)
    np.testing.assert_allclose(np.linalg.norm(f, axis=1), 12.5)
    v = fvt_circle_velocity(0.04, math.radians(8), t)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 0.04)
    assert v[0] == pytest.approx([0.04, 0, 0])


def test_algorithm_1_returns_the_tangents_of_a_known_curve():
    # a demonstrated circle of radius 0.2 m, traversed unevenly, with a little hand noise
    rng = np.random.default_rng(0)
    t = np.linspace(0, 20, 4001)
    phase = 2 * math.pi * (t / 20 + 0.05 * np.sin(2 * math.pi * t / 20))
    poses = 0.2 * np.stack([np.cos(phase), np.sin(phase), np.zeros_like(t)], axis=1)
    poses += rng.normal(0, 1e-4, poses.shape)
    v = velocity_profile(poses, t, t_sub=0.05, control_hz=500, window=9, speed=0.16, gamma=1.0)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 0.16, rtol=1e-9)
    # at constant speed the profile's time is arc length, and it spans one turn: at sample k
    # it should point along the circle's tangent at angle 2 pi k / n
    ang = 2 * math.pi * np.arange(len(v)) / (len(v) - 1)
    tangent = np.stack([-np.sin(ang), np.cos(ang), np.zeros_like(ang)], axis=1)
    inner = slice(len(v) // 10, -len(v) // 10)
    cosines = (v[inner] / 0.16 * tangent[inner]).sum(axis=1)
    err = np.degrees(np.arccos(np.clip(cosines, -1, 1)))
    assert np.median(err) < 2.0 and err.max() < 4.0
    longer = velocity_profile(poses, t, 0.05, 500, 9, 0.16, gamma=2.5)
    assert len(longer) == pytest.approx(2.5 * len(v), rel=0.01)


def test_dls_inverse_and_inverse_condition_number():
    rng = np.random.default_rng(1)
    j = rng.normal(size=(6, 7))
    v = np.array([0.01, -0.02, 0.03])
    qd, icn = dls_joint_velocity(j, v, np.zeros(3), damping=1e-6)
    np.testing.assert_allclose(j @ qd, np.concatenate([v, np.zeros(3)]), atol=1e-8)
    s = np.linalg.svd(j[:3], compute_uv=False)
    assert icn == pytest.approx(s[-1] / s[0])


def test_joint_limit_avoidance_moves_in_the_null_space_and_away_from_the_limits():
    from scipy.linalg import null_space

    rng = np.random.default_rng(4)
    j = rng.normal(size=(6, 7))
    v = np.array([0.01, -0.02, 0.03])
    limits = np.array([[-2.0, 2.0]] * 7)
    q = rng.uniform(-1.9, 1.9, 7)
    plain, _ = dls_joint_velocity(j, v, np.zeros(3), damping=1e-6)
    qd, _ = dls_joint_velocity(j, v, np.zeros(3), damping=1e-6, q=q, limits=limits,
                               k_limits=5.0)
    extra = qd - plain
    n = null_space(j)                       # the arm's self-motion (one direction for 6 x 7)
    assert n.shape == (7, 1)
    # the hand's twist is unchanged: the added motion is a self-motion ...
    np.testing.assert_allclose(j @ qd, j @ plain, atol=1e-8)
    np.testing.assert_allclose(extra, n @ (n.T @ extra), atol=1e-8)
    # ... down the gradient of H = sum(((q - mid) / span)^2) / 2, i.e. -k n n^T grad H
    grad = (q - limits.mean(axis=1)) / (limits[:, 1] - limits[:, 0]) ** 2
    np.testing.assert_allclose(extra, -5.0 * n @ (n.T @ grad), atol=1e-8)
    assert grad @ extra < 0


def test_rise_time_and_errors_on_synthetic_signals():
    t = np.arange(0, 5, 0.002)
    tau = 0.2
    f = np.where(t < 1.0, 2.0, 12.5 - 10.5 * np.exp(-(t - 1.0) / tau))
    # 95 % of a first-order step: -tau ln(0.05)
    assert rise_time_95(t, f, 12.5, 1.0) == pytest.approx(-tau * math.log(0.05), abs=0.003)
    assert math.isnan(rise_time_95(t, np.full_like(t, 2.0), 12.5, 1.0))  # never reaches 95 %
    vec = np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 12.5]])
    np.testing.assert_allclose(force_magnitude_error(vec, 5.0), [0.0, 7.5])
    np.testing.assert_allclose(offset_angle_deg(np.array([[1.0, 1.0, 0]]),
                                                np.array([[1.0, 0, 0]])), [45.0])


def test_circle_criterion_on_textbook_systems():
    # H = 1/(s + 1): Re H > 0 everywhere: stable for any sector
    assert circle_criterion(np.array([1.0]), np.array([1.0, 1.0]), 1e6)["stable"]
    # H = 1/(s (s + 1)): Re H = -1/(1 + w^2) -> -1 as w -> 0: stable for k_max < 1 only
    num, den = np.array([1.0]), np.array([1.0, 1.0, 0.0])
    w = np.logspace(-4, 3, 5000)
    assert circle_criterion(num, den, 0.9, w)["stable"]
    assert not circle_criterion(num, den, 1.1, w)["stable"]


def test_loop_transfer_equals_eq_4_11_evaluated_directly():
    km, j, b = 0.8, 0.02, 0.3
    cv, cf = pi(5.0, 2.0), pid(0.3, 0.7, 0.05)
    num, den = loop_transfer(km, j, b, cv, cf)
    for w in (0.01, 0.7, 3.0, 90.0):
        s = 1j * w
        c_v = 5.0 + 2.0 / s
        c_f = 0.3 + 0.7 / s + 0.05 * s
        direct = (km * c_v * c_f + 1) / ((j * s + b) + km * c_v) / s
        assert np.polyval(num, s) / np.polyval(den, s) == pytest.approx(direct, rel=1e-12)
    # a PID force compensator adds -ki/w^2 to Re H: no sector bound survives at low frequency
    r = circle_criterion(num, den, 1.0, np.logspace(-4, 2, 2000))
    assert not r["stable"] and r["at_w"] < 1e-3


CLEAT = {"centre_yz": [0.0, 0.22], "bar_x": 0.70, "bar_radius": 0.02, "length": 0.44,
         "stem_height": 0.12, "stem_width": 0.04, "board_x": 0.80}


def _polyline(*pts, n=40):
    """Points along straight segments between (x, y, z) corners."""
    pts = [np.asarray(p, float) for p in pts]
    return np.concatenate([p + np.linspace(0.0, 1.0, n, endpoint=False)[:, None] * (q - p)
                           for p, q in zip(pts[:-1], pts[1:], strict=True)] + [pts[-1][None]])


def test_cleat_passes_tell_a_cleat_hitch_from_a_turn_round_the_base():
    """A rope drawn by hand round the cleat (bar axis x = 0.70, its back at 0.72, the turns'
    plane x = 0.75, the face side x = 0.65): the passes and their directions as drawn."""
    from stages.dlo.analysis import cleat_passes, is_figure_eight

    back, front = 0.75, 0.65
    # tied off at the robot's right below the stem, behind the bottom horn to the left, up,
    # behind the top horn to the right: the turn round the base
    turn = [(back, -0.14, 0.13), (back, 0.06, 0.15), (back, 0.06, 0.30), (back, -0.08, 0.31)]
    t = _polyline(*turn)
    assert cleat_passes(t, CLEAT) == ["B+", "T-"]
    assert not is_figure_eight(cleat_passes(t, CLEAT))
    # then out in front, down across the face to the left, back behind the bottom horn to the
    # right: the eight's crossing
    hitch = _polyline(*turn, (front, -0.10, 0.33), (front, 0.10, 0.10), (back, 0.10, 0.10),
                      (back, -0.15, 0.08))
    assert cleat_passes(hitch, CLEAT) == ["B+", "T-", "F+", "B-"]
    assert is_figure_eight(cleat_passes(hitch, CLEAT))
    # the same rope half a metre to the robot's left of the cleat, or one
    # passing above the top tip, makes no pass
    assert cleat_passes(hitch + np.array([0.0, 0.5, 0.0]), CLEAT) == []
    assert cleat_passes(_polyline((back, -0.2, 0.46), (back, 0.2, 0.46)), CLEAT) == []
    # a face crossing between two passes behind the same horn is not an eight
    assert not is_figure_eight(["B+", "F-", "B+"])
    assert is_figure_eight(["T-", "F+", "B-"])


def test_hitch_part_ends_at_the_grasp_point():
    from stages.dlo.analysis import hitch_part

    pts = _polyline((0.7, 0.0, 0.0), (0.7, 0.0, 0.5), (0.7, 0.3, 0.5))
    grasp = np.array([0.7, 0.0, 0.5])
    part = hitch_part(pts, grasp)
    assert np.allclose(part[-1], grasp) and np.allclose(part[0], pts[0])
    assert len(part) == 41


def test_a_rope_too_short_for_the_turn_is_refused_by_name():
    """dlo.cleat.rope_to_hand shorter than the turn round the stem needs: a clear error naming
    the param, before any simulation."""
    import tomllib
    from pathlib import Path

    from stages.dlo.sim.cleat_task import cleat_paths
    from stages.dlo.sim.testbed import Scene

    params = tomllib.loads((Path(__file__).parents[2] / "params.toml").read_text())
    cleat = dict(params["dlo"]["cleat"])
    assert set(cleat_paths(Scene(kind="cleat"), cleat, 0.016)) == {"phase1", "phase3", "phase4"}
    cleat["rope_to_hand"] = 0.25
    with pytest.raises(ValueError, match="rope_to_hand too short"):
        cleat_paths(Scene(kind="cleat"), cleat, 0.016)


def test_bar_clearance_of_points_by_hand():
    from stages.dlo.sim.cleat_task import bar_clearance

    xb, (yc, zc), half = CLEAT["bar_x"], CLEAT["centre_yz"], CLEAT["length"] / 2
    assert bar_clearance(np.array([[xb - 0.05, yc, zc]]), CLEAT) == pytest.approx(0.03)
    assert bar_clearance(np.array([[xb, yc, zc + half + 0.1]]), CLEAT) == pytest.approx(0.1)
    beyond = np.array([[xb + 0.05, yc, zc - half - 0.04]])          # past the tip and aside
    assert bar_clearance(beyond, CLEAT) == pytest.approx(0.05)
    both = np.concatenate([beyond, np.array([[xb, yc + 0.03, zc]])])
    assert bar_clearance(both, CLEAT) == pytest.approx(0.01)


def test_a_taut_rope_round_a_square_by_hand():
    """wrapped_length and taut_turn on a 2 x 2 square about the origin, the rope tied off at
    (-3, -1) on the extension of its bottom edge and wrapping it counterclockwise."""
    from stages.dlo.sim.cleat_task import taut_turn, wrapped_length

    sq = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    a = np.array([-3.0, -1.0])
    assert wrapped_length(a, sq, np.array([-3.0, -4.0])) == pytest.approx(3.0)   # no wrap
    # along the bottom edge to (1, -1), then straight up to the hand
    assert wrapped_length(a, sq, np.array([3.0, 1.0])) == pytest.approx(4.0 + 2.0 * math.sqrt(2))
    # along the bottom, up the right side, then to the hand above
    assert wrapped_length(a, sq, np.array([0.0, 3.0])) == pytest.approx(6.0 + math.sqrt(5))
    # where a rope of 6 + sqrt(5) is taut straight above the square: (0, 3)
    (p,) = taut_turn(a, sq, 6.0 + math.sqrt(5), math.pi / 2, math.pi / 2, n=1)
    assert p == pytest.approx([0.0, 3.0], abs=1e-9)
    with pytest.raises(ValueError, match="too short"):
        taut_turn(a, sq, 5.0, math.pi / 2, math.pi / 2, n=1)


# --- 4.4.3 in consistent units: per-joint couplings from the WAM's Jacobian -------------------

def _fd_displacement(q, tool, d, i, h=1e-6):
    """d . dp/dq_i by central differences of the reference (list-based) DH forward kinematics."""
    from stages.robot.wam import dh_forward

    def point(qq):
        t = np.array(dh_forward(list(qq)))
        return t[:3, 3] + t[:3, :3] @ np.asarray(tool)

    qp, qm = np.array(q, float), np.array(q, float)
    qp[i] += h
    qm[i] -= h
    return float(d @ (point(qp) - point(qm)) / (2 * h))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_joint_coupling_against_finite_differences_and_the_controller(seed):
    from stages.dlo.controllers import dls_joint_velocity
    from stages.dlo.stability import joint_coupling
    from stages.robot.wam import kinematics

    rng = np.random.default_rng(seed)
    q = rng.uniform(-1.0, 1.0, 7) + np.array([0, 0.8, 0, 1.8, 0, -1.0, 0])
    tool = (0.0, 0.0, 0.18)
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    jac = kinematics(q, tool)[2]
    a, b = joint_coupling(jac, d, damping=0.01)
    # a_i: the hand's displacement along d per radian of joint i (and the torque per newton)
    np.testing.assert_allclose(a, [_fd_displacement(q, tool, d, i) for i in range(7)],
                               atol=1e-7)
    # b: what the motion controller commands for a unit velocity along d, orientation held
    qdot, _ = dls_joint_velocity(jac, d, np.zeros(3), damping=0.01)
    np.testing.assert_allclose(b, qdot, atol=1e-12)
    # the joints' shares of the loop gain sum to d^T J J^# d: 1 for an exact inverse
    a0, b0 = joint_coupling(jac, d, damping=0.0)
    assert (a0 * b0).sum() == pytest.approx(1.0, abs=1e-9)
    assert (a * b).sum() == pytest.approx(1.0, abs=1e-2)
    # and the couplings squared sum to d^T J_v J_v^T d (J J^T folded into the nonlinearity)
    assert (a * a).sum() == pytest.approx(d @ jac[:3] @ jac[:3].T @ d)


def test_per_joint_loop_is_eq_4_11_in_joint_units():
    """One revolute joint, lever r, the DLO tangential: a = r (N m per N), b = 1 / r (rad per
    m). In joint units a Cartesian C_f becomes C_f / r^2 (rad/s per N m) and k_max becomes
    k_max r^2 (N m per rad); eq. 4.11 as printed with those is r^2 times G."""
    km, j, b = 41.8, 1.3, 1.0
    cv, (cfn, cfd) = pi(40.0, 200.0), pd(0.02, 6e-5)
    for r in (0.1, 0.5, 1.2):
        g = loop_transfer(km, j, b, cv, (cfn, cfd), gain=1.0, coupling=r * r)
        h = loop_transfer(km, j, b, cv, (cfn / r**2, cfd))
        for w in (0.05, 3.0, 110.0, 2000.0):
            s = 1j * w
            gv = np.polyval(g[0], s) / np.polyval(g[1], s)
            hv = np.polyval(h[0], s) / np.polyval(h[1], s)
            assert gv == pytest.approx(r * r * hv, rel=1e-9)
        k_max = 4e5
        ok_g = circle_criterion(*g, k_max)["stable"]
        ok_h = circle_criterion(*h, k_max * r * r)["stable"]
        assert ok_g == ok_h


def test_task_rotation_recovers_the_frame():
    from scipy.spatial.transform import Rotation

    from stages.dlo.stability import task_rotation

    rng = np.random.default_rng(5)
    r_true = Rotation.random(random_state=3).as_matrix()
    ang = np.linspace(0, 4, 200)
    task = np.stack([0.28 * np.cos(ang), 0.07 + 0 * ang, 0.28 * np.sin(ang)], 1)  # a circle
    base = task @ r_true.T + np.array([0.8, 0.1, 0.3])
    r, resid = task_rotation(task, base)
    np.testing.assert_allclose(r, r_true, atol=1e-9)
    assert resid < 1e-9 and np.linalg.det(r) == pytest.approx(1.0)
    r2, resid2 = task_rotation(task, base + rng.normal(0, 1e-3, base.shape))
    assert resid2 < 3e-3 and np.abs(r2 - r_true).max() < 0.02


def _joint_log(path, msgs):
    from stages.logs import cdr
    from stages.logs.mcap_io import RawLogWriter

    with open(path, "wb") as f:
        w = RawLogWriter(f, {"/wam/joint_states": "sensor_msgs/msg/JointState"})
        for t, names, pos in msgs:
            w.write("/wam/joint_states", t, cdr.joint_state(t, "wam", names, pos, pos, pos))
        w.finish()


def test_joint_states_read_in_the_arm_order_whatever_the_message_order(tmp_path):
    from stages.dlo.logs import ARM_JOINTS, read_joint_states

    names = list(reversed(ARM_JOINTS)) + ["finger"]
    msgs = [(1_000_000 * k, names, [float(k + i) for i in range(8)]) for k in range(1, 4)]
    _joint_log(tmp_path / "j.mcap", msgs)
    js = read_joint_states(tmp_path / "j.mcap")
    assert js["position"].shape == (3, 7)
    np.testing.assert_allclose(js["position"][0], [1.0 + 6 - i for i in range(7)])


@pytest.mark.parametrize("fault,expect", [
    ("missing_joint", "joint state without wam_j7"),
    ("nan", "non-finite joint position"),
    ("backwards", "out of order"),
    ("lengths", "7 joint names but 6 positions"),
])
def test_joint_state_faults_are_named(tmp_path, fault, expect):
    from stages.dlo.logs import ARM_JOINTS, read_joint_states
    from stages.logs.reader import LogError

    names, pos = list(ARM_JOINTS), [0.1] * 7
    msgs = [(1_000_000 * k, names, list(pos)) for k in range(1, 5)]
    if fault == "missing_joint":
        msgs[2] = (msgs[2][0], names[:6], pos[:6])
    elif fault == "nan":
        msgs[1][2][3] = float("nan")
    elif fault == "backwards":
        msgs[3] = (500_000, names, pos)
    elif fault == "lengths":
        msgs[2] = (msgs[2][0], names, pos[:6])
    _joint_log(tmp_path / "bad.mcap", msgs)
    with pytest.raises(LogError) as err:
        read_joint_states(tmp_path / "bad.mcap")
    text = str(err.value)
    assert "bad.mcap" in text and "/wam/joint_states" in text and expect in text


def test_a_log_without_joint_states_is_named(tmp_path):
    from stages.dlo.logs import read_joint_states
    from stages.logs.mcap_io import RawLogWriter
    from stages.logs.reader import LogError

    with open(tmp_path / "none.mcap", "wb") as f:
        RawLogWriter(f, {}).finish()
    with pytest.raises(LogError, match="no /wam/joint_states topic"):
        read_joint_states(tmp_path / "none.mcap")


def test_near_limits_counts_samples_and_closest_approach():
    from stages.dlo.analysis import near_limits

    limits = np.array([[-1.0, 1.0], [-2.0, 0.5]])
    q = np.array([[0.0, 0.0], [0.99, 0.0], [0.0, 0.49], [0.0, 0.6], [-0.5, -1.0]])
    r = near_limits(q, limits, margin_rad=0.02)
    assert r["any_fraction"] == pytest.approx(3 / 5)
    np.testing.assert_allclose(r["fraction"], [1 / 5, 2 / 5])
    np.testing.assert_allclose(r["closest_rad"], [0.01, -0.1])   # beyond the limit: negative


def test_derivative_filter_is_the_discrete_lowpassed_difference():
    """Against scipy: y = lfilter([a, -a] / dt, [1, -(1 - a)], x), a = dt / (tau + dt), and the
    attenuation at the Nyquist frequency a / (2 - a) of the raw difference's 2 / dt."""
    from scipy.signal import lfilter

    from stages.dlo.controllers import DerivativeFilter

    dt, tau = 0.002, 0.00275
    rng = np.random.default_rng(0)
    x = np.concatenate([[0.0], rng.normal(size=400)])
    filt = DerivativeFilter(dt, tau)
    y = np.array([filt(v) for v in x])
    a = dt / (tau + dt)
    ref = lfilter(np.array([a, -a]) / dt, [1.0, -(1.0 - a)], x)
    np.testing.assert_allclose(y, ref, atol=1e-9)
    raw = DerivativeFilter(dt, 0.0)
    alt = (-1.0) ** np.arange(2000)
    yr = np.array([raw(v) for v in alt])
    f2 = DerivativeFilter(dt, tau)
    yf = np.array([f2(v) for v in alt])
    assert np.abs(yr[-1]) == pytest.approx(2.0 / dt)
    assert np.abs(yf[-1]) == pytest.approx(2.0 / dt * a / (2.0 - a), rel=1e-6)


def test_pd_with_a_filtered_derivative_is_kp_plus_kd_s_over_1_plus_tau_s():
    kp, kd, tau = 0.02, 6e-5, 0.003
    num, den = pd(kp, kd, tau)
    for w in (0.1, 50.0, 300.0, 1e4):
        s = 1j * w
        assert np.polyval(num, s) / np.polyval(den, s) == pytest.approx(
            kp + kd * s / (1 + tau * s), rel=1e-12)
    assert pd(kp, kd, 0.0)[0].tolist() == [kd, kp]
    # behind the controllers' force low-pass
    from stages.dlo.stability import with_force_filter

    tf = 0.0032
    num, den = with_force_filter(pd(kp, kd, tau), tf)
    for w in (0.1, 50.0, 300.0, 1e4):
        s = 1j * w
        assert np.polyval(num, s) / np.polyval(den, s) == pytest.approx(
            (kp + kd * s / (1 + tau * s)) / (1 + tf * s), rel=1e-12)
    assert with_force_filter(pd(kp, kd, tau), 0.0)[1].tolist() == pd(kp, kd, tau)[1].tolist()


def test_force_lowpass_is_the_discrete_first_order_filter():
    """LowPass against scipy: y = lfilter([a], [1, -(1 - a)], x) started at the first sample,
    a = dt / (tau + dt), gain a / (2 - a) at the Nyquist frequency; tau = 0 passes the samples
    through. The controllers see the filtered force: FT's first command after a step of the
    measured force moves by a of the unfiltered one."""
    from scipy.signal import lfilter

    from stages.dlo.controllers import LowPass

    dt, tau = 0.002, 1.0 / (2.0 * math.pi * 50.0)
    rng = np.random.default_rng(1)
    x = rng.normal(size=500)
    lp = LowPass(dt, tau)
    y = np.array([lp(v) for v in x])
    a = dt / (tau + dt)
    ref, _ = lfilter([a], [1.0, -(1.0 - a)], x, zi=[(1.0 - a) * x[0]])
    np.testing.assert_allclose(y, ref, atol=1e-12)
    alt = LowPass(dt, tau)
    yn = np.array([alt(v) for v in (-1.0) ** np.arange(3000)])
    assert np.abs(yn[-1]) == pytest.approx(a / (2.0 - a), rel=1e-6)
    none = LowPass(dt, 0.0)
    assert [float(none(v)) for v in x[:5]] == x[:5].tolist()

    f_star = np.array([0.0, -12.5, 0.0])
    plain, filt = FTController(0.02, 0.0, dt=dt), FTController(0.02, 0.0, dt=dt, force_tau=tau)
    for c in (plain, filt):
        c.step(f_star, f_star)                           # settled: zero error
    step = f_star + np.array([0.0, -2.0, 0.0])           # the pull rises by 2 N
    assert filt.step(f_star, step) == pytest.approx(a * plain.step(f_star, step))
    fvt = FVTController(0.5, 0.0, dt=dt, force_tau=tau)
    fvt.step(12.5, np.array([0.04, 0.0, 0.0]), f_star)
    fvt.step(12.5, np.array([0.04, 0.0, 0.0]), step)
    assert fvt.internals["u_f"] == pytest.approx(0.5 * (12.5 - (12.5 + 2.0 * a)))


# -- 4.4.3 on logged runs, without logs (stages/dlo/stability.py) --------------------------------


def test_compensators_from_a_runs_metadata():
    from stages.dlo.stability import compensators

    meta = {"k_u": "2.0", "t_u": "0.5", "zn_kp": "1.6", "zn_kd": "0.1", "kp": "0.4", "kd": "0.02"}
    gains, comps = compensators(meta)
    assert gains["PID"] == pytest.approx({"kp": 1.2, "ki": 4.8, "kd": 0.075})   # ZN by hand
    assert gains["PD"] == {"kp": 1.6, "kd": 0.1}
    assert gains["as_run"]["derivative_tau_s"] == 0.0
    num, den = comps["PD"]                       # kp + kd s
    np.testing.assert_allclose(np.polyval(num, 2.0) / np.polyval(den, 2.0), 1.6 + 0.1 * 2.0)


def test_fvt_linearisation_is_checked_against_the_ft_gains():
    from stages.dlo.stability import fvt_linearisation_mismatch

    assert fvt_linearisation_mismatch({"speed_m_s": "0.5", "kp": "0.8", "kd": "0.04"},
                                      {"kp": 0.4, "kd": 0.02}) is None
    why = fvt_linearisation_mismatch({"speed_m_s": "0.5", "kp": "1.0", "kd": "0.04"},
                                     {"kp": 0.4, "kd": 0.02})
    assert "x* k_P = 0.5" in why and "not the FT run's (0.4" in why


def test_joint_verdicts_against_scipy_on_two_configurations():
    """The worst configuration's k_max min Re G equals scipy.signal.freqs of the hand-written
    G_i = (a b K_m C_v C_f + a^2) / ((J s + B) + K_m C_v) / s."""
    from scipy import signal

    from stages.dlo.stability import joint_verdicts, pd, pi

    km, jj, bb, cv = 2.0, 0.5, 0.1, pi(3.0, 1.0)
    cf = pd(0.02, 0.001)
    a, b = np.array([0.3, 0.5]), np.array([2.0, 1.0])
    w = np.logspace(-2, 3, 3000)
    k_max = 400.0
    row, curves = joint_verdicts((km, jj, bb, cv), {"PD": cf}, a, b, np.array([True, True]),
                                 k_max, w)
    worst = np.inf
    for ai, bi in zip(a, b, strict=True):
        s = 1j * w
        c_v = 3.0 + 1.0 / s
        c_f = 0.02 + 0.001 * s
        g = (ai * bi * km * c_v * c_f + ai ** 2) / ((jj * s + bb) + km * c_v) / s
        worst = min(worst, g.real.min())
    assert row["PD"]["worst_kmax_re"] == pytest.approx(worst * k_max, rel=1e-6)
    assert row["PD"]["stable"] == (worst > -1 / k_max)
    _w, h = signal.freqs(*pd(1.0, 0.0), worN=w[:3])
    assert curves["PD/re"].shape == w.shape and np.isfinite(h).all()


def _p_loop_on_a_winding_spring(controller: str, w: float, seconds: float = 12.0):
    """A point hand on a stiff spring to a fixed point p = 0 whose rest length shrinks at w
    (m/s, a DLO winding round a post), under a P-only FT loop on a reference rotating round
    the cone (eqs. 4.12-4.16) or an FVT loop on the circle (eq. 4.17): integrated by explicit
    Euler, independent of the analysis."""
    from stages.dlo.controllers import (
        FTController,
        FVTController,
        ft_cone_reference,
        fvt_circle_velocity,
    )

    f_star, L0, alpha, omega, k, dt = 12.5, 0.3, math.radians(60), math.radians(8), 2000.0, 1e-3
    kp = 0.0187
    t = np.arange(1, int(seconds / dt) + 1) * dt
    ref = ft_cone_reference(f_star, L0, alpha, omega, t)
    speed = omega * L0 * math.sin(alpha)
    # the FVT circle (eq. 4.17, in x-z) is the FT cone's circle about the cone's axis (y)
    vref = fvt_circle_velocity(speed, omega, t)
    x = -ref[0] / f_star * (L0 + f_star / k)          # on the cone, at the reference's tension
    if controller == "FVT":
        x = np.array([0.0, L0 * math.cos(alpha), -L0 * math.sin(alpha)]) * (1 + f_star / k / L0)
        ctl = FVTController(kp / speed, 0.0, dt=dt, v_max=10.0)
    else:
        ctl = FTController(kp, 0.0, dt=dt, v_max=10.0)
    fs, xs = [], []
    for i in range(len(t)):
        d = float(np.linalg.norm(x))
        f = -k * (d - (L0 - w * t[i])) * x / d         # the pull toward p
        fs.append(f)
        xs.append(x.copy())
        v = ctl.step(ref[i], f) if controller == "FT" else ctl.step(f_star, vref[i], f)
        x = x + dt * v
    return t, np.array(fs), np.array(xs), ref, vref, kp, f_star, L0, speed


@pytest.mark.parametrize("w", [0.0, 0.002])
def test_ft_tension_deficit_is_the_lag_and_the_hands_motion_along_the_pull(w):
    from stages.dlo.analysis import tension_deficit

    t, f, x, ref, _, kp, f_star, L0, speed = _p_loop_on_a_winding_spring("FT", w)
    keep = t > 2.0
    d = tension_deficit(t[keep], f[keep], x[keep], "FT", kp, f_star, f_ref=ref[keep],
                        free_length=L0)
    assert abs(d["predicted_n"] - d["measured_n"]) < 0.01 * abs(d["measured_n"]) + 1e-3
    # the shrinking rest length draws the hand toward p at w: a steady surplus of w / k_P
    assert abs(d["outward_n"] - w / kp) < 0.02 * w / kp + 1e-3
    if w == 0:
        # closed form, from the gain and the reference alone: sin(delta) = v_t / (k_P f*)
        closed = f_star * (math.sqrt(1 - (speed / (kp * f_star)) ** 2) - 1)
        assert closed < -0.1
        assert abs(d["measured_n"] - closed) < 0.06 * abs(closed)
        assert abs(d["a_priori_lag_n"] - closed) < 0.06 * abs(closed)
    else:    # the hand's circle shrinks with the rest length: the a-priori lag is an upper bound
        assert d["a_priori_lag_n"] < d["lag_n"] < 0


def test_fvt_tension_deficit_names_the_hands_motion_along_the_pull():
    from stages.dlo.analysis import tension_deficit

    w = 0.002
    t, f, x, _, vref, kp, f_star, _, speed = _p_loop_on_a_winding_spring("FVT", w)
    keep = t > 2.0
    d = tension_deficit(t[keep], f[keep], x[keep], "FVT", kp / speed, f_star, v_ref=vref[keep])
    assert abs(d["outward_n"] - w / kp) < 0.05 * w / kp
    assert abs(d["predicted_n"] - d["measured_n"]) < 0.05 * abs(d["measured_n"]) + 2e-3
    with pytest.raises(ValueError, match="expected 'FT' or 'FVT'"):
        tension_deficit(t, f, x, "PID", kp, f_star)
    bad = vref.copy()
    bad[5] = np.nan                       # an inactive step left in: named, not a NaN mean
    with pytest.raises(ValueError, match="v_ref must be given, finite and non-zero"):
        tension_deficit(t, f, x, "FVT", kp / speed, f_star, v_ref=bad)
    with pytest.raises(ValueError, match="f_ref must be given"):
        tension_deficit(t, f, x, "FT", kp, f_star)


def test_the_analysis_step_leaves_inactive_steps_out_of_the_deficit():
    from stages.dlo.steps.analysis import _deficit

    t, f, x, ref, vref, kp, f_star, L0, _ = _p_loop_on_a_winding_spring("FT", 0.0, seconds=4.0)
    run = {"t": t, "force": f, "grasp_position": x, "force_reference": ref.copy(),
           "velocity_reference": np.zeros_like(vref), "meta": {"free_length_m": str(L0)}}
    keep = t > 2.0
    whole = _deficit(run, keep, "FT", kp, f_star)
    run["force_reference"][-100:] = np.nan      # the controller inactive at the end
    part = _deficit(run, keep, "FT", kp, f_star)
    assert part is not None and np.isfinite(part["predicted_n"])
    assert abs(part["measured_n"] - whole["measured_n"]) < 0.02
    run["force_reference"][:] = np.nan
    assert _deficit(run, keep, "FT", kp, f_star) is None
    assert _deficit(run, keep, "FT", float("nan"), f_star) is None   # a lab's log, no gain
