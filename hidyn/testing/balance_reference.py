"""Plain-Python reference of the designed momentum feedback's tick, for the tests.

The same arithmetic as :mod:`hidyn.controller.balance_kernels` (the support box, the law, the
CoP limits and the ``centre_cops`` row scales of :class:`~hidyn.controller.balance.
DesignedMomentumTask`), written with numpy arrays and the design's own fields, as the task
computed it before it was compiled. The tests compare the two to a few ulps.
"""

from __future__ import annotations

import math

import numpy as np


def support_box(placements, sizes, design) -> tuple[np.ndarray, np.ndarray, float]:
    """(lower (2,), upper (2,), mean height) [m] of the soles ``placements`` (a list of
    ``(R (3, 3), p (3,))``) with ``sizes`` ``[(length, width)]`` [m], less ``design``'s
    margins."""
    xmin = ymin = math.inf
    xmax = ymax = -math.inf
    heights = []
    for (R, p), (length, width) in zip(placements, sizes):
        hx, hy = 0.5 * length, 0.5 * width
        offsets = np.array([[hx, hx, -hx, -hx], [hy, -hy, hy, -hy], [0.0, 0.0, 0.0, 0.0]])
        xs, ys, _z = (R @ offsets + p[:, None]).tolist()
        xmin, xmax = min(xmin, *xs), max(xmax, *xs)
        ymin, ymax = min(ymin, *ys), max(ymax, *ys)
        heights.append(float(p[2]))
    fraction = design.cop_margin_fraction * 0.5
    cap_x, cap_y = fraction * (xmax - xmin), fraction * (ymax - ymin)
    side = design.cop_margin if design.side_margin is None else design.side_margin
    lo_x, lo_y = xmin + min(design.cop_margin, cap_x), ymin + min(side, cap_y)
    hi_x, hi_y = xmax - min(design.toe_margin, cap_x), ymax - min(side, cap_y)
    mid_x, mid_y = 0.5 * (lo_x + hi_x), 0.5 * (lo_y + hi_y)
    return (np.array([min(lo_x, mid_x), min(lo_y, mid_y)]),
            np.array([max(hi_x, mid_x), max(hi_y, mid_y)]), sum(heights) / len(heights))


def limit_cop(d, a, tau, l, xy, z, m, g, lo, hi):
    """Keep the CoP that ``(a, tau)`` implies in the box (or octagon) ``[lo, hi]``: the edge
    CoP, the rest to tau, then to a. Returns ``(a, tau, cop, saturated)``."""
    cop = xy - (z * a + tau / m) / g
    clipped = np.minimum(np.maximum(cop, lo), hi)
    if d.cop_region == "octagon":
        mid, half = 0.5 * (lo + hi), np.maximum(0.5 * (hi - lo), 1e-6)
        size = float(np.sum(np.abs(clipped - mid) / half)) / d.corner_cut
        if size > 1.0:
            clipped = mid + (clipped - mid) / size
    hit = np.abs(clipped - cop) > 1e-12
    if not hit.any():
        return a, tau, cop, False
    tau = tau.copy()
    for k in np.flatnonzero(hit):
        rate = d.max_angular_rate
        if d.hip_strategy:
            hip = float(np.clip(m * (g * (xy[k] - clipped[k]) - z * a[k]), -rate, rate))
            full = abs(l[k]) >= d.max_angular_momentum and hip * l[k] > 0
            tau[k] = 0.0 if full else hip
        else:
            tau[k] = float(np.clip(-d.saturated_angular_damping * l[k], -rate, rate))
    return (g * (xy - clipped) - tau / m) / z, tau, clipped, True


def designed_demand(d, K, mass, g, com, h, com_des, h_des, hdot_des, integral, hdot_pd, box):
    """``(hdot (6,), cop (2,), saturated)``: ``hdot_pd`` (the PD of Eq. 17) with the designed
    horizontal rows, for the box ``(lo, hi, height)`` and LQR gains ``K`` (per axis (2, 3))."""
    lo, hi, height = box
    z = max(float(com[2]) - height, 0.05)
    e = com[:2] - com_des[:2]
    v = (h[:2] - h_des[:2]) / mass
    l = np.array([h[4] - h_des[4], -(h[3] - h_des[3])])
    if d.law == "lqr":
        u = [-(np.asarray(K[k]) @ np.array([e[k], v[k], l[k]])) for k in range(2)]
        a, tau = np.array([u[0][0], u[1][0]]), np.array([u[0][1], u[1][1]])
    else:
        omega = math.sqrt(g / z)
        a = -d.dcm_gain * omega * e - (omega + d.dcm_gain) * v
        tau = -d.angular_damping * l
    a = a + hdot_des[:2] / mass + integral[:2]
    a, tau, cop, saturated = limit_cop(d, a, tau, l, com[:2], z, mass, g, lo, hi)
    hdot = np.array(hdot_pd, dtype=float)
    hdot[:2] = mass * a
    hdot[4] = tau[0] + hdot_des[4]
    hdot[3] = -tau[1] + hdot_des[3]
    return hdot, cop, saturated


def centre_cop_scales(d, cop, normal_force, p_first, p_second, sizes) -> np.ndarray:
    """``(2, 6)``: the regulariser row scales of ``centre_cops`` for two soles at positions
    ``p_first``, ``p_second`` [m] with ``sizes`` ``[(length, width)] * 2``."""
    span = p_first[:2] - p_second[:2]
    share = float((cop - p_second[:2]) @ span) / max(float(span @ span), 1e-12)
    share = min(max(share, d.min_load_share), 1.0 - d.min_load_share)
    fz = abs(normal_force)
    floor = max(d.min_normal_force, 0.02 * fz, 1.0)
    reference = 0.5 * fz if fz > 0.0 else 1.0
    out = np.zeros((2, 6))
    for k, load in enumerate((share * fz, (1.0 - share) * fz)):
        length, width = sizes[k]
        t = max(reference / max(load, floor), 1e-12)
        out[k] = (t, t, t, t * length / max(width, 1e-6), t,
                  t * 0.5 * length / max(math.hypot(0.5 * length, 0.5 * width), 1e-6))
    return out
