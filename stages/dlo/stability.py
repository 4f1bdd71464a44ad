"""Absolute stability of the force loop by the circle criterion (Chapter 4.4.3).

H(s) = (K_m C_v(s) C_f(s) + 1) / ((J s + B) + K_m C_v(s)) * 1/s   (eq. 4.11)
with a PI motor velocity loop C_v and a PD (or PID) force compensator C_f; the DLO is a static
nonlinearity in the sector [0, k_max]. The loop is absolutely stable if Re H(jw) > -1/k_max for
all w (eq. 4.10). Transfer functions are numpy polynomial coefficient arrays (highest power
first), evaluated with scipy.signal.freqs; the results are plain arrays a user can plot.
"""

from __future__ import annotations

import numpy as np


def pi(kp: float, ki: float) -> tuple[np.ndarray, np.ndarray]:
    return np.array([kp, ki]), np.array([1.0, 0.0])            # (kp s + ki) / s


def pd(kp: float, kd: float) -> tuple[np.ndarray, np.ndarray]:
    return np.array([kd, kp]), np.array([1.0])                 # kd s + kp


def pid(kp: float, ki: float, kd: float) -> tuple[np.ndarray, np.ndarray]:
    return np.array([kd, kp, ki]), np.array([1.0, 0.0])        # (kd s^2 + kp s + ki) / s


def loop_transfer(km: float, j: float, b: float, cv, cf) -> tuple[np.ndarray, np.ndarray]:
    """Numerator and denominator of H(s) of eq. 4.11."""
    (cvn, cvd), (cfn, cfd) = cv, cf
    pm = np.polymul
    # (Km Cv Cf + 1) = (Km cvn cfn + cvd cfd) / (cvd cfd)
    top = np.polyadd(km * pm(cvn, cfn), pm(cvd, cfd))
    # (J s + B + Km Cv) = ((J s + B) cvd + Km cvn) / cvd
    bottom = np.polyadd(pm([j, b], cvd), km * cvn)
    num = pm(top, cvd)
    den = pm(pm(pm(cvd, cfd), bottom), [1.0, 0.0])
    return num, den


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
