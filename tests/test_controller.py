"""The whole-body Controller: physics of the returned command, formulations, safety, contacts.

Eq. 1 is checked with Pinocchio directly (``pin.crba``, ``pin.nonLinearEffects`` and the LWA
frame Jacobians), not through the controller's own RobotState.
"""

from __future__ import annotations

import functools
import time

import numpy as np
import pinocchio as pin
import pytest

from hidyn.controller.controller import Controller
from hidyn.controller.paper_stacks import STACKS, StackGains, build_stack
from hidyn.hqp.solution import LevelStatus
from hidyn.model.robots import load_robot
from hidyn.tasks import ForceRegularizer, PostureTask

ROBOTS = ["sarcos-lower-body", "talos-legs", "g1"]
FORMULATIONS = ["reduced", "full"]
LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

# Eq. 1 residual tolerance: 1e-8 relative to max(1, |h|_inf) (|h| ~ m g, 300-900 N here; the
# residuals we see are ~1e-13 relative).
EQ1_RTOL = 1e-8


@functools.cache
def robot(name):
    return load_robot(name)


def perturbed_state(r, seed=0, joint_std=0.01, velocity_std=0.02):
    """The reference posture with small joint offsets and a small velocity (feet may move)."""
    rng = np.random.default_rng(seed)
    q = pin.integrate(r.model, np.asarray(r.reference_q),
                      np.r_[np.zeros(6), joint_std * rng.standard_normal(r.na)])
    v = velocity_std * rng.standard_normal(r.model.nv)
    return q, v


def eq1_residual(r, q, v, out):
    """``M qdd + h - S^T tau - sum_c J_c^T lambda_c`` with Pinocchio; and |h|_inf."""
    model = r.model
    data = model.createData()
    M = pin.crba(model, data, q)
    M = np.triu(M) + np.triu(M, 1).T
    h = pin.nonLinearEffects(model, data, q, v)
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    rhs = np.r_[np.zeros(6), out.tau]
    for contact, wrench in out.wrenches.items():
        J = pin.getFrameJacobian(model, data, model.getFrameId(r.contact(contact).frame), LWA)
        rhs += J.T @ wrench
    return M @ out.qdd + h - rhs, float(np.abs(h).max())


def step(robot_name, stack_name="table2-balance", formulation="reduced", q=None, v=None, **kw):
    r = robot(robot_name)
    controller = Controller(r, build_stack(stack_name, r), formulation=formulation, **kw)
    if q is None:
        q, v = np.asarray(r.reference_q), np.zeros(r.model.nv)
    return controller, controller.step(q, v)


# ----------------------------------------------------------------------------- physics
@pytest.mark.parametrize("robot_name", ROBOTS)
@pytest.mark.parametrize("formulation", FORMULATIONS)
@pytest.mark.parametrize("stack_name", list(STACKS))
def test_equations_of_motion_hold_for_the_command(robot_name, formulation, stack_name):
    r = robot(robot_name)
    q, v = perturbed_state(r)
    _, out = step(robot_name, stack_name, formulation, q, v)
    assert out.mode == "ok", out.message
    residual, h_norm = eq1_residual(r, q, v, out)
    assert np.abs(residual).max() <= EQ1_RTOL * max(1.0, h_norm)


@pytest.mark.parametrize("robot_name", ROBOTS)
@pytest.mark.parametrize("stack_name", list(STACKS))
def test_reduced_and_full_formulations_agree(robot_name, stack_name):
    r = robot(robot_name)
    q, v = perturbed_state(r, seed=1)
    _, red = step(robot_name, stack_name, "reduced", q, v)
    _, full = step(robot_name, stack_name, "full", q, v)
    assert red.mode == full.mode == "ok", (red.message, full.message)
    tau_scale = max(1.0, float(np.abs(red.tau).max()))
    np.testing.assert_allclose(full.tau, red.tau, rtol=0, atol=1e-6 * tau_scale)
    np.testing.assert_allclose(full.qdd, red.qdd, rtol=0, atol=1e-6 * max(1.0, np.abs(red.qdd).max()))
    assert full.wrenches.keys() == red.wrenches.keys()
    force_scale = r.total_mass * 9.81
    for c in red.wrenches:
        np.testing.assert_allclose(full.wrenches[c], red.wrenches[c], rtol=0, atol=1e-6 * force_scale)


@pytest.mark.parametrize("robot_name", ROBOTS)
@pytest.mark.parametrize("formulation", FORMULATIONS)
@pytest.mark.parametrize("stack_name", list(STACKS))
def test_quasi_static_standing_carries_the_weight_inside_the_soles(robot_name, formulation, stack_name):
    r = robot(robot_name)
    controller, out = step(robot_name, stack_name, formulation)
    assert out.mode == "ok", out.message
    weight = r.total_mass * -r.model.gravity.linear[2]
    total_fz = sum(w[2] for w in out.wrenches.values())
    assert total_fz == pytest.approx(weight, rel=1e-6)
    margin = controller.stack.task("cop_constraint").margin
    for name, cop in out.cop.items():
        sole = r.contact(name)
        assert out.wrenches[name][2] > 0.0, name
        assert abs(cop[0]) <= sole.length / 2 - margin + 1e-9, (name, cop)
        assert abs(cop[1]) <= sole.width / 2 - margin + 1e-9, (name, cop)
    # at rest the planned accelerations are (numerically) zero: the robot is in equilibrium.
    # Not in Table II, whose GRF regulariser shares level 2 with the momentum and posture tasks
    # and trades a little acceleration (~5e-3 rad/s^2) for smaller sole moments.
    if stack_name != "table2-balance":
        assert np.abs(out.qdd).max() < 1e-6


@pytest.mark.parametrize("robot_name", ROBOTS)
@pytest.mark.parametrize("formulation", FORMULATIONS)
@pytest.mark.parametrize("stack_name", list(STACKS))
def test_torques_within_limits(robot_name, formulation, stack_name):
    r = robot(robot_name)
    for seed in range(3):
        q, v = perturbed_state(r, seed=seed, joint_std=0.03, velocity_std=0.05)
        _, out = step(robot_name, stack_name, formulation, q, v)
        # "degraded" still satisfies level 1, which holds the torque limits in every stack
        assert out.mode in ("ok", "degraded"), out.message
        assert_within_limits_as_planned(r, q, v, out)


# ------------------------------------------------------------------------ torque limits
def assert_within_limits_as_planned(r, q, v, out, limits=None):
    """The command is within the torque limits [N m] and is the plan's own torques: no clip
    moved it (none reported, Eq. 1 holds with it), so the cascade itself kept the limits.

    ``SafeCommand`` clips a command beyond the limits as the last safety net (a contradictory
    first level, see test_safety); these checks hold with that clipping turned off too."""
    limits = np.asarray(r.torque_limits if limits is None else limits, dtype=float)
    assert out.mode in ("ok", "degraded"), out.message
    assert "clipped" not in out.message, out.message
    assert np.all(np.abs(out.tau) <= limits), float(np.max(np.abs(out.tau) / limits))
    residual, h_norm = eq1_residual(r, q, v, out)
    assert np.abs(residual).max() <= EQ1_RTOL * max(1.0, h_norm)
    return float(np.max(np.abs(out.tau) / limits))  # the largest share of a limit used


def _balance_task(stack):
    return stack.task("momentum" if "momentum" in stack else "com")


@pytest.mark.parametrize("robot_name", ROBOTS)
@pytest.mark.parametrize("formulation", FORMULATIONS)
def test_far_targets_and_fast_motion_keep_the_command_within_the_limits(robot_name, formulation):
    """CoM targets 0.5 m away and a fast random motion (1 rad/s per joint, the base moving
    and turning) drive joints onto their limits in every stack; the cascade holds them there
    (the torque-limit rows of level 1), a torque-limit back-off inside the round-off of a
    solve keeps them from crossing."""
    r = robot(robot_name)
    q = np.asarray(r.reference_q, dtype=float)
    com = pin.centerOfMass(r.model, r.model.createData(), q).copy()
    rng = np.random.default_rng(1)
    fast = np.r_[0.3, -0.5, 0.0, 0.5, 0.0, 0.3, rng.standard_normal(r.na)]
    at_limit = 0
    for stack_name in STACKS:
        for offset, v in (([0.5, 0.0, 0.0], None), ([0.0, 0.5, 0.0], None), (None, fast)):
            stack = build_stack(stack_name, r)
            controller = Controller(r, stack, formulation=formulation)
            if offset is not None:
                _balance_task(stack).com_des = com + offset
            v = np.zeros(r.model.nv) if v is None else v
            for _ in range(3):  # cold, then from the last tick's active sets
                share = assert_within_limits_as_planned(r, q, v, controller.step(q, v))
            at_limit += share > 1.0 - 2e-6
    assert at_limit >= 2  # the inputs did push joints onto their limits


@pytest.mark.parametrize("robot_name", ROBOTS)
@pytest.mark.parametrize("stack_name", list(STACKS))
def test_limits_scaled_to_the_standing_torques_hold_with_a_target_beyond_them(robot_name,
                                                                            stack_name):
    """Near-infeasible: the limits scaled down to the largest share of them standing needs
    (the level just feasible), then a CoM target 0.1 m ahead and 0.05 m aside asks for more;
    the command stays within the scaled limits as planned, at the limit."""
    r = robot(robot_name)
    q, v = np.asarray(r.reference_q, dtype=float), np.zeros(r.model.nv)
    limits = np.asarray(r.torque_limits, dtype=float)
    _, rest = step(robot_name, stack_name)
    scale = float(np.max(np.abs(rest.tau) / limits))
    assert 0.05 < scale < 1.0
    com = pin.centerOfMass(r.model, r.model.createData(), q).copy()
    for formulation in FORMULATIONS:
        stack = build_stack(stack_name, r, StackGains.for_robot(r, torque_limit_scale=scale))
        controller = Controller(r, stack, formulation=formulation)
        shares = []
        for k in range(4):
            if k == 1:  # standing first, then a target beyond what the limits allow
                _balance_task(stack).com_des = com + [0.1, 0.05, 0.0]
            out = controller.step(q, v)
            shares.append(assert_within_limits_as_planned(r, q, v, out, scale * limits))
        assert max(shares) > 1.0 - 2e-6, shares  # the scaled limit was active


def test_a_push_to_the_torque_limits_keeps_every_command_within_them():
    """A 20 N s push on the pelvis (0.1 s) of the standing robot in the simulator drives a
    joint onto its limit while the first level stays feasible: every command of the 0.4 s is
    within the limits as planned."""
    from hidyn.experiments.loop import ClosedLoop
    from hidyn.sim import Conditions

    class Recording:
        def __init__(self, controller) -> None:
            self.controller, self.shares = controller, []

        def __getattr__(self, name):
            return getattr(self.controller, name)

        def step(self, q, v, t=0.0):
            out = self.controller.step(q, v, t)
            self.shares.append(assert_within_limits_as_planned(self.robot, q, v, out))
            return out

    loop = ClosedLoop("sarcos-lower-body", Conditions.real())
    loop.controller = recording = Recording(loop.controller)
    loop.reset()
    loop.plant.apply_push("pelvis", [200.0, 0.0, 0.0], start=0.05, duration=0.1)
    assert loop.run(0.4) == ""
    assert len(recording.shares) >= 400 and max(recording.shares) > 1.0 - 2e-6


@pytest.mark.parametrize("stack_name, formulation", [("table1-stepping", "full"),
                                                     ("table3-tracking", "full"),
                                                     ("table4-single-support", "reduced")])
def test_daqp_solves_a_mildly_perturbed_talos_legs_state(stack_name, formulation):
    r = robot("talos-legs")
    q, v = perturbed_state(r, seed=0, joint_std=0.03, velocity_std=0.05)
    _, out = step("talos-legs", stack_name, formulation, q, v)
    assert out.mode == "ok", out.message


@pytest.mark.parametrize("backend", ["proxqp", "quadprog"])
def test_other_backends_solve_the_state_daqp_fails_on(backend):
    pytest.importorskip({"proxqp": "proxsuite"}.get(backend, backend))
    r = robot("talos-legs")
    q, v = perturbed_state(r, seed=0, joint_std=0.03, velocity_std=0.05)
    _, out = step("talos-legs", "table4-single-support", "reduced", q, v, backend=backend)
    assert out.mode == "ok", out.message
    assert_within_limits_as_planned(r, q, v, out)


@pytest.mark.parametrize("robot_name", ROBOTS)
@pytest.mark.parametrize("formulation", FORMULATIONS)
@pytest.mark.parametrize("stack_name, task", [("table3-tracking", "com"),
                                              ("table1-stepping", "com"),
                                              ("table2-balance", "momentum")])
def test_com_target_ahead_gives_forward_com_acceleration(robot_name, formulation, stack_name, task):
    r = robot(robot_name)
    controller = Controller(r, build_stack(stack_name, r), formulation=formulation)
    q, v = np.asarray(r.reference_q), np.zeros(r.model.nv)
    data = r.model.createData()
    com = pin.centerOfMass(r.model, data, q).copy()
    controller.stack.task(task).com_des = com + np.array([0.02, 0.0, 0.0])
    out = controller.step(q, v)
    assert out.mode == "ok", out.message
    J_com = pin.jacobianCenterOfMass(r.model, data, q)
    a_com = J_com @ out.qdd + controller.state.com_drift  # drift is 0 at v = 0
    assert a_com[0] > 0.05, a_com  # P = 40-60 1/s^2 on 0.02 m: about 0.8-1.2 m/s^2 unconstrained
    assert abs(a_com[1]) < 0.5 * a_com[0]
    # the contact forces push the CoM forward too (Eq. 19): sum f_x = m a_x
    total_fx = sum(w[0] for w in out.wrenches.values())
    assert total_fx == pytest.approx(r.total_mass * a_com[0], rel=1e-6, abs=1e-6)


# ----------------------------------------------------------------------------- safety
def bad_inputs(r):
    q, v = np.array(r.reference_q), np.zeros(r.model.nv)
    q_nan = q.copy()
    q_nan[9] = np.nan
    q_quat = q.copy()
    q_quat[3:7] *= 1.1
    return {
        "nan_q": (q_nan, v, "NaN"),
        "short_v": (q, v[:-1], "v has shape"),
        "non_unit_quaternion": (q_quat, v, "quaternion is not unit"),
        "v_matrix": (q, v.reshape(1, -1), "v has shape"),
        "not_numeric": (q, "fast", "not numeric"),
    }


@pytest.mark.parametrize("robot_name", ROBOTS)
@pytest.mark.parametrize("case", ["nan_q", "short_v", "non_unit_quaternion", "v_matrix", "not_numeric"])
def test_bad_input_gives_safe_command_and_never_raises(robot_name, case):
    r = robot(robot_name)
    q_bad, v_bad, message = bad_inputs(r)[case]
    controller = Controller(r, build_stack("table2-balance", r))
    # no valid command yet: damping
    out = controller.step(q_bad, v_bad)
    assert out.mode == "damping" and message in out.message
    assert out.tau.shape == (r.na,) and np.isfinite(out.tau).all()
    # after a valid tick: hold the last valid torques for hold_ticks, then damping
    good = controller.step(np.asarray(r.reference_q), np.zeros(r.model.nv))
    assert good.mode == "ok"
    for _ in range(controller.safety.hold_ticks):
        out = controller.step(q_bad, v_bad)
        assert out.mode == "hold" and message in out.message
        np.testing.assert_array_equal(out.tau, good.tau)
    out = controller.step(q_bad, v_bad)
    assert out.mode == "damping"
    assert np.isfinite(out.tau).all()
    # and it recovers on the next good input
    assert controller.step(np.asarray(r.reference_q), np.zeros(r.model.nv)).mode == "ok"


def test_damping_fallback_opposes_joint_velocity():
    r = robot("sarcos-lower-body")
    controller = Controller(r, build_stack("table2-balance", r))
    q = np.array(r.reference_q)
    q[3:7] = [0.0, 0.0, 0.0, 2.0]
    v = np.r_[np.zeros(6), np.linspace(-1, 1, r.na)]
    out = controller.step(q, v)
    assert out.mode == "damping"
    np.testing.assert_allclose(out.tau, -controller.safety.damping * v[6:])


@pytest.mark.parametrize("robot_name", ROBOTS)
@pytest.mark.parametrize("formulation", FORMULATIONS)
def test_zero_time_budget_reports_deadline(robot_name, formulation):
    r = robot(robot_name)
    controller = Controller(r, build_stack("table3-tracking", r), formulation=formulation,
                            time_budget_s=0.0)
    out = controller.step(np.asarray(r.reference_q), np.zeros(r.model.nv))
    assert out.mode in ("degraded", "hold", "damping")
    assert out.solution is not None
    statuses = [lv.status for lv in out.solution.levels]
    assert LevelStatus.DEADLINE in statuses
    first = statuses.index(LevelStatus.DEADLINE)
    assert all(s == LevelStatus.DEADLINE for s in statuses[first:])
    assert "deadline" in out.message
    assert np.isfinite(out.tau).all() and out.tau.shape == (r.na,)
    # after a valid tick the fallback holds its torques
    controller.time_budget_s = None
    good = controller.step(np.asarray(r.reference_q), np.zeros(r.model.nv))
    assert good.mode == "ok"
    controller.time_budget_s = 0.0
    out = controller.step(np.asarray(r.reference_q), np.zeros(r.model.nv))
    assert out.mode in ("degraded", "hold")
    if out.mode == "hold":
        np.testing.assert_array_equal(out.tau, good.tau)


# ----------------------------------------------------------------------------- contacts
def com_over_left_sole(r, iterations=60):
    """A standing configuration with both soles where they are at the reference and the CoM
    above the left sole centre (Gauss-Newton on the manifold, like the first phase of the
    single-support experiment, Sect. IV-D)."""
    model, data = r.model, r.model.createData()
    q = np.array(r.reference_q)
    pin.framesForwardKinematics(model, data, q)
    ids = [model.getFrameId(r.contact(c).frame) for c in ("left_foot", "right_foot")]
    targets = [data.oMf[i].copy() for i in ids]
    for _ in range(iterations):
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        com = pin.centerOfMass(model, data, q)
        rows, errs = [], []
        for fid, target in zip(ids, targets):
            errs.append(pin.log6(data.oMf[fid].actInv(target)).vector)
            rows.append(pin.getFrameJacobian(model, data, fid, pin.ReferenceFrame.LOCAL))
        errs.append(targets[0].translation[:2] - com[:2])
        rows.append(pin.jacobianCenterOfMass(model, data, q)[:2])
        J, e = np.vstack(rows), np.concatenate(errs)
        dq = J.T @ np.linalg.solve(J @ J.T + 1e-10 * np.eye(J.shape[0]), e)
        q = pin.integrate(model, q, dq)
        if np.abs(e).max() < 1e-10:
            break
    assert np.abs(e).max() < 1e-8
    assert np.all(q[7:] >= model.lowerPositionLimit[7:]) and np.all(q[7:] <= model.upperPositionLimit[7:])
    return q


@pytest.mark.parametrize("robot_name", ROBOTS)
@pytest.mark.parametrize("formulation", FORMULATIONS)
def test_contact_switch_after_unloading_is_continuous(robot_name, formulation):
    """Table IV: with the CoM over the stance foot and the other foot unloaded by the GRF
    regulariser, removing that contact does not change the torques."""
    r = robot(robot_name)
    q = com_over_left_sole(r)
    v = np.zeros(r.model.nv)
    stack = build_stack("table4-single-support", r)
    data = r.model.createData()
    stack.task("momentum").com_des = pin.centerOfMass(r.model, data, q).copy()
    stack.task("posture").q_ref = q  # the experiment's posture target is the shifted posture
    controller = Controller(r, stack, formulation=formulation)
    loaded = controller.step(q, v)
    assert loaded.mode == "ok", loaded.message

    stack.task("force_regularizer").unload("right_foot")
    before = controller.step(q, v)
    assert before.mode == "ok", before.message
    weight = r.total_mass * -r.model.gravity.linear[2]
    assert np.abs(before.wrenches["right_foot"]).max() < 1e-6 * weight
    assert before.wrenches["left_foot"][2] == pytest.approx(weight, rel=1e-6)

    controller.set_active_contacts(("left_foot",))
    assert controller.active_contacts == ("left_foot",)
    after = controller.step(q, v)
    assert after.mode == "ok", after.message
    assert set(after.wrenches) == {"left_foot"}
    tau_scale = float(np.abs(before.tau).max())
    np.testing.assert_allclose(after.tau, before.tau, rtol=0, atol=1e-6 * tau_scale)
    np.testing.assert_allclose(after.wrenches["left_foot"], before.wrenches["left_foot"],
                               rtol=0, atol=1e-6 * weight)
    residual, h_norm = eq1_residual(r, q, v, after)
    assert np.abs(residual).max() <= EQ1_RTOL * max(1.0, h_norm)


def test_removing_a_loaded_contact_changes_the_torques():
    """The counterpart of the test above: at the reference posture (CoM between the feet) the
    right foot carries load, and dropping it without unloading makes the torques jump."""
    r = robot("sarcos-lower-body")
    controller = Controller(r, build_stack("table4-single-support", r))
    q, v = np.asarray(r.reference_q), np.zeros(r.model.nv)
    both = controller.step(q, v)
    controller.set_active_contacts(("left_foot",))
    left = controller.step(q, v)
    assert both.wrenches["right_foot"][2] > 0.3 * r.total_mass * 9.81
    assert np.abs(both.tau - left.tau).max() > 0.1 * np.abs(both.tau).max()


def test_unknown_contact_is_refused_with_the_valid_ones():
    from hidyn.errors import ConfigurationError

    r = robot("sarcos-lower-body")
    controller = Controller(r, build_stack("table4-single-support", r))
    with pytest.raises(ConfigurationError, match="left_hand.*left_foot"):
        controller.set_active_contacts(("left_hand",))
    assert controller.active_contacts == ("left_foot", "right_foot")


class _Clock:
    """A fake ``time.perf_counter`` that only advances when a slow task runs."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


class _SlowPosture(PostureTask):
    """A posture task that takes ``cost`` seconds of the fake clock to write its rows."""

    def __init__(self, q_ref, clock: _Clock, cost: float) -> None:
        super().__init__(q_ref, name="slow_posture")
        self.clock, self.cost = clock, cost

    def write_rows(self, state, layout, B, b, A, a, prepared=None):
        self.clock.now += self.cost
        super().write_rows(state, layout, B, b, A, a, prepared)


class _CountingRegularizer(ForceRegularizer):
    def __init__(self) -> None:
        super().__init__()
        self.writes = 0

    def write_rows(self, state, layout, B, b, A, a, prepared=None):
        self.writes += 1
        super().write_rows(state, layout, B, b, A, a, prepared)


def test_time_budget_bounds_row_assembly(monkeypatch):
    """The budget counts from the start of the tick and is checked between the levels of the
    row assembly too: once a slow task has used it up, the levels below are not assembled,
    nothing further is solved (status DEADLINE), and the controller answers with its defined
    fallback (the last valid torques)."""
    r = robot("sarcos-lower-body")
    q, v = np.asarray(r.reference_q), np.zeros(r.model.nv)
    clock = _Clock()
    stack = build_stack("table3-tracking", r)  # 5 levels: physics, contacts, CoM, posture, GRF
    stack.remove("posture")
    stack.add(_SlowPosture(q, clock, cost=1.0), 4)
    stack.remove("force_regularizer")
    counting = stack.add(_CountingRegularizer(), 5)
    controller = Controller(r, stack, time_budget_s=0.5)
    monkeypatch.setattr(time, "perf_counter", clock)
    controller.time_budget_s = None
    good = controller.step(q, v)
    assert good.mode == "ok" and counting.writes == 1
    controller.time_budget_s = 0.5
    out = controller.step(q, v)
    assert counting.writes == 1  # level 5 was not assembled after the slow level 4
    assert [lv.status for lv in out.solution.levels] == [LevelStatus.DEADLINE] * 5
    assert out.mode == "hold" and "deadline" in out.message
    np.testing.assert_array_equal(out.tau, good.tau)


def test_damping_fallback_stays_within_the_torque_limits_and_the_tick_time_is_returned():
    r = robot("sarcos-lower-body")
    controller = Controller(r, build_stack("table2-balance", r))
    q = np.array(r.reference_q)
    v = np.r_[np.zeros(6), np.full(r.na, 1e4)]  # absurd joint speeds ...
    q[3:7] = [0.0, 0.0, 0.0, 2.0]  # ... and an invalid quaternion: no valid tick yet -> damping
    out = controller.step(q, v, t=1.25)
    assert out.mode == "damping"
    limits = np.asarray(r.torque_limits)
    assert (np.abs(out.tau) <= limits + 1e-12).all()
    np.testing.assert_allclose(np.abs(out.tau), limits)  # saturated at every joint
    assert out.t == 1.25
    good = controller.step(np.array(r.reference_q), np.zeros(r.model.nv), t=1.251)
    assert good.mode == "ok" and good.t == 1.251


def test_output_cops_are_the_sole_frame_cops_of_the_wrenches():
    """ControlOutput.cop (one compiled pass over the contacts) equals cop_in_sole per contact."""
    robot = load_robot("sarcos-lower-body")
    controller = Controller(robot, build_stack("table2-balance", robot))
    q = np.array(robot.reference_q, dtype=float)
    q[7:] += 0.01
    out = controller.step(q, np.full(robot.model.nv, 0.05))
    assert set(out.cop) == set(out.wrenches)
    for contact, wrench in out.wrenches.items():
        np.testing.assert_allclose(out.cop[contact], controller.cop_in_sole(contact, wrench),
                                   rtol=1e-12, atol=1e-15)
        assert np.isfinite(out.cop[contact]).all()
