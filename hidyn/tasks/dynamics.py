"""Physical-consistency constraints: equations of motion, torque and joint-acceleration limits.

Equations of motion (Eq. 1) ``M qdd + h = S^T tau + sum_c J_c^T lambda_c`` split into the
floating-base (Newton-Euler) rows, Eq. 13, and the actuated rows, Eq. 12. In the reduced
formulation Eq. 12 defines ``tau`` (Eq. 14) and only Eq. 13 is a constraint.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hidyn.errors import ConfigurationError, InputShapeError
from hidyn.tasks import fused_rows as fused
from hidyn.tasks import kernels
from hidyn.tasks.base import CONSTANT_ROWS, Blocks, Task, contact_columns

if TYPE_CHECKING:
    from hidyn.model.state import RobotState
    from hidyn.tasks.layout import VariableLayout

__all__ = ["FullDynamics", "JointAccelerationLimits", "NewtonEuler", "TorqueLimits"]


class NewtonEuler(Task):
    """Newton-Euler equations of the whole robot, Eq. 13 (6 equalities).

    ``M_l qdd + h_l - J_{c,l}^T lambda = 0`` with ``M_l = M[:6]``, ``h_l = h[:6]`` and
    ``J_{c,l}^T`` the first 6 rows of ``J_c^T`` (active contacts only).
    """

    def __init__(self, name: str = "newton_euler", weight: float | ArrayLike = 1.0) -> None:
        super().__init__(name, weight)

    def compute_blocks(self, state: RobotState, layout: VariableLayout) -> Blocks:
        lam = {c: -state.frame_jacobian(c)[:, :6].T for c in layout.active_contacts}
        return Blocks("equality", c=state.h[:6].copy(), qdd=state.M[:6, :].copy(), lam=lam)

    def row_counts(self, state: RobotState, layout: VariableLayout) -> tuple[int, int]:
        return 6, 0

    def prepare_rows(self, state, layout, B, b, A, a):
        return contact_columns(state, layout.active_contacts, layout)

    def write_rows(self, state, layout, B, b, A, a, prepared=None) -> None:
        frames, cols = prepared
        kernels.newton_euler_rows(state.M, state.h, state.stacked[0], frames, cols, B, b)

    def fused_rows(self, state, layout, B, b, A, a, prepared):
        if type(self).write_rows is not NewtonEuler.write_rows:
            return None
        frames, cols = prepared
        return fused.NEWTON_EULER, (state.M, state.h, state.stacked[0], frames, cols, B, b), ()


class FullDynamics(Task):
    """Actuated rows of the equations of motion, Eq. 12 (``na`` equalities, full layout only).

    ``M_u qdd + h_u - tau - J_{c,u}^T lambda = 0``. In the reduced layout ``tau`` is defined by
    this very equation (Eq. 14), so the task yields no rows there.
    """

    def __init__(self, name: str = "full_dynamics", weight: float | ArrayLike = 1.0) -> None:
        super().__init__(name, weight)

    def compute_blocks(self, state: RobotState, layout: VariableLayout) -> Blocks:
        if not layout.is_full:
            return Blocks.empty("equality")
        lam = {c: -state.frame_jacobian(c)[:, 6:].T for c in layout.active_contacts}
        return Blocks(
            "equality",
            c=state.h[6:].copy(),
            qdd=state.M[6:, :].copy(),
            lam=lam,
            tau=-np.eye(state.na),
        )

    def row_counts(self, state: RobotState, layout: VariableLayout) -> tuple[int, int]:
        return (state.na if layout.is_full else 0), 0

    def prepare_rows(self, state, layout, B, b, A, a):
        if layout.is_full:
            B[:, layout.tau] = -np.eye(state.na)

    def write_rows(self, state, layout, B, b, A, a, prepared=None) -> None:
        if not layout.is_full:
            return
        B[:, : state.nv] = state.M[6:]
        for c, s in layout.contact_slices:
            np.negative(state.frame_jacobian(c)[:, 6:].T, out=B[:, s])
        b[:] = state.h[6:]


class TorqueLimits(Task):
    """Actuation limits ``tau_min <= tau <= tau_max`` (``2 na`` inequalities, Sect. II-A).

    Written on the ``tau`` block, so the reduced layout substitutes Eq. 14 automatically.
    Joints whose limit is infinite get no row.

    The cascade holds its inequalities to its numerical tolerance, so a torque at an active
    bound can come out a little beyond it after a lower level's QP. ``back_off`` moves each
    finite bound inward by that fraction of its magnitude (the default well beyond that
    error), so that the torques of a feasible level stay within the bounds themselves and need
    no clipping.

    Args:
        tau_max: upper bounds [N·m], ``(na,)``; None: ``state.torque_limits`` (the model's
            effort limits).
        tau_min: lower bounds [N·m], ``(na,)``; None: ``-tau_max``.
        name: task name.
        weight: scalar weight (per-row weights are not meaningful once infinite rows drop).
        back_off: fraction of each finite bound's magnitude the rows keep inside it
            (0: the bounds as given), in [0, 1e-3].

    Raises:
        ConfigurationError: ``back_off`` out of range.
    """

    def __init__(
        self,
        tau_max: ArrayLike | None = None,
        tau_min: ArrayLike | None = None,
        name: str = "torque_limits",
        weight: float | ArrayLike = 1.0,
        back_off: float = 0.0,
    ) -> None:
        super().__init__(name, weight)
        if not 0.0 <= back_off <= 1e-3:
            raise ConfigurationError(f"task {name!r}: back_off must be in [0, 1e-3], got {back_off!r}")
        self.back_off = float(back_off)
        self._tau_max: NDArray[np.float64] | None = None
        self._tau_min: NDArray[np.float64] | None = None
        self._cache_key: tuple[bytes, bytes] | None = None
        self._C_tau = np.zeros((0, 0))
        self.set_limits(tau_max, tau_min)

    def _check(self, param: str, value: ArrayLike) -> NDArray[np.float64]:
        arr = np.array(value, dtype=float)
        if arr.ndim != 1:
            raise InputShapeError(f"task {self.name!r}: {param} must be 1-D, got shape {arr.shape}")
        if np.isnan(arr).any():
            raise ConfigurationError(f"task {self.name!r}: {param} holds NaN")
        return arr

    def set_limits(self, tau_max: ArrayLike | None, tau_min: ArrayLike | None = None) -> None:
        """Set the bounds [N·m] (None: model limits / ``-tau_max``); inf means unbounded.

        Raises:
            InputShapeError: not 1-D or sizes differ. ConfigurationError: NaN or min > max.
        """
        tmax = None if tau_max is None else self._check("tau_max", tau_max)
        tmin = None if tau_min is None else self._check("tau_min", tau_min)
        if tmax is not None and tmin is not None:
            if tmax.shape != tmin.shape:
                raise InputShapeError(
                    f"task {self.name!r}: tau_min {tmin.shape} and tau_max {tmax.shape} differ"
                )
            if (tmin > tmax).any():
                raise ConfigurationError(f"task {self.name!r}: tau_min must be <= tau_max")
        elif tmin is not None and tmax is None:
            raise ConfigurationError(f"task {self.name!r}: tau_min given without tau_max")
        self._tau_max, self._tau_min = tmax, tmin
        self._structure_changed()

    def bounds(self, state: RobotState) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(tau_min, tau_max)`` [N·m] of the rows for ``state`` (moved inward by
        :attr:`back_off`)."""
        tmax = state.torque_limits if self._tau_max is None else self._tau_max
        tmin = -tmax if self._tau_min is None else self._tau_min
        if tmax.shape != (state.na,):
            raise InputShapeError(
                f"task {self.name!r}: tau_max has shape {tmax.shape}, the robot has "
                f"na={state.na} joints"
            )
        if self.back_off > 0.0:
            b = self.back_off
            lo, up = np.array(tmin, dtype=float), np.array(tmax, dtype=float)
            finite_lo, finite_up = np.isfinite(lo), np.isfinite(up)
            lo[finite_lo] += b * np.abs(lo[finite_lo])
            up[finite_up] -= b * np.abs(up[finite_up])
            crossed = lo > up  # bounds closer than the back-off (both finite): their middle
            if crossed.any():
                lo[crossed] = up[crossed] = 0.5 * (tmin[crossed] + tmax[crossed])
            tmin, tmax = lo, up
        return tmin, tmax

    def compute_blocks(self, state: RobotState, layout: VariableLayout) -> Blocks:
        tmin, tmax = self.bounds(state)
        up = np.isfinite(tmax)
        lo = np.isfinite(tmin)
        key = (up.tobytes(), lo.tobytes())
        if self._cache_key != key:  # selection rows built once per set of finite bounds
            eye = np.eye(state.na)
            self._C_tau = np.vstack([eye[up], -eye[lo]])
            self._cache_key = key
        # tau - tau_max <= 0 ; -tau + tau_min <= 0
        c = np.concatenate([-tmax[up], tmin[lo]])
        return Blocks("inequality", c=c, tau=self._C_tau)

    def row_counts(self, state: RobotState, layout: VariableLayout) -> tuple[int, int]:
        tmin, tmax = self.bounds(state)
        return 0, int(np.isfinite(tmax).sum() + np.isfinite(tmin).sum())

    def prepare_rows(self, state, layout, B, b, A, a):
        tmin, tmax = self.bounds(state)
        up, lo = np.isfinite(tmax), np.isfinite(tmin)
        nu = int(up.sum())
        rows = np.concatenate([np.flatnonzero(up), np.flatnonzero(lo)])  # tau_j of each row
        bound = np.concatenate([-tmax[up], tmin[lo]])
        if layout.is_full:  # constant rows: selection of tau, -tau_max / tau_min
            eye = np.eye(state.na)
            A[:, layout.tau] = np.vstack([eye[up], -eye[lo]])
            a[:] = bound
        frames, cols = contact_columns(state, layout.active_contacts, layout)
        return rows.astype(np.int64), nu, bound, frames, cols

    def write_rows(self, state, layout, B, b, A, a, prepared=None) -> None:
        if layout.is_full:
            return
        # Eq. 14 substituted: tau = M_u qdd + h_u - J_u^T lambda, rows +-tau_j
        joints, nu, bound, frames, cols = prepared
        kernels.torque_limit_rows(state.M, state.h, state.stacked[0], frames, cols, joints, nu,
                                  bound, A, a)

    def fused_rows(self, state, layout, B, b, A, a, prepared):
        if type(self).write_rows is not TorqueLimits.write_rows:
            return None
        if layout.is_full:
            return CONSTANT_ROWS
        joints, nu, bound, frames, cols = prepared
        return (fused.TORQUE_LIMITS,
                (state.M, state.h, state.stacked[0], frames, cols, joints, bound, A, a), (nu,))


class JointAccelerationLimits(Task):
    """Joint accelerations bounded by the distance to the position limits (``2 na`` inequalities).

    For each actuated joint, the acceleration that, held constant for a horizon ``T``, brings
    the joint exactly onto its limit is (from ``q + v T + qdd T²/2 = q_lim``)::

        qdd_max = clip(2 (q_max - q - v T) / T², -a_abs, a_abs)
        qdd_min = clip(2 (q_min - q - v T) / T², -a_abs, a_abs)

    and the rows are ``qdd_j - qdd_max <= 0``, ``qdd_min - qdd_j <= 0``. Clipping is monotone,
    so ``qdd_min <= qdd_max`` always holds (the set is never empty); joints without position
    limits get ``±a_abs``.

    Args:
        horizon: ``T`` [s], > 0.
        max_acceleration: ``a_abs`` [rad/s²], > 0, scalar or ``(na,)``.
        q_min: lower position limits [rad], ``(na,)``; None: the model's.
        q_max: upper position limits [rad], ``(na,)``; None: the model's.
        name: task name. weight: row weight.
    """

    def __init__(
        self,
        horizon: float = 0.1,
        max_acceleration: float | ArrayLike = 200.0,
        q_min: ArrayLike | None = None,
        q_max: ArrayLike | None = None,
        name: str = "joint_acceleration_limits",
        weight: float | ArrayLike = 1.0,
    ) -> None:
        super().__init__(name, weight)
        self.horizon = horizon
        self.max_acceleration = max_acceleration  # type: ignore[assignment]
        self._q_min = None if q_min is None else np.array(q_min, dtype=float)
        self._q_max = None if q_max is None else np.array(q_max, dtype=float)
        self._selection: NDArray[np.float64] | None = None

    @property
    def horizon(self) -> float:
        """Look-ahead horizon ``T`` [s]."""
        return self._horizon

    @horizon.setter
    def horizon(self, value: float) -> None:
        value = float(value)
        if not np.isfinite(value) or value <= 0:
            raise ConfigurationError(f"task {self.name!r}: horizon must be > 0 [s], got {value}")
        self._horizon = value
        self._structure_changed()  # a stack's compiled plan holds it

    @property
    def max_acceleration(self) -> NDArray[np.float64]:
        """Absolute clip ``a_abs`` [rad/s²]."""
        return self._a_abs

    @max_acceleration.setter
    def max_acceleration(self, value: float | ArrayLike) -> None:
        arr = np.array(value, dtype=float)
        if arr.ndim > 1 or not np.isfinite(arr).all() or (arr <= 0).any():
            raise ConfigurationError(
                f"task {self.name!r}: max_acceleration must be finite and > 0 [rad/s²], got {arr}"
            )
        self._a_abs = arr
        self._structure_changed()

    def bounds(self, state: RobotState) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(qdd_min, qdd_max)`` [rad/s²] for the current state, ``(na,)`` each."""
        q_min = state.joint_position_lower if self._q_min is None else self._q_min
        q_max = state.joint_position_upper if self._q_max is None else self._q_max
        if q_min.shape != (state.na,) or q_max.shape != (state.na,):
            raise InputShapeError(f"task {self.name!r}: q_min/q_max must have shape ({state.na},)")
        # Unbounded joints carry ±inf limits (RobotState), which clip to ±a_abs.
        rows = np.empty(2 * state.na)
        kernels.joint_acceleration_rows(state.q_joints, state.v_joints,
                                        np.ascontiguousarray(q_min, dtype=float),
                                        np.ascontiguousarray(q_max, dtype=float),
                                        self._horizon, self._per_joint(state.na), rows)
        return rows[state.na:], -rows[: state.na]

    def _per_joint(self, na: int) -> NDArray[np.float64]:
        """``a_abs`` as an ``(na,)`` array."""
        a = self._a_abs
        return np.full(na, float(a)) if a.ndim == 0 else a

    def compute_blocks(self, state: RobotState, layout: VariableLayout) -> Blocks:
        qdd_min, qdd_max = self.bounds(state)
        na, nv = state.na, state.nv
        C = self._selection
        if C is None or C.shape != (2 * na, nv):  # built once per robot
            C = np.zeros((2 * na, nv))
            C[:na, 6:] = np.eye(na)
            C[na:, 6:] = -np.eye(na)
            self._selection = C
        return Blocks("inequality", c=np.concatenate([-qdd_max, qdd_min]), qdd=C)

    def row_counts(self, state: RobotState, layout: VariableLayout) -> tuple[int, int]:
        return 0, 2 * state.na

    def prepare_rows(self, state, layout, B, b, A, a):
        na, nv = state.na, state.nv
        A[:na, 6:nv] = np.eye(na)
        A[na:, 6:nv] = -np.eye(na)
        q_min = state.joint_position_lower if self._q_min is None else self._q_min
        q_max = state.joint_position_upper if self._q_max is None else self._q_max
        if q_min.shape != (na,) or q_max.shape != (na,):
            raise InputShapeError(f"task {self.name!r}: q_min/q_max must have shape ({na},)")
        return (np.ascontiguousarray(q_min, dtype=float), np.ascontiguousarray(q_max, dtype=float),
                self._per_joint(na))

    def write_rows(self, state, layout, B, b, A, a, prepared=None) -> None:
        q_min, q_max, a_abs = prepared
        kernels.joint_acceleration_rows(state.q_joints, state.v_joints, q_min, q_max,
                                        self._horizon, a_abs, a)

    def fused_rows(self, state, layout, B, b, A, a, prepared):
        if type(self).write_rows is not JointAccelerationLimits.write_rows:
            return None
        q_min, q_max, a_abs = prepared
        return (fused.JOINT_ACCELERATION,
                (state.q_joints, state.v_joints, q_min, q_max, a_abs, a), (self._horizon,))
