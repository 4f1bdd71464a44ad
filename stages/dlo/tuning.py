"""Ziegler-Nichols tuning of a force loop: the ultimate gain and period from probe runs.

Pure (numpy only): ``ziegler_nichols`` takes any ``probe(k)`` that runs a P-only step to f* at
gain k and returns the force-magnitude trace, so a lab can tune its own robot with it, and the
testbed's probes (stages/dlo/sim/tasks.py) are one such function.
"""

from __future__ import annotations

import math

import numpy as np


def oscillation(force_mag: np.ndarray, dt: float, window_s: float = 0.25
                ) -> tuple[float, float, float, int]:
    """Peak-to-peak of the detrended force over the last and the previous windows, the
    oscillation period and the number of zero crossings in the last window."""
    w = int(round(window_s / dt))
    last, prev = force_mag[-w:], force_mag[-2 * w: -w]

    def detrend(x: np.ndarray) -> np.ndarray:
        k = np.arange(len(x))
        return x - np.polyval(np.polyfit(k, x, 1), k)

    a, b = detrend(last), detrend(prev)
    zc = np.flatnonzero(np.diff(np.sign(a)) != 0)
    period = 2.0 * float(np.mean(np.diff(zc))) * dt if len(zc) > 2 else math.nan
    return float(np.ptp(a)), float(np.ptp(b)), period, len(zc)


def _judge(fm: np.ndarray, dt: float, f_star: float, window_s: float, judge: str,
           min_p2p_frac: float):
    """ziegler_nichols' verdict on a finite trace: (rang, p2p last, p2p previous, period, end
    of the judged window in the tail, first index at 0.9 f*); None when the trace did not reach
    0.9 f* two windows before its end."""
    reached = np.flatnonzero(fm >= 0.9 * f_star)
    if len(reached) == 0 or len(fm) - reached[0] < int(2 * window_s / dt):
        return None
    tail = fm[reached[0]:]
    w = int(round(window_s / dt))
    ends = [len(tail)] if judge == "last" else range(2 * w, len(tail) + 1, w)
    for end in ends:
        p_last, p_prev, per, crossings = oscillation(tail[:end], dt, window_s)
        bad = p_last >= min_p2p_frac * f_star and p_last >= 0.9 * p_prev and crossings >= 4
        if bad:
            break
    return bad, p_last, p_prev, per, end, int(reached[0])


def ziegler_nichols(probe, k_lo: float, k_hi: float, f_star: float, ratio: float = 1.2,
                    min_p2p_frac: float = 0.12, max_probes: int = 12,
                    window_s: float = 1.0, judge: str = "last", stop_early: bool = False) -> dict:
    """The ultimate gain K_u and period T_u by bisection (in log space) on the proportional
    gain. ``probe(k)`` returns the force-magnitude trace of a P-only step to f* and its time
    step. A probe is "unstable" when its force diverges (the run aborts) or, once it has
    reached 0.9 f*, oscillates without decaying: at least four zero crossings of the detrended
    force in the last ``window_s``, a peak-to-peak above ``min_p2p_frac`` f* and at least 0.9
    times that of the window before. (A saturating probe, held by the 20 cm/s limit, shows as a
    slow limit cycle rather than a divergence: hence windows of a second.)

    ``judge = "last"`` looks at the last window only: the classical experiment, a step probe at
    one operating point. ``judge = "every"`` looks at every window after 0.9 f* is reached, for
    a probe that runs a whole task through changing configurations: the plant's gain changes
    along it, and the loop's ultimate gain is the smallest over the configurations the task
    passes through (a gain that oscillates anywhere on the task is too high for it).
    ZN's PD rule then gives k_P = 0.8 K_u, k_D = k_P T_u / 8.

    ``stop_early`` (with ``judge = "every"``): the probe is called ``probe(k, until)`` and may
    end its run as soon as ``until(force_mag_so_far, dt)`` is True, i.e. once a window has rung:
    nothing after that window enters the verdict, so the result and the probe history are
    those of the whole run, at the cost of the run up to the ringing."""
    if judge not in ("last", "every"):
        raise ValueError(f"judge {judge!r}: expected 'last' or 'every'")
    history = []
    period = math.nan

    def judged(fm: np.ndarray, dt: float):
        return _judge(fm, dt, f_star, window_s, judge, min_p2p_frac)

    def rang(fm: np.ndarray, dt: float) -> bool:
        j = judged(fm, dt) if np.isfinite(fm).all() else None
        return j is not None and j[0]

    def unstable(k: float) -> bool:
        nonlocal period
        fm, dt, aborted = (probe(k, rang) if stop_early and judge == "every" else probe(k))
        if aborted or not np.isfinite(fm).all():
            history.append({"k": k, "verdict": "diverged"})
            return True
        j = judged(fm, dt)
        if j is None:
            history.append({"k": k, "verdict": "slow"})
            return False
        bad, p_last, p_prev, per, end, reached0 = j
        entry = {"k": k, "p2p_last": p_last, "p2p_prev": p_prev, "period_s": per,
                 "verdict": "sustained" if bad else "decays"}
        if judge == "every" and bad:
            entry["at_s"] = float((reached0 + end) * dt)       # the end of the window that rang
        history.append(entry)
        if bad and math.isfinite(per):
            period = per
        return bad

    if unstable(k_lo):
        raise RuntimeError(f"Ziegler-Nichols: the lowest probe gain {k_lo} is already unstable")
    if not unstable(k_hi):
        raise RuntimeError(f"Ziegler-Nichols: the highest probe gain {k_hi} is still stable "
                           f"(probes: {history})")
    n = 2
    while k_hi / k_lo > ratio and n < max_probes:
        k = math.sqrt(k_lo * k_hi)
        if unstable(k):
            k_hi = k
        else:
            k_lo = k
        n += 1
    ku = math.sqrt(k_lo * k_hi)
    if not math.isfinite(period):
        # diverging probes only: the period of the last stable probe's ringing
        period = next((h["period_s"] for h in reversed(history)
                       if math.isfinite(h.get("period_s", math.nan))), math.nan)
    return {"k_u": ku, "t_u": period, "zn_kp": 0.8 * ku,
            "zn_kd": 0.8 * ku * period / 8.0 if math.isfinite(period) else 0.0,
            "probes": history}
