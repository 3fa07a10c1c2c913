"""The named stacks of hidyn.controller.paper_stacks: they build for every robot and have the row
counts of the paper's Tables I-IV (Herzog et al. 2014)."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from hidyn.controller import paper_stacks
from hidyn.controller.balance import BalanceDesign
from hidyn.controller.controller import Controller
from hidyn.controller.paper_stacks import STACKS, StackGains, build_stack, robot_scale
from hidyn.controller.stack import Stack
from hidyn.errors import StackError
from hidyn.model.robots import load_robot
from hidyn.tasks import ForceRegularizer, PostureTask

ROBOTS = ["sarcos-lower-body", "sarcos-full", "talos", "talos-legs", "g1"]


@functools.cache
def robot(name):
    return load_robot(name)


def counts_at_reference(stack_name, robot_name, formulation="reduced", contacts=None, **options):
    """{priority: {task: (eq, ineq)}} and the layout size at the standing reference posture."""
    r = robot(robot_name)
    controller = Controller(r, build_stack(stack_name, r, **options), formulation=formulation,
                            active_contacts=contacts)
    controller.state.update(np.asarray(r.reference_q), np.zeros(r.model.nv))
    table: dict[int, dict[str, tuple[int, int]]] = {}
    for c in controller.stack.row_counts(controller.state, controller.layout):
        table.setdefault(c.priority, {})[c.name] = (c.equalities, c.inequalities)
    return table, controller.layout.n


def level_totals(table):
    return [(sum(e for e, _ in t.values()), sum(i for _, i in t.values())) for t in table.values()]


def regulariser_rows_per_contact() -> int:
    # The paper's tables list 6 rows per contact; hidyn leaves the normal force free by default
    # (component weights (1, 1, 0, 1, 1, 1), "we minimize tangential contact forces",
    # Sect. IV-C), so a contact gives one row fewer.
    return int(np.count_nonzero(ForceRegularizer().component_weights))


@pytest.mark.parametrize("robot_name", ROBOTS)
@pytest.mark.parametrize("stack_name", list(STACKS))
@pytest.mark.parametrize("formulation", ["reduced", "full"])
def test_every_stack_builds_and_gives_rows_for_every_robot(stack_name, robot_name, formulation):
    r = robot(robot_name)
    table, n = counts_at_reference(stack_name, robot_name, formulation)
    assert isinstance(build_stack(stack_name, r), Stack)
    nv = r.model.nv
    assert n == nv + 12 + (nv - 6 if formulation == "full" else 0)
    level1 = table[1]
    assert level1["newton_euler"] == (6, 0)
    assert level1["torque_limits"] == (0, 2 * r.na)
    assert level1["full_dynamics"] == ((r.na, 0) if formulation == "full" else (0, 0))


def test_table2_rows_match_the_paper():
    """Table II, 14 DoF: level 1 = 6 + 12 eq and 2x14 + 2x4 + 2x4 + 2x14 ineq; level 2 =
    momentum 6, posture 14 + 6, GRF regulariser 2 x (6 - 1)."""
    table, n = counts_at_reference("table2-balance", "sarcos-lower-body")
    assert list(table) == [1, 2]
    assert table[1] == {
        "full_dynamics": (0, 0),
        "newton_euler": (6, 0),
        "torque_limits": (0, 28),
        "contact_constraint": (12, 0),
        "cop_constraint": (0, 8),
        "friction_pyramid": (0, 8),
        "joint_acceleration_limits": (0, 28),
    }
    assert level_totals(table)[0] == (6 + 12, 28 + 8 + 8 + 28)
    reg = regulariser_rows_per_contact()
    assert table[2] == {"momentum": (6, 0), "posture": (14 + 6, 0),
                        "force_regularizer": (2 * reg, 0)}
    assert n == 20 + 12


def test_table3_rows_match_the_paper():
    """Table III: 6 eq + 28 ineq | 12 eq + 44 ineq | 3 eq | 14 + 6 eq | regulariser (hidyn
    adds a lightly weighted copy of the regulariser to the posture level, see
    StackGains.internal_force_weight; weight 0 gives the table as printed)."""
    reg = regulariser_rows_per_contact()
    for options, posture_level in (({}, {"posture": (20, 0), "internal_force_regularizer": (6, 0)}),
                                   ({"internal_force_weight": 0.0}, {"posture": (20, 0)})):
        r = robot("sarcos-lower-body")
        gains = StackGains.for_robot(r, **options)
        table, _ = counts_at_reference("table3-tracking", "sarcos-lower-body", gains=gains)
        assert len(table) == 5
        totals = level_totals(table)
        assert totals[:3] == [(6, 28), (12, 8 + 8 + 28), (3, 0)]
        assert totals[4] == (2 * reg, 0)
        assert list(table[3]) == ["com"] and table[4] == posture_level
        assert list(table[5]) == ["force_regularizer"]


def test_table4_rows_match_the_paper_in_double_and_single_support():
    """Table IV: 6 eq + 28 ineq | 2x4 + 2x4 + 2x14 ineq | momentum 6, contacts 12/6, swing
    0/6, posture 14 (+ 6 base rows here: hidyn also holds the base orientation, see
    StackGains.base_orientation_weight) | regulariser 2/1 contacts."""
    reg = regulariser_rows_per_contact()
    double, _ = counts_at_reference("table4-single-support", "sarcos-lower-body")
    assert level_totals(double)[:2] == [(6, 28), (0, 8 + 8 + 28)]
    assert double[3] == {"momentum": (6, 0), "contact_constraint": (12, 0), "posture": (14 + 6, 0)}
    assert double[4] == {"force_regularizer": (2 * reg, 0)}

    single, n = counts_at_reference("table4-single-support", "sarcos-lower-body",
                                    contacts=("left_foot",), swing="right_foot")
    assert level_totals(single)[:2] == [(6, 28), (0, 4 + 4 + 28)]
    assert single[3] == {"momentum": (6, 0), "contact_constraint": (6, 0), "posture": (14 + 6, 0),
                         "swing_foot": (6, 0)}
    assert single[4] == {"force_regularizer": (reg, 0)}
    assert n == 20 + 6


def test_table4_unloading_regularises_the_full_wrench():
    r = robot("sarcos-lower-body")
    stack = build_stack("table4-single-support", r)
    stack.task("force_regularizer").unload("right_foot")
    controller = Controller(r, stack)
    controller.state.update(np.asarray(r.reference_q), np.zeros(r.model.nv))
    counts = {c.name: c.equalities for c in stack.row_counts(controller.state, controller.layout)}
    assert counts["force_regularizer"] == regulariser_rows_per_contact() + 6


@pytest.mark.parametrize("contacts", [None, ("left_foot",)])
def test_table1_full_formulation_adds_eq12_rows_and_variables(contacts):
    """Table I on the 25-DoF robot: the full formulation adds the 25 rows of Eq. 12 at level 1
    and 25 variables (tau); everything else is identical."""
    reduced, n_reduced = counts_at_reference("table1-stepping", "sarcos-full", "reduced", contacts)
    full, n_full = counts_at_reference("table1-stepping", "sarcos-full", "full", contacts)
    c = 2 if contacts is None else 1
    assert n_full - n_reduced == 25
    assert n_reduced == 31 + 6 * c
    assert full[1]["full_dynamics"] == (25, 0) and reduced[1]["full_dynamics"] == (0, 0)
    assert level_totals(full)[0][0] - level_totals(reduced)[0][0] == 25
    for p in reduced:
        for name, rows in reduced[p].items():
            if name != "full_dynamics":
                assert full[p][name] == rows, (p, name)
    assert level_totals(reduced) == [
        (6 + 6 * c, 50 + 4 * c + 4 * c),  # NE, contacts | torque limits, CoPs, friction
        (0, 50),  # joint acceleration limits
        (3, 0),  # CoM (no swing task in the stack unless swing= is given)
        (25 + 6, 0),  # posture
        (c * regulariser_rows_per_contact(), 0),
    ]


def test_table1_swing_foot_task_in_single_support():
    single, _ = counts_at_reference("table1-stepping", "sarcos-full", "reduced",
                                    ("left_foot",), swing="right_foot")
    assert single[3] == {"com": (3, 0), "swing_foot": (6, 0)}


def test_unknown_stack_name_lists_the_known_stacks():
    with pytest.raises(StackError) as info:
        build_stack("table9-dancing", robot("sarcos-lower-body"))
    message = str(info.value)
    assert "table9-dancing" in message
    for name in STACKS:
        assert name in message


def test_duplicate_task_name_is_refused():
    r = robot("sarcos-lower-body")
    stack = build_stack("table3-tracking", r)
    duplicate = PostureTask(np.asarray(r.reference_q), name="posture")
    with pytest.raises(StackError, match="'posture' is already in the stack"):
        stack.add(duplicate, 2)
    assert stack.priority_of("posture") == 4


def test_unknown_task_name_lists_the_tasks():
    stack = build_stack("table2-balance", robot("sarcos-lower-body"))
    with pytest.raises(StackError, match="no task 'com'.*momentum"):
        stack.task("com")


# ------------------------------------------------------------- gains scaled to the robot
def test_gains_for_the_reference_robot_are_the_defaults():
    """sarcos-lower-body keeps the gains it was tuned with, exactly (its figures do not move),
    and the reference constants are what its model measures."""
    r = robot("sarcos-lower-body")
    assert StackGains.for_robot(r) == StackGains()
    scale = robot_scale(r)
    assert scale.com_height == pytest.approx(paper_stacks.REFERENCE_COM_HEIGHT, rel=1e-6)
    assert min(scale.joint_authority) == pytest.approx(paper_stacks.REFERENCE_JOINT_AUTHORITY, rel=1e-6)
    assert min(scale.joint_authority) >= paper_stacks.REFERENCE_JOINT_AUTHORITY
    assert scale.sole_extent == paper_stacks.REFERENCE_SOLE_EXTENT
    assert scale.time_scale == scale.sole_scale == scale.balance_scale == 1.0


def damping_ratio(P, D):
    return np.asarray(D) / (2.0 * np.sqrt(np.asarray(P)))


@pytest.mark.parametrize("robot_name", ["sarcos-full", "talos", "g1"])
def test_gains_follow_the_pendulum_and_the_sole(robot_name):
    r = robot(robot_name)
    g, d, scale = StackGains.for_robot(r), StackGains(), robot_scale(r)
    # a higher CoM (slower pendulum) and shorter soles: a slower balance loop, same damping
    assert scale.com_height > paper_stacks.REFERENCE_COM_HEIGHT
    k = scale.balance_scale
    assert k == pytest.approx(np.sqrt(paper_stacks.REFERENCE_COM_HEIGHT / scale.com_height)
                              * scale.sole_scale, rel=1e-5)
    assert 0.3 < k < 1.0
    assert g.momentum_P == pytest.approx(d.momentum_P * k**2)
    assert g.momentum_I == pytest.approx(d.momentum_I * k**3)
    for P, D, P0, D0 in ((g.momentum_P, g.momentum_D_linear, d.momentum_P, d.momentum_D_linear),
                         (g.com_P, g.com_D, d.com_P, d.com_D),
                         (g.tracking_com_P, g.tracking_com_D, d.tracking_com_P, d.tracking_com_D)):
        assert damping_ratio(P, D) == pytest.approx(damping_ratio(P0, D0))
    # the CoP margin: the same share of the smallest sole extent
    assert g.cop_margin / scale.sole_extent == pytest.approx(d.cop_margin / paper_stacks.REFERENCE_SOLE_EXTENT)


def test_posture_gains_are_lowered_on_weak_joints_only():
    """Talos's arms (22 N m shoulders moving 1.3 kg m^2) get softer posture gains, never stiffer
    ones, with the damping ratio of the defaults; its legs keep them."""
    r = robot("talos")
    g, d, scale = StackGains.for_robot(r), StackGains(), robot_scale(r)
    P, D = np.asarray(g.posture_P), np.asarray(g.posture_D)
    assert P.shape == (r.na,) and np.all(P <= d.posture_P) and np.all(P > 0)
    weak = np.asarray(scale.joint_authority) < paper_stacks.REFERENCE_JOINT_AUTHORITY
    names = np.asarray(r.actuated_joint_names)
    assert any("arm" in n for n in names[weak])
    assert np.all(P[~weak] == d.posture_P) and np.all(P[weak] < d.posture_P)
    assert damping_ratio(P, D) == pytest.approx(damping_ratio(d.posture_P, d.posture_D))


def test_stacks_use_the_robot_scaled_gains_by_default():
    r = robot("talos-legs")
    g = StackGains.for_robot(r)
    momentum = build_stack("table2-balance", r).task("momentum")
    assert momentum.P == pytest.approx(g.momentum_P) and g.momentum_P < StackGains().momentum_P
    given = build_stack("table2-balance", r, StackGains()).task("momentum")
    assert given.P == pytest.approx(StackGains().momentum_P)


def test_for_robot_overrides_and_bad_fields():
    r = robot("g1")
    assert StackGains.for_robot(r, mu=0.4).mu == 0.4
    with pytest.raises(StackError, match=r"unknown StackGains fields \['momentum_p'\]"):
        StackGains.for_robot(r, momentum_p=1.0)


def test_table2_damps_the_contacts_with_a_designed_feedback_without_load_split_only():
    r = robot("sarcos-lower-body")

    def damping(**fields):
        stack = build_stack("table2-balance", r, StackGains(**fields))
        return stack.task("contact_constraint").damping

    assert np.all(damping() == 0.0)  # the paper's PD: Eq. 2 as is
    for law in ("lqr", "dcm"):
        assert np.all(damping(balance=law) == StackGains().designed_contact_damping)
    assert StackGains().designed_contact_damping > 0.0
    assert np.all(damping(balance="lqr", designed_contact_damping=3.0) == 3.0)
    assert np.all(damping(balance="lqr", contact_damping=5.0) == 5.0)  # set: it wins
    assert np.all(damping(contact_damping=5.0) == 5.0)
    assert np.all(damping(balance="lqr", balance_design=BalanceDesign(distribute=True)) == 0.0)


def test_table2_cop_margin_with_a_designed_feedback_without_load_split_only():
    r = robot("sarcos-lower-body")

    def margin(**fields):
        return build_stack("table2-balance", r, StackGains(**fields)).task("cop_constraint").margin

    gains = StackGains()
    assert gains.designed_cop_margin < gains.cop_margin
    assert margin() == gains.cop_margin  # the paper's PD keeps its margin
    for law in ("lqr", "dcm"):
        assert margin(balance=law) == gains.designed_cop_margin
    assert margin(balance="lqr", designed_cop_margin=0.004) == 0.004
    assert margin(balance="lqr", balance_design=BalanceDesign(distribute=True)) == gains.cop_margin
    # scaled with the soles like cop_margin
    g1 = StackGains.for_robot(robot("g1"))
    assert g1.designed_cop_margin / g1.cop_margin == pytest.approx(
        gains.designed_cop_margin / gains.cop_margin)
