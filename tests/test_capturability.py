"""The capture bounds (hidyn.model.capturability): B0 as the push ray's exit distance from the
support polygon, B1 and B-infinity from the N-step capture regions (Koolen et al. 2012), the
robots' step limits, and the one definition shared by the scenarios and the envelope."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hidyn.errors import ConfigurationError
from hidyn.model.capturability import (
    CaptureBounds,
    Sole,
    StepLimits,
    capture_bounds,
    covered_distance,
    robot_step_limits,
)
from hidyn.model.robots import available_robots, load_robot

Z = 9.81 / 16.0  # CoM height [m] for omega = 4 1/s
SQUARE = ((0.1, 0.1), (-0.1, 0.1), (-0.1, -0.1), (0.1, -0.1))
SOLE = ((0.05, 0.05), (-0.05, 0.05), (-0.05, -0.05), (0.05, -0.05))
LIMITS = StepLimits(forward=0.4, backward=0.2, lateral=0.5, min_width=0.1, min_step_time=0.25)
E = math.exp(-4.0 * 0.25)  # exp(-omega dt_s)
DIRECTIONS = [22.5 * k for k in range(16)]


def two_feet(limits: StepLimits = LIMITS) -> CaptureBounds:
    """10 kg at omega = 4, the CoM between two 0.1 m square soles at y = +-0.1."""
    polygon = ((0.05, 0.15), (-0.05, 0.15), (-0.05, -0.15), (0.05, -0.15))
    soles = (Sole("left_foot", (0.0, 0.1), SOLE, 1.0, SOLE),
             Sole("right_foot", (0.0, -0.1), SOLE, -1.0, SOLE))
    return CaptureBounds(10.0, Z, (0.0, 0.0), polygon, soles=soles, step_limits=limits)


def test_b0_is_the_exit_distance_of_the_push_ray():
    b = CaptureBounds(10.0, Z, (0.0, 0.0), SQUARE)
    assert b.omega == pytest.approx(4.0)
    assert b.impulse(0.0) == pytest.approx(10.0 * 4.0 * 0.1, rel=1e-12)
    assert b.impulse(45.0) == pytest.approx(10.0 * 4.0 * 0.1 * math.sqrt(2.0), rel=1e-12)
    # off the axes the ray leaves through the edge, short of the corner's projection
    # (0.1 cos 20 + 0.1 sin 20 = 0.128 m, what the scenarios' bound took before)
    assert b.distance(20.0) == pytest.approx(0.1 / math.cos(math.radians(20.0)), rel=1e-12)
    off = CaptureBounds(10.0, Z, (0.05, 0.0), SQUARE)  # the CoM 5 cm forward
    assert off.distance(45.0) == pytest.approx(0.05 * math.sqrt(2.0), rel=1e-12)
    assert off.distance(180.0) == pytest.approx(0.15, rel=1e-12)
    assert CaptureBounds(10.0, Z, (0.2, 0.0), SQUARE).impulse(0.0) == 0.0  # outside


def test_one_and_n_steps_against_koolen():
    b = two_feet()
    # forward: the right foot steps (left stance), the ICP stays inside C_1's lateral range;
    # d_1 = r + l e and d_inf = r + l e / (1 - e) (Koolen et al. 2012, Eqs. 29-31)
    assert b.impulse(0.0) == pytest.approx(40.0 * 0.05, rel=1e-12)
    assert b.step_impulse(0.0, 1) == pytest.approx(40.0 * (0.05 + 0.4 * E), rel=1e-12)
    assert b.step_impulse(0.0, 3) == pytest.approx(40.0 * (0.05 + 0.4 * (E + E**2 + E**3)),
                                                   rel=1e-12)
    assert b.step_impulse(0.0, None) == pytest.approx(40.0 * (0.05 + 0.4 * E / (1 - E)),
                                                      rel=1e-5)
    # backward likewise with the backward reach
    assert b.step_impulse(180.0, 1) == pytest.approx(40.0 * (0.05 + 0.2 * E), rel=1e-12)
    # the diagonal forward-left: the left foot steps out (right stance); its lateral reach
    # stops the ICP at y = 0.1 + ... relative to the right sole: 0.1 + s / sqrt 2 <= 0.05 + 0.5 e
    assert b.impulse(45.0) == pytest.approx(40.0 * 0.05 * math.sqrt(2.0), rel=1e-12)
    assert b.step_impulse(45.0, 1) == pytest.approx(
        40.0 * math.sqrt(2.0) * (0.5 * E - 0.05), rel=1e-12)
    # sideways a first step without crossing the legs catches less than standing does: B1 = B0;
    # two steps do (left stance: the right foot in, then the left foot out), the ICP at
    # y = -0.1 + s relative to the left sole: s <= 0.1 + 0.05 - 0.1 e + 0.5 e^2
    assert b.step_impulse(90.0, 1) == pytest.approx(b.impulse(90.0), rel=1e-12)
    assert b.step_impulse(90.0, 2) == pytest.approx(40.0 * (0.15 - 0.1 * E + 0.5 * E**2),
                                                    rel=1e-12)
    assert b.bounds(0.0) == (b.impulse(0.0), b.step_impulse(0.0, 1), b.step_impulse(0.0, None))


def test_bounds_are_ordered_and_grow_with_the_step_region():
    small = two_feet()
    large = two_feet(StepLimits(forward=0.5, backward=0.3, lateral=0.6, min_width=0.1,
                                min_step_time=0.25))
    quick = two_feet(StepLimits(forward=0.4, backward=0.2, lateral=0.5, min_width=0.1,
                                min_step_time=0.15))
    for d in DIRECTIONS:
        b0, b1, binf = small.bounds(d)
        assert 0.0 < b0 <= b1 <= binf < np.inf
        for bigger in (large, quick):
            g0, g1, ginf = bigger.bounds(d)
            assert g0 == b0 and g1 >= b1 - 1e-12 and ginf >= binf - 1e-12
    assert large.step_impulse(0.0, 1) > small.step_impulse(0.0, 1)
    assert quick.step_impulse(0.0, None) > small.step_impulse(0.0, None)


def test_covered_distance_needs_the_whole_segment():
    a = ((0.1, 0.1), (-0.1, 0.1), (-0.1, -0.1), (0.1, -0.1))
    b = ((0.3, 0.1), (0.1, 0.1), (0.1, -0.1), (0.3, -0.1))  # touching a at x = 0.1
    c = ((0.6, 0.1), (0.4, 0.1), (0.4, -0.1), (0.6, -0.1))  # beyond a gap
    assert covered_distance((0.0, 0.0), 0.0, [c, a, b]) == pytest.approx(0.3)
    assert covered_distance((0.0, 0.0), 0.0, [a, c]) == pytest.approx(0.1)
    assert covered_distance((0.0, 0.5), 0.0, [a, b]) == 0.0  # starts outside


def test_step_limits_are_validated_with_context():
    with pytest.raises(ConfigurationError, match="forward and min_step_time"):
        StepLimits(forward=0.0, backward=0.2, lateral=0.5, min_width=0.1, min_step_time=0.3)
    with pytest.raises(ConfigurationError, match="lateral"):
        StepLimits(forward=0.3, backward=0.2, lateral=0.1, min_width=0.1, min_step_time=0.3)
    with pytest.raises(ConfigurationError, match="finite number"):
        StepLimits(forward=float("nan"), backward=0.2, lateral=0.5, min_width=0.1,
                   min_step_time=0.3)
    with pytest.raises(ConfigurationError, match=r"'sarcos-lower-body'.*backward"):
        load_robot("sarcos-lower-body", step_limits={"backward": -0.1})
    with pytest.raises(ConfigurationError, match=r"'sarcos-lower-body'.*unknown.*reach"):
        load_robot("sarcos-lower-body", step_limits={"reach": 0.3})
    robot = load_robot("sarcos-lower-body", step_limits={"forward": 0.5, "min_step_time": 0.4})
    limits = robot_step_limits(robot)
    assert (limits.forward, limits.min_step_time) == (0.5, 0.4)
    assert limits.backward == robot_step_limits(load_robot("sarcos-lower-body")).backward
    given = LIMITS.to_dict()
    assert robot_step_limits(load_robot("sarcos-lower-body", step_limits=given)) == LIMITS


@pytest.mark.parametrize("name", available_robots())
def test_shipped_robots_have_finite_plausible_bounds(name):
    robot = load_robot(name)
    limits = robot_step_limits(robot)
    # from the leg length L (0.64-0.72 m): forward 0.5 L, step time sqrt(L / g) ~ 0.26-0.27 s
    assert 0.25 < limits.forward < 0.45 and 0.2 < limits.min_step_time < 0.35
    double = capture_bounds(robot)
    single = capture_bounds(robot, contacts=["left_foot"],
                            com_xy=(double.com_xy[0], double.soles[0].centre[1]))
    for b in (double, single):
        for d in DIRECTIONS:
            b0, b1, binf = b.bounds(d)
            assert np.isfinite(binf) and 0.0 < b0 <= b1 <= binf
            assert binf < 5.0 * max(double.impulse(d), b0)
    # a forward step at least half again the standing bound
    assert double.step_impulse(0.0, 1) > 1.5 * double.impulse(0.0)


def test_scenarios_and_envelope_share_the_definition():
    from hidyn.experiments.scenarios.base import ScenarioOptions, make_loop
    from hidyn.experiments.scenarios.phases import capture_bound, support_bounds
    from hidyn.studies.envelope import model_bound

    robot = load_robot("sarcos-lower-body")
    envelope, plain = model_bound(robot, "double"), capture_bounds(robot)
    for d in DIRECTIONS:
        assert envelope.bounds(d) == plain.bounds(d)
    loop = make_loop(ScenarioOptions(conditions="ideal"), "table2-balance")
    b = support_bounds(loop)
    polygon = np.asarray(b.polygon)
    front = polygon[:, 0].max()
    # the soles' toe edge (less the CoP margin) is where a push 20 degrees off forward leaves:
    # the corner projection (30.4 N s on this robot) overestimated it by 30 %
    expected = b.mass * b.omega * (front - b.com_xy[0]) / math.cos(math.radians(20.0))
    assert capture_bound(loop, 20.0) == pytest.approx(expected, rel=1e-9)
    assert capture_bound(loop, 0.0) == pytest.approx(b.mass * b.omega * (front - b.com_xy[0]),
                                                     rel=1e-9)
