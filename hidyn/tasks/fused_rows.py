"""The built-in tasks' row writers of a stack plan and its row weighting in one compiled call.

Most built-in tasks write their rows from arrays that live as long as the plan: the robot
state's buffers (M, h, the stacked contact Jacobians, drifts and rotations, q and v), the
task's prepared arrays (contact indices, bounds, sole rows) and the plan's row views. Called
one by one, each writer costs a Python method call and a numba dispatch that unboxes its 7-10
arrays: more than its few hundred flops.

A :class:`FusedRows` holds, per writer, the op code of its kernel (the kernels of
:mod:`hidyn.tasks.kernels`, unchanged) and the addresses and shapes of its arrays, so one
compiled call (:func:`fused_rows`) rebuilds the arrays in place (``numba.carray``) and runs
every writer, then weighs the raw rows into the packed matrices (:func:`~hidyn.tasks.kernels.
weigh_rows`). The plan keeps a reference to every array whose address it holds; a task whose
arrays could be replaced by a setter declares the change with ``Task._structure_changed``
(the stack then re-plans), so an address never outlives its array. Only C-contiguous float64
and int64 arrays are taken; anything else keeps its own writer.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numba as nb
import numpy as np

from hidyn.model.addresses import address_table, array1, array2, array3, float_pointer, int_array1
from hidyn.model.lie import free_flyer_difference
from hidyn.tasks import kernels

__all__ = [
    "COM",
    "CONTACT",
    "FRAME",
    "INTERNAL_FORCE",
    "JOINT_ACCELERATION",
    "KINEMATIC_MOMENTUM",
    "NEWTON_EULER",
    "POSTURE",
    "SELECTED_ROTATED",
    "SOLE",
    "TORQUE_LIMITS",
    "FusedRows",
    "fused_rows",
    "warm_up",
]

#: op codes: the kernel each fused writer runs, with its arrays in this order
NEWTON_EULER = 1  # M, h, J, frames, cols, B, b
TORQUE_LIMITS = 2  # M, h, J, frames, cols, joints, bound, A, a; scalar: upper
CONTACT = 3  # J, drift, vel, frames, D, B, b
SOLE = 4  # local, W, frames, cols, A
JOINT_ACCELERATION = 5  # q, v, q_min, q_max, a_abs, a; scalar: horizon
SELECTED_ROTATED = 6  # select, counts, W, frames, cols, B
#: D, h_des, h, hdot_des, com_des, com, P, I, integral, [limit, dt], Ag, drift, B, b;
#: scalars: mass, first row
KINEMATIC_MOMENTUM = 7
POSTURE = 8  # q, q_ref, gains (2, nv), v_ref, v, a_ref, error (scratch), b; scalar: first row
#: weights, targets, W, frames, the contact points' addresses, points (scratch), cols, B, b
INTERNAL_FORCE = 9
#: acom_des, D, vcom_des, vcom, P, com_des, com, I, integral, [limit, dt], J_com, drift, g, B, b;
#: scalars: mass, kinematic (1) or force (0)
COM = 10
#: target p, target R, p, R^T, J_all, drift_all, vel_all, P, D, v_des, a_des, B, b; scalar: frame
FRAME = 11

_ARITY = {NEWTON_EULER: (7, 0), TORQUE_LIMITS: (9, 1), CONTACT: (7, 0), SOLE: (5, 0),
          JOINT_ACCELERATION: (6, 1), SELECTED_ROTATED: (6, 0),
          KINEMATIC_MOMENTUM: (14, 2), POSTURE: (8, 1),
          INTERNAL_FORCE: (9, 0), COM: (15, 2), FRAME: (13, 1)}


@nb.njit(cache=True, nogil=True)
def fused_rows(ops, addr, dims, scalars, A_raw, a_raw, wA, A, a, B_raw, b_raw, wB, B, b):
    """Run every fused writer (``ops[k] = (code, first array, first scalar)``, the arrays'
    ``addr``/``dims``), then weigh the raw rows: ``A = diag(wA) A_raw`` and the others.

    Returns ``(first non-finite inequality row, first non-finite equality row)``, -1 each
    when every entry is finite (as :func:`~hidyn.tasks.kernels.weigh_rows`).
    """
    for k in range(ops.shape[0]):
        code, i, s = ops[k, 0], ops[k, 1], ops[k, 2]
        if code == NEWTON_EULER:
            kernels.newton_euler_rows(array2(addr, dims, i), array1(addr, dims, i + 1),
                                      array3(addr, dims, i + 2), int_array1(addr, dims, i + 3),
                                      int_array1(addr, dims, i + 4), array2(addr, dims, i + 5),
                                      array1(addr, dims, i + 6))
        elif code == TORQUE_LIMITS:
            kernels.torque_limit_rows(array2(addr, dims, i), array1(addr, dims, i + 1),
                                      array3(addr, dims, i + 2), int_array1(addr, dims, i + 3),
                                      int_array1(addr, dims, i + 4), int_array1(addr, dims, i + 5),
                                      int(scalars[s]), array1(addr, dims, i + 6),
                                      array2(addr, dims, i + 7), array1(addr, dims, i + 8))
        elif code == CONTACT:
            kernels.contact_rows(array3(addr, dims, i), array2(addr, dims, i + 1),
                                 array2(addr, dims, i + 2), int_array1(addr, dims, i + 3),
                                 array1(addr, dims, i + 4), array2(addr, dims, i + 5),
                                 array1(addr, dims, i + 6))
        elif code == SOLE:
            kernels.sole_rows(array3(addr, dims, i), array3(addr, dims, i + 1),
                              int_array1(addr, dims, i + 2), int_array1(addr, dims, i + 3),
                              array2(addr, dims, i + 4))
        elif code == JOINT_ACCELERATION:
            kernels.joint_acceleration_rows(array1(addr, dims, i), array1(addr, dims, i + 1),
                                            array1(addr, dims, i + 2), array1(addr, dims, i + 3),
                                            scalars[s], array1(addr, dims, i + 4),
                                            array1(addr, dims, i + 5))
        elif code == SELECTED_ROTATED:
            kernels.selected_rotated_rows(array3(addr, dims, i), int_array1(addr, dims, i + 1),
                                          array3(addr, dims, i + 2), int_array1(addr, dims, i + 3),
                                          int_array1(addr, dims, i + 4), array2(addr, dims, i + 5))
        elif code == KINEMATIC_MOMENTUM:
            limit_dt = array1(addr, dims, i + 9)
            kernels.kinematic_momentum_rows(
                array1(addr, dims, i), array1(addr, dims, i + 1), array1(addr, dims, i + 2),
                array1(addr, dims, i + 3), array1(addr, dims, i + 4), array1(addr, dims, i + 5),
                scalars[s], array1(addr, dims, i + 6), array1(addr, dims, i + 7),
                array1(addr, dims, i + 8), limit_dt[0], limit_dt[1], array2(addr, dims, i + 10),
                array1(addr, dims, i + 11), int(scalars[s + 1]), array2(addr, dims, i + 12),
                array1(addr, dims, i + 13))
        elif code == POSTURE:
            error = array1(addr, dims, i + 6)
            free_flyer_difference(array1(addr, dims, i), array1(addr, dims, i + 1), error)
            gains = array2(addr, dims, i + 2)
            kernels.posture_rows(error, gains[0], gains[1], array1(addr, dims, i + 3),
                                 array1(addr, dims, i + 4), array1(addr, dims, i + 5),
                                 int(scalars[s]), array1(addr, dims, i + 7))
        elif code == INTERNAL_FORCE:
            points, where = array2(addr, dims, i + 5), int_array1(addr, dims, i + 4)
            for j in range(points.shape[0]):  # the live contact points (read-only views)
                point = nb.carray(float_pointer(where[j]), (3,))
                for r in range(3):
                    points[j, r] = point[r]
            kernels.internal_force_rows(array2(addr, dims, i), array2(addr, dims, i + 1),
                                        array3(addr, dims, i + 2), int_array1(addr, dims, i + 3),
                                        points, int_array1(addr, dims, i + 6),
                                        array2(addr, dims, i + 7), array1(addr, dims, i + 8))
        elif code == COM:
            limit_dt = array1(addr, dims, i + 9)
            kernels.com_rows(
                array1(addr, dims, i), array1(addr, dims, i + 1), array1(addr, dims, i + 2),
                array1(addr, dims, i + 3), array1(addr, dims, i + 4), array1(addr, dims, i + 5),
                array1(addr, dims, i + 6), array1(addr, dims, i + 7), array1(addr, dims, i + 8),
                limit_dt[0], limit_dt[1], scalars[s + 1] > 0.0, array2(addr, dims, i + 10),
                array1(addr, dims, i + 11), scalars[s], array1(addr, dims, i + 12),
                array2(addr, dims, i + 13), array1(addr, dims, i + 14))
        elif code == FRAME:
            kernels.frame_rows(
                array1(addr, dims, i), array2(addr, dims, i + 1), array1(addr, dims, i + 2),
                array2(addr, dims, i + 3), array3(addr, dims, i + 4), array2(addr, dims, i + 5),
                array2(addr, dims, i + 6), int(scalars[s]), array1(addr, dims, i + 7),
                array1(addr, dims, i + 8), array1(addr, dims, i + 9), array1(addr, dims, i + 10),
                array2(addr, dims, i + 11), array1(addr, dims, i + 12))
    bad_in = kernels.weigh_rows(A_raw, a_raw, wA, A, a)
    bad_eq = kernels.weigh_rows(B_raw, b_raw, wB, B, b)
    return bad_in, bad_eq


class FusedRows:
    """The fused writers of one stack plan: op codes, array addresses and shapes, scalars,
    and a reference to every array (so no address outlives its array)."""

    def __init__(self) -> None:
        self._ops: list[tuple[int, int, int]] = []
        self._arrays: list[np.ndarray] = []
        self._scalars: list[float] = []
        self.ops = np.zeros((0, 3), dtype=np.int64)
        self.addr = np.zeros(0, dtype=np.int64)
        self.dims = np.zeros((0, 3), dtype=np.int64)
        self.scalars = np.zeros(0)

    def __len__(self) -> int:
        return len(self._ops)

    @staticmethod
    def takes(arrays: Sequence[np.ndarray]) -> bool:
        """Whether every array can be addressed (:func:`~hidyn.model.addresses.address_table`:
        C-ordered, 1-3 dimensions, float64 or int64)."""
        try:
            address_table(arrays)
        except ValueError:
            return False
        return True

    def add(self, code: int, arrays: Sequence[np.ndarray], scalars: Sequence[float] = ()) -> bool:
        """Add one writer; False (nothing added) when an array cannot be addressed."""
        n_arrays, n_scalars = _ARITY[code]
        if len(arrays) != n_arrays or len(scalars) != n_scalars:
            raise ValueError(f"op {code} takes {n_arrays} arrays and {n_scalars} scalars, got "
                             f"{len(arrays)} and {len(scalars)}")
        try:
            addr, dims = address_table(arrays)
        except ValueError:
            return False
        self._ops.append((code, len(self._arrays), len(self._scalars)))
        self._arrays.extend(arrays)
        self._scalars.extend(float(s) for s in scalars)
        # the tables grow by the new writer's entries only (a plan adds some 20 writers)
        self.ops = np.array(self._ops, dtype=np.int64).reshape(-1, 3)
        self.addr = np.concatenate((self.addr, addr))
        self.dims = np.concatenate((self.dims, dims))
        self.scalars = np.array(self._scalars, dtype=float)
        return True

    def run(self, A_raw, a_raw, wA, A, a, B_raw, b_raw, wB, B, b) -> tuple[int, int]:
        """Write every fused writer's rows, then weigh all raw rows (see :func:`fused_rows`)."""
        return fused_rows(self.ops, self.addr, self.dims, self.scalars, A_raw, a_raw, wA, A, a,
                          B_raw, b_raw, wB, B, b)


_WARM_S: float | None = None


def warm_up() -> float:
    """Compile (first time on a machine) or load :func:`fused_rows` and run it on every op;
    returns the seconds it took in this process (0 after the first call)."""
    global _WARM_S
    if _WARM_S is not None:
        return 0.0
    start = time.perf_counter()
    nv, na = 8, 2
    M, h, J, drift, vel, frames, cols = kernels.warm_up_inputs(nv)
    B, b = np.zeros((12, nv + 6)), np.zeros(12)
    A, a = np.zeros((2 * na + 4, nv + 6)), np.zeros(2 * na + 4)
    fused = FusedRows()
    fused.add(NEWTON_EULER, (M, h, J, frames, cols, B[:6], b[:6]))
    fused.add(TORQUE_LIMITS, (M, h, J, frames, cols, np.array([0, 1, 0, 1], dtype=np.int64),
                              np.zeros(4), A[:4], a[:4]), (2,))
    fused.add(CONTACT, (J, drift, vel, frames, np.zeros(6), B[6:], b[6:]))
    fused.add(SOLE, (np.zeros((1, 4, 6)), np.zeros((1, 6, 6)), frames, cols, A[4:]))
    fused.add(JOINT_ACCELERATION, (np.zeros(na), np.zeros(na), -np.ones(na), np.ones(na),
                                   np.ones(na), a[:4]), (0.1,))
    fused.add(SELECTED_ROTATED, (np.zeros((1, 6, 6)), np.full(1, 6, dtype=np.int64),
                                 np.zeros((1, 6, 6)), frames, cols, B[6:]))
    six, three = np.zeros(6), np.zeros(3)
    fused.add(KINEMATIC_MOMENTUM, (six, six, six, six, three, three, three, three, np.zeros(3),
                                   np.array([1.0, 1e-3]), np.zeros((6, nv)), six, B[6:],
                                   b[6:]), (1.0, 0))
    q = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0])
    fused.add(POSTURE, (q, q.copy(), np.ones((2, nv)), np.zeros(nv), np.zeros(nv), np.zeros(nv),
                        np.zeros(nv), b[:nv]), (0,))
    live = np.zeros((2, 3))
    fused.add(INTERNAL_FORCE, (np.ones((2, 6)), np.zeros((2, 6)), np.zeros((2, 6, 6)),
                               np.array([0, 1], dtype=np.int64),
                               np.array([live[0].ctypes.data, live[1].ctypes.data],
                                        dtype=np.int64), np.zeros((2, 3)),
                               np.array([0, 6], dtype=np.int64), np.zeros((6, 12)),
                               np.zeros(6)))
    for kinematic in (1.0, 0.0):
        fused.add(COM, (three, three, three, three, three, three, three, three, np.zeros(3),
                        np.array([1.0, 1e-3]), np.zeros((3, nv)), three, three, B[:3], b[:3]),
                  (1.0, kinematic))
    fused.add(FRAME, (three, np.eye(3), three, np.eye(3), J, drift, vel, six, six, six, six,
                      B[:6], b[:6]), (0,))
    fused.run(A, a, np.ones(len(a)), np.zeros_like(A), np.zeros_like(a), B, b, np.ones(len(b)),
              np.zeros_like(B), np.zeros_like(b))
    _WARM_S = time.perf_counter() - start
    return _WARM_S
