"""Tests of hidyn.tasks: layouts, rows of every task, physics consistency, validation."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from hidyn.errors import (
    ConfigurationError,
    FrameNotFoundError,
    InputShapeError,
    NonFiniteInputError,
)
from hidyn.model.state import RobotState
from hidyn.tasks import (
    Blocks,
    CoMTask,
    ContactConstraint,
    CoPConstraint,
    ForceRegularizer,
    FrameTask,
    FrictionPyramid,
    FullDynamics,
    JointAccelerationLimits,
    MinimumNormalForce,
    MomentumTask,
    NewtonEuler,
    NormalForceBound,
    PostureTask,
    Rows,
    TorqueLimits,
    VariableLayout,
    YawFriction,
    stack_rows,
)

CONTACTS = {"left": "lleg_effector_body", "right": "rleg_effector_body"}
SWING = "rarm_effector_body"
SOLES = {"left": (0.2, 0.1), "right": (0.2, 0.1)}


@pytest.fixture(scope="module")
def model() -> pin.Model:
    return pin.buildSampleModelHumanoid()


def make_state(model: pin.Model, seed: int = 0) -> tuple[RobotState, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    lo = np.maximum(model.lowerPositionLimit, -1.0)
    hi = np.minimum(model.upperPositionLimit, 1.0)
    q = pin.randomConfiguration(model, lo, hi)
    v = rng.normal(size=model.nv)
    state = RobotState(model, CONTACTS, [SWING])
    state.update(q, v)
    return state, q, v


def along(model, q, v, a, t):
    return pin.integrate(model, q, v * t + 0.5 * a * t * t), v + a * t


def newton_euler_solution(state: RobotState, layout: VariableLayout, seed: int = 0):
    """Random wrenches and accelerations satisfying Eq. 13 (Newton-Euler)."""
    rng = np.random.default_rng(seed)
    lam = {c: rng.normal(scale=50.0, size=6) for c in layout.active_contacts}
    qdd = rng.normal(size=state.nv)
    rhs = -state.h[:6] + sum(state.frame_jacobian(c)[:, :6].T @ w for c, w in lam.items())
    # Solve the base accelerations so that M_l qdd + h_l = J_{c,l}^T lam.
    qdd[:6] = np.linalg.solve(state.M[:6, :6], rhs - state.M[:6, 6:] @ qdd[6:])
    return qdd, lam


def residual(rows: Rows, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return rows.B @ y + rows.b, rows.A @ y + rows.a


def all_tasks(model):
    return [
        NewtonEuler(),
        TorqueLimits(),
        JointAccelerationLimits(),
        ContactConstraint(damping=2.0, stiffness=3.0),
        CoPConstraint(SOLES, margin=0.01),
        FrictionPyramid(mu=0.5),
        YawFriction(SOLES, mu=0.5),
        MinimumNormalForce(10.0),
        MomentumTask(mode="kinematic"),
        MomentumTask(mode="force", name="momentum_force"),
        MomentumTask(mode="force", components="angular", name="momentum_angular"),
        CoMTask(mode="force"),
        CoMTask(mode="kinematic", name="com_kinematic"),
        PostureTask(pin.neutral(model)),
        FrameTask(SWING, P=[10, 20, 30, 1, 2, 3], D=4.0),
        ForceRegularizer(),
        _bounded(),
    ]


def _bounded() -> NormalForceBound:
    task = NormalForceBound()
    task.set_bound("right", 40.0)
    return task


# --------------------------------------------------------------------------- layout
def test_layout_sizes_and_slices(model):
    state, _, _ = make_state(model)
    red = VariableLayout.for_state(state)
    full = VariableLayout.for_state(state, formulation="full")
    nv, na = state.nv, state.na
    assert red.n == nv + 12 and full.n == 2 * nv - 6 + 12 == nv + 12 + na
    assert red.tau is None and full.tau == slice(nv + 12, nv + 12 + na)
    assert red.contact_slice("right") == slice(nv + 6, nv + 12)
    single = VariableLayout.for_state(state, ["right"])
    assert single.n == nv + 6 and single.contact_slice("right") == slice(nv, nv + 6)
    assert not single.is_active("left")
    with pytest.raises(ConfigurationError, match="contact 'left' is not active"):
        single.contact_slice("left")
    with pytest.raises(ConfigurationError, match="formulation must be 'reduced' or 'full'"):
        VariableLayout(nv, ["left"], "fast")  # type: ignore[arg-type]
    with pytest.raises(FrameNotFoundError, match="unknown contact 'hand'"):
        VariableLayout.for_state(state, ["hand"])
    with pytest.raises(InputShapeError, match=r"y must have shape"):
        red.torques(np.zeros(3), state)


def test_reduced_and_full_give_identical_torques_and_eq1_holds(model):
    state, _, _ = make_state(model, 1)
    red = VariableLayout.for_state(state)
    full = VariableLayout.for_state(state, formulation="full")
    qdd, lam = newton_euler_solution(state, red)
    y_red = red.compose(qdd, lam)
    tau = red.torques(y_red, state)
    y_full = full.compose(qdd, lam, tau)
    np.testing.assert_allclose(full.torques(y_full, state), tau)
    # Eq. 1: M qdd + h = S^T tau + sum_c J_c^T lambda_c.
    lhs = state.M @ qdd + state.h
    rhs = np.r_[np.zeros(6), tau] + sum(state.frame_jacobian(c).T @ w for c, w in lam.items())
    np.testing.assert_allclose(lhs, rhs, atol=1e-8)
    # Eq. 12 and Eq. 13 rows vanish in both formulations.
    for layout, y in ((red, y_red), (full, y_full)):
        for task in (NewtonEuler(), FullDynamics()):
            eq, _ = residual(task.compute(state, layout), y)
            np.testing.assert_allclose(eq, 0, atol=1e-8)
    assert FullDynamics().compute(state, red).n_equalities == 0
    assert FullDynamics().compute(state, full).n_equalities == state.na


def test_every_task_gives_the_same_residuals_in_both_formulations(model):
    state, _, _ = make_state(model, 2)
    red = VariableLayout.for_state(state)
    full = VariableLayout.for_state(state, formulation="full")
    rng = np.random.default_rng(0)
    qdd = rng.normal(size=state.nv)
    lam = {c: rng.normal(size=6) for c in red.active_contacts}
    y_red = red.compose(qdd, lam)
    y_full = full.compose(qdd, lam, red.torques(y_red, state))
    for task in all_tasks(model):
        r_red, r_full = task.compute(state, red), task.compute(state, full)
        assert r_red.n == red.n and r_full.n == full.n
        for x, z in zip(residual(r_red, y_red), residual(r_full, y_full), strict=True):
            np.testing.assert_allclose(x, z, atol=1e-8, err_msg=task.name)


@pytest.mark.parametrize("formulation", ["reduced", "full"])
def test_row_writers_match_the_blocks_at_a_moving_state(model, formulation):
    """Each task's row writer (the compiled kernels the controller runs) gives the rows of its
    blocks (the plain path) at a state with non-zero velocities, where drift terms count; the
    contact constraint also without its anchor (the kernel path). Every task has weight 1, so
    the blocks' weighted rows are the writers' unweighted ones."""
    state, _, v = make_state(model, 6)
    assert np.abs(v).max() > 0.1
    layout = VariableLayout.for_state(state, formulation=formulation)
    scaled = ForceRegularizer(name="scaled_regularizer")  # the per-contact scales' path too
    scaled.set_scale("left", [2.0, 3.0, 5.0, 7.0, 11.0, 13.0])
    scaled.set_target("right", np.arange(1.0, 7.0))
    for task in [*all_tasks(model), ContactConstraint(damping=2.0, name="contact_kernel"),
                 scaled]:
        rows = task.compute(state, layout)
        p, m = task.row_counts(state, layout)
        B, b = np.zeros((p, layout.n)), np.zeros(p)
        A, a = np.zeros((m, layout.n)), np.zeros(m)
        prepared = task.prepare_rows(state, layout, B, b, A, a)
        task.write_rows(state, layout, B, b, A, a, prepared)
        for got, want, label in ((B, rows.B, "B"), (b, rows.b, "b"), (A, rows.A, "A"),
                                 (a, rows.a, "a")):
            scale = 1.0 + np.abs(want).max(initial=0.0)
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * scale,
                                       err_msg=f"{task.name}: {label}")


def test_torque_limits_through_eq14(model):
    state, _, _ = make_state(model, 3)
    red = VariableLayout.for_state(state)
    task = TorqueLimits()
    rows = task.compute(state, red)
    assert rows.n_inequalities == 2 * state.na
    qdd, lam = newton_euler_solution(state, red)
    y = red.compose(qdd, lam)
    tau = red.torques(y, state)
    _, ineq = residual(rows, y)
    np.testing.assert_allclose(ineq, np.r_[tau - state.torque_limits, -tau - state.torque_limits])
    # Infinite bounds produce no rows; custom bounds are validated.
    tmax = np.full(state.na, np.inf)
    tmax[:3] = 5.0
    task.set_limits(tmax)
    assert task.compute(state, red).n_inequalities == 6
    with pytest.raises(ConfigurationError, match="tau_min must be <= tau_max"):
        task.set_limits(np.ones(state.na), 2 * np.ones(state.na))
    with pytest.raises(InputShapeError, match=r"tau_max has shape \(3,\), the robot has na=28"):
        TorqueLimits(np.ones(3)).compute(state, red)


def test_torque_limits_back_off_keeps_the_rows_inside_the_bounds(model):
    state, _, _ = make_state(model, 3)
    red = VariableLayout.for_state(state)
    qdd, lam = newton_euler_solution(state, red)
    y = red.compose(qdd, lam)
    tau = red.torques(y, state)
    tmax = np.array(state.torque_limits)
    tmax[0], tmax[1] = np.inf, 5.0
    tmin = -tmax
    tmin[1] = 5.0  # a torque pinned to 5 N m: the bounds meet there, not cross
    task = TorqueLimits(tmax, tmin, back_off=1e-6)
    lo, up = task.bounds(state)
    assert up[0] == np.inf and lo[0] == -np.inf and lo[1] == up[1] == 5.0
    np.testing.assert_allclose(up[2:], tmax[2:] * (1 - 1e-6), rtol=1e-15)
    np.testing.assert_allclose(lo[2:], tmin[2:] * (1 - 1e-6), rtol=1e-15)
    _, ineq = residual(task.compute(state, red), y)
    finite = np.isfinite(tmax)
    np.testing.assert_allclose(ineq, np.r_[tau[finite] - up[finite], lo[finite] - tau[finite]],
                               atol=1e-9)
    for bad in (-1e-9, 2e-3, np.nan):
        with pytest.raises(ConfigurationError, match="back_off"):
            TorqueLimits(back_off=bad)


# ----------------------------------------------------------------------- contacts
def test_contact_constraint_matches_finite_difference_of_frame_velocity(model):
    state, q, v = make_state(model, 4)
    layout = VariableLayout.for_state(state)
    probe = RobotState(model, CONTACTS, [SWING])
    a = np.random.default_rng(1).normal(size=state.nv)
    y = layout.compose(a, {c: np.zeros(6) for c in CONTACTS})
    eq, _ = residual(ContactConstraint().compute(state, layout), y)
    dt = 1e-6
    for i, c in enumerate(CONTACTS):
        probe.update(*along(model, q, v, a, dt))
        Vp = probe.frame_velocity(c).copy()
        probe.update(*along(model, q, v, a, -dt))
        fd = (Vp - probe.frame_velocity(c)) / (2 * dt)
        np.testing.assert_allclose(eq[6 * i : 6 * i + 6], fd, atol=1e-5 * (1 + abs(fd).max()))
    # Damping adds D V; a contact that is not active gives no rows.
    damped = ContactConstraint(damping=3.0).compute(state, layout)
    np.testing.assert_allclose(
        residual(damped, y)[0] - eq,
        np.r_[3.0 * state.frame_velocity("left"), 3.0 * state.frame_velocity("right")],
        atol=1e-8,
    )
    single = VariableLayout.for_state(state, ["right"])
    assert ContactConstraint().compute(state, single).n_equalities == 6
    assert ContactConstraint(["left"]).compute(state, single).n_equalities == 0


def sole_wrench(R: np.ndarray, cop: tuple[float, float], f_s: np.ndarray, mz: float = 0.0):
    """LWA wrench at the sole origin of a force f_s (sole frame) applied at the sole point cop."""
    p = np.array([cop[0], cop[1], 0.0])
    m_s = np.cross(p, f_s) + np.array([0, 0, mz])
    return np.r_[R @ f_s, R @ m_s]


def test_cop_rows_inside_and_outside_the_sole(model):
    state, _, _ = make_state(model, 5)
    layout = VariableLayout.for_state(state, ["left"])
    task = CoPConstraint({"left": (0.2, 0.1)}, margin=0.01)
    rows = task.compute(state, layout)
    assert rows.n_inequalities == 4 and rows.n_equalities == 0
    R = state.frame_placement("left").rotation  # random configuration: a tilted sole
    assert abs(R[2, 2]) < 0.999
    f_s = np.array([5.0, -3.0, 300.0])
    qdd = np.zeros(state.nv)

    def worst(cop):
        y = layout.compose(qdd, {"left": sole_wrench(R, cop, f_s, mz=2.0)})
        return residual(rows, y)[1].max()

    assert worst((0.0, 0.0)) < 0
    assert worst((0.085, 0.035)) < 0  # inside the 1 cm margin
    assert worst((0.095, 0.0)) > 0  # inside the sole, inside the margin band
    assert worst((0.15, 0.0)) > 0
    assert worst((0.0, -0.06)) > 0
    assert worst((-0.12, 0.0)) > 0
    # The CoP of a wrench, recovered from the sole-frame moments, is what the rows bound.
    y = layout.compose(qdd, {"left": sole_wrench(R, (0.09, 0.0), f_s)})
    np.testing.assert_allclose(residual(rows, y)[1][0], 300.0 * (0.09 - 0.09), atol=1e-8)


def test_cop_rows_for_a_tilted_sole_on_a_balance_board(model):
    """Tilt the whole robot by 9.5 degrees: the CoP condition must rotate with it."""
    state, q, v = make_state(model, 6)
    board = pin.SE3(pin.rpy.rpyToMatrix(np.deg2rad(9.5), 0.0, 0.0), np.zeros(3))
    base = pin.XYZQUATToSE3(q[:7])
    q_tilted = q.copy()
    q_tilted[:7] = pin.SE3ToXYZQUAT(board * base)
    state.update(q_tilted, v)
    layout = VariableLayout.for_state(state)
    task = CoPConstraint(SOLES)
    rows = task.compute(state, layout)
    for c in CONTACTS:
        R = state.frame_placement(c).rotation
        f_s = np.array([0.0, 0.0, 200.0])
        others = {o: sole_wrench(state.frame_placement(o).rotation, (0, 0), f_s) for o in CONTACTS}
        inside = dict(others, **{c: sole_wrench(R, (0.05, 0.02), f_s)})
        outside = dict(others, **{c: sole_wrench(R, (0.05, 0.07), f_s)})
        zero = np.zeros(state.nv)
        assert residual(rows, layout.compose(zero, inside))[1].max() < 0
        assert residual(rows, layout.compose(zero, outside))[1].max() > 0


def test_friction_pyramid_and_minimum_normal_force(model):
    state, _, _ = make_state(model, 7)
    layout = VariableLayout.for_state(state)
    friction = FrictionPyramid(mu=0.5)
    normal = MinimumNormalForce(f_min=20.0)
    fr, nr = friction.compute(state, layout), normal.compute(state, layout)
    assert fr.n_inequalities == 8 and nr.n_inequalities == 2
    zero = np.zeros(state.nv)
    for f_s, ok_friction, ok_normal in [
        ([10.0, 10.0, 100.0], True, True),
        ([49.0, -49.0, 100.0], True, True),
        ([51.0, 0.0, 100.0], False, True),
        ([0.0, -60.0, 100.0], False, True),
        ([0.0, 0.0, 10.0], True, False),
        ([0.0, 0.0, -10.0], False, False),
    ]:
        lam = {
            c: sole_wrench(state.frame_placement(c).rotation, (0, 0), np.array(f_s))
            for c in CONTACTS
        }
        y = layout.compose(zero, lam)
        assert (residual(fr, y)[1].max() <= 0) == ok_friction, f_s
        assert (residual(nr, y)[1].max() <= 0) == ok_normal, f_s


def _corner_wrench(size, mu, rng):
    """A random sole-frame wrench ``[f; m]`` about the sole centre from forces at the four
    corners of a ``size`` (length, width) sole, each inside its friction pyramid."""
    X, Y = 0.5 * size[0], 0.5 * size[1]
    wrench = np.zeros(6)
    for px, py in ((X, Y), (X, -Y), (-X, Y), (-X, -Y)):
        fz = rng.uniform(0.0, 200.0) * rng.choice([0.0, 1.0], p=[0.2, 0.8])
        f = np.array([rng.uniform(-mu, mu) * fz, rng.uniform(-mu, mu) * fz, fz])
        wrench[:3] += f
        wrench[3:] += np.cross([px, py, 0.0], f)
    return wrench


def _yaw_range(wrench, size, mu):
    """Caron et al.'s closed-form yaw-moment interval of a sole-frame wrench (ICRA 2015)."""
    X, Y = 0.5 * size[0], 0.5 * size[1]
    fx, fy, fz, mx, my, _ = wrench
    low = -mu * (X + Y) * fz + abs(Y * fx - mu * mx) + abs(X * fy - mu * my)
    high = mu * (X + Y) * fz - abs(Y * fx + mu * mx) - abs(X * fy + mu * my)
    return low, high


def test_yaw_friction_holds_every_wrench_of_corner_forces_and_no_more(model):
    """Wrenches made of corner forces inside their friction pyramids meet the yaw rows (at a
    tilted sole); the rows are tight: the yaw moment just beyond the closed-form bound
    breaks a row, just inside it meets all; a sole loaded on a corner holds no yaw moment."""
    state, _, _ = make_state(model, 3)
    layout = VariableLayout.for_state(state)
    mu = 0.5
    task = YawFriction(SOLES, mu=mu)
    rows = task.compute(state, layout)
    assert rows.n_inequalities == 16
    zero = np.zeros(state.nv)
    rng = np.random.default_rng(0)

    def worst_row(local: dict) -> float:
        lam = {}
        for c, w in local.items():
            R = state.frame_placement(c).rotation
            lam[c] = np.r_[R @ w[:3], R @ w[3:]]
        return float(residual(rows, layout.compose(zero, lam))[1].max())

    size = SOLES["left"]
    for _ in range(200):
        w = {c: _corner_wrench(SOLES[c], mu, rng) for c in CONTACTS}
        assert worst_row(w) <= 1e-9
        low, high = _yaw_range(w["left"], size, mu)
        assert low <= w["left"][5] + 1e-9 and w["left"][5] <= high + 1e-9
        for mz, ok in ((high + 0.5, False), (low - 0.5, False),
                       (0.5 * (low + high), True)):
            probe = {"left": w["left"].copy(), "right": np.zeros(6)}
            probe["left"][5] = mz
            assert (worst_row(probe) <= 1e-9) == ok, (mz, low, high)
    # all of 100 N on the front-left corner: no yaw moment can be held
    corner = np.r_[0.0, 0.0, 100.0, 100.0 * 0.5 * size[1], -100.0 * 0.5 * size[0], 0.0]
    assert worst_row({"left": corner, "right": np.zeros(6)}) <= 1e-9
    corner[5] = 1e-3 * 100.0
    assert worst_row({"left": corner, "right": np.zeros(6)}) > 0.0


# -------------------------------------------------------------------------- motion
def test_momentum_force_form_equals_kinematic_form_under_newton_euler(model):
    """Eq. 19 and Eq. 18 agree when (qdd, lambda) satisfy Eq. 13: a physics check."""
    state, _, _ = make_state(model, 8)
    for active in (list(CONTACTS), ["left"]):
        layout = VariableLayout.for_state(state, active)
        qdd, lam = newton_euler_solution(state, layout, seed=3)
        y = layout.compose(qdd, lam)
        for components in ("both", "linear", "angular"):
            kin = MomentumTask(mode="kinematic", components=components, com_des=np.zeros(3))
            force = MomentumTask(mode="force", components=components, com_des=np.zeros(3))
            e_kin, _ = residual(kin.compute(state, layout), y)
            e_force, _ = residual(force.compute(state, layout), y)
            np.testing.assert_allclose(e_kin, e_force, atol=1e-7 * (1 + abs(e_kin).max()))
        com_k = CoMTask(mode="kinematic", com_des=[0.1, 0, 0.8]).compute(state, layout)
        com_f = CoMTask(mode="force", com_des=[0.1, 0, 0.8]).compute(state, layout)
        np.testing.assert_allclose(
            state.mass * residual(com_k, y)[0], residual(com_f, y)[0], atol=1e-7
        )


def test_momentum_rows_match_numerical_momentum_rate(model):
    state, q, v = make_state(model, 9)
    layout = VariableLayout.for_state(state)
    task = MomentumTask(P=[1, 2, 3], D=[4, 5, 6, 7, 8, 9], com_des=[0.3, -0.2, 0.5])
    a = np.random.default_rng(2).normal(size=state.nv)
    y = layout.compose(a, None)
    probe = RobotState(model, CONTACTS)
    dt = 1e-6
    probe.update(*along(model, q, v, a, dt))
    hp = probe.centroidal_momentum.copy()
    probe.update(*along(model, q, v, a, -dt))
    hdot = (hp - probe.centroidal_momentum) / (2 * dt)
    # Eq. 17.
    expected_ref = np.r_[
        np.array([1, 2, 3]) * state.mass * (np.array([0.3, -0.2, 0.5]) - state.com), np.zeros(3)
    ] + np.arange(4, 10) * (0 - state.centroidal_momentum)
    np.testing.assert_allclose(task.reference(state), expected_ref)
    eq, _ = residual(task.compute(state, layout), y)
    np.testing.assert_allclose(eq, hdot - expected_ref, atol=1e-5 * (1 + abs(hdot).max()))


def test_com_task_reference_and_capture(model):
    state, _, _ = make_state(model, 10)
    layout = VariableLayout.for_state(state)
    task = CoMTask(P=4.0, D=2.0, mode="kinematic")
    task.compute(state, layout)
    np.testing.assert_allclose(task.com_des, state.com)  # captured at first compute
    task.set_target(state.com + [0.01, 0, 0], velocity=[0, 0.1, 0], acceleration=[0, 0, 1.0])
    expected = np.array([0, 0, 1.0]) + 2.0 * (np.array([0, 0.1, 0]) - state.com_velocity)
    expected += 4.0 * np.array([0.01, 0, 0])
    np.testing.assert_allclose(task.reference(state), expected, atol=1e-12)
    rows = task.compute(state, layout)
    y = layout.compose(np.zeros(state.nv), None)
    np.testing.assert_allclose(residual(rows, y)[0], state.com_drift - expected)


def test_posture_task(model):
    state, q, v = make_state(model, 11)
    layout = VariableLayout.for_state(state)
    q_ref = q.copy()
    q_ref[7:] += 0.1
    task = PostureTask(q_ref, P=10.0, D=2.0)
    rows = task.compute(state, layout)
    assert rows.n_equalities == state.na + 6  # the paper's "14 + 6 eq"
    ref = task.reference(state)
    np.testing.assert_allclose(ref[6:], 10.0 * 0.1 - 2.0 * v[6:], atol=1e-10)
    np.testing.assert_allclose(ref[:3], 0.0)  # base position not servoed by default
    np.testing.assert_allclose(ref[3:6], -2.0 * v[3:6], atol=1e-10)  # same base orientation
    y = layout.compose(ref, None)
    np.testing.assert_allclose(residual(rows, y)[0], 0, atol=1e-12)
    # Base orientation error: a rotation about z of the reference base gives +P angle.
    q_rot = q.copy()
    q_rot[:7] = pin.SE3ToXYZQUAT(
        pin.XYZQUATToSE3(q[:7]) * pin.SE3(pin.rpy.rpyToMatrix(0, 0, 0.2), np.zeros(3))
    )
    task.q_ref = q_rot
    np.testing.assert_allclose(task.reference(state)[5], 10.0 * 0.2 - 2.0 * v[5], atol=1e-10)
    joints_only = PostureTask(q_ref, include_base=False, name="joints")
    assert joints_only.compute(state, layout).n_equalities == state.na
    with pytest.raises(InputShapeError, match=r"'posture': q_ref must have shape \(35,\)"):
        task.q_ref = q[:10]


def test_frame_task_pd_and_drift(model):
    state, _, _ = make_state(model, 12)
    layout = VariableLayout.for_state(state)
    oMf = state.frame_placement(SWING)
    target = pin.SE3(
        pin.rpy.rpyToMatrix(0, 0, 0.1) @ oMf.rotation, oMf.translation + [0.02, 0, 0.1]
    )
    task = FrameTask(SWING, P=[1, 2, 3, 4, 5, 6], D=0.0, target=target)
    np.testing.assert_allclose(task.error(state), [0.02, 0, 0.1, 0, 0, 0.1], atol=1e-12)
    a = np.random.default_rng(3).normal(size=state.nv)
    y = layout.compose(a, None)
    eq, _ = residual(task.compute(state, layout), y)
    predicted = state.frame_jacobian(SWING) @ a + state.frame_drift(SWING)
    np.testing.assert_allclose(eq, predicted - np.array([1, 2, 3, 4, 5, 6]) * task.error(state))
    with pytest.raises(FrameNotFoundError, match="'no_frame' was not registered"):
        FrameTask("no_frame").compute(state, layout)


def test_joint_acceleration_limits_reach_the_limit_at_the_horizon(model):
    state, _, _ = make_state(model, 13)
    layout = VariableLayout.for_state(state)
    task = JointAccelerationLimits(horizon=0.05, max_acceleration=1e6)
    qdd_min, qdd_max = task.bounds(state)
    T = 0.05
    q_end = state.q_joints + state.v_joints * T + 0.5 * qdd_max * T * T
    np.testing.assert_allclose(q_end, state.joint_position_upper, atol=1e-9)
    assert (qdd_min <= qdd_max).all()
    clipped = JointAccelerationLimits(horizon=0.05, max_acceleration=50.0)
    lo, hi = clipped.bounds(state)
    assert (np.abs(lo) <= 50).all() and (np.abs(hi) <= 50).all() and (lo <= hi).all()
    rows = clipped.compute(state, layout)
    y = layout.compose(np.r_[np.zeros(6), (lo + hi) / 2], None)
    assert residual(rows, y)[1].max() <= 0
    y = layout.compose(np.r_[np.zeros(6), hi + 1.0], None)
    assert residual(rows, y)[1].max() > 0


# -------------------------------------------------------------------------- forces
def test_force_regularizer_and_unloading(model):
    state, _, _ = make_state(model, 14)
    layout = VariableLayout.for_state(state)
    task = ForceRegularizer()
    rows = task.compute(state, layout)
    assert rows.n_equalities == 10  # normal force free by default
    zero = np.zeros(state.nv)
    normal_only = {
        c: sole_wrench(state.frame_placement(c).rotation, (0, 0), np.array([0, 0, 300.0]))
        for c in CONTACTS
    }
    np.testing.assert_allclose(residual(rows, layout.compose(zero, normal_only))[0], 0, atol=1e-10)
    task.unload("right")
    rows = task.compute(state, layout)
    assert rows.n_equalities == 5 + 6 and task.unloading == {"right"}
    res = residual(rows, layout.compose(zero, normal_only))[0]
    np.testing.assert_allclose(res[:5], 0, atol=1e-10)
    np.testing.assert_allclose(res[5:], [0, 0, 300.0, 0, 0, 0], atol=1e-10)  # sole frame
    task.release("right")
    task.set_target("left", [0, 0, 0, 0, 0, 0])
    task.component_weights = np.ones(6)
    assert task.compute(state, layout).n_equalities == 12  # Table II: 2 x 6 eq


def test_force_regularizer_scales_its_rows_per_contact(model):
    """``set_scale``: a contact's rows (and its target's) times its factors, the other's
    unchanged; not while the contact is unloaded; None restores; bad factors refused."""
    state, _, _ = make_state(model, 14)
    layout = VariableLayout.for_state(state)
    task = ForceRegularizer()
    plain = task.compute(state, layout)
    factors = np.array([2.0, 3.0, 5.0, 7.0, 11.0, 13.0])
    task.set_scale("left", factors)
    scaled = task.compute(state, layout)
    keep = factors[task.component_weights > 0]
    np.testing.assert_allclose(scaled.B[:5], keep[:, None] * plain.B[:5])
    np.testing.assert_allclose(scaled.B[5:], plain.B[5:])
    task.set_target("left", np.arange(6.0))
    with_target = task.compute(state, layout)
    np.testing.assert_allclose(with_target.b[:5], -(keep * np.arange(6.0)[[0, 1, 3, 4, 5]]))
    task.set_target("left", None)
    task.unload("left")
    np.testing.assert_allclose(task.compute(state, layout).B[:6, :],
                               ForceRegularizer(component_weights=np.ones(6)).compute(
                                   state, layout).B[:6, :])
    task.release("left")
    task.set_scale("left", None)
    np.testing.assert_allclose(task.compute(state, layout).B, plain.B)
    for bad in ([1.0] * 5, [1.0, 1.0, 1.0, 0.0, 1.0, 1.0], [np.nan] * 6):
        with pytest.raises(ConfigurationError, match="scale of 'left'"):
            task.set_scale("left", bad)
    # a caller's checked factors (every tick): the same rows, and copied, not referenced
    mine = factors.copy()
    task.set_scale("left", mine, checked=True)
    mine[:] = 1.0
    np.testing.assert_array_equal(task.compute(state, layout).B, scaled.B)
    task.set_scale("left", mine, checked=True)  # into the array it holds
    np.testing.assert_allclose(task.compute(state, layout).B, plain.B)


def test_minimum_normal_force_exemptions_and_contact_count(model):
    """``exempt`` zeroes one contact's minimum, ``min_contacts`` every minimum below that many
    active contacts; the rows stay."""
    state, _, _ = make_state(model, 14)
    layout = VariableLayout.for_state(state)
    task = MinimumNormalForce(30.0, min_contacts=2)
    rows = task.compute(state, layout)
    assert rows.n_inequalities == 2
    np.testing.assert_allclose(rows.a, [30.0, 30.0])
    task.exempt("right")
    np.testing.assert_allclose(task.compute(state, layout).a, [30.0, 0.0])
    assert task.exempted == {"right"}
    task.exempt("right", False)
    one = VariableLayout.for_state(state, active_contacts=("left",))
    np.testing.assert_allclose(task.compute(state, one).a, [0.0])
    assert MinimumNormalForce(30.0).compute(state, one).a.tolist() == [30.0]
    with pytest.raises(ConfigurationError, match="min_contacts"):
        MinimumNormalForce(1.0, min_contacts=0)


# ------------------------------------------------------------- rows, weights, stacking
def test_weights_scale_rows_and_stack(model):
    state, _, _ = make_state(model, 15)
    layout = VariableLayout.for_state(state)
    task = CoMTask(mode="kinematic")
    r1 = task.compute(state, layout)
    task.weight = [1.0, 2.0, 3.0]
    r2 = task.compute(state, layout)
    np.testing.assert_allclose(r2.B, np.array([1, 2, 3])[:, None] * r1.B)
    np.testing.assert_allclose(r2.b, np.array([1, 2, 3]) * r1.b)
    task.weight = [1.0, 2.0]
    with pytest.raises(
        InputShapeError, match="'com': weight has shape \\(2,\\) but the task has 3 rows"
    ):
        task.compute(state, layout)
    with pytest.raises(ConfigurationError, match="'com': weight must be > 0"):
        task.weight = -1.0
    A, a, B, b = stack_rows([r1, FrictionPyramid().compute(state, layout)], layout.n)
    assert A.shape == (8, layout.n) and a.shape == (8,) and B.shape == (3, layout.n)
    A, a, B, b = stack_rows([], layout.n)
    assert A.shape == (0, layout.n) and B.shape == (0, layout.n) and a.shape == b.shape == (0,)
    with pytest.raises(InputShapeError, match="stack_rows: task 'com' has"):
        stack_rows([r1], layout.n + 1)


def test_blocks_naming_an_inactive_contact_are_rejected(model):
    state, _, _ = make_state(model, 16)
    layout = VariableLayout.for_state(state, ["left"])
    blk = Blocks("equality", c=np.zeros(1), lam={"right": np.zeros((1, 6))})
    with pytest.raises(ConfigurationError, match="contact 'right' is not active"):
        layout.to_matrix(blk, state)


def test_compute_before_update_is_an_error(model):
    state = RobotState(model, CONTACTS)
    layout = VariableLayout.for_state(state)
    with pytest.raises(ConfigurationError, match=r"'newton_euler': RobotState.update\(q, v\)"):
        NewtonEuler().compute(state, layout)


@pytest.mark.parametrize(
    "make, error, message",
    [
        (lambda: CoMTask(P=-1.0), ConfigurationError, r"task 'com': gain P must be >= 0"),
        (
            lambda: CoMTask(D=[1.0, 2.0]),
            InputShapeError,
            r"task 'com': gain D must be a scalar or have shape \(3,\)",
        ),
        (lambda: MomentumTask(D=np.nan), NonFiniteInputError, r"task 'momentum': gain D holds NaN"),
        (
            lambda: MomentumTask(com_des=[0, 0]),
            InputShapeError,
            r"'momentum': com_des must have shape \(3,\)",
        ),
        (
            lambda: MomentumTask(mode="dynamic"),
            ConfigurationError,
            r"mode must be 'kinematic' or 'force'",
        ),
        (lambda: MomentumTask(components="up"), ConfigurationError, r"components must be 'both'"),
        (
            lambda: FrameTask("f", P=[1, 2, 3]),
            InputShapeError,
            r"'frame:f': gain P must be a scalar or have shape \(6,\)",
        ),
        (
            lambda: FrameTask("f", target="here"),
            ConfigurationError,
            r"target must be a pinocchio.SE3",
        ),
        (
            lambda: FrictionPyramid(mu=0.0),
            ConfigurationError,
            r"'friction_pyramid': mu must be finite and > 0",
        ),
        (
            lambda: MinimumNormalForce(f_min=-1),
            ConfigurationError,
            r"f_min must be finite and >= 0",
        ),
        (
            lambda: CoPConstraint({"l": (0.2, 0.1)}, margin=0.05),
            ConfigurationError,
            r"margin 0.05 \[m\] must be < half",
        ),
        (
            lambda: CoPConstraint({"l": (0.2,)}),
            InputShapeError,
            r"sole size of 'l' must be \(length, width\)",
        ),
        (lambda: ContactConstraint(damping=-1), ConfigurationError, r"gain damping must be >= 0"),
        (lambda: JointAccelerationLimits(horizon=0.0), ConfigurationError, r"horizon must be > 0"),
        (
            lambda: JointAccelerationLimits(max_acceleration=np.inf),
            ConfigurationError,
            r"max_acceleration must be finite",
        ),
        (
            lambda: PostureTask(np.zeros(35)),
            ConfigurationError,
            r"'posture': q_ref has a zero base quaternion",
        ),
        (
            lambda: PostureTask(pin.neutral(pin.buildSampleModelHumanoid()), P=-2),
            ConfigurationError,
            r"'posture': gain P",
        ),
        (
            lambda: ForceRegularizer(["left"]).unload("right"),
            ConfigurationError,
            r"cannot unload 'right'",
        ),
        (lambda: NewtonEuler(name=""), ConfigurationError, r"task name must be a non-empty string"),
    ],
)
def test_parameter_validation_messages(make, error, message):
    with pytest.raises(error, match=message):
        make()


def test_table_ii_hierarchy_on_a_loaded_robot_stands_in_both_formulations():
    """End to end with the robot loader and the cascade (skipped if either is unavailable)."""
    robots = pytest.importorskip("hidyn.model.robots")
    cascade = pytest.importorskip("hidyn.hqp.cascade")
    level_mod = pytest.importorskip("hidyn.hqp.level")
    robot = robots.load_robot("talos-legs")
    state = RobotState(robot.model, {c.name: c.frame for c in robot.contacts})
    q = np.array(robot.reference_q)
    state.update(q, np.zeros(state.nv))
    soles = {c.name: (c.length, c.width) for c in robot.contacts}
    torques = []
    for formulation in ("reduced", "full"):
        layout = VariableLayout.for_state(state, formulation=formulation)
        hierarchy = [
            [NewtonEuler(), FullDynamics(), TorqueLimits(), ContactConstraint(),
             CoPConstraint(soles), FrictionPyramid(), JointAccelerationLimits()],
            [MomentumTask(), PostureTask(q), ForceRegularizer()],
        ]  # fmt: skip
        levels = []
        for i, tasks in enumerate(hierarchy):
            A, a, B, b = stack_rows([t.compute(state, layout) for t in tasks], layout.n)
            levels.append(level_mod.Level(A=A, a=a, B=B, b=b, name=f"priority {i + 1}"))
        y = cascade.solve_hierarchy(levels, layout.n).y
        wrenches = layout.wrenches(y)
        # Standing still: the feet carry the weight and the CoM barely accelerates (the
        # momentum task trades off against the force regulariser at the same priority).
        total_fz = sum(w[2] for w in wrenches.values())
        assert total_fz == pytest.approx(-state.mass * state.gravity[2], rel=1e-3)
        assert np.abs(state.com_jacobian @ layout.accelerations(y)).max() < 0.05
        eq, _ = residual(NewtonEuler().compute(state, layout), y)
        np.testing.assert_allclose(eq, 0, atol=1e-6)
        torques.append(layout.torques(y, state))
    np.testing.assert_allclose(torques[0], torques[1], atol=1e-5)


def test_normal_force_bound_caps_the_normal_force(model):
    from hidyn.controller.stack import Stack

    state, _, _ = make_state(model, 5)
    layout = VariableLayout.for_state(state)
    task = NormalForceBound()
    assert task.compute(state, layout).n_inequalities == 0  # no bound, no row
    task.set_bound("right", 50.0)
    rows = task.compute(state, layout)
    assert rows.n_inequalities == 1 and task.bounds == {"right": 50.0}
    zero = np.zeros(state.nv)
    for fz, sign in ((30.0, -1.0), (80.0, 1.0)):
        lam = {c: sole_wrench(state.frame_placement(c).rotation, (0, 0), np.array([0, 0, fz]))
               for c in CONTACTS}
        ineq = residual(rows, layout.compose(zero, lam))[1]
        np.testing.assert_allclose(ineq, [fz - 50.0])
        assert np.sign(ineq[0]) == sign
    # the stack's fast path writes the same rows, and follows a bound changed between ticks
    stack = Stack()
    stack.add(task, 1)
    task.set_bound("right", 10.0)
    level = stack.build_levels(state, layout)[0]
    ref = task.compute(state, layout)
    np.testing.assert_allclose(level.A, ref.A, atol=1e-12)
    np.testing.assert_allclose(level.a, ref.a, atol=1e-12)
    task.set_bound("right", None)
    assert task.compute(state, layout).n_inequalities == 0
    with pytest.raises(ConfigurationError, match="must be a finite number >= 0"):
        task.set_bound("left", -1.0)
