"""The generated WAM matches its DH table (forward kinematics in PyBullet vs plain numpy)."""

import random

from conftest import require

from stages.robot.wam import JOINT_NAMES, LIMITS, dh_forward, wam_urdf

pb = require("pybullet")

TOOL = ('<link name="tool_root"><inertial><mass value="0.01"/><inertia ixx="1e-6" iyy="1e-6" '
        'izz="1e-6" ixy="0" ixz="0" iyz="0"/></inertial></link>')


def test_urdf_forward_kinematics_matches_dh(tmp_path):
    path = tmp_path / "wam.urdf"
    path.write_text(wam_urdf(TOOL))
    cid = pb.connect(pb.DIRECT)
    try:
        body = pb.loadURDF(str(path), useFixedBase=True, physicsClientId=cid)
        names = [pb.getJointInfo(body, i, physicsClientId=cid)[1].decode() for i in range(7)]
        assert tuple(names) == JOINT_NAMES
        rng = random.Random(0)
        for _ in range(20):
            q = [rng.uniform(lo, hi) for lo, hi in LIMITS]
            for j, v in enumerate(q):
                pb.resetJointState(body, j, v, physicsClientId=cid)
            pos = pb.getLinkState(body, 7, computeForwardKinematics=True, physicsClientId=cid)[4]
            ref = dh_forward(q)
            assert max(abs(pos[r] - ref[r][3]) for r in range(3)) < 1e-6
    finally:
        pb.disconnect(cid)


def test_the_jacobian_is_np_cross_bit_for_bit_and_in_fortran_order():
    """wam.kinematics writes its cross products out: they must be np.cross's bits on the same
    origins and axes, and the Jacobian must stay in Fortran order (the layout np.vstack of
    transposes gave it): BLAS takes another kernel for another layout, and the DLO runs' last
    bits, then their figures, move with it. The point itself against the plain-list DH chain."""
    import numpy as np

    from stages.robot.wam import kinematics

    rng = np.random.default_rng(3)
    for _ in range(200):
        q = rng.uniform(-2.5, 2.5, 7)
        tool = rng.uniform(-0.2, 0.2, 3)
        p, rot, jac = kinematics(q, tool)
        t = np.array(dh_forward(list(q)))
        assert np.allclose(p, t[:3, 3] + t[:3, :3] @ tool, atol=1e-12)
        origins, axes = _frames(q)
        assert np.array_equal(jac[3:], axes.T)
        assert np.array_equal(jac[:3], np.cross(axes, p - origins).T)
        assert jac.flags["F_CONTIGUOUS"] and not jac.flags["C_CONTIGUOUS"]


def _frames(q):
    """Each joint's origin and axis (the frame before its rotation), by numpy products of the
    DH rows as kinematics chains them."""
    import math

    import numpy as np

    from stages.robot.wam import DH_A, DH_ALPHA, DH_D

    t = np.eye(4)
    origins, axes = [t[:3, 3].copy()], [t[:3, 2].copy()]
    for i in range(6):
        ct, st = math.cos(q[i]), math.sin(q[i])
        ca, sa = math.cos(DH_ALPHA[i]), math.sin(DH_ALPHA[i])
        t = t @ np.array([[ct, -st * ca, st * sa, DH_A[i] * ct],
                          [st, ct * ca, -ct * sa, DH_A[i] * st],
                          [0.0, sa, ca, DH_D[i]], [0.0, 0.0, 0.0, 1.0]])
        origins.append(t[:3, 3].copy())
        axes.append(t[:3, 2].copy())
    return np.array(origins), np.array(axes)
