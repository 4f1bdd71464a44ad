"""Why tactile.hmm@ch2 once took 23 minutes: BLAS threads oversubscribed in the fold workers.

Before issue 16 the engine did not enforce ``threads = 1`` in its workers, so each of the two
fold workers ran OpenBLAS with two threads on a 2-core machine. This runs the 12 sector fits of
one paper-shape fold (benchmarks/bench_hmm.py's data) in two processes at once, first with two
BLAS threads each (what the old engine did), then with one (what it does now), and reports the
ratio. Measured on 2026-12-17 with the paper profile's own folds and the code before issue 17
(Intel Xeon, model 85): 304-312 s per fold with 2 threads against 67-70 s with 1 (4.5x).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

from common import REPO, write_result

sys.path.insert(0, str(REPO))


def one_fold(threads: int) -> None:
    """Child: fit the 12 models of one fold with ``threads`` BLAS threads; print the time."""
    import warnings

    import numpy as np
    from bench_hmm import ITERS, K, data
    from threadpoolctl import threadpool_limits

    from stages.tactile.hmm import GaussianHMM

    sets = data(np.random.default_rng(0))
    with threadpool_limits(threads), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t = time.perf_counter()
        for i, x in enumerate(sets):
            GaussianHMM(K, "full", n_iter=ITERS, tol=-np.inf, cov_floor=1e-2, seed=i).fit(x)
    print(json.dumps({"threads": threads, "fit_s": time.perf_counter() - t}))


def pair(threads: int) -> list[float]:
    """Two folds at once, as the stage's two workers run them."""
    procs = [subprocess.Popen([sys.executable, __file__, "--child", str(threads)],
                              stdout=subprocess.PIPE, text=True, cwd=os.path.dirname(__file__))
             for _ in range(2)]
    return [json.loads(p.communicate()[0])["fit_s"] for p in procs]


def main() -> None:
    two, one = pair(2), pair(1)
    write_result("bench_hmm_threads", {
        "benchmark": "hmm_threads", "cpus": os.cpu_count(), "workers": 2,
        "fit_s_two_blas_threads_each": [round(t, 1) for t in two],
        "fit_s_one_blas_thread_each": [round(t, 1) for t in one],
        "oversubscription_slowdown": round(sum(two) / sum(one), 2),
    })


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[1] == "--child":
        one_fold(int(sys.argv[2]))
    else:
        main()
