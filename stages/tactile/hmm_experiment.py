"""The Chapter 2 experiment: 12 sector HMMs, session folds, real-time windows, the beta rule.

Plain functions on arrays (the stage in stages/tactile/steps/hmm.py does the file I/O):
train one HMM per 30-degree sector on the first 500 ms of its training trials, score every
test trial's sliding 250 ms windows under all 12 models (from the perturbation's start to the
trial's end), take the argmax as the estimate, and
measure the real-time decision rule of 2.3.0.2 (act when the best log-likelihood leads every
other by at least beta).
"""

from __future__ import annotations

import math

import numpy as np

from stages.tactile.hmm import GaussianHMM


def sectors(angles: np.ndarray, n_sectors: int = 12) -> np.ndarray:
    """0-based sector of each angle (rad): sector s covers [s, s + 1) * 360 / n_sectors."""
    a = np.mod(angles, 2 * math.pi)
    return np.minimum((a / (2 * math.pi) * n_sectors + 1e-9).astype(int), n_sectors - 1)


def train_models(x: np.ndarray, y: np.ndarray, n_sectors: int, n_states: int, covariance: str,
                 n_iter: int, tol: float, cov_floor: float, seed: int) -> list[GaussianHMM]:
    """One HMM per sector, trained on that sector's sequences (n, T, D)."""
    models = []
    for s in range(n_sectors):
        seqs = x[y == s]
        if len(seqs) == 0:
            raise ValueError(f"sector {s + 1} has no training trials")
        models.append(GaussianHMM(n_states, covariance, n_iter=n_iter, tol=tol,
                                  cov_floor=cov_floor, seed=seed + s).fit(seqs))
    return models


def window_logliks(models: list[GaussianHMM], x: np.ndarray, window: int,
                   lengths: np.ndarray | None = None, start: str = "prior") -> np.ndarray:
    """(n, M, T): each model's log-likelihood of the preceding ``window`` steps, every step
    (``start``: GaussianHMM.window_scores). With ``lengths``, sequence i holds only its first
    lengths[i] steps (NaN from there on)."""
    if lengths is None:
        return np.stack([m.window_scores(x, window, start) for m in models], axis=1)
    lengths = np.asarray(lengths)
    out = np.full((len(x), len(models), x.shape[1]), np.nan)
    for n in np.unique(lengths):
        rows = np.nonzero(lengths == n)[0]
        out[rows, :, :n] = window_logliks(models, x[rows, :n], window, start=start)
    return out


def error_rate_over_time(ll: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Fraction of trials whose argmax sector is wrong, at every step (T,)."""
    return (ll.argmax(axis=1) != y[:, None]).mean(axis=0)


def leads(ll: np.ndarray) -> np.ndarray:
    """(n, T): how far the best model's log-likelihood leads the second's at every step
    (ll is (n, M, T)); -inf after a trial's end (NaN in ``ll``)."""
    top2 = np.sort(ll, axis=1)[:, -2:, :]          # NaN sorts last
    lead = top2[:, 1] - top2[:, 0]
    return np.where(np.isnan(lead), -np.inf, lead)


def beta_rule(ll: np.ndarray, y: np.ndarray, betas: list[float], step_s: float = 0.01
              ) -> list[dict]:
    """For each beta: decide at the first step where the best model leads all others by at
    least beta. Latency (s from the perturbation's start), accuracy of the decisions made,
    the fraction of trials decided before they end, and the fraction decided correctly. Steps
    after a trial's end are NaN in ``ll`` and never decide."""
    lead = leads(ll)
    best = np.where(np.isnan(ll), -np.inf, ll).argmax(axis=1)  # (n, T)
    out = []
    for b in betas:
        hit = lead >= b
        decided = hit.any(axis=1)
        first = np.where(decided, hit.argmax(axis=1), -1)
        rows = np.nonzero(decided)[0]
        correct = best[rows, first[rows]] == y[rows]
        out.append({
            "beta": float(b), "decided_fraction": float(decided.mean()),
            "accuracy": float(correct.mean()) if len(rows) else float("nan"),
            "latency_s_median": float(np.median((first[rows] + 1) * step_s)) if len(rows)
            else float("nan"),
            "latency_s_mean": float(np.mean((first[rows] + 1) * step_s)) if len(rows)
            else float("nan"),
            "latency_s_p90": float(np.percentile((first[rows] + 1) * step_s, 90))
            if len(rows) else float("nan"),
            "correct_fraction": float(correct.sum() / len(ll)),
        })
    return out
