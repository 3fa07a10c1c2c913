"""Compiled per-tick steps of the designed momentum feedback (:mod:`hidyn.controller.balance`).

The laws' tick is a few dozen floating-point operations on a handful of vectors; in Python it
cost more than the cascade itself. These kernels do the same operations in the same order on
plain floats: :func:`support_box` (the active soles' corners, less the margins),
:func:`designed_demand` (the law, the CoP limits of :meth:`DesignedMomentumTask._limit`, and
the regulariser's row scales of ``centre_cops``). The plain-Python reference of the same
arithmetic is :mod:`hidyn.testing.balance_reference`, which the tests compare to these to a
few ulps. Compiled once per machine (``cache=True``) and loaded at the task's construction.

Array conventions: ``rotations`` / ``positions`` are tuples of every sole's world rotation
``(3, 3)`` and position ``(3,)`` [m] (views of the robot state, in the task's sole order);
``sizes`` ``(n, 2)`` their (length, width) [m]; ``active`` the indices of the active soles
into those, in the layout's order, of which the first ``count`` are used.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

__all__ = ["LAW_DCM", "LAW_LQR", "PARAMS", "axis_lqr_gain", "design_params", "designed_demand",
           "limit_cop", "support_box", "warm_up"]

#: the law codes of :func:`designed_demand`
LAW_LQR, LAW_DCM = 0, 1
#: the entries of :func:`designed_demand`'s ``params``, in order
PARAMS = ("dcm_gain", "angular_damping", "octagon", "corner_cut", "max_angular_rate",
          "hip_strategy", "max_angular_momentum", "saturated_angular_damping",
          "min_load_share", "min_normal_force")


def design_params(design) -> tuple[np.ndarray, np.ndarray, int]:
    """``(margins (4,), params (len(PARAMS),), law code)`` of a
    :class:`~hidyn.controller.balance.BalanceDesign`, as the kernels read them."""
    d = design
    side = d.cop_margin if d.side_margin is None else d.side_margin
    margins = np.array([d.cop_margin, d.toe_margin, side, d.cop_margin_fraction])
    params = np.array([getattr(d, name) if name != "octagon" else d.cop_region == "octagon"
                       for name in PARAMS], dtype=float)
    return margins, params, LAW_LQR if d.law == "lqr" else LAW_DCM


@nb.njit(cache=True, nogil=True)
def support_box(rotations, positions, sizes, active, count, margins, out):
    """``out[:5] = (lo_x, lo_y, hi_x, hi_y, sole height)`` [m]: the box of the active soles'
    corners in world axes, each edge less its margin (``margins = (cop_margin, toe_margin,
    side_margin, cop_margin_fraction)``: the heel edge keeps ``cop_margin``, the +x edge
    ``toe_margin``, the +-y edges ``side_margin``, each at most the fraction of the half-
    extent along its axis); the height is the soles' mean. ``count`` must be >= 1."""
    xmin = ymin = math.inf
    xmax = ymax = -math.inf
    height = 0.0
    for i in range(count):
        s = active[i]
        R, p = rotations[s], positions[s]
        hx, hy = 0.5 * sizes[s, 0], 0.5 * sizes[s, 1]
        for j in range(4):
            ox = hx if j < 2 else -hx
            oy = hy if j % 2 == 0 else -hy
            x = R[0, 0] * ox + R[0, 1] * oy + p[0]
            y = R[1, 0] * ox + R[1, 1] * oy + p[1]
            xmin, xmax = min(xmin, x), max(xmax, x)
            ymin, ymax = min(ymin, y), max(ymax, y)
        height += p[2]
    fraction = margins[3] * 0.5
    cap_x, cap_y = fraction * (xmax - xmin), fraction * (ymax - ymin)
    side = margins[2]
    lo_x, lo_y = xmin + min(margins[0], cap_x), ymin + min(side, cap_y)
    hi_x, hi_y = xmax - min(margins[1], cap_x), ymax - min(side, cap_y)
    mid_x, mid_y = 0.5 * (lo_x + hi_x), 0.5 * (lo_y + hi_y)
    out[0], out[1] = min(lo_x, mid_x), min(lo_y, mid_y)
    out[2], out[3] = max(hi_x, mid_x), max(hi_y, mid_y)
    out[4] = height / count


@nb.njit(cache=True, nogil=True)
def designed_demand(box, z, com, h, com_des, h_des, hdot_des, integral, K, law, params, mass,
                    g, hdot, cop, positions, sizes, active, count, scales):
    """The designed rows of ``ḣ_ref`` (module doc of :mod:`~hidyn.controller.balance`):
    writes ``hdot[0, 1, 3, 4]`` [N, N m] and the implied CoP ``cop[:2]`` [m] and returns
    whether it saturated. ``K`` ``(2, 2, 3)``: per axis ``[a, tau] = -K [e, v, l]`` ("lqr");
    ``z`` [m] the CoM height over the soles; ``integral`` the base task's (3,) [m/s^2].

    With two active soles and ``scales`` of shape ``(2, 6)``, also writes the regulariser's row
    scales of ``centre_cops`` for ``active[0]`` and ``active[1]`` (``hdot[2]`` is the vertical
    demand, from the PD); a ``scales`` of another shape is left alone."""
    e0, e1 = com[0] - com_des[0], com[1] - com_des[1]
    v0, v1 = (h[0] - h_des[0]) / mass, (h[1] - h_des[1]) / mass
    l0, l1 = h[4] - h_des[4], -(h[3] - h_des[3])
    if law == LAW_LQR:
        a0 = -(K[0, 0, 0] * e0 + K[0, 0, 1] * v0 + K[0, 0, 2] * l0)
        t0 = -(K[0, 1, 0] * e0 + K[0, 1, 1] * v0 + K[0, 1, 2] * l0)
        a1 = -(K[1, 0, 0] * e1 + K[1, 0, 1] * v1 + K[1, 0, 2] * l1)
        t1 = -(K[1, 1, 0] * e1 + K[1, 1, 1] * v1 + K[1, 1, 2] * l1)
    else:
        omega = math.sqrt(g / z)
        k = params[0]
        a0 = -k * omega * e0 - (omega + k) * v0
        a1 = -k * omega * e1 - (omega + k) * v1
        t0, t1 = -params[1] * l0, -params[1] * l1
    a0 = a0 + hdot_des[0] / mass + integral[0]
    a1 = a1 + hdot_des[1] / mass + integral[1]
    a = np.array([a0, a1])
    tau = np.array([t0, t1])
    p = np.empty(2)
    saturated = limit_cop(a, tau, np.array([l0, l1]), com[:2], z, mass, g, box[:2], box[2:4],
                          params, p)
    hdot[0], hdot[1] = mass * a[0], mass * a[1]
    hdot[4] = tau[0] + hdot_des[4]
    hdot[3] = -tau[1] + hdot_des[3]
    cop[0], cop[1] = p[0], p[1]
    if count == 2 and scales.shape[0] == 2 and scales.shape[1] == 6:
        _centre_cop_scales(p, hdot[2] + mass * g, positions, sizes, active, params, scales)
    return saturated


@nb.njit(cache=True, nogil=True)
def limit_cop(a, tau, l, xy, z, mass, g, lo, hi, params, cop):
    """Keep the CoP that ``(a, tau)`` (2,) imply [m/s^2, N m] inside ``[lo, hi]`` (2,) [m]
    (the octagon when ``params`` says so): the CoP on the edge, the rest of the demand to
    ``tau`` (the hip strategy, bounded by ``max_angular_rate``, none once ``|l|`` reaches
    ``max_angular_momentum`` in the same sense; without it ``tau = -k l``, bounded), what
    ``tau`` cannot take removed from ``a``. Writes ``a``, ``tau`` and ``cop``; returns whether
    the CoP was limited. ``l`` (2,): the angular momentum paired with each axis [N m s]."""
    c = np.empty(2)
    for i in range(2):
        cop[i] = xy[i] - (z * a[i] + tau[i] / mass) / g
        c[i] = min(max(cop[i], lo[i]), hi[i])
    if params[2] != 0.0:
        m0, m1 = 0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])
        h0, h1 = max(0.5 * (hi[0] - lo[0]), 1e-6), max(0.5 * (hi[1] - lo[1]), 1e-6)
        size = (abs(c[0] - m0) / h0 + abs(c[1] - m1) / h1) / params[3]
        if size > 1.0:
            c[0], c[1] = m0 + (c[0] - m0) / size, m1 + (c[1] - m1) / size
    hit0, hit1 = abs(c[0] - cop[0]) > 1e-12, abs(c[1] - cop[1]) > 1e-12
    if not (hit0 or hit1):
        return False
    rate = params[4]
    for i in range(2):
        if not (hit0 if i == 0 else hit1):
            continue
        if params[5] != 0.0:
            hip = min(max(mass * (g * (xy[i] - c[i]) - z * a[i]), -rate), rate)
            full = abs(l[i]) >= params[6] and hip * l[i] > 0
            tau[i] = 0.0 if full else hip
        else:
            tau[i] = min(max(-params[7] * l[i], -rate), rate)
    for i in range(2):
        a[i] = (g * (xy[i] - c[i]) - tau[i] / mass) / z
        cop[i] = c[i]
    return True


@nb.njit(cache=True, nogil=True)
def _centre_cop_scales(cop, normal_force, positions, sizes, active, params, scales):
    """The two soles' regulariser row scales of ``centre_cops``
    (:meth:`DesignedMomentumTask._scale_regularizer`)."""
    p0, p1 = positions[active[0]], positions[active[1]]
    sx, sy = p0[0] - p1[0], p0[1] - p1[1]
    share = (((cop[0] - p1[0]) * sx + (cop[1] - p1[1]) * sy) / max(sx * sx + sy * sy, 1e-12))
    share = min(max(share, params[8]), 1.0 - params[8])
    fz = abs(normal_force)
    floor = max(params[9], 0.02 * fz, 1.0)
    reference = 0.5 * fz if fz > 0.0 else 1.0
    for k in range(2):
        load = share * fz if k == 0 else (1.0 - share) * fz
        length, width = sizes[active[k], 0], sizes[active[k], 1]
        t = max(reference / max(load, floor), 1e-12)  # > 0 even for a vanishing load
        half_diagonal = 0.5 * (length * length + width * width) ** 0.5
        scales[k, 0] = scales[k, 1] = scales[k, 2] = scales[k, 4] = t
        scales[k, 3] = t * length / max(width, 1e-6)
        scales[k, 5] = t * 0.5 * length / max(half_diagonal, 1e-6)


@nb.njit(cache=True, nogil=True)
def _solve_in_place(L, x):
    """``x <- L^-1 x`` by Gaussian elimination with partial pivoting (``L`` is overwritten)."""
    n = x.shape[0]
    for c in range(n):
        p = c
        for r in range(c + 1, n):
            if abs(L[r, c]) > abs(L[p, c]):
                p = r
        if p != c:
            for j in range(n):
                L[c, j], L[p, j] = L[p, j], L[c, j]
            x[c], x[p] = x[p], x[c]
        for r in range(c + 1, n):
            f = L[r, c] / L[c, c]
            for j in range(c, n):
                L[r, j] -= f * L[c, j]
            x[r] -= f * x[c]
    for c in range(n - 1, -1, -1):
        s = x[c]
        for j in range(c + 1, n):
            s -= L[c, j] * x[j]
        x[c] = s / L[c, c]


@nb.njit(cache=True, nogil=True)
def axis_lqr_gain(Q, R, N, max_iterations=60):
    """The LQR gain ``K`` (2, 3) of one horizontal axis (``e' = v, v' = a, l' = tau``; inputs
    ``u = [a, tau]``) for the cost ``x'Qx + u'Ru + 2 x'Nu`` (``Q`` (3, 3), ``R`` (2, 2), ``N``
    (3, 2)): Newton-Kleinman iterations (each a 9 x 9 Lyapunov solve) from a fixed stabilising
    gain. The model's ``A - B K`` does not depend on the cost, so every iterate stabilises it
    and the iteration converges (quadratically, about ten iterations) whatever the support:
    microseconds, where a Schur-based Riccati solve costs milliseconds in the tick."""
    det = R[0, 0] * R[1, 1] - R[0, 1] * R[1, 0]
    Ri = np.array([[R[1, 1], -R[0, 1]], [-R[1, 0], R[0, 0]]]) / det
    G = np.zeros((2, 3))
    K = np.zeros((2, 3))
    K[0, 0], K[0, 1], K[1, 2] = 1.0, 2.0, 1.0  # e'' = -e - 2 e', l' = -l: stable
    Ac = np.zeros((3, 3))
    Qk = np.zeros((3, 3))
    L = np.zeros((9, 9))
    x = np.zeros(9)
    for _ in range(max_iterations):
        # A - B K with A = [[0, 1, 0], 0, 0], B = [[0, 0], [1, 0], [0, 1]]
        Ac[:] = 0.0
        Ac[0, 1] = 1.0
        Ac[1, :] = -K[0, :]
        Ac[2, :] = -K[1, :]
        # Qk = Q - N K - K' N' + K' R K
        for i in range(3):
            for j in range(3):
                q = Q[i, j]
                for u in range(2):
                    q -= N[i, u] * K[u, j] + K[u, i] * N[j, u]
                    for w in range(2):
                        q += K[u, i] * R[u, w] * K[w, j]
                Qk[i, j] = q
        # Ac' P + P Ac = -Qk, P[i, j] at 3 i + j: sum_k Ac[k, i] P[k, j] + P[i, k] Ac[k, j]
        L[:] = 0.0
        for i in range(3):
            for j in range(3):
                for k in range(3):
                    L[3 * i + j, 3 * k + j] += Ac[k, i]
                    L[3 * i + j, 3 * i + k] += Ac[k, j]
                x[3 * i + j] = -Qk[i, j]
        _solve_in_place(L, x)
        # K = R^-1 (B' P + N'), B' P = rows 1 and 2 of P (symmetrised)
        change = 0.0
        for j in range(3):
            g0 = 0.5 * (x[3 + j] + x[3 * j + 1]) + N[j, 0]
            g1 = 0.5 * (x[6 + j] + x[3 * j + 2]) + N[j, 1]
            k0, k1 = Ri[0, 0] * g0 + Ri[0, 1] * g1, Ri[1, 0] * g0 + Ri[1, 1] * g1
            change = max(change, abs(k0 - K[0, j]), abs(k1 - K[1, j]))
            G[0, j], G[1, j] = k0, k1
        K[:] = G
        if change <= 1e-14 * max(1.0, np.abs(K).max()):
            break
    return K


def _read_only(x: np.ndarray) -> np.ndarray:
    x.flags.writeable = False
    return x


_WARM: set[int] = set()


def warm_up(soles: int) -> None:
    """Compile (first time on a machine) or load the kernels for ``soles`` soles, with the
    array types the task passes (the state's read-only views: rotations column-major)."""
    if soles in _WARM or soles < 1:
        return
    rotations = tuple(_read_only(np.asfortranarray(np.eye(3))) for _ in range(soles))
    positions = tuple(_read_only(np.zeros(3)) for _ in range(soles))
    sizes = np.full((soles, 2), 0.1)
    active = np.zeros(2, dtype=np.int64)
    box, three, six = np.zeros(5), np.zeros(3), np.zeros(6)
    support_box(rotations, positions, sizes, active, 1, np.zeros(4), box)
    axis_lqr_gain(np.eye(3), np.eye(2), np.zeros((3, 2)))
    limit_cop(np.zeros(2), np.zeros(2), np.zeros(2), three[:2], 1.0, 1.0, 9.81, three[:2],
              three[:2], np.zeros(len(PARAMS)), np.zeros(2))
    for scales in (np.ones((2, 6)), np.ones((0, 6))):
        designed_demand(box, 1.0, three, six, three, six, six, three, np.zeros((2, 2, 3)),
                        LAW_LQR, np.zeros(len(PARAMS)), 1.0, 9.81, six, np.zeros(2), positions,
                        sizes, active, 1, scales)
    _WARM.add(soles)
