"""The step-recovery supervisor (hidyn.controller.step_recovery): its settings, the stacks it
can drive, no step for a push the feet hold, and a step that lands where its QP planned."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hidyn.controller.step_recovery import StepOptions, StepRecovery
from hidyn.errors import ConfigurationError
from hidyn.experiments.registry import run_scenario
from hidyn.experiments.scenarios.base import ScenarioOptions, make_loop
from hidyn.experiments.scenarios.phases import capture_bound


@pytest.mark.parametrize("field, value", [("trigger_margin", -0.01), ("unload_time", float("nan")),
                                          ("trigger_ticks", 0), ("max_steps", 1.5),
                                          ("swing_P", "high")])
def test_bad_step_options_are_refused(field, value):
    with pytest.raises(ConfigurationError, match=field):
        StepOptions(**{field: value})


def test_recovery_needs_hidyns_controller_and_a_known_name():
    with pytest.raises(ConfigurationError, match="hidyn controller"):
        ScenarioOptions(recovery="step", controller="baseline")
    with pytest.raises(ConfigurationError, match="recovery"):
        ScenarioOptions(recovery="jump")


def test_a_stack_without_a_grf_regulariser_is_refused():
    loop = make_loop(ScenarioOptions(conditions="ideal"), "table2-balance")
    loop.stack.remove("force_regularizer")
    with pytest.raises(ConfigurationError, match="force_regularizer"):
        StepRecovery(loop.controller, loop.dt)


def test_the_swing_level_sits_above_the_balance_task():
    loop = make_loop(ScenarioOptions(conditions="ideal", recovery="step"), "table2-balance")
    stack = loop.stack
    assert stack.priority_of("momentum") == loop.recovery._level + 1
    assert stack.priority_of("newton_euler") < loop.recovery._level
    assert "swing_foot" not in stack  # added at lift-off only


@pytest.mark.parametrize("direction, seed", [(0.0, 0), (90.0, 1), (225.0, 2)])
def test_a_push_the_feet_hold_causes_no_step(direction, seed):
    """0.8 of the fixed-support bound under real conditions: no step, back at rest."""
    opts = ScenarioOptions(balance="lqr", recovery="step", seed=seed, duration=5.0,
                           direction=direction)
    loop = make_loop(dataclasses.replace(opts, recovery="none"), "table2-balance")
    impulse = 0.8 * capture_bound(loop, direction)
    result = run_scenario("push", dataclasses.replace(opts, impulse=impulse))
    assert result.metrics["step_count"] == 0
    assert result.metrics["survived"] is True


def test_the_unloading_cap_starts_at_the_planned_force():
    """The swing foot's normal force is capped from what the controller planned on it (about
    half the weight standing) down to 0: no jump of the cap to 0 at the decision."""
    opts = ScenarioOptions(balance="lqr", recovery="step", conditions="ideal")
    loop = make_loop(opts, "table2-balance")
    body = loop.robot.push_points()["pelvis"]
    loop.plant.apply_push(body, np.array([30.0 / 0.1, 0.0, 0.0]), start=1.0, duration=0.1)
    recovery = loop.recovery
    while recovery.phase == "stand" and loop.tick < 1200:
        loop.step()
    assert recovery.phase == "unload"
    swing = recovery.steps[-1].foot
    loop.step()  # the first tick of the unloading sets the cap
    cap = loop.stack.task("normal_force_bound").bounds[swing]
    assert cap > 0.25 * loop.robot.total_mass * 9.81


def test_a_push_beyond_the_bound_makes_a_step_that_lands_where_planned():
    """1.3 x the fixed-support bound forward (ideal conditions): the supervisor decides during
    the push, lifts a foot, lands it ahead where the QP planned (the robot does not yet
    recover afterwards)."""
    opts = ScenarioOptions(balance="lqr", recovery="step", conditions="ideal", duration=3.0)
    loop = make_loop(dataclasses.replace(opts, recovery="none"), "table2-balance")
    bound = capture_bound(loop, 0.0)
    result = run_scenario("push", dataclasses.replace(opts, impulse=1.3 * bound))
    steps = result.metrics["steps"]
    assert steps, "no step was taken"
    first = steps[0]
    assert 1.0 <= first["t_decide_s"] <= 1.1  # during the push (1.0-1.1 s)
    assert first["t_lift_s"] > first["t_decide_s"]
    assert first["t_touch_s"] is not None and first["t_touch_s"] > first["t_lift_s"] + 0.15
    landed, planned = np.array(first["position_m"][:2]), np.array(first["planned_m"])
    assert landed[0] > 0.15  # ahead of the feet (they start at x = 0)
    assert np.linalg.norm(landed - planned) < 0.03


def test_a_step_makes_no_plan_of_the_stack_in_the_loop(monkeypatch):
    """The supervisor makes the stack's plans of every phase of a step when it is built: the
    steps themselves (here two, under ideal conditions) make none in the control loop."""
    from hidyn.controller import stack as stack_module
    from hidyn.experiments.metrics import detect_fall

    opts = ScenarioOptions(balance="lqr", recovery="step", conditions="ideal")
    bound = capture_bound(make_loop(dataclasses.replace(opts, recovery="none"),
                                    "table2-balance"), 22.5)
    loop = make_loop(opts, "table2-balance")
    made = []
    init = stack_module._Plan.__init__

    def counted(self, *args, **kwargs):
        made.append(loop.tick)
        init(self, *args, **kwargs)

    monkeypatch.setattr(stack_module._Plan, "__init__", counted)
    u = np.array([np.cos(np.radians(22.5)), np.sin(np.radians(22.5)), 0.0])
    loop.plant.apply_push(loop.robot.push_points()["pelvis"], 1.3 * bound / 0.1 * u, start=1.0,
                          duration=0.1)
    while loop.tick < 2000 and not detect_fall(loop):
        loop.step()
    touched = [s for s in loop.recovery.steps if s.t_touch is not None]
    assert len(touched) >= 2, loop.recovery.steps  # both feet stepped
    assert made == []


@pytest.mark.parametrize("direction", [22.5, 337.5])
def test_one_step_recovers_a_push_beyond_the_fixed_support_bound(direction):
    """1.3 x the fixed-support bound B0, 22.5 degrees either side of forward, under real
    conditions (seed 0): one step, then at rest for 2 s; the same push without stepping
    falls. (Straight forward, backward and sideways the robot still falls: see the
    Experiments page.)"""
    opts = ScenarioOptions(balance="lqr", recovery="step", conditions="real", seed=0)
    bound = capture_bound(make_loop(dataclasses.replace(opts, recovery="none"),
                                    "table2-balance"), direction)
    push = dataclasses.replace(opts, impulse=1.3 * bound, direction=direction)
    stepped = run_scenario("push", push).metrics
    assert stepped["survived"], stepped["judgement"]
    assert len(stepped["steps"]) == 1, stepped["steps"]
    step = stepped["steps"][0]
    side = "right_foot" if direction < 180.0 else "left_foot"  # the foot on the far side
    assert step["foot"] == side
    # the contact changes as metrics.json reports them: the lift-off is smooth (about 5-10 N m
    # here), the touch-down not yet (about 100 N m: the heel strikes first); the stance sole
    # holds (about 2 mm), judged here against the plant's own kinematics of the logged state
    assert step["torque_jump_liftoff_nm"] < 20.0
    assert stepped["max_torque_jump_nm"] == max(step["torque_jump_liftoff_nm"],
                                                step["torque_jump_touchdown_nm"])
    assert step["stance_slip_m"] < 0.005
    held = run_scenario("push", dataclasses.replace(push, recovery="none")).metrics
    assert not held["survived"], held["judgement"]


@pytest.mark.xfail(strict=True, raises=AssertionError,
                   reason="known failure: just above the fixed-support bound the "
                   "step lands wide while the landed sole still rolls flat from its heel strike; "
                   "the leg-IMU estimator takes that sole for stationary, reads the CoM velocity "
                   "about 0.5 m/s wrong sideways and starts a second step the robot does not "
                   "survive (the same push 25 % larger is survived with one step)")
def test_a_push_just_above_the_fixed_support_bound_beside_forward_is_survived():
    """25.5 N s at 22.5 degrees on sarcos-lower-body (1.05 x the scenario's bound), real
    conditions, seed 0: back at rest after stepping."""
    opts = ScenarioOptions(balance="lqr", recovery="step", seed=0, impulse=25.5,
                           direction=22.5)
    stepped = run_scenario("push", opts).metrics
    assert stepped["survived"], (stepped["judgement"], stepped["steps"])


def test_talos_steps_out_of_one_and_a_half_times_the_fixed_support_bound():
    """talos-legs, 45 N s forward (about 1.5 x its fixed-support bound), real conditions,
    seed 1 (the envelope was measured on seed 0): the stepping controller is back at rest
    after its step, the standing one falls."""
    opts = ScenarioOptions(robot="talos-legs", balance="lqr", recovery="step", seed=1,
                           impulse=45.0, direction=0.0)
    bound = capture_bound(make_loop(dataclasses.replace(opts, recovery="none"),
                                    "table2-balance"), 0.0)
    assert 1.4 < 45.0 / bound < 1.6
    stepped = run_scenario("push", opts).metrics
    assert stepped["survived"], stepped["judgement"]
    assert stepped["step_count"] >= 1
    held = run_scenario("push", dataclasses.replace(opts, recovery="none")).metrics
    assert not held["survived"], held["judgement"]


def test_the_capture_cop_is_the_nearest_point_of_the_support():
    """The capture-point feedback's CoP (``_inside``): a point inside the soles' hull is
    kept; one outside goes to the hull's nearest point (a dense sampling of its boundary,
    computed here)."""
    from hidyn.model.capturability import convex_hull

    loop = make_loop(ScenarioOptions(balance="lqr", recovery="step", conditions="ideal"),
                     "table2-balance")
    rec = loop.recovery
    support = rec.feet
    inside = rec._support_centre()
    np.testing.assert_allclose(rec._inside(support, inside, 0.02), inside)
    hull = convex_hull(np.concatenate([rec._corners(c, 0.02) for c in support]))
    s = np.linspace(0.0, 1.0, 2001)[:, None]
    boundary = np.concatenate([a + s * (b - a) for a, b in zip(hull, np.roll(hull, -1, axis=0))])
    rng = np.random.default_rng(0)
    for _ in range(20):
        point = inside + rng.uniform(-0.6, 0.6, 2)
        if rec.support_distance(point) < 0.03:
            continue
        got = rec._inside(support, point, 0.02)
        best = boundary[np.argmin(np.linalg.norm(boundary - point, axis=1))]
        assert np.linalg.norm(got - best) < 1e-3, (point, got, best)
