"""``mfm verify``: recompute stages in a scratch workspace and compare outputs with the lock.

Every verified stage reruns from exactly the inputs the lock records (the run-cache entries of
its upstream stages), so a difference points at the stage that is not deterministic, not at
everything downstream of it. Recording stages rerun into a scratch data_raw/; raw data that the
pipeline did not record (real logs) is taken as given.

Each stage gets one of three verdicts:
- **identical**: every output file has the lock's bytes;
- **equivalent on another CPU kind**: the rerun ran on another CPU kind than the one that made
  the lock (model name and vector instruction sets, lockfile.cpu_kind), and every file that
  differs is one the stage declares a tolerance for (params.toml ``[mfm.tolerances.<stage>]``:
  ``"metrics.<name>" = tol`` for a metric of metrics.json, ``"<file>" = tol`` for the largest
  absolute difference of a .npy array or of a .parquet table's numeric columns) and is within
  it; the largest deviation is said against its tolerance;
- **differs**: anything else, and always on the same CPU kind (where bytes must match).
Exit 0 only when every verdict is one of the first two.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import MFMError
from .lockfile import cpu_kind, environment
from .runner import FROZEN, UP_TO_DATE, Engine
from .states import Result
from .workspace import Layout, RunLock, make_writable_and_remove


def _env_diff(old: dict[str, Any] | None, new: dict[str, Any]) -> list[str]:
    if not old:
        return []
    def then(v: Any) -> str:     # an old lock's env has no package versions
        return "not recorded" if v is None else f"recorded {v!r}"

    def now(v: Any) -> str:
        return "not installed now" if v is None else f"now {v!r}"

    return [f"{k}: {then(old.get(k))}, {now(new.get(k))}"
            for k in sorted(set(old) | set(new)) if old.get(k) != new.get(k)]


def verify(
    layout: Layout,
    targets: list[str] | None = None,
    *,
    jobs: int | None = None,
    executor: str | None = None,
    workers: int | None = None,
    keep: bool = False,
    echo: Any = None,
) -> tuple[bool, list[str]]:
    """Return (every verdict identical or equivalent, report lines)."""
    with RunLock(layout):
        return _verify(layout, targets, jobs, executor, workers, keep, echo)


def _checked_engine(layout: Layout, targets, executor, workers, echo) -> Engine:
    """The workspace's engine, every file rehashed (verify must not trust an mtime that an
    edit kept), refusing a workspace that is not up to date."""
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
    return eng


def _chosen(eng: Engine, targets) -> tuple[list[str], list[str]]:
    """(the stages to rerun, the report lines of those skipped)."""
    chosen = eng.graph.match_targets(targets) if targets else set(eng.graph.order)
    lines, only = [], []
    for n in (n for n in eng.graph.order if n in chosen):
        entry = eng.lock["stages"].get(n)
        if entry is None:
            lines.append(f"skip  {n}: not in the lock")
        elif entry.get("key") is None:
            lines.append(f"skip  {n}: raw data not recorded by the pipeline (taken as given)")
        else:
            only.append(n)
    return only, lines


def _verify(layout, targets, jobs, executor, workers, keep, echo) -> tuple[bool, list[str]]:
    eng = _checked_engine(layout, targets, executor, workers, echo)
    only, lines = _chosen(eng, targets)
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
        env_now = environment(int(sub.params.values["threads"]), str(sub.params.values["isa"]))
        tolerances = eng.params.config.get("tolerances", {})
        ok = True
        for out in report.outcomes:
            v = judge(eng, sub, out, env_now, tolerances)
            ok &= v.ok
            lines += v.lines
        return ok, lines
    finally:
        if not keep:
            make_writable_and_remove(scratch)
        else:
            lines.append(f"scratch workspace kept in {scratch}")


@dataclass
class Verdict:
    ok: bool
    lines: list[str] = field(default_factory=list)


def judge(eng: Engine, sub: Engine, out, env_now: dict[str, Any],
          tolerances: dict[str, Any]) -> Verdict:
    """One stage's verdict (module docstring) from its lock entry and its rerun."""
    n = out.name
    old = eng.lock["stages"][n]
    if out.result != Result.RAN:
        return Verdict(False, [f"FAIL  {n}: did not rerun ({out.result}: {out.detail}); "
                               f"log: {sub.layout.log(n)}"])
    new = sub.lock["stages"][n]
    if new["key"] != old["key"]:
        return Verdict(False, [f"FAIL  {n}: key differs from the lock (code or params "
                               f"changed?)"])
    a, b = old["outputs"], new["outputs"]
    files = sorted(set(a) | set(b))
    differ = [f for f in files if f not in a or f not in b or a[f]["hash"] != b[f]["hash"]]
    if not differ:
        return Verdict(True, [f"ok    {n}: {len(a)} files identical"])
    then, now = cpu_kind(old.get("env")), cpu_kind(env_now)
    other_kind = then is not None and now is not None and then != now
    tol = _tolerances(tolerances, n)
    old_dir = eng.layout.cache / old["key"]
    new_dir = sub.layout.cache / new["key"]
    worst: tuple[float, str, float, float] | None = None      # (ratio, what, dev, tol)
    failed = []
    for f in differ:
        if f not in a or f not in b:
            where = "missing in the rerun" if f not in b else "written by the rerun only"
            failed.append(f"    {f}: {where}")
            continue
        why = f"    {f}: sha256 {a[f]['hash'][:12]} (lock, {a[f]['size']} B) != " \
              f"{b[f]['hash'][:12]} (rerun, {b[f]['size']} B)"
        if not other_kind:
            failed.append(why)
            continue
        devs = _deviations(f, old_dir / f, new_dir / f, tol)
        bad = [d for d in devs if d[3] is None or d[2] > d[3]]
        if not devs:
            failed.append(f"{why}: no tolerance declared for it ([mfm.tolerances])")
            continue
        if bad:
            shown = "; ".join(
                f"{w} off by {dev:.3g} ("
                + ("no tolerance declared" if t is None else f"tolerance {t:g}") + ")"
                for _r, w, dev, t in bad[:3])
            failed.append(f"{why}: {shown}")
            continue
        finite = [d for d in devs if d[3] != ANY]
        if finite:
            top = max(finite)
            worst = top if worst is None or top > worst else worst
    if failed:
        lines = [f"FAIL  {n}: {len(failed)} of {len(files)} files differ"
                 + (" (on another CPU kind, beyond what the stage declares)" if other_kind
                    else " (on the CPU kind that made the lock: bytes must match)")]
        lines += failed
        env = _env_diff(old.get("env"), env_now)
        if env:
            lines.append("    environment then and now differ: " + "; ".join(env))
        return Verdict(False, lines)
    assert then is not None and now is not None
    largest = ("only files the stage declares may differ (\"any\"), and its metrics agree"
               if worst is None else
               f"largest deviation {worst[1]} {worst[2]:.3g} of its tolerance {worst[3]:g}")
    return Verdict(True, [
        f"equiv {n}: {len(files) - len(differ)} files identical, {len(differ)} equivalent on "
        f"another CPU kind (the lock's: {then[0]} [{', '.join(then[1]) or '-'}]; now: "
        f"{now[0]} [{', '.join(now[1]) or '-'}]); {largest}"])


ANY = float("inf")      # a declared "any": the file's bytes may differ on another CPU kind


class Tolerances:
    """A stage's declared tolerances: its declaration's table, then its variant's; keys are
    names or glob patterns (``"models/*"``, ``"metrics.test_mse_final.*"``), values numbers or
    ``"any"`` (a file judged by the stage's metrics, e.g. trained weights)."""

    def __init__(self, tolerances: dict[str, Any], stage: str):
        self.table: dict[str, float] = {}
        for name in (stage.split("@")[0], stage):
            for k, v in (tolerances.get(name) or {}).items():
                if v == "any":
                    self.table[k] = ANY
                elif isinstance(v, int | float) and not isinstance(v, bool) and v >= 0:
                    self.table[k] = float(v)
                else:
                    raise MFMError(f"[mfm.tolerances.{name}] {k} = {v!r}: expected a number "
                                   f">= 0 or \"any\"")

    def get(self, key: str) -> float | None:
        from fnmatch import fnmatchcase

        if key in self.table:
            return self.table[key]
        hits = [t for pat, t in self.table.items() if fnmatchcase(key, pat)]
        return max(hits) if hits else None


def _tolerances(tolerances: dict[str, Any], stage: str) -> Tolerances:
    return Tolerances(tolerances, stage)


def _flat(d: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(d, dict):
        out: dict[str, Any] = {}
        for k, v in d.items():
            out |= _flat(v, f"{prefix}{k}.")
        return out
    if isinstance(d, list):
        out = {}
        for k, v in enumerate(d):
            out |= _flat(v, f"{prefix}{k}.")
        return out
    return {prefix[:-1]: d}


def _deviations(rel: str, old: Path, new: Path, tol: Tolerances
                ) -> list[tuple[float, str, float, float | None]]:
    """(deviation / tolerance, what, deviation, tolerance) for each part of a differing file
    that differs; empty when the file has no comparable content (then it simply differs)."""
    import numpy as np

    if rel == "metrics.json":
        ma, mb = (_flat(json.loads(p.read_text())) for p in (old, new))
        out = []
        for k in sorted(set(ma) | set(mb)):
            va, vb = ma.get(k), mb.get(k)
            if va == vb:
                continue
            t = tol.get(f"metrics.{k}")
            num = all(isinstance(v, int | float) and not isinstance(v, bool) for v in (va, vb))
            dev = abs(float(va) - float(vb)) if num else float("inf")
            out.append((dev / t if t else float("inf"), f"metrics.{k}", dev, t))
        return out
    t = tol.get(rel)
    if t is None:
        return []
    if t == ANY:
        return [(0.0, f"{rel} (may differ: judged by the metrics)", 0.0, ANY)]
    if rel.endswith(".npy"):
        xa, xb = np.load(old), np.load(new)
        if xa.shape != xb.shape or xa.dtype != xb.dtype:
            return [(float("inf"), f"{rel} (shape/dtype)", float("inf"), t)]
        dev = float(np.nanmax(np.abs(xa.astype(float) - xb.astype(float)))) if xa.size else 0.0
        return [(dev / t, rel, dev, t)]
    if rel.endswith(".parquet"):
        import pyarrow.parquet as pq

        ta, tb = pq.read_table(old), pq.read_table(new)
        if ta.schema != tb.schema or ta.num_rows != tb.num_rows:
            return [(float("inf"), f"{rel} (schema/rows)", float("inf"), t)]
        worst = 0.0
        for name in ta.column_names:
            ca, cb = ta.column(name).to_numpy(), tb.column(name).to_numpy()
            if np.issubdtype(ca.dtype, np.number):
                if ca.size:
                    worst = max(worst, float(np.nanmax(np.abs(ca.astype(float)
                                                              - cb.astype(float)))))
            elif not (ca == cb).all():
                return [(float("inf"), f"{rel} column {name}", float("inf"), t)]
        return [(worst / t, rel, worst, t)]
    return []
