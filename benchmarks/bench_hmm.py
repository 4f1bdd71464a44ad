"""HMM speed: fitting the 12 paper-profile sector models, and streaming window scores.

Targets: fitting 12 full-covariance models at least 5x faster than hmmlearn on the same data
and settings, in the same run (issue 17; hmmlearn's default log-space implementation, and its
"scaling" one beside it); updating all 12 window log-likelihoods for one new
10 ms sample in under 0.2 ms median, against hmmlearn scoring the 25-step window under 12
models. Data: the paper profile's shape (144 training sequences per sector model, 50 steps,
40 features), drawn from random correlated 5-state HMMs. Both run on one BLAS thread.
"""

from __future__ import annotations

import os
import sys
import time
import warnings

import numpy as np
from common import REPO, write_result

sys.path.insert(0, str(REPO))

N_MODELS, N_SEQ, T, D, K, ITERS = 12, 144, 50, 40, 5, 20


def data(rng: np.random.Generator) -> list[np.ndarray]:
    from hmmlearn.hmm import GaussianHMM as Ref

    out = []
    for _ in range(N_MODELS):
        g = Ref(K, covariance_type="full", init_params="", params="")
        g.startprob_ = rng.dirichlet(np.ones(K))
        g.transmat_ = rng.dirichlet(np.ones(K) * 3, K)
        g.means_ = rng.normal(0, 50, (K, D))
        a = rng.normal(size=(K, D, D))
        g.covars_ = a @ a.transpose(0, 2, 1) * 20 + np.eye(D)
        seqs = [g.sample(T, random_state=int(rng.integers(2**31)))[0] for _ in range(N_SEQ)]
        out.append(np.stack(seqs))
    return out


def main() -> None:
    from hmmlearn.hmm import GaussianHMM as Ref
    from threadpoolctl import threadpool_limits

    from stages.tactile.hmm import GaussianHMM, StreamingScorer

    rng = np.random.default_rng(0)
    sets = data(rng)
    with threadpool_limits(1), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t = time.perf_counter()
        ours = [GaussianHMM(K, "full", n_iter=ITERS, tol=-np.inf, cov_floor=1e-2, seed=i)
                .fit(x) for i, x in enumerate(sets)]
        t_ours = time.perf_counter() - t
        t = time.perf_counter()
        refs = []
        for i, x in enumerate(sets):
            r = Ref(K, covariance_type="full", n_iter=ITERS, tol=-np.inf, random_state=i,
                    implementation="log")
            refs.append(r.fit(x.reshape(-1, D), [T] * N_SEQ))
        t_ref = time.perf_counter() - t
        t = time.perf_counter()
        for i, x in enumerate(sets):
            Ref(K, covariance_type="full", n_iter=ITERS, tol=-np.inf, random_state=i,
                implementation="scaling").fit(x.reshape(-1, D), [T] * N_SEQ)
        t_scaling = time.perf_counter() - t
        # streaming: one new sample -> all 12 window log-likelihoods
        scorer = StreamingScorer(ours, 25)
        stream = sets[0][0]
        for v in stream[:30]:
            scorer.update(v)
        lat = []
        for i in range(3000):
            v = stream[i % T]
            t = time.perf_counter()
            scorer.update(v)
            lat.append(time.perf_counter() - t)
        window = stream[:25]
        ref_lat = []
        for _ in range(200):
            t = time.perf_counter()
            for r in refs:
                r.score(window)
            ref_lat.append(time.perf_counter() - t)
    ms = np.array(lat) * 1e3
    rms = np.array(ref_lat) * 1e3
    write_result("bench_hmm", {
        "benchmark": "hmm", "cpus": os.cpu_count(),
        "fit": {"models": N_MODELS, "sequences_per_model": N_SEQ, "steps": T, "features": D,
                "states": K, "iterations": ITERS, "ours_s": round(t_ours, 2),
                "hmmlearn_s": round(t_ref, 2), "speedup": round(t_ref / t_ours, 2),
                "at_least_5x": t_ref / t_ours >= 5,
                "hmmlearn_scaling_s": round(t_scaling, 2),
                "speedup_vs_scaling": round(t_scaling / t_ours, 2)},
        "streaming": {"ours_update_ms_median": round(float(np.median(ms)), 4),
                      "ours_update_ms_p99": round(float(np.percentile(ms, 99)), 4),
                      "hmmlearn_window_12_models_ms_median": round(float(np.median(rms)), 3),
                      "hmmlearn_window_12_models_ms_p99": round(float(np.percentile(rms, 99)), 3),
                      "under_0.2ms": float(np.median(ms)) < 0.2},
    })


if __name__ == "__main__":
    main()
