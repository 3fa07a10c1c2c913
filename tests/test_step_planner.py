"""The step QP (hidyn.controller.step_planner): the LIP's DCM at touch-down, the step region,
the timing bounds, rotation equivariance and optimality against a brute-force search."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hidyn.controller.step_planner import StepPlanner, StepWeights
from hidyn.errors import ConfigurationError
from hidyn.model.capturability import StepLimits

LIMITS = StepLimits(forward=0.36, backward=0.22, lateral=0.40, min_width=0.11,
                    min_step_time=0.27)
OMEGA = math.sqrt(9.81 / 0.53)


def lip_dcm(dcm, cop, elapsed, duration):
    """The DCM at touch-down by the LIP, integrated numerically (not the planner's formula)."""
    xi = np.array(dcm, dtype=float)
    dt = 1e-5
    for _ in range(round((duration - elapsed) / dt)):
        xi = xi + dt * OMEGA * (xi - np.asarray(cop))
    return xi


def local(plan_point, stance, yaw):
    c, s = math.cos(yaw), math.sin(yaw)
    d = np.asarray(plan_point) - np.asarray(stance)
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])


@pytest.mark.parametrize("dcm, cop", [([0.14, 0.0], [0.09, 0.08]), ([0.05, -0.05], None),
                                      ([0.02, 0.2], [0.0, 0.12])])
def test_the_predicted_dcm_is_the_lips(dcm, cop):
    planner = StepPlanner(LIMITS, OMEGA)
    stance = np.array([0.0, 0.1])
    plan = planner.plan(dcm, stance, 0.0, -1.0, elapsed=0.05, cop=cop)
    expected = lip_dcm(dcm, stance if cop is None else cop, 0.05, plan.duration)
    np.testing.assert_allclose(plan.dcm_at_touchdown, expected, atol=2e-5)
    np.testing.assert_allclose(plan.offset, plan.dcm_at_touchdown - plan.location, atol=1e-12)


def test_a_reachable_step_puts_the_dcm_on_its_nominal_offset():
    planner = StepPlanner(LIMITS, OMEGA, weights=StepWeights(offset=1000.0))
    stance = np.array([0.0, 0.1])
    offset = (-0.02, 0.045)
    plan = planner.plan([0.06, 0.0], stance, 0.0, -1.0, nominal_offset=offset)
    u = local(plan.location, stance, 0.0)
    assert -LIMITS.backward <= u[0] <= LIMITS.forward
    assert -LIMITS.lateral <= u[1] <= -LIMITS.min_width
    np.testing.assert_allclose(plan.offset, offset, atol=2e-3)


def test_a_far_dcm_lands_on_the_regions_edge_at_the_shortest_step():
    planner = StepPlanner(LIMITS, OMEGA)
    stance = np.array([0.0, 0.1])
    plan = planner.plan([0.6, 0.0], stance, 0.0, -1.0)
    u = local(plan.location, stance, 0.0)
    assert u[0] == pytest.approx(LIMITS.forward, abs=1e-9)
    assert plan.duration == pytest.approx(LIMITS.min_step_time, abs=1e-9)
    # the offset is then what the reach could not give
    assert plan.offset[0] > 0.3


@pytest.mark.parametrize("yaw", [0.3, math.pi / 2, -2.0])
def test_the_plan_turns_with_the_stance_foot(yaw):
    planner = StepPlanner(LIMITS, OMEGA)
    stance = np.array([0.3, -0.2])
    dcm_local = np.array([0.15, -0.08])
    base = planner.plan(stance + dcm_local, stance, 0.0, -1.0)
    c, s = math.cos(yaw), math.sin(yaw)
    R = np.array([[c, -s], [s, c]])
    turned = planner.plan(stance + R @ dcm_local, stance, yaw, -1.0)
    np.testing.assert_allclose(turned.location - stance, R @ (base.location - stance),
                               atol=1e-9)
    assert turned.duration == pytest.approx(base.duration, abs=1e-9)


def test_the_qp_beats_a_grid_search_of_its_own_cost():
    weights = StepWeights(offset=50.0, location=2.0, timing=5.0)
    planner = StepPlanner(LIMITS, OMEGA, weights=weights)
    stance, dcm, elapsed = np.array([0.0, 0.1]), np.array([0.03, 0.07]), 0.03
    nominal_loc, nominal_off = np.array([0.0, -0.11]), np.array([-0.02, 0.04])
    plan = planner.plan(dcm, stance, 0.0, -1.0, elapsed=elapsed, nominal_location=nominal_loc,
                        nominal_offset=nominal_off)
    L = planner.scale
    tau_n = math.exp(OMEGA * planner.nominal_duration)

    def cost(u, T):
        xi_T = lip_dcm_closed(dcm, stance, elapsed, T)
        b = xi_T - (stance + u)
        return (weights.offset * np.sum(((b - nominal_off) / L) ** 2)
                + weights.location * np.sum(((u - nominal_loc) / L) ** 2)
                + weights.timing * (math.exp(OMEGA * T) / tau_n - 1.0) ** 2)

    def lip_dcm_closed(xi, p, t, T):
        return p + (np.asarray(xi) - p) * math.exp(OMEGA * (T - t))

    best = math.inf
    for T in np.linspace(planner.min_duration, planner.max_duration, 41):
        for ux in np.linspace(-LIMITS.backward, LIMITS.forward, 59):
            for uy in np.linspace(-LIMITS.lateral, -LIMITS.min_width, 30):
                best = min(best, cost(np.array([ux, uy]), T))
    u = plan.location - stance
    assert cost(u, plan.duration) <= best + 1e-9


def test_bad_settings_are_refused():
    with pytest.raises(ConfigurationError):
        StepPlanner(LIMITS, 0.0)
    with pytest.raises(ConfigurationError):
        StepPlanner(LIMITS, OMEGA, nominal_duration=0.1)
    with pytest.raises(ConfigurationError):
        StepWeights(offset=-1.0)


def test_a_transfer_time_plans_for_the_dcm_at_its_end():
    """With ``transfer_time`` the plan is the plan of the DCM one transfer later by the LIP
    from the same CoP (integrated numerically here), and the DCM it reports is that one."""
    planner = StepPlanner(LIMITS, OMEGA)
    stance, cop, dcm = np.array([0.0, 0.1]), np.array([0.09, 0.06]), [0.16, 0.02]
    with_transfer = planner.plan(dcm, stance, 0.0, -1.0, elapsed=0.04, cop=cop,
                                 transfer_time=0.05)
    advanced = lip_dcm(dcm, cop, 0.0, 0.05)
    without = planner.plan(advanced, stance, 0.0, -1.0, elapsed=0.04, cop=cop)
    np.testing.assert_allclose(with_transfer.location, without.location, atol=1e-4)
    assert abs(with_transfer.duration - without.duration) < 1e-4
    np.testing.assert_allclose(with_transfer.dcm_at_touchdown, without.dcm_at_touchdown,
                               atol=1e-4)
    # planning for the later DCM lands the foot further along the push
    plain = planner.plan(dcm, stance, 0.0, -1.0, elapsed=0.04, cop=cop)
    assert with_transfer.location[0] > plain.location[0] + 0.01
