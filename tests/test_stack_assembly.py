"""The stack's fast assembly (fixed row ranges, constant entries written once, tasks writing
straight into the level matrices) gives exactly the rows of stacking every task's ``compute``
(the reference path through blocks and the layout), in both formulations, across contact
switches, structure and weight changes, and with tasks written with blocks only."""

from __future__ import annotations

import functools

import numpy as np
import pinocchio as pin
import pytest

from hidyn.controller.controller import Controller
from hidyn.controller.paper_stacks import STACKS, StackGains, build_stack
from hidyn.model.robots import load_robot
from hidyn.tasks import Blocks, CoMTask, MomentumTask, Task, stack_rows

# integral terms advance at every reference evaluation: compare without them
GAINS = StackGains(com_I=0.0, momentum_I=0.0, tracking_com_I=0.0)


@functools.cache
def robot(name):
    return load_robot(name)


def random_state(r, rng, scale=0.2):
    """A configuration away from the reference (tilted feet included) and a velocity."""
    q = pin.integrate(r.model, np.asarray(r.reference_q), scale * rng.normal(size=r.model.nv))
    return q, scale * rng.normal(size=r.model.nv)


def reference_levels(stack, state, layout):
    """Per priority (A, a, B, b) from every task's compute() rows (weighted)."""
    return [stack_rows([t.compute(state, layout) for t in group], layout.n)
            for group in stack.priorities()]


def assert_assembly_matches(stack, state, layout):
    packed, complete = stack.assemble(state, layout)
    assert complete == packed.num_levels
    reference = reference_levels(stack, state, layout)
    assert packed.num_levels == len(reference)
    for k, (A, a, B, b) in enumerate(reference):
        level = packed.level(k)
        for got, want, what in ((level.A, A, "A"), (level.a, a, "a"), (level.B, B, "B"),
                                (level.b, b, "b")):
            assert got.shape == want.shape, f"level {k} {what}: {got.shape} vs {want.shape}"
            np.testing.assert_allclose(got, want, atol=1e-12, rtol=1e-12,
                                       err_msg=f"level {k} ({level.name}) {what}")


@pytest.mark.parametrize("formulation", ["reduced", "full"])
@pytest.mark.parametrize("stack_name", list(STACKS))
def test_fast_assembly_equals_the_tasks_rows(stack_name, formulation):
    r = robot("sarcos-full" if stack_name == "table1-stepping" else "sarcos-lower-body")
    options = {"swing": r.contacts[1].name} if stack_name in ("table1-stepping",
                                                              "table4-single-support") else {}
    ctrl = Controller(r, build_stack(stack_name, r, GAINS, **options), formulation=formulation)
    rng = np.random.default_rng(3)
    both = tuple(c.name for c in r.contacts)
    for contacts in (both, both[:1], both):  # a switch to one foot and back reuses the plan
        ctrl.set_active_contacts(contacts)
        for _ in range(3):
            q, v = random_state(r, rng)
            ctrl.state.update(q, v)
            assert_assembly_matches(ctrl.stack, ctrl.state, ctrl.layout)


def test_structure_and_weight_changes_replan():
    r = robot("sarcos-lower-body")
    ctrl = Controller(r, build_stack("table2-balance", r, GAINS))
    stack, state = ctrl.stack, ctrl.state
    rng = np.random.default_rng(4)
    state.update(*random_state(r, rng))
    assert_assembly_matches(stack, state, ctrl.layout)
    foot = r.contacts[0].name
    regulariser = stack.task("force_regularizer")
    regulariser.unload(foot)  # more rows for the unloaded foot
    regulariser.set_target(r.contacts[1].name, [1.0, -2.0, 300.0, 0.5, 0.1, 0.0])
    assert_assembly_matches(stack, state, ctrl.layout)
    limits = stack.task("torque_limits")
    tmax = np.asarray(r.torque_limits, dtype=float).copy()
    tmax[[1, 4]] = np.inf  # no rows for unbounded joints
    limits.set_limits(tmax)
    stack.task("momentum").weight = 3.0
    stack.task("posture").weight = np.linspace(0.1, 1.0, r.model.nv)
    stack.task("friction_pyramid").mu = 0.4
    stack.task("cop_constraint").margin = 0.01
    for formulation in ("reduced", "full"):
        ctrl2 = Controller(r, stack, formulation=formulation)
        for _ in range(2):
            ctrl2.state.update(*random_state(r, rng))
            assert_assembly_matches(stack, ctrl2.state, ctrl2.layout)
    regulariser.release(foot)
    assert_assembly_matches(stack, state, ctrl.layout)


def test_momentum_and_com_in_both_forms():
    r = robot("sarcos-lower-body")
    rng = np.random.default_rng(5)
    for make in (lambda: MomentumTask(mode="force"),
                 lambda: MomentumTask(mode="force", components="angular"),
                 lambda: MomentumTask(mode="kinematic", components="linear"),
                 lambda: CoMTask(mode="kinematic"), lambda: CoMTask(mode="force")):
        stack = build_stack("table2-balance", r, GAINS)
        stack.remove("momentum")
        stack.add(make(), 2)
        ctrl = Controller(r, stack)
        ctrl.state.update(*random_state(r, rng))
        assert_assembly_matches(stack, ctrl.state, ctrl.layout)


class _PushLeftHand(Task):
    """A user task written with blocks only (the generic, slower path)."""

    def __init__(self, rows: int = 2) -> None:
        super().__init__("user_task", weight=0.5)
        self.rows = rows

    def compute_blocks(self, state, layout):
        qdd = np.zeros((self.rows, state.nv))
        qdd[:, 6 : 6 + self.rows] = np.eye(self.rows)
        eq = Blocks("equality", c=np.arange(self.rows, dtype=float), qdd=qdd)
        tau = np.zeros((1, state.na))
        tau[0, 0] = 1.0
        ineq = Blocks("inequality", c=np.array([-50.0]), tau=tau)
        return [eq, ineq]


def test_a_python_task_with_blocks_only_and_a_changing_row_count():
    r = robot("sarcos-lower-body")
    stack = build_stack("table2-balance", r, GAINS)
    user = _PushLeftHand()
    stack.add(user, 2)
    for formulation in ("reduced", "full"):
        ctrl = Controller(r, stack, formulation=formulation)
        rng = np.random.default_rng(6)
        ctrl.state.update(*random_state(r, rng))
        assert_assembly_matches(stack, ctrl.state, ctrl.layout)
        user.rows = 3  # the task did not say so: the plan notices and is rebuilt
        ctrl.state.update(*random_state(r, rng))
        assert_assembly_matches(stack, ctrl.state, ctrl.layout)
        user.rows = 2


def test_controller_command_equals_the_one_from_the_reference_rows():
    """The torques of Controller.step come from the cascade on exactly the reference rows."""
    from hidyn.hqp import HierarchicalSolver, Level

    r = robot("sarcos-lower-body")
    ctrl = Controller(r, build_stack("table3-tracking", r, GAINS))
    rng = np.random.default_rng(7)
    q, v = random_state(r, rng, scale=0.05)
    out = ctrl.step(q, v)
    assert out.mode in ("ok", "degraded")
    levels = [Level(A=A, a=a, B=B, b=b) for A, a, B, b in
              reference_levels(ctrl.stack, ctrl.state, ctrl.layout)]
    y = HierarchicalSolver(ctrl.layout.n).solve(levels).y
    tau = ctrl.layout.torques(y, ctrl.state)
    np.testing.assert_allclose(out.tau, np.clip(tau, -r.torque_limits, r.torque_limits),
                               atol=1e-6)


@pytest.mark.parametrize("balance", ["dcm", "lqr"])
def test_designed_momentum_feedback_through_the_fast_path(balance):
    """The designed momentum task (hidyn.controller.balance) writes the same rows through the
    plan as through its blocks, in double and single support. Its law is checked against
    independent computations in tests/test_balance.py; here, that the plan alone (before any
    blocks) gives it the layout's support: the support box it limits the CoP to lies on the
    active soles' footprint, computed here from the sole frames and sizes."""
    from dataclasses import replace

    r = robot("sarcos-lower-body")
    gains = replace(GAINS, balance=balance)
    ctrl = Controller(r, build_stack("table2-balance", r, gains))
    task = ctrl.stack.task("momentum")
    rng = np.random.default_rng(8)
    both = tuple(c.name for c in r.contacts)
    for contacts in (both, both[:1], both):
        ctrl.set_active_contacts(contacts)
        ctrl.state.update(*random_state(r, rng, scale=0.05))
        ctrl.stack.assemble(ctrl.state, ctrl.layout)  # the plan's path only
        lo, hi, _ = task.support_box(ctrl.state)
        data = r.model.createData()
        pin.framesForwardKinematics(r.model, data, ctrl.state.q)
        corners = np.array([
            data.oMf[r.model.getFrameId(c.frame)].act(np.array([sx * c.length, sy * c.width,
                                                                0.0]) / 2)[:2]
            for c in r.contacts if c.name in contacts for sx in (-1, 1) for sy in (-1, 1)])
        assert np.all(lo > corners.min(axis=0)) and np.all(hi < corners.max(axis=0))
        # the margins take at most 40 % of the extent (cop_margin_fraction 0.2 on each side)
        assert np.all(hi - lo > 0.55 * (corners.max(axis=0) - corners.min(axis=0)))
        assert_assembly_matches(ctrl.stack, ctrl.state, ctrl.layout)


def test_constant_input_writers_run_in_the_fused_call_and_follow_their_setters():
    """Table II's six writers with plan-long inputs run in the plan's one compiled call; a
    setter that replaces an array they read (damping, horizon) makes the stack re-plan, and a
    subclass with its own writer keeps it."""
    from hidyn.tasks.contacts import ContactConstraint

    r = robot("sarcos-lower-body")
    ctrl = Controller(r, build_stack("table2-balance", r, GAINS))
    stack, state = ctrl.stack, ctrl.state
    rng = np.random.default_rng(5)
    state.update(*random_state(r, rng))
    assert_assembly_matches(stack, state, ctrl.layout)
    plan = stack._plan_for(state, ctrl.layout)
    python_writers = {w.__self__.name for calls in plan.calls for w, _ in calls}
    assert python_writers == {"force_regularizer"}
    assert len(plan.fused) == 9  # the force regulariser's target rows stay in Python
    stack.task("contact_constraint").damping = 7.0
    state.update(*random_state(r, rng))
    assert_assembly_matches(stack, state, ctrl.layout)  # fails on a stale address or value
    stack.task("joint_acceleration_limits").horizon = 0.05
    state.update(*random_state(r, rng))
    assert_assembly_matches(stack, state, ctrl.layout)
    momentum = stack.task("momentum")  # targets set between ticks reach the compiled plan
    momentum.com_des = state.com + np.array([0.01, -0.02, 0.005])
    momentum.h_des = np.arange(6.0)
    momentum.D = 3.0
    assert_assembly_matches(stack, state, ctrl.layout)
    posture = stack.task("posture")
    q_ref = pin.integrate(r.model, np.asarray(r.reference_q), 0.1 * rng.normal(size=r.model.nv))
    posture.q_ref = q_ref
    posture.set_velocity_reference(rng.normal(size=r.model.nv), rng.normal(size=r.model.nv))
    posture.P, posture.base_D = 50.0, 3.0
    assert_assembly_matches(stack, state, ctrl.layout)
    regulariser = stack.task("force_regularizer")  # its target rows: written, then zero again
    regulariser.set_target(r.contacts[0].name, [1.0, -2.0, 300.0, 0.5, 0.1, 0.0])
    assert_assembly_matches(stack, state, ctrl.layout)
    regulariser.set_target(r.contacts[0].name, None)
    assert_assembly_matches(stack, state, ctrl.layout)

    class OwnWriter(ContactConstraint):
        def write_rows(self, state, layout, B, b, A, a, prepared=None) -> None:
            ContactConstraint.write_rows(self, state, layout, B, b, A, a, prepared)

    task = stack.task("contact_constraint")
    assert task.fused_rows(state, ctrl.layout, None, None, None, None, None) is not None
    own = OwnWriter(task.contacts if hasattr(task, "contacts") else None)
    assert own.fused_rows(state, ctrl.layout, None, None, None, None, None) is None


def test_table3_internal_force_rows_are_fused_and_follow_the_contact_points():
    r = robot("sarcos-lower-body")
    ctrl = Controller(r, build_stack("table3-tracking", r, GAINS))
    stack, state = ctrl.stack, ctrl.state
    rng = np.random.default_rng(6)
    state.update(*random_state(r, rng))
    assert_assembly_matches(stack, state, ctrl.layout)
    plan = stack._plan_for(state, ctrl.layout)
    writers = {w.__self__.name: w.__name__ for calls in plan.calls for w, _ in calls}
    assert writers["internal_force_regularizer"] == "_refresh_targets", writers
    for _ in range(3):  # new contact points each time: read live by the compiled call
        state.update(*random_state(r, rng))
        assert_assembly_matches(stack, state, ctrl.layout)


def test_table1_swing_foot_rows_are_fused_and_follow_its_targets():
    r = robot("sarcos-full")
    swing = r.contacts[1].name
    ctrl = Controller(r, build_stack("table1-stepping", r, GAINS, swing=swing))
    stack, state = ctrl.stack, ctrl.state
    rng = np.random.default_rng(7)
    state.update(*random_state(r, rng))
    assert_assembly_matches(stack, state, ctrl.layout)  # the target captured at the plan
    plan = stack._plan_for(state, ctrl.layout)
    writers = {w.__self__.name for calls in plan.calls for w, _ in calls}
    frame_tasks = [t for t in stack if type(t).__name__ == "FrameTask"]
    assert frame_tasks and not writers & {t.name for t in frame_tasks}
    task = frame_tasks[0]
    for _ in range(2):
        target = pin.SE3(pin.exp3(0.3 * rng.normal(size=3)), rng.normal(size=3))
        task.set_target(target, rng.normal(size=6), rng.normal(size=6))
        state.update(*random_state(r, rng))
        assert_assembly_matches(stack, state, ctrl.layout)
        assert task.target.isApprox(target)


def _count_plans(monkeypatch):
    from hidyn.controller import stack as stack_module

    made = []
    init = stack_module._Plan.__init__

    def counted(self, *args, **kwargs):
        made.append(1)
        init(self, *args, **kwargs)

    monkeypatch.setattr(stack_module._Plan, "__init__", counted)
    return made


def test_plans_of_structures_that_come_back_serve_again_with_the_same_rows(monkeypatch):
    """A step's changes (a foot unloaded, capped, its contact gone and back, tasks added and
    removed, a CoP margin changed and back), gone through twice at random states: the rows
    are the tasks' own each time, and the second time no plan is made."""
    from hidyn.controller import contact_phases
    from hidyn.tasks import FrameTask

    r = robot("sarcos-lower-body")
    ctrl = Controller(r, build_stack("table2-balance", r, GAINS))
    stack, state = ctrl.stack, ctrl.state
    left, right = (c.name for c in r.contacts)
    swing_task = FrameTask(r.contact(left).frame, P=100.0, D=20.0, name="swing_foot")
    moments: dict = {}
    cop = stack.task("cop_constraint")
    rng = np.random.default_rng(9)

    def check():
        state.update(*random_state(r, rng))
        assert_assembly_matches(stack, state, ctrl.layout)

    def one_step():
        contact_phases.unload(stack, left)
        contact_phases.regularize_moments(stack, left, 10.0, moments)
        cop.margin = 0.015
        check()
        contact_phases.cap_normal_force(stack, left, 200.0)
        check()
        contact_phases.cap_normal_force(stack, left, None)
        contact_phases.release(stack, left)
        contact_phases.release_moments(stack)
        stack.add(swing_task, 2)
        ctrl.set_active_contacts((right,))
        check()
        stack.remove("swing_foot")
        contact_phases.cap_normal_force(stack, left, 0.0)
        contact_phases.regularize_moments(stack, left, 10.0, moments)
        ctrl.set_active_contacts((left, right))
        check()
        contact_phases.cap_normal_force(stack, left, None)
        contact_phases.release_moments(stack)
        cop.margin = 0.003
        check()

    contact_phases.cap_normal_force(stack, left, 0.0)  # the bound in the stack from the start
    contact_phases.cap_normal_force(stack, left, None)
    one_step()
    made = _count_plans(monkeypatch)
    one_step()
    assert made == []  # every plan came from the first time
    # a change that declares no value is new: its plan is made again
    stack.task("friction_pyramid").mu = 0.5
    check()
    assert len(made) == 1
    stack.task("friction_pyramid").mu = 0.6
    check()
    assert len(made) == 2


def test_a_structure_key_follows_the_declared_values_and_counts_the_rest():
    from hidyn.tasks import ForceRegularizer, NormalForceBound

    regulariser = ForceRegularizer()
    start = regulariser.structure_key()
    regulariser.unload("left_foot")
    assert regulariser.structure_key() != start
    regulariser.release("left_foot")
    assert regulariser.structure_key() == start  # back where it was
    regulariser.component_weights = np.ones(6)  # replaces an array a plan may address
    assert regulariser.structure_key() != start
    bound = NormalForceBound()
    bound.set_bound("left_foot", 10.0)
    bound.set_bound("right_foot", 20.0)
    two = bound.structure_key()
    bound.set_bound("left_foot", 30.0)  # a value, written each tick: the same plan
    assert bound.structure_key() == two
    bound.set_bound("left_foot", None)
    bound.set_bound("left_foot", 30.0)  # the rows now in the other order
    assert bound.structure_key() != two
    before = bound.structure_key()
    Task._structure_changed()  # declared on the class: every task's key changes
    assert bound.structure_key() != before and regulariser.structure_key() != start
