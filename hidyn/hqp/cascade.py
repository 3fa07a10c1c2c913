"""The strict-priority QP cascade of Herzog et al. (2014), Sect. II-B (Eqs. 5-11).

Level r minimises ``||v_r||^2 + ||B̄_r y + b̄_r||^2`` over ``y = y*_{r-1} + Z_{r-1} u`` subject to
its own slackened inequalities ``Ā_r y + ā_r <= v_r`` and to every higher inequality kept within
its optimal slack, ``Ā_j y + ā_j <= v*_j`` (Eq. 9). Since the objective is strictly convex in
``(v_r, B̄_r Z u)``, the optimal set of level r is ``{B̄_r Z u = B̄_r Z u*}`` intersected with those
inequalities, so the next nullspace basis is ``Z_r = Z_{r-1} N_r`` with ``N_r`` a basis of the
kernel of ``B̄_r Z_{r-1}`` (an incremental update: only the small projected matrix is decomposed).

What makes it fast:
  * the least-squares path is compiled (:mod:`hidyn.hqp.kernels`, numba): one call runs every
    level until one needs a QP; per level one rank-revealing QR (LAPACK ``dgeqp3`` +
    ``dorgqr``) gives the least-squares step, the rank and the next nullspace basis at once;
    the QP data of a level (Eqs. 10-11) is built by compiled kernels too, and only the QP
    itself is a call into the back-end (DAQP);
  * a level whose least-squares step already satisfies every carried and own inequality is
    optimal without any QP (the common case inside a balance controller); when it breaks some,
    a step with rows held at their bounds is tried (first the rows held at that level in the
    last solve, then those the step broke, then, from a feasible start, a primal active-set
    method that adds blocking rows and releases rows with negative multipliers), taken when
    it breaks nothing and the KKT conditions certify it (a level cost of 0, or the held rows'
    multipliers of the right sign): still no QP;
  * otherwise the QP carries slack variables only for the rows that need one: rows violated at
    the least-squares step (or relaxed at the previous tick) get slacks, the others start hard,
    and a hard row whose multiplier comes out positive is given a slack and the QP re-solved.
    At the end no hard row of the level has a positive multiplier, which is exactly the KKT
    condition of the fully slackened QP (Eq. 10-11), so the answer is the exact one;
  * rows with positive multipliers at a level's QP optimum hold with equality on the level's
    whole optimal set, so they join the equalities for the nullspace of the levels below, whose
    least-squares steps then keep them without another QP;
  * active sets of the previous call warm-start each level's QP.
"""

from __future__ import annotations

import inspect
import math
import time
from collections.abc import Sequence

import numpy as np
import scipy.linalg

from hidyn.errors import BackendNotAvailableError, ConfigurationError, InputShapeError, SolverError
from hidyn.hqp import kernels as _kernels
from hidyn.hqp.backends import QPResult, QPStatus, make_backend
from hidyn.hqp.level import Level
from hidyn.hqp.solution import HierarchySolution, LevelResult, LevelStatus, PackedSolution

_MAX_SLACK_ROUNDS = 6
#: iteration bound of a warm-started proximal solve of a singular level QP
_WARM_SINGULAR_ITERATIONS = 150
_STATUS = {_kernels.EMPTY: LevelStatus.EMPTY, _kernels.NO_FREEDOM: LevelStatus.NO_FREEDOM,
           _kernels.LEAST_SQUARES: LevelStatus.OPTIMAL_LEAST_SQUARES,
           _kernels.PINNED: LevelStatus.OPTIMAL_PINNED}


class PackedLevels:
    """Every level's weighted rows in one matrix per kind, level after level.

    Level k's inequalities ``Ā_k y + ā_k <= 0`` are rows ``ineq_offsets[k]:ineq_offsets[k+1]``
    of ``A``/``a`` and its equalities rows ``eq_offsets[k]:eq_offsets[k+1]`` of ``B``/``b``, so
    the inequalities carried from the levels above level k (Eq. 9) are the rows before
    ``ineq_offsets[k]``. Built from :class:`Level` s by :meth:`from_levels`, or written in place
    by a producer that owns the buffers (the controller's stack assembly), which guarantees
    finite entries.

    Args:
        A, a, B, b: C-contiguous float arrays, n columns, rows of all levels.
        ineq_offsets, eq_offsets: (levels + 1,) int64 row offsets.
        names: one name per level.
    """

    def __init__(self, A: np.ndarray, a: np.ndarray, B: np.ndarray, b: np.ndarray,
                 ineq_offsets: np.ndarray, eq_offsets: np.ndarray, names: Sequence[str]) -> None:
        self.A, self.a, self.B, self.b = A, a, B, b
        self.ineq_offsets = ineq_offsets
        self.eq_offsets = eq_offsets
        self.names = list(names)
        self.n = int(A.shape[1])
        self.num_levels = len(self.names)
        self.num_inequalities = int(ineq_offsets[-1]) if self.num_levels else 0
        self.num_equalities = int(eq_offsets[-1]) if self.num_levels else 0
        eq_sizes = np.diff(eq_offsets)
        self.max_equalities = int(eq_sizes.max()) if eq_sizes.size else 0

    @classmethod
    def from_levels(cls, levels: Sequence[Level], n: int) -> PackedLevels:
        """Copy the (already weighted) rows of ``levels`` into packed matrices."""
        io = np.zeros(len(levels) + 1, dtype=np.int64)
        eo = np.zeros(len(levels) + 1, dtype=np.int64)
        for k, level in enumerate(levels):
            io[k + 1] = io[k] + level.num_inequalities
            eo[k + 1] = eo[k] + level.num_equalities
        A = np.zeros((int(io[-1]), n))
        a = np.zeros(int(io[-1]))
        B = np.zeros((int(eo[-1]), n))
        b = np.zeros(int(eo[-1]))
        for k, level in enumerate(levels):
            if level.num_inequalities:
                A[io[k]:io[k + 1]] = level.A
                a[io[k]:io[k + 1]] = level.a
            if level.num_equalities:
                B[eo[k]:eo[k + 1]] = level.B
                b[eo[k]:eo[k + 1]] = level.b
        return cls(A, a, B, b, io, eo, [level.name for level in levels])

    def level(self, k: int) -> Level:
        """Level k as a :class:`Level` over views of the packed rows."""
        i0, i1 = self.ineq_offsets[k], self.ineq_offsets[k + 1]
        e0, e1 = self.eq_offsets[k], self.eq_offsets[k + 1]
        return Level._view(self.A[i0:i1], self.a[i0:i1], self.B[e0:e1], self.b[e0:e1],
                           self.names[k])


_ACCEPTS: dict[tuple[type, str], bool] = {}


def _accepts(backend, keyword: str) -> bool:
    """Whether ``backend.solve`` takes ``keyword`` (adapters may predate optional arguments)."""
    key = (type(backend), keyword)
    if key not in _ACCEPTS:
        params = inspect.signature(backend.solve).parameters
        _ACCEPTS[key] = keyword in params or any(
            p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    return _ACCEPTS[key]


class HierarchicalSolver:
    """Reusable cascade for problems with ``n`` variables.

    Args:
        n: number of variables of y.
        backend: QP back-end name ("daqp", "proxqp", "quadprog") or an instance.
        rank_tol: relative tolerance on the pivots of the rank-revealing QR.
        feasibility_tol: absolute tolerance when checking that a least-squares step keeps every
            inequality, and when cleaning up round-off in the carried slacks.
        dual_tol: multipliers above this mark a hard row that needs a slack.
        regularization: weight (relative to the largest of the level's Hessian) of the
            directions that do not change a level's cost, in the regularised QP that finds a
            starting active set for the exact one when no warm start is available.
        fix_tol: relative multiplier above which a row active at a level's QP optimum is held
            with equality for every lower level (a strongly active row is an equality on the
            level's whole optimal set, so lower levels move in its kernel: no QP needed for them).
        strict: raise :class:`SolverError` when a level fails instead of returning the
            solution of the levels above it.
        start_from_previous: start each solve from the previous solution (see ``y_start`` of
            :meth:`solve`); meant for control loops, where problems change little per tick.
        pinned_steps: when a level's least-squares step breaks inequalities, first try the
            same step with those rows held at their bounds, and take it without a QP when it
            breaks nothing else and is certified optimal (the level's cost is 0, or the held
            rows' multipliers satisfy the KKT conditions; status OPTIMAL_PINNED); False:
            always a QP.
        fallback: back-end tried when the main one fails on a level's QP even cold and fully
            slackened (None: no fallback; the default "proxqp" is used when installed).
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
        fix_tol: float = 1e-6,
        regularization: float = 1e-8,
        strict: bool = False,
        fallback: str | None = "proxqp",
        start_from_previous: bool = False,
        pinned_steps: bool = True,
        **backend_settings,
    ) -> None:
        if not isinstance(n, (int, np.integer)) or n < 0:
            raise ConfigurationError(f"n must be a non-negative integer, got {n!r}")
        for label, value in (
            ("rank_tol", rank_tol),
            ("feasibility_tol", feasibility_tol),
            ("dual_tol", dual_tol),
            ("fix_tol", fix_tol),
            ("regularization", regularization),
        ):
            if not (np.isfinite(value) and value > 0):
                raise ConfigurationError(f"{label} must be a positive number, got {value!r}")
        self.n = int(n)
        self.backend = make_backend(backend, **backend_settings)
        self.rank_tol = float(rank_tol)
        self.feasibility_tol = float(feasibility_tol)
        self.dual_tol = float(dual_tol)
        self.fix_tol = float(fix_tol)
        self.regularization = float(regularization)
        self.strict = bool(strict)
        self.fallback = None
        if fallback is not None and fallback != getattr(self.backend, "name", None):
            try:
                self.fallback = make_backend(fallback)
            except BackendNotAvailableError:
                self.fallback = None
        self._identity = np.eye(self.n)
        # warm start per level index: (number of QP rows, active mask, slack mask)
        self._warm: dict[int, tuple[tuple[int, int], np.ndarray, np.ndarray]] = {}
        #: seconds spent at construction compiling or loading the compiled kernels (first
        #: solver of a process only)
        self.setup_time_s = _kernels.warm_up()
        self._workspace = _kernels.Workspace(self.n, 0)
        self.pinned_steps = bool(pinned_steps)
        self._tol = np.array([self.rank_tol, self.feasibility_tol,
                              1.0 if self.pinned_steps else 0.0, self.dual_tol, self.fix_tol])
        self.start_from_previous = bool(start_from_previous)
        self._last_y: np.ndarray | None = None

    # ------------------------------------------------------------------ public
    def solve(self, levels: Sequence[Level], deadline_s: float | None = None,
              y_start: np.ndarray | None = None) -> HierarchySolution:
        """Solve the hierarchy, highest priority first.

        Args:
            levels: the priority levels, highest first.
            deadline_s: optional time budget [s]; levels not started when it runs out are
                returned with status DEADLINE and y is the solution of the levels before.
            y_start: the point every least-squares step starts from (default: the previous
                solution when ``start_from_previous`` is set, else 0). It does not change
                any level's optimal (w, v); where the hierarchy leaves y free, the answer is
                the one closest to y_start. In a control loop, starting from the last tick's
                solution keeps the inequalities it satisfied and makes most QPs unnecessary.

        Returns:
            The solution; ``sol.ok`` is False when a level failed or was cut by the deadline.

        Raises:
            InputShapeError: a level whose matrices do not have n columns (names the level).
            SolverError: only with ``strict=True``, when a level's QP fails.
        """
        start = time.perf_counter()
        for index, level in enumerate(levels):
            if not isinstance(level, Level):
                raise InputShapeError(f"level {index}: expected a hqp.Level, got {type(level).__name__}")
            level.check_width(self.n, index)
        return self.solve_packed(PackedLevels.from_levels(levels, self.n), deadline_s, y_start,
                                 start=start)

    def solve_packed(self, packed: PackedLevels, deadline_s: float | None = None,
                     y_start: np.ndarray | None = None, *, start: float | None = None,
                     cut_at: int | None = None) -> HierarchySolution:
        """Solve levels already packed in one matrix per kind (the controller's fast path).

        Args:
            packed: the weighted rows of every level (:class:`PackedLevels`, n columns).
            deadline_s: as in :meth:`solve`.
            y_start: as in :meth:`solve`.
            start: ``time.perf_counter()`` the deadline counts from (default: now).
            cut_at: levels from this index on are not attempted (status DEADLINE): the
                caller ran out of time while assembling them.
        """
        if start is None:
            start = time.perf_counter()
        n = self.n
        if packed.n != n:
            raise InputShapeError(f"packed levels have {packed.n} columns, the problem has n = {n}")
        K = packed.num_levels
        ws = self._workspace
        if packed.max_equalities > ws.rows:
            ws.ensure_rows(packed.max_equalities)
        if y_start is None and self.start_from_previous and self._last_y is not None:
            y = self._last_y.copy()  # finite: kept only from solved ticks
        elif y_start is None:
            y = np.zeros(n)
        else:
            y = np.array(y_start, dtype=float).reshape(-1)
            if y.shape != (n,) or not np.isfinite(y).all():
                raise InputShapeError(f"y_start must be a finite ({n},) vector, got shape {y.shape}")
        ws.zstate[0] = n
        ws.zstate[1] = 1
        r_c, own_all, w_all, status, ranks, zdims, times, residuals, held, floats, ints = \
            ws.scratch(K, packed.num_inequalities, packed.num_equalities)
        outcome: list = [None] * K  # (LevelStatus, iterations, solves, message) of QP levels
        A_all, a_all, B_all, b_all = packed.A, packed.a, packed.B, packed.b
        io, eo = packed.ineq_offsets, packed.eq_offsets
        last = K if cut_at is None else min(int(cut_at), K)
        stopped: LevelStatus | None = None if last == K else LevelStatus.DEADLINE
        k = 0
        residuals_done = False
        while k < last:
            t_k = time.perf_counter()
            if deadline_s is not None and t_k - start > deadline_s:
                stopped = LevelStatus.DEADLINE
                last = k
                break
            nxt = _kernels.run_levels(A_all, a_all, B_all, b_all, io, eo, k, y, ws.zflat, ws.zstate,
                                      r_c, self._tol, status, ranks, zdims, own_all, w_all,
                                      ws.qflat, ws.Rk, ws.cperm, ws.qp_rank, ws.work, ws.ints,
                                      ws.jpvt, ws.tau, held, residuals)
            t_done = time.perf_counter()
            done = (nxt if nxt >= 0 else -1 - nxt)
            done = min(done, last)
            if done > k:  # levels solved in one compiled pass share its time
                share = (t_done - t_k) / (done - k)
                for j in range(k, done):  # (a numpy slice assignment costs 1 us more)
                    times[j] = share
            if nxt < 0:
                raise SolverError(f"level {done} ({packed.names[done]!r}): LAPACK QR failed")
            if nxt >= last:
                residuals_done = nxt == K  # the kernel wrote them, finishing every level
                k = last
                break
            k = nxt
            # --- level k needs a QP (Eqs. 10-11)
            t_qp = time.perf_counter()
            if deadline_s is not None and t_qp - start > deadline_s:
                stopped = LevelStatus.DEADLINE
                last = k
                break
            level = packed.level(k)
            z = int(ws.zstate[0])
            rank = int(ws.qp_rank[0])
            Q = ws.qflat[:z * z].reshape(z, z).T if ws.qp_rank[1] else None
            identity = ws.zstate[1] == 1
            Zk = None if identity else ws.basis()
            p = level.num_equalities
            Rk = ws.Rk[:rank, :p] if rank else None
            cperm = ws.cperm[:p].copy() if rank else None
            if Q is not None:
                ZQ = Q.copy() if Zk is None else Zk @ Q
            else:
                ZQ = self._identity if Zk is None else Zk.copy()
            mc = int(io[k])
            own0 = own_all[io[k]:io[k + 1]].copy()
            result = self._solve_level_qp(
                k, level, ZQ, z, rank, Rk, cperm, A_all[:mc], r_c[:mc], own0,
                deadline_at=None if deadline_s is None else start + deadline_s)
            u, iterations, solves, message, N_fixed, rank_fixed = result
            if u is None:
                if self.strict:
                    raise SolverError(f"level {k} ({level.name!r}): {message}")
                outcome[k] = (LevelStatus.FAILED, iterations, solves, message)
                times[k] = time.perf_counter() - t_qp
                stopped = LevelStatus.NOT_SOLVED
                last = k
                break
            dy = ZQ @ u
            y += dy
            if mc:
                r_c[:mc] += A_all[:mc] @ dy
                np.minimum(r_c[:mc], 0.0, out=r_c[:mc])  # round-off within tolerance
            own = own0 + level.A @ dy
            own_all[io[k]:io[k + 1]] = own
            w_all[eo[k]:eo[k + 1]] = level.B @ y + level.b
            r_c[io[k]:io[k + 1]] = np.minimum(own, 0.0)
            # rows with positive multipliers hold with equality on the whole optimal set
            Znew = ZQ[:, rank:] @ N_fixed if N_fixed is not None else ZQ[:, rank:]
            z_new = Znew.shape[1]
            ws.zflat[: n * z_new] = Znew.ravel()
            ws.zstate[0] = z_new
            ws.zstate[1] = 0
            ranks[k] = rank + rank_fixed
            zdims[k] = z_new
            outcome[k] = (LevelStatus.OPTIMAL_QP, iterations, solves, "")
            warm = self._warm.get(k)
            if (warm is not None and warm[1].shape[0] <= held.shape[1]
                    and np.abs(level.B @ y + level.b).max(initial=0.0) > self.feasibility_tol):
                held[k, :warm[1].shape[0]] = warm[1]  # next tick's first guess of held rows
            times[k] = time.perf_counter() - t_qp
            k += 1

        if not math.isfinite(y.dot(y)) and not np.isfinite(y).all():  # pragma: no cover
            raise SolverError("the cascade produced a non-finite solution")  # input checks guard
        if not residuals_done or last < K:
            _kernels.level_residuals(own_all, w_all, io, eo, last, residuals)
        if last == K:  # every level solved: the level results are built when first read
            self._last_y = y.copy()
            kept = (floats.copy(), ints.copy(), K, packed.num_inequalities,
                    packed.num_equalities)
            qp_solves = 0
            for entry in outcome:
                if entry is not None:
                    qp_solves += entry[2]
            return PackedSolution(
                y, lambda: self._level_results(packed, K, last, y, outcome, stopped,
                                               *ws.split_results(*kept)),
                qp_solves, kept[0][-K:] if K else kept[0][:0], time.perf_counter() - start,
                self.backend.name)
        results = self._level_results(packed, K, last, y, outcome, stopped, own_all, w_all,
                                      status, ranks, zdims, times, residuals)
        if all(r.status.solved for r in results):
            self._last_y = y.copy()
        return HierarchySolution(y=y, levels=results, time_s=time.perf_counter() - start,
                                 backend=self.backend.name)

    def _level_results(self, packed: PackedLevels, K: int, last: int, y: np.ndarray, outcome,
                       stopped, own_all, w_all, status, ranks, zdims, times,
                       residuals) -> list[LevelResult]:
        """One :class:`LevelResult` per level of a packed solve."""
        io, eo = packed.ineq_offsets, packed.eq_offsets
        results: list[LevelResult] = []
        # this solve's own arrays (the scratch buffers are reused); levels take views of them
        v_out = np.maximum(own_all, 0.0)
        w_out = w_all.copy()
        active_out = own_all >= -self.feasibility_tol
        for j in range(K):
            i0, i1, e0, e1 = io[j], io[j + 1], eo[j], eo[j + 1]
            name = packed.names[j]
            if j >= last:
                if outcome[j] is not None:  # the failed level
                    st, iterations, solves, message = outcome[j]
                    res = self._unsolved(packed.level(j), st, y, message=message, time_s=times[j])
                    res.qp_solves, res.qp_iterations = solves, iterations
                else:
                    res = self._unsolved(packed.level(j), stopped or LevelStatus.NOT_SOLVED, y)
                results.append(res)
                continue
            code = status[j]
            if outcome[j] is not None:
                st, iterations, solves, message = outcome[j]
            else:
                st, iterations, solves, message = _STATUS[int(code)], 0, 0, ""
            if st is LevelStatus.EMPTY:
                results.append(LevelResult(name, st, np.zeros(0), np.zeros(0), np.zeros(0, bool),
                                           0, int(zdims[j])))
                continue
            results.append(LevelResult(name, st, v_out[i0:i1], w_out[e0:e1], active_out[i0:i1],
                                       int(ranks[j]), int(zdims[j]), iterations, solves,
                                       float(times[j]), message, float(residuals[j])))
        return results

    # ---------------------------------------------------------------- internals
    def _unsolved(self, level: Level, status: LevelStatus, y: np.ndarray, message: str = "",
                  time_s: float = 0.0) -> LevelResult:
        m, p = level.num_inequalities, level.num_equalities
        own = level.A @ y + level.a if m else np.zeros(0)
        w = level.B @ y + level.b if p else np.zeros(0)
        return LevelResult(level.name, status, np.maximum(own, 0.0), w, own >= 0, 0, 0,
                           time_s=time_s, message=message)

    def _project_cost_free(self, index, G_u, upper, z, rank, Rk, cperm, mc, m, warm_active):
        """A level's exact optimum when its equalities' least-squares point can keep every row.

        In the coordinates u = [s; t] of a singular level QP the cost sees s only, and its
        unconstrained minimiser s* is unique (Rk has full row rank). When some t keeps every
        carried and own row at s = s*, every such (s*, t) reaches the cost's lower bound with
        no slack: the level's optimal set is {s*} x {feasible t}, and its gradient vanishes
        there, so no row is held for the levels below (as on the QP path). The point taken is
        the feasible t nearest to 0 (the least change of y): a strictly convex QP with an
        identity Hessian, which a dual active-set back-end solves in a few iterations from
        the last tick's active set, where the singular QP needs proximal iterations.
        Returns the result tuple of :meth:`_solve_level_qp`, or None (no such t: the QP path
        decides, with slacks where needed).
        """
        p = Rk.shape[1]
        s = np.zeros(rank)
        if rank:
            _kernels.least_squares_rt(Rk, rank, p, -cperm, s)
        G_t = np.ascontiguousarray(G_u[:, rank:])
        bound = upper - G_u[:, :rank] @ s if rank else upper.copy()
        if bound.min(initial=0.0) >= 0.0:  # t = 0 keeps every row (round-off of the kernel's check)
            t = np.zeros(z - rank)
            result, iterations = None, 0
        else:
            H = np.eye(z - rank)
            f = np.zeros(z - rank)
            result = self.backend.solve(H, f, G_t, bound, warm_active)
            iterations = result.iterations
            if result.status is not QPStatus.OPTIMAL and warm_active is not None:
                result = self.backend.solve(H, f, G_t, bound, None)
                iterations += result.iterations
            if result.status is not QPStatus.OPTIMAL or not np.isfinite(result.x).all():
                return None
            t = result.x
            if (G_t @ t - bound).max(initial=0.0) > self.feasibility_tol:
                return None
        if result is not None:
            self._warm[index] = ((mc, m), result.multipliers > self.dual_tol,
                                 np.zeros(m, dtype=bool))
        return np.concatenate((s, t)), iterations, 1, "", None, 0

    def _kkt_polish(self, H, f, G, upper, active):
        """The QP's optimum on a guessed active set, or None when the guess is not it.

        Solves the KKT system of ``min 1/2 x'Hx + f'x`` with the ``active`` rows of
        ``G x <= upper`` held (H may be singular: the minimum-norm solution of the system,
        by least squares), then certifies it: every row kept (within ``feasibility_tol``),
        the held rows' multipliers not negative (within ``dual_tol``) and the system solved
        (stationarity). Those are the KKT conditions of the whole QP, which is convex, so a
        certified point is an exact minimiser; one small dense solve, where proximal
        iterations on a singular level QP may take milliseconds.
        """
        rows = np.flatnonzero(active)
        nx, k = H.shape[0], rows.size
        if k == 0 or k > nx:
            return None
        A = G[rows]
        K = np.zeros((nx + k, nx + k))
        K[:nx, :nx] = H
        K[:nx, nx:] = A.T
        K[nx:, :nx] = A
        rhs = np.concatenate((-f, upper[rows]))
        sol = scipy.linalg.lstsq(K, rhs, lapack_driver="gelsy", check_finite=False)[0]
        if not np.isfinite(sol).all():
            return None
        x, lam = sol[:nx], sol[nx:]
        if (np.abs(K @ sol - rhs).max(initial=0.0)
                > self.feasibility_tol * (1.0 + float(np.abs(rhs).max(initial=0.0)))
                or (G @ x - upper).max(initial=0.0)
                > self.feasibility_tol * (1.0 + float(np.abs(upper).max(initial=0.0)))
                or lam.min(initial=0.0) < -self.dual_tol * (1.0 + float(np.abs(lam).max()))):
            return None
        multipliers = np.zeros(G.shape[0])
        multipliers[rows] = np.maximum(lam, 0.0)
        return QPResult(x=x, status=QPStatus.OPTIMAL, raw_status=0, multipliers=multipliers,
                        iterations=1)

    def _solve_level_qp(self, index, level, ZQ, z, rank, Rk, cperm, A_c, r_c, own0,
                        deadline_at=None):
        """QP of Eqs. (10)-(11) in the coordinates u = [s; t] of ZQ.

        Variables x = [s (rank), t (z - rank), v_S (|S|)]; objective
        1/2 ||Rk^T s + cperm||^2 + 1/2 ||v_S||^2 (half the level's cost). The Hessian is singular
        in t when rank < z: first :meth:`_project_cost_free`; then the KKT solve on last tick's
        active set, or on that of a regularised copy (:meth:`_kkt_polish`, certified); only
        when neither is certified does the back-end iterate (DAQP's proximal steps, which
        converge to an exact minimiser), from the regularised copy's active set.
        Past ``deadline_at`` (a ``time.perf_counter()`` value: the caller's budget) a singular
        QP is not polished: the regularised copy's optimum (1e-8 relative weight on the
        directions the cost does not see) stands in, as it does when a polish fails.
        Returns (u, iterations, solves, message, N_fixed, rank_fixed); u is None on failure;
        N_fixed is a basis (in t) of the kernel of the rows with positive multipliers.
        """
        m = level.num_inequalities
        warm = self._warm.get(index)
        slack = np.zeros(m, dtype=bool)
        Rk_c = np.ascontiguousarray(Rk) if rank else np.zeros((0, level.num_equalities))
        cperm_c = cperm if rank else np.zeros(level.num_equalities)
        G_u, upper, Hs, fs, mc = _kernels.qp_prepare(
            np.ascontiguousarray(ZQ), A_c, r_c, level.A, own0, rank, Rk_c, cperm_c,
            self.feasibility_tol, slack)
        if warm is not None and warm[0] == (mc, m):
            warm_active = warm[1]
            slack |= warm[2]
        else:
            warm_active = None
        scale_H = max(1.0, float(Hs.diagonal().max())) if rank else 1.0
        if rank < z:
            projected = self._project_cost_free(index, G_u, upper, z, rank, Rk_c, cperm_c, mc,
                                                m, warm_active)
            if projected is not None:
                return projected
        iterations = solves = 0
        last = ""
        backend = self.backend
        fallback_used = guessed = False
        x_start = None
        regularized = None
        for _round in range(_MAX_SLACK_ROUNDS + 4):
            if _round == _MAX_SLACK_ROUNDS:
                slack[:] = True  # the slack set did not settle: take the fully slackened QP
            regularized = None  # a regularised optimum stands in only for this round's QP
            H, f, G = _kernels.qp_matrices(G_u, Hs, fs, slack, z, mc)
            singular = rank < z
            late = deadline_at is not None and time.perf_counter() > deadline_at
            # last tick's active set, when it is still this QP's: exact in one small solve
            polished = (self._kkt_polish(H, f, G, upper, warm_active)
                        if singular and warm_active is not None and not late else None)
            if singular and polished is None and not guessed:
                guessed = True
                # No active set to start from, or last tick's is not this QP's: find one on
                # a slightly regularised copy (the directions the cost does not see get a tiny
                # weight; a dual active-set solver converges in a few iterations there), then
                # solve the exact singular QP on it (certified) or from it. Measured 10x
                # faster than cold proximal iterations on stepping hierarchies.
                Hreg = H.copy()
                free = np.arange(rank, z)
                Hreg[free, free] = self.regularization * scale_H
                guess = backend.solve(Hreg, f, G, upper, warm_active)
                iterations += guess.iterations
                if guess.status is QPStatus.OPTIMAL:
                    warm_active = guess.multipliers > self.dual_tol
                    x_start = guess.x
                    regularized = guess
                    if not late:  # the guess's active set, certified: exact
                        polished = self._kkt_polish(H, f, G, upper, warm_active)
            if polished is not None:  # exact on that active set, certified
                result, regularized = polished, None
            elif late and regularized is not None:  # over budget: no exact polish
                result, regularized = regularized, None
            elif x_start is not None and _accepts(backend, "x_start"):
                result = backend.solve(H, f, G, upper, warm_active, singular=singular,
                                       x_start=x_start)
            elif singular and warm_active is not None and _accepts(backend, "max_iterations"):
                # proximal iterations from last tick's active set, bounded: when they stall
                # (measured: 5000 iterations, 30 ms, on stepping QPs after touch-down) the
                # cold route below (regularised guess, then a bounded polish) takes over
                result = backend.solve(H, f, G, upper, warm_active, singular=True,
                                       max_iterations=_WARM_SINGULAR_ITERATIONS)
            else:
                result = backend.solve(H, f, G, upper, warm_active, singular=singular)
            x_start = None
            if result.status is not QPStatus.OPTIMAL and regularized is not None:
                # the exact proximal polish did not converge within its budget: the
                # regularised optimum (1e-8 relative weight on cost-free directions) stands in
                result, regularized = regularized, None
            solves += 1
            iterations += result.iterations
            if result.status is not QPStatus.OPTIMAL or not np.isfinite(result.x).all():
                last = f"QP {result.status.value} (back-end {backend.name} status {result.raw_status!r})"
                if warm_active is not None:  # a bad warm start: try once more cold
                    warm_active = None
                    continue
                if slack.all() or m == 0:
                    if self.fallback is not None and not fallback_used:
                        fallback_used = True
                        backend = self.fallback
                        continue
                    return None, iterations, solves, last, None, 0
                slack[:] = True  # always feasible: u = 0 satisfies every carried row
                continue
            lam_own = result.multipliers[mc:]
            need = (~slack) & (lam_own > self.dual_tol)
            if not need.any():
                lam = result.multipliers
                self._warm[index] = ((mc, m), lam > self.dual_tol, slack)
                # a multiplier counts as positive relative to the gradient of the level's own
                # cost at the optimum (a level whose cost is zero fixes nothing: every feasible
                # point is optimal, and proximal iterations leave small spurious multipliers)
                gradient = float(np.abs(H @ result.x + f).max(initial=0.0))
                fixed = lam > self.fix_tol * gradient
                N_fixed, rank_fixed = None, 0
                scale = 1.0 + float(np.abs(upper).max(initial=0.0)) + float(np.abs(f).max(initial=0.0))
                if gradient > self.fix_tol * scale and fixed.any() and rank < z:
                    rank_fixed, N = _kernels.fixed_rows_kernel(G_u, fixed, rank, self.rank_tol)
                    if rank_fixed:
                        N_fixed = N
                return result.x[:z], iterations, solves, "", N_fixed, rank_fixed
            slack |= need
            warm_active = result.multipliers > self.dual_tol
            guessed = False  # a new QP: if its warm start fails, the regularised guess first
        return None, iterations, solves, f"slack set did not settle after {_MAX_SLACK_ROUNDS} rounds", None, 0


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
