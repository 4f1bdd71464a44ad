"""The report's model: sections of tables, figures and text, every number beside the
published one (``compare``), and the readers the chapters share."""

from __future__ import annotations

import json
import math
from pathlib import Path

from pipeline import MFMError

# the latest `make bench` results, where they exist (the pipeline itself times nothing)
BENCH = {"hmm": "benchmarks/results/bench_hmm.json", "cnn": "benchmarks/results/bench_cnn.json"}
NOT_TIMED = "not measured here: run `make bench` (timing is machine-dependent)"


class Report:
    """Rows of comparison tables, the figures, and every number, in one place."""

    def __init__(self) -> None:
        self.sections: list[tuple[str, list]] = []   # (title, [("table", T) | ("text", s) ...])
        self.numbers: dict = {}

    def section(self, title: str) -> list:
        body: list = []
        self.sections.append((title, body))
        return body


class Table:
    def __init__(self, key: str, caption: str, columns: list[str]):
        self.key, self.caption, self.columns = key, caption, columns
        self.rows: list[list] = []

    def add(self, *cells) -> None:
        self.rows.append(list(cells))


def fmt(x, digits: int = 2, pct: bool = False) -> str:
    if x is None:
        return "-"
    if isinstance(x, str):
        return x
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, float) and not math.isfinite(x):
        return "-"
    return f"{100 * x:.{max(0, digits - 1)}f}%" if pct else f"{x:.{digits}f}"


def compare(report: Report, table: Table, group: str, name: str, ours, published,
            reading: str = "", pct: bool = False, digits: int = 2, unit: str = "") -> None:
    """A row ours | published | difference | reading, and its numbers."""
    diff = None
    if isinstance(ours, int | float) and isinstance(published, int | float) and not (
            isinstance(ours, bool)) and math.isfinite(float(ours)) and math.isfinite(
            float(published)):
        diff = float(ours) - float(published)
    table.add(name, fmt(ours, digits, pct), fmt(published, digits, pct),
              fmt(diff, digits, pct) if diff is not None else "-", reading)
    report.numbers.setdefault(group, {})[name] = {
        "ours": ours if not isinstance(ours, float) or math.isfinite(ours) else None,
        "published": published if not isinstance(published, float) or math.isfinite(
            published) else None, "difference": diff, "unit": unit or ("fraction" if pct else ""),
        "reading": reading}


def read_table(path: Path) -> dict:
    from stages.tactile.steps.io import read_table

    return read_table(path)


def bench(ctx, name: str, keys: tuple[str, ...], what: str):
    """(seconds, reading) from the latest `make bench` result of ``name``, or (a note, the
    benchmark to run) where there is none: a latency belongs to a CPU, so it is named."""
    path = Path(ctx.deps[BENCH[name]])
    if not path.is_file():
        return NOT_TIMED, f"benchmarks/bench_{name}.py"
    try:
        doc = json.loads(path.read_text())
        value = doc
        for k in keys:
            value = value[k]
        seconds = float(value) / 1000.0
    except (ValueError, KeyError, TypeError) as e:
        raise MFMError(f"report: {BENCH[name]}: expected bench_{name}'s JSON with "
                       f"{'.'.join(keys)} (ms); rerun make bench ({e})") from None
    return seconds, f"{what}; `make bench` on {doc.get('cpu', 'an unnamed CPU')}"


def read_json(path: Path):
    return json.loads(path.read_text())
