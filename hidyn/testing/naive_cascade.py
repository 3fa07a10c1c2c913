"""A straightforward cascade: the baseline that the benchmarks compare :mod:`hidyn.hqp.cascade` to.

Per level: an SVD (numpy) of the projected equalities for the nullspace, and one DAQP call with a
slack variable for every inequality row of the level, over the full (projected) variable space.
No fast path, no warm start, no incremental projections. It solves the same problem (Eqs. 5-11)
and gives the same (w, v); it exists to measure what the structure-exploiting cascade saves.
"""

from __future__ import annotations

from collections.abc import Sequence

import daqp
import numpy as np

from hidyn.errors import SolverError
from hidyn.hqp.level import Level


def solve_hierarchy_naive(levels: Sequence[Level], n: int, regularization: float = 1e-10) -> np.ndarray:
    """Solve the hierarchy the straightforward way; returns y.

    Raises:
        SolverError: a level's QP did not return an optimum.
    """
    y = np.zeros(n)
    Z = np.eye(n)
    carried_A = np.zeros((0, n))
    carried_ub = np.zeros(0)  # Ā_j y <= v*_j - ā_j
    for index, level in enumerate(levels):
        A, a, B, b = level.A, level.a, level.B, level.b
        m, p = A.shape[0], B.shape[0]
        z = Z.shape[1]
        if m + p == 0 or z == 0:
            if m:
                own = A @ y + a
                carried_A = np.vstack((carried_A, A))
                carried_ub = np.concatenate((carried_ub, np.maximum(own, 0.0) - a))
            continue
        BZ = B @ Z
        # variables x = [u (z); v (m)]; objective 1/2(||BZ u + c||^2 + ||v||^2) + reg/2 ||u||^2
        c = B @ y + b
        H = np.zeros((z + m, z + m))
        H[:z, :z] = BZ.T @ BZ + regularization * np.eye(z)
        H[z:, z:] = np.eye(m)
        f = np.concatenate((BZ.T @ c, np.zeros(m)))
        G = np.zeros((carried_A.shape[0] + m, z + m))
        G[: carried_A.shape[0], :z] = carried_A @ Z
        G[carried_A.shape[0]:, :z] = A @ Z
        G[carried_A.shape[0]:, z:] = -np.eye(m)
        ub = np.concatenate((carried_ub - carried_A @ y, -(A @ y + a)))
        x, _f, flag, _info = daqp.solve(H, f, G, ub, np.full(ub.shape[0], -1e30), np.zeros(ub.shape[0], dtype=np.int32))
        if flag < 1:
            raise SolverError(f"naive cascade: level {index} QP failed (DAQP exit flag {flag})")
        y = y + Z @ x[:z]
        own = A @ y + a
        carried_A = np.vstack((carried_A, A))
        carried_ub = np.concatenate((carried_ub, np.maximum(own, 0.0) - a))
        if p:
            _U, s, Vt = np.linalg.svd(BZ)
            rank = int(np.count_nonzero(s > 1e-9 * max(s[0], 1.0))) if s.size else 0
            Z = Z @ Vt[rank:].T
    return y
