"""Arrays passed to compiled kernels by address: one small table instead of many arguments.

A numba call unboxes every array argument, so a kernel that reads thirty buffers pays thirty
unboxings before it starts. Buffers that live as long as their owner
(the robot state's arrays, views of Pinocchio's data, a stack plan's rows) can instead be
passed once as a table of addresses and shapes, and rebuilt inside the kernel as arrays over
the same memory (:func:`numba.carray` / :func:`numba.farray`). The owner keeps a reference to
every array whose address it puts in a table, so no address outlives its array.
"""

from __future__ import annotations

from collections.abc import Sequence

import numba as nb
import numpy as np
from numba.core import types
from numba.extending import intrinsic

__all__ = ["address_table", "array1", "array2", "array3", "float_pointer", "fortran_array2",
           "int_array1", "int_pointer", "uint8_array2"]


def _pointer_to(element):
    """An intrinsic that takes an int64 address as an ``element*``."""

    @intrinsic
    def as_pointer(typingctx, address):
        if not isinstance(address, types.Integer):
            return None
        signature = types.CPointer(element)(address)

        def codegen(context, builder, sig, args):
            return builder.inttoptr(args[0], context.get_value_type(sig.return_type))

        return signature, codegen

    return as_pointer


float_pointer = _pointer_to(types.float64)
int_pointer = _pointer_to(types.int64)
uint8_pointer = _pointer_to(types.uint8)


@nb.njit(cache=True, nogil=True, inline="always")
def array1(addr, dims, i):
    """Entry ``i`` of the table: a C-ordered float64 vector."""
    return nb.carray(float_pointer(addr[i]), (dims[i, 0],))


@nb.njit(cache=True, nogil=True, inline="always")
def array2(addr, dims, i):
    """Entry ``i``: a C-ordered float64 matrix."""
    return nb.carray(float_pointer(addr[i]), (dims[i, 0], dims[i, 1]))


@nb.njit(cache=True, nogil=True, inline="always")
def fortran_array2(addr, dims, i):
    """Entry ``i``: a column-major float64 matrix (Eigen's, through eigenpy)."""
    return nb.farray(float_pointer(addr[i]), (dims[i, 0], dims[i, 1]))


@nb.njit(cache=True, nogil=True, inline="always")
def array3(addr, dims, i):
    """Entry ``i``: a C-ordered float64 array of three dimensions."""
    return nb.carray(float_pointer(addr[i]), (dims[i, 0], dims[i, 1], dims[i, 2]))


@nb.njit(cache=True, nogil=True, inline="always")
def int_array1(addr, dims, i):
    """Entry ``i``: a C-ordered int64 vector."""
    return nb.carray(int_pointer(addr[i]), (dims[i, 0],))


@nb.njit(cache=True, nogil=True, inline="always")
def uint8_array2(addr, dims, i):
    """Entry ``i``: a C-ordered uint8 matrix."""
    return nb.carray(uint8_pointer(addr[i]), (dims[i, 0], dims[i, 1]))


_DTYPES = (np.dtype(np.float64), np.dtype(np.int64), np.dtype(np.uint8))


def address_table(arrays: Sequence[np.ndarray], fortran: Sequence[bool] | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """``(addresses (n,) int64, shapes (n, 3) int64)`` of ``arrays`` (1-3 dimensions; float64,
    int64 or uint8; C-ordered, or column-major where ``fortran[k]``).

    Raises:
        ValueError: an array of another type, rank or memory order (its kernel would read
            the wrong memory).
    """
    fortran = fortran if fortran is not None else [False] * len(arrays)
    for k, (x, f) in enumerate(zip(arrays, fortran, strict=True)):
        ok = (isinstance(x, np.ndarray) and x.dtype in _DTYPES and 1 <= x.ndim <= 3
              and (x.flags.f_contiguous if f else x.flags.c_contiguous))
        if not ok:
            raise ValueError(f"array {k} cannot be passed by address: "
                             f"{getattr(x, 'dtype', type(x))}, shape {getattr(x, 'shape', '?')}, "
                             f"{'column-major' if f else 'C-ordered'} expected")
    addr = np.array([x.ctypes.data for x in arrays], dtype=np.int64)
    dims = np.array([tuple(x.shape) + (1,) * (3 - x.ndim) for x in arrays],
                    dtype=np.int64).reshape(-1, 3)
    return addr, dims
