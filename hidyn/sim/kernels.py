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
  and the filtered finite-difference joint velocities of :class:`hidyn.sim.sensors.Sensors`;
  :func:`imu_reading` - its IMU reading (bias, noise, noise rotation, normalisation).
* :func:`contact_forces` - MuJoCo's ``mj_contactForce`` for all contacts in one pass.
* :func:`transpose_times` - ``R^T x`` of a 3x3 matrix as numpy computes it.
* :func:`imu_to_base`, :func:`observer_update`, :func:`observer_update_gated`,
  :func:`observed_joints`, :func:`imu_and_observed_joints`, :func:`leg_imu_fuse`,
  :func:`stance_feet_kinematics` (with
  :func:`exp3`, :func:`log3`, :func:`quat_to_matrix`, :func:`matrix_to_quat`: Pinocchio's
  formulas) - the arithmetic of the estimators of :mod:`hidyn.sim.estimation`.

Each kernel repeats the arithmetic of the numpy code it replaces operation by operation (same
order, same clipping, no fused multiply-add unless numpy's own product or dot used one: then the
same fused multiply-adds, :func:`_fma`), so the results agree with it to the last bit where
numpy's BLAS computes the same way; on another CPU numpy's products and norms may round
differently (another BLAS kernel, SIMD width or summation order), and the kernels agree with
them to a few ulps, which is what the tests check. The estimators' kernels
agree with the former numpy code to round-off (numpy's ``exp`` and its products of
larger matrices are not repeated bit for bit). Compiled once per machine (``cache=True``)
and loaded at plant construction by :func:`warm_up`, never inside the control loop.
"""

from __future__ import annotations

import math
import time

import numba as nb
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from hidyn.model.addresses import address_table, array1, fortran_array2
from hidyn.model.lie import exp3, log3, matrix_to_quat, quat_to_matrix


@intrinsic
def _fma(typingctx, a, b, c):
    """``a * b + c`` rounded once (LLVM's ``llvm.fma.f64``)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        double = ir.DoubleType()
        fn = builder.module.declare_intrinsic("llvm.fma", [double],
                                              ir.FunctionType(double, [double] * 3))
        return builder.call(fn, args)

    return sig, codegen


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
def hydraulic_to_ctrl(tau_desired, qvel, dof_index, actuator_limits, force, flow, integral,
                      previous_error, mean, steps, params, limits, ctrl, ctrl_index, clipped,
                      total):
    """One physics step of a hydraulic plant in one pass: :func:`hydraulic_update` on the
    joint velocities ``qvel[dof_index]`` (into ``mean``), then :func:`clip_to_ctrl`."""
    qdot = np.empty(dof_index.shape[0])
    for j in range(dof_index.shape[0]):
        qdot[j] = qvel[dof_index[j]]
    hydraulic_update(tau_desired, qdot, actuator_limits, force, flow, integral, previous_error,
                     mean, steps, params)
    clip_to_ctrl(mean, limits, ctrl, ctrl_index, clipped, total)


_WRENCH_SIGNATURE = ("void(int32[:, :], boolean[:, ::1], float64[:, :], float64[:, :], "
                     "float64[:, ::1], int64[::1], float64[:, ::1], float64[:, ::1], "
                     "float64[:, ::1], float64[:, ::1])")


@nb.njit([_WRENCH_SIGNATURE], cache=True, nogil=True)
def contact_wrenches(geom, member, frame, pos, forces, sites, site_xpos, site_xmat, world, local):
    """Ground-on-foot wrench per foot about its sole origin.

    Args:
        geom: (ncon, 2) geom1 and geom2 of each contact (this and ``frame``, ``pos`` may be
            MuJoCo's strided views of its contact structs).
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


#: the fields of MuJoCo's contact list are strided views of its structs (or contiguous ones
#: for a single contact): one signature of any layout, so no call compiles another
@nb.njit(["void(float64[::1], int32[:], float64[:, :], int32[:], boolean, float64[:, ::1])"],
         cache=True, nogil=True)
def contact_forces(efc_force, efc_address, friction, dim, pyramidal, out):
    """MuJoCo's ``mj_contactForce`` for every contact at once: row ``i`` of ``out`` gets contact
    ``i``'s force and torque in its contact frame, decoded from its constraint forces
    (``efc_force[efc_address[i]:]``) as ``mju_decodePyramid`` does for pyramidal cones
    (normal = the sum of the pyramid's edge forces, tangential ``k`` = (edge 2k - edge 2k+1)
    times ``friction[i, k]``) or copied for elliptic ones; zero past ``dim[i]`` and for a
    contact without constraint rows (``efc_address < 0``). The same operations in the same
    order as MuJoCo's C code (tested against ``mj_contactForce`` to a few ulps)."""
    for i in range(out.shape[0]):
        for k in range(6):
            out[i, k] = 0.0
        adr = efc_address[i]
        if adr < 0:
            continue
        n = dim[i]
        if not pyramidal:
            for k in range(n):
                out[i, k] = efc_force[adr + k]
        elif n == 1:
            out[i, 0] = efc_force[adr]
        else:
            normal = 0.0
            for k in range(2 * (n - 1)):
                normal += efc_force[adr + k]
            out[i, 0] = normal
            for k in range(n - 1):
                out[i, k + 1] = (efc_force[adr + 2 * k] - efc_force[adr + 2 * k + 1]) * friction[i, k]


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


@nb.njit(["void(int32[:, :], boolean[:, ::1], boolean[::1])"], cache=True, nogil=True)
def touching_feet(geom, member, out):
    """``out[foot]``: one of the foot's geoms (``member[foot]``) is in a contact of ``geom``
    ((ncon, 2) geom1 and geom2 of each contact)."""
    out[:] = False
    for k in range(geom.shape[0]):
        g1, g2 = geom[k, 0], geom[k, 1]
        for foot in range(member.shape[0]):
            if member[foot, g1] or member[foot, g2]:
                out[foot] = True


_SLIP_SIGNATURE = ("void(int32[:, :], boolean[:, ::1], boolean[::1], float64[:, ::1], "
                   "float64[:, ::1], float64[:, ::1], int64[::1], int64[::1], int64[::1], "
                   "float64, float64[::1])")


@nb.njit([_SLIP_SIGNATURE], cache=True, nogil=True)
def accumulate_slip(geom, member, touching, cvel, site_xpos, subtree_com, sites, site_body,
                    body_root, dt, slip):
    """One physics step of :meth:`hidyn.sim.plant.Plant.foot_slip` on a fixed ground: for each
    foot touching the ground (:func:`touching_feet`) ``slip += |v_xy| dt`` with ``v`` its sole
    site's world linear velocity, MuJoCo's ``mj_objectVelocity`` (``cvel`` of the site's body
    moved from its tree's centre of mass to the site: ``v - (p - c) x w``, the same operations;
    tested against it) and the norm as numpy's ``dot`` computes it."""
    touching_feet(geom, member, touching)
    for k in range(sites.shape[0]):
        if not touching[k]:
            continue
        site = sites[k]
        body = site_body[site]
        root = body_root[body]
        w = cvel[body]
        d0 = site_xpos[site, 0] - subtree_com[root, 0]
        d1 = site_xpos[site, 1] - subtree_com[root, 1]
        d2 = site_xpos[site, 2] - subtree_com[root, 2]
        vx = w[3] - (d1 * w[2] - d2 * w[1])
        vy = w[4] - (d2 * w[0] - d0 * w[2])
        slip[k] += math.sqrt(_fma(vy, vy, _fma(vx, vx, 0.0))) * dt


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


@nb.njit(cache=True, nogil=True)
def transpose_times(R, x, out):
    """``out = R^T x`` for a 3x3 ``R`` with the fused multiply-adds of numpy's product on this
    machine (OpenBLAS' ``dgemv``: ``fma(R[2,i], x2, fma(R[1,i], x1, R[0,i] x0))``), so the
    numbers are numpy's to the last bit where its BLAS does the same (to round-off elsewhere;
    tested against ``R.T @ x``) without numpy's per-call overhead."""
    for i in range(3):
        out[i] = _fma(R[2, i], x[2], _fma(R[1, i], x[1], R[0, i] * x[0]))


@nb.njit(cache=True, nogil=True)
def imu_reading(velocity, acceleration, quat_wxyz, gyro_bias, accel_bias, noise, noisy, gyro_std,
                accel_std, orientation_std, gyro, accel, orientation):
    """The pelvis IMU's reading of :class:`hidyn.sim.sensors.Sensors` from MuJoCo's site motion
    (``velocity[:3]``: ``mj_objectVelocity``'s local angular velocity, ``acceleration[3:]``:
    ``mj_objectAcceleration``'s local linear one) and orientation (w, x, y, z).

    With ``noisy``: gyro and accelerometer plus bias plus ``std * noise[0:3]`` / ``[3:6]``, the
    orientation (x, y, z, w) times the small rotation of ``orientation_std * noise[6:9]``;
    then the quaternion normalised. Python's operations in their order (``_rotate_xyzw``), the
    norms with the fused multiply-adds of numpy's ``dot`` on the machine it was written on, so
    the readings are the former numpy code's to the last bit there and to a few ulps elsewhere
    (tested).
    """
    for i in range(3):
        g, a = velocity[i], acceleration[3 + i]
        if noisy:
            g = g + (gyro_bias[i] + gyro_std * noise[i])
            a = a + (accel_bias[i] + accel_std * noise[3 + i])
        gyro[i], accel[i] = g, a
    ax, ay, az, aw = quat_wxyz[1], quat_wxyz[2], quat_wxyz[3], quat_wxyz[0]
    if noisy:
        x, y, z = (orientation_std * noise[6], orientation_std * noise[7],
                   orientation_std * noise[8])
        angle = math.sqrt(_fma(z, z, _fma(y, y, _fma(x, x, 0.0))))
        if angle < 1e-12:
            bx = by = bz = 0.0
            bw = 1.0
        else:
            sine = math.sin(angle / 2)
            bx, by, bz, bw = x / angle * sine, y / angle * sine, z / angle * sine, math.cos(angle / 2)
        ox = aw * bx + ax * bw + ay * bz - az * by
        oy = aw * by - ax * bz + ay * bw + az * bx
        oz = aw * bz + ax * by - ay * bx + az * bw
        ow = aw * bw - ax * bx - ay * by - az * bz
    else:
        ox, oy, oz, ow = ax, ay, az, aw
    norm = math.sqrt(_fma(ow, ow, _fma(oz, oz, _fma(oy, oy, _fma(ox, ox, 0.0)))))
    orientation[0], orientation[1], orientation[2], orientation[3] = (
        ox / norm, oy / norm, oz / norm, ow / norm)


@nb.njit(cache=True, nogil=True)
def mj_to_pin_q(qpos, q_index, out):
    """:meth:`hidyn.sim.state_mapping.StateMapping.mj_to_pin_q`: ``out = qpos[q_index]`` with
    the free joint's quaternion (w, x, y, z) reordered to (x, y, z, w) and normalised (its
    norm as numpy's ``dot`` computes it)."""
    for i in range(q_index.shape[0]):
        out[i] = qpos[q_index[i]]
    x, y, z, w = qpos[4], qpos[5], qpos[6], qpos[3]
    norm = math.sqrt(_fma(w, w, _fma(z, z, _fma(y, y, _fma(x, x, 0.0)))))
    out[3], out[4], out[5], out[6] = x / norm, y / norm, z / norm, w / norm


@nb.njit(cache=True, nogil=True)
def rest_quantities(qpos, qvel, site_xmat, site_xpos, sites, out):
    """What :class:`hidyn.experiments.rest.RestMonitor` judges, from the free joint and the sole
    sites: ``out[0]`` the pelvis's R[2, 2] (its quaternion normalised as
    :func:`mj_to_pin_q` does, then Eigen's ``1 - (2x x + 2y y)``), ``out[1]`` its squared
    angular speed [rad^2/s^2] (body axes, ``qvel[3:6]``), then per site k ``out[2 + 2k]`` its
    R[2, 2] and ``out[3 + 2k]`` its height [m]."""
    x, y, z, w = qpos[4], qpos[5], qpos[6], qpos[3]
    norm = math.sqrt(_fma(w, w, _fma(z, z, _fma(y, y, _fma(x, x, 0.0)))))
    x, y = x / norm, y / norm
    out[0] = 1.0 - ((x + x) * x + (y + y) * y)
    wx, wy, wz = qvel[3], qvel[4], qvel[5]
    out[1] = wx * wx + wy * wy + wz * wz
    for k in range(sites.shape[0]):
        out[2 + 2 * k] = site_xmat[sites[k], 8]
        out[3 + 2 * k] = site_xpos[sites[k], 2]


# -- state estimation (hidyn.sim.estimation) ------------------------------------------------
#: Pinocchio's TaylorSeriesExpansion<double>::precision<2>() and <3>(): eps^(1/3), eps^(1/4)
@nb.njit(cache=True, nogil=True)
def _matmul3(A, B, out):
    for r in range(3):
        for c in range(3):
            out[r, c] = A[r, 0] * B[0, c] + A[r, 1] * B[1, c] + A[r, 2] * B[2, c]


@nb.njit(cache=True, nogil=True)
def imu_to_base(quat, gyro, accel, dt, rotation_bi, offset_bi, orientation_blend,
                angular_blend, state_rotation, state_omega, state_flags, q, v, rotation,
                acceleration):
    """The IMU readings turned into the base state of :class:`hidyn.sim.estimation._ImuBase`.

    The IMU orientation ``quat`` (x, y, z, w) as a matrix; with ``orientation_blend`` > 0
    through the complementary filter (the gyro integrated from ``state_rotation``,
    ``exp3``, pulled towards the measurement by ``exp3(gain log3(predicted^T measured))``);
    the base rotation ``R_imu R_bi^T``, the base angular velocity ``R_bi gyro`` (low-passed
    from ``state_omega`` with ``angular_blend`` > 0) and the base origin's world acceleration
    (``R_imu accel + g`` less the centripetal term of the IMU offset). ``state_flags``:
    (a previous filtered orientation, a previous angular velocity) exist. Writes ``q[3:7]``
    (the base quaternion), ``v[3:6]``, ``rotation`` (3x3) and ``acceleration`` (3).
    """
    measured = np.empty((3, 3))
    quat_to_matrix(quat[0], quat[1], quat[2], quat[3], measured)
    if orientation_blend > 0:
        if not state_flags[0]:
            state_rotation[:, :] = measured
            state_flags[0] = True
        else:
            step = np.empty((3, 3))
            predicted = np.empty((3, 3))
            exp3(gyro[0] * dt, gyro[1] * dt, gyro[2] * dt, step)
            _matmul3(state_rotation, step, predicted)
            gain = 1.0 - math.exp(-dt / orientation_blend)
            error = np.empty((3, 3))
            _matmul3(predicted.T, measured, error)
            w = np.empty(3)
            log3(error, w)
            exp3(gain * w[0], gain * w[1], gain * w[2], step)
            _matmul3(predicted, step, measured)
            state_rotation[:, :] = measured
    # rotation = R_imu R_bi^T
    _matmul3(measured, rotation_bi.T, rotation)
    om = np.empty(3)
    for r in range(3):
        om[r] = rotation_bi[r, 0] * gyro[0] + rotation_bi[r, 1] * gyro[1] + rotation_bi[r, 2] * gyro[2]
    if angular_blend > 0:
        if not state_flags[1] or dt <= 0.0:
            state_omega[:] = om
            state_flags[1] = True
        else:
            gain = 1.0 - math.exp(-dt / angular_blend)
            for r in range(3):
                state_omega[r] = state_omega[r] + gain * (om[r] - state_omega[r])
                om[r] = state_omega[r]
    offset = np.empty(3)
    ow = np.empty(3)
    for r in range(3):
        acceleration[r] = (measured[r, 0] * accel[0] + measured[r, 1] * accel[1]
                           + measured[r, 2] * accel[2]) - (9.81 if r == 2 else 0.0)
        offset[r] = (rotation[r, 0] * offset_bi[0] + rotation[r, 1] * offset_bi[1]
                     + rotation[r, 2] * offset_bi[2])
        ow[r] = rotation[r, 0] * om[0] + rotation[r, 1] * om[1] + rotation[r, 2] * om[2]
    # acceleration -= ow x (ow x offset)
    c0 = ow[1] * offset[2] - ow[2] * offset[1]
    c1 = ow[2] * offset[0] - ow[0] * offset[2]
    c2 = ow[0] * offset[1] - ow[1] * offset[0]
    acceleration[0] -= ow[1] * c2 - ow[2] * c1
    acceleration[1] -= ow[2] * c0 - ow[0] * c2
    acceleration[2] -= ow[0] * c1 - ow[1] * c0
    quat_out = np.empty(4)
    matrix_to_quat(rotation, quat_out)
    for k in range(4):
        q[3 + k] = quat_out[k]
    for k in range(3):
        v[3 + k] = om[k]


@nb.njit(cache=True, nogil=True)
def observer_update(position, dt, kq, kv, q, v, u):
    """One step of :class:`hidyn.sim.estimation.JointObserver` in place: the prediction
    ``q + dt v + dt^2/2 u``, ``v + dt u`` corrected by the encoder residual with the gains."""
    half = 0.5 * dt * dt
    for i in range(q.shape[0]):
        q_pred = q[i] + dt * v[i] + half * u[i]
        v_pred = v[i] + dt * u[i]
        residual = position[i] - q_pred
        q[i] = q_pred + kq * residual
        v[i] = v_pred + kv * residual


@nb.njit(cache=True, nogil=True)
def observer_update_gated(position, dt, kq, kv, kq_fast, kv_fast, gate, hold, fast, q, v, u):
    """:func:`observer_update` with an innovation gate: a joint whose encoder residual exceeds
    ``gate`` [rad] takes the gains ``kq_fast``, ``kv_fast`` for the next ``hold`` ticks
    (``fast``: the ticks left per joint, updated in place)."""
    half = 0.5 * dt * dt
    for i in range(q.shape[0]):
        q_pred = q[i] + dt * v[i] + half * u[i]
        v_pred = v[i] + dt * u[i]
        residual = position[i] - q_pred
        if abs(residual) > gate:
            fast[i] = hold
        if fast[i] > 0:
            fast[i] -= 1
            q[i] = q_pred + kq_fast * residual
            v[i] = v_pred + kv_fast * residual
        else:
            q[i] = q_pred + kq * residual
            v[i] = v_pred + kv * residual


@nb.njit(cache=True, nogil=True)
def observed_joints(position, dt, kq, kv, gated, kq_fast, kv_fast, gate, hold, fast, obs_q,
                    obs_v, obs_u, q, v, q_kin, v_joint):
    """The joints of :class:`hidyn.sim.estimation.LegImuEstimator` in one call: the joint
    observer's step (:func:`observer_update`, or :func:`observer_update_gated` if ``gated``),
    ``q[7:]`` = the encoder readings ``position``, ``v[6:]`` = the observer's velocities, then
    the kinematics pass's inputs ``q_kin`` = ``q`` and ``v_joint`` = ``v`` with their first three
    entries (the base position, the base linear velocity) zero."""
    if gated:
        observer_update_gated(position, dt, kq, kv, kq_fast, kv_fast, gate, hold, fast, obs_q,
                              obs_v, obs_u)
    else:
        observer_update(position, dt, kq, kv, obs_q, obs_v, obs_u)
    for i in range(position.shape[0]):
        q[7 + i] = position[i]
        v[6 + i] = obs_v[i]
    for i in range(3):
        q_kin[i] = 0.0
        v_joint[i] = 0.0
    for i in range(3, q.shape[0]):
        q_kin[i] = q[i]
    for i in range(3, v.shape[0]):
        v_joint[i] = v[i]


@nb.njit(cache=True, nogil=True)
def imu_and_observed_joints(quat, gyro, accel, dt, rotation_bi, offset_bi, orientation_blend,
                            angular_blend, state_rotation, state_omega, state_flags, rotation,
                            acceleration, position, kq, kv, gated, kq_fast, kv_fast, gate, hold,
                            fast, obs_q, obs_v, obs_u, q, v, q_kin, v_joint):
    """:func:`imu_to_base`, then :func:`observed_joints`, in one call (the same period ``dt``)."""
    imu_to_base(quat, gyro, accel, dt, rotation_bi, offset_bi, orientation_blend, angular_blend,
                state_rotation, state_omega, state_flags, q, v, rotation, acceleration)
    observed_joints(position, dt, kq, kv, gated, kq_fast, kv_fast, gate, hold, fast, obs_q,
                    obs_v, obs_u, q, v, q_kin, v_joint)


@nb.njit(cache=True, nogil=True)
def leg_imu_fuse(dt, acceleration, rotation, stance, weights, offsets, foot_velocity, anchors,
                 anchored, world_velocity, q, v, velocity_blend, position_blend):
    """The rest of :meth:`hidyn.sim.estimation.LegImuEstimator.update` after the IMU and the
    joints: the IMU prediction of the world velocity and position, then, with feet in
    ``stance``, the complementary filter towards the legs' kinematics (each stance foot's
    ``offsets`` = foot - base and its ``foot_velocity`` with the base at rest, world axes, and
    its anchor, taken where it touched down), weighted by the feet's normal forces. Feet not in
    stance lose their anchors. Writes ``q[:3]``, ``v[:3]`` and ``world_velocity``."""
    position = np.empty(3)
    for r in range(3):
        world_velocity[r] = world_velocity[r] + dt * acceleration[r]
        position[r] = q[r] + dt * world_velocity[r]
    velocity_sum = np.zeros(3)
    position_sum = np.zeros(3)
    weight_sum = 0.0
    any_stance = False
    for k in range(stance.shape[0]):
        if not stance[k]:
            anchored[k] = False
            continue
        any_stance = True
        if not anchored[k]:
            for r in range(3):
                anchors[k, r] = position[r] + offsets[k, r]
            anchored[k] = True
        weight = weights[k]
        for r in range(3):
            velocity_sum[r] += weight * (-foot_velocity[k, r])
            position_sum[r] += weight * (anchors[k, r] - offsets[k, r])
        weight_sum += weight
    if any_stance:
        velocity_gain = 1.0 - math.exp(-dt / velocity_blend)
        position_gain = 1.0 - math.exp(-dt / position_blend)
        for r in range(3):
            world_velocity[r] += velocity_gain * (velocity_sum[r] / weight_sum - world_velocity[r])
            position[r] += position_gain * (position_sum[r] / weight_sum - position[r])
    for r in range(3):
        q[r] = position[r]
        v[r] = (rotation[0, r] * world_velocity[0] + rotation[1, r] * world_velocity[1]
                + rotation[2, r] * world_velocity[2])


@nb.njit(cache=True, nogil=True)
def stance_feet_kinematics(addr, dims, sole_in_joint, stance, offsets, foot_velocity):
    """Per foot in ``stance``, after Pinocchio's forward kinematics: the sole's world position
    ``t + R p`` (``offsets[k]``: ``(data.oMi[j] * placement).translation``) and its linear
    velocity in world axes ``R (v + w x p)`` (``foot_velocity[k]``: ``pin.getFrameVelocity(...,
    LOCAL_WORLD_ALIGNED).linear``), from its parent joint's world rotation ``R``, translation
    ``t`` and spatial velocity ``(v, w)`` (``data.oMi[j]``, ``data.v[j]``: entries ``3 k``,
    ``3 k + 1``, ``3 k + 2`` of the address table) and the sole's position ``p`` in the joint
    (``sole_in_joint[k]``). In Pinocchio's order of operations (its 3x3 products, two rows
    in a packet: ``a0 + a1 + a2`` for those, ``a0 + (a1 + a2)`` for the third): the same
    numbers as those calls where Pinocchio is built without fused multiply-adds (its wheels),
    to round-off otherwise; without a call and an array per foot."""
    for k in range(stance.shape[0]):
        if not stance[k]:
            continue
        R = fortran_array2(addr, dims, 3 * k)
        t = array1(addr, dims, 3 * k + 1)
        v = array1(addr, dims, 3 * k + 2)
        p0, p1, p2 = sole_in_joint[k, 0], sole_in_joint[k, 1], sole_in_joint[k, 2]
        for r in range(2):
            offsets[k, r] = t[r] + (R[r, 0] * p0 + R[r, 1] * p1 + R[r, 2] * p2)
        offsets[k, 2] = t[2] + (R[2, 0] * p0 + (R[2, 1] * p1 + R[2, 2] * p2))
        w0, w1, w2 = v[3], v[4], v[5]
        c0 = v[0] + (w1 * p2 - w2 * p1)
        c1 = v[1] + (w2 * p0 - w0 * p2)
        c2 = v[2] + (w0 * p1 - w1 * p0)
        for r in range(2):
            foot_velocity[k, r] = R[r, 0] * c0 + R[r, 1] * c1 + R[r, 2] * c2
        foot_velocity[k, 2] = R[2, 0] * c0 + (R[2, 1] * c1 + R[2, 2] * c2)


@nb.njit(cache=True, nogil=True)
def leg_imu_fuse_kinematics(addr, dims, sole_in_joint, dt, acceleration, rotation, stance,
                            weights, offsets, foot_velocity, anchors, anchored, world_velocity,
                            q, v, velocity_blend, position_blend):
    """:func:`stance_feet_kinematics`, then :func:`leg_imu_fuse`, in one call."""
    stance_feet_kinematics(addr, dims, sole_in_joint, stance, offsets, foot_velocity)
    leg_imu_fuse(dt, acceleration, rotation, stance, weights, offsets, foot_velocity, anchors,
                 anchored, world_velocity, q, v, velocity_blend, position_blend)


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.cross`` of two 3-vectors with its arithmetic (``a1 b2 - a2 b1``, ...), without its
    per-call array handling."""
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
    ints, fields = np.zeros((2, 4), dtype=np.int32), np.zeros((2, 8))
    for pyramidal in (True, False):
        contact_forces(np.zeros(4), ints[:, 0], fields[:, 1:6], ints[:, 1], pyramidal,
                       np.zeros((2, 6)))
    clip_to_ctrl(np.zeros(n), np.ones(n), np.zeros(n), np.zeros(n, dtype=np.int64), np.zeros(n),
                 np.zeros(n))
    hydraulic_to_ctrl(z, np.zeros(n + 1), np.arange(n), np.ones(n), np.zeros(n), np.zeros(n),
                      np.zeros(n), np.zeros(n), np.zeros(n), 10, params, np.ones(n), np.zeros(n),
                      np.zeros(n, dtype=np.int64), np.zeros(n), np.zeros(n))
    touching_feet(np.zeros((1, 2), dtype=np.int32), np.zeros((n, 2), dtype=np.bool_),
                  np.zeros(n, dtype=np.bool_))
    encoders(np.zeros(n), np.zeros(n, dtype=np.int64), np.zeros(n), 1e-3, 1e-4, np.zeros(n))
    low_pass_velocity(np.zeros(n), np.zeros(n), 1e-3, 0.5, np.zeros(n))
    transpose_times(np.eye(3), np.zeros(3), np.zeros(3))
    mj_to_pin_q(np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]), np.arange(7), np.zeros(7))
    rest_quantities(np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]), np.zeros(6), np.zeros((1, 9)),
                    np.zeros((1, 3)), np.zeros(1, dtype=np.int64), np.zeros(4))
    for noisy in (True, False):
        imu_reading(np.zeros(6), np.zeros(6), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3),
                    np.zeros(3), np.zeros(9), noisy, 0.1, 0.1, 0.1, np.zeros(3), np.zeros(3),
                    np.zeros(4))
    eye, flags = np.eye(3), np.zeros(2, dtype=np.bool_)
    for _ in range(2):  # both branches of the filters
        imu_to_base(np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3), np.zeros(3), 1e-3, eye,
                    np.zeros(3), 0.05, 0.01, np.eye(3), np.zeros(3), flags, np.zeros(7 + n),
                    np.zeros(6 + n), np.zeros((3, 3)), np.zeros(3))
    log3(np.array([[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]]), np.zeros(3))
    observer_update(np.zeros(n), 1e-3, 0.5, 10.0, np.zeros(n), np.zeros(n), np.zeros(n))
    observer_update_gated(np.zeros(n), 1e-3, 0.5, 10.0, 0.6, 300.0, 1e-4, 50,
                          np.zeros(n, dtype=np.int64), np.zeros(n), np.zeros(n), np.zeros(n))
    for gated in (True, False):
        imu_and_observed_joints(
            np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3), np.zeros(3), 1e-3, eye, np.zeros(3),
            0.05, 0.01, np.eye(3), np.zeros(3), flags, np.zeros((3, 3)), np.zeros(3),
            np.zeros(n), 0.5, 10.0, gated, 0.6, 300.0, 1e-4, 50, np.zeros(n, dtype=np.int64),
            np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(7 + n), np.zeros(6 + n),
            np.zeros(7 + n), np.zeros(6 + n))
    leg_imu_fuse(1e-3, np.zeros(3), eye, np.ones(n, dtype=np.bool_), np.ones(n), np.zeros((n, 3)),
                 np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n, dtype=np.bool_), np.zeros(3),
                 np.zeros(7 + n), np.zeros(6 + n), 0.02, 0.05)
    joints = [np.asfortranarray(np.eye(3)), np.zeros(3), np.zeros(6)] * n  # R, t, v per foot
    addr, dims = address_table(joints, [True, False, False] * n)
    leg_imu_fuse_kinematics(addr, dims, np.zeros((n, 3)), 1e-3, np.zeros(3), eye,
                            np.ones(n, dtype=np.bool_), np.ones(n), np.zeros((n, 3)),
                            np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n, dtype=np.bool_),
                            np.zeros(3), np.zeros(7 + n), np.zeros(6 + n), 0.02, 0.05)
    _WARM_S = time.perf_counter() - start
    return _WARM_S


__all__ = ["accumulate_slip", "clip_to_ctrl", "contact_forces", "contact_wrenches", "cross3",
           "encoders", "exp3", "hydraulic_to_ctrl", "hydraulic_update", "imu_and_observed_joints",
           "imu_reading", "imu_to_base", "leg_imu_fuse", "leg_imu_fuse_kinematics", "log3", "low_pass_velocity",
           "matrix_to_quat", "mj_to_pin_q", "observed_joints", "observer_update",
           "observer_update_gated", "quat_to_matrix", "rest_quantities",
           "stance_feet_kinematics", "touching_feet", "transpose_times", "warm_up"]
