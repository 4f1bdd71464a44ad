"""``mfm verify``: recompute stages in a scratch workspace and compare outputs with the lock.

Every verified stage reruns from exactly the inputs the lock records (the run-cache entries of
its upstream stages), so a difference points at the stage that is not deterministic, not at
everything downstream of it. Recording stages rerun into a scratch data_raw/; raw data that the
pipeline did not record (real logs) is taken as given.
"""

from __future__ import annotations

import os
from typing import Any

from .errors import MFMError
from .lockfile import environment
from .runner import FROZEN, UP_TO_DATE, Engine
from .states import Result
from .workspace import Layout, RunLock, make_writable_and_remove


def _env_diff(old: dict[str, Any] | None, new: dict[str, Any]) -> list[str]:
    if not old:
        return []
    return [f"{k}: recorded {old.get(k)!r}, now {new.get(k)!r}"
            for k in sorted(set(old) | set(new)) if old.get(k) != new.get(k)]


def verify(
    layout: Layout,
    targets: list[str] | None = None,
    *,
    jobs: int = 1,
    executor: str | None = None,
    workers: int | None = None,
    keep: bool = False,
    echo: Any = None,
) -> tuple[bool, list[str]]:
    """Return (all identical, report lines)."""
    with RunLock(layout):
        return _verify(layout, targets, jobs, executor, workers, keep, echo)


def _verify(layout, targets, jobs, executor, workers, keep, echo) -> tuple[bool, list[str]]:
    # every file rehashed: verify must not trust an mtime that an edit kept
    eng = Engine(layout, lock_defaults=True, executor=executor, workers=workers, echo=echo,
                 checksum=True)
    if not eng.lock["stages"]:
        raise MFMError(f"{layout.lock}: no lock yet; run `mfm run` first")
    decisions = eng.status(eng.graph.select(targets or []) if targets else None)
    for d in decisions:  # the lock's record of raw data in step with the disk
        if d.state == FROZEN:
            eng.record_frozen(eng.graph.stages[d.name], d)
    stale = [d for d in decisions if d.state not in (UP_TO_DATE, FROZEN)]
    if stale:
        names = ", ".join(d.name for d in stale[:5])
        raise MFMError(
            f"the workspace is not up to date ({names}); run `mfm run` first: verify recomputes "
            f"what the lock records"
        )
    chosen = eng.graph.match_targets(targets) if targets else set(eng.graph.order)
    names = [n for n in eng.graph.order if n in chosen]
    lines: list[str] = []
    only = []
    for n in names:
        entry = eng.lock["stages"].get(n)
        if entry is None:
            lines.append(f"skip  {n}: not in the lock")
        elif entry.get("key") is None:
            lines.append(f"skip  {n}: raw data not recorded by the pipeline (taken as given)")
        else:
            only.append(n)
    scratch = layout.internal / "verify" / str(os.getpid())
    if scratch.exists():
        make_writable_and_remove(scratch)
    scratch.mkdir(parents=True)
    try:
        sub = Engine(
            Layout.at(layout.root, artifacts=scratch / "artifacts", raw=scratch / "data_raw"),
            profile=eng.params.profile,
            overrides=eng.params.overrides,
            executor=executor,
            workers=workers,
            echo=echo,
        )
        # every stage's outputs as the verified workspace has them: a verified stage reruns
        # from exactly its recorded inputs, whatever its upstream's rerun writes
        for n, h in eng.outputs_hash.items():
            sub.pin(n, h, eng.input_dirs[n])
        sub.pinned_lock = eng.lock  # what the verified run's stages were told of their inputs
        report = sub.run(only=only, force=True, jobs=jobs, keep_going=True)
        env_now = environment(int(sub.params.values["threads"]))
        ok = True
        for out in report.outcomes:
            n = out.name
            old = eng.lock["stages"][n]
            if out.result != Result.RAN:
                ok = False
                lines.append(f"FAIL  {n}: did not rerun ({out.result}: {out.detail}); "
                             f"log: {sub.layout.log(n)}")
                continue
            new = sub.lock["stages"][n]
            if new["key"] != old["key"]:
                ok = False
                lines.append(f"FAIL  {n}: key differs from the lock (code or params changed?)")
            a, b = old["outputs"], new["outputs"]
            diffs = []
            for f in sorted(set(a) | set(b)):
                if f not in b:
                    diffs.append(f"    {f}: missing in the rerun")
                elif f not in a:
                    diffs.append(f"    {f}: written by the rerun only")
                elif a[f]["hash"] != b[f]["hash"]:
                    diffs.append(f"    {f}: sha256 {a[f]['hash'][:12]} (lock, {a[f]['size']} B) "
                                 f"!= {b[f]['hash'][:12]} (rerun, {b[f]['size']} B)")
            if diffs:
                ok = False
                lines.append(f"FAIL  {n}: {len(diffs)} of {len(set(a) | set(b))} files differ")
                lines += diffs
                env = _env_diff(old.get("env"), env_now)
                if env:
                    lines.append("    environment then and now differ: " + "; ".join(env))
            else:
                lines.append(f"ok    {n}: {len(a)} files identical")
        return ok, lines
    finally:
        if not keep:
            make_writable_and_remove(scratch)
        else:
            lines.append(f"scratch workspace kept in {scratch}")
