"""What the engine decides about a stage and what became of it: plain records, no behaviour.

A leaf module: every layer of the engine (runner, scheduler, store, verify, sweep, cli) speaks
in these types, and this module imports nothing of the engine. ``State`` and ``Result`` are
``str`` enums, so they print as the words a user reads and compare equal to them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any


class State(StrEnum):
    """What a stage needs, decided before anything runs."""

    UP_TO_DATE = "up to date"   # its view and its lock entry are this key's
    FROZEN = "frozen"           # a recording stage's raw data, kept as they are
    RESTORE = "restore"         # this key's outputs are in the run-cache
    RUN = "run"                 # it must run
    BLOCKED = "blocked"         # an input is not known yet (status: stale upstream)


class Result(StrEnum):
    """What happened to a stage in a run (or, in a dry run, would)."""

    RAN = "ran"
    RESTORED = "restored"
    UP_TO_DATE = "up to date"
    FROZEN = "frozen"
    FAILED = "failed"
    SKIPPED = "skipped"
    WOULD_RUN = "would run"
    WOULD_RESTORE = "would restore"


@dataclass(slots=True)
class Decision:
    """A stage's state, why, and what is known of its outputs at decision time: the key, the
    key's parts, the outputs' hash (up to date: the lock's; restore: the run-cache entry's
    manifest; frozen: the raw files'; None when it must run) and the folder its dependents
    read (None for a recording stage that must run)."""

    name: str
    state: State
    reasons: list[str] = field(default_factory=list)
    key: str | None = None
    parts: dict[str, Any] = field(default_factory=dict)
    outputs_hash: str | None = None
    input_dir: Path | None = None


@dataclass(slots=True)
class Outcome:
    name: str
    result: Result
    wall_s: float = 0.0
    peak_mb: float | None = None
    detail: str = ""


@dataclass(slots=True)
class RunReport:
    outcomes: list[Outcome]
    failed: list[str]
    wall_s: float

    @property
    def ok(self) -> bool:
        return not self.failed
