"""The scheduler: which stage starts next, the stage processes, and what became of each.

A stage starts once every input it needs from this run is finished and a core token of the
run's budget is free (``jobs`` tokens, shared with the stages' ``ctx.map`` calls:
pipeline/jobserver.py); each runs in a forked process (pipeline/child.py) writing into
artifacts/tmp/. Restores and
up-to-date stages are decided on the spot. A failure stops new starts (unless ``keep_going``)
and skips what depends on it. Ctrl-C, SIGTERM or SIGHUP kill the running stages and remove
their partial outputs.

What a run decides and stores is the engine's (runner.py: ``decide``, ``record``, ``restore``,
``finish``, ``record_frozen``) and the run-cache's (runcache.py); this module only orders and
supervises, through those public methods. A dry run takes each decision as the run would:
a restore's outputs hash comes from the run-cache entry's manifest, so its dependents are
planned exactly as the real run will find them.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .child import Job, child_main, preload
from .errors import MFMError
from .jobserver import Jobserver, Tokens
from .plan import priorities
from .states import Decision, Outcome, Result, RunReport, State
from .workspace import make_writable_and_remove

if TYPE_CHECKING:  # the engine is above this module: typed against, never imported
    from .registry import Stage
    from .runner import Engine


class Running:
    """A stage process and what the engine needs when it ends."""

    __slots__ = ("name", "proc", "tmp", "decision", "started", "conn", "slot")

    def __init__(self, name: str, proc: Any, tmp: Path, decision: Decision, conn: Any,
                 slot: int):
        self.name, self.proc, self.tmp, self.decision, self.conn = name, proc, tmp, decision, conn
        self.slot = slot
        self.started = time.perf_counter()


def spawn(engine: Engine, st: Stage, d: Decision, tokens: Tokens) -> Running:
    """Start ``st`` in a forked child process writing into a fresh folder under artifacts/tmp,
    holding the core token of ``tokens``' slot."""
    import multiprocessing

    assert d.key is not None
    tmp = engine.layout.tmp / f"{st.name}-{d.key}-{os.getpid()}"
    if tmp.exists():
        make_writable_and_remove(tmp)
    tmp.mkdir(parents=True)
    engine.layout.logs.mkdir(parents=True, exist_ok=True)
    job = Job(stage=st, root=engine.layout.root, out=tmp, params=d.parts["params"],
              inputs={u: engine.input_dirs[u] for u in st.upstream},
              upstream={u: engine.upstream_record(u) for u in st.upstream},
              deps=engine.dep_paths(st), profile=engine.params.profile,
              log=engine.layout.log(st.name), key=d.key, executor=engine.executor,
              workers=engine.workers, engine_pid=os.getpid(), tokens=tokens)
    ctx = multiprocessing.get_context("fork")
    parent_conn, child_conn = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=child_main, args=(child_conn, job), name=f"mfm:{st.name}")
    proc.start()
    child_conn.close()
    return Running(st.name, proc, tmp, d, parent_conn, tokens.slot)


class Scheduler:
    """One run over ``names`` (in topological order)."""

    def __init__(self, engine: Engine, names: list[str], forced: set[str], jobs: int,
                 keep_going: bool, dry_run: bool):
        self.eng, self.names, self.forced = engine, names, forced
        self.jobs, self.keep_going, self.dry_run = jobs, keep_going, dry_run
        # ready stages start longest recorded path first (pipeline/plan.py), then in
        # topological order: the chain that bounds the run never waits behind short work
        level = priorities(engine.graph.stages, names, {n: engine.cost(n) for n in names})
        rank = {n: i for i, n in enumerate(names)}
        self.pending = sorted(names, key=lambda n: (-level[n], rank[n]))
        self.running: dict[Any, Running] = {}
        self.outcomes: dict[str, Outcome] = {}
        self.failed: list[str] = []
        self.stop = False
        self.counter = 0
        self.tokens = Jobserver(jobs)
        self.free_slots = list(range(jobs))

    def run(self, t0: float) -> RunReport:
        preload()  # once here, not in every forked stage process
        try:
            self._loop()
        except KeyboardInterrupt:  # Ctrl-C, or SIGTERM/SIGHUP turned into Interrupted
            for r in self.running.values():
                r.proc.kill()
                r.proc.join()
                if r.tmp.exists():
                    make_writable_and_remove(r.tmp)
                self.eng.echo(f"interrupted: stopped {r.name}; nothing of it was kept")
            self.eng.cache.save()
            raise
        self.eng.cache.save()
        order = [n for n in self.names if n in self.outcomes]
        return RunReport([self.outcomes[n] for n in order], self.failed,
                         time.perf_counter() - t0)

    def _loop(self) -> None:
        from multiprocessing.connection import wait as wait_for

        while self.pending or self.running:
            while not self.stop and self._launch_some():
                pass
            if not self.running:
                if self.stop:
                    self._skip_pending("run stopped")
                continue
            # a token a stage's map gives back wakes nothing: look again four times a second
            for sentinel in wait_for(list(self.running), timeout=0.25 if self.pending else None):
                self._reap(self.running.pop(sentinel))

    def _skip_pending(self, why: str) -> None:
        for name in self.pending:
            self.outcomes[name] = Outcome(name, Result.SKIPPED, detail=why)
        self.pending = []

    def _waits(self, st: Stage) -> bool:
        """An input of ``st`` is still to run (or running) in this run."""
        busy = self.pending + [r.name for r in self.running.values()]
        return any(u in busy for u in st.upstream if u in self.names)

    def _launch_some(self) -> bool:
        """One pass over the pending stages; True when something was decided or started."""
        stages = self.eng.graph.stages
        launched = False
        for name in list(self.pending):
            st = stages[name]
            bad = [u for u in st.upstream if u in self.failed or (
                u in self.outcomes and self.outcomes[u].result == Result.SKIPPED)]
            if bad:
                self.pending.remove(name)
                self.outcomes[name] = Outcome(name, Result.SKIPPED,
                                              detail=f"input {bad[0]} failed")
                continue
            if self._waits(st):
                continue
            if self.dry_run and any(u not in self.eng.outputs_hash for u in st.upstream):
                self.pending.remove(name)
                self.outcomes[name] = Outcome(name, Result.WOULD_RUN,
                                              detail="an input will rerun")
                self.eng.echo(f"would run     {name}: an input will rerun")
                continue
            slot = self.free_slots[0] if self.free_slots else None
            if slot is None or not (self.dry_run or self.tokens.take(slot)):
                break
            self.pending.remove(name)
            self.counter += 1
            if self._take(st, slot):
                self.free_slots.pop(0)
            elif not self.dry_run:
                self.tokens.give(slot)
            launched = True
        return launched

    def _take(self, st: Stage, slot: int) -> bool:
        """Decide ``st`` and act on it: nothing, a restore, a dry-run line, or a process on
        ``slot``'s token (True: the process holds it now)."""
        eng, name = self.eng, st.name
        d = eng.decide(st, force=name in self.forced)
        eng.record(d)
        why = "; ".join(d.reasons)
        if d.state in (State.UP_TO_DATE, State.FROZEN):
            self.outcomes[name] = Outcome(name, Result(d.state), detail=why)
            if st.recording and not self.dry_run:
                eng.record_frozen(st, d)
            return False
        if self.dry_run:
            verb = Result.WOULD_RESTORE if d.state == State.RESTORE else Result.WOULD_RUN
            self.outcomes[name] = Outcome(name, verb, detail=why)
            eng.echo(f"{verb:13} {name}: {why}")
            return False
        total = len(self.names)
        if d.state == State.RESTORE:
            try:
                self.outcomes[name] = eng.restore(st, d)
            except (MFMError, OSError) as e:
                self._fail(name, 0.0, f"could not restore it: {_what(e)}")
                return False
            eng.echo(f"[{self.counter}/{total}] restored {name} from the run-cache")
            return False
        now = time.perf_counter()
        elapsed = {r.name: now - r.started for r in self.running.values()}
        left = set(self.pending) | set(elapsed) | {name}
        eng.echo(f"[{self.counter}/{total}] running {name}: {why}"
                 f"{eng.eta([n for n in self.names if n in left], self.jobs, elapsed)}")
        r = spawn(eng, st, d, Tokens(self.tokens, slot))
        self.running[r.proc.sentinel] = r
        return True

    def _reap(self, r: Running) -> None:
        """A stage process ended: store its outputs, or record the failure."""
        eng, name = self.eng, r.name
        r.proc.join()
        wall = time.perf_counter() - r.started
        self.tokens.reclaim(r.slot)  # its own and any its map still held, however it ended
        self.free_slots = sorted([*self.free_slots, r.slot])
        result: dict[str, Any] = {}
        try:
            if r.conn.poll():
                result = r.conn.recv()
        except (EOFError, OSError):
            result = {}
        r.conn.close()
        err = None
        if r.proc.exitcode != 0 or not result.get("ok"):
            if r.proc.exitcode and r.proc.exitcode < 0:
                err = f"killed by signal {-r.proc.exitcode}"
            else:
                err = result.get("error") or f"exit code {r.proc.exitcode}"
        else:
            try:
                self.outcomes[name] = eng.finish(eng.graph.stages[name], r.decision, r.tmp,
                                                 result, wall, name in self.forced)
                eng.echo(f"  done {name} in {wall:.2f} s")
            except MFMError as e:
                err = str(e)
            except OSError as e:        # a full disk while storing: the run-cache is intact
                err = f"could not store its outputs: {_what(e)}"
        if err is not None:
            if r.tmp.exists():
                make_writable_and_remove(r.tmp)
            self._fail(name, wall, err)

    def _fail(self, name: str, wall: float, err: str) -> None:
        self.failed.append(name)
        self.outcomes[name] = Outcome(name, Result.FAILED, wall, detail=err)
        self.eng.echo(f"stage {name} failed: {err}\n  log: {self.eng.layout.log(name)}")
        if not self.keep_going:
            self.stop = True


def _what(e: BaseException) -> str:
    """An error as a user reads it: the file it concerns and what went wrong."""
    import errno

    if isinstance(e, OSError):
        hint = ("; free space on that disk and rerun (the lock and the views still agree)"
                if e.errno == errno.ENOSPC else "")
        return f"{e.filename or 'a file of the workspace'}: {e.strerror or e}{hint}"
    return str(e)
