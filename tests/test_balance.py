"""The designed momentum feedback of hidyn.controller.balance: LQR and capture-point laws on the
linearised centroidal dynamics, the support's CoP limits, gains recomputed on support change."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from hidyn.controller.balance import BalanceDesign, DesignedMomentumTask, lqr_axis_gains
from hidyn.controller.controller import Controller
from hidyn.controller.paper_stacks import StackGains, build_stack
from hidyn.errors import ConfigurationError, StackError
from hidyn.model.robots import load_robot
from hidyn.tasks import MomentumTask

A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
B = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])


@pytest.fixture(scope="module")
def sarcos():
    return load_robot("sarcos-lower-body")


def _limit(task, a, tau, l, xy, z, m, g, lo, hi):
    """The compiled CoP limits with ``task``'s design: ``(a, tau, cop, saturated)``."""
    from hidyn.controller.balance_kernels import design_params, limit_cop

    a, tau, cop = np.array(a, dtype=float), np.array(tau, dtype=float), np.zeros(2)
    saturated = limit_cop(a, tau, np.asarray(l, dtype=float), np.asarray(xy, dtype=float), z,
                          m, g, np.asarray(lo, dtype=float), np.asarray(hi, dtype=float),
                          design_params(task.active_design)[1], cop)
    return a, tau, cop, saturated


def test_lqr_gains_stabilise_and_soften_on_a_narrow_support():
    design = BalanceDesign()
    wide = lqr_axis_gains(51.0, 0.53, 0.12, design)
    narrow = lqr_axis_gains(51.0, 0.53, 0.04, design)
    for K in (wide, narrow):
        assert K.shape == (2, 3)
        assert np.linalg.eigvals(A - B @ K).real.max() < -1.0
    # CoM stiffness and damping of the acceleration row: positive, lower where the CoP has
    # less room; the angular row leans on angular momentum more where the CoP has less room
    assert wide[0, 0] > narrow[0, 0] > 0 and wide[0, 1] > narrow[0, 1] > 0
    assert -narrow[1, 0] > -wide[1, 0] > 0
    with pytest.raises(ConfigurationError, match="support extent"):
        lqr_axis_gains(51.0, 0.53, 0.0, design)
    with pytest.raises(ConfigurationError, match="balance law"):
        BalanceDesign(law="mpc")
    with pytest.raises(ConfigurationError, match="finite and > 0"):
        BalanceDesign(max_com_error=0.0)
    with pytest.raises(StackError, match="unknown balance law 'lq'"):
        StackGains(balance="lq")


def _true_state(robot, q, v):
    """CoM [m], CoM velocity [m/s], centroidal momentum [kg m/s; kg m^2/s] at the CoM (world
    axes) and the soles' mean height [m], from pinocchio directly (not hidyn's state)."""
    model = robot.model
    data = model.createData()
    pin.centerOfMass(model, data, q, v)
    hg = pin.computeCentroidalMomentum(model, data, q, v)
    pin.framesForwardKinematics(model, data, q)
    sole_z = np.mean([data.oMf[model.getFrameId(c.frame)].translation[2]
                      for c in robot.contacts])
    return data.com[0].copy(), data.vcom[0].copy(), np.r_[hg.linear, hg.angular], sole_z


def _care_gain(A, B, Q, R, N):
    """LQR gain of ``x' = A x + B u`` with cost ``x'Qx + u'Ru + 2 x'N u``, from the stable
    invariant subspace of the Hamiltonian matrix (not a Riccati solver)."""
    Ri = np.linalg.inv(R)
    A_ = A - B @ Ri @ N.T
    Q_ = Q - N @ Ri @ N.T
    H = np.block([[A_, -B @ Ri @ B.T], [-Q_, -A_.T]])
    w, V = np.linalg.eig(H)
    stable = V[:, w.real < 0]
    n = A.shape[0]
    assert stable.shape[1] == n
    P = np.real(stable[n:] @ np.linalg.inv(stable[:n]))
    return Ri @ (B.T @ P + N.T)


def _independent_lqr_gain(m, z, half, d, g=9.81):
    """The gain of the model the module doc states, built from the Bryson scales as one output
    vector ``y = [e/s_e, v/s_v, l/s_l, a/s_a, tau/s_tau, (p - c)/half]`` (cost ``|y|^2``)."""
    # y = Cy [e, v, l] + Dy [a, tau]; the CoP excursion p - c = e - (z a + tau / m) / g
    Cy = np.zeros((6, 3))
    Dy = np.zeros((6, 2))
    Cy[0, 0], Cy[1, 1], Cy[2, 2] = 1 / d.max_com_error, 1 / d.max_com_velocity, \
        1 / d.max_angular_momentum
    Dy[3, 0], Dy[4, 1] = 1 / d.max_acceleration, 1 / d.max_angular_rate
    Cy[5, 0] = 1 / half
    Dy[5] = [-z / (g * half), -1 / (m * g * half)]
    return _care_gain(A, B, Cy.T @ Cy, Dy.T @ Dy, Cy.T @ Dy)


def _support_half_extents(robot, q, design):
    """[m] (2,) half-extents of the box around both soles' corners less the design's heel, toe
    and side margins (the CoP excursion scales of the double-support LQR)."""
    model, data = robot.model, robot.model.createData()
    pin.framesForwardKinematics(model, data, q)
    soles = [data.oMf[model.getFrameId(c.frame)] for c in robot.contacts]
    corners = np.array([P.act(np.array([sx * c.length / 2, sy * c.width / 2, 0.0]))[:2]
                        for P, c in zip(soles, robot.contacts) for sx in (-1, 1)
                        for sy in (-1, 1)])
    extent = corners.max(axis=0) - corners.min(axis=0)
    return 0.5 * (extent - [design.cop_margin + design.toe_margin, 2 * design.side_margin])


def _pushed(robot, seed, scale):
    """The reference posture moving: a random generalised velocity (base and joints)."""
    rng = np.random.default_rng(seed)
    return np.asarray(robot.reference_q), scale * rng.normal(size=robot.model.nv)


def _law_task(robot, law):
    # no integral (it would advance at every evaluation): the law's output alone
    stack = build_stack("table2-balance", robot, StackGains(balance=law, momentum_I=0.0))
    ctrl = Controller(robot, stack)
    q = np.asarray(robot.reference_q)
    ctrl.step(q, np.zeros(robot.model.nv))
    return ctrl, stack.task("momentum")



@pytest.mark.parametrize("design", [BalanceDesign(), BalanceDesign().for_support(1),
                                    BalanceDesign(max_com_error=0.5, max_acceleration=1.0)],
                         ids=["double", "single", "soft"])
def test_lqr_gains_match_the_hamiltonian_solution_over_robots_and_supports(design):
    """The compiled Newton-Kleinman gains against the Hamiltonian's stable subspace (numpy's
    eigenvectors, an independent method) from a 5 kg to a 150 kg robot, 0.1-1.4 m high, on
    supports 1-30 cm wide."""
    for m in (5.0, 51.0, 150.0):
        for z in (0.1, 0.53, 1.4):
            for half in (0.01, 0.04, 0.3):
                K = lqr_axis_gains(m, z, half, design)
                want = _independent_lqr_gain(m, z, half, design)
                np.testing.assert_allclose(K, want, rtol=1e-9, atol=1e-9 * np.abs(want).max())


STATES = [(1, 0.05, (0.01, -0.008)), (2, 0.05, (-0.012, 0.006)), (4, 0.05, (0.004, 0.008))]


@pytest.mark.parametrize("seed, scale, offset", STATES)
def test_lqr_law_away_from_rest_matches_an_independent_lqr(sarcos, seed, scale, offset):
    """``ḣ_ref``'s horizontal rows at a moving state with a CoM error are ``-K [e, v, l]`` per
    axis, ``K`` the LQR gain of the documented model solved here from its Bryson scales; the
    CoP it implies is inside the support (unsaturated: the law, not the limit)."""
    ctrl, task = _law_task(sarcos, "lqr")
    q, v = _pushed(sarcos, seed, scale)
    x, xdot, h, sole_z = _true_state(sarcos, q, v)
    m = pin.computeTotalMass(sarcos.model)
    task.com_des = x + np.array([offset[0], offset[1], 0.0])
    h_des = np.array([0.0, 0.0, 0.0, 0.3, -0.2, 0.0])  # a momentum target away from rest too
    task.h_des = h_des
    ctrl.state.update(q, v)
    hdot = task.reference(ctrl.state)
    assert not task.last_saturated
    half = _support_half_extents(sarcos, q, task.design)
    e = -np.asarray(offset)
    vel = xdot[:2] - h_des[:2] / m
    l = np.array([h[4] - h_des[4], -(h[3] - h_des[3])])
    assert np.abs(vel).max() > 0.01 and np.abs(l).max() > 0.05  # away from rest
    z = x[2] - sole_z
    for k in range(2):
        K = _independent_lqr_gain(m, z, half[k], task.design)
        assert np.linalg.eigvals(A - B @ K).real.max() < 0
        a, tau = -K @ np.array([e[k], vel[k], l[k]])
        np.testing.assert_allclose(hdot[k], m * a, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(hdot[4] if k == 0 else -hdot[3], tau, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("seed, scale, offset", STATES)
def test_dcm_law_away_from_rest_is_capture_point_feedback(sarcos, seed, scale, offset):
    """The DCM law at a moving state with a CoM error: the CMP it demands is the capture-point
    feedback ``r = xi + (k / omega) (xi - xi_des)``, ``xi = x + ẋ / omega``, computed here from
    the robot's state (pinocchio), so that ``ḣ_lin = m omega^2 (x - r)``; the capture point
    then decays at rate ``k``, and the angular rows damp the angular momentum at ``D_l``."""
    ctrl, task = _law_task(sarcos, "dcm")
    d = task.design
    q, v = _pushed(sarcos, seed, scale)
    x, xdot, h, sole_z = _true_state(sarcos, q, v)
    m, g = pin.computeTotalMass(sarcos.model), 9.81
    x_des = x[:2] + np.asarray(offset)
    task.com_des = np.r_[x_des, x[2]]
    h_des = np.array([0.0, 0.0, 0.0, 0.3, -0.2, 0.0])
    task.h_des = h_des
    ctrl.state.update(q, v)
    hdot = task.reference(ctrl.state)
    assert not task.last_saturated
    omega = np.sqrt(g / (x[2] - sole_z))
    xi, xi_des = x[:2] + xdot[:2] / omega, x_des
    r = xi + (d.dcm_gain / omega) * (xi - xi_des)
    assert np.abs(xdot[:2]).max() > 0.01  # away from rest
    np.testing.assert_allclose(hdot[:2], m * omega ** 2 * (x[:2] - r), rtol=1e-6, atol=1e-6)
    xi_dot = xdot[:2] + hdot[:2] / (m * omega)
    np.testing.assert_allclose(xi_dot, -d.dcm_gain * (xi - xi_des), rtol=1e-6, atol=1e-8)
    tau = -d.angular_damping * (h[3:5] - h_des[3:5])  # about x and y
    np.testing.assert_allclose(hdot[3:5], tau, rtol=1e-6, atol=1e-6)
    # the demanded CoP is the CMP shifted by the angular rate: p = r - [tau_y, -tau_x] / (m g)
    np.testing.assert_allclose(task.last_cop, r - np.array([tau[1], -tau[0]]) / (m * g),
                               atol=1e-6)


def _controller(robot, law, contacts=None, **design):
    stack = build_stack("table4-single-support", robot, StackGains(
        balance=law, balance_design=BalanceDesign(**design)))
    return Controller(robot, stack, active_contacts=contacts)


def _expected_demand(robot, law, q, v, com_des, design):
    """The law's horizontal force [N] at ``(q, v)`` with the CoM target ``com_des`` and no
    momentum target, computed here (the LQR from the gains solved here, the capture point from
    the state), for an unsaturated demand on both soles."""
    x, xdot, h, sole_z = _true_state(robot, q, v)
    m, g, z = pin.computeTotalMass(robot.model), 9.81, x[2] - sole_z
    if law == "dcm":
        omega = np.sqrt(g / z)
        xi = x[:2] + xdot[:2] / omega
        r = xi + (design.dcm_gain / omega) * (xi - com_des[:2])
        return m * omega ** 2 * (x[:2] - r)
    half = _support_half_extents(robot, q, design)
    e = x[:2] - com_des[:2]
    l = np.array([h[4], -h[3]])
    return np.array([-m * (_independent_lqr_gain(m, z, half[k], design) @ [e[k], xdot[k], l[k]])[0]
                     for k in range(2)])


@pytest.mark.parametrize("law", ["dcm", "lqr"])
def test_designed_task_replaces_the_pd_and_the_stack_realises_its_demand(sarcos, law):
    """The stacks take the designed task for ``StackGains(balance=...)``; one controller tick
    at a moving state with a CoM error plans ground forces whose horizontal sum is the law's
    demand computed independently (the horizontal momentum rate: the other rows of the level
    take a little of it)."""
    stack = build_stack("table2-balance", sarcos, StackGains(balance=law, momentum_I=0.0))
    task = stack.task("momentum")
    assert isinstance(task, DesignedMomentumTask) and task.design.law == law
    assert type(build_stack("table2-balance", sarcos).task("momentum")) is MomentumTask
    ctrl = Controller(sarcos, stack)
    q, v = _pushed(sarcos, 4, 0.05)
    ctrl.step(q, np.zeros(sarcos.model.nv))
    com_des = ctrl.state.com + np.array([0.004, 0.008, 0.0])
    task.com_des = com_des
    out = ctrl.step(q, v)
    assert out.mode == "ok" and np.isfinite(out.tau).all() and not task.last_saturated
    force = sum(ctrl.state.frame_placement(c).rotation @ w[:3] for c, w in out.wrenches.items())
    expected = _expected_demand(sarcos, law, q, v, com_des, task.design)
    assert np.abs(expected).min() > 10.0  # away from rest
    # measured 0.5-1.9 % short (both laws): the level's posture rows take that much
    np.testing.assert_allclose(force[:2], expected, rtol=0.05)


def test_push_demand_keeps_the_cop_in_the_support_and_uses_angular_momentum(sarcos):
    assert not BalanceDesign().hip_strategy  # off by default (see its doc)
    ctrl = _controller(sarcos, "lqr", hip_strategy=True)
    task = ctrl.stack.task("momentum")
    q, v = np.asarray(sarcos.reference_q), np.zeros(sarcos.model.nv)
    ctrl.step(q, v)
    lo, hi, _ = task.support_box(ctrl.state)
    assert task.gain_updates == 1
    # a backward push: 0.5 m/s of base velocity
    v_push = v.copy()
    v_push[0] = -0.5
    ctrl.state.update(q, v_push)
    hdot = task.reference(ctrl.state)
    assert task.last_saturated
    assert lo[0] - 1e-9 <= task.last_cop[0] <= hi[0] + 1e-9
    assert task.last_cop[0] == pytest.approx(lo[0])  # the CoP on the heel edge
    # forward force beyond the LIP's with the CoP on the edge: the hip strategy adds it
    m, g = ctrl.state.mass, 9.81
    z = ctrl.state.com[2] - ctrl.state.frame_placement("left_foot").translation[2]
    lip = m * g * (ctrl.state.com[0] - lo[0]) / z
    assert hdot[0] > lip and abs(hdot[4]) == pytest.approx(task.design.max_angular_rate)
    # without it, exactly the LIP force with the CoP on the edge
    ctrl2 = Controller(sarcos, build_stack("table4-single-support", sarcos, StackGains(
        balance="lqr", balance_design=BalanceDesign(hip_strategy=False))))
    ctrl2.step(q, v)
    ctrl2.state.update(q, v_push)
    task2 = ctrl2.stack.task("momentum")
    hdot2 = task2.reference(ctrl2.state)
    assert hdot2[0] == pytest.approx(lip, rel=1e-6) and hdot2[4] == pytest.approx(0.0, abs=1e-9)


def test_gains_are_recomputed_when_the_support_changes(sarcos):
    # one design for both supports: the gains differ by the support's extent alone
    ctrl = _controller(sarcos, "lqr", single_support=())
    task = ctrl.stack.task("momentum")
    q, v = np.asarray(sarcos.reference_q), np.zeros(sarcos.model.nv)
    for _ in range(3):
        ctrl.step(q, v)
    assert task.gain_updates == 1
    double_K = task._K
    ctrl.set_active_contacts(("left_foot",))
    ctrl.step(q, v)
    assert task.gain_updates == 2
    lo, hi, _ = task.support_box(ctrl.state)
    assert hi[1] - lo[1] < 0.1  # one sole wide
    # laterally the single-support gains are softer (the CoP has less room)
    assert task._K[1][0, 0] < double_K[1][0, 0]


def test_single_support_switches_to_its_own_design(sarcos):
    """On one sole the task runs ``BalanceDesign.single_support`` (the hip strategy, with a
    larger angular-momentum bound and rate), back on two soles the design as given; the gains
    follow the design."""
    ctrl = _controller(sarcos, "lqr")
    task = ctrl.stack.task("momentum")
    q, v = np.asarray(sarcos.reference_q), np.zeros(sarcos.model.nv)
    ctrl.step(q, v)
    assert task.active_design is task.design and not task.active_design.hip_strategy
    double_K = task._K
    ctrl.set_active_contacts(("left_foot",))
    ctrl.step(q, v)
    single = task.active_design
    assert single.hip_strategy and single.single_support == ()
    assert single.max_angular_rate > task.design.max_angular_rate
    assert single.max_angular_momentum > 2.0 > task.design.max_angular_momentum
    lo, hi, _ = task.support_box(ctrl.state)
    z = ctrl.state.com[2] - ctrl.state.frame_placement("left_foot").translation[2]
    half = np.maximum(0.5 * (hi - lo), 0.01)
    np.testing.assert_allclose(task._K[1], lqr_axis_gains(ctrl.state.mass, float(z),
                                                          float(half[1]), single), rtol=1e-3)
    # a sideways push on one sole: the CoP on the sole's edge and the rest to angular momentum
    # at the single-support rate, even with the angular momentum the push gave (2 N m s)
    v_push = v.copy()
    v_push[1] = 0.4
    ctrl.state.update(q, v_push)
    l_x = ctrl.state.centroidal_momentum[3]
    h_des = np.array(task.h_des, dtype=float)
    h_des[3] = l_x + 2.0  # the pushed body's angular momentum: -2 N m s about x
    task.h_des = h_des
    hdot = task.reference(ctrl.state)
    assert task.last_saturated and task.last_cop[1] == pytest.approx(hi[1])
    assert hdot[3] == pytest.approx(-single.max_angular_rate)
    ctrl.set_active_contacts(("left_foot", "right_foot"))
    ctrl.step(q, v)
    assert task.active_design is task.design
    np.testing.assert_allclose(task._K[1], double_K[1])
    # one design for every support when single_support is empty
    assert BalanceDesign(single_support=()).for_support(1) == BalanceDesign(single_support=())
    with pytest.raises(ConfigurationError, match="unknown or fixed design fields"):
        BalanceDesign(single_support=(("law", "dcm"),))
    with pytest.raises(ConfigurationError, match="corner_cut"):
        BalanceDesign(single_support=(("corner_cut", 5.0),))
    with pytest.raises(ConfigurationError, match="pairs"):
        BalanceDesign(single_support=("hip_strategy",))


def test_gains_ramp_to_the_new_support_after_a_contact_change(sarcos):
    """After the contacts change, the gains in use go linearly from the old support's to the
    new one's over ``gain_ramp`` (the torque stays continuous at a contact removal)."""
    ctrl = _controller(sarcos, "lqr")
    task = ctrl.stack.task("momentum")
    q, v = np.asarray(sarcos.reference_q), np.zeros(sarcos.model.nv)
    ctrl.step(q, v)
    old = task._K
    ctrl.set_active_contacts(("left_foot",))
    ctrl.step(q, v)
    new, start = task._K, ctrl.state.ticks
    assert not np.allclose(old[1], new[1])
    np.testing.assert_allclose(task._ramped(start)[1], old[1])
    steps = round(task.active_design.gain_ramp / task.integral.dt)
    np.testing.assert_allclose(task._ramped(start + steps // 2)[1], 0.5 * (old[1] + new[1]))
    np.testing.assert_allclose(task._ramped(start + steps)[1], new[1])
    assert task._ramp is None  # the ramp is over
    # without a ramp the new gains act at once
    ctrl2 = _controller(sarcos, "lqr", gain_ramp=0.0)
    task2 = ctrl2.stack.task("momentum")
    ctrl2.step(q, v)
    ctrl2.set_active_contacts(("left_foot",))
    ctrl2.step(q, v)
    np.testing.assert_allclose(task2._ramped(ctrl2.state.ticks)[1], new[1])
    with pytest.raises(ConfigurationError, match="gain_ramp"):
        BalanceDesign(gain_ramp=-1.0)


def test_saturated_angular_damping_takes_back_the_angular_momentum(sarcos):
    """Hip strategy off: a saturated axis gets ``tau = -k l`` (bounded), the unsaturated one
    keeps the law's, and the CoP stays where the limit put it."""
    lo, hi = np.array([-0.1, -0.1]), np.array([0.1, 0.1])
    xy, z, m, g = np.zeros(2), 0.5, 50.0, 9.81
    a, tau0, l = np.array([-5.0, 0.0]), np.array([0.3, 0.2]), np.array([2.0, 1.0])
    for k, expect in ((0.0, 0.0), (4.0, -8.0), (100.0, -10.0)):
        task = _controller(sarcos, "lqr", saturated_angular_damping=k).stack.task("momentum")
        a_out, tau, cop, saturated = _limit(task, a, tau0, l, xy, z, m, g, lo, hi)
        assert saturated and cop[0] == pytest.approx(hi[0])
        assert tau[0] == pytest.approx(expect) and tau[1] == pytest.approx(0.2)
        assert cop[0] == pytest.approx(xy[0] - (z * a_out[0] + tau[0] / m) / g)
    with pytest.raises(ConfigurationError, match="saturated_angular_damping"):
        BalanceDesign(saturated_angular_damping=-1.0)


def test_hip_strategy_stops_at_the_angular_momentum_bound(sarcos):
    task = _controller(sarcos, "lqr", hip_strategy=True).stack.task("momentum")
    d = task.design
    lo, hi = np.array([-0.1, -0.1]), np.array([0.1, 0.1])
    xy, z, m, g = np.zeros(2), 0.5, 50.0, 9.81
    a = np.array([-5.0, 0.0])  # needs the CoP 0.25 m ahead: saturated along x
    for l_x, expect_tau in ((0.0, True), (0.9 * d.max_angular_momentum, True),
                            (-2.0 * d.max_angular_momentum, True),  # tau brings it back
                            (d.max_angular_momentum, False)):
        a_out, tau, cop, saturated = _limit(task, a, np.zeros(2), np.array([l_x, 0.0]), xy, z, m,
                                                 g, lo, hi)
        assert saturated and cop[0] == pytest.approx(hi[0])
        if expect_tau:
            assert tau[0] == pytest.approx(d.max_angular_rate)
        else:  # the body already turns at the bound: no more of it, the CoM demand is cut
            assert tau[0] == 0.0 and a_out[0] == pytest.approx(-g * hi[0] / z)
        assert cop[0] == pytest.approx(xy[0] - (z * a_out[0] + tau[0] / m) / g)
        assert tau[1] == 0.0 and a_out[1] == pytest.approx(0.0)


def test_octagon_region_cuts_the_support_corners(sarcos):
    ctrl = Controller(sarcos, build_stack("table4-single-support", sarcos, StackGains(
        balance="lqr", balance_design=BalanceDesign(cop_region="octagon", corner_cut=1.0))))
    task = ctrl.stack.task("momentum")
    lo, hi = np.array([-0.1, -0.2]), np.array([0.1, 0.2])
    xy, z, m, g = np.zeros(2), 0.5, 50.0, 9.81
    # a diagonal demand: the box would put the CoP in its corner (0.1, 0.2)
    _, _, cop, saturated = _limit(task, np.array([-10.0, -20.0]), np.zeros(2), np.zeros(2),
                                       xy, z, m, g, lo, hi)
    assert saturated
    assert abs(cop[0]) / 0.1 + abs(cop[1]) / 0.2 == pytest.approx(1.0)
    # along an axis the region (a diamond at corner_cut 1) reaches the box edge
    _, _, cop_x, _ = _limit(task, np.array([-30.0, 0.0]), np.zeros(2), np.zeros(2), xy, z, m, g,
                                 lo, hi)
    assert cop_x == pytest.approx([0.1, 0.0])
    with pytest.raises(ConfigurationError, match="unknown CoP region 'disc'"):
        BalanceDesign(cop_region="disc")


def test_corner_cut_sizes_the_octagon_between_diamond_and_box(sarcos):
    """``corner_cut`` c: the region ``|dx| / X + |dy| / Y <= c`` inside the box (an octagon for
    1 < c < 2): a diagonal demand reaches further than the diamond's, never past the box."""
    lo, hi = np.array([-0.1, -0.2]), np.array([0.1, 0.2])
    xy, z, m, g = np.zeros(2), 0.5, 50.0, 9.81
    reach = {}
    for c in (1.0, 1.5, 2.0):
        ctrl = Controller(sarcos, build_stack("table4-single-support", sarcos, StackGains(
            balance="lqr", balance_design=BalanceDesign(cop_region="octagon", corner_cut=c))))
        task = ctrl.stack.task("momentum")
        _, _, cop, saturated = _limit(task, np.array([-10.0, -20.0]), np.zeros(2), np.zeros(2),
                                           xy, z, m, g, lo, hi)
        assert saturated
        assert abs(cop[0]) / 0.1 + abs(cop[1]) / 0.2 == pytest.approx(c)
        assert np.all(np.abs(cop) <= hi + 1e-12)
        reach[c] = float(np.linalg.norm(cop))
    assert reach[1.0] < reach[1.5] < reach[2.0]
    for bad in (0.5, 2.5, float("nan")):
        with pytest.raises(ConfigurationError, match="corner_cut"):
            BalanceDesign(corner_cut=bad)


def test_sweep_keys_of_the_designed_feedback():
    """``hidyn-<balance>-<cop region>[-split]`` builds that design (the names of ``hidyn run
    --balance --cop-region``); ``hidyn-paper`` the paper's PD; the keys of the last release
    map, with a FutureWarning, to what they ran."""
    from hidyn.studies.sweep import (
        CONTROLLERS,
        DEFAULT_CONTROLLER,
        DESIGNED,
        STEPPING,
        Episode,
        controller_key,
        make_loop,
    )

    assert DEFAULT_CONTROLLER == "hidyn-lqr-octagon" == Episode().controller
    assert set(CONTROLLERS) == {*DESIGNED, "hidyn-paper", "baseline", "weighted", *STEPPING}
    assert set(STEPPING) == {f"{k}-step" for k, (_, _, split) in DESIGNED.items() if not split}
    for key, law, region, split in (("hidyn-lqr-octagon", "lqr", "octagon", False),
                                    ("hidyn-dcm-box", "dcm", "box", False),
                                    ("hidyn-lqr-box-split", "lqr", "box", True)):
        task = make_loop(Episode(controller=key)).stack.task("momentum")
        assert isinstance(task, DesignedMomentumTask)
        assert (task.design.law, task.design.cop_region, task.design.distribute) == (
            law, region, split)
    task = make_loop(Episode(controller="hidyn-paper")).stack.task("momentum")
    assert not isinstance(task, DesignedMomentumTask)
    for old, new in (("hidyn", "hidyn-paper"), ("hidyn-lqr", "hidyn-lqr-box"),
                     ("hidyn-lqr-diamond", "hidyn-lqr-octagon"), ("hidyn-dcm", "hidyn-dcm-box"),
                     ("hidyn-lqr-split", "hidyn-lqr-octagon-split"), ("tsid-like", "weighted")):
        with pytest.warns(FutureWarning, match=f"'{old}' is deprecated.*use '{new}'"):
            assert Episode(controller=old).controller == new
        assert controller_key(old, warn=False) == new
    with pytest.raises(ConfigurationError, match="unknown controller 'hidyn-mpc'"):
        Episode(controller="hidyn-mpc")
    with pytest.raises(ConfigurationError, match="double-support push only"):
        Episode(controller="hidyn-lqr-octagon-split", support="single")


def test_cop_margin_is_capped_by_the_support_extent(sarcos):
    q, v = np.asarray(sarcos.reference_q), np.zeros(sarcos.model.nv)
    ctrl = _controller(sarcos, "lqr")
    ctrl.step(q, v)
    task = ctrl.stack.task("momentum")
    lo, hi, _ = task.support_box(ctrl.state)
    corners = np.array([ctrl.state.frame_placement(c).translation[:2] for c in
                        ("left_foot", "right_foot")])
    # both soles: 0.25 x 0.27 m, the full 2 cm margin at the heels, 1 cm at the toes and
    # 1.7 cm at the sides
    d = task.design
    assert (d.cop_margin, d.toe_margin, d.side_margin) == (0.02, 0.01, 0.017)
    assert hi - lo == pytest.approx([0.25 - 0.03, 0.27 - 0.034], abs=1e-9)
    assert hi[0] == pytest.approx(corners[:, 0].max() + 0.125 - d.toe_margin)
    assert lo[0] == pytest.approx(corners[:, 0].min() - 0.125 + d.cop_margin)
    assert hi[1] == pytest.approx(corners[:, 1].max() + 0.045 - d.side_margin)
    assert lo[1] == pytest.approx(corners[:, 1].min() - 0.045 + d.side_margin)
    ctrl.set_active_contacts(("left_foot",))
    ctrl.step(q, v)
    lo, hi, _ = task.support_box(ctrl.state)
    # one sole, 0.25 x 0.09 m: 2 cm along it (the single-support design's toe margin too),
    # 20 % of the 4.5 cm half-width across it
    assert hi - lo == pytest.approx([0.25 - 0.04, 0.09 - 2 * 0.009], abs=1e-9)
    with pytest.raises(ConfigurationError, match="cop_margin_fraction"):
        BalanceDesign(cop_margin_fraction=1.0)
    with pytest.raises(ConfigurationError, match="toe_margin"):
        BalanceDesign(toe_margin=-0.01)
    for bad in (-0.01, float("nan")):
        with pytest.raises(ConfigurationError, match="side_margin"):
            BalanceDesign(side_margin=bad)
    # None: the sides keep cop_margin (the single-support design, capped as above)
    assert BalanceDesign().for_support(1).side_margin is None
    assert BalanceDesign().for_support(1).corner_cut == 1.9


def test_distribution_shares_the_wrench_by_where_the_demanded_cop_lies(sarcos):
    """The designed demand's CoP also sets the soles' wrench targets: a CoP near one sole puts
    the load on it with its CoP inside (not both soles' CoPs on their edges), the targets sum
    to the net force and realise the CoP, and the Table II stack's regulariser tracks them."""
    gains = StackGains(balance="lqr", balance_design=BalanceDesign(distribute=True))
    stack = build_stack("table2-balance", sarcos, gains)
    ctrl = Controller(sarcos, stack)
    task = stack.task("momentum")
    assert task.regularizer is stack.task("force_regularizer")
    q, v = np.asarray(sarcos.reference_q), np.zeros(sarcos.model.nv)
    ctrl.step(q, v)
    m, g = ctrl.state.mass, 9.81
    force = np.array([0.0, -80.0, m * g])
    left = ctrl.state.frame_placement("left_foot").translation[:2]
    right = ctrl.state.frame_placement("right_foot").translation[:2]
    for cop in (np.array([0.09, left[1] + 0.02]), np.array([0.0, 0.5 * (left[1] + right[1])]),
                np.array([-0.05, right[1] + 0.03])):
        targets = task.distribution(ctrl.state, cop, force)
        total = sum(ctrl.state.frame_placement(c).rotation @ w[:3] for c, w in targets.items())
        np.testing.assert_allclose(total, force, atol=1e-9)
        # the targets' net CoP (world) is the demanded one when it lies inside the soles' reach
        moment = np.zeros(2)
        for c, w in targets.items():
            P = ctrl.state.frame_placement(c)
            local = np.array([-w[4] / w[2], w[3] / w[2], 0.0])
            moment += w[2] * (P.rotation @ local + P.translation)[:2]
        near = min(abs(cop[1] - left[1]), abs(cop[1] - right[1])) < 0.04
        if not near:
            np.testing.assert_allclose(moment / force[2], cop, atol=1e-9)
        for c, w in targets.items():  # every sole CoP kept inside its sole less the margin
            length, width = task.sole_sizes[c]
            assert abs(w[4] / w[2]) <= 0.5 * length - task.design.distribution_margin + 1e-12
            assert abs(w[3] / w[2]) <= 0.5 * width - task.design.distribution_margin + 1e-12
    # a CoP over the left sole: the left sole takes all but the least share
    targets = task.distribution(ctrl.state, np.array([0.09, left[1]]), force)
    assert targets["left_foot"][2] == pytest.approx((1 - task.design.min_load_share) * m * g)
    # laterally near its centre (the other sole's least share moves it 2 cm), off its edge
    assert abs(targets["left_foot"][3] / targets["left_foot"][2]) < 0.021
    # the regulariser takes them as its targets in the stack's tick
    ctrl.step(q, v)
    assert set(stack.task("force_regularizer")._targets) == {"left_foot", "right_foot"}
    plain = build_stack("table2-balance", sarcos, StackGains(balance="lqr"))  # off by default
    plain_ctrl = Controller(sarcos, plain)
    plain_ctrl.step(q, v)
    assert plain.task("momentum").regularizer is plain.task("force_regularizer")
    assert not plain.task("force_regularizer")._targets  # scales (centre_cops), no targets
    with pytest.raises(ConfigurationError, match="min_load_share"):
        BalanceDesign(min_load_share=0.5)


def test_centre_cops_scales_the_regulariser_by_the_soles_loads(sarcos):
    """``centre_cops``: in double support the designed task scales each sole's regulariser rows
    by the inverse of the load the demand gives it (the light sole's rows weigh more), its
    roll and yaw rows by the sole's shape; the level-1 minimum normal force holds the light
    sole at ``min_normal_force``; on one sole both are off. The plan follows: with a demand over
    the left sole the left sole's planned CoP stays off its edge, where the unscaled
    regulariser put it."""
    q, v = np.asarray(sarcos.reference_q), np.zeros(sarcos.model.nv)

    def planned(design):
        stack = build_stack("table2-balance", sarcos,
                            StackGains(balance="lqr", balance_design=design))
        ctrl = Controller(sarcos, stack)
        task = stack.task("momentum")
        ctrl.step(q, v)
        # a feed-forward acceleration whose CoP is 6 cm ahead of the right sole's centre,
        # over its centre line: inside the sole, away from its edges
        state = ctrl.state
        sole = state.frame_placement("right_foot").translation
        z = state.com[2] - sole[2]
        cop = np.array([sole[0] + 0.06, sole[1]])
        task.hdot_des = np.r_[state.mass * 9.81 * (state.com[:2] - cop) / z, np.zeros(4)]
        out = None
        for _ in range(3):
            out = ctrl.step(q, v)
        return stack, task, ctrl, out

    stack, task, ctrl, out = planned(BalanceDesign())
    reg = stack.task("force_regularizer")
    minimum = stack.task("minimum_normal_force")
    assert stack.priority_of("minimum_normal_force") == 1
    assert minimum.f_min == task.design.min_normal_force > 0 and minimum.min_contacts == 2
    loads = task.expected_loads(ctrl.state, task.last_cop, ctrl.state.mass * 9.81)
    heavy, light = sorted(loads, key=loads.get, reverse=True)
    assert loads[heavy] > 4 * loads[light]
    scale = reg._scales
    assert scale[light][0] > 3 * scale[heavy][0]
    length, width = task.sole_sizes[heavy]
    np.testing.assert_allclose(scale[heavy][3] / scale[heavy][4], length / width)
    assert out.wrenches[light][2] >= task.design.min_normal_force - 1e-6
    _s, _t, _c, plain = planned(BalanceDesign(centre_cops=False, min_normal_force=0.0))
    margin = StackGains().designed_cop_margin  # the designed stack's CoP constraint
    limits = np.array([0.5 * length - margin, 0.5 * width - margin])
    # the plain rows put the light sole's CoP on its corner (its limits in both axes) and the
    # heavy sole's further out; the scaled ones keep the light sole's near its centre
    np.testing.assert_allclose(np.abs(plain.cop[light]), limits, atol=1e-3)
    assert np.all(np.abs(out.cop[light]) < 0.25 * limits)
    assert abs(out.cop[heavy][1]) < abs(plain.cop[heavy][1]) - 0.005
    # one sole: the scales cleared, no minimum
    ctrl.set_active_contacts(("left_foot",))
    ctrl.step(q, v)
    ctrl.step(q, v)
    assert not reg._scales
    rows = minimum.compute(ctrl.state, ctrl.layout)
    np.testing.assert_allclose(rows.a, 0.0)  # one sole: no minimum
    with pytest.raises(ConfigurationError, match="min_normal_force"):
        BalanceDesign(min_normal_force=-1.0)


def test_passthrough_gives_the_plain_momentum_pd_of_the_targets(sarcos):
    """``passthrough``: the designed task's reference is Eq. 17's PD of its targets (a plain
    MomentumTask with the same gains and targets, an independent object), the law and its
    CoP limit are skipped, and the regulariser's row scales are cleared; off again, the law
    is back."""
    gains = StackGains(balance="lqr", momentum_I=0.0)
    stack = build_stack("table2-balance", sarcos, gains)
    task = stack.task("momentum")
    ctrl = Controller(sarcos, stack)
    q, v = _pushed(sarcos, 5, 0.05)
    ctrl.step(q, np.zeros(sarcos.model.nv))
    com_des = ctrl.state.com + np.array([0.01, -0.02, 0.005])
    task.com_des = com_des
    ctrl.step(q, v)
    designed = task.reference(ctrl.state).copy()
    task.passthrough = True
    plain_pd = task.reference(ctrl.state).copy()
    assert task.last_cop is None and not task.last_saturated
    twin = MomentumTask(P=task.P, D=task.D, I=0.0, mode=task.mode)
    twin.com_des = com_des
    twin.h_des = task.h_des
    np.testing.assert_allclose(plain_pd, twin.reference(ctrl.state), rtol=1e-12, atol=1e-9)
    assert np.abs(plain_pd[:2] - designed[:2]).max() > 1.0  # the law differs from the PD
    task.passthrough = False
    np.testing.assert_allclose(task.reference(ctrl.state), designed, rtol=1e-9, atol=1e-9)


def _random_rotation(rng, tilt):
    """A yaw of +-pi and a tilt of up to ``tilt`` rad, column-major like Pinocchio's views."""
    R = pin.rpy.rpyToMatrix(*rng.uniform(-tilt, tilt, 2), rng.uniform(-np.pi, np.pi))
    return np.asfortranarray(R)


@pytest.mark.parametrize("design", [
    BalanceDesign(), BalanceDesign().for_support(1), BalanceDesign(law="dcm"),
    BalanceDesign(cop_region="box", side_margin=None),
    BalanceDesign(saturated_angular_damping=3.0, max_angular_rate=2.0),
    BalanceDesign(hip_strategy=True, max_angular_momentum=0.05)],
    ids=["lqr-double", "lqr-single", "dcm", "box", "saturated-damping", "hip-strategy"])
def test_compiled_designed_demand_matches_the_python_reference(design):
    from hidyn.controller import balance_kernels as kernels
    from hidyn.testing import balance_reference as reference
    from hidyn.testing.ulps import assert_ulp_close

    rng = np.random.default_rng(11)
    names = ("left", "right", "hand")
    task = DesignedMomentumTask({n: (0.2, 0.1) for n in names}, design)
    mass, g = 51.0, 9.81
    saturated_seen = unsaturated_seen = 0
    for trial in range(300):
        count = 2 if trial % 3 else 1
        sizes = rng.uniform([0.1, 0.05], [0.3, 0.12], (3, 2))
        rotations = tuple(_random_rotation(rng, 0.2) for _ in names)
        positions = tuple(rng.uniform([-0.3, -0.3, 0.0], [0.3, 0.3, 0.05], (3, 3)))
        active = rng.permutation(3)[:2].astype(np.int64)
        d, margins, params, law = task._design_for(count)
        box = np.zeros(5)
        kernels.support_box(rotations, positions, sizes, active, count, margins, box)
        lo, hi, height = reference.support_box(
            [(rotations[i], positions[i]) for i in active[:count]], sizes[active[:count]], d)
        assert_ulp_close(box[:4], np.r_[lo, hi], ulps=8, scale=1.0)
        assert_ulp_close(box[4], height, ulps=4)

        # about the box's centre, half of them inside what the CoP limits let through
        com = np.r_[0.5 * (lo + hi) + rng.normal(0.0, 0.02, 2), height + rng.uniform(0.4, 0.9)]
        h = rng.normal(0.0, [4.0, 4.0, 5.0, 0.5, 0.5, 0.5])
        com_des, h_des = com + rng.normal(0.0, 0.01, 3), rng.normal(0.0, 1.0, 6)
        hdot_des, integral = rng.normal(0.0, 2.0, 6), rng.normal(0.0, 0.05, 3)
        K = np.array([lqr_axis_gains(mass, 0.8, float(w), d) for w in rng.uniform(0.03, 0.15, 2)])
        hdot_pd = rng.normal(0.0, 50.0, 6)
        z = max(float(com[2]) - float(box[4]), 0.05)
        hdot, cop, scales = hdot_pd.copy(), np.zeros(2), np.zeros((2, 6))
        saturated = kernels.designed_demand(
            box, z, com, h, com_des, h_des, hdot_des, integral, K,
            law, params, mass, g, hdot,
            cop, positions, sizes, active, count, scales)
        want, want_cop, want_saturated = reference.designed_demand(
            d, K, mass, g, com, h, com_des, h_des, hdot_des, integral, hdot_pd,
            (box[:2], box[2:4], float(box[4])))
        assert saturated == want_saturated
        saturated_seen += saturated
        unsaturated_seen += not saturated
        assert_ulp_close(hdot, want, ulps=64, scale=np.abs(want).max())
        assert_ulp_close(cop, want_cop, ulps=64, scale=1.0)
        if count == 2:
            want_scales = reference.centre_cop_scales(
                d, cop, hdot[2] + mass * g, positions[active[0]], positions[active[1]],
                sizes[active])
            assert_ulp_close(scales, want_scales, ulps=64, scale=np.abs(want_scales).max())
    assert saturated_seen > 30 and unsaturated_seen > 30  # both branches exercised
