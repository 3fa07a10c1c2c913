"""The internal force between the feet in Table III: the posture level picks it well-posed
(:class:`hidyn.tasks.InternalForceRegularizer`, ``StackGains.internal_force_weight``).

The states are six consecutive ticks (2.181-2.186 s) of ``hidyn run track --robot g1 --seed 2``
before the fix, stored with the CoM task's targets and integral (tests/data). There the planned
CoP reaches the toe edge and the posture level (4) is held back by the CoP, friction and
torque-limit rows carried from above, which carry the wrenches (Eq. 14). Its rows see only
``qdd``: without a cost on the wrenches in that level, its exact optimum buys a 4e-4 relative
gain with the feet pulling apart at the friction limit (a vertex of the internal-force
polytope, with the sign changing from tick to tick), and the GRF regulariser below has no
freedom left to undo it. The answer does not depend on the start (each tick here is solved
by a fresh controller): it is the level's optimum, not a path of the solver.
"""

from __future__ import annotations

import functools
import itertools
from pathlib import Path

import numpy as np
import pytest

from hidyn.controller.controller import Controller
from hidyn.controller.paper_stacks import StackGains, build_stack
from hidyn.model.robots import load_robot

TICKS = ("2_181", "2_182", "2_183", "2_184", "2_185", "2_186")
DATA = Path(__file__).parent / "data" / "g1_track_seed2_ticks.npz"


@functools.cache
def g1():
    return load_robot("g1")


@functools.cache
def ticks():
    data = np.load(DATA)
    return {t: {k: data[f"t{t}_{k}"] for k in ("q", "v", "com_des", "vcom_des", "acom_des",
                                              "integral")} for t in TICKS}


def solve_ticks(weight: float | None):
    """Each stored tick solved by a fresh controller (Table III for g1, the posture level's
    GRF regulariser at ``weight``; None: the default)."""
    r = g1()
    overrides = {} if weight is None else {"internal_force_weight": weight}
    gains = StackGains.for_robot(r, **overrides)
    out = {}
    for t, s in ticks().items():
        stack = build_stack("table3-tracking", r, gains)
        com = stack.task("com")
        com.set_target(s["com_des"], s["vcom_des"], s["acom_des"])
        com.integral.value[:] = s["integral"]
        out[t] = Controller(r, stack).step(s["q"], s["v"])
        assert out[t].mode == "ok", out[t].message
    return out


def lateral(out):
    return out.wrenches["left_foot"][1], out.wrenches["right_foot"][1]


def test_without_it_the_posture_level_squeezes_the_feet():
    """The stored ticks still exercise the mechanism: with Table III as printed the feet pull
    apart by ~90 N at the friction limit, with the sign flipping, and the hip torques jump."""
    out = solve_ticks(0.0)
    left, right = lateral(out["2_182"])
    assert left < -50 and right > 50
    left, right = lateral(out["2_185"])
    assert left > 50 and right < -50
    assert max(abs(f) for f in lateral(out["2_184"])) < 5  # released in between
    assert out["2_182"].solution.levels[4].status.value == "no_freedom"
    jumps = [np.abs(out[b].tau - out[a].tau).max() for a, b in itertools.pairwise(TICKS)]
    assert max(jumps) > 50


def test_the_internal_force_regulariser_keeps_the_internal_force_small_and_smooth():
    out = solve_ticks(None)
    for t in TICKS:
        left, right = lateral(out[t])
        assert abs(left) < 10 and abs(right) < 10, t
    jumps = [np.abs(out[b].tau - out[a].tau).max() for a, b in itertools.pairwise(TICKS)]
    assert max(jumps) < 10  # [N m] per tick (without the regulariser: 114)


def test_where_the_posture_fixes_no_wrench_row_the_internal_force_rows_change_nothing():
    """Where the posture level fixes no wrench row (2.184 s: it leaves the regulariser its 6
    internal directions), the internal-force rows hold exactly at the internal force the GRF
    regulariser picks: the posture's cost and the regulariser's are those of Table III as
    printed. (At 2.181 s, with rows held at the levels below, measured: posture cost 4e-9 and
    regulariser cost 2e-5 relative apart.)"""
    tick = "2_184"
    nv = g1().model.nv

    def costs(out):
        w = out.solution.levels[3].w[:nv]  # the posture's rows come first
        reg = out.solution.levels[4].w
        return 0.5 * float(w @ w), 0.5 * float(reg @ reg)

    plain, regularised = costs(solve_ticks(0.0)[tick]), costs(solve_ticks(None)[tick])
    assert regularised == pytest.approx(plain, rel=1e-9)


def test_the_rows_vanish_at_the_regularisers_choice_and_see_no_net_wrench():
    """Unit check of the rows ``U^T R``: zero on every wrench with no net wrench that the GRF
    regulariser would pick, blind to nothing but those, and orthonormal in the regulariser's
    row space."""
    r = g1()
    controller = Controller(r, build_stack("table3-tracking", r))
    s = ticks()["2_182"]
    controller.state.update(s["q"], s["v"])
    layout = controller.layout
    task = controller.stack.task("internal_force_regularizer")
    contacts = layout.active_contacts
    rows, const = task._rows(controller.state, contacts)
    assert rows.shape == (6, 12) and np.all(const == 0.0)
    # the stack's compiled rows are the task's own (weighted by its weight)
    packed, _ = controller.stack.assemble(controller.state, layout, None)
    level = packed.level(3)
    nv = r.model.nv
    cols_y = np.r_[[np.arange(layout.contact_slice(c).start, layout.contact_slice(c).stop)
                    for c in contacts]].ravel()
    np.testing.assert_allclose(level.B[nv:][:, cols_y], task.weight * rows, atol=1e-12)
    np.testing.assert_allclose(task.compute(controller.state, layout).B[:, cols_y],
                               task.weight * rows, atol=1e-12)
    regulariser = controller.stack.task("force_regularizer").compute(controller.state, layout)
    cols = np.r_[[np.arange(layout.contact_slice(c).start, layout.contact_slice(c).stop)
                  for c in contacts]].ravel()
    R = regulariser.B[:, cols]
    rng = np.random.default_rng(0)
    lam = rng.standard_normal(12) * 100
    # the regulariser's best internal force for this net wrench: min ||R (lam + V a)||
    points = [controller.state.frame_translation(c) for c in contacts]
    centre = np.mean(points, axis=0)
    G = np.zeros((6, 12))
    for j, p in enumerate(points):
        x, y, z = p - centre
        G[:3, 6 * j:6 * j + 3] = G[3:, 6 * j + 3:6 * j + 6] = np.eye(3)
        G[3:, 6 * j:6 * j + 3] = [[0, -z, y], [z, 0, -x], [-y, x, 0]]
    V = np.linalg.svd(G)[2][6:].T
    a = np.linalg.lstsq(R @ V, -R @ lam, rcond=None)[0]
    best = lam + V @ a
    assert np.abs(rows @ best).max() < 1e-9 * np.abs(rows @ lam).max()
    assert np.allclose(G @ best, G @ lam)
    # strictly convex in the internal forces: the rows see every internal direction
    assert np.linalg.matrix_rank(rows @ V) == 6


def test_a_zero_weight_gives_table3_as_printed():
    r = g1()
    stack = build_stack("table3-tracking", r, StackGains.for_robot(
        r, internal_force_weight=0.0))
    assert "internal_force_regularizer" not in stack
    default = build_stack("table3-tracking", r)
    assert default.priority_of("internal_force_regularizer") == default.priority_of("posture")


def test_the_compiled_rows_follow_each_tick_and_each_state():
    """The stack's rows are this tick's (the task keeps live views of the state's frame
    positions) and those of the state passed (a stack assembled for another RobotState is
    re-planned, not read through the first state's views)."""
    r = g1()
    first = Controller(r, build_stack("table3-tracking", r))
    second = Controller(r, first.stack)  # the same stack, another state
    task = first.stack.task("internal_force_regularizer")
    stored = ticks()
    nv = r.model.nv
    for controller, name in ((first, "2_182"), (first, "2_184"), (second, "2_186"),
                             (first, "2_181")):
        s = stored[name]
        controller.state.update(s["q"], s["v"])
        layout = controller.layout
        contacts = layout.active_contacts
        packed, _ = controller.stack.assemble(controller.state, layout, None)
        rows, _ = task._rows(controller.state, contacts)
        cols = np.r_[[np.arange(layout.contact_slice(c).start, layout.contact_slice(c).stop)
                      for c in contacts]].ravel()
        np.testing.assert_allclose(packed.level(3).B[nv:][:, cols], task.weight * rows,
                                   atol=1e-12)


def test_the_internal_rows_follow_the_stacks_regulariser_targets_and_unloading():
    """Table III's internal-force rows follow its GRF regulariser: a target or an unloaded
    foot set on either task reaches both (they cannot disagree on the internal forces)."""
    import pinocchio as pin

    from hidyn.controller.controller import Controller
    from hidyn.controller.paper_stacks import build_stack
    from hidyn.model.robots import load_robot
    from hidyn.tasks import InternalForceRegularizer, stack_rows

    robot = load_robot("sarcos-lower-body")
    ctrl = Controller(robot, build_stack("table3-tracking", robot))
    stack = ctrl.stack
    internal, regulariser = stack.task("internal_force_regularizer"), stack.task("force_regularizer")
    assert isinstance(internal, InternalForceRegularizer)
    foot = robot.contacts[0].name
    rng = np.random.default_rng(2)
    q = pin.integrate(robot.model, np.asarray(robot.reference_q), 0.05 * rng.normal(size=robot.model.nv))
    ctrl.state.update(q, 0.05 * rng.normal(size=robot.model.nv))

    def internal_rows():
        packed, _ = stack.assemble(ctrl.state, ctrl.layout)
        level = next(k for k, names in enumerate(packed.names) if "internal_force" in names)
        return packed.level(level).B.copy(), packed.level(level).b.copy()

    B0, b0 = internal_rows()
    regulariser.set_target(foot, [5.0, -3.0, 200.0, 1.0, 0.5, 0.0])
    assert internal._targets is regulariser._targets
    B1, b1 = internal_rows()
    assert not np.allclose(b0, b1)  # the target reached the internal rows
    _, _, B_ref, b_ref = stack_rows([internal.compute(ctrl.state, ctrl.layout)], ctrl.layout.n)
    rows = slice(B1.shape[0] - B_ref.shape[0], B1.shape[0])  # the level's last task
    np.testing.assert_allclose(B1[rows], B_ref, atol=1e-12)
    np.testing.assert_allclose(b1[rows], b_ref, atol=1e-12)
    internal.unload(foot)  # acts on the regulariser
    assert regulariser.unloading == {foot}
    B2, _ = internal_rows()
    assert not np.allclose(B1, B2)
    regulariser.release(foot)
    regulariser.set_target(foot, None)
    B3, b3 = internal_rows()
    np.testing.assert_allclose(B3, B0, atol=1e-12)
    np.testing.assert_allclose(b3, b0, atol=1e-12)
