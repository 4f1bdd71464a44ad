"""The fingertip skin's tangential spring and Coulomb stick/slip, against the analytic model."""

import math

import pytest

from stages.tactile.sim.skin import SkinContact, SkinParams

NO_DAMP = SkinParams(stiffness=1500.0, damping=0.0, mu_static=1.0, mu_kinetic=0.8)


def test_stick_is_a_linear_spring():
    s = SkinContact(NO_DAMP)
    s.step((0.0, 0.0), 5.0, 0.002)
    fx, fy = s.step((0.001, -0.002), 5.0, 0.002)
    assert not s.slipping
    assert fx == pytest.approx(-1.5) and fy == pytest.approx(3.0)


@pytest.mark.parametrize("deg", range(0, 360, 10))
def test_slip_force_opposes_motion_at_every_angle(deg):
    """The friction direction has no bias toward any axis (PyBullet's cone friction does)."""
    s = SkinContact(NO_DAMP)
    a = math.radians(deg)
    s.step((0.0, 0.0), 6.0, 0.002)
    for k in range(1, 400):
        fx, fy = s.step((k * 1e-4 * math.cos(a), k * 1e-4 * math.sin(a)), 6.0, 0.002)
    direction = math.degrees(math.atan2(-fy, -fx)) % 360
    assert min(abs(direction - deg), 360 - abs(direction - deg)) < 1e-6
    # stick-slip: the force stays between the kinetic and the static limit
    assert 0.8 * 6.0 - 1e-9 <= math.hypot(fx, fy) <= 1.0 * 6.0 + 1e-9


def test_lifting_off_releases_the_skin():
    s = SkinContact(NO_DAMP)
    s.step((0.0, 0.0), 5.0, 0.002)
    s.step((0.001, 0.0), 5.0, 0.002)
    assert s.step((0.001, 0.0), 0.0, 0.002) == (0.0, 0.0)
    assert s.step((0.003, 0.0), 5.0, 0.002) == (0.0, 0.0)  # sticks anew where it lands
