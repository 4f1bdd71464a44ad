"""A run's plan from the lock's recorded stage times: each stage's priority for the scheduler,
the critical path, the total work, and the wall time predicted at N cores
(``mfm dag --critical-path``).

A stage's cost is what its last run recorded: its work (``work_s``, its seconds outside its
maps plus the seconds of every map item, as each took in its worker; the wall time in a lock
from before the engine recorded work) and how many cores it can use (``map_items``, its
largest map's item count; 1 without a map). On p cores a stage of work
W and k items takes ``ceil(k / p) * W / k``: the items are taken as equal.

The prediction replays the scheduler (pipeline/scheduler.py, pipeline/jobserver.py) on those
costs: a stage starts when its inputs are done and a token is free, ready stages by priority
(the longest recorded path from the stage to the end of the run, then the topological order),
a map's further items on tokens no ready stage took, and a token back as soon as nothing of
the stage runs on it. What it leaves out: the seconds the engine itself spends deciding,
hashing and storing (not timed: in the rebuild of 2026-12-24 the prediction was 0.5 % short of
the measured run), and contention for memory bandwidth.

A stage the lock has no time for (a fresh clone has no lock at all) takes its time from the
times file ``[mfm] times`` names in params.toml, when that file was written for the same
profile: the stage times of the last published rebuild (``mfm publish`` writes it from the
lock of the workspace it publishes; ``times_doc``). So a rebuild from nothing is ordered by what
the stages cost, not by how many stages a chain has, and `mfm dag --critical-path --all`
predicts it before anything ran. The file's absolute times are those of the machine it names;
the order they give holds on any.

This module decides when things run, never what they compute.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from typing import Any

from .errors import MFMError
from .registry import Stage

TIMES_VERSION = 1


@dataclass(frozen=True)
class Cost:
    work_s: float           # core-seconds
    items: int              # cores it can use at once
    known: bool             # recorded by a run (False: no time in the lock, counted as 0)

    def wall(self, cores: int) -> float:
        return math.ceil(self.items / max(1, cores)) * self.work_s / self.items


def cost_of(entry: dict[str, Any] | None) -> Cost:
    """A stage's cost from its lock entry (no entry or no time: unknown, 0 s)."""
    if not entry or entry.get("wall_time_s") is None:
        return Cost(0.0, 1, False)
    wall = float(entry["wall_time_s"])
    items = max(1, int(entry.get("map_items") or 1))
    work = entry.get("work_s")
    return Cost(float(work) if work is not None else wall, items, True)


def times_doc(lock: dict[str, Any], profile: str, note: dict[str, Any]) -> dict[str, Any]:
    """A times file's content from a lock: each stage of ``profile`` it timed, with the cost
    fields only (no wall clock, no paths; an entry from before the engine recorded work counts
    its wall time as its work, as cost_of does), and ``note`` (what measured them: the commit,
    the CPU) as its provenance."""
    stages = {}
    for name, entry in sorted((lock.get("stages") or {}).items()):
        c = cost_of(entry)
        if entry.get("profile") == profile and c.known:
            stages[name] = {"wall_time_s": entry["wall_time_s"], "work_s": c.work_s,
                            "map_items": int(entry.get("map_items") or 0)}
    return {"version": TIMES_VERSION, "profile": profile, "measured": note, "stages": stages}


def read_times(path, profile: str) -> tuple[dict[str, dict[str, Any]], dict[str, Any]]:
    """(stage -> its cost fields, the file's "measured" note) from a times file written for
    ``profile``; ({}, {}) when there is no such file or it is another profile's. A file that
    is there but is no times file is an error that names it: a typo must not silently
    reorder a run."""
    import json
    from pathlib import Path

    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        return {}, {}
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise MFMError(f"{path}: not a stage-times file ({e}); [mfm] times in params.toml "
                       f"names it (mfm publish writes it)") from None
    stages = doc.get("stages") if isinstance(doc, dict) else None
    if (not isinstance(doc, dict) or doc.get("version") != TIMES_VERSION
            or not isinstance(stages, dict)):
        raise MFMError(f"{path}: not a version-{TIMES_VERSION} stage-times file (expected "
                       f"{{\"version\": {TIMES_VERSION}, \"profile\": ..., \"stages\": {{...}}}}); "
                       f"[mfm] times in params.toml names it (mfm publish writes it)")
    if doc.get("profile") != profile:
        return {}, {}
    out = {}
    for name, e in stages.items():
        ok = isinstance(e, dict) and all(
            isinstance(e.get(k), int | float) and not isinstance(e.get(k), bool)
            and math.isfinite(e[k]) and e[k] >= 0 for k in ("wall_time_s", "work_s"))
        if not ok or not isinstance(e.get("map_items", 0), int):
            raise MFMError(f"{path}: stage {name!r}: expected {{\"wall_time_s\": seconds, "
                           f"\"work_s\": seconds, \"map_items\": count}}, got {e!r}")
        out[name] = e
    note = doc.get("measured") if isinstance(doc.get("measured"), dict) else {}
    return out, note


def _dependents(stages: dict[str, Stage], names: list[str]) -> dict[str, list[str]]:
    """Each stage of ``names`` -> the stages of ``names`` that read it, in order."""
    chosen = set(names)
    below: dict[str, list[str]] = {n: [] for n in names}
    for n in names:
        for u in stages[n].upstream:
            if u in chosen:
                below[u].append(n)
    return below


# a stage no run has timed counts this much in the priorities (not in the work or the wall
# time): with nothing recorded (a rebuild from nothing) the longest chain of stages goes first,
# so the tactile recordings that start the networks' chain do not wait behind the DLO stages;
# beside recorded times it is too small to change an order
UNKNOWN_S = 1e-3


def priorities(stages: dict[str, Stage], names: list[str], costs: dict[str, Cost]
               ) -> dict[str, float]:
    """Each stage's longest path to the end of the run (seconds with every core it can use; an
    untimed stage UNKNOWN_S): the scheduler starts the ready stage with the longest one first."""
    below = _dependents(stages, names)
    level: dict[str, float] = {}
    for n in reversed(names):                  # topological order: dependents first
        c = costs.get(n, Cost(0.0, 1, False))
        own = c.wall(c.items) if c.known else UNKNOWN_S
        level[n] = own + max((level[d] for d in below[n]), default=0.0)
    return level


def critical_path(stages: dict[str, Stage], names: list[str], costs: dict[str, Cost]
                  ) -> list[str]:
    """The chain of stages whose recorded times bound the run however many cores it gets."""
    level = priorities(stages, names, costs)
    chosen = set(names)
    below = _dependents(stages, names)
    roots = [n for n in names if not any(u in chosen for u in stages[n].upstream)]
    if not roots:
        return []
    path = [max(roots, key=lambda n: level[n])]
    while below[path[-1]]:
        path.append(max(below[path[-1]], key=lambda n: level[n]))
    return path


@dataclass
class _Running:
    name: str
    left: int               # items not started
    item_s: float
    running: list[float]    # end times of its items in flight


def simulate(stages: dict[str, Stage], names: list[str], costs: dict[str, Cost], tokens: int
             ) -> tuple[float, dict[str, tuple[float, float]]]:
    """(predicted wall time, {stage: (start, end)}) of running ``names`` on ``tokens`` cores."""
    level = priorities(stages, names, costs)
    order = {n: i for i, n in enumerate(names)}
    chosen = set(names)
    waiting = {n: {u for u in stages[n].upstream if u in chosen} for n in names}
    ready = [(-level[n], order[n], n) for n in names if not waiting[n]]
    heapq.heapify(ready)
    free, now = tokens, 0.0
    running: dict[str, _Running] = {}
    spans: dict[str, tuple[float, float]] = {}
    events: list[tuple[float, int, str]] = []    # (end time, seq, stage) of items in flight
    seq = 0
    below = _dependents(stages, names)

    def start_item(r: _Running) -> None:
        nonlocal seq
        r.left -= 1
        end = now + r.item_s
        r.running.append(end)
        heapq.heappush(events, (end, seq, r.name))
        seq += 1

    while ready or running:
        while ready and free > 0:              # new stages first, as the scheduler reaps first
            _, _, n = heapq.heappop(ready)
            c = costs.get(n, Cost(0.0, 1, False))
            free -= 1
            r = _Running(n, c.items, c.work_s / c.items, [])
            running[n] = r
            spans[n] = (now, now)
            start_item(r)
        for r in sorted(running.values(), key=lambda r: (-level[r.name], order[r.name])):
            while r.left and free > 0:          # then the maps' further items
                free -= 1
                start_item(r)
        end, _, n = heapq.heappop(events)
        now = end
        r = running[n]
        r.running.remove(end)
        if r.left:                              # its token runs the stage's next item
            start_item(r)
        elif r.running:
            free += 1                           # a spare token back
        else:                                   # the stage ends: its own token back
            free += 1
            del running[n]
            spans[n] = (spans[n][0], now)
            for d in below[n]:
                waiting[d].discard(n)
                if not waiting[d] and d not in spans:
                    heapq.heappush(ready, (-level[d], order[d], d))
    return now, spans
