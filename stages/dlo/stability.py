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


# -- the analysis of 4.4.3 on logged runs: compensators, configurations, per-joint verdicts -------


def compensators(meta: dict) -> tuple[dict, dict]:
    """The gains and transfer functions analysed, from a DLO's FT run metadata (its Ziegler-
    Nichols probe K_u, T_u and the gains that ran): ZN's PD as the recording computed it, ZN's
    PID (k_P = 0.6 K_u, k_I = 1.2 K_u / T_u, k_D = 0.075 K_u T_u) and the controller as run
    (with its derivative and force filters)."""
    ku, tu = float(meta["k_u"]), float(meta["t_u"])
    gains = {"PD": {"kp": float(meta["zn_kp"]), "kd": float(meta["zn_kd"])},
             "PID": {"kp": 0.6 * ku, "ki": 1.2 * ku / tu, "kd": 0.075 * ku * tu},
             "as_run": {"kp": float(meta["kp"]), "kd": float(meta["kd"]),
                        "derivative_tau_s": float(meta.get("derivative_tau_s", 0.0)),
                        "force_tau_s": float(meta.get("force_tau_s", 0.0))}}
    comps = {"PD": pd(gains["PD"]["kp"], gains["PD"]["kd"]),
             "PID": pid(gains["PID"]["kp"], gains["PID"]["ki"], gains["PID"]["kd"]),
             "as_run": with_force_filter(pd(gains["as_run"]["kp"], gains["as_run"]["kd"],
                                            gains["as_run"]["derivative_tau_s"]),
                                         gains["as_run"]["force_tau_s"])}
    return gains, comps


def fvt_linearisation_mismatch(meta: dict, as_run: dict) -> str | None:
    """The FVT loop linearised about u_f = 0 is x* (k_P + k_D s): None when that is the FT
    run's PD (what this analysis assumes), else what differs."""
    import math

    lin = {k: float(meta["speed_m_s"]) * float(meta[k]) for k in ("kp", "kd")}
    if all(math.isclose(lin[k], as_run[k], rel_tol=1e-6, abs_tol=1e-12) for k in lin):
        return None
    return (f"the FVT loop linearised (x* k_P = {lin['kp']:.4g}, x* k_D = {lin['kd']:.4g}) is "
            f"not the FT run's ({as_run['kp']:.4g}, {as_run['kd']:.4g}); this analysis "
            f"assumes it is")


def run_couplings(q: np.ndarray, grasp: np.ndarray, force: np.ndarray, t: np.ndarray,
                  kinematics, transient_s: float, configurations: int, damping: float
                  ) -> tuple[list[tuple[np.ndarray, np.ndarray]], float, int]:
    """The couplings (a, b) of :func:`joint_coupling` at ``configurations`` control steps of a
    logged run after ``transient_s``, with the logged force's direction brought into the base
    frame by the rotation fitted (on every 25th step) between the logged task-frame grasp
    positions and the joint encoders'. ``kinematics(q) -> (position, _, jacobian)``. Returns the
    couplings, the fit's residual (m) and the number of steps picked."""
    fit = np.arange(0, len(q), 25)
    base = np.array([kinematics(q[i])[0] for i in fit])
    rot, resid = task_rotation(grasp[fit], base)
    use = np.flatnonzero(t >= transient_s)
    if len(use) == 0:
        raise ValueError(f"the run ends before transient_s = {transient_s} s")
    pick = use[np.linspace(0, len(use) - 1, int(configurations)).round().astype(int)]
    out = []
    for i in pick:
        f = force[i]
        if np.linalg.norm(f) < 1e-9:
            continue
        d = -(rot @ f) / np.linalg.norm(f)   # the hand stretches the DLO against its pull
        out.append(joint_coupling(kinematics(q[i])[2], d, damping))
    return out, resid, int(len(pick))


def joint_motor(s: dict, pos: int) -> tuple[float, float, float, tuple]:
    """(K_m, J, B, C_v) of the ``pos``-th analysed joint, reflected through its gear, from the
    ``dlo.stability`` params table (lists parallel to its ``joints``)."""
    n = s["gear_ratio"][pos]
    km = s["torque_constant"][pos] * n
    jj = s["rotor_inertia"][pos] * n * n + s["link_inertia"][pos]
    return km, jj, s["viscous_friction"][pos], pi(s["velocity_kp"][pos], s["velocity_ki"][pos])


def joint_verdicts(motor: tuple, comps: dict, a: np.ndarray, b: np.ndarray,
                   dominant: np.ndarray, k_max: float, w: np.ndarray
                   ) -> tuple[dict, dict[str, np.ndarray]]:
    """One joint over every configuration (``a``, ``b``: its couplings there): per compensator
    whether it is stable at all of them, the fraction that pass, whether it is where 4.4.3's
    diagonal dominance holds, and the worst k_max min Re G with its frequency; and the Nyquist
    curve at the worst configuration (Re, Im) per compensator."""
    km, jj, bb, cv = motor
    row: dict = {"K_m": km, "J": jj, "B": bb,
                 "a_m": [float(np.abs(a).min()), float(np.abs(a).max())],
                 "gain_share": [float((a * b).min()), float((a * b).max())]}
    curves = {}
    for cname, cf in comps.items():
        worst, passed, passed_dominant = None, 0, 0
        for c in range(len(a)):
            num, den = loop_transfer(km, jj, bb, cv, cf, gain=a[c] * b[c], coupling=a[c] ** 2)
            res = circle_criterion(num, den, k_max, w)
            passed += res["stable"]
            passed_dominant += bool(res["stable"] and dominant[c])
            if worst is None or res["min_real"] < worst["min_real"]:
                worst = res
        row[cname] = {"stable": passed == len(a), "stable_fraction": passed / len(a),
                      "stable_where_dominant": bool(passed_dominant == dominant.sum()),
                      "worst_kmax_re": worst["min_real"] * k_max, "at_w_rad_s": worst["at_w"]}
        curves[f"{cname}/re"], curves[f"{cname}/im"] = worst["h"].real, worst["h"].imag
    return row, curves


def analyse_dlo(configs: list[tuple[np.ndarray, np.ndarray]], comps: dict, s: dict,
                names: list[str], k_max: float, w: np.ndarray) -> tuple[dict, dict]:
    """Every analysed joint of one DLO over its configurations; the diagonal-dominance
    fraction, the gain shares' range and the verdicts (all joints stable, and where dominant).
    4.4.3's diagonal dominance: every analysed joint moves with its own coupling (a share a_i
    b_i >= 0); where the inverse drives two joints against each other the per-joint loops are
    not the system's, so the verdict is also given over the dominant configurations alone."""
    a = np.array([c[0] for c in configs])
    b = np.array([c[1] for c in configs])
    index = [int(n[1:]) - 1 for n in names]
    dominant = ((a * b)[:, index] >= 0.0).all(axis=1)
    out: dict = {"configurations": len(configs),
                 "gain_share_sum": [float((a * b).sum(1).min()), float((a * b).sum(1).max())],
                 "dominant_fraction": float(dominant.mean()), "joints": {}}
    curves = {}
    for pos, (name, ji) in enumerate(zip(names, index, strict=True)):
        row, cv = joint_verdicts(joint_motor(s, pos), comps, a[:, ji], b[:, ji], dominant,
                                 k_max, w)
        out["joints"][name] = row
        curves |= {f"{name}/{k}": v for k, v in cv.items()}
    out["verdict"] = {c: all(r[c]["stable"] for r in out["joints"].values()) for c in comps}
    out["verdict_where_dominant"] = {
        c: all(r[c]["stable_where_dominant"] for r in out["joints"].values()) for c in comps}
    return out, curves
