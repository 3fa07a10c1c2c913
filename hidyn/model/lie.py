"""Compiled (numba) rotation and rigid-motion maps with Pinocchio's formulas: the quaternion and
rotation-matrix conversions of Eigen, ``exp3`` and ``log3`` (the estimators of
:mod:`hidyn.sim.estimation`), and the configuration difference of a free-flyer robot whose other
joints each have one coordinate (``pin.difference``; the posture task's error, Tables I-IV).

Each function repeats the branches and formulas of the Pinocchio source it names
(``pinocchio/src/spatial/log.hxx``, ``explog.hxx``, ``explog-quaternion.hxx``,
``multibody/liegroup/special-euclidean.hxx``), so results agree with Pinocchio's to round-off
(``tests/test_lie.py``). Compiled once per machine (``cache=True``) and loaded by the warm-ups
of the modules that use them, never inside the control loop.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

__all__ = ["exp3", "free_flyer_difference", "log3", "matrix_to_quat", "quat_to_matrix",
           "quaternion_log3"]

_PREC2 = float(np.finfo(float).eps ** (1.0 / 3.0))
_PREC3 = float(np.finfo(float).eps ** (1.0 / 4.0))
_EPS = float(np.finfo(float).eps)


@nb.njit(cache=True, nogil=True)
def quat_to_matrix(x, y, z, w, out):
    """Eigen's ``Quaternion(w, x, y, z).toRotationMatrix()`` (what ``pin.Quaternion`` gives) of a
    unit quaternion, into the 3x3 ``out``."""
    tx, ty, tz = 2.0 * x, 2.0 * y, 2.0 * z
    twx, twy, twz = tx * w, ty * w, tz * w
    txx, txy, txz = tx * x, ty * x, tz * x
    tyy, tyz, tzz = ty * y, tz * y, tz * z
    out[0, 0] = 1.0 - (tyy + tzz)
    out[0, 1] = txy - twz
    out[0, 2] = txz + twy
    out[1, 0] = txy + twz
    out[1, 1] = 1.0 - (txx + tzz)
    out[1, 2] = tyz - twx
    out[2, 0] = txz - twy
    out[2, 1] = tyz + twx
    out[2, 2] = 1.0 - (txx + tyy)


@nb.njit(cache=True, nogil=True)
def matrix_to_quat(R, out):
    """Eigen's ``Quaternion(R)`` as (x, y, z, w) into ``out`` (``pin.Quaternion(R).coeffs()``)."""
    t = R[0, 0] + R[1, 1] + R[2, 2]
    if t > 0.0:
        t = math.sqrt(t + 1.0)
        out[3] = 0.5 * t
        t = 0.5 / t
        out[0] = (R[2, 1] - R[1, 2]) * t
        out[1] = (R[0, 2] - R[2, 0]) * t
        out[2] = (R[1, 0] - R[0, 1]) * t
    else:
        i = 0
        if R[1, 1] > R[0, 0]:
            i = 1
        if R[2, 2] > R[i, i]:
            i = 2
        j = (i + 1) % 3
        k = (j + 1) % 3
        t = math.sqrt(R[i, i] - R[j, j] - R[k, k] + 1.0)
        out[i] = 0.5 * t
        t = 0.5 / t
        out[3] = (R[k, j] - R[j, k]) * t
        out[j] = (R[j, i] + R[i, j]) * t
        out[k] = (R[k, i] + R[i, k]) * t


@nb.njit(cache=True, nogil=True)
def exp3(v0, v1, v2, out):
    """Pinocchio's ``exp3`` (``pinocchio/src/spatial/explog.hxx``, the same branches and
    formulas) of the rotation vector (v0, v1, v2) into the 3x3 ``out``."""
    t2 = (v0 * v0 + v1 * v1 + v2 * v2) + _EPS * _EPS
    t = math.sqrt(t2)
    st, ct = math.sin(t), math.cos(t)
    if t > _PREC3:
        a_vxvx, a_vx = (1.0 - ct) / t2, st / t
    else:
        a_vxvx, a_vx = 0.5 - t2 / 24.0, 1.0 - t2 / 6.0
        ct = 1.0 - t2 / 2.0
    v = (v0, v1, v2)
    for r in range(3):
        for c in range(3):
            out[r, c] = a_vxvx * v[r] * v[c]
    out[0, 1] -= a_vx * v2
    out[1, 0] += a_vx * v2
    out[0, 2] += a_vx * v1
    out[2, 0] -= a_vx * v1
    out[1, 2] -= a_vx * v0
    out[2, 1] += a_vx * v0
    for r in range(3):
        out[r, r] += ct


@nb.njit(cache=True, nogil=True)
def _theta_axis(i0, val, R, axis):
    """Pinocchio's ``internal::compute_theta_axis<i0>``; returns the angle, writes the axis."""
    i1, i2 = (i0 + 1) % 3, (i0 + 2) % 3
    s = math.sqrt(val + _EPS + _EPS * _EPS) * (1.0 if R[i2, i1] >= R[i1, i2] else -1.0)
    axis[i0] = s / 2.0
    axis[i1] = 1.0 / (2.0 * s) * (R[i1, i0] + R[i0, i1])
    axis[i2] = 1.0 / (2.0 * s) * (R[i2, i0] + R[i0, i2])
    w = 1.0 / (2.0 * s) * (R[i2, i1] - R[i1, i2])
    norm = math.sqrt(axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2])
    angle = 2.0 * math.atan2(norm, w)
    for k in range(3):
        axis[k] /= norm
    return angle


@nb.njit(cache=True, nogil=True)
def log3(R, out):
    """Pinocchio's ``log3`` (``log3_impl`` of ``pinocchio/src/spatial/log.hxx``: the matrix
    renormalised, the same branches near 0 and pi) of the 3x3 rotation ``R`` into ``out``."""
    Rn = np.empty((3, 3))
    n0 = math.sqrt(R[0, 0] * R[0, 0] + R[1, 0] * R[1, 0] + R[2, 0] * R[2, 0])
    n1 = math.sqrt(R[0, 1] * R[0, 1] + R[1, 1] * R[1, 1] + R[2, 1] * R[2, 1])
    for r in range(3):
        Rn[r, 0] = R[r, 0] / n0
        Rn[r, 1] = R[r, 1] / n1
    # col2 = col0 x col1, then col0 = col1 x col2
    Rn[0, 2] = Rn[1, 0] * Rn[2, 1] - Rn[2, 0] * Rn[1, 1]
    Rn[1, 2] = Rn[2, 0] * Rn[0, 1] - Rn[0, 0] * Rn[2, 1]
    Rn[2, 2] = Rn[0, 0] * Rn[1, 1] - Rn[1, 0] * Rn[0, 1]
    c0 = Rn[1, 1] * Rn[2, 2] - Rn[2, 1] * Rn[1, 2]
    c1 = Rn[2, 1] * Rn[0, 2] - Rn[0, 1] * Rn[2, 2]
    c2 = Rn[0, 1] * Rn[1, 2] - Rn[1, 1] * Rn[0, 2]
    Rn[0, 0], Rn[1, 0], Rn[2, 0] = c0, c1, c2
    tr = Rn[0, 0] + Rn[1, 1] + Rn[2, 2]
    cos_value = (tr - 1.0) / 2.0
    prec = _PREC2
    if cos_value >= -1.0 + prec:
        acos_expansion = math.sqrt(2.0 * (1.0 - cos_value) + _EPS * _EPS)
        if tr <= 3.0 - prec:
            theta = math.acos(cos_value) if tr >= -1.0 + prec else math.pi - acos_expansion
        else:
            theta = acos_expansion
        a0 = 0.5 * (Rn[2, 1] - Rn[1, 2])
        a1 = 0.5 * (Rn[0, 2] - Rn[2, 0])
        a2 = 0.5 * (Rn[1, 0] - Rn[0, 1])
        if theta >= prec:
            t = theta / math.sin(theta)
        else:
            n2 = a0 * a0 + a1 * a1 + a2 * a2
            t = 1.0 + n2 / 6.0 + n2 * n2 * 3.0 / 40.0
        out[0], out[1], out[2] = t * a0, t * a1, t * a2
        return
    val = np.empty(3)
    for k in range(3):
        val[k] = 2.0 * Rn[k, k] - tr + 1.0
    i0 = (0 if val[0] >= val[2] else 2) if val[0] >= val[1] else (1 if val[1] >= val[2] else 2)
    axis = np.empty(3)
    theta = _theta_axis(i0, val[i0], Rn, axis)
    for k in range(3):
        out[k] = theta * axis[k]


@nb.njit(cache=True, nogil=True)
def quaternion_log3(x, y, z, w, out):
    """Pinocchio's ``quaternion::log3`` of the unit quaternion (x, y, z, w) into ``out``;
    returns the angle ``theta`` in [0, pi]."""
    norm_squared = x * x + y * y + z * z
    norm = math.sqrt(norm_squared + _EPS * _EPS)
    pos_neg = 1.0 if w >= 0.0 else -1.0
    wp = pos_neg * w
    theta_2 = math.atan2(norm, wp)
    y_x = norm / wp
    y_x_sq = norm_squared / (wp * wp)
    if norm_squared < _PREC2:
        theta = 2.0 * (1.0 - y_x_sq / 3.0) * y_x
    else:
        theta = 2.0 * theta_2
    th2_2 = theta * theta / 4.0
    if norm_squared < _PREC2:
        inv_sinc = 2.0 * (1.0 + th2_2 / 6.0 + 7.0 / 360.0 * th2_2 * th2_2)
    else:
        inv_sinc = theta / math.sin(theta_2)
    out[0] = inv_sinc * (pos_neg * x)
    out[1] = inv_sinc * (pos_neg * y)
    out[2] = inv_sinc * (pos_neg * z)
    return theta


@nb.njit(cache=True, nogil=True, inline="always")
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@nb.njit(cache=True, nogil=True)
def free_flyer_difference(q0, q1, out):
    """``pin.difference(model, q0, q1)`` for a model whose root is a free flyer and whose other
    joints each have one coordinate (``nq = nv + 1``): the base part is Pinocchio's
    ``log6(quat0^* quat1, quat0^* (p1 - p0))`` (the SE(3) difference, LOCAL frame of ``q0``),
    the joints' ``q1 - q0``. Quaternions are (x, y, z, w), as in Pinocchio's q."""
    x0, y0, z0, w0 = q0[3], q0[4], q0[5], q0[6]
    x1, y1, z1, w1 = q1[3], q1[4], q1[5], q1[6]
    d0, d1, d2 = q1[0] - q0[0], q1[1] - q0[1], q1[2] - q0[2]
    # dv = conj(quat0) * dv_pre (Eigen's _transformVector: v + w uv + vec x uv, uv = 2 vec x v)
    cx, cy, cz = -x0, -y0, -z0
    u0, u1, u2 = _cross(cx, cy, cz, d0, d1, d2)
    u0, u1, u2 = u0 + u0, u1 + u1, u2 + u2
    t0, t1, t2 = _cross(cx, cy, cz, u0, u1, u2)
    v0 = d0 + w0 * u0 + t0
    v1 = d1 + w0 * u1 + t1
    v2 = d2 + w0 * u2 + t2
    # quat = conj(quat0) * quat1 (Hamilton product)
    qw = w0 * w1 - (cx * x1 + cy * y1 + cz * z1)
    e0, e1, e2 = _cross(cx, cy, cz, x1, y1, z1)
    qx = w0 * x1 + w1 * cx + e0
    qy = w0 * y1 + w1 * cy + e1
    qz = w0 * z1 + w1 * cz + e2
    w = np.empty(3)
    theta = quaternion_log3(qx, qy, qz, qw, w)
    t2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    pos_neg = 1.0 if qw >= 0.0 else -1.0
    ct_2 = pos_neg * qw
    st_2 = math.sqrt(qx * qx + qy * qy + qz * qz + _EPS * _EPS)
    cot_th_2 = ct_2 / st_2
    th_2_squared = t2 / 4.0
    if theta <= _PREC3:
        beta = (1.0 / 3.0 - th_2_squared / 45.0) / 4.0
    else:
        beta = 1.0 / t2 - cot_th_2 * 0.5 / theta
    a0, a1, a2 = _cross(w[0], w[1], w[2], v0, v1, v2)
    b0, b1, b2 = _cross(w[0], w[1], w[2], a0, a1, a2)
    out[0] = v0 - 0.5 * a0 + beta * b0
    out[1] = v1 - 0.5 * a1 + beta * b1
    out[2] = v2 - 0.5 * a2 + beta * b2
    out[3], out[4], out[5] = w[0], w[1], w[2]
    for j in range(7, q0.shape[0]):
        out[j - 1] = q1[j] - q0[j]
