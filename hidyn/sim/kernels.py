"""Compiled (numba) kernels of the simulation's per-tick work.

* :func:`hydraulic_update` - the valve/piston model and Eq. (15)'s torque loop of
  :class:`hidyn.sim.actuators.HydraulicActuator` over all joints and internal sub-steps (in
  numpy this was ~13 array operations per sub-step, 10 sub-steps per physics step).
* :func:`contact_wrenches` - the wrench of the ground on every foot about its sole origin, from
  the contact-frame forces MuJoCo's ``mj_contactForce`` returns, in world and sole axes, in one
  pass over the contacts.
* :func:`clip_to_ctrl` - the applied torque of one physics step clipped to the limits, written
  to MuJoCo's ``ctrl`` and summed over the control period.
* :func:`touching_feet` - which feet have a geom in one of the current contacts.
* :func:`encoders` and :func:`low_pass_velocity` - the encoder readings (noise, quantisation)
  and the filtered finite-difference joint velocities of :class:`hidyn.sim.sensors.Sensors`.

Each kernel repeats the arithmetic of the numpy code it replaces operation by operation (same
order, same clipping, no fused multiply-add), so the results agree with it to the last bit or to
round-off where numpy used BLAS for a 3x3 product. Compiled once per machine (``cache=True``)
and loaded at plant construction by :func:`warm_up`, never inside the control loop.
"""

from __future__ import annotations

import math
import time

import numba as nb
import numpy as np


@nb.njit(cache=True, nogil=True, inline="always")
def _clip(x: float, lo: float, hi: float) -> float:
    """``np.clip`` of one value: ``min(max(x, lo), hi)`` with numpy's NaN and zero handling."""
    a = x if (math.isnan(x) or x > lo) else lo
    return a if (math.isnan(a) or a < hi) else hi


@nb.njit(cache=True, nogil=True)
def hydraulic_update(tau_desired, qdot, limits, force, flow, integral, previous_error, out,
                     steps, params):
    """``steps`` sub-steps of the valve/piston model with the loop of Eq. (15).

    ``params`` holds (h [s], spool gain, kp, ki, kd, velocity gain K, bias d, valve bias,
    max flow, stiffness, leakage, max torque scale). Updates ``force``, ``flow``, ``integral``
    and ``previous_error`` (one entry per joint) in place and writes the mean torque over the
    sub-steps to ``out``.
    """
    h, spool_gain, kp, ki, kd, velocity_gain = params[0], params[1], params[2], params[3], \
        params[4], params[5]
    bias, valve_bias, max_flow, stiffness, leakage, max_torque_scale = params[6], params[7], \
        params[8], params[9], params[10], params[11]
    # sub-steps outside, joints inside: the joints' chains are independent, so the CPU overlaps
    # them (each joint's arithmetic is the same sequence as joint by joint)
    n = force.shape[0]
    for j in range(n):
        out[j] = 0.0
    for _ in range(steps):
        for j in range(n):
            limit = limits[j]
            desired = _clip(tau_desired[j], -limit, limit)
            velocity = qdot[j]
            force_max = max_torque_scale * limit
            f, s = force[j], flow[j]
            error = desired - f
            integ = integral[j] + error * h
            derivative = (error - previous_error[j]) / h
            command = kp * error + ki * integ + kd * derivative
            command += velocity_gain * velocity + bias  # Eq. (15)
            command = _clip(command + valve_bias, -max_flow, max_flow)
            s += spool_gain * (command - s)
            force_rate = stiffness * (s - velocity) - leakage * f
            f = _clip(f + h * force_rate, -force_max, force_max)
            force[j], flow[j], integral[j], previous_error[j] = f, s, integ, error
            out[j] += f / steps


@nb.njit(cache=True, nogil=True)
def contact_wrenches(geom, member, frame, pos, forces, sites, site_xpos, site_xmat, world, local):
    """Ground-on-foot wrench per foot about its sole origin.

    Args:
        geom: (ncon, 2) geom1 and geom2 of each contact.
        member: (nfeet, ngeom) whether a geom is one of a foot's colliding geoms.
        frame: (ncon, 9) contact frames, rows normal (geom1 -> geom2) and tangents.
        pos: (ncon, 3) contact points [m], world.
        forces: (ncon, 6) ``mj_contactForce`` output: force and torque in the contact frame,
            acting on geom2 (on a foot that is geom1 the ground pushes with the opposite sign).
        sites: (nfeet,) sole site of each foot.
        site_xpos: (nsite, 3) site positions [m], world.
        site_xmat: (nsite, 9) site orientations, row-major.
        world: (nfeet, 6) output, (force [N], torque [N m]) in world axes.
        local: (nfeet, 6) output, the same in the sole axes.
    """
    world[:] = 0.0
    for foot in range(member.shape[0]):
        site = sites[foot]
        ox, oy, oz = site_xpos[site, 0], site_xpos[site, 1], site_xpos[site, 2]
        w = world[foot]
        for k in range(geom.shape[0]):
            if member[foot, geom[k, 0]]:
                sign = -1.0
            elif member[foot, geom[k, 1]]:
                sign = 1.0
            else:
                continue
            f0, f1, f2 = forces[k, 0], forces[k, 1], forces[k, 2]
            t0, t1, t2 = forces[k, 3], forces[k, 4], forces[k, 5]
            a = frame[k]
            # force = sign * axes^T f, torque = (p - o) x force + sign * axes^T t
            fx = sign * (a[0] * f0 + a[3] * f1 + a[6] * f2)
            fy = sign * (a[1] * f0 + a[4] * f1 + a[7] * f2)
            fz = sign * (a[2] * f0 + a[5] * f1 + a[8] * f2)
            rx, ry, rz = pos[k, 0] - ox, pos[k, 1] - oy, pos[k, 2] - oz
            w[0] += fx
            w[1] += fy
            w[2] += fz
            w[3] += (ry * fz - rz * fy) + sign * (a[0] * t0 + a[3] * t1 + a[6] * t2)
            w[4] += (rz * fx - rx * fz) + sign * (a[1] * t0 + a[4] * t1 + a[7] * t2)
            w[5] += (rx * fy - ry * fx) + sign * (a[2] * t0 + a[5] * t1 + a[8] * t2)
        R = site_xmat[site]
        for half in range(2):
            x, y, z = w[3 * half], w[3 * half + 1], w[3 * half + 2]
            local[foot, 3 * half] = R[0] * x + R[3] * y + R[6] * z
            local[foot, 3 * half + 1] = R[1] * x + R[4] * y + R[7] * z
            local[foot, 3 * half + 2] = R[2] * x + R[5] * y + R[8] * z


@nb.njit(cache=True, nogil=True)
def clip_to_ctrl(applied, limits, ctrl, ctrl_index, out, total):
    """``out = np.clip(applied, -limits, limits)``, ``ctrl[ctrl_index] = out`` and
    ``total += out`` (one physics step of :meth:`hidyn.sim.plant.Plant.step`)."""
    for j in range(applied.shape[0]):
        limit = limits[j]
        a = _clip(applied[j], -limit, limit)
        out[j] = a
        ctrl[ctrl_index[j]] = a
        total[j] += a


@nb.njit(cache=True, nogil=True)
def touching_feet(geom, member, out):
    """``out[foot]``: one of the foot's geoms (``member[foot]``) is in a contact of ``geom``
    ((ncon, 2) geom1 and geom2 of each contact)."""
    out[:] = False
    for k in range(geom.shape[0]):
        g1, g2 = geom[k, 0], geom[k, 1]
        for foot in range(member.shape[0]):
            if member[foot, g1] or member[foot, g2]:
                out[foot] = True


@nb.njit(cache=True, nogil=True)
def encoders(qpos, index, noise, noise_std, resolution, out):
    """Encoder readings: ``qpos[index]``, plus ``noise_std * noise`` (if ``noise`` is not empty),
    quantised to ``resolution`` (if > 0) as ``rint(x / resolution) * resolution``."""
    noisy = noise.shape[0] > 0
    for i in range(index.shape[0]):
        x = qpos[index[i]]
        if noisy:
            x += noise_std * noise[i]
        if resolution > 0:
            x = np.rint(x / resolution) * resolution
        out[i] = x


@nb.njit(cache=True, nogil=True)
def low_pass_velocity(position, previous, dt, alpha, velocity):
    """Finite difference ``(position - previous) / dt`` (0 where ``dt`` <= 0), then the first-order
    low-pass ``velocity += alpha * (raw - velocity)`` in place (``alpha`` < 0: no filter, the
    raw difference)."""
    for i in range(position.shape[0]):
        raw = (position[i] - previous[i]) / dt if dt > 0 else 0.0
        if alpha < 0:
            velocity[i] = raw
        else:
            velocity[i] = velocity[i] + alpha * (raw - velocity[i])


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.cross`` of two 3-vectors with its arithmetic (``a1 b2 - a2 b1``, ...), without its
    ~10 us of per-call array handling."""
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


_WARM_S: float | None = None


def warm_up() -> float:
    """Compile (first time on a machine) or load every kernel and run it once; returns the
    seconds it took in this process (0 after the first call)."""
    global _WARM_S
    if _WARM_S is not None:
        return 0.0
    start = time.perf_counter()
    n = 2
    z = np.zeros(n)
    params = np.array([1e-4, 0.1, 0.01, 0.02, 0.0, 1.0, 0.0, 0.0, 10.0, 2e4, 0.0, 1.2])
    hydraulic_update(z, z, np.ones(n), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n),
                     np.zeros(n), 10, params)
    contact_wrenches(np.zeros((1, 2), dtype=np.int64), np.zeros((n, 2), dtype=np.bool_),
                     np.eye(3).reshape(1, 9), np.zeros((1, 3)), np.zeros((1, 6)),
                     np.zeros(n, dtype=np.int64), np.zeros((n, 3)),
                     np.tile(np.eye(3).reshape(1, 9), (n, 1)), np.zeros((n, 6)), np.zeros((n, 6)))
    clip_to_ctrl(np.zeros(n), np.ones(n), np.zeros(n), np.zeros(n, dtype=np.int64), np.zeros(n),
                 np.zeros(n))
    touching_feet(np.zeros((1, 2), dtype=np.int32), np.zeros((n, 2), dtype=np.bool_),
                  np.zeros(n, dtype=np.bool_))
    encoders(np.zeros(n), np.zeros(n, dtype=np.int64), np.zeros(n), 1e-3, 1e-4, np.zeros(n))
    low_pass_velocity(np.zeros(n), np.zeros(n), 1e-3, 0.5, np.zeros(n))
    _WARM_S = time.perf_counter() - start
    return _WARM_S


__all__ = ["clip_to_ctrl", "contact_wrenches", "cross3", "encoders", "hydraulic_update",
           "low_pass_velocity", "touching_feet", "warm_up"]
