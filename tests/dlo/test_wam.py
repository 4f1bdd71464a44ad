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
