"""``mfm diff REV|LOCKFILE``: the params and metrics that differ between this workspace's lock
and another lock file or a git revision's (its committed lock, else its params.toml)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from .errors import MFMError


def load_other(arg: str, root: Path) -> tuple[dict[str, Any] | None, dict[str, Any] | None, str]:
    """(lock, flat params of params.toml or None, label) of a lock file or a git revision."""
    import subprocess

    from .lockfile import read_lock

    p = Path(arg)
    if p.is_file():
        return read_lock(p), None, str(p)

    def git_show(path: str) -> str | None:
        r = subprocess.run(["git", "-C", str(root), "show", f"{arg}:{path}"],
                           capture_output=True, text=True)
        return r.stdout if r.returncode == 0 else None

    check = subprocess.run(["git", "-C", str(root), "rev-parse", "--verify", "--quiet",
                            f"{arg}^{{commit}}"], capture_output=True, text=True)
    if check.returncode != 0:
        raise MFMError(f"mfm diff {arg}: neither a lock file nor a git revision")
    lock = None
    for cand in ("artifacts/mfm.lock", "mfm.lock", "reports/mfm.lock"):
        text = git_show(cand)
        if text:
            lock = json.loads(text)
            break
    params_text = git_show("params.toml")
    return lock, ({"__toml__": params_text} if params_text else None), arg


def differences(mine: dict, other: dict | None, other_params: dict | None, root: Path,
                profile: str | None) -> list[tuple[str, str, Any, Any]]:
    """(kind, key, theirs, ours) for every param and metric that differs."""
    import tempfile

    from .params import load_params

    rows: list[tuple[str, str, Any, Any]] = []
    if other is not None:
        for name in sorted(set(mine["stages"]) | set(other.get("stages", {}))):
            a = other.get("stages", {}).get(name, {})
            b = mine["stages"].get(name, {})
            for kind, field in (("param", "params"), ("metric", "metrics")):
                for k in sorted(set(a.get(field, {})) | set(b.get(field, {}))):
                    va, vb = a.get(field, {}).get(k), b.get(field, {}).get(k)
                    if va != vb:
                        rows.append((kind, f"{name}: {k}", va, vb))
    elif other_params is not None:
        with tempfile.NamedTemporaryFile("w", suffix=".toml") as f:
            f.write(other_params["__toml__"])
            f.flush()
            theirs = load_params(Path(f.name), profile).values
        ours = load_params(root / "params.toml", profile).values
        for k in sorted(set(theirs) | set(ours)):
            if theirs.get(k) != ours.get(k):
                rows.append(("param", k, theirs.get(k), ours.get(k)))
    return rows


def render(rows: list[tuple[str, str, Any, Any]], label: str) -> str:
    w = max(len(r[1]) for r in rows)
    out = [f"{'kind':<6}  {'key':<{w}}  {label:>14}  {'workspace':>14}  change"]
    for kind, key, va, vb in rows:
        change = ""
        if isinstance(va, int | float) and isinstance(vb, int | float) and not isinstance(va, bool):
            change = f"{vb - va:+.6g}"
        out.append(f"{kind:<6}  {key:<{w}}  {json.dumps(va):>14}  {json.dumps(vb):>14}  {change}")
    return "\n".join(out)
