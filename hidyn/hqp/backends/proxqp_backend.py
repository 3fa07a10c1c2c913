"""ProxQP (proxsuite, dense) adapter."""

from __future__ import annotations

import numpy as np
from proxsuite import proxqp

from hidyn.hqp.backends.base import QPBackend, QPResult, QPStatus


class ProxqpBackend(QPBackend):
    """Calls ``proxqp.dense.solve`` with tight tolerances (an augmented-Lagrangian method).

    Args:
        eps_abs: absolute tolerance on primal and dual residuals.
        max_iter: iteration limit.
    """

    name = "proxqp"

    def __init__(self, eps_abs: float = 1e-10, max_iter: int = 10000) -> None:
        self.eps_abs = eps_abs
        self.max_iter = max_iter

    def solve(self, H, f, G, upper, warm_active=None, singular=False, x_start=None) -> QPResult:
        m = G.shape[0]
        results = proxqp.dense.solve(
            H, f, None, None, G, np.full(m, -1e20), upper,
            eps_abs=self.eps_abs, eps_rel=0.0, max_iter=self.max_iter,
        )
        raw = results.info.status
        if raw == proxqp.PROXQP_SOLVED:
            status = QPStatus.OPTIMAL
        elif raw == proxqp.PROXQP_MAX_ITER_REACHED:
            status = QPStatus.ITERATION_LIMIT
        elif raw in (proxqp.PROXQP_PRIMAL_INFEASIBLE, proxqp.PROXQP_DUAL_INFEASIBLE):
            status = QPStatus.INFEASIBLE
        else:
            status = QPStatus.UNKNOWN
        return QPResult(
            x=np.asarray(results.x, dtype=float),
            status=status,
            raw_status=str(raw),
            multipliers=np.maximum(np.asarray(results.z, dtype=float), 0.0),
            iterations=int(results.info.iter),
        )
