"""Fingertip skin in the contact plane: an elastic tangential spring with Coulomb stick/slip.

PyBullet's friction direction is biased for sliding at arbitrary angles (the cone-friction
pitfall of docs/sources.md, PyBullet), so the solver carries only the normal contact and this
model carries everything tangential. The skin sticks to the object at an anchor point; the
fingertip core moving away from it stretches the skin by ``shift = core - anchor`` and the skin
pulls back with ``-k * shift - c * d(shift)/dt``. When the elastic force exceeds the static limit
``mu_s * N`` the skin slips: the anchor is dragged so the stretch stays at the kinetic limit
``mu_k * N / k``. Vectors are 2-D, in the contact plane, in metres and newtons. Pure Python on
two floats: it runs at the physics rate for two fingertips.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class SkinParams:
    stiffness: float = 1500.0      # N/m, tangential, per fingertip
    damping: float = 6.0           # N s/m
    mu_static: float = 1.0         # silicone skin on sanded polycarbonate
    mu_kinetic: float = 0.8


class SkinContact:
    """Tangential state of one fingertip on a flat surface."""

    def __init__(self, params: SkinParams | None = None):
        self.p = params or SkinParams()
        self.anchor: tuple[float, float] | None = None
        self.shift = (0.0, 0.0)
        self.slipping = False
        self.slip_speed = 0.0

    def release(self) -> None:
        self.anchor = None
        self.shift = (0.0, 0.0)
        self.slipping = False
        self.slip_speed = 0.0

    def step(self, core: tuple[float, float], normal_force: float, dt: float
             ) -> tuple[float, float]:
        """Advance by ``dt`` with the core at ``core``; return the force on the fingertip."""
        p = self.p
        if normal_force <= 0.0:
            self.release()
            return (0.0, 0.0)
        if self.anchor is None:
            self.anchor = core
        old = self.shift
        sx, sy = core[0] - self.anchor[0], core[1] - self.anchor[1]
        stretch = math.hypot(sx, sy)
        self.slipping = p.stiffness * stretch > p.mu_static * normal_force
        self.slip_speed = 0.0
        if self.slipping:
            limit = p.mu_kinetic * normal_force / p.stiffness
            scale = limit / stretch
            nsx, nsy = sx * scale, sy * scale
            ax, ay = core[0] - nsx, core[1] - nsy
            self.slip_speed = math.hypot(ax - self.anchor[0], ay - self.anchor[1]) / dt
            self.anchor = (ax, ay)
            sx, sy = nsx, nsy
        self.shift = (sx, sy)
        vx, vy = (sx - old[0]) / dt, (sy - old[1]) / dt
        fx = -p.stiffness * sx - p.damping * vx
        fy = -p.stiffness * sy - p.damping * vy
        return (fx, fy)
