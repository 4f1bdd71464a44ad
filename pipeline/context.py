"""What a stage function receives: its params, inputs, output folder, RNGs, map, log, metrics."""

from __future__ import annotations

import hashlib
import importlib
import logging
import os
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from concurrent.futures import Executor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import MFMError
from .jobserver import Tokens

_END = object()


class DeclaredParams(Mapping[str, Any]):
    """A read-only mapping of the params a stage declared; any other key is an error."""

    def __init__(self, stage: str, values: dict[str, Any]):
        self._stage = stage
        self._values = dict(values)

    def __getitem__(self, key: str) -> Any:
        try:
            return self._values[key]
        except KeyError:
            raise KeyError(
                f"stage {self._stage} reads params key {key!r} but did not declare it "
                f"(declared: {', '.join(sorted(self._values))})"
            ) from None

    def __iter__(self):
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def table(self, prefix: str) -> dict[str, Any]:
        """The keys below ``prefix.`` with the prefix stripped: ``table("tactile.images")``."""
        p = prefix + "."
        out = {k[len(p) :]: v for k, v in self._values.items() if k.startswith(p)}
        if not out:
            raise KeyError(f"stage {self._stage} declared no params below {prefix!r}")
        return out


def derive_seed(profile_seed: int, stage: str, name: str) -> int:
    """A 63-bit seed from (profile seed, stage name, name): stable across runs and machines."""
    h = hashlib.sha256(f"{profile_seed}\x00{stage}\x00{name}".encode()).digest()
    return int.from_bytes(h[:8], "little") >> 1


@dataclass
class SeededRng:
    """A numpy Generator and (on first use) a torch Generator from one derived seed."""

    seed: int
    numpy: Any

    @property
    def torch(self) -> Any:
        import torch

        g = torch.Generator()
        g.manual_seed(self.seed)
        return g


def configure_torch(threads: int, seed: int) -> Any:
    """torch set up for a reproducible run in this process: ``threads`` threads, deterministic
    algorithms, the global seed. ``Context.torch`` does this for the stage's process; a
    ``ctx.map`` worker that uses torch calls it itself (a worker is another process)."""
    import torch

    from .process import TORCH_CAPABILITIES

    level = os.environ.get("MFM_ISA", "native")
    got = torch.backends.cpu.get_cpu_capability()
    if got not in TORCH_CAPABILITIES.get(level, (got,)):
        raise MFMError(f"isa = {level!r}, but torch dispatches to {got}: torch was loaded "
                       f"before the stage's process pinned its kernels (process.pin_isa)")
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(True)
    # deterministic mode also fills every new tensor with NaN by default, a guard against a
    # kernel that reads memory it never wrote: a memset of every activation and gradient
    # buffer (3.6 % of the direction CNN's training step's CPU time in torch.profiler; too
    # small for benchmarks/bench_kernels.py to separate from its noise) that changes no byte
    # of ours (the smoke manifest checks every stage's outputs)
    torch.utils.deterministic.fill_uninitialized_memory = False
    torch.manual_seed(seed)
    return torch


def _call_by_name(root: str, module: str, qualname: str, item: Any) -> tuple[float, Any]:
    """Run ``module.qualname(item)`` in a worker that may not have the workspace on its path;
    (its seconds, its result)."""
    if root not in sys.path:
        sys.path.insert(0, root)
    obj: Any = importlib.import_module(module)
    for part in qualname.split("."):
        obj = getattr(obj, part)
    t0 = time.perf_counter()
    out = obj(item)
    return time.perf_counter() - t0, out


_LIMITER: list[Any] = []


def _worker_init(threads: int, parent_pid: int | None = None, isa: str = "portable") -> None:
    """A ``ctx.map`` pool worker: dies with the stage process, runs ``threads`` threads with
    the stage's instruction-set pin."""
    from .process import die_with_parent, limit_threads, pin_isa

    die_with_parent(parent_pid)
    pin_isa(isa)
    _LIMITER.append(limit_threads(threads))


class Context:
    """The run-time view of one stage (see docs/design.md, "The stage contract")."""

    def __init__(
        self,
        *,
        name: str,
        item: str | None,
        root: Path,
        out: Path,
        params: dict[str, Any],
        inputs: dict[str, Path],
        deps: dict[str, Path],
        profile: str,
        log: logging.Logger,
        executor_url: str | None = None,
        workers: int = 1,
        upstream: dict[str, dict[str, Any] | None] | None = None,
        tokens: Tokens | None = None,
    ):
        self.name = name
        self.item = item
        self.root = root
        self.out = out
        self.params = DeclaredParams(name, params)
        self.inputs = inputs
        #: per declared input: {"key", "outputs_hash", "env"} as the engine recorded it for
        #: this run (None when it has no record), for a stage that states its provenance
        self.upstream: dict[str, dict[str, Any] | None] = dict(upstream or {})
        self.deps = deps
        self.profile = profile
        self.log = log
        self.executor_url = executor_url
        self.workers = workers
        #: the run's core budget as this stage sees it (no budget: up to ``workers`` at once)
        self.tokens = tokens or Tokens(None, -1)
        #: the most items one map of this stage had (how many cores it can use at once), the
        #: seconds spent in its maps and the seconds its items took: the work it did is its
        #: own time outside the maps plus its items' (`mfm dag --critical-path` plans with it)
        self.map_items = 0
        self.map_wall_s = 0.0
        self.item_s = 0.0
        self.threads: int = int(params.get("threads", 1))
        self._metrics: dict[str, Any] = {}
        self._executor: Executor | None = None
        self._client: Any = None

    # -- inputs -----------------------------------------------------------------------------
    def input(self, stage: str, rel: str = "") -> Path:
        """The output folder of input ``stage`` (or a file in it). Inputs are read-only."""
        try:
            base = self.inputs[stage]
        except KeyError:
            raise MFMError(
                f"stage {self.name} reads input {stage!r} but did not declare it "
                f"(declared: {', '.join(sorted(self.inputs)) or 'none'})"
            ) from None
        return base / rel if rel else base

    def simulate_missing(self, source_param: str, raw: str, what: str) -> None:
        """In a recording stage, before it simulates the raw logs that ``raw`` (a data_raw/
        folder) lacks: go on when the param ``source_param`` is "sim"; when it is "files" (the
        logs must come from a robot) stop with an error that says where to put ``what``."""
        src = self.params[source_param]
        if src == "files":
            raise MFMError(f"{self.name}: {source_param} = \"files\" but {raw} holds no logs; "
                           f"put {what} there or set {source_param} = \"sim\"")
        if src != "sim":
            raise MFMError(f"{source_param} = {src!r}: expected \"sim\" or \"files\"")

    # -- randomness and torch -----------------------------------------------------------------
    def seed(self, name: str) -> int:
        return derive_seed(int(self.params["seed"]), self.name, name)

    def rng(self, name: str) -> SeededRng:
        """Generators seeded from (profile seed, stage name, ``name``): ``ctx.rng("fold-3")``."""
        import numpy as np

        s = self.seed(name)
        return SeededRng(seed=s, numpy=np.random.default_rng(s))

    @property
    def torch(self) -> Any:
        """torch, configured for reproducibility: thread count from params, deterministic
        algorithms, and the global seed derived from this stage's name."""
        return configure_torch(self.threads, self.seed("torch-global"))

    # -- metrics ------------------------------------------------------------------------------
    def metrics(self, values: dict[str, Any]) -> None:
        """Record metrics (merged; written to metrics.json in the output and to the lock)."""
        self._metrics.update(values)

    # -- fan-out ------------------------------------------------------------------------------
    def executor(self) -> Executor:
        if self._executor is None:
            if self.executor_url and self.executor_url.startswith("dask://"):
                try:
                    from distributed import Client
                except ImportError:
                    raise MFMError(
                        "--executor dask://... needs the dask extra: pip install 'mfm[dask]'"
                    ) from None
                address = "tcp://" + self.executor_url[len("dask://") :]
                self._client = Client(address, timeout="20s")
                self._executor = self._client.get_executor(pure=False)
            elif self.executor_url not in (None, "", "process", "local"):
                raise MFMError(
                    f"--executor {self.executor_url!r}: expected 'process' or dask://HOST:PORT"
                )
            else:
                import multiprocessing
                from concurrent.futures import ProcessPoolExecutor

                self._executor = ProcessPoolExecutor(
                    max_workers=self.workers,
                    mp_context=multiprocessing.get_context("spawn"),
                    initializer=_worker_init,
                    initargs=(self.threads, os.getpid(), os.environ.get("MFM_ISA", "native")),
                )
        return self._executor

    def map(
        self, fn: Callable[[Any], Any], items: Iterable[Any], desc: str | None = None
    ) -> list[Any]:
        """``[fn(x) for x in items]`` fanned out over the executor, results in input order.

        ``fn`` must be a module-level function (it is sent to workers by name). With one worker
        and the local executor the calls run in this process. A progress bar with an ETA shows
        on a terminal; the log gets a line when the map is done.
        """
        return list(self.imap(fn, items, desc=desc))

    def imap(
        self, fn: Callable[[Any], Any], items: Iterable[Any], desc: str | None = None,
        window: int | None = None,
    ) -> Iterator[Any]:
        """Like :meth:`map` but yields results in input order as they are ready, with at most
        ``window`` calls in flight (default 4 per worker), so big results can be written out as
        they come instead of held in memory all at once."""
        from tqdm import tqdm

        items = list(items)
        self.map_items = max(self.map_items, len(items))
        label = desc or f"{self.name}: {getattr(fn, '__name__', 'map')}"
        bar = tqdm(total=len(items), desc=label, unit="item", disable=not sys.stderr.isatty())
        t0 = time.perf_counter()
        next_log = 0.1
        try:
            local = self.executor_url in (None, "", "process", "local")
            if local and (self.workers <= 1 or len(items) <= 1):
                for done, x in enumerate(items, 1):
                    t1 = time.perf_counter()
                    out = fn(x)
                    self.item_s += time.perf_counter() - t1
                    yield out
                    bar.update()
                    next_log = self._progress(label, done, len(items), t0, next_log)
            else:
                module, qualname = fn.__module__, fn.__qualname__
                if "<" in qualname or module == "__main__":
                    raise MFMError(
                        f"ctx.map in stage {self.name}: {module}.{qualname} must be a "
                        f"module-level function so workers can import it"
                    )
                ex = self.executor()
                window = window or 4 * max(1, self.workers)
                for done, result in enumerate(
                        self._fan_out(ex, module, qualname, items, window), 1):
                    bar.update()
                    next_log = self._progress(label, done, len(items), t0, next_log)
                    yield result
        finally:
            bar.close()
            self.map_wall_s += time.perf_counter() - t0
        self.log.info("%s: %d items done in %.1f s", label, len(items), time.perf_counter() - t0)

    def _fan_out(self, ex: Executor, module: str, qualname: str, items: list[Any],
                 window: int) -> Iterator[Any]:
        """The calls of :meth:`imap` on the executor, results in input order.

        With the local executor the first call in flight runs on the stage's own core token
        and each further one on a token taken from the run's budget (pipeline/jobserver.py);
        a token no call of this stage runs on goes back at once. A Dask cluster brings its own
        cores: there every call up to ``window`` is in flight."""
        from concurrent.futures import FIRST_COMPLETED
        from concurrent.futures import wait as wait_futures

        tokens = self.tokens
        local = self.executor_url in (None, "", "process", "local")
        limit = min(self.workers, window) if local else window
        running: dict[Any, int] = {}
        ready: dict[int, Any] = {}
        extra = nxt = done = 0
        try:
            while done < len(items):
                while nxt < len(items) and len(running) + len(ready) < window:
                    if local and len(running) >= 1 + extra:
                        if len(running) >= limit or not tokens.take():
                            break
                        extra += 1
                    running[ex.submit(_call_by_name, str(self.root), module, qualname,
                                      items[nxt])] = nxt
                    nxt += 1
                surplus = extra - max(0, len(running) - 1)
                if surplus > 0:
                    tokens.give(surplus)
                    extra -= surplus
                if done in ready:
                    result = ready.pop(done)
                    done += 1
                    yield result
                    continue
                can_grow = (local and nxt < len(items) and len(running) < limit
                            and len(running) + len(ready) < window)
                finished, _ = wait_futures(list(running), timeout=0.2 if can_grow else None,
                                           return_when=FIRST_COMPLETED)
                for f in finished:
                    seconds, ready[running.pop(f)] = f.result()
                    self.item_s += seconds
        finally:
            tokens.give(extra)

    def _progress(self, label: str, done: int, total: int, t0: float, next_log: float) -> float:
        """A log line at every 10 %, with the ETA (the terminal has the live bar)."""
        if total and done / total >= next_log:
            el = time.perf_counter() - t0
            eta = el / done * (total - done)
            self.log.info("%s: %d/%d, %.0f s elapsed, ETA %.0f s", label, done, total, el, eta)
            return next_log + 0.1
        return next_log

    def close(self) -> None:
        if self._executor is not None:
            self._executor.shutdown(wait=True)
            self._executor = None
        if self._client is not None:
            self._client.close()
            self._client = None
