"""quadprog (Goldfarb-Idnani dual active set) adapter."""

from __future__ import annotations

import numpy as np
import quadprog

from hidyn.hqp.backends.base import QPBackend, QPResult, QPStatus, proximal_point


class QuadprogBackend(QPBackend):
    """Calls ``quadprog.solve_qp`` (needs a positive-definite H, which the cascade provides)."""

    name = "quadprog"

    def solve(self, H, f, G, upper, warm_active=None, singular=False, x_start=None) -> QPResult:
        if singular:
            return proximal_point(lambda Hp, fp: self._solve(Hp, fp, G, upper), H, f)
        return self._solve(H, f, G, upper)

    def _solve(self, H, f, G, upper) -> QPResult:
        m = G.shape[0]
        try:
            # quadprog: min 1/2 x'Gx - a'x  s.t.  C'x >= b
            x, _f, _xu, iters, lagr, _act = quadprog.solve_qp(
                np.ascontiguousarray(H), -f, -G.T.copy(), -upper, 0
            )
        except ValueError as e:
            infeasible = "constraints are inconsistent" in str(e)
            return QPResult(
                x=np.zeros(H.shape[0]),
                status=QPStatus.INFEASIBLE if infeasible else QPStatus.FAILED,
                raw_status=str(e),
                multipliers=np.zeros(m),
            )
        return QPResult(
            x=np.asarray(x, dtype=float),
            status=QPStatus.OPTIMAL,
            raw_status=0,
            multipliers=np.maximum(np.asarray(lagr, dtype=float), 0.0),
            iterations=int(iters[0]),
        )
