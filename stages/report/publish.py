"""``mfm publish``: copy the built report (artifacts/report/) into the repository's reports/.

Only a paper-profile report is published unless ``--allow-smoke`` is given: reports/ is what the
repository shows as its current results. reports/README.md is kept; everything else in
reports/ is replaced, so no figure of an older report lingers.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

ITEMS = ("index.md", "index.html", "numbers.json", "figures", "tables")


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
    dest.mkdir(exist_ok=True)
    for old in dest.iterdir():
        if old.name != "README.md":
            shutil.rmtree(old) if old.is_dir() and not old.is_symlink() else old.unlink()
    for item in ITEMS:
        s = src / item
        (shutil.copytree if s.is_dir() else shutil.copyfile)(s.resolve(), dest / item)
    print(f"mfm publish: {profile} report copied to {dest}/ "
          f"({len(list((dest / 'figures').glob('*.png')))} figures)")
    return 0
