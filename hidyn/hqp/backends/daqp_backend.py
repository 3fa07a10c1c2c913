"""DAQP (dense dual active-set) adapter: the default back-end."""

from __future__ import annotations

import daqp
import numpy as np

from hidyn.hqp.backends.base import QPBackend, QPResult, QPStatus

# DAQP exit flags (see DAQP's parameter documentation).
_STATUS = {
    1: QPStatus.OPTIMAL,
    2: QPStatus.OPTIMAL,  # soft optimal
    -1: QPStatus.INFEASIBLE,
    -2: QPStatus.FAILED,  # cycling
    -3: QPStatus.FAILED,  # unbounded
    -4: QPStatus.ITERATION_LIMIT,
    -5: QPStatus.FAILED,  # non-convex
    -6: QPStatus.FAILED,  # initial working set overdetermined
}
_LOWER = -1e30


class DaqpBackend(QPBackend):
    """Calls ``daqp.solve``; warm-starts from an active-set guess through ``sense``.

    Args:
        eps_prox: DAQP's proximal weight used when H is singular, relative to the largest
            diagonal entry of H (at least 1): the proximal steps converge at a rate set by
            this weight against the curvature of the problem: a large weight makes the
            singular levels of a falling robot run into the iteration limit.
        polish_iterations: iteration limit when started from a primal guess.
        (``solve(max_iterations=)`` bounds one call's iterations further.)
        **settings: DAQP settings (e.g. ``primal_tol``, ``dual_tol``, ``iter_limit``).
    """

    name = "daqp"

    def __init__(self, eps_prox: float = 1e-5, polish_iterations: int = 300, **settings) -> None:
        self.eps_prox = float(eps_prox)
        self.polish_iterations = int(polish_iterations)
        self.settings = {"primal_tol": 1e-9, "dual_tol": 1e-12, "iter_limit": 5000, "eta_prox": 1e-12}
        self.settings.update(settings)
        self._lower = np.zeros(0)  # -inf lower bounds, grown to the largest m seen

    def solve(self, H, f, G, upper, warm_active=None, singular=False, x_start=None,
              max_iterations=None) -> QPResult:
        m = G.shape[0]
        if self._lower.shape[0] < m:
            self._lower = np.full(m, _LOWER)
        lower = self._lower[:m]
        if warm_active is not None and warm_active.shape[0] == m and warm_active.any():
            sense = warm_active.astype(np.int32)  # 1 = active (warm start), 0 = inequality
        else:
            sense = np.zeros(m, dtype=np.int32)
        settings = self.settings
        if x_start is not None:  # a polish from a good guess: bounded effort
            settings = {**settings, "primal_start": np.asarray(x_start, dtype=float),
                        "iter_limit": min(settings.get("iter_limit", 5000), self.polish_iterations)}
        if max_iterations is not None:
            settings = {**settings, "iter_limit": min(settings.get("iter_limit", 5000),
                                                      int(max_iterations))}
        eps = 0.0
        if singular:
            diag = H.diagonal()
            eps = self.eps_prox * max(1.0, float(diag.max())) if diag.size else self.eps_prox
        x, _fval, flag, info = daqp.solve(H, f, G, upper, lower, sense, eps_prox=eps, **settings)
        status = _STATUS.get(int(flag), QPStatus.UNKNOWN)
        lam = np.asarray(info.get("lam", np.zeros(m)), dtype=float)
        return QPResult(
            x=np.asarray(x, dtype=float),
            status=status,
            raw_status=int(flag),
            multipliers=np.maximum(lam, 0.0),
            iterations=int(info.get("iterations", 0)),
        )
