"""Absolute stability of the force loop by the circle criterion (Chapter 4.4.3).

H(s) = (K_m C_v(s) C_f(s) + 1) / ((J s + B) + K_m C_v(s)) * 1/s   (eq. 4.11)
with a PI motor velocity loop C_v and a PD (or PID) force compensator C_f; the DLO is a static
nonlinearity in the sector [0, k_max]. The loop is absolutely stable if Re H(jw) > -1/k_max for
all w (eq. 4.10). Transfer functions are numpy polynomial coefficient arrays (highest power
first), evaluated with scipy.signal.freqs; the results are plain arrays a user can plot.

Units. C_f is a Cartesian compensator (m/s of hand velocity per N of tension error) and the
DLO's stiffness a Cartesian one (N/m), while eq. 4.11 is written per joint (torque, rad). 4.4.3
folds the configuration-dependent J J^T into the nonlinearity; done per joint under its
diagonal-dominance assumption, joint i alone sees, for a tension f along the unit direction d
that stretches the DLO:
  a_i = (J_v^T d)_i  (m): the torque on joint i per newton, and the hand's stretch of the DLO
                         per radian of joint i (so the joint-space stiffness is k a_i^2, and
                         sum_i a_i^2 = d^T J_v J_v^T d);
  b_i = (J^# [d; 0])_i (rad/m): the joint velocity the motion controller (the damped
                         least-squares inverse, orientation held) commands per m/s along d.
In joint units eq. 4.11 then holds with C_f,i = C_f b_i / a_i and k_max,i = k_max a_i^2;
multiplied through by a_i^2 the criterion reads Re G_i(jw) > -1/k_max in the DLO's own units,
with G_i = (a_i b_i K_m C_v C_f + a_i^2) / ((J s + B) + K_m C_v) / s: ``loop_transfer`` with
``gain`` = a_i b_i (the share of the Cartesian loop gain joint i carries; the shares sum to
d^T J J^# d = 1) and ``coupling`` = a_i^2 (:func:`joint_coupling`).
"""

from __future__ import annotations

import numpy as np


def pi(kp: float, ki: float) -> tuple[np.ndarray, np.ndarray]:
    return np.array([kp, ki]), np.array([1.0, 0.0])            # (kp s + ki) / s


def pd(kp: float, kd: float, tau: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """kp + kd s / (1 + tau s): with tau > 0 the derivative is low-pass filtered, as the
    controllers run it (stages.dlo.controllers.DerivativeFilter)."""
    if tau > 0.0:
        return np.array([kd + kp * tau, kp]), np.array([tau, 1.0])
    return np.array([kd, kp]), np.array([1.0])                 # kd s + kp


def with_force_filter(c: tuple[np.ndarray, np.ndarray], tau: float
                      ) -> tuple[np.ndarray, np.ndarray]:
    """A compensator behind the first-order force low-pass 1 / (1 + tau s) the controllers run
    the measured force through (stages.dlo.controllers.LowPass); tau = 0: unchanged."""
    num, den = c
    return (num, np.polymul(den, [tau, 1.0])) if tau > 0.0 else (num, den)


def pid(kp: float, ki: float, kd: float) -> tuple[np.ndarray, np.ndarray]:
    return np.array([kd, kp, ki]), np.array([1.0, 0.0])        # (kd s^2 + kp s + ki) / s


def loop_transfer(km: float, j: float, b: float, cv, cf, gain: float = 1.0,
                  coupling: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Numerator and denominator of H(s) = (gain K_m C_v C_f + coupling) / ((J s + B) +
    K_m C_v) / s: eq. 4.11 with gain = coupling = 1, a joint's G_i in consistent units with
    gain = a_i b_i and coupling = a_i^2 (module docstring)."""
    (cvn, cvd), (cfn, cfd) = cv, cf
    pm = np.polymul
    # (g Km Cv Cf + c) = (g Km cvn cfn + c cvd cfd) / (cvd cfd)
    top = np.polyadd(gain * km * pm(cvn, cfn), coupling * pm(cvd, cfd))
    # (J s + B + Km Cv) = ((J s + B) cvd + Km cvn) / cvd
    bottom = np.polyadd(pm([j, b], cvd), km * cvn)
    num = pm(top, cvd)
    den = pm(pm(pm(cvd, cfd), bottom), [1.0, 0.0])
    return num, den


def joint_coupling(jacobian: np.ndarray, direction: np.ndarray, damping: float = 0.01
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(a, b) per joint for a 6 x n geometric Jacobian ([linear; angular], base frame) and the
    direction d (base frame) along which the hand stretches the DLO: a = J_v^T d (m), b the
    damped-least-squares joint velocity per m/s along d with the orientation held (rad/m), as
    stages.dlo.controllers.dls_joint_velocity commands it."""
    j = np.asarray(jacobian, float)
    d = np.asarray(direction, float)
    d = d / np.linalg.norm(d)
    a = j[:3].T @ d
    twist = np.concatenate([d, np.zeros(3)])
    b = j.T @ np.linalg.solve(j @ j.T + damping**2 * np.eye(6), twist)
    return a, b


def task_rotation(task_points: np.ndarray, base_points: np.ndarray) -> tuple[np.ndarray, float]:
    """The rotation R (base <- task) that best maps points logged in a task frame onto the same
    points in the robot's base frame (Kabsch, after removing both means), and the RMS residual
    (m): how a log's task-frame vectors are brought into the base frame of its Jacobians."""
    p = np.asarray(task_points, float)
    q = np.asarray(base_points, float)
    pc, qc = p - p.mean(axis=0), q - q.mean(axis=0)
    u, _, vt = np.linalg.svd(pc.T @ qc)
    sign = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    r = vt.T @ np.diag([1.0, 1.0, sign]) @ u.T
    residual = float(np.sqrt(((pc @ r.T - qc) ** 2).sum(axis=1).mean()))
    return r, residual


def nyquist(num: np.ndarray, den: np.ndarray, w: np.ndarray | None = None
            ) -> tuple[np.ndarray, np.ndarray]:
    from scipy import signal

    w = np.logspace(-3, 4, 4000) if w is None else w
    w, h = signal.freqs(num, den, worN=w)
    return w, h


def circle_criterion(num: np.ndarray, den: np.ndarray, k_max: float,
                     w: np.ndarray | None = None) -> dict:
    """Whether Re H(jw) > -1/k_max on the frequency grid, with the worst margin."""
    w, h = nyquist(num, den, w)
    re = h.real
    i = int(np.argmin(re))
    return {"stable": bool(re.min() > -1.0 / k_max), "min_real": float(re[i]),
            "at_w": float(w[i]), "bound": -1.0 / k_max, "w": w, "h": h}
