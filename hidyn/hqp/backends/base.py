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
    """

    name = "base"

    def solve(
        self,
        H: np.ndarray,
        f: np.ndarray,
        G: np.ndarray,
        upper: np.ndarray,
        warm_active: np.ndarray | None = None,
    ) -> QPResult:  # pragma: no cover - interface
        raise NotImplementedError
