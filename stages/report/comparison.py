"""Recorded comparison runs: another paper run's figures beside this report's run and the
published numbers (issue 35: Chapters 2-3 with the BioTac model's non-idealities on).

A second paper run in every `make repro` would double it, so a comparison run is recorded once,
from its finished workspace, into ``comparisons/NAME.json`` (committed; a report dep, so the
report rebuilds when one is added or changed):

    python -m stages.report.comparison record WORKSPACE NAME --title "..." [--note "..."]

It keeps what identifies the run (profile, the params it overrode, its CPU, the date of its
evaluation, the command that reruns it) and the metrics of the stages ``FIGURES`` reads,
nothing else. The report shows each file as one table: every figure of ``FIGURES`` for this
report's own run, the recorded run and the dissertation. A file that is not such a record is
an error naming the file and the key.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from stages.report.model import Report, Table, fmt

FOLDER = "comparisons"

#: (label, stage, metric path, published: (dissertation.toml table, key, index) or None, kind)
#: kind: "pct" a fraction shown in %, "deg" degrees, "int" a count
FIGURES: list[tuple[str, str, tuple, tuple | None, str]] = [
    ("HMM error rate at 500 ms (Chapter 2)", "tactile.hmm@ch2", ("error_rate_500ms",), None,
     "pct"),
    ("HMM worst sector at 500 ms", "tactile.hmm@ch2", ("sector_error_rate_max",),
     ("ch2", "sector8_error_500ms", None), "pct"),
    ("ch3 trials kept", "tactile.trials@ch3", ("trials",), ("ch3_counts", "trials_recorded", None),
     "int"),
    *[(f"Table 3.1 average error rate at {u} deg", "tactile.evaluate@ch3",
       ("table_3_1_average", f"u{u}"), ("table_3_1", "average", i), "pct")
      for i, u in enumerate((5, 10, 15))],
    ("CNN median angular error", "tactile.evaluate@ch3", ("median_error_deg",),
     ("ch3", "median_error_deg", None), "deg"),
    ("linear baseline: Table 3.1 average at 5 deg", "tactile.evaluate@ch3",
     ("linear_table_3_1_average", "u5"), None, "pct"),
    ("linear baseline: median angular error", "tactile.evaluate@ch3",
     ("linear_median_error_deg",), None, "deg"),
    *[(f"Table 3.2 average MVE uncertainty at {c} %", "tactile.evaluate@ch3",
       ("table_3_2_average", f"c{c}"), ("table_3_2", "average", i), "deg")
      for i, c in enumerate((80, 90, 95, 99))],
    ("Table 3.2: coverage of the 90 % interval", "tactile.evaluate@ch3",
     ("table_3_2_average", "coverage90"), None, "pct"),
]
STAGES = sorted({f[1] for f in FIGURES})
REQUIRED = {"title": str, "profile": str, "overrides": dict, "cpu": str, "date": str,
            "command": str, "metrics": dict}


class ComparisonError(ValueError):
    named_error = True   # a bad input the message names (the engine prints it, no traceback)


def _dig(metrics: dict, path: tuple):
    v = metrics
    for k in path:
        if not isinstance(v, dict) or k not in v:
            return None
        v = v[k]
    return v if isinstance(v, int | float) and not isinstance(v, bool) else None


def _cell(v, kind: str) -> str:
    if v is None:
        return "-"
    return {"pct": lambda: fmt(float(v), 2, pct=True), "deg": lambda: f"{float(v):.2f} deg",
            "int": lambda: f"{int(v):,}"}[kind]()


def load(path: Path) -> dict:
    """A comparison record, checked: every required key of its type, metrics per stage."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ComparisonError(f"{path}: not a readable JSON comparison record ({e})") from None
    if not isinstance(doc, dict):
        raise ComparisonError(f"{path}: expected a JSON object (a comparison record)")
    for k, typ in REQUIRED.items():
        if not isinstance(doc.get(k), typ):
            raise ComparisonError(f"{path}: key {k!r} is {doc.get(k)!r}: expected a "
                                  f"{typ.__name__} (record it with `python -m "
                                  f"stages.report.comparison record`)")
    for stage, m in doc["metrics"].items():
        if not isinstance(m, dict):
            raise ComparisonError(f"{path}: metrics of {stage} is {m!r}: expected an object")
    if doc["profile"] != "paper":
        raise ComparisonError(f"{path}: a {doc['profile']!r} run; a comparison is a paper run "
                              f"(the report compares it with its own paper run)")
    return doc


def comparisons(ctx, rep: Report, pub: dict, ours: dict[str, dict]) -> None:
    """One table per recorded run in comparisons/ (none: no section)."""
    folder = Path(ctx.deps.get(FOLDER, ctx.root / FOLDER))
    files = sorted(folder.glob("*.json")) if folder.is_dir() else []
    if not files:
        return
    body = rep.section("Recorded comparison runs (comparisons/)")
    for path in files:
        doc = load(path)
        name = path.stem
        sets = ", ".join(f"{k} = {v}" for k, v in sorted(doc["overrides"].items())
                         if "checkpoint" not in k) or "no params changed"
        t = Table(f"comparison_{name}", f"{doc['title']}: this report's run beside the recorded "
                  f"paper run ({sets}; {doc['cpu']}, {doc['date']}) and the dissertation",
                  ["figure", "this report", "recorded run", "published"])
        nums = {}
        for label, stage, path_, p, kind in FIGURES:
            a, b = _dig(ours.get(stage, {}), path_), _dig(doc["metrics"].get(stage, {}), path_)
            pv = None
            if p is not None:
                v = pub.get(p[0], {}).get(p[1])
                pv = v[p[2]] if p[2] is not None and isinstance(v, list) else v
            t.add(label, _cell(a, kind), _cell(b, kind), _cell(pv, kind))
            nums[label] = {"ours": a, "recorded": b, "published": pv}
        if (a := _dig(ours.get("tactile.evaluate@ch3", {}), ("median_error_deg",))) is not None:
            lin = _dig(ours["tactile.evaluate@ch3"], ("linear_median_error_deg",))
            rm = doc["metrics"].get("tactile.evaluate@ch3", {})
            b, blin = _dig(rm, ("median_error_deg",)), _dig(rm, ("linear_median_error_deg",))
            gap_a = None if lin is None else lin - a
            gap_b = None if b is None or blin is None else blin - b
            t.add("linear baseline's gap to the CNN's median", _cell(gap_a, "deg"),
                  _cell(gap_b, "deg"), "-")
            nums["linear gap"] = {"ours": gap_a, "recorded": gap_b, "published": None}
        body.append(("table", t))
        body.append(("text", f"{doc['title']}: rerun with `{doc['command']}`."
                     + (f" {doc['note']}" if isinstance(doc.get("note"), str) else "")))
        rep.numbers.setdefault("comparisons", {})[name] = nums


def record(workspace: Path, name: str, title: str, note: str | None) -> Path:
    """comparisons/NAME.json from a finished paper workspace's lock."""
    lock_path = workspace / "artifacts" / "mfm.lock"
    try:
        lock = json.loads(lock_path.read_text())
    except (OSError, ValueError) as e:
        raise ComparisonError(f"{lock_path}: no readable lock ({e})") from None
    stages = lock.get("stages", {})
    missing = [s for s in STAGES if s not in stages]
    if missing:
        raise ComparisonError(f"{lock_path}: no record of {', '.join(missing)}: run "
                              f"`mfm run {' '.join(missing)} --profile paper` there first")
    ev = stages["tactile.evaluate@ch3"]
    # the params it changed; a path (the benchmark checkpoint) belongs to that machine
    overrides = {k: v for k, v in sorted((lock.get("overrides") or {}).items())
                 if not (isinstance(v, str) and (v.startswith("/") or v.startswith("~")))}
    doc = {"title": title, "profile": lock.get("profile"), "overrides": overrides,
           "cpu": str((ev.get("env") or {}).get("cpu") or "unknown"),
           "date": str(ev.get("ran_at") or "unknown")[:10],
           "command": " ".join(["mfm run", *STAGES, "--profile", str(lock.get("profile")),
                                *(f"--set {k}={json.dumps(v)}" for k, v in overrides.items())]),
           "metrics": {s: stages[s].get("metrics", {}) for s in STAGES}}
    if note:
        doc["note"] = note
    out = Path(FOLDER) / f"{name}.json"
    out.parent.mkdir(exist_ok=True)
    load_check = out.with_name(f".{name}.json.tmp")
    load_check.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
    load(load_check)
    load_check.replace(out)
    return out


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m stages.report.comparison",
                                 description="record a paper run for the report's comparisons")
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record", help="comparisons/NAME.json from a finished paper workspace")
    r.add_argument("workspace", type=Path)
    r.add_argument("name")
    r.add_argument("--title", required=True)
    r.add_argument("--note", default=None)
    args = ap.parse_args(argv)
    try:
        out = record(args.workspace, args.name, args.title, args.note)
    except ComparisonError as e:
        print(f"comparison: {e}", file=sys.stderr)
        return 2
    print(f"recorded {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
