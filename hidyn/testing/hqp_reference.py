"""Independent references for the strict-priority QP cascade (Herzog et al. 2014, Sect. II-B).

Nothing here imports the cascade's algorithm: only :class:`hidyn.hqp.Level` is used, and only
to read the weighted rows ``Ā, ā, B̄, b̄`` (raw arrays work as well, see :class:`RefLevel`).

1. :func:`reference_hierarchy` solves the hierarchy level by level in the FULL variable space
   with CVXPY + Clarabel (no nullspace basis, no slack-on-demand, no least-squares shortcut).
   Level r solves::

       min_{y, v}  ||v||^2 + ||B_r y + b_r||^2
       s.t.        A_r y + a_r <= v
                   for every higher level j < r (its optimal set):
                       B_j y + b_j = w_j*
                       A_j y + a_j <= v_j* (+ tol)

   How the optimal sets are expressed, and why: the slacks ``(w_j*, v_j*)`` of a level are unique
   (its objective is strictly convex in them), so the optimal set of level j is exactly
   ``{y in optimal set of j-1 : B_j y + b_j = w_j*, A_j y + a_j <= v_j*}``.
   Imposed literally, round-off in the interior-point solutions makes later QPs infeasible
   (redundant equality stacks, slabs of zero width), so (see :func:`reference_hierarchy`):
   the equalities are imposed exactly but in a consistent form (``E y = E y_prev`` with E an
   SVD row basis of all higher B_j), and the inequalities are relaxed by a small
   ``tol = abs_tol * (1 + max|data|)`` (default ``abs_tol = 1e-8``, Clarabel at 1e-10
   tolerances). A lower level can exploit that relaxation only by O(tol * conditioning), far
   below the 1e-5-relative comparison tolerance used by the tests. (A cost bound
   ``||v_j||^2 + ||w_j||^2 <= f_j* + tol`` leaks O(sqrt(tol)) and is not used.)

   The returned ``w*`` and ``v*`` are evaluated from the optimal y: ``w* = B y + b``,
   ``v* = max(0, A y + a)`` (identical to Clarabel's v up to its tolerance).

2. :func:`pinv_projection` is the classic equality-only nullspace-projection recursion::

       y_0 = 0, Z_0 = I
       y_r = y_{r-1} + pinv(B_r Z_{r-1}) (-(b_r + B_r y_{r-1}))
       Z_r = Z_{r-1} (I - pinv(B_r Z_{r-1}) B_r Z_{r-1})

   (singular values of ``B_r Z_{r-1}`` below ``1e-9 * max(1, ||B_r||)`` count as zero; ``Z_r`` stays the orthogonal projector onto the common kernel, so the update lies in it).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import cvxpy as cp
import numpy as np

CLARABEL_OPTIONS = {
    "tol_gap_abs": 1e-10,
    "tol_gap_rel": 1e-10,
    "tol_feas": 1e-10,
    "tol_ktratio": 1e-8,
    "max_iter": 500,
}


@dataclass
class RefLevel:
    """Raw rows of one level (already weighted): ``A y + a <= 0``, ``B y + b = 0``."""

    A: np.ndarray
    a: np.ndarray
    B: np.ndarray
    b: np.ndarray


@dataclass
class RefLevelResult:
    """Optimal slacks of one level: ``w* = B y + b``, ``v* = max(0, A y + a)``, their cost."""

    w: np.ndarray
    v: np.ndarray
    cost: float
    status: str


@dataclass
class RefSolution:
    """Per-level results and the y found at the last level (y is not unique in general)."""

    levels: list[RefLevelResult]
    y: np.ndarray


def as_ref_level(level, n: int) -> RefLevel:
    """Read the weighted rows of a ``hidyn.hqp.Level`` (or a RefLevel / 4-tuple) as n-column arrays."""
    if isinstance(level, RefLevel):
        A, a, B, b = level.A, level.a, level.B, level.b
    elif isinstance(level, tuple):
        A, a, B, b = level
    else:
        A, a, B, b = level.A, level.a, level.B, level.b
    A = np.asarray(A, dtype=float).reshape(-1, n) if np.size(A) else np.zeros((0, n))
    B = np.asarray(B, dtype=float).reshape(-1, n) if np.size(B) else np.zeros((0, n))
    a = np.asarray(a, dtype=float).reshape(-1) if np.size(a) else np.zeros(0)
    b = np.asarray(b, dtype=float).reshape(-1) if np.size(b) else np.zeros(0)
    return RefLevel(A, a, B, b)


def level_scale(level: RefLevel) -> float:
    """Largest absolute entry of the level's data (0 for an empty level)."""
    vals = [np.abs(x).max() for x in (level.A, level.a, level.B, level.b) if x.size]
    return float(max(vals)) if vals else 0.0


def data_norm(levels, n: int) -> float:
    """Frobenius norm of all (weighted) data of the hierarchy: used to scale test tolerances."""
    total = 0.0
    for lv in levels:
        r = as_ref_level(lv, n)
        for x in (r.A, r.a, r.B, r.b):
            total += float(np.sum(x * x))
    return float(np.sqrt(total))


class ReferenceError(RuntimeError):
    """The reference solver itself failed (the test should then not judge the cascade)."""


def _row_basis(M: np.ndarray, rtol: float = 1e-10) -> np.ndarray:
    """Orthonormal basis (as rows) of the row space of M (SVD; redundant rows dropped)."""
    if M.shape[0] == 0:
        return M
    _u, s, vt = np.linalg.svd(M, full_matrices=False)
    keep = s > rtol * max(s[0], 1.0) if s.size else np.zeros(0, bool)
    return vt[keep]


def _solve_level(lv: RefLevel, y, y_prev: np.ndarray, E: np.ndarray,
                 ineq_rows: list[tuple[np.ndarray, np.ndarray, np.ndarray]], tol: float):
    """One level's QP; returns (y, status, multipliers of each carried inequality block)."""
    m, p = lv.A.shape[0], lv.B.shape[0]
    terms = []
    cons = []
    if E.shape[0]:
        cons.append(E @ y == E @ y_prev)
    carried = []
    for A_j, a_j, v_j in ineq_rows:
        con = A_j @ y + a_j <= v_j + tol
        carried.append(con)
        cons.append(con)
    if p:
        terms.append(cp.sum_squares(lv.B @ y + lv.b))
    if m:
        v = cp.Variable(m)
        terms.append(cp.sum_squares(v))
        cons.append(lv.A @ y + lv.a <= v)
    prob = cp.Problem(cp.Minimize(sum(terms)), cons)
    try:
        with warnings.catch_warnings():  # "solution may be inaccurate": status is checked
            warnings.simplefilter("ignore", UserWarning)
            prob.solve(solver=cp.CLARABEL, **CLARABEL_OPTIONS)
    except cp.SolverError as e:  # pragma: no cover - reference trouble
        return None, f"Clarabel failed: {e}", []
    if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or y.value is None:
        return None, f"reference QP status {prob.status}", []
    duals = [np.atleast_1d(np.asarray(c.dual_value, dtype=float)) for c in carried]
    return np.asarray(y.value, dtype=float).copy(), prob.status, duals


def _meets_carried(y_new: np.ndarray, y_prev: np.ndarray, E: np.ndarray,
                   ineq_rows: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
                   tol: float) -> bool:
    """Whether ``y_new`` keeps the higher levels' optimal sets within ``tol`` (a solver answer
    flagged inaccurate is used when it does: a looser relaxation would let the level buy cost
    by breaking them)."""
    if E.shape[0] and np.abs(E @ (y_new - y_prev)).max() > tol:
        return False
    return all((A_j @ y_new + a_j - v_j).max(initial=-np.inf) <= tol
               for A_j, a_j, v_j in ineq_rows)


#: a carried inequality whose multiplier exceeds this (relative to 1 + the largest) is an
#: implicit equality of the optimal set and joins the exact equality constraints
FIX_DUAL_REL = 1e-3


def reference_hierarchy(levels, n: int, abs_tol: float = 1e-9) -> RefSolution:
    """Solve the hierarchy in the full variable space with CVXPY + Clarabel (see module doc).

    Implementation of the optimal-set constraints of the higher levels (all standard facts about
    the optimal set of a convex QP, none borrowed from the cascade's code):
      * equalities: every row known to be constant on the optimal set (all B_j rows; own
        inequality rows that came out with a positive slack v_i* > 0, since v* is unique; and
        carried inequality rows with a clearly positive multiplier, since a positive multiplier
        forces the row active on the whole optimal set) is stacked into M, and M is replaced by
        an orthonormal SVD basis E of its row space, imposed EXACTLY as ``E y = E y_prev``
        with y_prev the previous level's optimal point. This is always consistent (y_prev
        satisfies it: no round-off infeasibility, even for redundant or rank-deficient stacks);
      * the remaining inequalities: ``A_j y + a_j <= v_j* + tol`` with
        ``tol = abs_tol * (1 + max |data|)`` (default abs_tol = 1e-9). When the solver finds no
        answer that keeps them within 2 tol (also one it flags inaccurate), the level is
        retried with tol x10, x100, x1000.
    A lower level can exploit the relaxation by at most (its multipliers) x tol in cost, which
    is what bounds the accuracy of this reference (about 1e-7 on the Table-III-like tests).
    """
    refs = [as_ref_level(lv, n) for lv in levels]
    y = cp.Variable(n)
    results: list[RefLevelResult] = []
    y_val = np.zeros(n)
    M = np.zeros((0, n))
    E = np.zeros((0, n))
    ineq_rows: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    scale = 1.0 + max([level_scale(r) for r in refs] or [0.0])
    for lv in refs:
        m, p = lv.A.shape[0], lv.B.shape[0]
        if m == 0 and p == 0:
            results.append(RefLevelResult(np.zeros(0), np.zeros(0), 0.0, "empty"))
            continue
        best = None
        for factor in (1.0, 10.0, 100.0, 1000.0):
            tol = abs_tol * scale * factor
            out = _solve_level(lv, y, y_val, E, ineq_rows, tol)
            if out[0] is not None and _meets_carried(out[0], y_val, E, ineq_rows, 2.0 * tol):
                best = out  # the tightest relaxation whose answer keeps the higher levels
                break
        if best is None:
            raise ReferenceError(out[1])
        y_val, status, duals = best
        w_star = lv.B @ y_val + lv.b if p else np.zeros(0)
        own = lv.A @ y_val + lv.a if m else np.zeros(0)
        v_star = np.maximum(own, 0.0)
        results.append(
            RefLevelResult(w_star, v_star, float(w_star @ w_star + v_star @ v_star), status)
        )
        new_rows = [lv.B] if p else []
        # carried rows with a clearly positive multiplier become equalities
        lam_max = max([d.max() for d in duals if d.size] or [0.0])
        kept = []
        for (A_j, a_j, v_j), lam in zip(ineq_rows, duals):
            strong = lam > FIX_DUAL_REL * (1.0 + lam_max)
            if strong.any():
                new_rows.append(A_j[strong])
            if (~strong).any():
                kept.append((A_j[~strong], a_j[~strong], v_j[~strong]))
        ineq_rows = kept
        if m:
            slackened = v_star > 1e-7 * scale
            if slackened.any():
                new_rows.append(lv.A[slackened])
            if (~slackened).any():
                ineq_rows.append((lv.A[~slackened], lv.a[~slackened], v_star[~slackened]))
        if new_rows:
            M = np.vstack([M] + new_rows)
            E = _row_basis(M)
    return RefSolution(results, y_val)


@dataclass
class PinvSolution:
    """Result of the pseudo-inverse projection recursion."""

    y: np.ndarray
    w: list[np.ndarray]  # B_r y_final + b_r per level
    Z: np.ndarray  # final projector onto the common kernel
    nullspace_dim: int


def _pinv(M: np.ndarray, cutoff: float) -> np.ndarray:
    """Pseudo-inverse dropping singular values <= cutoff (ABSOLUTE: B Z is ~1e-17, not 0,
    when the higher levels already fixed every direction B acts on)."""
    U, s, Vt = np.linalg.svd(M, full_matrices=False)
    keep = s > cutoff
    return (Vt[keep].T / s[keep]) @ U[:, keep].T


def pinv_projection(levels, n: int, rtol: float = 1e-9) -> PinvSolution:
    """Equality-only nullspace projection (see module doc); inequalities must be absent."""
    refs = [as_ref_level(lv, n) for lv in levels]
    y = np.zeros(n)
    Z = np.eye(n)
    for lv in refs:
        if lv.A.shape[0]:
            raise ValueError("pinv_projection handles equality-only stacks")
        if lv.B.shape[0] == 0:
            continue
        BZ = lv.B @ Z
        P = _pinv(BZ, rtol * max(1.0, float(np.linalg.norm(lv.B, 2))))
        y = y + P @ (-(lv.b + lv.B @ y))
        Z = Z @ (np.eye(n) - P @ BZ)
    w = [lv.B @ y + lv.b if lv.B.shape[0] else np.zeros(0) for lv in refs]
    sv = np.linalg.svd(Z, compute_uv=False) if n else np.zeros(0)
    dim = int(np.count_nonzero(sv > 0.5))
    return PinvSolution(y, w, Z, dim)


def tolerance(levels, n: int, rel: float = 1e-5) -> float:
    """The comparison tolerance of the tests: ``rel * (1 + ||all data||_F)``."""
    return rel * (1.0 + data_norm(levels, n))


def assert_matches_reference(sol, ref: RefSolution, tol: float, upto: int | None = None) -> None:
    """Every level's (w, v) of a hidyn solution equals the reference's within ``tol`` (max-abs)."""
    count = len(ref.levels) if upto is None else upto
    for k in range(count):
        got, want = sol.levels[k], ref.levels[k]
        np.testing.assert_allclose(
            got.w, want.w, rtol=0, atol=tol, err_msg=f"level {k}: w differs from the reference"
        )
        np.testing.assert_allclose(
            got.v, want.v, rtol=0, atol=tol, err_msg=f"level {k}: v differs from the reference"
        )


def optimality_gaps(levels, n: int, y: np.ndarray, feasibility_tol: float = 1e-10,
                    radius: float | None = None) -> list[float]:
    """An independent certificate of a lexicographic solution ``y``: per level, how much its
    cost could still fall over the optimal sets of the levels above it.

    Level k's cost as a function of y is ``f_k(y) = ||max(0, A_k y + a_k)||^2 + ||B_k y + b_k||^2``
    (convex, continuously differentiable). The optimal set of the levels above, described by
    the slacks of ``y`` itself, is the polyhedron
    ``P = {x: A_j x + a_j <= max(0, A_j y + a_j), B_j x + b_j = B_j y + b_j, j < k}``, and
    ``y`` minimises ``f_k`` over ``P`` exactly when no point of ``P`` descends along the
    gradient: ``min_{x in P} grad f_k(y)^T (x - y) = 0`` (first-order condition of a convex
    function over a polyhedron). The linear programme is solved by HiGHS' simplex over ``P``
    intersected with the box ``|x - y|_inf <= radius`` (default ``1 + |y|_inf``: a solver's
    round-off along an unbounded direction of ``P`` gives a small gap, not an unbounded one);
    nothing of the cascade is used. Since ``f_k(x) >= f_k(y) + grad^T (x - y)``, the gap bounds
    what any point of ``P`` in the box can gain on level k.

    Returns:
        One gap per level (>= 0 up to the LP's tolerance when ``y`` is lexicographically optimal).
    """
    from scipy.optimize import linprog

    refs = [as_ref_level(lv, n) for lv in levels]
    y = np.asarray(y, dtype=float)
    A_ub: list[np.ndarray] = []
    b_ub: list[np.ndarray] = []
    A_eq: list[np.ndarray] = []
    b_eq: list[np.ndarray] = []
    gaps: list[float] = []
    if radius is None:
        radius = 1.0 + float(np.abs(y).max(initial=0.0))
    box = [(yi - radius, yi + radius) for yi in y]
    for lv in refs:
        own = lv.A @ y + lv.a
        w = lv.B @ y + lv.b
        gradient = 2.0 * (lv.A.T @ np.maximum(own, 0.0) + lv.B.T @ w)
        if not np.any(gradient):
            gaps.append(0.0)
        else:
            res = linprog(
                gradient,
                A_ub=np.vstack(A_ub) if A_ub else None, b_ub=np.concatenate(b_ub) if b_ub else None,
                A_eq=np.vstack(A_eq) if A_eq else None, b_eq=np.concatenate(b_eq) if b_eq else None,
                bounds=box, method="highs",
                options={"primal_feasibility_tolerance": feasibility_tol,
                         "dual_feasibility_tolerance": feasibility_tol})
            if res.status != 0:
                raise ReferenceError(f"certificate LP failed: {res.message}")
            else:
                gaps.append(max(0.0, float(gradient @ (y - res.x))))
        if lv.A.shape[0]:
            A_ub.append(lv.A)
            b_ub.append(np.maximum(own, 0.0) - lv.a)
        if lv.B.shape[0]:
            A_eq.append(lv.B)
            b_eq.append(w - lv.b)
    return gaps


def held_set_violation(levels, n: int, x: np.ndarray, y: np.ndarray, upto: int) -> float:
    """How far ``x`` breaks the optimal sets of levels ``0..upto-1`` as described by the
    slacks of ``y``: the largest ``A_j x + a_j - max(0, A_j y + a_j)`` and
    ``|B_j (x - y)|`` over those levels."""
    worst = 0.0
    for lv in (as_ref_level(level, n) for level in levels[:upto]):
        if lv.A.shape[0]:
            worst = max(worst, float((lv.A @ x + lv.a - np.maximum(lv.A @ y + lv.a, 0.0)).max()))
        if lv.B.shape[0]:
            worst = max(worst, float(np.abs(lv.B @ (x - y)).max()))
    return worst


def judge_against_reference(sol, ref: RefSolution, levels, n: int, rel: float = 1e-5,
                            abs_tol: float = 1e-6, feasibility_tol: float | None = None) -> str:
    """Compare a cascade solution with the reference, feasibility first.

    The cascade's solution must be certified (:func:`optimality_gaps` within the comparison
    tolerance at every level). At the first level whose costs differ by more than
    ``rel * cost + abs_tol``: a lower cost on the reference's side that breaks the optimal
    set of a higher level (as the cascade's certified solution describes it) by more than
    ``feasibility_tol`` is the reference's error, and so is a higher one; a lower cost on the
    reference's side that keeps the higher levels fails the comparison.

    Returns:
        "" when every level agrees, else a note of the reference's error.

    Raises:
        AssertionError: the cascade's solution is not certified, or a feasible reference point
            beats it.
    """
    if feasibility_tol is None:
        feasibility_tol = 1e-9 * (1.0 + max([level_scale(as_ref_level(lv, n)) for lv in levels]
                                            or [0.0]))
    gaps = optimality_gaps(levels, n, sol.y)
    for k, gap in enumerate(gaps):
        bound = rel * sol.levels[k].cost + abs_tol
        assert gap <= bound, (f"level {k}: the cascade's point is not optimal over the higher "
                              f"levels' optimal sets (a descent of {gap:.3g} > {bound:.3g})")
    for k, level in enumerate(ref.levels):
        got, want = sol.levels[k].cost, level.cost
        if abs(got - want) <= rel * max(abs(got), abs(want)) + abs_tol:
            continue
        breach = held_set_violation(levels, n, ref.y, sol.y, k)
        if want < got:
            assert breach > feasibility_tol, (
                f"level {k}: the reference's cost {want:.9g} beats the cascade's {got:.9g} at a "
                f"point that keeps the higher levels (within {breach:.3g})")
            return (f"level {k}: the reference's lower cost {want:.9g} (cascade {got:.9g}) breaks "
                    f"a higher level's optimal set by {breach:.3g}: the reference's error")
        return (f"level {k}: the reference's cost {want:.9g} is above the cascade's certified "
                f"{got:.9g}: the reference's error")
    return ""
