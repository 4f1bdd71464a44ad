"""The ``mfm`` command line (also ``python -m pipeline``).

Exit status: 0 success; 1 a stage failed, something is stale (``status``) or differs
(``verify``); 2 a usage or workspace error (printed without a traceback); 128 + N stopped by
signal N (130 Ctrl-C, 143 SIGTERM).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from .errors import MFMError


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--profile", help="params profile (default: the last run's, else params.toml)")
    p.add_argument("--set", dest="overrides", action="append", default=None, metavar="KEY=VALUE",
                   help="override a params key (TOML value: 3, 1e-4, true, \"s\", [1, 2])")
    p.add_argument("-C", "--workspace", type=Path, default=None,
                   help="workspace folder (default: the nearest one holding params.toml)")


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mfm", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)

    r = sub.add_parser("run", help="bring stages up to date (default: all)")
    r.add_argument("targets", nargs="*", help="stage names, declarations or globs")
    _common(r)
    r.add_argument("--force", action="store_true",
                   help="rerun the targets even if up to date (a recording stage only when named)")
    r.add_argument("--downstream", action="store_true", help="also every stage that needs a target")
    r.add_argument("--dry-run", action="store_true", help="say what would run and why")
    r.add_argument("-j", "--jobs", type=int, default=None,
                   help="the run's core budget, shared by stages and their ctx.map workers "
                        "(default: CPU count; 1 runs one thing at a time)")
    r.add_argument("-k", "--keep-going", action="store_true",
                   help="after a failure, finish the stages that do not depend on it")
    r.add_argument("--executor", default=None,
                   help="where ctx.map fans out: process (default) or dask://HOST:PORT")
    r.add_argument("--workers", type=int, default=None,
                   help="most ctx.map processes one stage runs at once (default: CPU count; "
                        "--jobs bounds all of them together)")
    r.add_argument("--checksum", action="store_true",
                   help="rehash every file instead of trusting unchanged (inode, mtime, size)")

    s = sub.add_parser("status", help="what is stale and why (exit 1 when anything is)")
    s.add_argument("targets", nargs="*")
    _common(s)
    s.add_argument("-q", "--quiet", action="store_true", help="print nothing, only the exit code")
    s.add_argument("--checksum", action="store_true",
                   help="rehash every file instead of trusting unchanged (inode, mtime, size)")

    d = sub.add_parser("dag", help="the stage graph")
    d.add_argument("targets", nargs="*")
    _common(d)
    d.add_argument("--mermaid", action="store_true", help="Mermaid flowchart instead of text")
    d.add_argument("--critical-path", action="store_true",
                   help="the next run's plan from the lock's stage times: what reruns, the "
                        "longest chain, the total work, the predicted wall time at N cores")
    d.add_argument("--all", action="store_true",
                   help="with --critical-path: as if every stage reran (a rebuild from nothing)")
    d.add_argument("-j", "--jobs", type=int, action="append", default=None,
                   help="with --critical-path: predict at these core counts (default 1 2 4 8 16 "
                        "and this machine's)")

    sh = sub.add_parser("show", help="params, inputs, outputs, metrics and timing of a stage")
    sh.add_argument("stage")
    _common(sh)

    v = sub.add_parser("verify", help="recompute in a scratch workspace and compare with the lock")
    v.add_argument("targets", nargs="*")
    v.add_argument("-C", "--workspace", type=Path, default=None)
    v.add_argument("-j", "--jobs", type=int, default=None, help="the core budget, as for run")
    v.add_argument("--executor", default=None)
    v.add_argument("--workers", type=int, default=None)
    v.add_argument("--keep", action="store_true", help="keep the scratch workspace")

    sub.add_parser("sweep", add_help=False,
                   help="sweep params over a target: mfm sweep SPEC.toml | --show NAME")
    df = sub.add_parser("diff", help="params and metrics against another lock file or git revision")
    df.add_argument("other", help="a lock file, or a git revision (its params.toml and lock)")
    df.add_argument("-C", "--workspace", type=Path, default=None)

    g = sub.add_parser("gc", help="drop run-cache entries and objects no lock references")
    g.add_argument("-C", "--workspace", type=Path, default=None)
    g.add_argument("-n", "--dry-run", action="store_true", help="say what would go, remove nothing")
    pu = sub.add_parser("push", help="copy the run-cache entries the locks use to a remote folder")
    pu.add_argument("remote", help="a directory (a lab's share, a CI cache folder)")
    pu.add_argument("-C", "--workspace", type=Path, default=None)
    pl = sub.add_parser("pull", help="fetch from a remote folder what this workspace's stages need")
    pl.add_argument("remote")
    _common(pl)
    return ap


def _layout(args: argparse.Namespace):
    from .workspace import Layout, find_root

    return Layout.at(find_root(args.workspace))


def _engine(args: argparse.Namespace, lock_defaults: bool, **kw: Any):
    from .runner import Engine

    return Engine(_layout(args), profile=args.profile, overrides=args.overrides,
                  lock_defaults=lock_defaults, **kw)


def _fmt_s(x: float | None) -> str:
    if x is None:
        return "-"
    return f"{x:.2f} s" if x < 120 else f"{x / 60:.1f} min"


def _profile_line(args: argparse.Namespace, eng) -> str:
    """The first line of run and status: the profile and --sets in force, and whether they
    came from the last run (no --profile given) or from the command line."""
    src = "" if args.profile else " (from the last run)" if eng.lock.get("profile") else ""
    sets = "".join(f" --set {k}={json.dumps(v)}" for k, v in eng.params.overrides.items())
    return f"profile {eng.params.profile}{src}{sets}"


def cmd_run(args: argparse.Namespace) -> int:
    from .states import Result

    # like status: without --profile, the last run's profile and --sets (a smoke workspace
    # rerun with a bare `mfm run` stays smoke instead of starting hours of paper stages)
    eng = _engine(args, lock_defaults=True, executor=args.executor, workers=args.workers,
                  checksum=args.checksum)
    print(_profile_line(args, eng), file=sys.stderr)
    rep = eng.run(args.targets, jobs=args.jobs, force=args.force,
                  downstream=args.downstream, keep_going=args.keep_going, dry_run=args.dry_run)
    if not args.dry_run:
        w = max([len(o.name) for o in rep.outcomes] + [5])
        print(f"\n{'stage':<{w}}  {'result':<10}  {'wall':>9}  {'peak MB':>8}")
        for o in rep.outcomes:
            peak = f"{o.peak_mb:.0f}" if o.peak_mb is not None else "-"
            wall = _fmt_s(o.wall_s) if o.result in (Result.RAN, Result.FAILED) else "-"
            print(f"{o.name:<{w}}  {o.result:<10}  {wall:>9}  {peak:>8}")
        counts: dict[str, int] = {}
        for o in rep.outcomes:
            counts[o.result] = counts.get(o.result, 0) + 1
        summary = ", ".join(f"{v} {k}" for k, v in sorted(counts.items()))
        print(f"{len(rep.outcomes)} stages ({summary or 'none'}) in {_fmt_s(rep.wall_s)}")
    if rep.failed:
        logs = ", ".join(str(eng.layout.log(n)) for n in rep.failed)
        print(f"mfm: failed: {', '.join(rep.failed)} (log: {logs})", file=sys.stderr)
        return 1
    return 0


def cmd_status(args: argparse.Namespace) -> int:
    from .states import State

    BLOCKED, FROZEN, UP_TO_DATE = State.BLOCKED, State.FROZEN, State.UP_TO_DATE

    eng = _engine(args, lock_defaults=True, checksum=args.checksum)
    decisions = eng.status(args.targets)
    stale = [d for d in decisions if d.state not in (UP_TO_DATE, FROZEN)]
    if not args.quiet:
        print(_profile_line(args, eng))
        for d in decisions:
            if d.state == FROZEN and d.reasons:
                print(f"frozen  {d.name}: {'; '.join(d.reasons)}")
            elif d.state == BLOCKED:
                print(f"stale   {d.name}: {'; '.join(d.reasons)}")
            elif d.state not in (UP_TO_DATE, FROZEN):
                how = " (restorable from the run-cache)" if d.state == State.RESTORE else ""
                print(f"stale   {d.name}: {'; '.join(d.reasons)}{how}")
        n = len(decisions)
        print(f"{n - len(stale)} of {n} stages up to date" if stale
              else f"all {n} stages up to date")
    return 1 if stale else 0


def cmd_dag(args: argparse.Namespace) -> int:
    from .dag import render_mermaid, render_text

    eng = _engine(args, lock_defaults=True)
    names = eng.graph.select(args.targets)
    if args.critical_path:
        print(_plan(eng, args.targets, args.jobs, every=args.all))
        return 0
    print(render_mermaid(eng.graph, names) if args.mermaid else render_text(eng.graph, names))
    return 0


def _plan(eng: Any, targets: list[str], jobs: list[int] | None, every: bool = False) -> str:
    """`mfm dag --critical-path`: the next run as a dry run decides it (``every``: as if every
    stage reran), timed by the lock."""
    import os

    from .plan import Cost, critical_path, simulate
    from .states import Result

    eng.echo = lambda msg: None
    if every:
        verdict = {n: Result.WOULD_RUN for n in eng.graph.select(targets)}
    else:
        verdict = {o.name: o.result for o in eng.run(targets, dry_run=True).outcomes}
    names = [n for n in eng.graph.select(targets) if n in verdict]
    reruns = [n for n in names if verdict[n] == Result.WOULD_RUN]
    costs = {n: eng.cost(n) if n in reruns else Cost(0.0, 1, True) for n in names}
    counts: dict[str, int] = {}
    for n in names:
        counts[str(verdict[n])] = counts.get(str(verdict[n]), 0) + 1
    what = "a rebuild from nothing of" if every else "the next"
    filed = eng.timed_by_file(reruns)
    if not filed:
        timed = "timed by the lock's last recorded run of each stage"
    else:
        m = eng.times()[1]
        on = ", ".join(f"{k} {m[k]}" for k in ("commit", "cpu") if m.get(k) is not None)
        timed = (("timed by the lock's last recorded run of each stage and, for the "
                  f"{len(filed)} it has not timed, " if len(filed) < len(reruns) else "timed by ")
                 + f"{eng.params.config['times']} (the published rebuild's times"
                 + (f": {on}" if on else "") + ")")
    out = [f"{what} `mfm run{' ' + ' '.join(targets) if targets else ''}` (profile "
           f"{eng.params.profile}), {timed}:",
           "  " + ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in sorted(counts.items()))]
    if not reruns:
        return "\n".join([*out, "  nothing to run"])
    work = sum(c.work_s for c in costs.values())
    path = critical_path(eng.graph.stages, names, costs)
    chain = sum(costs[n].wall(costs[n].items) for n in path)
    out.append(f"  total work {_fmt_s(work)} (one core); critical path {_fmt_s(chain)} "
               f"(with every core each stage can use):")
    w = max(len(n) for n in path)
    for n in path:
        c = costs[n]
        if n not in reruns:
            out.append(f"    {n:<{w}}  {'-':>9}  ({str(verdict[n]).replace('_', ' ')})")
            continue
        cores = f", {c.items} items" if c.items > 1 else ""
        out.append(f"    {n:<{w}}  {_fmt_s(c.wall(c.items)):>9}{cores}")
    levels = sorted(set(jobs or [1, 2, 4, 8, 16, os.cpu_count() or 1]))
    preds = [(j, simulate(eng.graph.stages, names, costs, j)[0]) for j in levels]
    out.append("  predicted wall time: " + " | ".join(
        f"{j} core{'s' if j > 1 else ''} {_fmt_s(t)}" for j, t in preds))
    unknown = [n for n in reruns if not costs[n].known]
    if unknown:
        out.append(f"  no recorded time (counted as 0): {', '.join(unknown)}")
    return "\n".join(out)


def cmd_show(args: argparse.Namespace) -> int:
    eng = _engine(args, lock_defaults=True)
    hits = eng.graph.match_targets([args.stage])
    for name in [n for n in eng.graph.order if n in hits]:
        st = eng.graph.stages[name]
        entry = eng.lock["stages"].get(name)
        print(f"stage {name}{' [recording]' if st.recording else ''}")
        if st.decl.doc:
            print(f"  {st.decl.doc}")
        print(f"  function: {st.module}.{st.func.__qualname__}")
        print(f"  inputs:   {', '.join(st.upstream) or '-'}")
        print(f"  deps:     {', '.join(st.deps) or '-'}")
        base = eng.layout.raw if st.recording else eng.layout.view(name)
        print(f"  outputs:  {base}/ " + ", ".join(st.outputs))
        print("  params:")
        for k, v in eng.params.select(st.params, name).items():
            print(f"    {k} = {json.dumps(v)}")
        if entry is None:
            print("  never run")
            continue
        print(f"  key:      {entry.get('key')}")
        restored = " (restored from the run-cache)" if entry.get("restored") else ""
        print(f"  ran at:   {entry.get('ran_at')}, wall {_fmt_s(entry.get('wall_time_s'))}, "
              f"peak {entry.get('peak_memory_mb')} MB{restored}")
        total = sum(o["size"] for o in entry["outputs"].values())
        print(f"  files:    {len(entry['outputs'])} ({total / 1e6:.2f} MB)")
        if entry.get("metrics"):
            print("  metrics:")
            for k, v in sorted(entry["metrics"].items()):
                print(f"    {k} = {json.dumps(v)}")
        env = entry.get("env") or {}
        if env:
            print(f"  env:      python {env.get('python')}, torch {env.get('torch')}, numpy "
                  f"{env.get('numpy')}, threads {env.get('threads')}, {env.get('cpu')}")
    return 0


def cmd_verify(args: argparse.Namespace) -> int:
    from .verify import verify

    ok, lines = verify(_layout(args), args.targets, jobs=args.jobs,
                       executor=args.executor, workers=args.workers, keep=args.keep)
    print("\n".join(lines))
    equiv = any(ln.startswith("equiv ") for ln in lines)
    print("verify: outputs differ (see above)" if not ok else
          "verify: every output identical or equivalent on another CPU kind within its "
          "declared tolerances" if equiv else "verify: all outputs identical")
    return 0 if ok else 1


def cmd_diff(args: argparse.Namespace) -> int:
    from .diff import differences, load_other, render
    from .lockfile import read_lock
    from .workspace import Layout, find_root

    layout = Layout.at(find_root(args.workspace))
    mine = read_lock(layout.lock)
    other, other_params, label = load_other(args.other, layout.root)
    profile = mine.get("profile")
    rows = differences(mine, other, other_params, layout.root, profile)
    if other is None and other_params is not None:
        print(f"{label} has no committed lock: comparing params.toml only (profile {profile})")
    if not rows:
        print(f"no params or metrics differ from {label}")
        return 0
    print(render(rows, label))
    return 0


def _size(n: int) -> str:
    return f"{n / 1e6:.1f} MB" if n >= 1e5 else f"{n} bytes"


def cmd_gc(args: argparse.Namespace) -> int:
    from .store import gc
    from .workspace import RunLock

    layout = _layout(args)
    with RunLock(layout):
        s = gc(layout, dry_run=args.dry_run)
    verb = "would remove" if args.dry_run else "removed"
    for n in s.notes:
        print(f"gc: {n}")
    print(f"gc: {verb} {s.entries} cache entries and {s.objects} objects ({_size(s.bytes)}); "
          f"kept every entry a lock, a view or a sweep variant references")
    if s.adopted:
        print(f"gc: {s.adopted} kept entries share the object store ({_size(s.saved)} of "
              f"duplicates freed)")
    return 0


def cmd_push(args: argparse.Namespace) -> int:
    from .store import push

    s = push(_layout(args), args.remote)
    for n in s.notes:
        print(f"push: {n}")
    print(f"push: {s.entries} entries, {s.objects} objects sent ({_size(s.bytes)}), "
          f"{s.skipped} already there (hash-checked)"
          + (f", {s.healed} corrupt on the remote and sent again" if s.healed else ""))
    return 0


def cmd_pull(args: argparse.Namespace) -> int:
    from .store import pull
    from .workspace import RunLock

    eng = _engine(args, lock_defaults=True)
    with RunLock(eng.layout):
        s = pull(eng, args.remote)
    for n in s.notes:
        print(f"pull: {n}")
    print(f"pull: {s.entries} entries, {s.objects} objects fetched ({_size(s.bytes)}); "
          f"`mfm run` restores them")
    return 0


COMMANDS = {"run": cmd_run, "status": cmd_status, "dag": cmd_dag, "show": cmd_show,
            "verify": cmd_verify, "diff": cmd_diff, "gc": cmd_gc, "push": cmd_push,
            "pull": cmd_pull}


def _command_specs() -> dict[str, str]:
    """The workspace's own commands: params.toml ``[mfm] commands = {NAME = "module:function"}``
    (none outside a workspace); the workspace root goes on sys.path so they import."""
    import tomllib

    from .workspace import find_root

    try:
        root = find_root()
        with open(root / "params.toml", "rb") as f:
            specs = tomllib.load(f).get("mfm", {}).get("commands", {})
    except (MFMError, OSError, tomllib.TOMLDecodeError):
        return {}
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    return specs


def _load(spec: str):
    import importlib

    module, _, func = spec.partition(":")
    return getattr(importlib.import_module(module), func)


def _workspace_commands() -> dict[str, str]:
    """The workspace's own commands and their one-line help (for --help)."""
    out = {}
    for name, spec in sorted(_command_specs().items()):
        try:
            doc = _load(spec).__doc__ or ""
        except Exception as e:  # a broken command must not break --help
            doc = f"(cannot load {spec}: {e})"
        out[name] = doc.strip().splitlines()[0] if doc.strip() else spec
    return out


def _extension(name: str):
    """A command the workspace adds (``_command_specs``): the function takes the remaining
    arguments and returns an exit status; the engine itself stays free of domain commands."""
    spec = _command_specs().get(name)
    return _load(spec) if spec else None


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "sweep":
        from .sweep import main as sweep_main

        return sweep_main(argv[1:])
    if argv and argv[0] not in COMMANDS and not argv[0].startswith("-"):
        ext = _extension(argv[0])
        if ext is not None:
            return int(ext(argv[1:]) or 0)
    if not argv or argv[0] in ("-h", "--help"):
        _parser().print_help()
        ws = _workspace_commands()
        if ws:
            print("\nthis workspace's own commands (params.toml [mfm] commands):")
            for name, doc in ws.items():
                print(f"  {name:<10}{doc}")
        return 0 if argv else 2
    args = _parser().parse_args(argv)
    try:
        return COMMANDS[args.cmd](args)
    except MFMError as e:
        print(f"mfm: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        signum = getattr(e, "signum", 2)
        print(f"mfm: stopped by signal {signum}; nothing of the stages that were running was "
              f"kept", file=sys.stderr)
        return 128 + signum
    except OSError as e:
        import errno

        if e.errno not in (errno.EROFS, errno.EACCES, errno.EPERM, errno.ENOSPC):
            raise
        hint = "; free space on that disk and rerun" if e.errno == errno.ENOSPC else ""
        print(f"mfm: {e.filename or 'a write in the workspace'}: {e.strerror}{hint}",
              file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
