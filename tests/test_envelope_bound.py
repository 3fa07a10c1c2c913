"""The envelope's bounds: the capture-point bound along the diagonals of an off-centre CoM, and
the flywheel bound (hidyn.studies.envelope)."""

from __future__ import annotations

import numpy as np
import pytest

from hidyn.errors import ConfigurationError
from hidyn.model.robots import load_robot
from hidyn.studies.envelope import Flywheel, LIPBound, model_bound, root_flywheel

SQUARE = ((0.1, 0.1), (-0.1, 0.1), (-0.1, -0.1), (0.1, -0.1))


@pytest.fixture(scope="module")
def sarcos():
    return load_robot("sarcos-lower-body")


def test_diagonal_bound_is_the_polygon_extent_from_the_com(sarcos):
    # both soles: the box x in [-0.125, 0.125], y in [-0.135, 0.135]; the CoM ~2 cm forward.
    # Forward diagonals leave through the toe edge, backward ones through the outer side edges
    b = model_bound(sarcos, "double")
    x = b.com_xy[0]
    assert 0.0 < x < 0.05 and b.com_xy[1] == pytest.approx(0.0, abs=1e-9)
    assert b.distance(45.0) == pytest.approx((0.125 - x) * np.sqrt(2), abs=1e-6)
    assert b.distance(135.0) == pytest.approx(0.135 * np.sqrt(2), abs=1e-6)
    assert b.distance(0.0) == pytest.approx(0.125 - x, abs=1e-6)
    assert b.distance(180.0) == pytest.approx(0.125 + x, abs=1e-6)
    for d in (45.0, 90.0, 135.0):  # left-right symmetric
        assert b.impulse(d) == pytest.approx(b.impulse(360.0 - d), rel=1e-9)


def test_flywheel_extension_follows_pratt_and_is_bounded_by_the_angle():
    z = 9.81 / 16.0  # omega = 4 1/s
    inertia = ((0.5, 0.0, 0.0), (0.0, 0.8, 0.0), (0.0, 0.0, 0.1))
    fw = Flywheel(inertia, torque=50.0, angle=0.3)
    b = LIPBound(10.0, z, (0.0, 0.0), SQUARE, flywheel=fw)
    # a push along x turns the flywheel about y (I = 0.8), along y about x (I = 0.5)
    assert fw.axis_inertia(0.0) == pytest.approx(0.8) and fw.axis_inertia(90.0) == pytest.approx(0.5)
    t1 = np.sqrt(0.8 * 0.3 / 50.0)
    delta = 50.0 / (10.0 * 9.81) * (1.0 - np.exp(-4.0 * t1)) ** 2
    assert b.flywheel_extension(0.0) == pytest.approx(delta)
    assert b.flywheel_impulse(0.0) == pytest.approx(10.0 * 4.0 * (0.1 + delta))
    assert b.flywheel_impulse(0.0) > b.impulse(0.0)
    # a strong flywheel: the angle limit bounds it, Delta -> I theta / (m z)
    strong = LIPBound(10.0, z, (0.0, 0.0), SQUARE, flywheel=Flywheel(inertia, 1e7, 0.3))
    assert strong.flywheel_extension(0.0) == pytest.approx(0.8 * 0.3 / (10.0 * z), rel=1e-3)
    assert strong.flywheel_extension(0.0) > b.flywheel_extension(0.0)
    assert LIPBound(10.0, z, (0.0, 0.0), SQUARE).flywheel_impulse(0.0) is None
    with pytest.raises(ConfigurationError, match="torque and angle"):
        Flywheel(inertia, torque=0.0, angle=0.3)
    with pytest.raises(ConfigurationError, match=r"\(3, 3\)"):
        Flywheel(((1.0, 0.0),), torque=1.0, angle=0.3)


def test_sarcos_pelvis_is_the_flywheel(sarcos):
    fw = root_flywheel(sarcos)
    assert fw is not None
    # the 15 kg pelvis, its centre 0.18 m above the hips: I ~ 0.25 + 15 * 0.18^2 about pitch
    assert fw.axis_inertia(0.0) == pytest.approx(0.25 + 15.0 * 0.18 ** 2, rel=0.05)
    assert fw.torque == pytest.approx(2 * 180.0)  # both hips' flexion limits
    b = model_bound(sarcos, "double")
    for d in (0.0, 45.0, 90.0):
        extra = b.flywheel_impulse(d) - b.impulse(d)
        # about a centimetre more of capture region: a few N s, well below the LIP bound
        assert 0.5 < extra < 0.15 * b.impulse(d)
