"""``mfm ingest SRC... --map MAP.toml``: a lab's recordings -> data_raw/ (docs/ingest.md).

Each SRC (a ROS 1 .bag, a ROS 2 bag folder, or a folder of tables) becomes one raw log:
``data_raw/tactile/<protocol>/session-NN.mcap`` (perturbation sessions, numbered from the
mapping's ``first_session`` in the order given) or ``data_raw/tactile/presses/<name>.mcap``.
Nothing is written until every SRC has been read, checked, written to a temporary file and
read back; an existing raw log is never overwritten.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

from stages.ingest.mapping import IngestError, load_mapping


def outputs(m, srcs: list[Path], raw: Path) -> list[Path]:
    if m.experiment == "perturbation":
        return [raw / "tactile" / m.protocol / f"session-{m.first_session + k:02d}.mcap"
                for k in range(len(srcs))]
    if m.name and len(srcs) > 1:
        raise IngestError(m.path, "name = ... names one output; ingest one SRC at a time or "
                                  "drop it (each output is named after its source)")
    names = [m.name or (s.stem if s.suffix in (".bag", ".db3", ".mcap") else s.name)
             for s in srcs]
    if len(set(names)) != len(names):
        raise IngestError(m.path, f"two sources would write the same output ({names})")
    return [raw / "tactile" / "presses" / f"{n}.mcap" for n in names]


def convert(job: tuple[Path, Path, int, Path]) -> dict:
    """Read, check, write and read back one source into ``out`` (a worker's job)."""
    from stages.ingest.sources import read_bag, read_tables
    from stages.ingest.write import check, read_back, write_presses, write_session

    src, mapping, session, out = job
    m = load_mapping(mapping)
    rec = read_bag(src, m) if m.kind == "bag" else read_tables(src, m)
    warnings = check(rec, m)
    info = (write_session(rec, m, session, out) if m.experiment == "perturbation"
            else write_presses(rec, m, out))
    warnings += info.pop("warning_list", [])
    return {**info, "warning_list": warnings, "trial_warnings": read_back(out, m)}


def ingest(srcs: list[Path], mapping: Path, raw: Path, tmp_root: Path, dry_run: bool = False,
           say=print, workers: int | None = None) -> list[dict]:
    """Convert every source (over ``workers`` processes: they are independent) and move them
    into ``raw`` together, or none of them."""
    import os
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    from stages.ingest.write import commit

    m = load_mapping(mapping)
    if not srcs:
        raise IngestError(mapping, "no source given (mfm ingest SRC... --map MAP.toml)")
    for s in srcs:
        if not s.exists():
            raise IngestError(s, "does not exist")
    finals = outputs(m, srcs, raw)
    exists = [f for f in finals if f.exists()]
    if exists and not dry_run:
        raise IngestError(exists[0], "exists already (raw data are never overwritten; move it "
                                     "away or ingest under another session number / name)")
    tmp_root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix="ingest-", dir=tmp_root))
    jobs = [(src, mapping, m.first_session + k, tmp / final.name)
            for k, (src, final) in enumerate(zip(srcs, finals, strict=True))]
    n = min(len(jobs), workers or os.cpu_count() or 1)
    results = []
    try:
        if n > 1:
            with ProcessPoolExecutor(n, mp_context=get_context("fork")) as pool:
                done = list(pool.map(convert, jobs))
        else:
            done = [convert(j) for j in jobs]
        for src, final, info in zip(srcs, finals, done, strict=True):
            general, trial = info.pop("warning_list"), info.pop("trial_warnings")
            for w in general:
                say(f"mfm ingest: warning: {w}")
            for w in trial:
                say(f"mfm ingest: warning: {src.name}: {w} (tactile.trials will fail or "
                    f"quarantine it, as tactile.trials.on_bad_trial says)")
            warnings = general + trial
            rel = final.relative_to(raw.parent) if final.is_relative_to(raw.parent) else final
            results.append({"source": str(src), "output": str(rel), **info,
                            "warnings": len(warnings), "warning_texts": warnings,
                            "exists": final in exists})
        if not dry_run:
            commit([(j[3], final) for j, final in zip(jobs, finals, strict=True)])
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return results


def main(argv: list[str]) -> int:
    """``mfm ingest SRC... --map MAP.toml``: a lab's ROS 1/ROS 2 bags or tables -> data_raw/."""
    ap = argparse.ArgumentParser(prog="mfm ingest", description=__doc__.splitlines()[0])
    ap.add_argument("sources", nargs="+", type=Path, metavar="SRC",
                    help="a ROS 1 .bag, a ROS 2 bag folder, or a folder of tables")
    ap.add_argument("--map", required=True, type=Path, help="the mapping file (TOML)")
    ap.add_argument("-C", "--workspace", type=Path, default=None)
    ap.add_argument("--dry-run", action="store_true",
                    help="read, check and convert, but write nothing into data_raw/")
    ap.add_argument("-j", "--workers", type=int, default=None,
                    help="sources converted at once (default: the CPU count)")
    args = ap.parse_args(argv)
    from pipeline import MFMError
    from pipeline.workspace import Layout, find_root, stop_on_signals

    try:
        layout = Layout.at(find_root(args.workspace))
        with stop_on_signals():
            res = ingest(args.sources, args.map, layout.raw, layout.tmp, dry_run=args.dry_run,
                         workers=args.workers)
    except (IngestError, MFMError) as e:
        print(f"mfm ingest: {e}\nnothing was written to data_raw/", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:          # Ctrl-C, SIGTERM, SIGHUP: its temporary files go
        signum = getattr(e, "signum", 2)
        print(f"mfm ingest: stopped by signal {signum}; nothing was written to data_raw/",
              file=sys.stderr)
        return 128 + signum
    for r in res:
        what = (f"{r['trials']} trials" if "trials" in r else
                f"{r['contacts']} contact{'s' if r['contacts'] != 1 else ''} ({r['tared']} with "
                f"a no-contact window)")
        print(f"{r['source']} -> {r['output']}: {r['frames']} frames, {what}"
              + (f", {r['warnings']} warnings" if r["warnings"] else "")
              + (" (exists already: without --dry-run this output would be refused, raw data "
                 "are never overwritten)" if r["exists"] else ""))
    if args.dry_run:
        print("dry run: nothing written")
    return 0
