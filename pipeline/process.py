"""Process hygiene shared by a stage's process (child.py) and its ``ctx.map`` workers
(context.py): die with the parent, run the params' thread count in every numeric library, and
pin the instruction sets the numeric libraries dispatch to (``isa``).

Both shape outputs, so this file is part of every stage's key, like child.py and context.py
(hashing.ENGINE_OUTPUT_FILES).

``isa = "portable"`` (the default) pins, before any of them is loaded, torch's ATen kernels to
AVX2 (``ATEN_CPU_CAPABILITY``), oneDNN's JIT kernels to AVX2 (``ONEDNN_MAX_CPU_ISA``, and its
older name) and MKL to its reproducible branch for Intel and compatible CPUs (``MKL_CBWR =
COMPATIBLE``; ``AVX2`` would fall back to the automatic branch on an AMD CPU), so that a lock
made on one CPU kind can verify on another where those libraries compute. ``"native"`` leaves
the environment as it is (each library's fastest path on this CPU). Never touched: OpenBLAS's
own variables (numpy's BLAS), which the machines set on some CPUs.
"""

from __future__ import annotations

import os
import signal
import sys
from typing import Any

THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
ISA_LEVELS: dict[str, dict[str, str]] = {
    "portable": {"ATEN_CPU_CAPABILITY": "avx2", "ONEDNN_MAX_CPU_ISA": "AVX2",
                 "DNNL_MAX_CPU_ISA": "AVX2", "MKL_CBWR": "COMPATIBLE"},
    "native": {},
}
#: what torch reports (torch.backends.cpu.get_cpu_capability) under each level
TORCH_CAPABILITIES = {"portable": ("AVX2", "DEFAULT", "NO AVX")}


def pin_isa(level: str) -> None:
    """Set the environment of ``level`` (ISA_LEVELS) for the libraries this process (and the
    processes it starts) loads from now on; ``MFM_ISA`` says which level is in force."""
    if level not in ISA_LEVELS:
        raise ValueError(f"isa = {level!r}: expected one of {', '.join(ISA_LEVELS)}")
    os.environ.update(ISA_LEVELS[level])
    os.environ["MFM_ISA"] = level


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
