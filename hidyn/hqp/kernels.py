"""Compiled kernels of the cascade (numba): the least-squares path of Sect. II-B, level after level.

One call runs every level whose least-squares step keeps all inequalities (the common case in a
control loop) and stops at the first level that needs a QP; :mod:`hidyn.hqp.cascade` then solves
that level's QP with a back-end (DAQP) and calls again from the next level. Per level the kernel
does what the Python cascade did with ~25 numpy/LAPACK calls:

* ``own0 = Ā y + ā``, ``c = B̄ y + b̄`` (Eqs. 6-7 at the current y);
* a rank-revealing QR of ``(B̄ Z)^T`` (LAPACK ``dgeqp3`` + ``dorgqr`` from SciPy's
  ``cython_lapack``, called through their addresses): the least-squares step, the rank and the
  kernel basis ``N`` at once;
* the feasibility check of the step against the level's own and every carried inequality
  (Eq. 9), the update of y, of the carried residuals and of ``Z <- Z N``.

The levels sit packed in one matrix per kind (:class:`hidyn.hqp.cascade.PackedLevels`): the
inequalities of the levels above level k are simply the rows before ``ineq_offsets[k]``, so the
carried rows of Eq. 9 are never copied.

Compiled once per machine (``cache=True``, on first use; a few seconds) and loaded from the cache
afterwards; :func:`warm_up` does it at solver construction, never inside a control loop.
"""

from __future__ import annotations

import time

import llvmlite.binding as llvm
import numba as nb
import numpy as np
from numba import types
from numba.extending import get_cython_function_address, intrinsic

# LAPACK from SciPy, linked by symbol name so that the compiled code can be cached on disk.
_INT_P = types.CPointer(types.int32)
_DBL_P = types.CPointer(types.float64)
_CHR_P = types.CPointer(types.int8)
for _name in ("dgeqp3", "dorgqr", "dgels", "dgeqrf", "dormqr"):
    llvm.add_symbol(f"hidyn_{_name}", get_cython_function_address("scipy.linalg.cython_lapack", _name))
_dgeqp3 = types.ExternalFunction(
    "hidyn_dgeqp3", types.void(_INT_P, _INT_P, _DBL_P, _INT_P, _INT_P, _DBL_P, _DBL_P, _INT_P, _INT_P))
_dorgqr = types.ExternalFunction(
    "hidyn_dorgqr", types.void(_INT_P, _INT_P, _INT_P, _DBL_P, _INT_P, _DBL_P, _DBL_P, _INT_P, _INT_P))
_dgeqrf = types.ExternalFunction(
    "hidyn_dgeqrf", types.void(_INT_P, _INT_P, _DBL_P, _INT_P, _DBL_P, _DBL_P, _INT_P, _INT_P))
_dormqr = types.ExternalFunction(
    "hidyn_dormqr", types.void(_CHR_P, _CHR_P, _INT_P, _INT_P, _INT_P, _DBL_P, _INT_P, _DBL_P,
                               _DBL_P, _INT_P, _DBL_P, _INT_P, _INT_P))
_dgels = types.ExternalFunction(
    "hidyn_dgels",
    types.void(_CHR_P, _INT_P, _INT_P, _INT_P, _DBL_P, _INT_P, _DBL_P, _INT_P, _DBL_P, _INT_P, _INT_P))

# level status codes written by the kernel (mapped to LevelStatus in cascade.py)
EMPTY, NO_FREEDOM, LEAST_SQUARES, PINNED = 1, 2, 3, 4


@intrinsic
def _ptr(typingctx, arr):
    """Pointer to the first element of an array (for the LAPACK calls)."""
    if isinstance(arr, types.Array):
        def codegen(context, builder, signature, args):
            return context.make_array(arr)(context, builder, args[0]).data
        return types.CPointer(arr.dtype)(arr), codegen
    return None


@nb.njit(cache=True, nogil=True)
def _form_q(BZ, qflat, z, k, tau, work, ints):
    """Q (z, z) from the first k reflectors of a factored Fortran (z, p) ``BZ^T`` (LAPACK
    ``dorgqr``), stored as a C (z, z) matrix in ``qflat``: row j is column j of Q. Returns
    LAPACK's info."""
    qT = qflat[:z * z].reshape((z, z))
    for j in range(z):
        for i in range(z):
            qT[j, i] = BZ[j, i] if j < k else 0.0
    ints[0] = z
    ints[1] = z
    ints[2] = k
    ints[3] = z
    ints[5] = work.shape[0]
    ints[4] = 0
    _dorgqr(_ptr(ints[0:]), _ptr(ints[1:]), _ptr(ints[2:]), _ptr(qT), _ptr(ints[3:]), _ptr(tau),
            _ptr(work), _ptr(ints[5:]), _ptr(ints[4:]))
    return ints[4]


#: a non-pivoted QR is trusted for the rank (full) only when its smallest pivot is at least this
#: fraction of the largest: far above rank_tol, so it never decides a rank the pivoted QR
#: (dgeqp3) would decide otherwise on a well-conditioned matrix; below it, dgeqp3 decides
_FAST_QR_PIVOT_RATIO = 1e-6


@nb.njit(cache=True, nogil=True)
def _clear_qr(F, m, n, tau, work, ints):
    """Non-pivoted QR (``dgeqrf``) in place of the Fortran (m, n) matrix stored in the C array
    F (lda m, n <= m); True when it succeeded and its pivots are clearly non-zero (smallest at
    least ``_FAST_QR_PIVOT_RATIO`` of the largest), i.e. the columns are independent."""
    ints[0] = m
    ints[1] = n
    ints[2] = m
    ints[3] = work.shape[0]
    ints[4] = 0
    _dgeqrf(_ptr(ints[0:]), _ptr(ints[1:]), _ptr(F), _ptr(ints[2:]), _ptr(tau), _ptr(work),
            _ptr(ints[3:]), _ptr(ints[4:]))
    if ints[4] != 0:
        return False
    big = 0.0
    small = np.inf
    for i in range(n):
        d = abs(F[i, i])  # R[i, i] = F(i, i), stored at [i, i] of the C array either way
        big = max(big, d)
        small = min(small, d)
    return small > _FAST_QR_PIVOT_RATIO * max(big, 1.0)


@nb.njit(cache=True, nogil=True)
def _full_rank_qr(BZ, qflat, Rk, cperm, c, work, ints, tau):
    """Non-pivoted QR (``dgeqrf``, cheaper than ``dgeqp3``) of ``(BZ)^T`` for a
    (p, z) BZ with p <= z, accepted when the rows are clearly independent: then the outputs
    are those of :func:`_pivoted_qr` with the identity permutation and rank p. Returns p, or
    -3 (rank not clear: use the pivoted QR on a fresh copy; BZ is overwritten)."""
    p, z = BZ.shape
    if not _clear_qr(BZ, z, p, tau, work, ints):
        return -3
    for i in range(p):
        for j in range(p):
            Rk[i, j] = BZ[j, i] if j >= i else 0.0
        cperm[i] = c[i]
    if _form_q(BZ, qflat, z, p, tau, work, ints) != 0:
        return -3
    return p


@nb.njit(cache=True, nogil=True)
def _tall_full_rank_step(BZ, c, work, ints, tau, du):
    """For a (p, z) BZ with p > z of clearly full column rank: the least-squares step
    ``du = argmin ||BZ du + c||`` by a QR of BZ itself (``dgeqrf`` + ``dormqr``, no Q formed);
    the nullspace is then empty. Returns False when the rank is not clear."""
    p, z = BZ.shape
    T = np.empty((z, p))  # C (z, p) = Fortran (p, z) BZ
    for i in range(p):
        for j in range(z):
            T[j, i] = BZ[i, j]
    if not _clear_qr(T, p, z, tau, work, ints):
        return False
    x = np.empty(p)
    for i in range(p):
        x[i] = -c[i]
    chars = np.empty(2, dtype=np.int8)
    chars[0] = 76  # 'L'
    chars[1] = 84  # 'T'
    ints[0] = p
    ints[1] = 1
    ints[2] = z
    ints[3] = p
    ints[5] = work.shape[0]
    ints[4] = 0
    _dormqr(_ptr(chars[0:]), _ptr(chars[1:]), _ptr(ints[0:]), _ptr(ints[1:]), _ptr(ints[2:]),
            _ptr(T), _ptr(ints[0:]), _ptr(tau), _ptr(x), _ptr(ints[3:]), _ptr(work),
            _ptr(ints[5:]), _ptr(ints[4:]))
    if ints[4] != 0:
        return False
    for i in range(z - 1, -1, -1):  # R du = (Q^T (-c))[:z], R[i, j] = T[j, i]
        acc = x[i]
        for j in range(i + 1, z):
            acc -= T[j, i] * du[j]
        du[i] = acc / T[i, i]
    return True


@nb.njit(cache=True, nogil=True)
def _geqp3(F, m, k, jpvt, tau, work, ints):
    """LAPACK dgeqp3 in place on the Fortran (m, k) matrix a C-ordered (k, m) ``F`` holds (its
    transpose), all columns free; returns LAPACK's info (0 = success)."""
    jpvt[:k] = 0
    ints[0] = m
    ints[1] = k
    ints[2] = m
    ints[3] = work.shape[0]
    ints[4] = 0
    _dgeqp3(_ptr(ints[0:]), _ptr(ints[1:]), _ptr(F), _ptr(ints[2:]), _ptr(jpvt), _ptr(tau),
            _ptr(work), _ptr(ints[3:]), _ptr(ints[4:]))
    return ints[4]


@nb.njit(cache=True, nogil=True)
def _pivoted_qr(BZ, qflat, Rk, cperm, c, rank_tol, work, ints, jpvt, tau):
    """Rank-revealing QR of ``(BZ)^T``: ``BZ^T Π = Q R`` for a C-ordered (p, z) BZ.

    BZ is overwritten (as the Fortran (z, p) matrix ``BZ^T``). Writes ``Q^T`` into
    ``qflat[:z*z]`` as a C-ordered (z, z) matrix (row j = column j of Q), ``R[:rank]`` into ``Rk[:rank, :p]`` and ``c[Π]``
    into ``cperm[:p]``. Returns the rank, -2 for a zero matrix (rank 0, Q not computed), or -1
    when LAPACK reports an error.
    """
    p, z = BZ.shape
    if _geqp3(BZ, z, p, jpvt, tau, work, ints) != 0:
        return -1
    k = min(z, p)
    d0 = abs(BZ[0, 0])
    if d0 <= 1e-300:
        return -2  # a zero matrix: rank 0, no Q computed
    threshold = rank_tol * max(d0, 1.0)
    rank = 0
    for i in range(k):
        if abs(BZ[i, i]) > threshold:
            rank += 1
    for i in range(rank):  # R[i, j] is BZ[j, i] (column-major storage of BZ^T)
        for j in range(p):
            Rk[i, j] = BZ[j, i] if j >= i else 0.0
    for j in range(p):
        cperm[j] = c[jpvt[j] - 1]
    if _form_q(BZ, qflat, z, k, tau, work, ints) != 0:
        return -1
    return rank


@nb.njit(cache=True, nogil=True)
def least_squares_rt(Rk, rank, p, rhs, out):
    """``min || Rk^T s - rhs ||`` for an upper-trapezoidal (rank, p) Rk of full row rank."""
    if rank == p:  # Rk^T is lower triangular: forward substitution
        for i in range(rank):
            acc = rhs[i]
            for j in range(i):
                acc -= Rk[j, i] * out[j]
            out[i] = acc / Rk[i, i]
    else:  # LAPACK dgels (QR) on Rk^T, (p, rank) of full column rank
        RkT = np.empty((rank, p))  # C (rank, p) = Fortran (p, rank) Rk^T
        RkT[:, :] = Rk[:rank, :p]
        x = rhs[:p].copy()
        lwork = 64 * (p + rank + 1)
        work = np.empty(lwork)
        ints = np.empty(6, dtype=np.int32)
        ints[0] = p
        ints[1] = rank
        ints[2] = 1
        ints[3] = p
        ints[4] = lwork
        ints[5] = 0
        trans = np.empty(1, dtype=np.int8)
        trans[0] = 78  # 'N'
        _dgels(_ptr(trans), _ptr(ints[0:]), _ptr(ints[1:]), _ptr(ints[2:]), _ptr(RkT),
               _ptr(ints[0:]), _ptr(x), _ptr(ints[3:]), _ptr(work), _ptr(ints[4:]),
               _ptr(ints[5:]))
        out[:rank] = x[:rank]


@nb.njit(cache=True, nogil=True)
def _qr_of_rows(M, rank_tol):
    """Rank-revealing QR of ``M^T`` for a (rows, z) M: ``(rank, Q^T (z, z), R (rank, rows),
    perm)``; rank -1 when LAPACK fails. M is not modified."""
    p, z = M.shape
    if p == 0 or z == 0:
        return 0, np.eye(z), np.zeros((max(z, 1), max(p, 1))), np.arange(p)
    BZ = M.copy()
    qflat = np.empty(max(z * z, 1))
    Rk = np.zeros((max(z, 1), max(p, 1)))
    cperm = np.empty(max(p, 1))
    index = np.arange(p).astype(np.float64)
    work = np.empty(64 * (max(p, z) + 1))
    ints = np.empty(6, dtype=np.int32)
    jpvt = np.empty(max(p, 1), dtype=np.int32)
    tau = np.empty(max(z, 1))
    rank = _pivoted_qr(BZ, qflat, Rk, cperm, index, rank_tol, work, ints, jpvt, tau)
    perm = np.empty(p, dtype=np.int64)
    if rank == -2:  # a zero matrix: Q = I
        qT = np.eye(z)
        for j in range(p):
            perm[j] = j
        return 0, qT, Rk, perm
    for j in range(p):
        perm[j] = int(cperm[j])
    qT = qflat[: z * z].reshape((z, z)).copy()
    return rank, qT, Rk, perm


#: above this many entries :func:`_hh_qr` calls LAPACK's dgeqp3 (the loops win below it)
_HH_LAPACK_SIZE = 400


@nb.njit(cache=True, nogil=True)
def _hh_qr_lapack(A, rank_tol):
    """:func:`_hh_qr` by LAPACK's dgeqp3 (same compact form: R above, reflectors below)."""
    m, k = A.shape
    buf = np.ascontiguousarray(A.T)  # C (k, m) = Fortran (m, k) A
    tau = np.zeros(max(k, 1))
    jpvt = np.zeros(max(k, 1), dtype=np.int32)
    work = np.empty(64 * (max(m, k) + 1))
    ints = np.empty(5, dtype=np.int32)
    info = _geqp3(buf, m, k, jpvt, tau, work, ints)
    F = np.ascontiguousarray(buf.T)
    perm = np.empty(k, dtype=np.int64)
    for j in range(k):
        perm[j] = jpvt[j] - 1
    if info != 0:
        return 0, F, tau, perm
    rank = 0
    d0 = abs(F[0, 0]) if min(m, k) > 0 else 0.0
    if d0 > 1e-300:
        threshold = rank_tol * max(d0, 1.0)
        for i in range(min(m, k)):
            if abs(F[i, i]) > threshold:
                rank += 1
            else:
                break
    return rank, F, tau, perm


@nb.njit(cache=True, nogil=True)
def _hh_qr(A, rank_tol):
    """Householder QR with column pivoting of a small (m, k) matrix: ``A P = Q R``.

    For the few-row problems of the active-set steps, where a LAPACK call costs more than
    the arithmetic. Stops at the numerical rank (``|R_ii| <= rank_tol max(|R_00|, 1)``).
    Returns ``(rank, F, tau, perm)``: R on and above the diagonal of F's first ``rank`` rows,
    the reflectors ``H_i = I - tau_i v_i v_i^T`` (``v_i = [1; F[i+1:, i]]``) below it,
    ``Q = H_0 ... H_{rank-1}``, and ``perm`` (column j of ``A P`` is column ``perm[j]`` of A).
    """
    m, k = A.shape
    if m * k > _HH_LAPACK_SIZE:
        return _hh_qr_lapack(A, rank_tol)
    F = A.copy()
    tau = np.zeros(max(k, 1))
    perm = np.arange(k)
    rank = 0
    d0 = 0.0
    for i in range(min(m, k)):
        best = i
        bn = -1.0
        for j in range(i, k):
            acc = 0.0
            for r in range(i, m):
                acc += F[r, j] * F[r, j]
            if acc > bn:
                bn = acc
                best = j
        if best != i:
            for r in range(m):
                tmp = F[r, i]
                F[r, i] = F[r, best]
                F[r, best] = tmp
            tmp_p = perm[i]
            perm[i] = perm[best]
            perm[best] = tmp_p
        alpha = np.sqrt(bn)
        if i == 0:
            d0 = alpha
        if alpha <= 1e-300 or alpha <= rank_tol * max(d0, 1.0):
            break
        rank += 1
        x0 = F[i, i]
        beta = -alpha if x0 >= 0.0 else alpha
        v0 = x0 - beta
        for r in range(i + 1, m):
            F[r, i] /= v0
        t = (beta - x0) / beta
        tau[i] = t
        F[i, i] = beta
        for j in range(i + 1, k):
            acc = F[i, j]
            for r in range(i + 1, m):
                acc += F[r, i] * F[r, j]
            acc *= t
            F[i, j] -= acc
            for r in range(i + 1, m):
                F[r, j] -= acc * F[r, i]
    return rank, F, tau, perm


@nb.njit(cache=True, nogil=True)
def _hh_apply(F, tau, r, x, transpose):
    """``x <- Q x`` (or ``Q^T x``) in place, Q of :func:`_hh_qr` with its first r reflectors."""
    m = F.shape[0]
    for step in range(r):
        i = step if transpose else r - 1 - step
        acc = x[i]
        for j in range(i + 1, m):
            acc += F[j, i] * x[j]
        acc *= tau[i]
        x[i] -= acc
        for j in range(i + 1, m):
            x[j] -= acc * F[j, i]


@nb.njit(cache=True, nogil=True)
def _wide_least_squares(BQ, r, s, du, FC, tauC, permC, rank_tol):
    """The nullspace part of :func:`_constrained_least_squares` when ``BQ[:, s:]`` has fewer
    rows than columns: a QR of its transpose, ``BQ[:, s:] = P2 R2^T Q2^T`` (then the kernel is
    ``Q2[:, r2:]``), and a QR of R2^T only when R2 is rank-deficient."""
    p, z = BQ.shape
    r2, F2, tau2, perm2 = _hh_qr(np.ascontiguousarray(BQ[:, s:].T), rank_tol)
    ident = np.arange(z - s)
    if r2 == 0:
        return True, du, FC, tauC, permC, 0, F2, tau2, ident
    # u = argmin ||R2^T u + P2^T r|| (full column rank)
    u = np.empty(r2)
    if r2 == p:
        for j in range(p):
            acc = -r[perm2[j]]
            for i in range(j):
                acc -= F2[i, j] * u[i]
            u[j] = acc / F2[j, j]
    else:
        RT = np.zeros((p, r2))
        for i in range(r2):
            for j in range(i, p):
                RT[j, i] = F2[i, j]
        r3, F3, tau3, perm3 = _hh_qr(RT, 0.0)
        rhs = np.empty(p)
        for j in range(p):
            rhs[j] = -r[perm2[j]]
        _hh_apply(F3, tau3, r3, rhs, True)
        sol = np.empty(r2)
        for i in range(r3 - 1, -1, -1):
            acc = rhs[i]
            for j in range(i + 1, r3):
                acc -= F3[i, j] * sol[j]
            sol[i] = acc / F3[i, i]
        for j in range(r2):
            u[perm3[j]] = sol[j] if j < r3 else 0.0
    w = np.zeros(z - s)
    w[:r2] = u
    _hh_apply(F2, tau2, r2, w, False)
    full = np.zeros(z)
    full[s:] = w
    _hh_apply(FC, tauC, s, full, False)
    du += full
    return True, du, FC, tauC, permC, r2, F2, tau2, ident


@nb.njit(cache=True, nogil=True)
def _constrained_least_squares(BZ, c, C, t, rank_tol):
    """The minimum-norm minimiser of ``||BZ du + c||`` subject to ``C du = t``.

    Through the nullspace of C (a QR of C^T): a particular solution of the constraint, then the
    least-squares step in its nullspace (a pivoted QR of ``BZ Q_C[:, s:]``, and when that is
    rank-deficient a QR of its R^T for the minimum norm). Returns ``(ok, du, FC, tauC, permC,
    r2, F2, tau2, perm2)``: the QR of C^T for the multipliers; the rank r2 of ``BZ Q_C[:, s:]``
    and what spans its kernel, ``P2 Q3[:, r2:]`` (reflectors F2, tau2 of Q3; column
    permutation perm2), for the nullspace of both (:func:`_joint_kernel`); ``ok`` False when
    C's rows are dependent.
    """
    p, z = BZ.shape
    s = C.shape[0]
    du = np.zeros(z)
    F2 = np.zeros((max(z - s, 1), 1))
    tau2 = np.zeros(1)
    perm2 = np.arange(max(z - s, 0))
    if s:
        rs, FC, tauC, permC = _hh_qr(np.ascontiguousarray(C.T), rank_tol)
        if rs < s:
            return False, du, FC, tauC, permC, 0, F2, tau2, perm2
        for i in range(s):  # R^T w = P^T t (R upper triangular, s x s)
            acc = t[permC[i]]
            for j in range(i):
                acc -= FC[j, i] * du[j]
            du[i] = acc / FC[i, i]
        _hh_apply(FC, tauC, s, du, False)
    else:
        FC = np.zeros((z, 1))
        tauC = np.zeros(1)
        permC = np.zeros(0, dtype=np.int64)
    if p == 0 or z - s == 0:
        return True, du, FC, tauC, permC, 0, F2, tau2, perm2
    r = BZ @ du + c
    BQ = BZ.copy()  # rows of BZ Q
    row = np.empty(z)
    for i in range(p):
        row[:] = BZ[i]
        _hh_apply(FC, tauC, s, row, True)
        BQ[i] = row
    zs = z - s
    if p < zs:
        return _wide_least_squares(BQ, r, s, du, FC, tauC, permC, rank_tol)
    # tall: BQ[:, s:] P = Q [R1; 0] (pivoted QR, R1 (rt, zs) of full row rank)
    rt, Ft, taut, permt = _hh_qr(np.ascontiguousarray(BQ[:, s:]), rank_tol)
    if rt == 0:
        return True, du, FC, tauC, permC, 0, F2, tau2, permt
    rhs = -r
    _hh_apply(Ft, taut, rt, rhs, True)  # R1 P^T w = (Q^T (-r))[:rt]
    y = np.zeros(zs)
    if rt == zs:  # full column rank (the usual, tall case): R1 is square, the kernel empty
        for i in range(zs - 1, -1, -1):
            acc = rhs[i]
            for j in range(i + 1, zs):
                acc -= Ft[i, j] * y[j]
            y[i] = acc / Ft[i, i]
    else:  # the minimum-norm y: R1^T P3 = Q3 R3, y = Q3 [R3^-T P3^T b; 0]; kernel Q3[:, rt:]
        R1T = np.zeros((zs, rt))
        for i in range(rt):
            for j in range(i, zs):
                R1T[j, i] = Ft[i, j]
        r3, F2, tau2, perm3 = _hh_qr(R1T, 0.0)
        for i in range(r3):
            acc = rhs[perm3[i]]
            for j in range(i):
                acc -= F2[j, i] * y[j]
            y[i] = acc / F2[i, i]
        _hh_apply(F2, tau2, r3, y, False)
    full = np.zeros(z)
    for j in range(zs):
        full[s + permt[j]] = y[j]
    _hh_apply(FC, tauC, s, full, False)
    du += full
    return True, du, FC, tauC, permC, rt, F2, tau2, permt


@nb.njit(cache=True, nogil=True)
def _multipliers(FC, tauC, permC, s, g):
    """Multipliers of the rows C (QR of C^T from :func:`_constrained_least_squares`) at a
    minimiser on them: ``g + C^T lam = 0``; returns lam in the order of C's rows."""
    qg = g.copy()
    _hh_apply(FC, tauC, s, qg, True)
    lp = np.empty(s)
    for i in range(s - 1, -1, -1):
        acc = -qg[i]
        for j in range(i + 1, s):
            acc -= FC[i, j] * lp[j]
        lp[i] = acc / FC[i, i]
    lam = np.empty(s)
    for j in range(s):
        lam[permC[j]] = lp[j]
    return lam


@nb.njit(cache=True, nogil=True)
def _kernel_with(BZ, C, fixed, s, z, rank_tol):
    """A basis (z, z') of the kernel of BZ and of the rows ``C[j]`` with ``fixed[j]`` (j < s),
    and the rank of those rows together: ``(ok, N, rank)``."""
    p = BZ.shape[0]
    nf = 0
    for j in range(s):
        if fixed[j]:
            nf += 1
    if p + nf == 0:
        return True, np.eye(z), 0
    E = np.empty((p + nf, z))
    E[:p] = BZ
    f = p
    for j in range(s):
        if fixed[j]:
            E[f] = C[j]
            f += 1
    rank, qE, _R, _perm = _qr_of_rows(E, rank_tol)
    if rank < 0:
        return False, np.zeros((z, 0)), 0
    return True, np.ascontiguousarray(qE[rank:].T), rank


@nb.njit(cache=True, nogil=True)
def _joint_kernel(FC, tauC, s, r2, F2, tau2, perm2, z):
    """A basis (z, z - s - r2) of the kernel of both C and BZ from the factors of
    :func:`_constrained_least_squares`: ``Q_C [0; P2 Q3[:, r2:]]``, no new factorisation."""
    zn = z - s - r2
    N = np.zeros((z, max(zn, 0)))
    y = np.empty(z - s)
    col = np.empty(z)
    for j in range(zn):
        y[:] = 0.0
        y[r2 + j] = 1.0
        _hh_apply(F2, tau2, r2, y, False)
        col[:s] = 0.0
        for i in range(z - s):
            col[s + perm2[i]] = y[i]
        _hh_apply(FC, tauC, s, col, False)
        N[:, j] = col
    return N


@nb.njit(cache=True, nogil=True)
def _zero_cost(BZ, c, du, feas):
    """True when ``BZ du + c`` vanishes (within ``feas``, relative to ``c``): the level is met
    exactly, and holding rows was a matter of feasibility, not of the cost."""
    p = BZ.shape[0]
    if p == 0:
        return True
    r = BZ @ du + c
    scale = 1.0
    worst = 0.0
    for j in range(p):
        scale = max(scale, abs(c[j]))
        worst = max(worst, abs(r[j]))
    return worst <= feas * scale


@nb.njit(cache=True, nogil=True)
def _certify(BZ, c, du, d, C, rows, s, i0, FC, tauC, permC, r2, F2, tau2, perm2, qB, rank_B,
             feas, dual_tol, fix_tol, rank_tol, prefer_drop):
    """KKT check at a minimiser ``du`` of the cost on the held rows ``C`` (global indices
    ``rows``): returns ``(verdict, N, rank)`` with verdict 1 = optimal (N: the next nullspace
    basis), 0 = a QP is needed, ``-2 - j`` = held row j should leave (``prefer_drop``: the most
    negative multiplier of a carried or own row pulling away; otherwise such a row gives 0).
    ``qB`` (z, z), ``rank_B``: Q^T of the QR of BZ^T and BZ's rank when the caller has them
    (``rank_B`` -1 when not): the kernel of BZ alone is then ``qB[rank_B:].T``."""
    z = BZ.shape[1]
    empty = np.zeros((z, 0))
    fixed = np.zeros(max(s, 1), dtype=np.bool_)
    if s == 0 or _zero_cost(BZ, c, du, feas):
        # cost 0 (every feasible point is optimal) or no row held: nothing fixed below
        if rank_B >= 0:
            return 1, np.ascontiguousarray(qB[rank_B:].T), rank_B
        ok, N, rank = _kernel_with(BZ, C, fixed, 0, z, rank_tol)
        return (1 if ok else 0), N, rank
    g = BZ.T @ (BZ @ du + c)  # gradient of 1/2 ||BZ du + c||^2 in the coordinates of Z
    gmax = 0.0
    for j in range(z):
        gmax = max(gmax, abs(g[j]))
    lam = _multipliers(FC, tauC, permC, s, g)
    tol = dual_tol * (1.0 + gmax)
    drop = -1
    most = -tol
    for j in range(s):
        # an own row held at its bound must be indifferent to it: pushing back (> 0), the QP
        # would give it a slack; pulling away (< 0), it should not be held at all; a carried
        # row with a negative multiplier is one the level would leave
        if rows[j] >= i0 and lam[j] > tol:
            return 0, empty, 0
        if lam[j] < most:
            most = lam[j]
            drop = j
    if drop >= 0:
        return (-2 - drop) if prefer_drop else 0, empty, 0
    # a multiplier counts as positive relative to the gradient of the level's cost, and only
    # where that gradient is not round-off (as in the QP path)
    fscale = 1.0 + max(np.abs(d).max(), np.abs(BZ.T @ c).max())
    nfixed = 0
    if gmax > fix_tol * fscale:
        for j in range(s):
            if lam[j] > fix_tol * gmax:
                fixed[j] = True
                nfixed += 1
    if nfixed == s:  # every held row fixed: the kernel from the step's own factors
        return 1, _joint_kernel(FC, tauC, s, r2, F2, tau2, perm2, z), s + r2
    ok, N, rank = _kernel_with(BZ, C, fixed, s, z, rank_tol)
    return (1 if ok else 0), N, rank


@nb.njit(cache=True, nogil=True)
def _active_set_step(Aw, i0, i1, d, Zk, identity, BZ, c, qB, rank_B, rank_tol, feas, dual_tol,
                     fix_tol, max_iterations, inW):
    """The level's optimum by a primal active-set method, from a feasible start.

    ``min 1/2 ||BZ du + c||^2`` subject to ``d + Aw[:i1] Z du <= 0`` (every row feasible at
    ``du = 0``, within ``feas``): from ``du = 0`` and an empty working set, each iteration takes
    the minimum-norm least-squares step in the nullspace of the working set's rows, cut at the
    first row it would break (that row joins the set); at the minimiser of a working set the
    rows' multipliers decide: a row with a negative multiplier leaves the set (the most
    negative first); an own row pushing back means the QP would give it a slack, so the caller
    solves the QP. The result satisfies the KKT conditions of Eqs. 10-11 with every own slack
    0, which is what the QP path returns.

    Returns ``(ok, du (z,), N (z, z'), rank)`` as :func:`pinned_step`; ``ok`` False (the QP
    path decides) when the working set's rows become dependent, an own row pushes back, or
    the iterations run out. ``inW`` (i1,) becomes the working set.
    """
    z = BZ.shape[1]
    empty = np.zeros((z, 0))
    du = np.zeros(z)
    v = d.copy()  # row values d + A Z du
    cap = min(i1, z) + 1
    Crows = np.empty((cap, z))  # the working set's rows in the coordinates of Z
    W = np.empty(cap, dtype=np.int64)
    inW[:] = False
    s = 0
    zeros = np.zeros(cap)
    rownorm = np.empty(i1)
    for i in range(i1):
        rownorm[i] = np.sqrt(Aw[i] @ Aw[i])
    # the rows in the coordinates of Z, once (Z has orthonormal columns: |Z step| = |step|)
    AZ = Aw[:i1].copy() if identity else Aw[:i1] @ Zk
    for _it in range(max_iterations):
        ok, step, FC, tauC, permC, r2, F2, tau2, perm2 = _constrained_least_squares(
            BZ, c + BZ @ du, Crows[:s], zeros[:s], rank_tol)
        if not ok:  # dependent rows: multipliers not unique
            return False, du, empty, 0
        size = 0.0
        for j in range(z):
            size = max(size, abs(step[j]))
        if size > 1e-13 * (1.0 + np.abs(du).max()):
            a = AZ @ step
            dnorm = np.sqrt(step @ step)
            alpha = 1.0
            block = -1
            for i in range(i1):
                # a row the step does not move (beyond round-off) cannot block it: this keeps
                # rows that depend on the working set's out of it
                if not inW[i] and a[i] > 1e-10 * rownorm[i] * dnorm:
                    room = -v[i]
                    room = max(room, 0.0)
                    t = room / a[i]
                    if t < alpha:
                        alpha = t
                        block = i
            du += alpha * step
            v += alpha * a
            if block >= 0:
                if s + 1 > cap - 1 or s + 1 > z:
                    return False, du, empty, 0
                Crows[s] = AZ[block]
                W[s] = block
                inW[block] = True
                s += 1
                continue
            # the full step reached the working set's minimiser: its factors (of the same
            # rows) serve the multipliers and the kernel
        verdict, N, rank = _certify(BZ, c, du, d, Crows[:s], W[:s], s, i0, FC, tauC, permC,
                                    r2, F2, tau2, perm2, qB, rank_B, feas, dual_tol,
                                    fix_tol, rank_tol, True)
        if verdict == 1:
            return True, du, N, rank
        if verdict == 0:
            return False, du, empty, 0
        drop = -2 - verdict  # leave the row the cost pulls away from most
        inW[W[drop]] = False
        for j in range(drop, s - 1):
            W[j] = W[j + 1]
            Crows[j] = Crows[j + 1]
        s -= 1
    return False, du, empty, 0


@nb.njit(cache=True, nogil=True)
def pinned_step(Aw, i0, i1, r_c, own0, Zk, identity, B, c, dy_try, rank_tol, feas, dual_tol,
                fix_tol, held, qB, rank_B):
    """The level's optimum by least squares with inequalities held at their bounds (an
    active-set step), when that needs no QP to certify.

    First a guess: the rows held at this level's optimum in the last solve (``held``) and the
    rows the plain least-squares step ``dy_try`` breaks are held at their bounds
    (:func:`_held_rows_step`). If the KKT conditions do not certify it and every row is
    feasible at the start, a primal active-set method from the start (:func:`_active_set_step`).
    ``held[:i1]`` becomes the rows held at the optimum found (all False when none is, or when
    the level's cost is 0 there: rows held only for feasibility are not guessed again).

    Returns ``(ok, du (z,), N (z, z'), rank)``: the step in the coordinates of Z, the next
    nullspace basis in those coordinates (the kernel of the level's equalities and of the held
    rows with positive multipliers, which hold with equality on the level's optimal set, as in
    the QP path) and its rank; ``ok`` False means a QP is needed. ``qB``, ``rank_B``: the
    least-squares step's QR of ``(B Z)^T`` (Q^T and rank; -1: none), as :func:`_certify`.
    """
    z = Aw.shape[1] if identity else Zk.shape[1]
    p = B.shape[0]
    BZ = B.copy() if identity else B @ Zk
    d = np.empty(i1)
    d[:i0] = r_c[:i0]
    d[i0:i1] = own0
    pinned = np.zeros(i1, dtype=np.bool_)
    viol = d + Aw[:i1] @ dy_try
    for i in range(i1):
        if viol[i] > feas or held[i]:
            pinned[i] = True
    ok, du, N, rank = _held_rows_step(Aw, i0, i1, d, Zk, identity, BZ, c, pinned, qB, rank_B,
                                      rank_tol, feas, dual_tol, fix_tol)
    if not ok and p:
        feasible_start = True
        for i in range(i0, i1):
            if own0[i - i0] > feas:
                feasible_start = False
                break
        if feasible_start:
            ok, du, N, rank = _active_set_step(Aw, i0, i1, d, Zk, identity, BZ, c, qB, rank_B,
                                               rank_tol, feas, dual_tol, fix_tol, 2 * z + 10,
                                               pinned)
    # rows held for the cost are tried first next time; rows held only to stay feasible are
    # not (the least-squares step usually needs none of them then)
    keep = ok and not _zero_cost(BZ, c, du, feas)
    for i in range(i1):
        held[i] = keep and pinned[i]
    return ok, du, N, rank


@nb.njit(cache=True, nogil=True)
def _held_rows_step(Aw, i0, i1, d, Zk, identity, BZ, c, pinned, qB, rank_B, rank_tol, feas,
                    dual_tol, fix_tol):
    """The least-squares step with the rows ``pinned`` held at their bounds (``A_S Z du`` puts
    them on it), in the nullspace of the held rows; rows it breaks are held too (up to 4
    rounds; ``pinned`` is updated). The level's optimum when it breaks no row and either the
    level's equalities hold exactly (cost 0, the least possible, every inequality kept) or the
    held rows' multipliers certify the KKT conditions of Eqs. 10-11: carried rows >= 0; own
    rows 0 (pushing back, the QP would give the row a slack; pulling away, it should not be
    held). Returns ``(ok, du, N, rank)`` as :func:`pinned_step`."""
    n = Aw.shape[1]
    z = BZ.shape[1]
    empty = np.zeros((z, 0))
    for _round in range(4):
        S = np.flatnonzero(pinned)
        s = S.shape[0]
        AS = np.empty((s, n))
        rhs = np.empty(s)
        for j in range(s):
            AS[j] = Aw[S[j]]
            rhs[j] = -d[S[j]]
        C = AS.copy() if identity else AS @ Zk
        ok, du, FC, tauC, permC, r2, F2, tau2, perm2 = _constrained_least_squares(
            BZ, c, C, rhs, rank_tol)
        if not ok:  # dependent held rows: multipliers not unique, leave it to a QP
            return False, du, empty, 0
        dy = du.copy() if identity else Zk @ du
        check = d + Aw[:i1] @ dy
        grew = False
        for i in range(i1):
            if check[i] > feas and not pinned[i]:
                pinned[i] = True
                grew = True
        if not grew:
            verdict, N, rank = _certify(BZ, c, du, d, C, S, s, i0, FC, tauC, permC, r2, F2,
                                        tau2, perm2, qB, rank_B, feas, dual_tol, fix_tol,
                                        rank_tol, False)
            return verdict == 1, du, N, rank
    return False, np.zeros(z), empty, 0


@nb.njit(cache=True, nogil=True)
def held_guess_step(Aw, i0, i1, r_c, own0, Zk, identity, B, c, rank_tol, feas, dual_tol,
                    fix_tol, held):
    """The level's optimum with last solve's held rows (``held``) held again, without a
    least-squares step first: :func:`_held_rows_step` from those rows and the rows broken at
    the start. Returns ``(ok, du, N, rank)`` as :func:`pinned_step`; ``held`` becomes the rows
    held at the optimum (cleared when the guess fails or the cost is 0)."""
    z = Aw.shape[1] if identity else Zk.shape[1]
    BZ = B.copy() if identity else B @ Zk
    d = np.empty(i1)
    d[:i0] = r_c[:i0]
    d[i0:i1] = own0
    pinned = np.zeros(i1, dtype=np.bool_)
    for i in range(i1):
        pinned[i] = held[i] or d[i] > feas
    ok, du, N, rank = _held_rows_step(Aw, i0, i1, d, Zk, identity, BZ, c, pinned,
                                      np.zeros((z, z)), -1, rank_tol, feas, dual_tol, fix_tol)
    keep = ok and not _zero_cost(BZ, c, du, feas)
    for i in range(i1):  # a wrong guess is dropped: the least-squares step guesses next
        held[i] = keep and pinned[i]
    if not ok:
        du = np.zeros(z)
    return ok, du, N, rank


@nb.njit(cache=True, nogil=True)
def _take_pinned(Aw, A, B, i0, i1, e0, e1, y, dy, du, N, Zk, identity, r_c, own0, c, own_all,
                 w_all, zflat, zstate):
    """Apply a pinned step ``du`` (coordinates of Z) and the next basis ``Z N``."""
    n = y.shape[0]
    m = i1 - i0
    dy[:] = du if identity else Zk @ du
    y += dy
    if i0 > 0:
        r_c[:i0] += Aw[:i0] @ dy
        for i in range(i0):
            r_c[i] = min(r_c[i], 0.0)  # round-off within tolerance (pinned rows sit at 0)
    own = own0 + A @ dy
    own_all[i0:i1] = own
    w_all[e0:e1] = c + B @ dy
    for i in range(m):
        r_c[i0 + i] = min(own[i], 0.0)
    z_new = N.shape[1]
    if identity:
        zflat[: n * z_new] = N.ravel()
    else:
        zflat[: n * z_new] = (Zk @ N).ravel()
    zstate[0] = z_new
    zstate[1] = 0
    return z_new


@nb.njit(cache=True, nogil=True)
def run_levels(Aw, aw, Bw, bw, ineq_offsets, eq_offsets, first, y, zflat, zstate, r_c, tol,
               status, ranks, zdims, own_all, w_all, qflat, Rk, cperm, qp_rank,
               work, ints, jpvt, tau, held, residuals):
    """The least-squares cascade from level ``first`` on; returns the level that needs a QP.

    Args:
        Aw, aw, Bw, bw: the weighted rows of every level, packed (level k's inequalities are rows
            ``ineq_offsets[k]:ineq_offsets[k+1]``, its equalities ``eq_offsets[k]:...``).
        y: (n,) current solution, updated in place.
        zflat: (n * n,) buffer holding the nullspace basis ``Z`` as a C (n, zstate[0]) matrix;
            ``zstate[1]`` is 1 while Z is still the identity (zflat then unused).
        r_c: residuals ``Ā_j y + ā_j - v*_j <= 0`` of the inequalities above (Eq. 9), updated.
        tol: ``[rank_tol, feasibility_tol, pinned steps (1 or 0), dual_tol, fix_tol]``.
        status, ranks, zdims: per-level outputs (status codes EMPTY, NO_FREEDOM, LEAST_SQUARES).
        own_all, w_all: ``Ā y + ā`` per inequality row and ``B̄ y + b̄`` per equality row at the
            level's solution (for a level that needs a QP: at the start of the level).
            rank, for the QP in coordinates ``u`` of ``Z Q``.
        work, ints, jpvt, tau: LAPACK workspaces.
        held: (levels, rows) the inequality rows held at each level's optimum in the last
            solve (:func:`pinned_step`'s first guess), updated.
        residuals: (levels,) each level's largest residual (:func:`level_residuals`), written
            when every level is done.

    Returns:
        The index of the first level whose least-squares step breaks an inequality (its QP is
        to be solved by the caller), the number of levels when every level is done, or
        ``-1 - k`` when LAPACK failed on level k.
    """
    n = y.shape[0]
    levels = ineq_offsets.shape[0] - 1
    rank_tol = tol[0]
    feas = tol[1]
    dy = np.zeros(n)
    k = first
    while k < levels:
        i0 = ineq_offsets[k]
        i1 = ineq_offsets[k + 1]
        e0 = eq_offsets[k]
        e1 = eq_offsets[k + 1]
        m = i1 - i0
        p = e1 - e0
        z = zstate[0]
        identity = zstate[1] == 1
        if m == 0 and p == 0:
            status[k] = EMPTY
            ranks[k] = 0
            zdims[k] = z
            k += 1
            continue
        A = Aw[i0:i1]
        B = Bw[e0:e1]
        Zk = zflat[: n * z].reshape((n, z))  # the nullspace basis, contiguous
        own0 = A @ y + aw[i0:i1]
        c = B @ y + bw[e0:e1]
        if z == 0:
            status[k] = NO_FREEDOM
            ranks[k] = 0
            zdims[k] = 0
            own_all[i0:i1] = own0
            w_all[e0:e1] = c
            for i in range(m):
                r_c[i0 + i] = min(own0[i], 0.0)
            k += 1
            continue
        if tol[2] > 0.0 and p:
            guess = False
            for i in range(i1):
                if held[k, i]:
                    guess = True
                    break
            if guess:  # rows were held here in the last solve: try holding them first
                ok, du_pin, N_pin, rank_pin = held_guess_step(
                    Aw, i0, i1, r_c, own0, Zk, identity, B, c, rank_tol, feas, tol[3], tol[4],
                    held[k])
                if ok:
                    z_new = _take_pinned(Aw, A, B, i0, i1, e0, e1, y, dy, du_pin, N_pin, Zk,
                                         identity, r_c, own0, c, own_all, w_all, zflat, zstate)
                    status[k] = PINNED
                    ranks[k] = rank_pin
                    zdims[k] = z_new
                    k += 1
                    continue
        rank = 0
        moved = False
        have_q = False
        tall_done = False
        if p:
            if identity:
                BZ = B.copy()
            else:
                BZ = B @ Zk
            tall_done = False
            if p > z:  # e.g. a posture level in a small nullspace: LS by a QR of BZ itself
                du = np.empty(z)
                tall_done = _tall_full_rank_step(BZ, c, work, ints, tau, du)
                if tall_done:
                    rank = z
                    if identity:
                        dy[:] = du
                    else:
                        dy[:] = Zk @ du
                    moved = True
            if not tall_done:
                BZ0 = BZ.copy()
                rank = -3
                if p <= z:
                    rank = _full_rank_qr(BZ, qflat, Rk, cperm, c, work, ints, tau)
                if rank == -3:
                    rank = _pivoted_qr(BZ0, qflat, Rk, cperm, c, rank_tol, work, ints, jpvt,
                                       tau)
                if rank == -1:
                    return -1 - k
                have_q = rank >= 0
                rank = max(rank, 0)
            if rank and not tall_done:
                s = np.empty(rank)
                least_squares_rt(Rk, rank, p, -cperm, s)
                qT = qflat[:z * z].reshape((z, z))
                du = qT[:rank].T @ s
                if identity:
                    dy[:] = du
                else:
                    dy[:] = Zk @ du
                moved = True
        need_qp = False
        if m and moved:
            own = own0 + A @ dy
            for i in range(m):
                if own[i] > feas:
                    need_qp = True
                    break
        elif m:
            for i in range(m):
                if own0[i] > feas:
                    need_qp = True
                    break
        if not need_qp and moved and i0 > 0:
            r_try = r_c[:i0] + Aw[:i0] @ dy
            for i in range(i0):
                if r_try[i] > feas:
                    need_qp = True
                    break
        if need_qp:
            if not moved:
                dy[:] = 0.0
            ok = False
            du_pin = np.zeros(z)
            N_pin = np.zeros((z, 0))
            rank_pin = 0
            if tol[2] > 0.0:
                # the least-squares step's factors give the kernel of B Z (for a level whose
                # cost turns out 0): Q of its QR, or none when B Z has full column rank
                rank_B = -1
                if p and have_q:
                    rank_B = rank
                elif p and tall_done:
                    rank_B = z
                ok, du_pin, N_pin, rank_pin = pinned_step(
                    Aw, i0, i1, r_c, own0, Zk, identity, B, c, dy, rank_tol, feas, tol[3],
                    tol[4], held[k], qflat[:z * z].reshape((z, z)), rank_B)
            if not ok:
                if p and not have_q:  # the QP needs the pivoted QR of (B̄ Z)^T
                    BZ = B.copy() if identity else B @ Zk
                    rank = _pivoted_qr(BZ, qflat, Rk, cperm, c, rank_tol, work, ints, jpvt,
                                       tau)
                    if rank == -1:
                        return -1 - k
                    have_q = rank >= 0
                    rank = max(rank, 0)
                own_all[i0:i1] = own0
                w_all[e0:e1] = c
                qp_rank[0] = rank
                qp_rank[1] = 1 if have_q else 0
                return k
            z_new = _take_pinned(Aw, A, B, i0, i1, e0, e1, y, dy, du_pin, N_pin, Zk, identity,
                                 r_c, own0, c, own_all, w_all, zflat, zstate)
            status[k] = PINNED
            ranks[k] = rank_pin
            zdims[k] = z_new
            k += 1
            continue
        if moved:
            y += dy
            if i0 > 0:
                r_c[:i0] += Aw[:i0] @ dy
                for i in range(i0):
                    r_c[i] = min(r_c[i], 0.0)  # round-off within tolerance
            own = own0 + A @ dy
            c = c + B @ dy
        else:
            own = own0
        own_all[i0:i1] = own
        w_all[e0:e1] = c
        for i in range(m):
            r_c[i0 + i] = min(own[i], 0.0)
        if rank:
            qT = qflat[:z * z].reshape((z, z))
            N = np.ascontiguousarray(qT[rank:].T)  # (z, z - rank): Q[:, rank:]
            if identity:
                zflat[: n * (z - rank)] = N.ravel()
                zstate[1] = 0
            else:
                zflat[: n * (z - rank)] = (Zk @ N).ravel()
            zstate[0] = z - rank
        status[k] = LEAST_SQUARES
        ranks[k] = rank
        zdims[k] = zstate[0]
        held[k, :] = False  # nothing held: the next solve starts with the least-squares step
        k += 1
    level_residuals(own_all, w_all, ineq_offsets, eq_offsets, levels, residuals)
    return levels


@nb.njit(cache=True, nogil=True)
def level_residuals(own_all, w_all, ineq_offsets, eq_offsets, last, out):
    """``out[k] = max(|B̄ y + b̄|, max(Ā y + ā, 0))`` of each level k < last."""
    for k in range(last):
        r = 0.0
        for i in range(eq_offsets[k], eq_offsets[k + 1]):
            r = max(r, abs(w_all[i]))
        for i in range(ineq_offsets[k], ineq_offsets[k + 1]):
            r = max(r, own_all[i])
        out[k] = r


@nb.njit(cache=True, nogil=True)
def qp_prepare(ZQ, A_c, r_c, A_own, own0, rank, Rk, cperm, feas, slack):
    """The data of a level's QP (Eqs. 10-11) in the coordinates u of ``Z Q``.

    Carried rows ``A_c`` that the remaining freedom cannot move (``|A_c Z Q| ~ 0``: they hold at
    u = 0 already) are left out. Own rows violated at the least-squares point are marked in
    ``slack`` (in place). Returns ``(G_u, upper, Hs, fs, mc)``: the rows ``G_u u <= upper``
    (carried first, then own), ``Hs = Rk Rk^T``, ``fs = Rk c[Π]`` and the number of carried rows
    kept.
    """
    z = ZQ.shape[1]
    m = A_own.shape[0]
    mc0 = A_c.shape[0]
    G_c = A_c @ ZQ if mc0 else np.zeros((0, z))
    keep = np.zeros(mc0, dtype=np.bool_)
    mc = 0
    for i in range(mc0):
        g = 0.0
        for j in range(z):
            g = max(g, abs(G_c[i, j]))
        a = 0.0
        for j in range(A_c.shape[1]):
            a = max(a, abs(A_c[i, j]))
        if g > 1e-12 * (1.0 + a):
            keep[i] = True
            mc += 1
    G_u = np.empty((mc + m, z))
    upper = np.empty(mc + m)
    r = 0
    for i in range(mc0):
        if keep[i]:
            G_u[r] = G_c[i]
            upper[r] = -r_c[i]
            r += 1
    if m:
        G_o = A_own @ ZQ
        G_u[mc:] = G_o
        upper[mc:] = -own0
        ls_u = np.zeros(z)
        if rank:
            s = np.empty(rank)
            least_squares_rt(Rk, rank, Rk.shape[1], -cperm, s)
            ls_u[:rank] = s
        at_ls = own0 + G_o @ ls_u
        for i in range(m):
            if at_ls[i] > feas:
                slack[i] = True
    if rank:
        Rr = np.ascontiguousarray(Rk[:rank])
        Hs = Rr @ Rr.T
        fs = Rr @ cperm
    else:
        Hs = np.zeros((0, 0))
        fs = np.zeros(0)
    return G_u, upper, Hs, fs, mc


@nb.njit(cache=True, nogil=True)
def qp_matrices(G_u, Hs, fs, slack, z, mc):
    """``(H, f, G)`` of the QP over ``x = [u (z); v_S]``: ``1/2 ||Rk^T s + c||^2 + 1/2 ||v_S||^2``
    with a slack variable for every own row marked in ``slack``."""
    rank = Hs.shape[0]
    ns = 0
    for i in range(slack.shape[0]):
        if slack[i]:
            ns += 1
    nx = z + ns
    H = np.zeros((nx, nx))
    f = np.zeros(nx)
    H[:rank, :rank] = Hs
    f[:rank] = fs
    for i in range(z, nx):
        H[i, i] = 1.0
    rows = G_u.shape[0]
    G = np.zeros((rows, nx))
    G[:, :z] = G_u
    col = z
    for i in range(slack.shape[0]):
        if slack[i]:
            G[mc + i, col] = -1.0
            col += 1
    return H, f, G


@nb.njit(cache=True, nogil=True)
def fixed_rows_kernel(G_u, fixed, rank, rank_tol):
    """Rank and kernel basis (in the coordinates t after the first ``rank``) of the rows of
    ``G_u`` with positive multipliers: they hold with equality on the level's optimal set."""
    z = G_u.shape[1]
    nt = z - rank
    p = 0
    for i in range(fixed.shape[0]):
        if fixed[i]:
            p += 1
    BZ = np.empty((p, nt))
    r = 0
    for i in range(fixed.shape[0]):
        if fixed[i]:
            BZ[r] = G_u[i, rank:]
            r += 1
    qflat = np.empty(max(nt * nt, 1))
    Rk = np.empty((max(nt, 1), max(p, 1)))
    cperm = np.empty(max(p, 1))
    work = np.empty(64 * (max(p, nt) + 1))
    ints = np.empty(6, dtype=np.int32)
    jpvt = np.empty(max(p, 1), dtype=np.int32)
    tau = np.empty(max(nt, 1))
    kr = _pivoted_qr(BZ, qflat, Rk, cperm, np.zeros(max(p, 1)), rank_tol, work, ints, jpvt, tau)
    if kr <= 0:  # -1 (LAPACK error) is reported as rank 0: no rows fixed, still exact
        return 0, np.zeros((nt, 0))
    qT = qflat[: nt * nt].reshape((nt, nt))
    return kr, np.ascontiguousarray(qT[kr:].T)


class Workspace:
    """Buffers of the kernels for problems of ``n`` variables and at most ``rows`` rows per level."""

    def __init__(self, n: int, rows: int) -> None:
        self.n = n
        self.rows = -1
        self.zflat = np.zeros(max(n * n, 1))
        self.qflat = np.zeros(max(n * n, 1))
        self.zstate = np.zeros(2, dtype=np.int64)
        self.tol = np.zeros(5)
        self.qp_rank = np.zeros(2, dtype=np.int64)
        self.ints = np.zeros(6, dtype=np.int32)
        self.tau = np.zeros(max(n, 1))
        self._scratch_key: tuple[int, int, int] | None = None
        self._scratch: tuple = ()
        self.ensure_rows(rows)

    def scratch(self, levels: int, inequalities: int, equalities: int) -> tuple:
        """Per-solve buffers (reused while the sizes stay): carried residuals, ``Ā y + ā`` and
        ``B̄ y + b̄`` per row, per level status, rank, nullspace dimension, time and largest
        residual, and the rows held at each level's optimum (kept from solve to solve)."""
        key = (levels, inequalities, equalities)
        if self._scratch_key != key:
            self._scratch_key = key
            # the per-level results live in one float and one int buffer (a solve's results
            # are kept by copying those two)
            m, p, K = inequalities, equalities, levels
            floats = np.zeros(m + p + 2 * K)
            ints = np.zeros(3 * K, dtype=np.int64)
            self._scratch = (np.zeros(m), floats[:m], floats[m:m + p], ints[:K], ints[K:2 * K],
                             ints[2 * K:], floats[m + p:m + p + K], floats[m + p + K:],
                             np.zeros((K, max(m, 1)), dtype=np.bool_), floats, ints)
        return self._scratch

    @staticmethod
    def split_results(floats: np.ndarray, ints: np.ndarray, levels: int, inequalities: int,
                      equalities: int) -> tuple:
        """``(own_all, w_all, status, ranks, zdims, times, residuals)`` views of copies of the
        two result buffers of :meth:`scratch`."""
        m, p, K = inequalities, equalities, levels
        return (floats[:m], floats[m:m + p], ints[:K], ints[K:2 * K], ints[2 * K:],
                floats[m + p:m + p + K], floats[m + p + K:])

    def basis(self) -> np.ndarray:
        """The current nullspace basis Z, (n, z), a view (valid until the next kernel call)."""
        n, z = self.n, int(self.zstate[0])
        return self.zflat[: n * z].reshape(n, z)

    def ensure_rows(self, rows: int) -> None:
        """Grow the row-sized buffers to hold levels of ``rows`` equalities."""
        if rows <= self.rows:
            return
        self.rows = rows
        n = self.n
        self.Rk = np.zeros((max(n, 1), max(rows, 1)))
        self.cperm = np.zeros(max(rows, 1))
        self.jpvt = np.zeros(max(rows, 1), dtype=np.int32)
        self.work = np.zeros(64 * (max(rows, n) + 1))


_WARM_S: float | None = None


def warm_up() -> float:
    """Compile (first time on a machine) or load the kernels, and run them once.

    Returns the seconds this took in this process (0 after the first call).
    """
    global _WARM_S
    if _WARM_S is not None:
        return 0.0
    start = time.perf_counter()
    n = 3
    ws = Workspace(n, 2)
    A = np.array([[1.0, 0.0, 0.0]])
    B = np.array([[1.0, 1.0, 0.0], [0.0, 1.0, 1.0]])
    Aw, Bw = A.copy(), B.copy()
    aw, bw = np.array([-1.0]), np.array([-3.0, -2.0])
    offsets_a = np.array([0, 1, 1], dtype=np.int64)
    offsets_b = np.array([0, 0, 2], dtype=np.int64)
    ws.zstate[:] = (n, 1)
    ws.tol[:] = (1e-9, 1e-9, 1.0, 1e-9, 1e-6)
    status = np.zeros(2, dtype=np.int64)
    run_levels(Aw, aw, Bw, bw, offsets_a, offsets_b, 0, np.zeros(n), ws.zflat, ws.zstate,
               np.zeros(1), ws.tol, status, np.zeros(2, dtype=np.int64),
               np.zeros(2, dtype=np.int64), np.zeros(1), np.zeros(2), ws.qflat, ws.Rk,
               ws.cperm, ws.qp_rank, ws.work, ws.ints, ws.jpvt, ws.tau,
               np.zeros((2, 1), dtype=np.bool_), np.zeros(2))
    least_squares_rt(np.array([[1.0, 0.0], [0.0, 0.0]]), 1, 2, np.ones(2), np.zeros(2))
    level_residuals(np.zeros(1), np.zeros(2), offsets_a, offsets_b, 2, np.zeros(2))
    slack = np.zeros(1, dtype=np.bool_)
    G_u, _upper, Hs, fs, mc = qp_prepare(np.eye(n), A, np.zeros(1), A, np.zeros(1), 1,
                                        np.ones((1, 1)), np.ones(1), 1e-9, slack)
    qp_matrices(G_u, Hs, fs, slack, n, mc)
    fixed_rows_kernel(G_u, np.ones(G_u.shape[0], dtype=np.bool_), 1, 1e-9)
    _WARM_S = time.perf_counter() - start
    return _WARM_S
