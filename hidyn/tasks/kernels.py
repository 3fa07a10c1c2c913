"""Compiled row kernels (numba) for the built-in tasks' per-tick entries.

Each kernel writes one task's changing entries straight into the views the stack reserved for
it (see :meth:`hidyn.tasks.base.Task.write_rows`), reading the robot state's stacked per-contact
arrays (:attr:`hidyn.model.state.RobotState.stacked`). Contacts are passed as two int arrays:
``frames[k]``, the index of active contact k in those arrays, and ``cols[k]``, the first column
of its wrench in y. Compiled once per machine (``cache=True``) and loaded at stack planning,
never inside the control loop (:func:`warm_up`).
"""

from __future__ import annotations

import time

import numba as nb
import numpy as np

from hidyn.model.lie import log3


@nb.njit(cache=True, nogil=True)
def newton_euler_rows(M, h, J, frames, cols, B, b):
    """Eq. 13: ``M[:6] qdd + h[:6] - sum_c J_c[:, :6]^T lambda_c`` (6 rows)."""
    nv = M.shape[0]
    for i in range(6):
        for j in range(nv):
            B[i, j] = M[i, j]
        b[i] = h[i]
    for k in range(frames.shape[0]):
        f, c0 = frames[k], cols[k]
        for i in range(6):
            for r in range(6):
                B[i, c0 + r] = -J[f, r, i]


@nb.njit(cache=True, nogil=True)
def torque_limit_rows(M, h, J, frames, cols, joints, upper, bound, A, a):
    """Torque limits with Eq. 14 substituted: row i is ``s_i (tau_j - tau_lim)`` with
    ``tau = M_u qdd + h_u - J_u^T lambda``, ``j = joints[i]``, ``s_i = +1`` for the ``upper``
    first rows and -1 after; ``bound`` holds ``-tau_max`` / ``tau_min``."""
    nv = M.shape[0]
    rows = joints.shape[0]
    for i in range(rows):
        j = 6 + joints[i]
        sign = 1.0 if i < upper else -1.0
        for col in range(nv):
            A[i, col] = sign * M[j, col]
        a[i] = sign * h[j] + bound[i]
        for k in range(frames.shape[0]):
            f, c0 = frames[k], cols[k]
            for r in range(6):
                A[i, c0 + r] = -sign * J[f, r, j]


@nb.njit(cache=True, nogil=True)
def eq14_torques(M, h, J, frames, cols, y, out):
    """Eq. 14: ``tau = M_u qdd + h_u - sum_c J_{c,u}^T lambda_c`` for a reduced-layout y."""
    nv = M.shape[0]
    for j in range(6, nv):
        acc = h[j]
        for col in range(nv):
            acc += M[j, col] * y[col]
        for k in range(frames.shape[0]):
            f, c0 = frames[k], cols[k]
            for r in range(6):
                acc -= J[f, r, j] * y[c0 + r]
        out[j - 6] = acc


@nb.njit(cache=True, nogil=True)
def sole_cops(W, frames, cols, y, out):
    """Centre of pressure [m] in each sole frame of the contact wrenches in ``y``.

    ``W`` the stacked ``blockdiag(R^T, R^T)`` (LWA -> sole frame); with the sole-frame wrench
    ``[f; m]``: ``p = (-m_y / f_z, m_x / f_z)``, NaN where ``f_z <= 1e-9`` (an unloaded
    contact). ``out`` (contacts, 2).
    """
    for k in range(frames.shape[0]):
        f, c0 = frames[k], cols[k]
        fz = 0.0
        mx = 0.0
        my = 0.0
        for col in range(6):
            w = y[c0 + col]
            fz += W[f, 2, col] * w
            mx += W[f, 3, col] * w
            my += W[f, 4, col] * w
        if fz <= 1e-9:
            out[k, 0] = np.nan
            out[k, 1] = np.nan
        else:
            out[k, 0] = -my / fz
            out[k, 1] = mx / fz


@nb.njit(cache=True, nogil=True)
def reduced_outputs(M, h, J, W, frames, cols, y, bound, tau, qdd, cops):
    """A reduced-layout solution's outputs in one pass: Eq. 14's torques into ``tau``, ``qdd``
    (``y[:nv]``) and the soles' CoPs (:func:`sole_cops`) into ``cops``. Returns -1 when a
    torque is not finite, else how many torques exceed ``bound`` in magnitude."""
    nv = M.shape[0]
    eq14_torques(M, h, J, frames, cols, y, tau)
    for i in range(nv):
        qdd[i] = y[i]
    sole_cops(W, frames, cols, y, cops)
    beyond = 0
    for j in range(tau.shape[0]):
        x = tau[j]
        if not np.isfinite(x):
            return -1
        if abs(x) > bound[j]:
            beyond += 1
    return beyond


@nb.njit(cache=True, nogil=True)
def contact_rows(J, drift, vel, frames, D, B, b):
    """Eq. 2 with damping: ``J_c qdd + J̇_c v + D ⊙ J_c v`` (6 rows per contact)."""
    nv = J.shape[2]
    for k in range(frames.shape[0]):
        f = frames[k]
        for r in range(6):
            for col in range(nv):
                B[6 * k + r, col] = J[f, r, col]
            b[6 * k + r] = drift[f, r] + D[r] * vel[f, r]


@nb.njit(cache=True, nogil=True)
def sole_rows(local, W, frames, cols, A):
    """Rows ``local_k @ W_c`` on each contact's wrench (rows on the sole-frame wrench rotated to
    LWA), ``local`` (contacts, rows, 6) and ``W`` the stacked ``blockdiag(R^T, R^T)``."""
    rows = local.shape[1]
    for k in range(frames.shape[0]):
        f, c0 = frames[k], cols[k]
        for i in range(rows):
            for j in range(6):
                acc = 0.0
                for r in range(6):
                    acc += local[k, i, r] * W[f, r, j]
                A[rows * k + i, c0 + j] = acc


@nb.njit(cache=True, nogil=True)
def joint_acceleration_rows(q, v, q_min, q_max, horizon, a_abs, a):
    """``a = [-qdd_max; qdd_min]`` with ``qdd_lim = clip(2 (q_lim - q - v T) / T², ±a_abs)``."""
    na = q.shape[0]
    k = 2.0 / (horizon * horizon)
    for j in range(na):
        drift = q[j] + v[j] * horizon
        hi = min(max(k * (q_max[j] - drift), -a_abs[j]), a_abs[j])
        lo = min(max(k * (q_min[j] - drift), -a_abs[j]), a_abs[j])
        a[j] = -hi
        a[na + j] = lo


@nb.njit(cache=True, nogil=True)
def posture_reference(e, P, D, v_ref, v, a_ref, out):
    """``qdd_ref = P ⊙ e + D ⊙ (v_ref - v) + a_ref`` over the whole tangent space."""
    for i in range(e.shape[0]):
        out[i] = P[i] * e[i] + D[i] * (v_ref[i] - v[i]) + a_ref[i]


@nb.njit(cache=True, nogil=True)
def selected_rotated_rows(select, counts, W, frames, cols, B):
    """Per contact k the first ``counts[k]`` rows of ``select[k] @ W_c`` on its wrench columns,
    stacked (the force regulariser: weighted components of the sole-frame wrench)."""
    r0 = 0
    for k in range(frames.shape[0]):
        f, c0 = frames[k], cols[k]
        for i in range(counts[k]):
            for j in range(6):
                acc = 0.0
                for r in range(6):
                    acc += select[k, i, r] * W[f, r, j]
                B[r0 + i, c0 + j] = acc
        r0 += counts[k]


@nb.njit(cache=True, nogil=True)
def scale_selection(base, k, n, scale, keep, select):
    """``select[k, i] = base[k, i] * scale[keep[i]]`` for the first ``n`` rows: contact k's
    selection of the force regulariser with its per-component scales."""
    for i in range(n):
        f = scale[keep[i]]
        for j in range(base.shape[2]):
            select[k, i, j] = base[k, i, j] * f


@nb.njit(cache=True, nogil=True)
def internal_force_rows(weights, targets, W, frames, points, cols, B, b):
    """Rows ``U^T (R lambda - t)`` of :class:`hidyn.tasks.InternalForceRegularizer` into B
    (6 (k - 1), n) at each contact's wrench columns ``cols`` (other columns untouched) and b.

    ``R_j = diag(weights[j]) W[frames[j]]`` (the GRF regulariser's rows of contact j),
    ``t_j = weights[j] * targets[j]``; the internal forces are spanned, for j = 1..k-1, by
    ``lambda_j = e``, ``lambda_0 = -[[I, 0], [[p_j - p_0]x, I]] e``; ``U`` is an orthonormal
    basis of R times them (modified Gram-Schmidt, twice; a column left with less than 1e-9 of
    its norm is a direction R does not see and gives a zero row).
    """
    k = frames.shape[0]
    d = 6 * (k - 1)
    R = np.empty((k, 6, 6))
    for j in range(k):
        for r in range(6):
            for c in range(6):
                R[j, r, c] = weights[j, r] * W[frames[j], r, c]
    M = np.zeros((6 * k, d))
    T = np.empty((6, 6))
    for j in range(1, k):
        x = points[j, 0] - points[0, 0]
        y = points[j, 1] - points[0, 1]
        z = points[j, 2] - points[0, 2]
        for r in range(6):
            for c in range(6):
                T[r, c] = 1.0 if r == c else 0.0
        T[3, 1], T[3, 2] = -z, y
        T[4, 0], T[4, 2] = z, -x
        T[5, 0], T[5, 1] = -y, x
        c0 = 6 * (j - 1)
        for r in range(6):
            for c in range(6):
                acc = 0.0
                for m in range(6):
                    acc += R[0, r, m] * T[m, c]
                M[r, c0 + c] = -acc
                M[6 * j + r, c0 + c] = R[j, r, c]
    U = np.ascontiguousarray(M.T)  # row i: column i of M, orthonormalised in place
    L = 6 * k
    for c in range(d):
        norm0 = 0.0
        for t in range(L):
            norm0 += U[c, t] * U[c, t]
        norm0 = np.sqrt(norm0)
        for _ in range(2):
            for e in range(c):
                dot = 0.0
                for t in range(L):
                    dot += U[e, t] * U[c, t]
                for t in range(L):
                    U[c, t] -= dot * U[e, t]
        norm = 0.0
        for t in range(L):
            norm += U[c, t] * U[c, t]
        norm = np.sqrt(norm)
        if norm > 1e-9 * max(norm0, 1e-300):
            for t in range(L):
                U[c, t] /= norm
        else:
            for t in range(L):
                U[c, t] = 0.0
    for i in range(d):
        acc = 0.0
        for j in range(k):
            for r in range(6):
                acc -= U[i, 6 * j + r] * weights[j, r] * targets[j, r]
        b[i] = acc
    for j in range(k):
        for i in range(d):
            for c in range(6):
                acc = 0.0
                for r in range(6):
                    acc += U[i, 6 * j + r] * R[j, r, c]
                B[i, cols[j] + c] = acc


@nb.njit(cache=True, nogil=True)
def advance_integral(value, gain, error, dt, limit):
    """Clamped integral ``value = clip(value + gain * error * dt, ±limit)`` in place."""
    for i in range(value.shape[0]):
        value[i] = min(max(value[i] + gain[i] * error[i] * dt, -limit), limit)


@nb.njit(cache=True, nogil=True)
def _com_error_and_integral(com_des, com, I, integral, limit, dt):
    """``e = x_des - x_G`` (3,); the clamped integral advanced by one tick when any ``I`` is
    non-zero (:func:`advance_integral`)."""
    e = np.empty(3)
    for i in range(3):
        e[i] = com_des[i] - com[i]
    if I[0] != 0.0 or I[1] != 0.0 or I[2] != 0.0:
        advance_integral(integral, I, e, dt, limit)
    return e


@nb.njit(cache=True, nogil=True)
def integral_term(I, integral, i):
    """Component i of the integral action (0 when every gain is zero: the paper's PD)."""
    return integral[i] if (I[0] != 0.0 or I[1] != 0.0 or I[2] != 0.0) else 0.0


@nb.njit(cache=True, nogil=True)
def momentum_rate_reference(D, h_des, h, hdot_des, com_des, com, mass, P, I, integral, limit, dt,
                            out):
    """Eq. 17: ``ḣ_ref = [m (P ⊙ e + I ∫e); 0] + D ⊙ (h_des - h) + ḣ_des``, ``e = x_des - x_G``
    (the integral advanced by one tick)."""
    for i in range(6):
        out[i] = D[i] * (h_des[i] - h[i]) + hdot_des[i]
    e = _com_error_and_integral(com_des, com, I, integral, limit, dt)
    for i in range(3):
        out[i] += mass * (P[i] * e[i] + integral_term(I, integral, i))


@nb.njit(cache=True, nogil=True)
def com_acceleration_reference(acom_des, D, vcom_des, vcom, P, com_des, com, I, integral, limit,
                               dt, out):
    """``ẍ_ref = ẍ_des + D ⊙ (ẋ_des - ẋ_G) + P ⊙ e + I ∫e`` (integral advanced by one tick)."""
    e = _com_error_and_integral(com_des, com, I, integral, limit, dt)
    for i in range(3):
        out[i] = acom_des[i] + D[i] * (vcom_des[i] - vcom[i]) + P[i] * e[i]
        out[i] += integral_term(I, integral, i)


@nb.njit(cache=True, nogil=True)
def frame_rows(target_p, target_R, p, Rt, J_all, drift_all, vel_all, f, P, D, v_des, a_des, B,
               b):
    """The frame task's rows: ``B[:, :nv] = J_f``, ``b = J̇_f v - a_ref`` with ``a_ref = a_des
    + D ⊙ (v_des - V) + P ⊙ [p_des - p; log3(R_des R^T)]`` (``Rt`` is ``R^T``, C-ordered)."""
    M = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                acc += target_R[i, k] * Rt[k, j]
            M[i, j] = acc
    e = np.empty(6)
    for i in range(3):
        e[i] = target_p[i] - p[i]
    log3(M, e[3:])
    nv = J_all.shape[2]
    for r in range(6):
        for j in range(nv):
            B[r, j] = J_all[f, r, j]
        a_ref = a_des[r] + D[r] * (v_des[r] - vel_all[f, r]) + P[r] * e[r]
        b[r] = drift_all[f, r] - a_ref


@nb.njit(cache=True, nogil=True)
def com_rows(acom_des, D, vcom_des, vcom, P, com_des, com, I, integral, limit, dt, kinematic,
             Jcom, drift, mass, gravity, B, b):
    """The CoM task's rows with ``ẍ_ref`` of :func:`com_acceleration_reference`: kinematic,
    ``B[:, :nv] = J_com``, ``b = J̇_com v - ẍ_ref``; force (Eq. 19's linear rows, the contact
    columns constant), ``b = m (g - ẍ_ref)``."""
    xdd = np.empty(3)
    com_acceleration_reference(acom_des, D, vcom_des, vcom, P, com_des, com, I, integral, limit,
                               dt, xdd)
    if kinematic:
        nv = Jcom.shape[1]
        for i in range(3):
            for j in range(nv):
                B[i, j] = Jcom[i, j]
            b[i] = drift[i] - xdd[i]
    else:
        for i in range(3):
            b[i] = (gravity[i] - xdd[i]) * mass


@nb.njit(cache=True, nogil=True)
def kinematic_momentum_rows(D, h_des, h, hdot_des, com_des, com, mass, P, I, integral, limit,
                            dt, Ag, drift, r0, B, b):
    """Eq. 18 rows ``r0 : r0 + len(b)`` of ``H_G qdd + Ḣ_G v - ḣ_ref = 0`` with ``ḣ_ref`` of
    Eq. 17 (:func:`momentum_rate_reference`, the integral advanced by one tick): ``B[:, :nv]``
    and ``b``."""
    hdot = np.empty(6)
    momentum_rate_reference(D, h_des, h, hdot_des, com_des, com, mass, P, I, integral, limit,
                            dt, hdot)
    nv = Ag.shape[1]
    for i in range(b.shape[0]):
        r = r0 + i
        for j in range(nv):
            B[i, j] = Ag[r, j]
        b[i] = drift[r] - hdot[r]


@nb.njit(cache=True, nogil=True)
def posture_rows(e, P, D, v_ref, v, a_ref, r0, b):
    """``b = -qdd_ref[r0 : r0 + len(b)]`` with ``qdd_ref`` of :func:`posture_reference`."""
    for i in range(b.shape[0]):
        r = r0 + i
        b[i] = -(P[r] * e[r] + D[r] * (v_ref[r] - v[r]) + a_ref[r])


_WARM_S: float | None = None


@nb.njit(cache=True, nogil=True)
def weigh_rows(M, m, weight, out_M, out_m):
    """``out_M = diag(weight) M``, ``out_m = weight * m`` (the V/W of Eq. 5), row by row.

    Returns the first row holding NaN or inf, or -1 when every entry is finite.
    """
    rows, cols = M.shape
    bad = -1
    for i in range(rows):
        w = weight[i]
        acc = w * m[i]
        out_m[i] = acc
        for j in range(cols):
            x = w * M[i, j]
            out_M[i, j] = x
            acc += x
        if bad < 0 and not np.isfinite(acc):
            bad = i
    return bad


def warm_up_inputs(nv: int) -> tuple:
    """``(M, h, J, drift, vel, frames, cols)`` of one contact on an ``nv``-DoF model: small
    arrays of the types the control loop passes, to load (or compile) the kernels with."""
    return (np.eye(nv), np.zeros(nv), np.zeros((1, 6, nv)), np.zeros((1, 6)), np.zeros((1, 6)),
            np.zeros(1, dtype=np.int64), np.full(1, nv, dtype=np.int64))


def warm_up() -> float:
    """Compile (first time on a machine) or load every kernel; returns the seconds it took in
    this process (0 after the first call)."""
    global _WARM_S
    if _WARM_S is not None:
        return 0.0
    start = time.perf_counter()
    nv, na = 8, 2
    M, h, J, drift, vel, frames, cols = warm_up_inputs(nv)
    B, b = np.zeros((6, nv + 6)), np.zeros(6)
    newton_euler_rows(M, h, J, frames, cols, B, b)
    A, a = np.zeros((2 * na, nv + 6)), np.zeros(2 * na)
    torque_limit_rows(M, h, J, frames, cols, np.array([0, 1, 0, 1], dtype=np.int64), 2,
                      np.zeros(4), A, a)
    contact_rows(J, drift, vel, frames, np.zeros(6), B, b)
    eq14_torques(M, h, J, frames, cols, np.zeros(nv + 6), np.zeros(na))
    sole_cops(np.zeros((1, 6, 6)), frames, cols, np.zeros(nv + 6), np.zeros((frames.shape[0], 2)))
    reduced_outputs(M, h, J, np.zeros((1, 6, 6)), frames, cols, np.zeros(nv + 6), np.ones(na),
                    np.zeros(na), np.zeros(nv), np.zeros((1, 2)))
    sole_rows(np.zeros((1, 4, 6)), np.zeros((1, 6, 6)), frames, cols, A)
    joint_acceleration_rows(np.zeros(na), np.zeros(na), -np.ones(na), np.ones(na), 0.1,
                            np.ones(na), a)
    advance_integral(np.zeros(3), np.ones(3), np.zeros(3), 1e-3, 1.0)
    internal_force_rows(np.ones((2, 6)), np.zeros((2, 6)), np.zeros((2, 6, 6)),
                        np.array([0, 1], dtype=np.int64), np.zeros((2, 3)),
                        np.array([0, 6], dtype=np.int64), np.zeros((6, 12)), np.zeros(6))
    posture_reference(np.zeros(nv), np.ones(nv), np.ones(nv), np.zeros(nv), np.zeros(nv),
                      np.zeros(nv), np.zeros(nv))
    selected_rotated_rows(np.zeros((1, 6, 6)), np.full(1, 6, dtype=np.int64), np.zeros((1, 6, 6)),
                          frames, cols, np.zeros((6, nv + 6)))
    scale_selection(np.zeros((1, 6, 6)), 0, 6, np.ones(6), np.arange(6), np.zeros((1, 6, 6)))
    three, six = np.zeros(3), np.zeros(6)
    momentum_rate_reference(six, six, six, six, three, three, 1.0, three, three, np.zeros(3), 1.0,
                            1e-3, np.zeros(6))
    kinematic_momentum_rows(six, six, six, six, three, three, 1.0, three, three, np.zeros(3), 1.0,
                            1e-3, np.zeros((6, nv)), six, 0, np.zeros((6, nv + 6)), np.zeros(6))
    posture_rows(np.zeros(nv), np.ones(nv), np.ones(nv), np.zeros(nv), np.zeros(nv),
                 np.zeros(nv), 0, np.zeros(nv))
    com_acceleration_reference(three, three, three, three, three, three, three, three,
                               np.zeros(3), 1.0, 1e-3, np.zeros(3))
    weigh_rows(A, a, np.ones(a.shape[0]), np.empty_like(A), np.empty_like(a))
    _WARM_S = time.perf_counter() - start
    return _WARM_S
