"""The engine: decide what is stale, run stages in child processes, cache and record the results.

A stage run is identified by its key = hash(stage name, code hash of its modules, declared
params values, content hashes of its inputs and deps). The key is computed BEFORE the stage
runs, from the files on disk. Outputs are written to artifacts/tmp/, checked against the
declaration, renamed into artifacts/cache/<key>/ only on success, and artifacts/<stage> is a
symlink to that cache entry. The lock file is rewritten atomically after each stage. A later run
with the same key restores the cache entry instead of recomputing.

Each stage that runs gets a forked child process (pipeline/child.py): an exception, a crash or
a SIGKILL there cannot corrupt the engine's state, and its peak memory is measured on its own.
The children die with the engine, and SIGTERM or SIGINT to the engine stops the whole tree and
keeps nothing of the stages that were running.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Any

from .child import METRICS_FILE
from .dag import Graph, build_graph
from .errors import MFMError
from .hashing import (
    CODE_VERSION,
    CodeHasher,
    StatCache,
    code_version,
    manifest,
    path_hash,
    sha256_json,
    tree_hash,
    walk_files,
)
from .lockfile import LOCK_VERSION, environment, read_lock, write_json_atomic
from .params import Params, load_params
from .registry import Stage, expand, load_declarations
from .runcache import RunCache
from .scheduler import Scheduler
from .states import Decision, Outcome, Result, RunReport, State
from .workspace import Layout, RunLock, make_writable_and_remove, stop_on_signals

UP_TO_DATE, FROZEN, RESTORE, RUN, BLOCKED = (State.UP_TO_DATE, State.FROZEN, State.RESTORE,
                                             State.RUN, State.BLOCKED)


def declared_match(rel: str, outputs: list[str]) -> bool:
    for out in outputs:
        if out.endswith("/"):
            if rel.startswith(out):
                return True
        elif rel == out:
            return True
    return False


class Engine:
    """A workspace's params, stage graph, lock and caches, and the operations on them."""

    def __init__(
        self,
        layout: Layout,
        profile: str | None = None,
        overrides: list[str] | dict[str, Any] | None = None,
        *,
        lock_defaults: bool = False,
        executor: str | None = None,
        workers: int | None = None,
        echo: Any = None,
        checksum: bool = False,
    ):
        self.layout = layout
        self.lock = read_lock(layout.lock)
        if lock_defaults and profile is None and self.lock.get("profile"):
            profile = self.lock["profile"]
            if overrides is None:
                overrides = dict(self.lock.get("overrides") or {})
        self.params: Params = load_params(layout.root / "params.toml", profile, overrides)
        registry = self.params.config.get("registry", "stages.registry")
        modules = [registry] if isinstance(registry, str) else list(registry)
        decls = load_declarations(layout.root, modules)
        self.graph: Graph = build_graph(expand(decls, self.params.values))
        self.cache = StatCache(layout.stat_cache, trust=not checksum)
        self.runcache = RunCache(layout.cache, self.cache)
        self.code = CodeHasher(layout.root, self.cache)
        self.executor = executor
        self.workers = workers or os.cpu_count() or 1
        self.echo = echo or (lambda msg: print(msg, file=sys.stderr, flush=True))
        # What is known of each stage's outputs in this run: their identity, and where a
        # downstream stage reads them. Written only by ``record`` (a decision, or a stage that
        # ran or was restored) and ``pin`` (`mfm verify`: the verified run's inputs, which
        # nothing in the run may replace).
        self.outputs_hash: dict[str, str] = {}
        self.input_dirs: dict[str, Path] = {}
        self.pinned: set[str] = set()
        # damaged run-cache entries already named in this run (said once each)
        self._named_damage: set[str] = set()
        # the lock whose records a stage is told of its inputs (upstream_record): this run's,
        # or for `mfm verify` the workspace's, so that a rerun sees what the run it checks saw
        self.pinned_lock: dict[str, Any] | None = None
        self._times: tuple[dict[str, dict[str, Any]], dict[str, Any]] | None = None

    # -- the plan's costs ---------------------------------------------------------------------
    def cost(self, name: str):
        """A stage's cost for the plan (pipeline/plan.py): the lock's record of its last run;
        for a stage the lock has not timed, the times file's (params.toml ``[mfm] times``,
        written for this profile); else unknown."""
        from .plan import cost_of

        c = cost_of(self.lock["stages"].get(name))
        return c if c.known else cost_of(self.times()[0].get(name))

    def times(self) -> tuple[dict[str, dict[str, Any]], dict[str, Any]]:
        """(stage -> cost fields, what measured them) of the ``[mfm] times`` file for this
        profile; ({}, {}) without one."""
        if self._times is None:
            from .plan import read_times

            f = self.params.config.get("times")
            if f is not None and not isinstance(f, str):
                raise MFMError(f"{self.params.source}: [mfm] times = {f!r}: expected the path "
                               f"of a stage-times file, relative to the workspace")
            self._times = (({}, {}) if not f else
                           read_times(self.layout.root / f, self.params.profile))
        return self._times

    # -- identity ---------------------------------------------------------------------------
    def dep_paths(self, st: Stage) -> dict[str, Path]:
        out: dict[str, Path] = {}
        for d in st.deps:
            if d == CODE_VERSION:
                continue
            if d.startswith("param:"):
                key = d[len("param:") :]
                if key not in self.params.values:
                    raise MFMError(f"stage {st.name}: dep {d!r} names an unknown params key")
                value = self.params.values[key]
                if not isinstance(value, str):
                    raise MFMError(f"stage {st.name}: dep {d!r}: params key {key} is no path")
                d = value
            p = Path(d)
            out[d] = p if p.is_absolute() else self.layout.root / p
        return out

    def key_parts(self, st: Stage) -> dict[str, Any]:
        """Everything the stage's identity is made of; every upstream must be decided first."""
        params = self.params.select(st.params, st.name)
        for d in st.deps:
            if d.startswith("param:"):
                k = d[len("param:") :]
                params[k] = self.params.values.get(k)
        deps = {d: path_hash(p, self.cache)["hash"] for d, p in self.dep_paths(st).items()}
        if CODE_VERSION in st.deps:
            deps[CODE_VERSION] = code_version(self.code.module_dir(st.module))
        return {
            "stage": st.name,
            "code": {**self.code.module_closure(st.module), **self.code.engine_files()},
            "params": dict(sorted(params.items())),
            "inputs": {u: self.outputs_hash[u] for u in st.upstream},
            "deps": deps,
            "outputs": list(st.outputs),
        }

    @staticmethod
    def key_of(parts: dict[str, Any]) -> str:
        return sha256_json(parts)[:32]

    # -- what is known of outputs -----------------------------------------------------------
    def record(self, d: Decision) -> None:
        """Take what a decision knows of a stage's outputs (their hash, their folder) as this
        run's, unless the stage is pinned."""
        if d.name in self.pinned:
            return
        if d.outputs_hash is not None:
            self.outputs_hash[d.name] = d.outputs_hash
        if d.input_dir is not None:
            self.input_dirs[d.name] = d.input_dir

    def pin(self, name: str, outputs_hash: str, input_dir: Path) -> None:
        """Fix a stage's outputs for this engine (verify: the inputs the lock records)."""
        self.outputs_hash[name], self.input_dirs[name] = outputs_hash, input_dir
        self.pinned.add(name)

    def _view_ok(self, name: str, key: str) -> bool:
        view = self.layout.view(name)
        return view.is_symlink() and os.readlink(view) == f"cache/{key}"

    def _cached(self, name: str, key: str) -> tuple[dict[str, Any] | None, list[str]]:
        """The run-cache entry of ``key`` when it is whole; else None and, for a damaged one,
        the reason (said once per run: it is treated as absent, never trusted)."""
        meta, problem = self.runcache.check(key)
        if meta is not None or problem == "missing":
            return meta, []
        why = f"run-cache entry {key} {problem}: treated as absent"
        if key not in self._named_damage:
            self._named_damage.add(key)
            self.echo(f"  {name}: {why}")
        return None, [why]

    def _why(self, entry: dict[str, Any] | None, parts: dict[str, Any]) -> list[str]:
        if entry is None:
            return ["never run"]
        reasons: list[str] = []
        old_code, new_code = entry.get("code", {}), parts["code"]
        changed = sorted(
            f for f in set(old_code) | set(new_code) if old_code.get(f) != new_code.get(f)
        )
        if changed:
            reasons.append("code changed: " + ", ".join(changed))
        old_p, new_p = entry.get("params", {}), parts["params"]
        for k in sorted(set(old_p) | set(new_p)):
            if old_p.get(k, "<unset>") != new_p.get(k, "<unset>"):
                reasons.append(f"params {k}: {old_p.get(k, '<unset>')!r} -> "
                               f"{new_p.get(k, '<unset>')!r}")
        old_i, new_i = entry.get("inputs", {}), parts["inputs"]
        for u in sorted(set(old_i) | set(new_i)):
            if old_i.get(u) != new_i.get(u):
                reasons.append(f"input {u} changed" if u in old_i and u in new_i
                               else f"input {u} {'added' if u in new_i else 'removed'}")
        old_d, new_d = entry.get("deps", {}), parts["deps"]
        for d in sorted(set(old_d) | set(new_d)):
            if old_d.get(d) == new_d.get(d):
                continue
            if d == CODE_VERSION:
                reasons.append(f"code version {old_d.get(d, 'not recorded')} -> {new_d.get(d)}")
            else:
                reasons.append(f"dep {d} {'missing' if new_d.get(d) == 'missing' else 'changed'}")
        if entry.get("outputs_declared", parts["outputs"]) != parts["outputs"]:
            reasons.append("declared outputs changed")
        return reasons or ["engine key changed"]

    def _raw_outputs(self, st: Stage) -> tuple[list[str], list[str]]:
        """(files under the recording stage's declared raw outputs, declared outputs missing)."""
        files: list[str] = []
        missing: list[str] = []
        raw = self.layout.raw
        for out in st.outputs:
            p = raw / out
            if out.endswith("/"):
                sub = walk_files(p) if p.is_dir() else []
                if not sub:
                    missing.append(out)
                files += [out + s for s in sub]
            elif p.is_file():
                files.append(out)
            else:
                missing.append(out)
        return sorted(files), missing

    # -- decisions --------------------------------------------------------------------------
    def decide(self, st: Stage, force: bool = False) -> Decision:
        """What ``st`` needs now, and what is known of its outputs (``Decision``); nothing of
        the engine's state changes (``record`` takes the decision)."""
        blocked = [u for u in st.upstream if u not in self.outputs_hash]
        if blocked:
            return Decision(st.name, BLOCKED, [f"input {u} is stale" for u in blocked])
        entry = self.lock["stages"].get(st.name)
        parts = self.key_parts(st)
        key = self.key_of(parts)
        if st.recording:
            return self._decide_recording(st, entry, parts, key, force)

        def decision(state: State, reasons: list[str], outputs_hash: str | None = None):
            return Decision(st.name, state, reasons, key, parts, outputs_hash,
                            self.layout.cache / key)

        if force:
            return decision(RUN, ["forced"])
        if st.always_changed:
            return decision(RUN, ["always changed"])
        if entry is not None and entry.get("key") == key:
            problems = self.runcache.compare(self.layout.cache / key, entry["outputs"])
            if not problems and self._view_ok(st.name, key):
                return decision(UP_TO_DATE, [], entry["outputs_hash"])
            if problems:
                return decision(RUN, problems)
            reasons = [f"view artifacts/{st.name} missing"]
        else:
            reasons = self._why(entry, parts)
        meta, damage = self._cached(st.name, key)
        if meta is not None:
            return decision(RESTORE, reasons, RunCache.outputs_hash(meta))
        return decision(RUN, reasons + damage)

    def _decide_recording(self, st: Stage, entry: dict[str, Any] | None,
                          parts: dict[str, Any], key: str, force: bool) -> Decision:
        """A recording stage: re-recorded when forced or a raw output is missing, else frozen
        (raw data are never replaced), with what differs from what this pipeline recorded."""
        raw = self.layout.raw
        files, missing = self._raw_outputs(st)
        if force:
            return Decision(st.name, RUN, ["forced: re-record raw data"], key, parts, None, raw)
        if missing:
            return Decision(st.name, RUN, [f"raw output missing: {m}" for m in missing], key,
                            parts, None, raw)
        files_now = manifest(raw, files, self.cache)
        now = tree_hash(files_now)
        notes = []
        recorded = _recorded(entry)
        changes = raw_changes(recorded, files_now)
        if changes:
            shown = ", ".join(changes[:3]) + (f" and {len(changes) - 3} more"
                                              if len(changes) > 3 else "")
            notes.append(f"raw data differ from what this pipeline recorded ({shown}; "
                         f"kept as given)")
        elif recorded is None:
            notes.append("raw data not recorded by this pipeline (kept as given)")
        elif recorded["key"] != key:
            notes.append("recorded with other code or params; frozen (--force to re-record)")
        if entry is not None and entry.get("outputs_hash") != now and not changes:
            notes.append("raw data differ from the lock (new logs?)")
        return Decision(st.name, FROZEN, notes, key, parts, now, raw)

    def status(self, targets: list[str] | None = None) -> list[Decision]:
        """What is stale and why, reading no file whose stat is unchanged."""
        out = []
        for name in self.graph.select(targets or []):
            d = self.decide(self.graph.stages[name])
            self.record(d)
            out.append(d)
        self.cache.save()
        return out

    def upstream_record(self, name: str) -> dict[str, Any] | None:
        """What a stage is told of its input ``name`` (``Context.upstream``): the key and the
        outputs' hash it was made with, and the environment it ran in; from this run's lock
        (a sweep variant's own; the verified workspace's under `mfm verify`), None when the
        lock has no entry for it."""
        e = (self.pinned_lock or self.lock)["stages"].get(name)
        if not e:
            return None
        return {"key": e.get("key"), "outputs_hash": e.get("outputs_hash"),
                "env": e.get("env") or {}}

    # -- running ----------------------------------------------------------------------------
    def _lock_entry(self, st: Stage, d: Decision, outputs: dict[str, Any], meta: dict[str, Any]):
        return {
            "key": d.key,
            "code": d.parts["code"],
            "params": d.parts["params"],
            "inputs": d.parts["inputs"],
            "deps": d.parts["deps"],
            "outputs_declared": d.parts["outputs"],
            "outputs": outputs,
            "outputs_hash": tree_hash(outputs),
            "recording": st.recording,
            "profile": self.params.profile,
            **meta,
        }

    def _write_lock(self) -> None:
        self.lock["version"] = LOCK_VERSION
        self.lock["profile"] = self.params.profile
        self.lock["overrides"] = self.params.overrides
        write_json_atomic(self.layout.lock, self.lock)

    def _relink(self, name: str, key: str) -> str | None:
        """Point the view at ``key``; return what it pointed at before (None: nothing)."""
        view = self.layout.view(name)
        if view.exists() and not view.is_symlink():
            raise MFMError(f"{view} is a real folder, not the engine's view; move it away")
        before = os.readlink(view) if view.is_symlink() else None
        tmp = view.with_name(f".{name}.{os.getpid()}.link")
        if tmp.is_symlink():
            tmp.unlink()
        os.symlink(f"cache/{key}", tmp)
        os.replace(tmp, view)
        return before

    def _commit(self, st: Stage, key: str, entry: dict[str, Any]) -> None:
        """The view at ``key`` and the lock entry, together: when the lock cannot be written
        (a full disk), the view goes back to what it was, so the two never disagree."""
        before = None if st.recording else self._relink(st.name, key)
        old = self.lock["stages"].get(st.name)
        self.lock["stages"][st.name] = entry
        try:
            self._write_lock()
        except OSError:
            if old is None:
                self.lock["stages"].pop(st.name, None)
            else:
                self.lock["stages"][st.name] = old
            if not st.recording:
                view = self.layout.view(st.name)
                if before is None:
                    view.unlink(missing_ok=True)
                else:
                    tmp = view.with_name(f".{st.name}.{os.getpid()}.link")
                    tmp.unlink(missing_ok=True)
                    os.symlink(before, tmp)
                    os.replace(tmp, view)
            raise

    def restore(self, st: Stage, d: Decision) -> Outcome:
        """Make the run-cache entry of ``d.key`` the stage's current outputs."""
        assert d.key is not None
        meta, problem = self.runcache.check(d.key)
        if meta is None:        # gone or damaged since the decision
            raise MFMError(f"stage {st.name}: run-cache entry {d.key} {problem}")
        entry = self._lock_entry(st, d, meta["outputs"], {
            k: meta.get(k) for k in ("metrics", "wall_time_s", "work_s", "map_items",
                                     "peak_memory_mb", "env", "ran_at")})
        entry["restored"] = True
        self._commit(st, d.key, entry)
        if st.name not in self.pinned:
            self.outputs_hash[st.name] = RunCache.outputs_hash(meta)
            self.input_dirs[st.name] = self.layout.cache / d.key
        return Outcome(st.name, Result.RESTORED, detail="; ".join(d.reasons))

    def _install_raw(self, st: Stage, tmp: Path, files: list[str], forced: bool) -> None:
        """Move a recording's outputs into data_raw/, never replacing a file that is there.

        With ``--force STAGE`` what was there is moved to data_raw/.superseded/, not deleted.
        """
        raw = self.layout.raw
        stamp = time.strftime("%Y%m%dT%H%M%S")
        for out in st.outputs:
            src, dst = tmp / out, raw / out.rstrip("/")
            if dst.is_dir() and not walk_files(dst):
                make_writable_and_remove(dst)  # an empty folder is a missing output
            if dst.exists():
                if not forced:
                    continue
                keep = raw / ".superseded" / f"{st.name}-{stamp}" / out.rstrip("/")
                keep.parent.mkdir(parents=True, exist_ok=True)
                os.replace(dst, keep)
                self.echo(f"  {st.name}: previous {dst} kept in {keep}")
            dst.parent.mkdir(parents=True, exist_ok=True)
            os.replace(src, dst)

    def finish(self, st: Stage, d: Decision, tmp: Path, result: dict[str, Any], wall: float,
               forced: bool) -> Outcome:
        """A stage's process ended well: check its files against the declaration, install them
        (the run-cache, or data_raw/ for a recording) and record the run in the lock."""
        assert d.key is not None
        files = walk_files(tmp)
        links = [f for f in files if os.path.islink(tmp / f)]
        if links:
            raise MFMError(f"stage {st.name} wrote symbolic link(s) "
                           + ", ".join(f"{f} -> {os.readlink(tmp / f)}" for f in links[:5])
                           + ": outputs must be files (a link's target is not in the run-cache)")
        if METRICS_FILE in files and not result.get("metrics"):
            raise MFMError(f"stage {st.name} wrote {METRICS_FILE} itself; the engine writes it "
                           f"from ctx.metrics (a reserved name)")
        allowed = [*st.outputs, METRICS_FILE]
        extra = [f for f in files if not declared_match(f, allowed)]
        missing = [o for o in st.outputs if not (
            any(f.startswith(o) for f in files) if o.endswith("/") else o in files)]
        if extra or missing:
            msg = []
            if missing:
                msg.append("did not write declared output(s) " + ", ".join(missing))
            if extra:
                msg.append("wrote undeclared file(s) " + ", ".join(extra[:10]))
            raise MFMError(f"stage {st.name} " + " and ".join(msg))
        meta = {
            "metrics": result.get("metrics", {}),
            "wall_time_s": round(wall, 4),
            "work_s": result.get("work_s"),
            "map_items": result.get("map_items"),
            "peak_memory_mb": result.get("peak_mb"),
            "env": environment(int(self.params.values["threads"]), str(self.params.values["isa"])),
            "ran_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
        if st.recording:
            self._install_raw(st, tmp, files, forced)
            make_writable_and_remove(tmp)
            rfiles, _missing = self._raw_outputs(st)
            outputs = manifest(self.layout.raw, rfiles, self.cache)
        else:
            outputs = self.runcache.install(d.key, tmp, files, meta)
        entry = self._lock_entry(st, d, outputs, meta)
        if st.recording:  # what this pipeline wrote: recognised again if it is put back
            entry["recorded"] = {"key": d.key, "outputs": outputs,
                                 "outputs_hash": entry["outputs_hash"]}
        self._commit(st, d.key, entry)
        if st.name not in self.pinned:
            self.outputs_hash[st.name] = tree_hash(outputs)
            self.input_dirs[st.name] = self.layout.raw if st.recording else \
                self.layout.cache / d.key
        return Outcome(st.name, Result.RAN, wall, meta["peak_memory_mb"], "; ".join(d.reasons))

    def run(
        self,
        targets: list[str] | None = None,
        *,
        jobs: int | None = None,
        force: bool = False,
        downstream: bool = False,
        keep_going: bool = False,
        dry_run: bool = False,
        only: list[str] | None = None,
    ) -> RunReport:
        """Bring ``targets`` (default: everything) up to date.

        ``jobs`` is the run's core budget (default: the CPU count), shared by the stage
        processes and their ``ctx.map`` calls (pipeline/jobserver.py). ``force`` reruns the
        targets themselves; a recording stage is re-recorded only when it
        is named exactly. ``only`` (used by verify) runs just those stages and treats every
        other stage's outputs as given in ``outputs_hash``/``input_dirs``.
        """
        t0 = time.perf_counter()
        graph = self.graph
        names = only if only is not None else graph.select(targets or [], downstream)
        forced: set[str] = set()
        if force:
            forced = set(names) if only is not None else graph.match_targets(targets or graph.order)
            named = set(targets or [])
            forced = {n for n in forced if not graph.stages[n].recording or n in named}
        with RunLock(self.layout, echo=self.echo), stop_on_signals():
            if not dry_run and self.layout.tmp.exists():
                make_writable_and_remove(self.layout.tmp)  # left by a killed run: never trusted
            budget = max(1, jobs or os.cpu_count() or 1)
            return Scheduler(self, names, forced, budget, keep_going, dry_run).run(t0)

    def eta(self, names: list[str], jobs: int, elapsed: dict[str, float] | None = None) -> str:
        """How long until ``names`` (in topological order) are done on ``jobs`` cores: the
        scheduler's replay (pipeline/plan.py) on the lock's recorded costs, a running stage
        (``elapsed``: its seconds so far) counted with what is left of its recorded work."""
        from .plan import Cost, simulate

        costs: dict[str, Cost] = {}
        for n in names:
            c = self.cost(n)
            done = (elapsed or {}).get(n)
            if c.known and done is not None:
                left = max(0.0, 1.0 - done / max(c.wall(jobs), 1e-9))
                c = Cost(c.work_s * left, c.items, True)
            costs[n] = c
        if not any(c.known for c in costs.values()):
            return ""
        wall, _ = simulate(self.graph.stages, names, costs, jobs)
        cores = f"{jobs} core{'s' if jobs > 1 else ''}"
        filed = self.timed_by_file(names)
        also = f" ({len(filed)} stages by {self.params.config['times']})" if filed else ""
        return f", ETA ~{wall:.0f} s on {cores} from the last run's times{also}"

    def timed_by_file(self, names: list[str]) -> list[str]:
        """Those of ``names`` whose cost comes from the times file, not the lock."""
        from .plan import cost_of

        table = self.times()[0]
        return [n for n in names if n in table and not cost_of(self.lock["stages"].get(n)).known]

    def record_frozen(self, st: Stage, d: Decision) -> None:
        """Keep the lock's record of a frozen raw output in step with what is on disk.

        The entry names what the pipeline itself recorded (``recorded``): while the files on
        disk are those, the entry keeps the recording's key (so `mfm verify` re-records and
        compares); when they differ (real logs, or a damaged or edited file), the key is None,
        and it comes back as soon as the recorded files are put back.
        """
        entry = self.lock["stages"].get(st.name)
        if entry is not None and entry.get("outputs_hash") == d.outputs_hash:
            return
        files, _ = self._raw_outputs(st)
        outputs = manifest(self.layout.raw, files, self.cache)
        meta = {"metrics": {}, "wall_time_s": None, "peak_memory_mb": None,
                "env": None, "ran_at": None}
        new = self._lock_entry(st, d, outputs, meta)
        recorded = _recorded(entry)
        if recorded is not None:
            new["recorded"] = recorded
        if recorded is None or recorded["outputs_hash"] != new["outputs_hash"]:
            new["key"] = None  # not (or no longer) what this pipeline recorded
        elif entry is not None and entry.get("key") is None:
            self.echo(f"  {st.name}: the raw data are again those this pipeline recorded")
        self.lock["stages"][st.name] = new
        self._write_lock()


def _recorded(entry: dict[str, Any] | None) -> dict[str, Any] | None:
    """What the pipeline recorded for a recording stage's entry (older locks: the entry)."""
    if entry is None:
        return None
    if "recorded" in entry:
        return entry["recorded"]
    if entry.get("key") is not None:
        return {"key": entry["key"], "outputs": entry.get("outputs", {}),
                "outputs_hash": entry.get("outputs_hash")}
    return None


def raw_changes(rec: dict[str, Any] | None, now: dict[str, Any]) -> list[str]:
    """How the raw files on disk differ from what the pipeline recorded (for status)."""
    if rec is None:
        return []
    old = rec.get("outputs", {})
    out = [f"{f} changed" for f in sorted(set(old) & set(now)) if old[f]["hash"] != now[f]["hash"]]
    out += [f"{f} missing" for f in sorted(set(old) - set(now))]
    out += [f"{f} added" for f in sorted(set(now) - set(old))]
    return out


__all__ = ["Engine", "Decision", "Outcome", "RunReport", "State", "Result", "build_graph"]
