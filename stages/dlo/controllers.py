"""The FT and FVT tension controllers of Chapter 4, their reference generators, Algorithm 1,
and the operational-space velocity to joint command step that follows them.

numpy only, no simulator, no engine: a lab can ``from stages.dlo.controllers import
FVTController`` on its own robot. Forces in N, velocities in m/s, times in s. Both controllers
take the measured wrist force f (the DLO's pull on the end-effector, as a wrist F/T sensor
reports it) and return an end-effector linear velocity for a traditional motion controller.
"""

from __future__ import annotations

import math

import numpy as np


def limit_speed(v: np.ndarray, v_max: float) -> np.ndarray:
    """Scale a velocity down to at most ``v_max`` (the dissertation's 20 cm/s safety limit)."""
    s = float(np.linalg.norm(v))
    return v if s <= v_max or s == 0.0 else v * (v_max / s)


class LowPass:
    """First-order low-pass of a sampled signal, time constant ``tau`` (1 / (1 + tau s),
    discretised by backward Euler); the first sample passes as it is, ``tau`` = 0 passes every
    sample. The controllers run the measured force through one (``force_tau``), as a wrist F/T
    sensor's pipeline does, and their derivative through another."""

    def __init__(self, dt: float, tau: float = 0.0):
        self.dt, self.tau = dt, tau
        self.value = None

    def reset(self) -> None:
        self.value = None

    def __call__(self, x):
        x = np.asarray(x, dtype=float)
        if self.value is None or self.tau <= 0.0:
            self.value = x
        else:
            self.value = self.value + self.dt / (self.tau + self.dt) * (x - self.value)
        return self.value


class DerivativeFilter:
    """de/dt of a sampled signal: the backward difference through a first-order low-pass of
    time constant ``tau`` (D(s) = s / (1 + tau s), discretised by backward Euler); ``tau`` = 0
    is the raw difference. At 500 Hz the raw difference has its largest gain at the Nyquist
    frequency (2 / dt), where it excites the arm-DLO chain's fast modes (docs/dlo.md)."""

    def __init__(self, dt: float, tau: float = 0.0):
        self.dt, self.tau = dt, tau
        self.prev = None
        self.smooth = LowPass(dt, tau)

    def reset(self) -> None:
        self.prev = None
        self.smooth.reset()

    def __call__(self, x):
        x = np.asarray(x, dtype=float)
        raw = np.zeros_like(x) if self.prev is None else (x - self.prev) / self.dt
        self.prev = x
        return self.smooth(raw)


class FTController:
    """Force Trajectory control (eqs. 4.1-4.3): one PD controller per force component.

    u = K_P e_f + K_D de_f/dt, e_f = f* - f, the derivative by finite differences at the
    control rate through a first-order low-pass of time constant ``derivative_tau``
    (:class:`DerivativeFilter`; 0: unfiltered); the measured force first through a low-pass of
    time constant ``force_tau`` (0: none); u is the commanded end-effector velocity (m/s).

    Sign: f and f* are the DLO's pull on the hand (toward the proximal contact point). Raising
    the tension along a direction means moving the hand away from p, against the pull, so with
    positive gains the command is u = -(K_P e + K_D de/dt): ``direction = -1``."""

    def __init__(self, kp: np.ndarray | float, kd: np.ndarray | float, dt: float = 0.002,
                 v_max: float = 0.2, direction: float = -1.0, derivative_tau: float = 0.0,
                 force_tau: float = 0.0):
        self.kp = np.broadcast_to(np.asarray(kp, dtype=float), (3,)).copy()
        self.kd = np.broadcast_to(np.asarray(kd, dtype=float), (3,)).copy()
        self.dt, self.v_max, self.direction = dt, v_max, direction
        self.derivative = DerivativeFilter(dt, derivative_tau)
        self.force = LowPass(dt, force_tau)
        self.last_u = np.zeros(3)      # the PD output before the speed limit

    def reset(self) -> None:
        self.derivative.reset()
        self.force.reset()

    def step(self, f_desired: np.ndarray, f_measured: np.ndarray) -> np.ndarray:
        e = np.asarray(f_desired, dtype=float) - self.force(f_measured)               # (4.1)
        de = self.derivative(e)
        u = self.direction * (self.kp * e + self.kd * de)                              # (4.2)
        self.last_u = u
        return limit_speed(u, self.v_max)                                              # (4.3)


class FVTController:
    """Force-Velocity Trajectory control (eqs. 4.4-4.8).

    One PD controller on the force-magnitude error gives u_f (its derivative and the measured
    force filtered as in :class:`FTController`); the commanded direction is
    (x_hat* - u_f f_hat) / ||.|| (4.6), the commanded speed the desired one (4.7); when the DLO
    is slack (|f| below ``slack_force``) the hand moves along -f_hat (4.8), away from where the
    DLO pulls, to take up the slack. ``internals`` keeps u_f and the angles of Figure 4.9.

    e_f is signed here (f* - |f|): eq. 4.4's L2 norm of the vector error would make u_f
    positive even when the DLO is too taut, which would pull harder still; for the magnitude
    control of eq. 4.5 the signed magnitude error is what the text describes."""

    def __init__(self, kp: float, kd: float, dt: float = 0.002, v_max: float = 0.2,
                 slack_force: float = 0.5, derivative_tau: float = 0.0, force_tau: float = 0.0):
        self.kp, self.kd, self.dt, self.v_max = kp, kd, dt, v_max
        self.slack_force = slack_force
        self.derivative = DerivativeFilter(dt, derivative_tau)
        self.force = LowPass(dt, force_tau)
        self.internals: dict[str, float] = {}

    def reset(self) -> None:
        self.derivative.reset()
        self.force.reset()

    def step(self, f_desired: float, xdot_desired: np.ndarray, f_measured: np.ndarray
             ) -> np.ndarray:
        f = self.force(f_measured)
        xd = np.asarray(xdot_desired, dtype=float)
        speed = float(np.linalg.norm(xd))
        fmag = float(np.linalg.norm(f))
        e = f_desired - fmag                                                           # (4.4)
        de = float(self.derivative(e))
        u_f = self.kp * e + self.kd * de                                               # (4.5)
        x_hat_d = xd / speed if speed > 0 else np.zeros(3)
        if fmag < self.slack_force:
            direction = -f / fmag if fmag > 0 else x_hat_d                             # (4.8)
        else:
            f_hat = f / fmag
            raw = x_hat_d - u_f * f_hat                                                # (4.6)
            n = float(np.linalg.norm(raw))
            direction = raw / n if n > 0 else x_hat_d
        u = limit_speed(max(speed, 0.0) * direction, self.v_max)                       # (4.7)
        self.internals = {
            "u_f": u_f,
            "angle_force_command_deg": _angle_deg(f, direction),
            "angle_desired_command_deg": _angle_deg(x_hat_d, direction),
        }
        return u


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    if na == 0 or nb == 0:
        return float("nan")
    return math.degrees(math.acos(max(-1.0, min(1.0, float(a @ b) / (na * nb)))))


# -- reference generators -----------------------------------------------------------------------


def ft_cone_reference(f_star: float, length: float, alpha: float, omega: float,
                      t: np.ndarray) -> np.ndarray:
    """Eqs. 4.12-4.16: desired force vectors on a cone of slant height ``length`` and opening
    angle ``alpha`` (rad) swept at ``omega`` (rad/s); each points from the grasp point toward
    the proximal contact point. (n, 3)."""
    theta = alpha * np.sin(omega * t)                                                  # (4.13)
    phi = -alpha * np.cos(omega * t)
    s = np.stack([length * np.sin(theta), np.full_like(t, length * math.cos(alpha)),
                  length * np.sin(phi)], axis=1)                                       # (4.12)
    s_hat = s / np.linalg.norm(s, axis=1, keepdims=True)                               # (4.14)
    return f_star * -s_hat                                                             # (4.15-16)


def fvt_circle_velocity(speed: float, omega: float, t: np.ndarray) -> np.ndarray:
    """Eq. 4.17: x_dot*(t) = speed [cos wt, 0, sin wt]. (n, 3)."""
    return speed * np.stack([np.cos(omega * t), np.zeros_like(t), np.sin(omega * t)], axis=1)


def _moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average of ``window`` samples, the window shrunk at the ends."""
    half = window // 2
    c = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(x, axis=0)])
    i = np.arange(len(x))
    lo, hi = np.maximum(0, i - half), np.minimum(len(x), i + half + 1)
    return (c[hi] - c[lo]) / (hi - lo)[:, None]


def velocity_profile(poses: np.ndarray, t_demo: np.ndarray, t_sub: float, control_hz: float,
                     window: int, speed: float, gamma: float, filter_first: bool = False
                     ) -> np.ndarray:
    """Algorithm 1: a reference velocity trajectory (n, 3) from a demonstrated path.

    Subsample every t_sub, smooth with a centred moving average of ``window`` samples (shrunk at
    the ends), spline at the control rate over the time the smoothed path takes at ``speed``,
    differentiate and normalise, stretch in time by ``gamma``, spline again, scale by speed.

    ``filter_first`` applies the moving average to the demonstration at its recorded rate,
    before subsampling. As printed, Algorithm 1 filters the subsamples; with 4.5.2's numbers
    (t_SUB = 0.5 s, n = 72) that averages 36 s of a demonstration a few tens of seconds long and
    the path collapses toward its mean, while 72 samples at the arm's 500 Hz are 0.14 s of
    smoothing (docs/dlo.md)."""
    from scipy.interpolate import CubicSpline

    poses = np.asarray(poses, dtype=float)
    t_demo = np.asarray(t_demo, dtype=float)
    if filter_first:
        poses = _moving_average(poses, window)
    sub_t = np.arange(t_demo[0], t_demo[-1] + 1e-12, t_sub)                           # 1
    sub = np.stack([np.interp(sub_t, t_demo, poses[:, k]) for k in range(3)], axis=1)
    filt = sub if filter_first else _moving_average(sub, window)                       # 2
    seg = np.linalg.norm(np.diff(filt, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    total = arc[-1] / speed                                                            # 3
    keep = np.concatenate([[True], seg > 1e-12])
    path = CubicSpline(arc[keep] / arc[-1] * total, filt[keep], axis=0)
    dt = 1.0 / control_hz
    t_out = np.arange(0.0, total + 1e-12, dt)                                          # 4
    d = path(t_out, 1)                                                                 # 5
    d_hat = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    t_gamma = total * gamma                                                            # 6
    stretched = CubicSpline(t_out * gamma, d_hat, axis=0)
    t_final = np.arange(0.0, t_gamma + 1e-12, dt)                                      # 7
    out = stretched(t_final)
    out /= np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)
    return speed * out                                                                 # 8


# -- operational-space velocity to joint commands -------------------------------------------------


def dls_joint_velocity(jacobian: np.ndarray, v_linear: np.ndarray, orientation_error: np.ndarray,
                       k_orientation: float = 2.0, damping: float = 0.01,
                       q: np.ndarray | None = None, limits: np.ndarray | None = None,
                       k_limits: float = 0.0) -> tuple[np.ndarray, float]:
    """Joint velocities for a linear end-effector velocity with the orientation held, through a
    damped-least-squares inverse of the 6 x n geometric Jacobian; also the inverse condition
    number sigma_min / sigma_max of its 3 x n linear block (the manipulability the dissertation
    plots; the full 6 x n mixes metres and radians). ``orientation_error`` is the rotation
    vector of R_des R^T.

    With ``q``, ``limits`` (n x 2) and ``k_limits`` > 0 a redundant arm also moves, in the
    Jacobian's null space, down the gradient of Liegeois' joint-limit criterion
    H = sum(((q - q_mid) / (q_max - q_min))^2) / 2, at ``k_limits`` times it: the self-motion a
    7-DOF arm has with the hand's pose fixed steers its joints away from their limits (one
    redundant degree of freedom cannot always free all of them; docs/dlo.md) and leaves the
    hand's twist unchanged. A joint riding on its limit sends every limit impulse to the wrist
    sensor."""
    twist = np.concatenate([np.asarray(v_linear, float), k_orientation * np.asarray(
        orientation_error, float)])
    j = np.asarray(jacobian, float)
    jj = j @ j.T + damping**2 * np.eye(6)
    qdot = j.T @ np.linalg.solve(jj, twist)
    if k_limits > 0.0 and q is not None and limits is not None:
        j_pinv = j.T @ np.linalg.inv(jj)
        lim = np.asarray(limits, float)
        mid, span = lim.mean(axis=1), lim[:, 1] - lim[:, 0]
        grad = (np.asarray(q, float) - mid) / span ** 2
        qdot = qdot - (np.eye(j.shape[1]) - j_pinv @ j) @ (k_limits * grad)
    s = np.linalg.svd(j[:3], compute_uv=False)
    return qdot, float(s[-1] / s[0])
