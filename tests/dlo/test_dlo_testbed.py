"""The DLO testbed, its Ziegler-Nichols probing and its logs, against independent references:
PyBullet's own kinematics, an analytic sampled loop, static equilibrium, mcap-ros2-support."""

import math
import random

import numpy as np
import pytest
from conftest import require

from stages.dlo.sim.tasks import PostGeometry, post_testbed, run_post
from stages.dlo.sim.testbed import DLO, RobotConfig, Scene
from stages.dlo.tuning import ziegler_nichols
from stages.logs import cdr
from stages.logs.reader import LogError, decode_tension_control
from stages.logs.schemas import SCHEMAS

require("pybullet")

ROPE = DLO("rope", 0.032, 0.7, 150.2e6, 0.5, 20, 0.016, 0.0, False)
LINE = DLO("fishing_line", 0.00033, 0.00008, 2.7e9, 0.25, 20, 0.0015, 0.005, True)
GEO = PostGeometry(12.5, math.radians(8.0), 0.04, 0.295)


def test_numpy_kinematics_match_pybullet():
    """stages.robot.wam.kinematics (used by the control loop) against PyBullet's FK and
    calculateJacobian on the same URDF, at random joint angles."""
    import pybullet as p

    from stages.robot.wam import kinematics

    tb = post_testbed(ROPE, GEO, RobotConfig(), Scene(), 0)
    try:
        rng = np.random.default_rng(1)
        cfg = tb.cfg
        for _ in range(5):
            q = rng.uniform(-1.0, 1.0, 7)
            for j in range(7):
                p.resetJointState(tb.arm, j, q[j], physicsClientId=tb.cid)
            ls = p.getLinkState(tb.arm, tb.hand_link, computeForwardKinematics=True,
                                physicsClientId=tb.cid)
            rot = np.array(p.getMatrixFromQuaternion(ls[5])).reshape(3, 3)
            grasp = np.array(ls[4]) + rot @ np.array([0.0, 0.0, cfg.hand_length])
            pos, r, jac = kinematics(q, cfg.tool)
            np.testing.assert_allclose(pos, grasp, atol=1e-6)
            np.testing.assert_allclose(r, rot, atol=1e-6)
            zeros = [0.0] * 7
            jl, ja = p.calculateJacobian(tb.arm, tb.hand_link, [0.0, 0.0, cfg.hand_length],
                                         q.tolist(), zeros, zeros, physicsClientId=tb.cid)
            np.testing.assert_allclose(jac[:3], np.array(jl), atol=1e-6)
            np.testing.assert_allclose(jac[3:], np.array(ja), atol=1e-6)
    finally:
        tb.close()


@pytest.mark.parametrize("pitch", [0.0, 20.0])
def test_post_scene_places_the_post_and_holds_the_hand_pitched(pitch):
    """The post's root and the hand's pitch come from the scene (params [dlo.post] base,
    hand_pitch_deg): the DLO is tethered under the moved post, the grasp point starts on the
    cone below it, and the hand's axis (tool z, the DLS step's held orientation) points forward
    and pitch deg down, by our numpy kinematics; the commanded posture keeps it so through a
    second of FT control."""
    from stages.dlo.controllers import FTController
    from stages.robot.wam import kinematics

    base = (0.84, 0.05, 0.40)
    tb = post_testbed(ROPE, GEO, RobotConfig(), Scene(post_base=base, hand_pitch_deg=pitch), 0)
    try:
        assert tb.anchor[0] == pytest.approx(base[0] - 0.012)
        assert tb.anchor[1] == pytest.approx(base[1])
        assert tb.anchor[2] == pytest.approx(base[2] - 0.019 - ROPE.sim_radius - 0.001)
        a = math.radians(pitch)
        want = np.array([math.cos(a), 0.0, -math.sin(a)])
        q = [st[0] for st in tb.p.getJointStates(tb.arm, tb.joints, physicsClientId=tb.cid)]
        pos, rot, _ = kinematics(q, tb.cfg.tool)
        assert np.allclose(pos, tb.start_grasp, atol=1e-4)
        assert np.allclose(rot[:, 2], want, atol=1e-6)
        tb.settle(0.2)
        ctl = FTController(0.01, 0.0, dt=tb.dt, v_max=0.2)
        step = tb.read()
        for _ in range(500):
            step = tb.step(ctl.step(np.array([0.0, -12.5, 0.0]), step.force))
        # the commanded posture holds the orientation (the joints' compliance under the DLO's
        # pull tilts the actual hand by a degree or two: physics, not the controller)
        _, rot, _ = kinematics(tb.q_des, tb.cfg.tool)
        assert np.degrees(np.arccos(np.clip(rot[:, 2] @ want, -1, 1))) < 0.5
    finally:
        tb.close()


def test_calibrated_wrist_force_is_zero_with_the_dlo_released():
    """Static equilibrium: with nothing on the hand, the calibrated reading removes the hand's
    weight and the bias, leaving noise and the calibration residual (0.01 N)."""
    tb = post_testbed(ROPE, GEO, RobotConfig(), Scene(), 3)
    try:
        tb.release()
        tb.settle(0.6)
        forces = np.array([tb.step(np.zeros(3)).force for _ in range(100)])
        np.testing.assert_allclose(forces.mean(axis=0), 0.0, atol=0.06)
    finally:
        tb.close()


@pytest.mark.parametrize("dlo", [ROPE, LINE], ids=["rope", "fishing_line"])
def test_ft_control_on_the_testbed_holds_the_tension_toward_the_tether(dlo):
    """The measured pull points from the grasp point toward the tether (the sign convention
    of the controllers) and FT control brings its magnitude to f*."""
    log = run_post(dlo, "FT", 0.02, 0.0, GEO, 2.0, RobotConfig(), Scene(), 5)
    a = log.array()
    mag = np.linalg.norm(a[:, 1:4], axis=1)
    late = a[:, 0] > 1.0
    assert abs(mag[late].mean() - 12.5) < 0.6
    ref = a[:, 4:7]
    cos = (a[late, 1:4] * ref[late]).sum(axis=1) / (mag[late] * 12.5)
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).mean() < 15.0


def test_ziegler_nichols_finds_the_ultimate_gain_of_a_sampled_loop():
    """An integrating plant with one step of delay, f[k+1] = f[k] + c K e[k-1]: its
    characteristic polynomial z^2 - z + cK has roots on the unit circle at cK = 1, at
    z = exp(+-i pi / 3), i.e. K_u = 1 / c and T_u = 6 steps."""
    dt, c, f_star = 0.002, 0.5, 12.5

    def probe(k: float):
        f = np.zeros(3000)
        e_prev = f_star
        aborted = False
        for i in range(1, len(f)):
            e = f_star - f[i - 1]
            f[i] = f[i - 1] + c * k * e_prev
            e_prev = e
            if abs(f[i]) > 6 * f_star:
                aborted = True
                f = f[: i + 1]
                break
        return f, dt, aborted

    zn = ziegler_nichols(probe, 0.05, 20.0, f_star, ratio=1.02, max_probes=40)
    assert zn["k_u"] == pytest.approx(1.0 / c, rel=0.03)
    assert zn["t_u"] == pytest.approx(6 * dt, rel=0.1)
    # ZN's P gain (0.8 K_u) on this plant: the roots of z^2 - z + c k_P lie inside the unit
    # circle, so the loop settles on f* (the probe at that gain neither aborts nor rings on)
    roots = np.roots([1.0, -1.0, c * zn["zn_kp"]])
    assert np.abs(roots).max() < 1.0
    f, _dt, aborted = probe(zn["zn_kp"])
    assert not aborted and abs(f[-200:] - f_star).max() < 1e-3 * f_star


def _task_loop(dt: float, f_star: float, lengths: dict | None = None):
    """A P-only probe of the sampled loop below whose plant gain c is 0.5, then 1.0 from 2 to
    4 s, then 0.5 again; it honours ``until`` (checked every 100 samples) and notes each run's
    length in ``lengths``."""
    def probe(k: float, until=None):
        noise = np.random.default_rng(0).normal(0.0, 0.01, 3000)
        f = np.zeros(3000)
        e_prev = f_star
        for i in range(1, len(f)):
            c = 1.0 if 1000 <= i < 2000 else 0.5
            e = f_star - f[i - 1]
            f[i] = f[i - 1] + np.clip(c * k * e_prev, -1.0, 1.0) + noise[i]
            e_prev = e
            if until is not None and (i + 1) % 100 == 0 and until(f[: i + 1], dt):
                f = f[: i + 1]
                break
        if lengths is not None:
            lengths[k] = len(f)
        return f, dt, False
    return probe


def test_ziegler_nichols_over_a_task_finds_the_smallest_ultimate_gain_along_it():
    """The same sampled loop with a plant gain that changes along the task (c = 0.5, then 1.0
    from 2 to 4 s, then 0.5 again, as the arm's configuration changes), its rate limited so an
    unstable stretch rings in a bounded cycle instead of diverging, and a little sensor noise
    to start the ringing from: the ultimate gain is 1 / c,
    2 at the start and the end and 1 in the middle. Judged on the last window (a step probe at
    one configuration) the bisection finds 2; judged over every window of the whole task, 1,
    the gain a controller for the whole task must stay under."""
    dt, f_star = 0.002, 12.5
    probe = _task_loop(dt, f_star)
    last = ziegler_nichols(probe, 0.05, 20.0, f_star, ratio=1.02, max_probes=40)
    every = ziegler_nichols(probe, 0.05, 20.0, f_star, ratio=1.02, max_probes=40,
                            judge="every")
    assert last["k_u"] == pytest.approx(2.0, rel=0.03)
    assert every["k_u"] == pytest.approx(1.0, rel=0.03)
    assert every["t_u"] == pytest.approx(6 * dt, rel=0.1)
    # the oscillating probes say where along the task they rang: below the start's K_u, in a
    # window that overlaps the unstable stretch
    rang = [h for h in every["probes"] if h["verdict"] == "sustained" and h["k"] < 2.0]
    assert rang and all(2.0 < h["at_s"] and h["at_s"] - 1.0 < 4.0 for h in rang)
    with pytest.raises(ValueError, match="judge"):
        ziegler_nichols(probe, 0.05, 20.0, f_star, judge="all")


def test_a_task_probe_that_rang_can_stop_there_with_the_same_result():
    """stop_early: the probe is handed until(force so far, dt) and ends its run once a window
    has rung. The same loop as above: the bisection, K_u, T_u and every probe's record are
    those of the whole runs, and the ringing probes simulated less."""
    dt, f_star = 0.002, 12.5
    lengths: dict[float, int] = {}
    probe = _task_loop(dt, f_star, lengths)

    whole = ziegler_nichols(probe, 0.05, 20.0, f_star, ratio=1.02, max_probes=40,
                            judge="every")
    assert set(lengths.values()) == {3000}
    lengths.clear()
    early = ziegler_nichols(probe, 0.05, 20.0, f_star, ratio=1.02, max_probes=40,
                            judge="every", stop_early=True)
    assert early == whole                                   # every probe's entry too
    rang = {h["k"] for h in early["probes"] if h["verdict"] == "sustained"}
    assert rang and all(lengths[k] < 3000 for k in rang)
    assert all(lengths[h["k"]] == 3000 for h in early["probes"] if h["k"] not in rang)
    # judged on the last window only there is nothing to stop for: the probe is not asked
    lengths.clear()
    ziegler_nichols(probe, 0.05, 20.0, f_star, ratio=1.02, max_probes=40, stop_early=True)
    assert set(lengths.values()) == {3000}


def _ros2_codec(msgtype: str):
    """mcap-ros2-support's encoder and decoder of one of our schemas (the reference)."""
    require("mcap_ros2")
    from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic

    return (serialize_dynamic(msgtype, SCHEMAS[msgtype])[msgtype],
            generate_dynamic(msgtype, SCHEMAS[msgtype])[msgtype])


def test_tension_control_encoder_matches_mcap_ros2_and_decodes_in_bulk():
    enc, dec = _ros2_codec("mfm_msgs/msg/TensionControl")
    rnd = random.Random(2)
    payloads, rows = [], []
    for _ in range(20):
        stamp = rnd.randrange(10**18)
        sec, nsec = divmod(stamp, 10**9)
        vals = [rnd.uniform(-20, 20) for _ in range(21)]
        phase, active = rnd.randrange(5), rnd.random() < 0.5
        msg = {"header": {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": "task"},
               "phase": phase, "active": active, "force": vals[0:3],
               "force_reference": vals[3:6], "force_magnitude_reference": vals[6],
               "velocity_reference": vals[7:10], "u": vals[10:13], "u_f": vals[13],
               "command_velocity": vals[14:17], "inverse_condition_number": vals[17],
               "grasp_position": vals[18:21]}
        data = cdr.tension_control(stamp, "task", phase, active, vals)
        assert data == enc(msg)
        back = dec(data)
        assert back.force_magnitude_reference == vals[6]
        payloads.append(data)
        rows.append((stamp, phase, active, vals))
    bulk = decode_tension_control(payloads)
    for i, (stamp, phase, active, vals) in enumerate(rows):
        assert bulk["stamp"][i] == stamp and bulk["phase"][i] == phase
        assert bool(bulk["active"][i]) == active
        np.testing.assert_array_equal(bulk["command_velocity"][i], vals[14:17])
        assert bulk["inverse_condition_number"][i] == vals[17]


def test_pose_array_encoder_matches_mcap_ros2():
    enc, dec = _ros2_codec("geometry_msgs/msg/PoseArray")
    rnd = random.Random(3)
    for n in (0, 1, 7):
        stamp = rnd.randrange(10**18)
        sec, nsec = divmod(stamp, 10**9)
        pts = [[rnd.uniform(-1, 1) for _ in range(3)] for _ in range(n)]
        msg = {"header": {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": "world"},
               "poses": [{"position": {"x": p[0], "y": p[1], "z": p[2]},
                          "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
                         for p in pts]}
        data = cdr.pose_array(stamp, "world", pts)
        assert data == enc(msg)
        back = dec(data)
        assert [[q.position.x, q.position.y, q.position.z] for q in back.poses] == pts


def test_reading_a_log_without_the_control_topic_names_file_and_topic(tmp_path):
    from stages.dlo.logs import read_run
    from stages.logs.mcap_io import RawLogWriter

    path = tmp_path / "ft-rope.mcap"
    with open(path, "wb") as f:
        w = RawLogWriter(f, {"/wam/wrench": "geometry_msgs/msg/WrenchStamped"})
        w.write("/wam/wrench", 10**9, cdr.wrench_stamped(10**9, "wrist_ft", [0.0] * 6))
        w.finish()
    with pytest.raises(LogError, match=r"ft-rope\.mcap.*/dlo/control"):
        read_run(path)
