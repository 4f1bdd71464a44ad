"""Gaussian-emission hidden Markov models, trained with Baum-Welch (Appendix A), in numpy.

Read top to bottom: log-densities of the emissions (A.1), the forward and backward recursions
batched over all sequences at once (A.5-A.9), the posteriors gamma and xi (A.10-A.13), the
M-step (A.14-A.17), the EM loop, and a streaming scorer for real time. Training runs the
recursions in scaled probability space (one small matrix product per step, Rabiner's scaling
constants give the likelihood), with the log-space recursions as the fallback for the one case
scaling cannot represent (a frame that no reachable state explains within e^-745 of the best);
both agree with hmmlearn (tests/tactile/test_hmm.py). On the paper profile's shape this fits
11x faster than hmmlearn's default (benchmarks/bench_hmm.py).

Two guards the dissertation's data need (docs/sources.md, Models and metrics): features are
standardised (the log-likelihoods are still reported in the original units: the Jacobian of the
scaling is added back), and every covariance gets a floor ``cov_floor * I`` (in standardised units),
since plain EM drives full covariances singular on correlated 40-dim tactile data. Exact zeros in
the start and transition probabilities stay exactly -inf in log space.

The API follows hmmlearn: ``fit(sequences)``, ``score(sequence)``, ``score_samples(sequence)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.linalg import solve_triangular

LOG_2PI = math.log(2.0 * math.pi)


def logsumexp(a: np.ndarray, axis: int) -> np.ndarray:
    """log(sum(exp(a))) along ``axis``; all -inf stays -inf (no NaN, no warning)."""
    m = np.max(a, axis=axis, keepdims=True)
    m_safe = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore"):
        out = np.log(np.sum(np.exp(a - m_safe), axis=axis, keepdims=True)) + m_safe
    return np.squeeze(out, axis=axis)


def _log(p: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return np.log(p)


def _as_batch(sequences: np.ndarray | Sequence[np.ndarray], n_features: int | None = None
              ) -> list[np.ndarray]:
    """Sequences as a list of (T_i, D) float arrays, checked for NaN and shape."""
    if isinstance(sequences, np.ndarray) and sequences.ndim == 2:
        sequences = [sequences]
    out = []
    for i, s in enumerate(sequences):
        s = np.asarray(s, dtype=np.float64)
        if s.ndim != 2 or (n_features is not None and s.shape[1] != n_features):
            raise ValueError(f"sequence {i}: expected shape (T, {n_features or 'D'}), "
                             f"got {s.shape}")
        bad = np.argwhere(~np.isfinite(s))
        if len(bad):
            t, d = bad[0]
            raise ValueError(f"sequence {i} contains NaN or infinity at step {t}, feature {d}")
        out.append(s)
    if not out:
        raise ValueError("no sequences given")
    return out


class GaussianHMM:
    """An HMM with K hidden states and Gaussian emissions (full or diagonal covariance)."""

    def __init__(self, n_states: int, covariance: str = "full", n_iter: int = 50,
                 tol: float = 1e-4, cov_floor: float = 1e-3, standardize: bool = True,
                 seed: int = 0):
        if covariance not in ("full", "diag"):
            raise ValueError(f"covariance {covariance!r}: expected 'full' or 'diag'")
        self.n_states, self.covariance = n_states, covariance
        self.n_iter, self.tol, self.cov_floor = n_iter, tol, cov_floor
        self.standardize, self.seed = standardize, seed
        self.offset: np.ndarray | None = None  # feature scaling: z = (x - offset) / scale
        self.scale: np.ndarray | None = None
        self.startprob: np.ndarray | None = None
        self.transmat: np.ndarray | None = None
        self.means: np.ndarray | None = None
        self.covars: np.ndarray | None = None   # (K, D, D) or (K, D), standardised units
        self.history: list[float] = []          # mean log-likelihood per frame, per iteration

    # -- emissions (A.1) --------------------------------------------------------------------
    def _transform(self, x: np.ndarray) -> np.ndarray:
        return (x - self.offset) / self.scale

    def _log_jacobian(self) -> float:
        return -float(np.log(self.scale).sum())

    def log_emissions(self, z: np.ndarray) -> np.ndarray:
        """log N(z_t | mu_k, Sigma_k) for standardised frames z (..., D) -> (..., K).

        Full covariances: with Sigma_k = L_k L_k^T, the Mahalanobis term is |L_k^-1 (z - mu_k)|^2
        = |L_k^-1 z - L_k^-1 mu_k|^2, so all K states are one matrix product of the frames with
        the stacked L_k^-T (as scikit-learn's mixtures do), not K triangular solves."""
        flat = z.reshape(-1, z.shape[-1])
        n, d, k = flat.shape[0], flat.shape[1], self.n_states
        if self.covariance == "full":
            chol = np.linalg.cholesky(self.covars)                            # (K, D, D)
            eye = np.eye(d)
            prec = np.stack([solve_triangular(c, eye, lower=True, check_finite=False)
                             for c in chol])                                  # L_k^-1
            w = prec.transpose(2, 0, 1).reshape(d, k * d)                     # [L_k^-T]_k
            shift = np.einsum("kij,kj->ki", prec, self.means).reshape(k * d)
            sol = (flat @ w - shift).reshape(n, k, d)
            maha = np.einsum("nkd,nkd->nk", sol, sol)
            logdet = 2.0 * np.log(np.diagonal(chol, axis1=1, axis2=2)).sum(axis=1)
        else:
            maha = np.stack([((flat - self.means[s]) ** 2 / self.covars[s]).sum(axis=1)
                             for s in range(k)], axis=1)
            logdet = np.log(self.covars).sum(axis=1)
        out = -0.5 * (d * LOG_2PI + logdet + maha)
        return out.reshape(*z.shape[:-1], k)

    # -- forward-backward (A.5-A.9), batched over N sequences of length T --------------------
    def _forward(self, logb: np.ndarray) -> np.ndarray:
        """log alpha (N, T, K) from log emissions (N, T, K)."""
        log_a = _log(self.transmat)
        alpha = np.empty_like(logb)
        alpha[:, 0] = _log(self.startprob) + logb[:, 0]
        for t in range(1, logb.shape[1]):
            alpha[:, t] = logsumexp(alpha[:, t - 1, :, None] + log_a[None], axis=1) + logb[:, t]
        return alpha

    def _backward(self, logb: np.ndarray) -> np.ndarray:
        log_a = _log(self.transmat)
        beta = np.zeros_like(logb)
        for t in range(logb.shape[1] - 2, -1, -1):
            beta[:, t] = logsumexp(log_a[None] + (logb[:, t + 1] + beta[:, t + 1])[:, None, :],
                                   axis=2)
        return beta

    def _scaled_pass(self, logb: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The same recursions in scaled probability space (Rabiner's scaling): per frame the
        emissions are divided by their largest value and alpha by its sum c_t, so each step is
        one small matrix product instead of a log-sum-exp, and xi's sum over all frames is one
        matrix product. Returns (gamma (N, T, K), sum of xi (K, K), log-likelihood (N,)), or
        None when a c_t underflows to 0 (a frame no reachable state explains within e^-745 of
        the best one: possible only with exact zeros in pi or A), for the log-space path."""
        n, t_max, k = logb.shape
        top = logb.max(axis=2, keepdims=True)                            # (N, T, 1)
        b = np.exp(logb - top)
        a = self.transmat
        alpha = np.empty_like(b)
        c = np.empty((n, t_max, 1))
        with np.errstate(divide="ignore", invalid="ignore"):  # c_t = 0: checked below
            x = self.startprob * b[:, 0]
            c[:, 0] = x.sum(axis=1, keepdims=True)
            alpha[:, 0] = x / c[:, 0]
            for t in range(1, t_max):
                x = (alpha[:, t - 1] @ a) * b[:, t]                      # (A.6)
                c[:, t] = x.sum(axis=1, keepdims=True)
                alpha[:, t] = x / c[:, t]
        if not np.all(c > 0):
            return None
        bb = np.empty_like(b)                                            # b_t+1 beta_t+1 / c_t+1
        beta = np.ones((n, k))
        for t in range(t_max - 1, 0, -1):
            bb[:, t] = b[:, t] * beta / c[:, t]
            beta = bb[:, t] @ a.T                                        # (A.8)
        gamma = np.empty_like(b)
        gamma[:, :-1] = alpha[:, :-1] * (bb[:, 1:] @ a.T)                # (A.11)
        gamma[:, -1] = alpha[:, -1]
        xi = a * (alpha[:, :-1].reshape(-1, k).T @ bb[:, 1:].reshape(-1, k))  # (A.13)
        loglik = np.log(c[..., 0]).sum(axis=1) + top[..., 0].sum(axis=1)     # (A.7)
        return gamma, xi, loglik

    def _log_pass(self, logb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(gamma, sum of xi, log-likelihood) by the log-space recursions (exact zeros)."""
        log_a = _log(self.transmat)
        alpha, beta = self._forward(logb), self._backward(logb)
        loglik = logsumexp(alpha[:, -1], axis=1)                         # (A.7)
        gamma = np.exp(alpha + beta - loglik[:, None, None])            # (A.11)
        xi = np.zeros_like(log_a)
        if logb.shape[1] > 1:
            xi = np.exp(alpha[:, :-1, :, None] + log_a[None, None]        # (A.13)
                        + (logb[:, 1:] + beta[:, 1:])[:, :, None, :]
                        - loglik[:, None, None, None]).sum(axis=(0, 1))
        return gamma, xi, loglik

    # -- the EM step (A.10-A.17) --------------------------------------------------------------
    def _estep(self, batches: list[np.ndarray]) -> tuple[dict, float]:
        """Sufficient statistics over all sequences, and the total log-likelihood."""
        k, d = self.n_states, batches[0].shape[-1]
        st = {"start": np.zeros(k), "trans": np.zeros((k, k)), "post": np.zeros(k),
              "obs": np.zeros((k, d)),
              "obs2": np.zeros((k, d, d)) if self.covariance == "full" else np.zeros((k, d))}
        total = 0.0
        for z in batches:  # (N, T, D), equal lengths
            logb = self.log_emissions(z)
            gamma, xi, loglik = self._scaled_pass(logb) or self._log_pass(logb)
            total += float(loglik.sum())
            st["trans"] += xi
            st["start"] += gamma[:, 0].sum(axis=0)
            g = gamma.reshape(-1, k)
            x = z.reshape(-1, d)
            st["post"] += g.sum(axis=0)
            st["obs"] += g.T @ x
            if self.covariance == "full":  # one BLAS product per state
                xt = np.ascontiguousarray(x.T)
                for s in range(k):
                    st["obs2"][s] += (xt * g[:, s]) @ x
            else:
                st["obs2"] += g.T @ (x * x)
        return st, total

    def _mstep(self, st: dict) -> None:
        self.startprob = st["start"] / st["start"].sum()                                # (A.14)
        trans = np.where(self.transmat == 0.0, 0.0, st["trans"])                         # (A.15)
        rows = trans.sum(axis=1, keepdims=True)
        self.transmat = np.where(rows > 0, trans / np.where(rows > 0, rows, 1.0), self.transmat)
        post = np.maximum(st["post"], 1e-300)[:, None]
        self.means = st["obs"] / post                                                    # (A.16)
        d = self.means.shape[1]
        if self.covariance == "full":                                                    # (A.17)
            cov = st["obs2"] / post[:, :, None] - np.einsum("ki,kj->kij", self.means, self.means)
            cov = 0.5 * (cov + cov.transpose(0, 2, 1)) + self.cov_floor * np.eye(d)[None]
        else:
            cov = st["obs2"] / post - self.means**2 + self.cov_floor
        self.covars = cov

    # -- initialisation (Appendix A) and the EM loop --------------------------------------------
    def _initialise(self, frames: np.ndarray, rng: np.random.Generator) -> None:
        """Random pi and A; emissions from a random assignment of the training frames to
        states (each state's mean and covariance of its random share)."""
        k, d = self.n_states, frames.shape[1]
        self.startprob = rng.dirichlet(np.ones(k))
        self.transmat = rng.dirichlet(np.ones(k), size=k)
        assign = rng.integers(0, k, len(frames))
        self.means = np.zeros((k, d))
        full = self.covariance == "full"
        self.covars = np.zeros((k, d, d)) if full else np.zeros((k, d))
        for s in range(k):
            part = frames[assign == s]
            if len(part) < 2:
                part = frames
            self.means[s] = part.mean(axis=0)
            c = np.cov(part, rowvar=False, bias=True).reshape(d, d)
            self.covars[s] = c + self.cov_floor * np.eye(d) if full else (
                np.diag(c) + self.cov_floor)

    def fit(self, sequences: np.ndarray | Sequence[np.ndarray], initialise: bool = True
            ) -> GaussianHMM:
        """Baum-Welch on the sequences until the mean log-likelihood per frame improves by less
        than ``tol`` or ``n_iter`` iterations. ``initialise=False`` keeps the current
        parameters (and scaling) as the starting point."""
        seqs = _as_batch(sequences, None if self.means is None else self.means.shape[1])
        frames = np.concatenate(seqs)
        if initialise or self.offset is None:
            if self.standardize:
                self.offset = frames.mean(axis=0)
                std = frames.std(axis=0)
                self.scale = np.where(std > 1e-12 * max(1.0, float(np.abs(frames).max())),
                                      std, 1.0)  # a constant feature keeps its units
            else:
                self.offset = np.zeros(frames.shape[1])
                self.scale = np.ones(frames.shape[1])
        batches = _group(seqs, self._transform)
        if initialise:
            self._initialise(self._transform(frames), np.random.default_rng(self.seed))
        self.history = []
        n = len(frames)
        for _ in range(self.n_iter):
            st, total = self._estep(batches)
            self.history.append(total / n + self._log_jacobian())
            self._mstep(st)
            if len(self.history) > 1 and abs(self.history[-1] - self.history[-2]) < self.tol:
                break
        return self

    # -- scoring ------------------------------------------------------------------------------
    def score(self, sequences: np.ndarray | Sequence[np.ndarray]) -> float:
        """Total log-likelihood log p(x_1:T) of the sequence(s), in the data's units (A.4)."""
        return float(self.score_each(sequences).sum())

    def score_each(self, sequences: np.ndarray | Sequence[np.ndarray]) -> np.ndarray:
        """Log-likelihood of each sequence."""
        seqs = _as_batch(sequences, self.means.shape[1])
        out = np.empty(len(seqs))
        for idx, z in _group_indexed(seqs, self._transform):
            alpha = self._forward(self.log_emissions(z))
            out[idx] = logsumexp(alpha[:, -1], axis=1) + z.shape[1] * self._log_jacobian()
        return out

    def score_samples(self, sequence: np.ndarray) -> tuple[float, np.ndarray]:
        """(log-likelihood, posteriors gamma (T, K)) of one sequence, as hmmlearn returns."""
        z = self._transform(_as_batch(sequence, self.means.shape[1])[0])[None]
        logb = self.log_emissions(z)
        alpha, beta = self._forward(logb), self._backward(logb)
        ll = logsumexp(alpha[:, -1], axis=1)
        post = np.exp(alpha + beta - ll[:, None, None])[0]
        return float(ll[0] + z.shape[1] * self._log_jacobian()), post

    def state_priors(self, steps: int) -> np.ndarray:
        """(steps, K): the state distribution at each step before any frame is seen, pi A^s:
        where a sequence that starts with the model's start distribution is at step s."""
        out = np.empty((steps, self.n_states))
        p = np.asarray(self.startprob, dtype=np.float64)
        for s in range(steps):
            out[s] = p
            p = p @ self.transmat
        return out

    def window_scores(self, sequences: np.ndarray, window: int, start: str = "prior"
                      ) -> np.ndarray:
        """For (N, T, D) sequences: the log-likelihood at every step t of the preceding
        ``window`` frames (fewer at the start), (N, T); what a real-time classifier sees.

        ``start`` is where a window that begins at step s starts in the model: "prior", the
        state distribution the model has reached by then (pi A^s, :meth:`state_priors`), so the
        score is the marginal likelihood of those frames as a part of a sequence that began at
        step 0; "onset", the start distribution pi, as if the sequence began with the window.

        Every window still open advances together, one batched recursion step per frame (as
        StreamingScorer does), in max-shifted probability space: log(exp(alpha - m) A) + m."""
        x = np.asarray(sequences, dtype=np.float64)
        logb = self.log_emissions(self._transform(x))
        n, t_max, k = logb.shape
        a, log_start = self.transmat, _window_starts(self, start, t_max)
        alpha = np.empty((n, t_max, k))  # alpha[:, s]: the forward variable of the window from s
        out = np.empty((n, t_max))
        jac = self._log_jacobian()
        for t in range(t_max):
            s = max(0, t + 1 - window)
            if t > s:
                live = alpha[:, s:t]
                top = live.max(axis=2, keepdims=True)
                top = np.where(np.isfinite(top), top, 0.0)
                with np.errstate(divide="ignore"):
                    alpha[:, s:t] = np.log(np.exp(live - top) @ a) + top + logb[:, t, None]
            alpha[:, t] = log_start[t] + logb[:, t]
            out[:, t] = logsumexp(alpha[:, s], axis=1) + (t + 1 - s) * jac
        return out

    # -- parameters as plain arrays (for safetensors) ---------------------------------------------
    def state_dict(self) -> dict[str, np.ndarray]:
        return {"offset": self.offset, "scale": self.scale, "startprob": self.startprob,
                "transmat": self.transmat, "means": self.means, "covars": self.covars}

    def load_state_dict(self, d: dict[str, np.ndarray]) -> GaussianHMM:
        for k, v in d.items():
            setattr(self, k, np.asarray(v, dtype=np.float64))
        return self


WINDOW_STARTS = ("prior", "onset")


def _check_window_start(start: str) -> None:
    if start not in WINDOW_STARTS:
        raise ValueError(f"window start {start!r}: expected one of {', '.join(WINDOW_STARTS)}")


def _window_starts(h: GaussianHMM, start: str, steps: int) -> np.ndarray:
    """(steps, K) log start distribution of a window beginning at each step."""
    _check_window_start(start)
    if start == "prior":
        return _log(h.state_priors(steps))
    return np.broadcast_to(_log(h.startprob), (steps, h.n_states))


def _group(seqs: list[np.ndarray], transform) -> list[np.ndarray]:
    return [z for _, z in _group_indexed(seqs, transform)]


def _group_indexed(seqs: list[np.ndarray], transform):
    """Sequences of equal length stacked into (N, T, D) batches, with their indices."""
    by_len: dict[int, list[int]] = {}
    for i, s in enumerate(seqs):
        by_len.setdefault(len(s), []).append(i)
    for _length, idx in sorted(by_len.items()):
        yield np.array(idx), transform(np.stack([seqs[i] for i in idx]))


class StreamingScorer:
    """Window log-likelihoods of several HMMs, updated one sample at a time.

    Keeps ``window`` forward recursions in flight (one per possible window start) for all
    models at once, in a ring of slots, so a new sample costs one batched recursion step however
    long the window: the oldest recursion is the window of the last ``window`` samples (fewer at
    the start). The recursion runs in scaled probability space (a matrix product) rather than
    as a log-sum-exp, which is exact and four times faster at this size. ``start`` as in
    :meth:`GaussianHMM.window_scores`: "prior" counts the samples since :meth:`reset` (the
    sequence's step 0, e.g. the perturbation's onset) and starts each window at pi A^s.
    """

    def __init__(self, models: Sequence[GaussianHMM], window: int, start: str = "prior"):
        _check_window_start(start)
        self.window, self.start = window, start
        self.m = len(models)
        self.k = models[0].n_states
        d = models[0].means.shape[1]
        full = models[0].covariance == "full"
        self.offset = np.stack([h.offset for h in models])              # (M, D)
        self.scale = np.stack([h.scale for h in models])
        self.means = np.stack([h.means for h in models])                # (M, K, D)
        if full:
            chol = np.linalg.cholesky(np.stack([h.covars for h in models]))
            self.prec_chol = np.linalg.inv(chol)                        # (M, K, D, D)
            logdet = 2.0 * np.log(np.diagonal(chol, axis1=2, axis2=3)).sum(axis=2)
        else:
            cov = np.stack([h.covars for h in models])
            self.prec_chol = None
            self.inv_var = 1.0 / cov
            logdet = np.log(cov).sum(axis=2)
        self.const = (-0.5 * (d * LOG_2PI + logdet)
                      - np.log(self.scale).sum(axis=1)[:, None])         # (M, K), Jacobian in
        self.pi = np.stack([h.startprob for h in models])                # (M, K)
        self.log_pi = _log(self.pi)
        self.trans = np.stack([h.transmat for h in models])              # (M, K, K)
        self.reset()

    def reset(self) -> None:
        self.alpha = np.full((self.m, self.window, self.k), -np.inf)  # (M, slots, K)
        self.n = 0      # windows in flight
        self.pos = 0    # the slot the next window starts in
        self.prior = self.pi.copy()   # pi A^s, s = samples since the reset

    def update(self, x: np.ndarray) -> np.ndarray:
        """Add one sample (D,); return each model's log-likelihood of the current window."""
        z = (np.asarray(x, dtype=np.float64) - self.offset) / self.scale    # (M, D)
        diff = z[:, None, :] - self.means                                   # (M, K, D)
        if self.prec_chol is not None:
            sol = np.matmul(self.prec_chol, diff[..., None])[..., 0]
            maha = (sol * sol).sum(axis=2)
        else:
            maha = (diff * diff * self.inv_var).sum(axis=2)
        logb = self.const - 0.5 * maha                                      # (M, K)
        if self.n == self.window:
            self.n -= 1  # the oldest window is complete: its slot starts the new one
        if self.n:
            a = self.alpha
            mx = a.max(axis=2, keepdims=True)
            mx = np.where(np.isfinite(mx), mx, 0.0)
            with np.errstate(divide="ignore"):
                self.alpha = np.log(np.matmul(np.exp(a - mx), self.trans)) + mx + logb[:, None]
        if self.start == "prior":
            self.alpha[:, self.pos] = _log(self.prior) + logb
            self.prior = np.matmul(self.prior[:, None, :], self.trans)[:, 0]
        else:
            self.alpha[:, self.pos] = self.log_pi + logb
        self.pos = (self.pos + 1) % self.window
        self.n += 1
        oldest = (self.pos - self.n) % self.window
        return logsumexp(self.alpha[:, oldest], axis=1)
