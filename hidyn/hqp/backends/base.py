"""The contract every QP back-end adapter fulfils."""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np


class QPStatus(enum.Enum):
    """Outcome of one QP solve, normalised across back-ends."""

    OPTIMAL = "optimal"
    INFEASIBLE = "infeasible"
    ITERATION_LIMIT = "iteration_limit"
    FAILED = "failed"
    UNKNOWN = "unknown"


@dataclass
class QPResult:
    """Solution of ``min 1/2 x'Hx + f'x  s.t.  G x <= upper``.

    Attributes:
        x: (nx,) primal solution (meaningful only when ``status`` is OPTIMAL).
        status: normalised outcome.
        raw_status: the back-end's own exit code, for diagnostics.
        multipliers: (m,) inequality multipliers, >= 0, positive on active rows.
        iterations: active-set changes or solver iterations.
    """

    x: np.ndarray
    status: QPStatus
    raw_status: object
    multipliers: np.ndarray
    iterations: int = 0


class QPBackend:
    """Base class: subclasses implement :meth:`solve`.

    ``warm_active`` is an optional boolean mask over the rows of G giving a guess of the
    active set (from the previous control tick); back-ends that cannot use it ignore it.
    ``singular`` tells that H is only positive semi-definite (the cascade's QPs are singular in
    the directions that do not change a level's cost); back-ends that need a definite H then
    iterate proximal-point steps, which converge to an exact minimiser. ``x_start`` is an
    optional primal guess (back-ends that cannot use it ignore it); adapters written before it
    existed should accept ``**kwargs``.
    """

    name = "base"

    def solve(
        self,
        H: np.ndarray,
        f: np.ndarray,
        G: np.ndarray,
        upper: np.ndarray,
        warm_active: np.ndarray | None = None,
        singular: bool = False,
    ) -> QPResult:  # pragma: no cover - interface
        raise NotImplementedError


def proximal_point(solve_definite, H: np.ndarray, f: np.ndarray, eps: float = 1e-3,
                   tol: float = 1e-11, max_outer: int = 200) -> QPResult:
    """Minimise a semi-definite QP by proximal-point steps on a definite solver.

    Each step solves ``min 1/2 x'(H + eps I)x + (f - eps x_k)'x`` over the same constraints; the
    iterates converge to a minimiser of the original QP.

    Args:
        solve_definite: callable (H, f) -> QPResult for the fixed constraints.
        H, f: the semi-definite problem.
        eps: proximal weight.
        tol: stop when the step is below ``tol * (1 + ||x||)``.
        max_outer: limit on proximal steps.
    """
    Hp = H + eps * np.eye(H.shape[0])
    x = np.zeros(H.shape[0])
    total = 0
    result = None
    for _ in range(max_outer):
        result = solve_definite(Hp, f - eps * x)
        total += result.iterations
        if result.status is not QPStatus.OPTIMAL:
            return result
        step = np.linalg.norm(result.x - x)
        x = result.x
        if step <= tol * (1.0 + np.linalg.norm(x)):
            break
    assert result is not None
    result.iterations = total
    return result
