"""Tests of hidyn.controller.baseline: the inverse-dynamics + force-optimisation baseline."""

from __future__ import annotations

import numpy as np
import pytest

from hidyn.controller.baseline import BaselineConfig, BaselineController
from hidyn.controller.controller import ControlOutput
from hidyn.controller.paper_stacks import StackGains
from hidyn.errors import ConfigurationError
from hidyn.model.robots import load_robot


@pytest.fixture(scope="module")
def robot():
    return load_robot("sarcos-lower-body")


@pytest.fixture()
def ctrl(robot):
    return BaselineController(robot)


def _standing(robot):
    return robot.reference_q.copy(), np.zeros(robot.model.nv)


def _eq1_residual(ctrl, out: ControlOutput) -> float:
    """max |M qdd + h - S^T tau - sum_c J_c^T lambda_c| (Eq. 1) at the controller's state."""
    s = ctrl.state
    rhs = np.concatenate([np.zeros(6), out.tau])
    for c, w in out.wrenches.items():
        rhs += s.frame_jacobian(c).T @ w
    return float(np.abs(s.M @ out.qdd + s.h - rhs).max())


def _cop_inside(robot, out: ControlOutput, tol: float = 1e-9) -> None:
    for c, p in out.cop.items():
        sole = robot.contact(c)
        assert np.isfinite(p).all(), c
        assert abs(p[0]) <= sole.length / 2 + tol, (c, p)
        assert abs(p[1]) <= sole.width / 2 + tol, (c, p)


def test_standing_satisfies_dynamics_and_contact_limits(robot, ctrl):
    q, v = _standing(robot)
    out = ctrl.step(q, v)
    assert out.mode == "ok", out.message
    assert set(out.wrenches) == {"left_foot", "right_foot"}
    assert _eq1_residual(ctrl, out) < 1e-6
    weight = ctrl.state.mass * np.linalg.norm(ctrl.state.gravity)
    normal = sum(w[2] for w in out.wrenches.values())
    assert normal == pytest.approx(weight, rel=1e-3)
    _cop_inside(robot, out)
    mu = ctrl.gains.mu
    for w in out.wrenches.values():
        assert w[2] > 0
        assert abs(w[0]) <= mu * w[2] + 1e-9 and abs(w[1]) <= mu * w[2] + 1e-9
    assert (np.abs(out.tau) <= robot.torque_limits).all()
    assert out.timings["total"] > 0
    diag = ctrl.last_diagnostics
    assert diag is not None and diag.dynamics_feasible and diag.clipped_joints == ()


def test_stage1_respects_rigid_contacts(robot, ctrl):
    q, v = _standing(robot)
    v[6:] = 0.05 * np.sin(np.arange(robot.na))  # nonzero drift J̇_c v
    out = ctrl.step(q, v)
    s = ctrl.state
    for c in out.wrenches:
        a_c = s.frame_jacobian(c) @ out.qdd + s.frame_drift(c)
        assert np.abs(a_c).max() < 1e-8, c


def test_com_target_forward_gives_forward_com_acceleration(robot, ctrl):
    q, v = _standing(robot)
    ctrl.step(q, v)
    com0 = ctrl.state.com.copy()
    assert ctrl.com_des == pytest.approx(com0)  # captured at the first tick
    ctrl.com_des = com0 + np.array([0.02, 0.0, 0.0])
    out = ctrl.step(q, v)
    assert out.mode == "ok", out.message
    s = ctrl.state
    xdd = s.com_jacobian @ out.qdd + s.com_drift
    assert xdd[0] > 0.1
    assert abs(xdd[1]) < 1e-6
    assert _eq1_residual(ctrl, out) < 1e-6
    _cop_inside(robot, out)
    # to push the CoM forward the feet push forward: CoP behind the CoM, forward friction
    assert sum(w[0] for w in out.wrenches.values()) > 0


def test_unreachable_motion_is_degraded_but_admissible(robot, ctrl):
    """The baseline's weakness: the planned motion ignores the CoP limits."""
    q, v = _standing(robot)
    ctrl.step(q, v)
    ctrl.com_des = ctrl.state.com + np.array([0.25, 0.0, 0.0])
    out = ctrl.step(q, v)
    assert out.mode == "degraded"
    assert "no admissible wrench" in out.message
    assert not ctrl.last_diagnostics.dynamics_feasible
    assert ctrl.last_diagnostics.dynamics_residual > 1.0
    _cop_inside(robot, out, tol=1e-6)  # the wrench stays physical
    assert np.isfinite(out.tau).all()


def test_torques_are_clipped_to_limits(robot):
    gains = StackGains(torque_limit_scale=0.05)  # knee limit 10 N m < its standing torque
    ctrl = BaselineController(robot, gains=gains)
    out = ctrl.step(*_standing(robot))
    limits = gains.torque_limit_scale * robot.torque_limits
    assert (np.abs(out.tau) <= limits + 1e-12).all()
    assert "left_knee" in ctrl.last_diagnostics.clipped_joints
    assert out.mode == "degraded" and "clipped" in out.message


def test_single_support_wrench_follows_from_newton_euler(robot, ctrl):
    q, v = _standing(robot)
    ctrl.set_active_contacts(["left_foot"])
    assert ctrl.active_contacts == ("left_foot",)
    out = ctrl.step(q, v)
    assert set(out.wrenches) == {"left_foot"}
    assert np.isfinite(out.tau).all()


@pytest.mark.parametrize("bad", ["nan_q", "nan_v", "shape", "quaternion"])
def test_bad_input_gives_safe_output(robot, ctrl, bad):
    q, v = _standing(robot)
    if bad == "nan_q":
        q[9] = np.nan
    elif bad == "nan_v":
        v[3] = np.inf
    elif bad == "shape":
        q = q[:-1]
    else:
        q[3:7] = [0.0, 0.0, 0.0, 2.0]
    out = ctrl.step(q, v)
    assert isinstance(out, ControlOutput)
    assert out.mode == "damping"
    assert out.message
    assert np.isfinite(out.tau).all() and out.tau.shape == (robot.na,)


def test_nan_after_valid_tick_holds_last_torques(robot, ctrl):
    q, v = _standing(robot)
    good = ctrl.step(q, v)
    q[8] = np.nan
    out = ctrl.step(q, v)
    assert out.mode == "hold"
    np.testing.assert_array_equal(out.tau, good.tau)
    for _ in range(ctrl.safety.hold_ticks):
        out = ctrl.step(q, v)
    assert out.mode == "damping"


def test_posture_reference_is_settable(robot, ctrl):
    q_ref = robot.reference_q.copy()
    q_ref[7] += 0.1
    ctrl.posture_reference = q_ref
    np.testing.assert_allclose(ctrl.stack.task("posture").q_ref, q_ref)
    out = ctrl.step(*_standing(robot))
    assert out.qdd[6] > 0


def test_constructor_validates(robot):
    with pytest.raises(ConfigurationError, match="formulation"):
        BaselineController(robot, "exact")
    # options it cannot honour are refused, not silently ignored
    with pytest.raises(ConfigurationError, match="formulation must be 'reduced', got 'full'"):
        BaselineController(robot, "full")
    with pytest.raises(ConfigurationError, match="time_budget_s must be None"):
        BaselineController(robot, time_budget_s=1e-3)
    with pytest.raises(ConfigurationError, match="DAQP"):
        BaselineController(robot, backend="quadprog")
    with pytest.raises(ConfigurationError, match="unknown contacts"):
        BaselineController(robot, active_contacts=("hand",))
    with pytest.raises(ConfigurationError, match="torque_weight"):
        BaselineController(robot, config=BaselineConfig(torque_weight=0.0))
    assert BaselineController(robot).formulation == "reduced"


def test_stands_and_tracks_a_small_com_shift_in_simulation(robot):
    pytest.importorskip("mujoco")
    from hidyn.sim.plant import Plant

    plant = Plant.from_robot(robot)
    plant.reset(robot.reference_q)
    ctrl = BaselineController(robot)
    target = None
    for tick in range(1000):
        out = ctrl.step(plant.true_q(), plant.true_v())
        assert out.mode == "ok", (tick, out.message)
        plant.step(out.tau)
        if tick == 100:
            target = ctrl.state.com + np.array([0.02, 0.0, 0.0])
            ctrl.com_des = target
    assert plant.warnings() == []
    assert np.abs(plant.com() - target).max() < 5e-3
    for frame in ("left_sole", "right_sole"):
        assert plant.in_contact(frame)
