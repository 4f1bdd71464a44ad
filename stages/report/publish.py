"""``mfm publish``: copy the built report (artifacts/report/) into the repository's reports/.

Only a paper-profile report is published unless ``--allow-smoke`` is given: reports/ is what the
repository shows as its current results. reports/README.md is kept; everything else in
reports/ is replaced, so no figure of an older report lingers. The new report is written beside
reports/ and swapped in whole: a signal or a full disk leaves the old one as it was.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import sys
from pathlib import Path

ITEMS = ("index.md", "index.html", "numbers.json", "figures", "tables")
#: the stage times of the rebuild whose report this is: params.toml's [mfm] times names it, so a
#: fresh clone's `mfm run` and `mfm dag --critical-path` have them (pipeline/plan.py)
TIMES = "stage-times.json"


def main(argv: list[str] | None = None) -> int:
    """``mfm publish``: copy a paper-profile report into the repository's reports/."""
    ap = argparse.ArgumentParser(prog="mfm publish", description=__doc__.splitlines()[0])
    ap.add_argument("--source", default="artifacts/report", help="the report stage's output")
    ap.add_argument("--dest", default="reports", help="where the repository keeps its report")
    ap.add_argument("--allow-smoke", action="store_true",
                    help="publish a report of another profile than paper")
    args = ap.parse_args(argv)
    src, dest = Path(args.source), Path(args.dest)
    numbers = src / "numbers.json"
    if not numbers.exists():
        print(f"mfm publish: {numbers} not found; run `mfm run report` first", file=sys.stderr)
        return 2
    profile = json.loads(numbers.read_text()).get("provenance", {}).get("profile")
    if profile != "paper" and not args.allow_smoke:
        print(f"mfm publish: the report in {src} was built from the {profile!r} profile; "
              f"reports/ holds the paper profile's (use --allow-smoke to publish it anyway)",
              file=sys.stderr)
        return 2
    missing = [i for i in ITEMS if not (src / i).exists()]
    if missing:
        print(f"mfm publish: {src} lacks {', '.join(missing)}", file=sys.stderr)
        return 2
    from pipeline.workspace import alive, make_writable_and_remove, stop_on_signals, swap_in

    # written beside reports/ and swapped in whole: a Ctrl-C or SIGTERM during the copy leaves
    # the old report as it was, never half of the new one
    new = dest.with_name(f".{dest.name}.new-{os.getpid()}")
    for stale in dest.parent.glob(f".{dest.name}.*-*"):    # a publish killed with SIGKILL
        pid = stale.name.rsplit("-", 1)[-1]
        if pid.isdigit() and not alive(int(pid)):
            make_writable_and_remove(stale)
    try:
        with stop_on_signals():
            make_writable_and_remove(new)
            new.mkdir(parents=True)
            if (dest / "README.md").is_file():
                shutil.copyfile(dest / "README.md", new / "README.md")
            for item in ITEMS:
                s = src / item
                (shutil.copytree if s.is_dir() else shutil.copyfile)(s.resolve(), new / item)
            timed = _write_times(src, new / TIMES, json.loads(numbers.read_text()))
            swap_in(new, dest)
    except KeyboardInterrupt as e:          # Ctrl-C, or SIGTERM/SIGHUP (pipeline.workspace)
        make_writable_and_remove(new)
        signum = getattr(e, "signum", signal.SIGINT)
        state = ("the new report is in place, whole" if (dest / "numbers.json").exists()
                 and not new.exists() and _same(src / "numbers.json", dest / "numbers.json")
                 else f"{dest}/ is as it was")
        print(f"mfm publish: stopped by signal {signum}; {state}", file=sys.stderr)
        return 128 + signum
    except OSError as e:
        make_writable_and_remove(new)
        print(f"mfm publish: {e.filename or dest}: {e.strerror or e}; {dest}/ is as it was",
              file=sys.stderr)
        return 2
    print(f"mfm publish: {profile} report copied to {dest}/ "
          f"({len(list((dest / 'figures').glob('*.png')))} figures"
          + (f", {timed} stages' times in {TIMES}" if timed else f"; no lock beside {src}: no "
             f"{TIMES}") + ")")
    return 0


def _write_times(src: Path, path: Path, numbers: dict) -> int:
    """The times file of the rebuild whose report ``src`` is: from the lock of its workspace
    (beside the report's view), the report's profile, with the commit its provenance names and
    the CPU the stages ran on. The number of stages written (0: no lock, nothing written)."""
    from pipeline.lockfile import read_lock
    from pipeline.plan import times_doc

    lock_path = src.parent / "mfm.lock"
    if not lock_path.is_file():
        return 0
    lock = read_lock(lock_path)
    prov = numbers.get("provenance", {})
    envs = {(e.get("env") or {}).get("cpu") for e in lock.get("stages", {}).values()}
    envs.discard(None)
    note = {"commit": prov.get("code_version"),
            "cpu": (envs.pop() if len(envs) == 1 else
                    "mixed: " + ", ".join(sorted(envs)) if envs else None)}
    doc = times_doc(lock, prov.get("profile"), note)
    path.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
    return len(doc["stages"])


def _same(a: Path, b: Path) -> bool:
    try:
        return a.read_bytes() == b.read_bytes()
    except OSError:
        return False
