"""The data-collection protocols of Chapters 2 and 3 as lists of trials, in randomized order.

ch3 (3.3.1): 36 angles x 3 speeds (2, 4, 6 cm/s) x 8 replicates per session, 3 sessions,
20 mm perturbations, grip force anywhere in 5-10 N, 30 degree contact angle.
ch2 (2.2): 36 angles x 2 speeds (2, 4 cm/s) x 2 grip levels x 3 replicates per session,
5 sessions, 15 mm perturbations, 50 degree contact angle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stages.tactile.sim.testbed import TrialSpec


@dataclass
class Protocol:
    name: str
    sessions: int
    replicates: int
    angle_step_deg: float
    speeds: list[float]
    distance: float
    contact_angle_deg: float
    grip_levels: dict[str, float | None]  # name -> force (N); None: uniform in grip_range
    grip_range: tuple[float, float]
    baseline_jitter_s: float = 0.3

    @classmethod
    def from_params(cls, name: str, t: dict) -> Protocol:
        """From the ``tactile.protocol.<name>`` params table (keys without the prefix)."""
        levels = {lvl: (None if lvl == "range" else float(t[f"grip_force_{lvl}"]))
                  for lvl in t["grip_levels"]}
        return cls(
            name=name, sessions=int(t["sessions"]), replicates=int(t["replicates"]),
            angle_step_deg=float(t["angle_step_deg"]), speeds=[float(s) for s in t["speeds"]],
            distance=float(t["distance"]), contact_angle_deg=float(t["contact_angle_deg"]),
            grip_levels=levels,
            grip_range=tuple(float(v) for v in t.get("grip_force_range", (0.0, 0.0))),
            baseline_jitter_s=float(t["baseline_jitter_s"]),
        )

    @property
    def angles(self) -> list[float]:
        n = int(round(360.0 / self.angle_step_deg))
        return [math.radians(i * self.angle_step_deg) for i in range(n)]

    @property
    def trials_per_session(self) -> int:
        return len(self.angles) * len(self.speeds) * len(self.grip_levels) * self.replicates

    def session_trials(self, session: int, rng: np.random.Generator) -> list[TrialSpec]:
        """Every case of one session, each replicate once, in a random order."""
        cases = [(a, s, lvl, r) for r in range(self.replicates) for lvl in self.grip_levels
                 for s in self.speeds for a in self.angles]
        order = rng.permutation(len(cases))
        trials = []
        for tid, k in enumerate(order):
            angle, speed, level, rep = cases[int(k)]
            force = self.grip_levels[level]
            if force is None:
                force = float(rng.uniform(*self.grip_range))
            trials.append(TrialSpec(
                trial_id=tid, session=session, replicate=rep, angle=angle, speed=speed,
                distance=self.distance, grip_force=force, grip_level=level,
                seed=int(rng.integers(2**63)),
                baseline_extra=float(rng.uniform(0.0, self.baseline_jitter_s)),
            ))
        return trials
