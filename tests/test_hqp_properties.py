"""Property tests of the cascade on random hierarchies (hypothesis, derandomized, no database).

Tolerance: every comparison of slacks (w, v) uses ``1e-5 * (1 + ||all weighted data||_F)``
(:func:`hqp_reference.tolerance`): the cascade works at ~1e-9, the CVXPY/Clarabel reference at
~1e-7 (its optimal-set relaxation, see hqp_reference), and the data have entries of order one,
so this leaves two orders of margin while still catching any priority or optimality error,
which shows up at the scale of the data.

Structure is drawn by hypothesis (number of levels, n, kinds, sizes, ranks, conflicts);
the numbers themselves come from a numpy generator seeded by a drawn integer, so examples stay
well scaled (shrinking then simplifies the structure, not the floats).
"""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, note, reject, settings
from hypothesis import strategies as st

from hidyn.hqp import Level, LevelStatus, solve_hierarchy
from hidyn.testing.hqp_reference import (
    ReferenceError,
    assert_matches_reference,
    pinv_projection,
    reference_hierarchy,
    tolerance,
)

BACKENDS = ["daqp", "proxqp", "quadprog"]

# HIDYN_HYPOTHESIS_EXPLORE=1: random (not derandomized) search, for bug hunting outside CI
_EXPLORE = os.environ.get("HIDYN_HYPOTHESIS_EXPLORE") == "1"
_SCALE = 10 if _EXPLORE else 1

CI = settings(
    deadline=None,
    derandomize=not _EXPLORE,
    database=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)

KINDS = ["eq", "ineq", "mixed", "empty", "infeasible_pairs", "rank_deficient_eq"]


@st.composite
def level_specs(draw, n: int):
    kind = draw(st.sampled_from(KINDS))
    p = m = 0
    rank = None
    pairs = 0
    if kind == "eq":
        p = draw(st.integers(1, n + 2))
    elif kind == "rank_deficient_eq":
        p = draw(st.integers(1, n + 3))
        rank = draw(st.integers(0, max(0, min(p, n) - 1)))
    elif kind == "ineq":
        m = draw(st.integers(1, 2 * n + 2))
    elif kind == "mixed":
        p = draw(st.integers(1, n + 1))
        m = draw(st.integers(1, 2 * n + 1))
        if draw(st.booleans()):
            rank = draw(st.integers(0, max(0, min(p, n) - 1)))
    elif kind == "infeasible_pairs":
        pairs = draw(st.integers(1, n))
        m = draw(st.integers(0, n))
        if draw(st.booleans()):
            p = draw(st.integers(1, n))
    weighted = draw(st.booleans())
    return {"kind": kind, "p": p, "m": m, "rank": rank, "pairs": pairs, "weighted": weighted}


@st.composite
def hierarchies(draw, max_levels: int = 8, max_n: int = 12, equality_only: bool = False):
    n = draw(st.integers(1, max_n))
    count = draw(st.integers(1, max_levels))
    if equality_only:
        specs = []
        for _ in range(count):
            p = draw(st.integers(0, n + 2))
            rank = draw(st.one_of(st.none(), st.integers(0, max(0, min(p, n) - 1))))
            specs.append({"kind": "eq", "p": p, "m": 0, "rank": rank, "pairs": 0,
                              "weighted": draw(st.booleans())})
    else:
        specs = [draw(level_specs(n)) for _ in range(count)]
    seed = draw(st.integers(0, 2**31 - 1))
    integer = draw(st.booleans())  # small integers: exact ties, dependent rows, degeneracy
    return n, build_levels(n, specs, seed, integer), specs


def build_levels(n: int, specs, seed: int, integer: bool) -> list[Level]:
    rng = np.random.default_rng(seed)

    def mat(rows, cols):
        if integer:
            return rng.integers(-2, 3, (rows, cols)).astype(float)
        return rng.standard_normal((rows, cols))

    levels = []
    for k, s in enumerate(specs):
        name = f"L{k}:{s['kind']}"
        if s["kind"] == "empty":
            levels.append(Level(name=name))
            continue
        kw: dict = {}
        p, m = s["p"], s["m"]
        if p:
            if s["rank"] is not None:
                B = mat(p, s["rank"]) @ mat(s["rank"], n) if s["rank"] else np.zeros((p, n))
            else:
                B = mat(p, n)
            kw.update(B=B, b=2.0 * mat(p, 1)[:, 0])
            if s["weighted"]:
                kw["W"] = rng.uniform(0.3, 3.0, p)
        rows_A, rows_a = [], []
        if m:
            A = mat(m, n)
            rows_A.append(A)
            rows_a.append(-np.abs(mat(m, 1)[:, 0]) + 0.5 * mat(m, 1)[:, 0])
        if s["pairs"]:
            idx = rng.integers(0, n, s["pairs"])
            E = np.eye(n)[idx]
            c = mat(s["pairs"], 1)[:, 0]
            d = np.abs(mat(s["pairs"], 1)[:, 0]) + 0.5
            rows_A += [E, -E]  # y_i <= c  and  y_i >= c + d
            rows_a += [-c, c + d]
        if rows_A:
            A = np.vstack(rows_A)
            kw.update(A=A, a=np.concatenate(rows_a))
            if s["weighted"]:
                kw["V"] = rng.uniform(0.3, 3.0, A.shape[0])
        levels.append(Level(name=name, **kw))
    return levels


def _solve(levels, n, backend="daqp", **options):
    sol = solve_hierarchy(levels, n, backend=backend, **options)
    assert sol.ok, sol.summary()
    assert np.isfinite(sol.y).all()
    return sol


def _check_invariants(sol, levels, tol):
    for k, (lv, res) in enumerate(zip(levels, sol.levels)):
        assert np.all(res.v >= 0), f"level {k}: negative slack"
        assert res.v.shape == (lv.num_inequalities,) and res.w.shape == (lv.num_equalities,)
        if lv.num_inequalities:
            own = lv.A @ sol.y + lv.a
            # every level's inequalities hold at the final y within its optimal slack ...
            assert np.all(own <= res.v + tol), f"level {k}: inequality beyond its optimal slack"
            # ... and its slack is exactly the one at the final y (v* is unique on the optimal set)
            np.testing.assert_allclose(np.maximum(own, 0.0), res.v, atol=tol,
                                       err_msg=f"level {k}: v changed by lower levels")
        if lv.num_equalities:
            np.testing.assert_allclose(lv.B @ sol.y + lv.b, res.w, atol=tol,
                                       err_msg=f"level {k}: w changed by lower levels")
        if res.status is LevelStatus.EMPTY:
            assert lv.num_inequalities == 0 and lv.num_equalities == 0


# ---------------------------------------------------------------------------- properties
def test_matches_full_space_reference():
    """The cascade's per-level slacks equal the full-space reference's on random hierarchies.

    Cases the reference itself cannot solve are rejected, not judged; they are counted, and the
    test asks that nearly all of the drawn cases were judged (a reference that fails on many
    would otherwise pass the property by judging almost nothing).
    """
    counts = {"judged": 0, "reference_failed": 0}
    examples = 210 * _SCALE

    @settings(CI, max_examples=examples)
    @given(hierarchies())
    def check(case):
        n, levels, specs = case
        note(f"n={n} specs={specs}")
        tol = tolerance(levels, n)
        sol = _solve(levels, n)
        note(sol.summary())
        try:
            ref = reference_hierarchy(levels, n)
        except ReferenceError:
            counts["reference_failed"] += 1
            reject()
        counts["judged"] += 1
        assert_matches_reference(sol, ref, tol)
        _check_invariants(sol, levels, tol)

    check()
    assert counts["judged"] >= 0.95 * examples, counts
    assert counts["reference_failed"] <= 0.05 * counts["judged"], counts


@settings(CI, max_examples=180 * _SCALE)
@given(hierarchies(), st.data())
def test_appending_a_lower_level_never_changes_higher_levels(case, data):
    n, levels, _specs = case
    tol = tolerance(levels, n)
    full = _solve(levels, n)
    k = data.draw(st.integers(0, len(levels) - 1), label="prefix length")
    prefix = _solve(levels[:k], n) if k else None
    short = _solve(levels[:-1], n) if len(levels) > 1 else None
    for cut in (c for c in (prefix, short) if c is not None):
        for j, (a, b) in enumerate(zip(cut.levels, full.levels)):
            np.testing.assert_allclose(a.w, b.w, atol=tol, err_msg=f"level {j}: w")
            np.testing.assert_allclose(a.v, b.v, atol=tol, err_msg=f"level {j}: v")


@settings(CI, max_examples=150 * _SCALE)
@given(hierarchies())
def test_all_backends_agree(case):
    n, levels, _specs = case
    tol = tolerance(levels, n)
    sols = {be: _solve(levels, n, be, pinned_steps=False) for be in BACKENDS}  # every QP
    base = sols["daqp"]
    for be, sol in sols.items():
        for j, (a, b) in enumerate(zip(sol.levels, base.levels)):
            np.testing.assert_allclose(a.w, b.w, atol=tol, err_msg=f"{be} level {j}: w")
            np.testing.assert_allclose(a.v, b.v, atol=tol, err_msg=f"{be} level {j}: v")
        _check_invariants(sol, levels, tol)


@settings(CI, max_examples=240 * _SCALE)
@given(hierarchies(equality_only=True))
def test_equality_only_stacks_match_pseudo_inverse_projection(case):
    n, levels, _specs = case
    tol = tolerance(levels, n)
    ref = pinv_projection(levels, n)
    for backend in BACKENDS:
        sol = _solve(levels, n, backend)
        assert all(lv.status in (LevelStatus.OPTIMAL_LEAST_SQUARES, LevelStatus.NO_FREEDOM,
                                 LevelStatus.EMPTY) for lv in sol.levels), sol.summary()
        for j, res in enumerate(sol.levels):
            np.testing.assert_allclose(res.w, ref.w[j], atol=tol, err_msg=f"{backend} level {j}")
        if ref.nullspace_dim == 0:
            np.testing.assert_allclose(sol.y, ref.y, atol=tol, err_msg=f"{backend}: y")
        else:
            # y is not unique, but the cascade (like the pinv recursion) takes minimum-norm steps
            np.testing.assert_allclose(sol.y, ref.y, atol=tol, err_msg=f"{backend}: min-norm y")


@settings(CI, max_examples=150 * _SCALE)
@given(hierarchies())
def test_pinned_steps_agree_with_qps(case):
    """Levels taken by a pinned least-squares step have the (w, v) of their QP."""
    n, levels, _specs = case
    tol = tolerance(levels, n)
    pinned = _solve(levels, n)
    qps = _solve(levels, n, pinned_steps=False)
    for k, (a, b) in enumerate(zip(pinned.levels, qps.levels)):
        np.testing.assert_allclose(a.w, b.w, atol=tol, err_msg=f"level {k} w")
        np.testing.assert_allclose(a.v, b.v, atol=tol, err_msg=f"level {k} v")


@settings(CI, max_examples=120 * _SCALE)
@given(hierarchies(max_levels=4, max_n=6))
def test_solutions_are_deterministic_and_warm_starts_agree(case):
    from hidyn.hqp import HierarchicalSolver

    n, levels, _specs = case
    tol = tolerance(levels, n)
    solver = HierarchicalSolver(n)
    first = solver.solve(levels)
    second = solver.solve(levels)  # warm-started from the first
    assert first.ok and second.ok
    for a, b in zip(first.levels, second.levels):
        np.testing.assert_allclose(a.w, b.w, atol=tol)
        np.testing.assert_allclose(a.v, b.v, atol=tol)


@pytest.mark.parametrize("seed", range(3))
def test_infeasible_pairs_split_the_gap(seed):
    """y_i <= c and y_i >= c + d with nothing else: y_i = c + d/2, both slacks d/2."""
    rng = np.random.default_rng(seed)
    n = 4
    c = rng.standard_normal(n)
    d = rng.uniform(0.5, 2.0, n)
    level = Level(A=np.vstack((np.eye(n), -np.eye(n))), a=np.concatenate((-c, c + d)))
    for backend in BACKENDS:
        sol = _solve([level], n, backend)
        np.testing.assert_allclose(sol.y, c + d / 2, atol=1e-6)
        np.testing.assert_allclose(sol.levels[0].v, np.concatenate((d, d)) / 2, atol=1e-6)
