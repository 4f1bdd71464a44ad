"""The run's core budget: one token per core, shared by every stage process and every
``ctx.map`` call of the run (GNU make's jobserver idea, in shared memory).

``mfm run --jobs N`` (default: the CPU count) makes a budget of N tokens. The scheduler takes
one token for each stage process it starts and gets it back when the process ends; a stage in
``ctx.map`` runs its first item on that token and every further item in flight on one more
token it takes from the pool, and gives each back as soon as no item of its own runs on it.
So at most N stage bodies and map items compute at once, whichever stages they belong to, and
a stage whose map has fewer items left than tokens (the fifth fold of five on two cores) leaves
the other core to the next ready stage instead of idling it.

The budget lives in one shared array that the forked stage processes inherit: element 0 the
free tokens, element ``1 + s`` the tokens held by the stage in slot ``s`` (its own and its
map's). The scheduler reclaims a slot's tokens when its process ends, however it ended, so a
killed stage never takes its map's tokens with it. Invariant: free + held == budget.

Memory: the budget bounds the processes that compute, not the ones that wait: a run holds at
most N computing processes (a paper MVE fold worker is about 430 MB) plus the stage processes
waiting on their maps (each holds its inputs, e.g. the paper images, about 300 MB), so a
2-token paper run stays under about 2 GB; give fewer tokens (``--jobs``) where memory is short.

This module decides when things run, never what they compute (not an output-shaping file of
hashing.ENGINE_OUTPUT_FILES).
"""

from __future__ import annotations

import multiprocessing
from typing import Any


class Jobserver:
    """``budget`` tokens, held by slot (one slot per stage process that can run at once)."""

    def __init__(self, budget: int):
        if budget < 1:
            raise ValueError(f"a jobserver needs at least one token, not {budget}")
        self.budget = budget
        self._a: Any = multiprocessing.get_context("fork").Array("i", 1 + budget)
        self._a[0] = budget

    @property
    def free(self) -> int:
        return int(self._a[0])

    def held(self, slot: int) -> int:
        return int(self._a[1 + slot])

    def take(self, slot: int) -> bool:
        """One token for ``slot`` if one is free (never waits)."""
        with self._a.get_lock():
            if self._a[0] <= 0:
                return False
            self._a[0] -= 1
            self._a[1 + slot] += 1
            return True

    def give(self, slot: int, n: int = 1) -> None:
        """``n`` of ``slot``'s tokens back to the pool."""
        with self._a.get_lock():
            n = min(n, self._a[1 + slot])
            self._a[1 + slot] -= n
            self._a[0] += n

    def reclaim(self, slot: int) -> int:
        """Every token ``slot`` still holds back to the pool (its process ended); how many."""
        with self._a.get_lock():
            n = int(self._a[1 + slot])
            self._a[1 + slot] = 0
            self._a[0] += n
            return n


class Tokens:
    """A stage process's view of the budget: its slot's extra tokens for ``ctx.map``."""

    def __init__(self, server: Jobserver | None, slot: int):
        self.server, self.slot = server, slot

    def take(self) -> bool:
        return self.server is None or self.server.take(self.slot)

    def give(self, n: int = 1) -> None:
        if self.server is not None and n > 0:
            self.server.give(self.slot, n)
