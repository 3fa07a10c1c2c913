"""Hand-made hierarchies with known answers for the strict-priority cascade (hidyn.hqp).

Exact cases are checked to 1e-9; the Table-III-shaped cases against the independent CVXPY +
Clarabel reference of :mod:`hidyn.testing.hqp_reference` to ``1e-5 * (1 + ||data||_F)``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hidyn.hqp import HierarchicalSolver, Level, LevelStatus, solve_hierarchy
from hidyn.testing.hqp_reference import (
    assert_matches_reference,
    judge_against_reference,
    optimality_gaps,
    reference_hierarchy,
    tolerance,
)

BACKENDS = ["daqp", "proxqp", "quadprog"]
EXACT = 1e-9
# proxqp is an augmented-Lagrangian method (eps_abs 1e-10): allow a slightly looser match
QP_EXACT = {"daqp": 1e-8, "quadprog": 1e-8, "proxqp": 1e-6}


def eq(B, b, **kw) -> Level:
    return Level(B=np.atleast_2d(np.asarray(B, float)), b=np.atleast_1d(np.asarray(b, float)), **kw)


def ineq(A, a, **kw) -> Level:
    return Level(A=np.atleast_2d(np.asarray(A, float)), a=np.atleast_1d(np.asarray(a, float)), **kw)


# ----------------------------------------------------------------------------- priorities
@pytest.mark.parametrize("backend", BACKENDS)
def test_lower_equality_conflicting_with_higher_yields_the_higher_exactly(backend):
    top = eq([[1.0, 0.0]], [-1.0], name="y0=1")
    low = eq([[1.0, 0.0], [0.0, 1.0]], [-3.0, -2.0], name="y=(3,2)")
    sol = solve_hierarchy([top, low], n=2, backend=backend)
    assert sol.ok
    np.testing.assert_allclose(sol.y, [1.0, 2.0], atol=EXACT)
    np.testing.assert_allclose(sol.levels[0].w, [0.0], atol=EXACT)
    np.testing.assert_allclose(sol.levels[1].w, [-2.0, 0.0], atol=EXACT)
    assert sol.levels[1].cost == pytest.approx(4.0, abs=EXACT)
    assert sol.levels[0].rank == 1 and sol.levels[0].nullspace_dim == 1
    assert sol.levels[1].rank == 1 and sol.levels[1].nullspace_dim == 0


@pytest.mark.parametrize("backend", BACKENDS)
def test_swapping_priorities_swaps_the_winner(backend):
    a = eq([[1.0]], [-1.0])  # y = 1
    b = eq([[1.0]], [-3.0])  # y = 3
    np.testing.assert_allclose(solve_hierarchy([a, b], 1, backend=backend).y, [1.0], atol=EXACT)
    np.testing.assert_allclose(solve_hierarchy([b, a], 1, backend=backend).y, [3.0], atol=EXACT)


@pytest.mark.parametrize("backend", BACKENDS)
def test_docstring_example_inequality_on_top_equality_below(backend):
    top = ineq([[1.0, 0.0]], [-1.0], name="y0<=1")
    low = eq(np.eye(2), [-3.0, -2.0], name="y=(3,2)")
    sol = solve_hierarchy([top, low], n=2, backend=backend)
    assert sol.ok
    tol = QP_EXACT[backend]
    np.testing.assert_allclose(sol.y, [1.0, 2.0], atol=tol)
    np.testing.assert_allclose(sol.levels[0].v, [0.0], atol=tol)
    np.testing.assert_allclose(sol.levels[1].w, [-2.0, 0.0], atol=tol)
    assert sol.levels[0].status is LevelStatus.OPTIMAL_LEAST_SQUARES  # y = 0 already fine
    # the carried row binds: held at its bound, certified by its multiplier, no QP
    assert sol.levels[1].status is LevelStatus.OPTIMAL_PINNED


@pytest.mark.parametrize("backend", BACKENDS)
def test_inactive_higher_inequality_does_not_disturb_lower_level(backend):
    top = ineq([[1.0, 0.0]], [-10.0])  # y0 <= 10, never active
    low = eq(np.eye(2), [-3.0, -2.0])
    sol = solve_hierarchy([top, low], n=2, backend=backend)
    np.testing.assert_allclose(sol.y, [3.0, 2.0], atol=EXACT)
    assert all(lv.status is LevelStatus.OPTIMAL_LEAST_SQUARES for lv in sol.levels)


@pytest.mark.parametrize("backend", BACKENDS)
def test_conflicting_inequalities_at_top_are_absorbed_by_slacks(backend):
    top = ineq([[1.0], [-1.0]], [-1.0, 2.0], name="y0<=1 & y0>=2")
    sol = solve_hierarchy([top], n=1, backend=backend)
    assert sol.ok
    tol = QP_EXACT[backend]
    np.testing.assert_allclose(sol.y, [1.5], atol=tol)
    np.testing.assert_allclose(sol.levels[0].v, [0.5, 0.5], atol=tol)
    assert sol.levels[0].cost == pytest.approx(0.5, abs=tol)
    assert np.all(sol.levels[0].v >= 0)


@pytest.mark.parametrize("backend", BACKENDS)
def test_conflicting_inequalities_keep_their_slack_for_lower_levels(backend):
    # y0 is pinned at 1.5 by the slackened pair; y1 stays free for the level below
    top = ineq([[1.0, 0.0], [-1.0, 0.0]], [-1.0, 2.0])
    low = eq(np.eye(2), [-5.0, -4.0])
    sol = solve_hierarchy([top, low], n=2, backend=backend)
    tol = QP_EXACT[backend]
    np.testing.assert_allclose(sol.y, [1.5, 4.0], atol=tol)
    np.testing.assert_allclose(sol.levels[0].v, [0.5, 0.5], atol=tol)
    np.testing.assert_allclose(sol.levels[1].w, [-3.5, 0.0], atol=tol)


@pytest.mark.parametrize("backend", BACKENDS)
def test_inequality_band_with_equality_target_inside_and_outside(backend):
    band = ineq([[1.0], [-1.0]], [-1.0, -1.0])  # -1 <= y <= 1
    inside = solve_hierarchy([band, eq([[1.0]], [-0.25])], 1, backend=backend)
    outside = solve_hierarchy([band, eq([[1.0]], [3.0])], 1, backend=backend)  # y = -3
    np.testing.assert_allclose(inside.y, [0.25], atol=EXACT)
    np.testing.assert_allclose(outside.y, [-1.0], atol=QP_EXACT[backend])
    np.testing.assert_allclose(outside.levels[1].w, [2.0], atol=QP_EXACT[backend])


# ----------------------------------------------------------------- rank deficiency/redundancy
@pytest.mark.parametrize("backend", BACKENDS)
def test_redundant_consistent_equalities(backend):
    top = eq([[1.0, 1.0], [2.0, 2.0], [3.0, 3.0]], [-2.0, -4.0, -6.0])  # y0 + y1 = 2, 3 times
    low = eq([[1.0, -1.0]], [0.0])  # y0 = y1
    sol = solve_hierarchy([top, low], n=2, backend=backend)
    np.testing.assert_allclose(sol.y, [1.0, 1.0], atol=EXACT)
    np.testing.assert_allclose(sol.levels[0].w, np.zeros(3), atol=EXACT)
    assert sol.levels[0].rank == 1
    assert sol.levels[0].nullspace_dim == 1
    assert sol.levels[1].rank == 1 and sol.levels[1].nullspace_dim == 0


@pytest.mark.parametrize("backend", BACKENDS)
def test_redundant_inconsistent_equalities_least_squares(backend):
    top = eq([[1.0, 1.0], [1.0, 1.0]], [-2.0, -4.0])  # y0 + y1 = 2 and = 4 -> 3
    low = eq(np.eye(2), [-10.0, 0.0])  # wants y = (10, 0): only y0 - y1 is free
    sol = solve_hierarchy([top, low], n=2, backend=backend)
    np.testing.assert_allclose(sol.levels[0].w, [1.0, -1.0], atol=EXACT)
    # within y0 + y1 = 3 the closest to (10, 0) is (6.5, -3.5)
    np.testing.assert_allclose(sol.y, [6.5, -3.5], atol=EXACT)
    np.testing.assert_allclose(sol.levels[1].w, [-3.5, -3.5], atol=EXACT)


@pytest.mark.parametrize("backend", BACKENDS)
def test_zero_rows_and_rank_zero_equalities(backend):
    top = eq(np.zeros((2, 3)), [1.0, -2.0])  # 0 = -1, 0 = 2: nothing to do, residual stays
    low = eq(np.eye(3), [-1.0, -2.0, -3.0])
    sol = solve_hierarchy([top, low], n=3, backend=backend)
    assert sol.ok
    np.testing.assert_allclose(sol.levels[0].w, [1.0, -2.0], atol=EXACT)
    assert sol.levels[0].rank == 0 and sol.levels[0].nullspace_dim == 3
    np.testing.assert_allclose(sol.y, [1.0, 2.0, 3.0], atol=EXACT)


@pytest.mark.parametrize("backend", BACKENDS)
def test_rank_deficient_equalities_in_the_projected_space(backend):
    # level 1 fixes y0; level 2 is rank 2 in R^3 but only rank 1 in the nullspace of level 1
    top = eq([[1.0, 0.0, 0.0]], [-1.0])
    mid = eq([[1.0, 0.0, 0.0], [0.0, 1.0, 1.0]], [-2.0, -2.0])  # y0 = 2 (conflict), y1 + y2 = 2
    low = eq(np.eye(3), np.zeros(3))  # smallest y
    sol = solve_hierarchy([top, mid, low], n=3, backend=backend)
    assert sol.levels[1].rank == 1
    assert sol.levels[1].nullspace_dim == 1
    np.testing.assert_allclose(sol.y, [1.0, 1.0, 1.0], atol=EXACT)
    np.testing.assert_allclose(sol.levels[1].w, [-1.0, 0.0], atol=EXACT)


# --------------------------------------------------------------------------- empty levels
@pytest.mark.parametrize("backend", BACKENDS)
def test_empty_levels_anywhere_change_nothing(backend):
    top = ineq([[1.0, 0.0]], [-1.0])
    low = eq(np.eye(2), [-3.0, -2.0])
    empties = [Level(), Level(A=np.zeros((0, 2)), a=np.zeros(0)), Level(B=np.zeros((0, 2)), b=[])]
    base = solve_hierarchy([top, low], 2, backend=backend)
    stack = [empties[0], top, empties[1], low, empties[2]]
    sol = solve_hierarchy(stack, 2, backend=backend)
    assert sol.ok
    np.testing.assert_allclose(sol.y, base.y, atol=EXACT)
    for k in (0, 2, 4):
        assert sol.levels[k].status is LevelStatus.EMPTY
        assert sol.levels[k].v.shape == (0,) and sol.levels[k].w.shape == (0,)
        assert sol.levels[k].cost == 0.0
    assert sol.levels[0].nullspace_dim == 2


def test_only_empty_levels_and_no_levels():
    sol = solve_hierarchy([Level(), Level()], 3)
    assert sol.ok
    np.testing.assert_array_equal(sol.y, np.zeros(3))
    assert [lv.status for lv in sol.levels] == [LevelStatus.EMPTY] * 2
    sol = solve_hierarchy([], 3)
    assert sol.ok and sol.levels == []
    np.testing.assert_array_equal(sol.y, np.zeros(3))


# --------------------------------------------------------------------------- no freedom
@pytest.mark.parametrize("backend", BACKENDS)
def test_level_without_freedom_is_only_evaluated(backend):
    top = eq(np.eye(2), [-1.0, -2.0])
    low = Level(A=[[1.0, 1.0], [-1.0, 0.0]], a=[-1.0, 0.0], B=[[1.0, 0.0]], b=[-5.0], name="late")
    sol = solve_hierarchy([top, low], 2, backend=backend)
    assert sol.ok
    assert sol.levels[0].nullspace_dim == 0
    assert sol.levels[1].status is LevelStatus.NO_FREEDOM
    np.testing.assert_allclose(sol.y, [1.0, 2.0], atol=EXACT)
    np.testing.assert_allclose(sol.levels[1].w, [-4.0], atol=EXACT)  # 1 - 5
    np.testing.assert_allclose(sol.levels[1].v, [2.0, 0.0], atol=EXACT)  # 1+2-1 = 2 > 0; -1 < 0
    assert sol.levels[1].cost == pytest.approx(20.0)


# ------------------------------------------------------------------------------- weights
@pytest.mark.parametrize("backend", BACKENDS)
def test_equality_weights_shift_the_tradeoff(backend):
    B, b = [[1.0], [1.0]], [0.0, -1.0]  # y = 0 and y = 1
    even = solve_hierarchy([eq(B, b)], 1, backend=backend)
    np.testing.assert_allclose(even.y, [0.5], atol=EXACT)
    heavy = solve_hierarchy([eq(B, b, W=[1.0, 2.0])], 1, backend=backend)
    np.testing.assert_allclose(heavy.y, [0.8], atol=EXACT)  # (0*1 + 1*4) / (1 + 4)
    np.testing.assert_allclose(heavy.levels[0].w, [0.8, 2.0 * (0.8 - 1.0)], atol=EXACT)  # W(By+b)
    full = solve_hierarchy([eq(B, b, W=np.diag([1.0, 2.0]))], 1, backend=backend)
    np.testing.assert_allclose(full.y, heavy.y, atol=EXACT)
    scalar = solve_hierarchy([eq(B, b, W=7.0)], 1, backend=backend)
    np.testing.assert_allclose(scalar.y, [0.5], atol=EXACT)  # uniform weight: same minimiser
    np.testing.assert_allclose(scalar.levels[0].w, [3.5, -3.5], atol=EXACT)


@pytest.mark.parametrize("backend", BACKENDS)
def test_inequality_weights_shift_the_tradeoff(backend):
    A, a = [[1.0], [-1.0]], [-1.0, 2.0]  # y <= 1 and y >= 2
    sol = solve_hierarchy([ineq(A, a, V=[1.0, 3.0])], 1, backend=backend)
    tol = QP_EXACT[backend]
    np.testing.assert_allclose(sol.y, [1.9], atol=tol)  # (1 + 9*2) / (1 + 9)
    np.testing.assert_allclose(sol.levels[0].v, [0.9, 0.3], atol=tol)  # V-weighted slacks


def test_weights_are_applied_at_construction():
    lv = Level(A=[[1.0, 2.0], [3.0, 4.0]], a=[1.0, 2.0], V=[2.0, 0.5],
               B=[[1.0, 1.0]], b=[3.0], W=np.array([[4.0]]))
    np.testing.assert_allclose(lv.A, [[2.0, 4.0], [1.5, 2.0]])
    np.testing.assert_allclose(lv.a, [2.0, 1.0])
    np.testing.assert_allclose(lv.B, [[4.0, 4.0]])
    np.testing.assert_allclose(lv.b, [12.0])


def test_weights_do_not_break_priorities():
    top = eq([[1.0]], [-1.0], W=1e-3)  # a tiny weight on the top level is still absolute
    low = eq([[1.0]], [-3.0], W=1e3)
    sol = solve_hierarchy([top, low], 1)
    np.testing.assert_allclose(sol.y, [1.0], atol=EXACT)


# ------------------------------------------------------------------- warm start vs cold
def _tick_levels(rng: np.random.Generator, n: int, t: float) -> list[Level]:
    """A fixed-structure hierarchy whose data drift with t (like a control loop)."""
    r = np.random.default_rng(1234)
    A1 = r.standard_normal((6, n))
    B2 = r.standard_normal((3, n))
    A2 = r.standard_normal((4, n))
    B3 = np.eye(n)
    drift = np.sin(t + np.arange(n))
    return [
        Level(A=A1, a=-0.3 + 0.2 * np.cos(t + np.arange(6)), name="limits"),
        Level(B=B2, b=2.0 * np.sin(t + np.arange(3)), A=A2, a=-0.1 * np.ones(4), name="task"),
        Level(B=B3, b=-3.0 * drift, name="posture"),
    ]


@pytest.mark.parametrize("backend", BACKENDS)
def test_warm_started_repeated_solves_equal_cold_solves(backend):
    n = 6
    rng = np.random.default_rng(0)
    # the warm QP path against the default (pinned steps first, cold)
    solver = HierarchicalSolver(n, backend=backend, pinned_steps=False)
    tol = 10 * QP_EXACT[backend]
    used_qp = False
    for tick in range(30):
        levels = _tick_levels(rng, n, 0.1 * tick)
        warm = solver.solve(levels)
        cold = solve_hierarchy(levels, n, backend=backend)
        assert warm.ok and cold.ok
        for lw, lc in zip(warm.levels, cold.levels):
            assert lw.status.solved
            np.testing.assert_allclose(lw.w, lc.w, atol=tol)
            np.testing.assert_allclose(lw.v, lc.v, atol=tol)
        np.testing.assert_allclose(warm.y, cold.y, atol=1e3 * tol)  # final nullspace trivial
        used_qp |= any(lv.status is LevelStatus.OPTIMAL_QP for lv in warm.levels)
        # solving the very same problem twice gives the same answer
        again = solver.solve(levels)
        np.testing.assert_allclose(again.y, warm.y, atol=1e3 * tol)
    assert used_qp, "the drift should make some inequalities bind"


def test_warm_solver_survives_a_different_hierarchy_in_between():
    n = 4
    solver = HierarchicalSolver(n)
    levels = _tick_levels(np.random.default_rng(0), n, 0.3)
    first = solver.solve(levels)
    solver.solve([eq(np.eye(n), np.ones(n))])
    second = solver.solve(levels)
    np.testing.assert_allclose(second.y, first.y, atol=1e-7)


# ------------------------------------------------------------------------------ deadline
@pytest.mark.parametrize("backend", BACKENDS)
def test_zero_deadline_returns_deadline_status_and_finite_y(backend):
    levels = _tick_levels(np.random.default_rng(0), 5, 0.0)
    sol = HierarchicalSolver(5, backend=backend).solve(levels, deadline_s=0)
    assert [lv.status for lv in sol.levels] == [LevelStatus.DEADLINE] * len(levels)
    assert not sol.ok
    assert sol.y.shape == (5,) and np.isfinite(sol.y).all()
    assert sol.num_solved_levels == 0
    for lv in sol.levels:
        assert np.all(lv.v >= 0)


def test_generous_deadline_solves_everything():
    levels = _tick_levels(np.random.default_rng(0), 5, 0.0)
    sol = HierarchicalSolver(5).solve(levels, deadline_s=60.0)
    assert sol.ok
    assert all(lv.status.solved for lv in sol.levels)


# ----------------------------------------------------------------- Table III (paper) shape
def table3_levels(seed: int, n: int = 32) -> list[Level]:
    """Level sizes of Table III: 6 eq + 28 ineq | 12 eq + 44 ineq | 3 eq | 20 eq | 12 eq.

    Level 1: dense "Newton-Euler" equalities and +/- bounds on 14 "torques" (2 x 14 ineq).
    Level 2: dense "contact" equalities, 2 x 4 "CoP" and 2 x 4 "friction" dense rows and
    +/- bounds on 14 "accelerations" (2 x 14). Levels 3-5: dense tasks with large targets, so
    that many bounds bind and the last level runs out of freedom.
    """
    rng = np.random.default_rng(seed)
    tau = rng.choice(n, 14, replace=False)
    acc = rng.choice(n, 14, replace=False)
    S_tau = np.eye(n)[tau]
    S_acc = np.eye(n)[acc]
    lim_tau = rng.uniform(0.5, 2.0, 14)
    lim_acc = rng.uniform(0.5, 2.0, 14)
    L1 = Level(
        B=rng.standard_normal((6, n)), b=rng.standard_normal(6),
        A=np.vstack((S_tau, -S_tau)), a=-np.concatenate((lim_tau, lim_tau)), name="newton-euler",
    )
    L2 = Level(
        B=rng.standard_normal((12, n)), b=rng.standard_normal(12),
        A=np.vstack((rng.standard_normal((16, n)), S_acc, -S_acc)),
        a=np.concatenate((-rng.uniform(0.0, 1.0, 16), -lim_acc, -lim_acc)), name="contacts",
    )
    L3 = Level(B=rng.standard_normal((3, n)), b=5.0 * rng.standard_normal(3), name="cog")
    L4 = Level(B=rng.standard_normal((20, n)), b=5.0 * rng.standard_normal(20), name="posture")
    L5 = Level(B=rng.standard_normal((12, n)), b=rng.standard_normal(12), name="grf-reg")
    return [L1, L2, L3, L4, L5]


def spy_on_singular_solves(monkeypatch) -> list[bool]:
    """Record, per DAQP solve from now on, whether it was a singular (proximal) one."""
    from hidyn.hqp.backends import daqp_backend

    calls: list[bool] = []
    solve = daqp_backend.DaqpBackend.solve

    def spy(self, H, f, G, upper, warm_active=None, singular=False, **kwargs):
        calls.append(singular)
        return solve(self, H, f, G, upper, warm_active, singular, **kwargs)

    monkeypatch.setattr(daqp_backend.DaqpBackend, "solve", spy)
    return calls


def test_a_singular_level_qp_past_the_budget_takes_the_regularised_optimum(monkeypatch):
    """Past the caller's budget a singular level QP is not polished by proximal iterations: the
    regularised optimum (1e-8 relative weight on the cost-free directions) stands in, and the
    levels' slacks are those of the exact solve within the property tests' tolerance."""
    from hidyn.hqp import cascade

    levels = table3_levels(2)
    # bounds tight enough that level 2's equalities cannot be met: a trade-off whose QP is
    # singular (12 equalities, 26 free directions): regularised guess, then polish
    contacts = levels[1]
    levels[1] = Level(B=contacts.B, b=contacts.b, A=contacts.A, a=0.3 * contacts.a,
                      name=contacts.name)
    exact = HierarchicalSolver(32).solve(levels)
    singular_calls = spy_on_singular_solves(monkeypatch)
    HierarchicalSolver(32).solve(levels)
    # the cost-free projection (no point of it keeps every row) and the guess; the exact
    # optimum then comes from the guess's active set, certified (no proximal iterations)
    assert singular_calls[:2] == [False, False] and not any(singular_calls)
    level_qp = cascade.HierarchicalSolver._solve_level_qp
    monkeypatch.setattr(cascade.HierarchicalSolver, "_solve_level_qp",
                        lambda self, *args, deadline_at=None: level_qp(self, *args,
                                                                       deadline_at=-np.inf))
    singular_calls.clear()
    late = HierarchicalSolver(32).solve(levels, deadline_s=60.0)
    assert singular_calls and not any(singular_calls)  # regularised solves only
    assert late.ok and late.levels[1].status is LevelStatus.OPTIMAL_QP
    scale = 1.0 + sum(np.linalg.norm(lv.B) + np.linalg.norm(lv.A) + np.linalg.norm(lv.b)
                      + np.linalg.norm(lv.a) for lv in levels)
    for got, want in zip(late.levels, exact.levels, strict=True):
        assert np.abs(got.w - want.w).max(initial=0.0) < 1e-5 * scale
        assert np.abs(got.v - want.v).max(initial=0.0) < 1e-5 * scale


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 5])  # 2, 3, 5 caught wrongly fixed rows (4e9c5cc)
@pytest.mark.parametrize("backend", BACKENDS)
def test_table3_shaped_hierarchy_matches_reference(seed, backend):
    n = 32
    levels = table3_levels(seed, n)
    ref = reference_hierarchy(levels, n)
    sol = solve_hierarchy(levels, n, backend=backend)
    assert sol.ok, sol.summary()
    assert_matches_reference(sol, ref, tolerance(levels, n))
    dims = [lv.nullspace_dim for lv in sol.levels]
    # 32 - 6 after level 1; strongly active bounds may shrink the nullspace further below
    assert dims[0] == 26 and dims == sorted(dims, reverse=True) and dims[-1] == 0, dims
    assert sol.levels[4].status is LevelStatus.NO_FREEDOM
    assert any(lv.status in (LevelStatus.OPTIMAL_QP, LevelStatus.OPTIMAL_PINNED)
               for lv in sol.levels), "bounds should bind"
    assert judge_against_reference(sol, ref, levels, n) == ""


def test_loose_reference_is_judged_by_feasibility_first():
    """A reference relaxed by 1e-5 buys level 2 cost by breaking level 1's optimal set: the
    judge names the reference's error instead of failing the cascade, and still fails a
    cascade point that is beaten by a feasible one."""
    n = 32
    levels = table3_levels(0, n)
    sol = solve_hierarchy(levels, n)
    loose = reference_hierarchy(levels, n, abs_tol=1e-6)
    note = judge_against_reference(sol, loose, levels, n)
    assert note.startswith("level 2") and "reference's error" in note, note
    # levels 2 and 3 swapped: a lexicographic optimum of another problem
    swapped = solve_hierarchy([levels[0], levels[1], levels[3], levels[2], levels[4]], n)
    gaps = optimality_gaps(levels, n, swapped.y)
    assert gaps[2] > 1e-2, gaps
    with pytest.raises(AssertionError, match="not optimal"):
        judge_against_reference(swapped, reference_hierarchy(levels, n), levels, n)


def _shared_case() -> list[Level]:
    """The degenerate case of ``tests/data/degenerate_held_rows.npz``: 11 variables, 5 levels;
    levels 0 and 1 hold a contradictory pair of inequalities each, level 2 two equalities."""
    data = np.load(Path(__file__).parent / "data" / "degenerate_held_rows.npz")
    n = int(data["n"])
    def rows(key, width):
        return data[key] if key in data.files else np.zeros(width)

    return [Level(A=rows(f"A{k}", (0, n)), a=rows(f"a{k}", 0), B=rows(f"B{k}", (0, n)),
                  b=rows(f"b{k}", 0), name=f"level {k}") for k in range(5)]


@pytest.mark.parametrize("pinned", [True, False])
@pytest.mark.parametrize("backend", BACKENDS)
def test_held_rows_of_a_degenerate_case_are_fixed_only_where_certified(backend, pinned):
    """Level 2's two equalities leave three of five directions, and four held rows of levels
    0-1 bind with multipliers 0.02-2.8 (relative to a gradient of 1.8): the optimal set of
    levels 0-2 is one point and levels 3-4 have no freedom. The certificate confirms every
    level optimal over the optimal sets above it; a reference that reaches a lower level-3
    cost can do so only by breaking levels 0-2 (a 1e-8 relaxation of them buys 1.8e-4)."""
    levels = _shared_case()
    n = 11
    sol = solve_hierarchy(levels, n, backend=backend, pinned_steps=pinned)
    assert sol.ok, sol.summary()
    assert [lv.nullspace_dim for lv in sol.levels[:3]] == [9, 5, 0]
    gaps = optimality_gaps(levels, n, sol.y)
    assert all(gap < 1e-9 * (1.0 + lv.cost) for gap, lv in zip(gaps, sol.levels)), gaps
    np.testing.assert_allclose([lv.cost for lv in sol.levels],
                               [2.0, 2.0, 1.3187748707, 44.834924873, 104.81506183], rtol=1e-8)
    assert judge_against_reference(sol, reference_hierarchy(levels, n), levels, n) == ""


def test_table3_shaped_warm_loop_matches_cold():
    n = 32
    solver = HierarchicalSolver(n)
    for seed in range(4):
        levels = table3_levels(seed, n)
        warm = solver.solve(levels)
        cold = solve_hierarchy(levels, n)
        for lw, lc in zip(warm.levels, cold.levels):
            np.testing.assert_allclose(lw.w, lc.w, atol=1e-7)
            np.testing.assert_allclose(lw.v, lc.v, atol=1e-7)


# ------------------------------------------------------------------ known solver defects
def _slack_chain(K: int = 10) -> Level:
    """y = 0 (weight 1), y >= 1 (weight 10) and y <= 0.1 k, k = 1..K, all in one level.

    At the least-squares point y = 0 only ``y >= 1`` is violated; every round of the cascade's
    slack-on-demand loop then finds exactly one more bound ``y <= 0.1 k`` blocking, so the
    exact answer (y = 0.95, cost 3.575, from the reference) needs about K - 1 rounds.
    """
    A = np.vstack([[[-1.0]], np.ones((K, 1))])
    a = np.concatenate([[1.0], -0.1 * np.arange(1, K + 1)])
    V = np.concatenate([[10.0], np.ones(K)])
    return Level(A=A, a=a, V=V, B=[[1.0]], b=[0.0], name="chain")


@pytest.mark.parametrize("backend", BACKENDS)
def test_long_slack_chain_is_solved(backend):
    level = _slack_chain()
    ref = reference_hierarchy([level], 1)
    np.testing.assert_allclose(ref.y, [0.95], atol=1e-6)
    sol = solve_hierarchy([level], 1, backend=backend)
    assert sol.ok, sol.summary()
    np.testing.assert_allclose(sol.y, [0.95], atol=1e-6)
    assert_matches_reference(sol, ref, 1e-6)


def test_warm_start_survives_rows_moving_between_levels():
    solver = HierarchicalSolver(2, pinned_steps=False)  # the QP path's warm start
    low1 = Level(A=[[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]], a=[1.0, 1.0, -7.0],
                 B=[[1.0, 0.0]], b=[0.0], name="low")  # y0 <= -1 twice, y1 <= 7, wants y0 = 0
    top1 = Level(A=[[1.0, 0.0], [0.0, 1.0]], a=[-5.0, -5.0], name="top")
    first = solver.solve([top1, low1])
    assert first.levels[1].status is LevelStatus.OPTIMAL_QP
    # same total rows (2 + 3 = 3 + 2) for level 1's QP, but now 3 carried and 2 own rows
    top2 = Level(A=[[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]], a=[-5.0, -5.0, -9.0], name="top")
    low2 = Level(A=[[1.0, 0.0], [1.0, 0.0]], a=[1.0, 1.0], B=[[1.0, 0.0]], b=[0.0], name="low")
    second = solver.solve([top2, low2])
    cold = solve_hierarchy([top2, low2], 2)
    np.testing.assert_allclose(second.y, cold.y, atol=1e-8)


def test_proxqp_level_below_a_slackened_pair():
    top = Level(A=[[1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]], a=[0.0, 1.0, -0.2], name="top")
    low = Level(B=[[1.0, -1.0]], b=[-1.0], name="low")  # y0 + y1 = 0.5 (slacks), y0 - y1 <= 0.2
    for backend in ("daqp", "quadprog"):  # these get it right
        good = solve_hierarchy([top, low], 2, backend=backend)
        np.testing.assert_allclose(good.y, [0.35, 0.15], atol=1e-8)
    sol = solve_hierarchy([top, low], 2, backend="proxqp")
    assert sol.ok, sol.summary()
    np.testing.assert_allclose(sol.y, [0.35, 0.15], atol=1e-6)
    np.testing.assert_allclose(sol.levels[0].v, [0.5, 0.5, 0.0], atol=1e-6)
    np.testing.assert_allclose(sol.levels[1].w, [-0.8], atol=1e-6)


def test_a_zero_cost_level_whose_step_breaks_a_carried_row_is_pinned_without_a_qp():
    """y0 + y1 = 2 below y0 <= 0.5: the least-squares step (1, 1) breaks the bound; held at it,
    (0.5, 1.5) meets the equality exactly, the optimum (cost 0) without a QP."""
    top = Level(A=[[1.0, 0.0]], a=[-0.5], name="y0 <= 0.5")
    low = Level(B=[[1.0, 1.0]], b=[-2.0], name="y0 + y1 = 2")
    sol = solve_hierarchy([top, low], 2)
    assert sol.levels[1].status is LevelStatus.OPTIMAL_PINNED and sol.levels[1].qp_solves == 0
    np.testing.assert_allclose(sol.y, [0.5, 1.5], atol=1e-12)
    np.testing.assert_allclose(sol.levels[1].w, [0.0], atol=1e-12)
    assert sol.levels[1].nullspace_dim == 1  # the bound is not held for lower levels
    qp = HierarchicalSolver(2, pinned_steps=False).solve([top, low])
    assert qp.levels[1].status is LevelStatus.OPTIMAL_QP
    np.testing.assert_allclose(qp.levels[1].w, [0.0], atol=1e-9)



@pytest.mark.parametrize("backend", BACKENDS)
def test_a_singular_level_whose_least_squares_point_can_keep_its_rows_needs_no_polish(
        backend, monkeypatch):
    """A level with fewer equalities than freedom (a singular QP) whose equalities can be met
    exactly while its bounds hold, as the controller's hard level while a foot unloads: its
    optimum is found by one strictly convex projection (no proximal iterations), and the
    hierarchy matches the independent reference, below it too."""
    rng = np.random.default_rng(4)
    n = 12
    B = rng.standard_normal((3, n))
    y_ls = np.linalg.lstsq(B, np.ones(3), rcond=None)[0]  # where the least-squares step goes
    bounds = np.eye(n)[:4]
    top = Level(B=B, b=-np.ones(3), A=bounds, a=-(y_ls[:4] - 0.3 * np.abs(y_ls[:4]) - 0.05),
                name="equalities under bounds the least-squares point breaks")
    low = Level(B=np.eye(n), b=-rng.standard_normal(n), name="posture")
    singular_calls = spy_on_singular_solves(monkeypatch)
    sol = HierarchicalSolver(n, backend=backend, pinned_steps=False).solve([top, low])
    assert sol.ok and sol.levels[0].status is LevelStatus.OPTIMAL_QP
    assert sol.levels[0].qp_solves == 1
    if backend == "daqp":  # (the posture level below may need its own, regular, QP)
        assert singular_calls and not any(singular_calls)
    np.testing.assert_allclose(sol.levels[0].w, 0.0, atol=1e-9)
    assert (bounds @ sol.y - (y_ls[:4] - 0.3 * np.abs(y_ls[:4]) - 0.05)).max() <= 1e-9
    assert sol.levels[0].nullspace_dim == n - 3  # nothing held: the cost is 0 on the whole set
    ref = reference_hierarchy([top, low], n)
    assert judge_against_reference(sol, ref, [top, low], n) == ""


def test_a_pinned_step_with_a_residual_is_certified_by_its_multipliers():
    """y0 = 2 and y0 - y1 = 0 below y0 <= 0.5: held at the bound (multiplier > 0, certified);
    the bound then holds with equality for the levels below."""
    top = Level(A=[[1.0, 0.0]], a=[-0.5], name="y0 <= 0.5")
    low = Level(B=[[1.0, 0.0], [0.0, 1.0]], b=[-2.0, 0.0], name="y = (2, 0)")
    below = Level(B=[[1.0, 0.0]], b=[-5.0], name="y0 = 5, blocked")
    sol = solve_hierarchy([top, low, below], 2)
    assert sol.levels[1].status is LevelStatus.OPTIMAL_PINNED and sol.levels[1].qp_solves == 0
    np.testing.assert_allclose(sol.y, [0.5, 0.0], atol=1e-12)
    np.testing.assert_allclose(sol.levels[1].w, [-1.5, 0.0], atol=1e-12)
    qp = HierarchicalSolver(2, pinned_steps=False).solve([top, low, below])
    for a, b in zip(sol.levels, qp.levels):
        np.testing.assert_allclose(a.w, b.w, atol=1e-8)
        np.testing.assert_allclose(a.v, b.v, atol=1e-8)
    # an own inequality the level pushes against goes to the QP (it would take a slack)
    own = Level(A=[[1.0, 0.0]], a=[-0.5], B=[[1.0, 0.0]], b=[-2.0], name="y0 <= 0.5, y0 = 2")
    assert solve_hierarchy([own], 2).levels[0].status is LevelStatus.OPTIMAL_QP


def _drop_case():
    """Level 1 holds y0 <= 1 and y0 + y1 <= 1.5; level 2 asks for y = (2, 2). The plain
    least-squares step breaks both rows, but holding both gives y0's row a negative multiplier:
    the optimum (0.75, 0.75) holds only the sum."""
    top = Level(A=np.array([[1.0, 0.0], [1.0, 1.0]]), a=np.array([-1.0, -1.5]), name="limits")
    low = Level(B=np.eye(2), b=np.array([-2.0, -2.0]), name="target")
    return [top, low]


def test_active_set_step_releases_a_row_the_cost_pulls_away_from():
    """The compiled active-set step solves the level without a QP and matches the QP path."""
    solver = HierarchicalSolver(2)
    sol = solver.solve(_drop_case())
    assert sol.ok, sol.summary()
    assert sol.levels[1].status is LevelStatus.OPTIMAL_PINNED
    assert sol.qp_solves == 0
    np.testing.assert_allclose(sol.y, [0.75, 0.75], atol=1e-9)
    qp = solve_hierarchy(_drop_case(), 2, pinned_steps=False)
    assert qp.levels[1].status is LevelStatus.OPTIMAL_QP
    np.testing.assert_allclose(sol.y, qp.y, atol=1e-6)
    np.testing.assert_allclose(sol.levels[0].v, 0.0, atol=1e-12)  # the limits hold
    assert_matches_reference(sol, reference_hierarchy(_drop_case(), 2), tolerance(_drop_case(), 2))


def test_held_rows_of_the_last_solve_are_guessed_and_still_certified():
    """A second solve starts from the rows held in the first (the guess), with the same
    answer; when the problem changes so that the guess is wrong, the answer is still the
    optimum (the guess is checked, not trusted)."""
    solver = HierarchicalSolver(2, start_from_previous=False)
    first = solver.solve(_drop_case())
    again = solver.solve(_drop_case())
    np.testing.assert_allclose(again.y, first.y, atol=1e-12)
    assert again.levels[1].status is LevelStatus.OPTIMAL_PINNED
    moved = _drop_case()
    moved[1] = Level(B=np.eye(2), b=np.array([-2.0, 0.5]), name="target")  # y = (2, -0.5)
    sol = solver.solve(moved)  # now only y0 <= 1 binds: (1, -0.5)
    np.testing.assert_allclose(sol.y, [1.0, -0.5], atol=1e-9)
    np.testing.assert_allclose(sol.y, solve_hierarchy(moved, 2, pinned_steps=False).y, atol=1e-6)


def test_the_active_set_polish_certifies_the_optimum_of_a_singular_qp_and_nothing_else():
    """``min 1/2 (x0^2 + x1^2) - x0 - x1`` (x2 free of cost) subject to ``x0 + x2 <= 0.5``,
    ``x1 <= 0.25``, ``-x2 <= 0``: on its active set (all three rows) the KKT solve gives
    the proximal back-end's optimum; an active set with a row that should not
    be in it (a negative multiplier) or without one that should (a row broken) is refused."""
    H = np.diag([1.0, 1.0, 0.0])
    f = np.array([-1.0, -1.0, 0.0])
    G = np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]])
    upper = np.array([0.5, 0.25, 0.0])
    solver = HierarchicalSolver(3)
    exact = solver.backend.solve(H, f, G, upper, singular=True)
    active = exact.multipliers > 1e-9
    polished = solver._kkt_polish(H, f, G, upper, active)
    assert polished is not None

    def cost(x):
        return 0.5 * x @ H @ x + f @ x

    assert cost(polished.x) <= cost(exact.x) + 1e-9
    assert (G @ polished.x - upper).max() <= 1e-12 and (polished.multipliers >= 0).all()
    np.testing.assert_allclose(polished.x[:2], [0.5, 0.25], atol=1e-12)
    wrong = active.copy()
    wrong[1] = False  # x1 <= 0.25 left out: the minimiser breaks it
    assert solver._kkt_polish(H, f, G, upper, wrong) is None
    assert solver._kkt_polish(H, f, G, np.array([0.5, 2.0, 0.0]), active) is None  # x1 = 2 pushes back
