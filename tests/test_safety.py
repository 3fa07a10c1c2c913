"""Tests of hidyn.controller.safety: the one safe-command policy of every controller."""

from __future__ import annotations

import numpy as np
import pytest

from hidyn.controller import BaselineController, Controller, build_stack
from hidyn.controller.output import ControlMode
from hidyn.controller.safety import SafeCommand, SafetyConfig
from hidyn.experiments.monitors import CommandGuard
from hidyn.model.robots import load_robot


@pytest.fixture(scope="module")
def robot():
    return load_robot("sarcos-lower-body")


def _policy(robot, **config) -> SafeCommand:
    return SafeCommand(SafetyConfig(**config), robot.model, robot.torque_limits,
                       robot.actuated_joint_names)


def test_hold_then_damping_within_the_limits(robot):
    safe = _policy(robot, hold_ticks=2, damping=1e6)
    v = np.zeros(robot.model.nv)
    v[6:] = 1.0
    first = safe.fallback("bad", v, 0.0, 0.5)
    assert first.mode == "damping" and first.t == 0.5  # nothing valid to hold yet
    np.testing.assert_array_equal(first.tau, -robot.torque_limits)  # 1e6 N m s/rad, clipped
    tau = np.linspace(-1.0, 1.0, robot.na)
    safe.accept(tau)
    modes = [safe.fallback("bad", v, 0.0, 0.0) for _ in range(3)]
    assert [m.mode for m in modes] == ["hold", "hold", "damping"]
    np.testing.assert_array_equal(modes[0].tau, tau)
    v[7] = np.nan  # a NaN velocity does not reach the torques
    assert np.isfinite(safe.fallback("bad", v, 0.0, 0.0).tau).all()


def test_clipping_names_the_joints(robot):
    safe = _policy(robot)
    tau = np.zeros(robot.na)
    assert safe.clip(tau).message == "" and safe.clip(tau).joints == ()
    tau[3] = 2.0 * robot.torque_limits[3]
    clipped = safe.clip(tau)
    assert clipped.joints == (robot.actuated_joint_names[3],)
    assert robot.actuated_joint_names[3] in clipped.message
    assert clipped.tau[3] == robot.torque_limits[3]


def test_clipping_is_the_last_safety_net_of_a_contradictory_first_level(robot):
    """3000 N on each sole of a 51 kg robot contradicts Newton-Euler in level 1: the cascade
    solves that level with slack, its torques break the limits, and the controller returns
    them clipped, as degraded, saying why (what the actuators would do; CommandGuard replaces
    such a command by the safe one). A feasible level keeps the limits itself
    (test_controller)."""
    from hidyn.tasks.contacts import MinimumNormalForce

    stack = build_stack("table2-balance", robot)
    stack.add(MinimumNormalForce(f_min=3000.0, name="impossible_load"), priority=1)
    out = Controller(robot, stack).step(robot.reference_q.copy(), np.zeros(robot.model.nv))
    assert out.mode is ControlMode.DEGRADED
    assert "level 1" in out.message and "not satisfiable" in out.message
    assert "torques clipped at joints" in out.message
    assert (np.abs(out.tau) <= robot.torque_limits).all()
    assert np.isclose(np.abs(out.tau), robot.torque_limits).any()


def test_input_check_names_the_problem(robot):
    safe = _policy(robot)
    q, v = robot.reference_q.copy(), np.zeros(robot.model.nv)
    assert safe.check_input(q, v) == ""
    q[3:7] = [0.0, 0.0, 0.0, 2.0]
    assert "quaternion" in safe.check_input(q, v)
    assert "shape" in safe.check_input(q[:-1], v)


def test_every_controller_owns_the_policy_by_composition(robot):
    hidyn = Controller(robot, build_stack("table2-balance", robot))
    baseline = BaselineController(robot)
    guard = CommandGuard(hidyn)
    assert not isinstance(baseline, Controller)
    for owner in (hidyn, baseline):
        assert isinstance(owner.safe_command, SafeCommand)
        assert owner.safe_command.config is owner.safety
    assert isinstance(guard._safe, SafeCommand) and guard._safe.config.hold_ticks == 5


def test_modes_are_an_enum_equal_to_their_strings(robot):
    ctrl = Controller(robot, build_stack("table2-balance", robot))
    out = ctrl.step(robot.reference_q.copy(), np.zeros(robot.model.nv))
    assert out.mode is ControlMode.OK and out.mode == "ok" and out.ok
    assert f"{out.mode}" == "ok" and {out.mode} == {"ok"}
    bad = ctrl.step(np.full(robot.model.nq, np.nan), np.zeros(robot.model.nv))
    assert bad.mode is ControlMode.HOLD and bad.mode in ("hold", "damping")
    assert ControlMode("damping") is ControlMode.DAMPING
