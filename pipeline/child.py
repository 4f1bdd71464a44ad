"""The process a stage runs in: forked by the engine, one per stage run.

What happens here shapes a stage's outputs (the thread count every numeric library runs with,
the metrics file it writes), so this file is part of every stage's key, like context.py.

The child
- dies with the engine: ``PR_SET_PDEATHSIG`` sends it SIGKILL when the engine process ends,
  however it ends (the pool workers of ``ctx.map`` get the same from the child), and it drops
  its inherited copy of the workspace's run lock, so a killed engine never leaves the workspace
  locked by an orphan;
- enforces the thread count of the params (``threads``) in every thread pool already loaded in
  the process (OpenBLAS, OpenMP, MKL through threadpoolctl; torch's intra-op pool) and, through
  the environment, in every one loaded later;
- runs the stage function with its log tee'd to artifacts/logs/<stage>.log and sends the result
  (ok, metrics or the error, peak memory) back over a pipe. An MFMError, or any exception whose
  class sets ``named_error = True`` (a raw-log error of the science code, which must not import
  the engine), is a bad input that its message names: its traceback goes to the log file only.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import MFMError
from .jobserver import Tokens
from .process import die_with_parent, limit_threads, pin_isa
from .registry import Stage

METRICS_FILE = "metrics.json"


@dataclass(frozen=True, slots=True)
class Job:
    """Everything a stage's process is handed (the scheduler builds it, ``child_main`` runs
    it): what to run, in which workspace, with which params, inputs and deps, where to write
    and log, and how ``ctx.map`` fans out."""

    stage: Stage
    root: Path
    out: Path                               # a fresh folder under artifacts/tmp
    params: dict[str, Any]                  # the declared params' values (and seed, threads)
    inputs: dict[str, Path]                 # upstream stage -> the folder of its outputs
    upstream: dict[str, dict[str, Any] | None]  # upstream stage -> its lock record
    deps: dict[str, Path]
    profile: str
    log: Path
    key: str
    executor: str | None
    workers: int
    engine_pid: int
    tokens: Tokens | None = None            # the run's core budget (pipeline/jobserver.py)


class _Tee:
    def __init__(self, *streams: Any):
        self.streams = streams

    def write(self, s: str) -> int:
        for st in self.streams:
            st.write(s)
        return len(s)

    def flush(self) -> None:
        for st in self.streams:
            st.flush()

    def isatty(self) -> bool:
        return bool(getattr(self.streams[0], "isatty", lambda: False)())


def preload() -> None:
    """Modules every child needs, imported once in the engine instead of in every fork."""
    import logging  # noqa: F401
    import resource  # noqa: F401
    import traceback  # noqa: F401

    import threadpoolctl  # noqa: F401

    from . import context  # noqa: F401


def disk_full(e: BaseException, job: Job) -> str | None:
    """The message for a write the disk had no room for (errno ENOSPC, or numpy's short-write
    ``52473 requested and 16368 written``, which carries neither errno nor path), else None."""
    import errno
    import re

    if not isinstance(e, OSError):
        return None
    short = e.errno is None and re.fullmatch(r"\d+ requested and \d+ written", str(e))
    if e.errno != errno.ENOSPC and not short:
        return None
    where = e.filename or f"its outputs in {job.out}"
    return (f"no space left on device: the stage could not write {where} "
            f"({e.strerror or e}); free space on that disk and rerun (nothing of this run "
            f"was kept)")


def _stage_log(name: str, logf: Any):
    """The stage's logger: everything to its log file, warnings also to the terminal (a
    record marked ``file_only`` - a named error's traceback - to the file alone)."""
    import logging

    log = logging.getLogger(f"mfm.{name}")
    log.handlers.clear()
    log.propagate = False
    log.setLevel(logging.INFO)
    fh = logging.StreamHandler(logf)
    fh.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
    log.addHandler(fh)
    sh = logging.StreamHandler(sys.__stderr__)
    sh.setFormatter(logging.Formatter(f"  [{name}] %(message)s"))
    sh.setLevel(logging.WARNING)
    sh.addFilter(lambda record: not getattr(record, "file_only", False))
    log.addHandler(sh)
    return log


def child_main(conn: Any, job: Job) -> None:
    """Run one stage in this (forked) process and send the result back over ``conn``."""
    import resource
    import traceback

    from .context import Context
    from .workspace import drop_inherited_locks

    die_with_parent(job.engine_pid)
    drop_inherited_locks()
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):  # the engine's handlers are
        if signal.getsignal(sig) is not signal.SIG_IGN:         # its own; nohup's stays
            signal.signal(sig, signal.SIG_DFL)
    st = job.stage
    pin_isa(str(job.params.get("isa", "portable")))  # before anything loads torch or MKL
    threads = int(job.params.get("threads", 1))
    _limiter = limit_threads(threads)  # noqa: F841 - kept alive for the stage's run
    os.chdir(job.root)
    logf = open(job.log, "w", buffering=1)
    sys.stdout = _Tee(sys.__stdout__, logf)  # type: ignore[assignment]
    sys.stderr = _Tee(sys.__stderr__, logf)  # type: ignore[assignment]
    log = _stage_log(st.name, logf)
    log.info("stage %s key %s profile %s", st.name, job.key, job.profile)
    ctx = Context(
        name=st.name,
        item=st.item,
        root=job.root,
        out=job.out,
        params=job.params,
        inputs=job.inputs,
        upstream=job.upstream,
        deps=job.deps,
        profile=job.profile,
        log=log,
        executor_url=job.executor,
        workers=job.workers,
        tokens=job.tokens,
    )
    result: dict[str, Any]
    t_start = time.perf_counter()
    try:
        st.func(ctx)
        ctx.close()
        metrics = ctx._metrics
        if metrics:
            with open(job.out / METRICS_FILE, "w") as f:
                json.dump(metrics, f, sort_keys=True, indent=1, default=float)
                f.write("\n")
        result = {"ok": True, "metrics": json.loads(json.dumps(metrics, default=float))}
    except BaseException as e:  # noqa: BLE001 - everything is reported to the parent
        # a bad input named by its message: the terminal gets the message (the parent prints
        # it), the log file the traceback too
        named = isinstance(e, MFMError) or getattr(e, "named_error", False)
        log.error("stage %s failed:\n%s", st.name, traceback.format_exc(),
                  extra={"file_only": named})
        result = {"ok": False, "error": disk_full(e, job) or f"{type(e).__name__}: {e}"}
    finally:
        try:
            ctx.close()
        except Exception:  # noqa: BLE001 - the stage's own error is the one to report
            log.exception("closing the executor failed")
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    result["peak_mb"] = round(max(own, kids) / 1024, 1)
    # the work it did (its time outside its maps plus its map items' seconds) and how many
    # items its largest map had: what `mfm dag --critical-path` plans the next run with
    body = time.perf_counter() - t_start
    result["work_s"] = round(body - ctx.map_wall_s + ctx.item_s, 2)
    result["map_items"] = ctx.map_items
    log.info("finished: %s, peak memory %.1f MB", "ok" if result["ok"] else "failed",
             result["peak_mb"])
    sys.stdout.flush()
    sys.stderr.flush()
    conn.send(result)
    conn.close()
    logf.close()
    if not result["ok"]:
        os._exit(1)
