"""Process hygiene shared by a stage's process (child.py) and its ``ctx.map`` workers
(context.py): die with the parent, and run the params' thread count in every numeric library.

The thread count shapes outputs, so this file is part of every stage's key, like child.py and
context.py (hashing.ENGINE_OUTPUT_FILES).
"""

from __future__ import annotations

import os
import signal
import sys
from typing import Any

THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def die_with_parent(parent_pid: int | None = None) -> None:
    """Have the kernel SIGKILL this process when its parent ends (Linux); elsewhere a no-op.

    If the parent already died before the call (the race PR_SET_PDEATHSIG cannot see), exit now.
    """
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_PDEATHSIG = 1
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):
        return
    if parent_pid is not None and os.getppid() != parent_pid:
        os._exit(1)


def limit_threads(threads: int) -> Any:
    """Enforce ``threads`` in this process: the environment for libraries loaded later, and the
    pools of the libraries already loaded (threadpoolctl; torch if imported). Returns the
    threadpoolctl limiter, which must stay referenced."""
    for var in THREAD_VARS:
        os.environ[var] = str(threads)
    limiter = None
    try:
        from threadpoolctl import threadpool_limits

        limiter = threadpool_limits(limits=threads)
    except ImportError:  # pragma: no cover - a declared dependency
        pass
    if "torch" in sys.modules:
        torch = sys.modules["torch"]
        torch.set_num_threads(threads)
    return limiter
