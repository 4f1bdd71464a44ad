"""A reference for the tactile testbed's direction error that does not run the simulator.

The gripper is a Cartesian spring, the arm's compliance C = J K_q^-1 J^T taken at the point
between the two fingertips (the pair's forces are equal, so their moment about that point
cancels), in the contact plane x-z. Each fingertip's skin is a tangential spring k stuck at an
anchor; when its pull exceeds the static limit mu_s N the anchor slips so the stretch falls to
the kinetic limit mu_k N / k (the Coulomb stick/slip the testbed's skin model states). Nothing
moves fast enough for inertia or damping to matter, so the state at each commanded displacement
s is the static equilibrium: the tips at s u - 2 k C e, the stretch e their offset from the
anchor. The F/T sensor reads the tip's pull on the face, k e, so the measured direction is e's.

Built from the testbed's geometry and gains (PyBullet's Jacobian, the servo gains, the skin's
parameters), not from its physics loop: a change in how the arm, the servo or the skin behaves
shows as a disagreement.
"""

from __future__ import annotations

import math

import numpy as np


def compliance_between_tips(tb) -> np.ndarray:
    """The arm's 2 x 2 Cartesian compliance (m/N) in the contact plane (world x, z) at the
    object's centre, the midpoint of the fingertips, in the grasp pose."""
    p, pc = tb.p, {"physicsClientId": tb.cid}
    p.restoreState(tb.state, **pc)   # the grasp pose (each trial starts from it too)
    flange = p.getLinkState(tb.arm, 7, computeForwardKinematics=True, **pc)
    rot = np.array(p.getMatrixFromQuaternion(flange[5])).reshape(3, 3)
    local = rot.T @ (np.array(tb.cfg.object_centre) - np.array(flange[4]))
    zeros = [0.0] * 9
    jl, _ = p.calculateJacobian(tb.arm, 7, local.tolist(), list(tb.q_grasp) + [0.0, 0.0],
                                zeros, zeros, **pc)
    jv = np.array(jl)[:, :7]
    c = jv @ np.diag(1.0 / np.array(tb.cfg.joint_kp)) @ jv.T
    return c[np.ix_([0, 2], [0, 2])]


def predicted_angle_error(tb, angle: float, grip_force: float, distance: float,
                          compliance: np.ndarray | None = None, steps: int = 4000) -> float:
    """The measured shear's direction minus the commanded one (rad, wrapped) at the end of a
    perturbation of ``distance`` along ``angle``, from the quasi-static model above
    (``compliance``: :func:`compliance_between_tips` of ``tb``, computed here when not given)."""
    skin = tb.cfg.skin
    c = compliance_between_tips(tb) if compliance is None else compliance
    k, n = skin.stiffness, grip_force
    u = np.array([math.cos(angle), math.sin(angle)])
    to_stretch = np.linalg.inv(np.eye(2) + 2.0 * k * c)   # e = (I + 2 k C)^-1 (s u - anchor)
    anchor = np.zeros(2)
    e = np.zeros(2)
    for s in np.linspace(0.0, distance, steps):
        for _ in range(10):   # a slip lets the arm spring back, which may stretch it again
            e = to_stretch @ (s * u - anchor)
            if k * np.linalg.norm(e) <= skin.mu_static * n:
                break
            tips = s * u - 2.0 * k * c @ e
            anchor = tips - e * (skin.mu_kinetic * n / k) / np.linalg.norm(e)
    return (math.atan2(e[1], e[0]) - angle + math.pi) % (2.0 * math.pi) - math.pi
