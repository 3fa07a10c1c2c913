"""The strict-priority QP cascade of Herzog et al. (2014), Sect. II-B (Eqs. 5-11).

Level r minimises ``||v_r||^2 + ||B̄_r y + b̄_r||^2`` over ``y = y*_{r-1} + Z_{r-1} u`` subject to
its own slackened inequalities ``Ā_r y + ā_r <= v_r`` and to every higher inequality kept within
its optimal slack, ``Ā_j y + ā_j <= v*_j`` (Eq. 9). Since the objective is strictly convex in
``(v_r, B̄_r Z u)``, the optimal set of level r is ``{B̄_r Z u = B̄_r Z u*}`` intersected with those
inequalities, so the next nullspace basis is ``Z_r = Z_{r-1} N_r`` with ``N_r`` a basis of the
kernel of ``B̄_r Z_{r-1}`` (an incremental update: only the small projected matrix is decomposed).

What makes it fast in Python:
  * one rank-revealing QR (LAPACK ``dgeqp3`` + ``dorgqr``, called directly) per level gives the
    least-squares step, the rank and the next nullspace basis at once;
  * a level whose least-squares step already satisfies every carried and own inequality is
    optimal without any QP (the common case inside a balance controller);
  * otherwise the QP carries slack variables only for the rows that need one: rows violated at
    the least-squares step (or relaxed at the previous tick) get slacks, the others start hard,
    and a hard row whose multiplier comes out positive is given a slack and the QP re-solved.
    At the end no hard row of the level has a positive multiplier, which is exactly the KKT
    condition of the fully slackened QP (Eq. 10-11), so the answer is the exact one;
  * active sets of the previous call warm-start each level's QP.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
from scipy.linalg import lapack, solve_triangular

from hidyn.errors import ConfigurationError, InputShapeError, SolverError
from hidyn.hqp.backends import QPStatus, make_backend
from hidyn.hqp.level import Level
from hidyn.hqp.solution import HierarchySolution, LevelResult, LevelStatus

_MAX_SLACK_ROUNDS = 6


class HierarchicalSolver:
    """Reusable cascade for problems with ``n`` variables.

    Args:
        n: number of variables of y.
        backend: QP back-end name ("daqp", "proxqp", "quadprog") or an instance.
        rank_tol: relative tolerance on the pivots of the rank-revealing QR.
        feasibility_tol: absolute tolerance when checking that a least-squares step keeps every
            inequality, and when cleaning up round-off in the carried slacks.
        dual_tol: multipliers above this mark a hard row that needs a slack.
        regularization: weight of ``||t||^2`` on the directions that do not change the level's
            cost (the kernel of its equalities); it makes the QP strictly convex and picks the
            smallest step among equally good ones.
        strict: raise :class:`SolverError` when a level fails instead of returning the
            solution of the levels above it.
        **backend_settings: passed to the back-end constructor.

    Raises:
        ConfigurationError: n or a tolerance out of range.
        UnknownBackendError, BackendNotAvailableError: see :func:`make_backend`.
    """

    def __init__(
        self,
        n: int,
        backend: str = "daqp",
        *,
        rank_tol: float = 1e-9,
        feasibility_tol: float = 1e-9,
        dual_tol: float = 1e-9,
        regularization: float = 1e-10,
        strict: bool = False,
        **backend_settings,
    ) -> None:
        if not isinstance(n, (int, np.integer)) or n < 0:
            raise ConfigurationError(f"n must be a non-negative integer, got {n!r}")
        for label, value in (
            ("rank_tol", rank_tol),
            ("feasibility_tol", feasibility_tol),
            ("dual_tol", dual_tol),
            ("regularization", regularization),
        ):
            if not (np.isfinite(value) and value > 0):
                raise ConfigurationError(f"{label} must be a positive number, got {value!r}")
        self.n = int(n)
        self.backend = make_backend(backend, **backend_settings)
        self.rank_tol = float(rank_tol)
        self.feasibility_tol = float(feasibility_tol)
        self.dual_tol = float(dual_tol)
        self.regularization = float(regularization)
        self.strict = bool(strict)
        self._identity = np.eye(self.n)
        # warm start per level index: (number of QP rows, active mask, slack mask)
        self._warm: dict[int, tuple[int, np.ndarray, np.ndarray]] = {}
        self._carried_A = np.zeros((0, self.n))
        self._carried_r = np.zeros(0)

    # ------------------------------------------------------------------ public
    def solve(self, levels: Sequence[Level], deadline_s: float | None = None) -> HierarchySolution:
        """Solve the hierarchy, highest priority first.

        Args:
            levels: the priority levels, highest first.
            deadline_s: optional time budget [s]; levels not started when it runs out are
                returned with status DEADLINE and y is the solution of the levels before.

        Returns:
            The solution; ``sol.ok`` is False when a level failed or was cut by the deadline.

        Raises:
            InputShapeError: a level whose matrices do not have n columns (names the level).
            SolverError: only with ``strict=True``, when a level's QP fails.
        """
        start = time.perf_counter()
        n = self.n
        for index, level in enumerate(levels):
            if not isinstance(level, Level):
                raise InputShapeError(f"level {index}: expected a hqp.Level, got {type(level).__name__}")
            level.check_width(n, index)
        total_rows = sum(level.num_inequalities for level in levels)
        if self._carried_A.shape[0] < total_rows:
            self._carried_A = np.zeros((total_rows, n))
            self._carried_r = np.zeros(total_rows)
        A_c, r_c = self._carried_A, self._carried_r  # rows Ā_j, residual Ā_j y + ā_j - v*_j <= 0
        mc = 0
        y = np.zeros(n)
        Z: np.ndarray | None = None  # None means the identity (nothing fixed yet)
        z = n
        results: list[LevelResult] = []
        stopped: LevelStatus | None = None

        for index, level in enumerate(levels):
            t_level = time.perf_counter()
            m, p = level.num_inequalities, level.num_equalities
            if stopped is not None:
                results.append(self._unsolved(level, stopped, y))
                continue
            if deadline_s is not None and t_level - start > deadline_s:
                stopped = LevelStatus.DEADLINE
                results.append(self._unsolved(level, stopped, y))
                continue
            if m == 0 and p == 0:
                results.append(
                    LevelResult(level.name, LevelStatus.EMPTY, np.zeros(0), np.zeros(0),
                                np.zeros(0, bool), 0, z)
                )
                continue
            A, a, B, b = level.A, level.a, level.B, level.b
            own0 = A @ y + a if m else np.zeros(0)
            c = B @ y + b if p else np.zeros(0)
            if z == 0:
                v = np.maximum(own0, 0.0)
                results.append(
                    LevelResult(level.name, LevelStatus.NO_FREEDOM, v, c, own0 >= -self.feasibility_tol,
                                0, 0, time_s=time.perf_counter() - t_level)
                )
                A_c[mc:mc + m] = A
                r_c[mc:mc + m] = np.minimum(own0, 0.0)
                mc += m
                continue

            # --- rank-revealing QR of (B̄ Z)^T: least-squares step, rank, kernel basis
            rank = 0
            Q = None
            Rk = None
            cperm = None
            du = None
            if p:
                BZ = B if Z is None else B @ Z
                qr, jpvt, tau, _work, info = lapack.dgeqp3(np.asfortranarray(BZ.T))
                if info != 0:
                    raise SolverError(f"level {index} ({level.name!r}): LAPACK dgeqp3 failed (info={info})")
                kmax = min(z, p)
                diag = np.abs(np.diagonal(qr)[:kmax])
                if kmax and diag[0] > 1e-300:
                    rank = int(np.count_nonzero(diag > self.rank_tol * max(diag[0], 1.0)))
                if rank:
                    Rk = np.triu(qr[:rank, :])  # (rank, p) in pivoted column order
                    piv = jpvt - 1
                    cperm = c[piv]
                    qfull = np.zeros((z, z), order="F")
                    qfull[:, :kmax] = qr[:, :kmax]
                    Q, _work, info = lapack.dorgqr(qfull, tau)
                    if info != 0:
                        raise SolverError(f"level {index} ({level.name!r}): LAPACK dorgqr failed (info={info})")
                    # min || Rk^T s + cperm ||  (Rk^T is p x rank with full column rank)
                    if rank == p:
                        s = solve_triangular(Rk[:, :rank], -cperm, trans="T", lower=False)
                    else:
                        s = np.linalg.lstsq(Rk.T, -cperm, rcond=None)[0]
                    du = Q[:, :rank] @ s
            dy = None
            if du is not None:
                dy = du if Z is None else Z @ du
            # --- does the least-squares step keep every inequality?
            need_qp = False
            own = own0
            if m:
                own = own0 + A @ dy if dy is not None else own0
                need_qp = bool((own > self.feasibility_tol).any())
            if mc and not need_qp and dy is not None:
                r_try = r_c[:mc] + A_c[:mc] @ dy
                need_qp = bool((r_try > self.feasibility_tol).any())

            status = LevelStatus.OPTIMAL_LEAST_SQUARES
            iterations = solves = 0
            message = ""
            if need_qp:
                ZQ = (Q if Z is None else Z @ Q) if Q is not None else (self._identity if Z is None else Z)
                outcome = self._solve_level_qp(index, level, ZQ, z, rank, Rk, cperm, A_c[:mc], r_c[:mc], own0)
                u, iterations, solves, message = outcome
                if u is None:
                    status = LevelStatus.FAILED
                    if self.strict:
                        raise SolverError(f"level {index} ({level.name!r}): {message}")
                    results.append(self._unsolved(level, status, y, message=message,
                                                  time_s=time.perf_counter() - t_level))
                    stopped = LevelStatus.NOT_SOLVED
                    continue
                dy = ZQ @ u
                status = LevelStatus.OPTIMAL_QP
            if dy is not None:
                y += dy
                if mc:
                    r_c[:mc] += A_c[:mc] @ dy
                    np.minimum(r_c[:mc], 0.0, out=r_c[:mc])  # round-off within tolerance
                own = own0 + A @ dy if m else own0
                if p:
                    c = c + B @ dy
            v = np.maximum(own, 0.0) if m else np.zeros(0)
            # --- carry this level's inequalities with their optimal slack (Eq. 9)
            A_c[mc:mc + m] = A
            r_c[mc:mc + m] = np.minimum(own, 0.0)
            mc += m
            # --- next nullspace basis: Z_r = Z_{r-1} N_r
            if rank:
                N = Q[:, rank:]  # type: ignore[index]
                Z = N if Z is None else Z @ N
                z = Z.shape[1]
            results.append(
                LevelResult(level.name, status, v, c, own >= -self.feasibility_tol, rank, z,
                            iterations, solves, time.perf_counter() - t_level, message)
            )

        if not np.isfinite(y).all():  # pragma: no cover - guarded by input checks
            raise SolverError("the cascade produced a non-finite solution")
        return HierarchySolution(y=y, levels=results, time_s=time.perf_counter() - start,
                                 backend=self.backend.name)

    # ---------------------------------------------------------------- internals
    def _unsolved(self, level: Level, status: LevelStatus, y: np.ndarray, message: str = "",
                  time_s: float = 0.0) -> LevelResult:
        m, p = level.num_inequalities, level.num_equalities
        own = level.A @ y + level.a if m else np.zeros(0)
        w = level.B @ y + level.b if p else np.zeros(0)
        return LevelResult(level.name, status, np.maximum(own, 0.0), w, own >= 0, 0, 0,
                           time_s=time_s, message=message)

    def _solve_level_qp(self, index, level, ZQ, z, rank, Rk, cperm, A_c, r_c, own0):
        """QP of Eqs. (10)-(11) in the coordinates u = [s; t] of ZQ.

        Variables x = [s (rank), t (z - rank), v_S (|S|)]; objective
        1/2 ||Rk^T s + cperm||^2 + 1/2 ||v_S||^2 + 1/2 reg ||t||^2 (half the level's cost).
        Returns (u, iterations, solves, message); u is None on failure.
        """
        m = level.num_inequalities
        mc = A_c.shape[0]
        G_c = A_c @ ZQ if mc else np.zeros((0, z))
        G_o = level.A @ ZQ if m else np.zeros((0, z))
        rows = mc + m
        warm = self._warm.get(index)
        if warm is not None and warm[0] == rows:
            warm_active, slack = warm[1], warm[2].copy()
        else:
            warm_active, slack = None, np.zeros(m, dtype=bool)
        if m:
            # rows violated where the level would like to go (the least-squares point) need slack
            ls_u = np.zeros(z)
            if rank:
                ls_u[:rank] = solve_triangular(Rk[:, :rank], -cperm[:rank], trans="T", lower=False) \
                    if rank == cperm.shape[0] else np.linalg.lstsq(Rk.T, -cperm, rcond=None)[0]
            slack |= (own0 + G_o @ ls_u) > self.feasibility_tol
        Hs = Rk @ Rk.T if rank else None
        fs = Rk @ cperm if rank else None
        upper = np.concatenate((-r_c, -own0))
        G_u = np.vstack((G_c, G_o)) if mc and m else (G_c if mc else G_o)
        iterations = solves = 0
        last = ""
        for _round in range(_MAX_SLACK_ROUNDS + 1):
            idx = np.flatnonzero(slack)
            ns = idx.shape[0]
            nx = z + ns
            H = np.zeros((nx, nx))
            f = np.zeros(nx)
            if rank:
                H[:rank, :rank] = Hs
                f[:rank] = fs
            diag = np.arange(rank, nx)
            H[diag, diag] = self.regularization
            H[np.arange(z, nx), np.arange(z, nx)] = 1.0
            G = np.zeros((rows, nx))
            G[:, :z] = G_u
            G[mc + idx, z + np.arange(ns)] = -1.0
            result = self.backend.solve(H, f, G, upper, warm_active)
            solves += 1
            iterations += result.iterations
            if result.status is not QPStatus.OPTIMAL or not np.isfinite(result.x).all():
                last = f"QP {result.status.value} (back-end {self.backend.name} status {result.raw_status!r})"
                if slack.all() or m == 0:
                    return None, iterations, solves, last
                slack[:] = True  # always feasible: u = 0 satisfies every carried row
                warm_active = None
                continue
            lam_own = result.multipliers[mc:]
            need = (~slack) & (lam_own > self.dual_tol)
            if not need.any():
                self._warm[index] = (rows, result.multipliers > self.dual_tol, slack)
                return result.x[:z], iterations, solves, ""
            slack |= need
            warm_active = result.multipliers > self.dual_tol
        return None, iterations, solves, f"slack set did not settle after {_MAX_SLACK_ROUNDS} rounds"


def solve_hierarchy(
    levels: Sequence[Level],
    n: int,
    backend: str = "daqp",
    **options,
) -> HierarchySolution:
    """Solve a hierarchy once (convenience wrapper around :class:`HierarchicalSolver`).

    Args:
        levels: priority levels, highest first.
        n: number of variables.
        backend: QP back-end name.
        **options: see :class:`HierarchicalSolver`.
    """
    return HierarchicalSolver(n, backend=backend, **options).solve(levels)
