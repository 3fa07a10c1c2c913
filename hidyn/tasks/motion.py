"""Motion tasks: centroidal momentum (Eqs. 16-19), centre of mass, posture, Cartesian frame.

Each is a PD controller producing a reference (momentum rate, CoM / frame / joint
acceleration) and the equality rows that ask the robot to realise it. Gains and targets are
settable at any time; they are validated in the setters.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from hidyn.errors import ConfigurationError, InputShapeError
from hidyn.tasks import fused_rows as fused
from hidyn.tasks import kernels
from hidyn.tasks.base import Blocks, Task, check_gain, check_vector

if TYPE_CHECKING:
    from hidyn.model.state import RobotState
    from hidyn.tasks.layout import VariableLayout

__all__ = ["CoMTask", "FrameTask", "MomentumTask", "PostureTask", "skew"]

Mode = Literal["kinematic", "force"]
Components = Literal["both", "linear", "angular"]

_COMPONENT_ROWS = {"both": slice(0, 6), "linear": slice(0, 3), "angular": slice(3, 6)}


def skew(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """``[x]×`` such that ``[x]× y = x × y``."""
    return np.array([[0.0, -x[2], x[1]], [x[2], 0.0, -x[0]], [-x[1], x[0], 0.0]])


def _check_mode(owner: str, mode: str) -> Mode:
    if mode not in ("kinematic", "force"):
        raise ConfigurationError(
            f"task {owner!r}: mode must be 'kinematic' or 'force', got {mode!r}"
        )
    return mode  # type: ignore[return-value]


def momentum_rate_from_wrenches(
    state: RobotState, layout: VariableLayout
) -> tuple[dict[str, NDArray[np.float64]], NDArray[np.float64]]:
    """Eq. 19 as blocks: ``ḣ_G = sum_c G_c lambda_c + [m g; 0]``.

    ``G_c = [[I, 0], [[x_c - x_G]×, I]]`` maps the LWA wrench at the contact frame origin
    ``x_c`` to the wrench about the CoM ``x_G`` (world axes).

    Returns:
        ``({contact: G_c (6, 6)}, [m g; 0] (6,))``.
    """
    xG = state.com
    lam = {}
    for c in layout.active_contacts:
        G = np.eye(6)
        G[3:, :3] = skew(state.frame_placement(c).translation - xG)
        lam[c] = G
    gravity_wrench = np.zeros(6)
    gravity_wrench[:3] = state.mass * state.gravity
    return lam, gravity_wrench


class _Integral:
    """Clamped integral action on a 3-D error, advanced once per compute.

    Returns ``I * ∫ e dt`` [m/s²], each component clamped to ``±limit`` [m/s²] (anti-windup:
    the integral only has to cancel a small steady bias such as unmodelled mass, and must not
    store up a large push).
    """

    def __init__(self, owner: str, gain: float | ArrayLike, limit: float, dt: float) -> None:
        self.gain = check_gain(owner, "I", gain, 3)
        if not (np.isfinite(limit) and limit >= 0):
            raise ConfigurationError(f"task {owner!r}: integral_limit must be >= 0, got {limit}")
        if not (np.isfinite(dt) and dt > 0):
            raise ConfigurationError(f"task {owner!r}: dt must be > 0 [s], got {dt}")
        #: ``[limit, dt]``, one array (a stack's compiled plan reads it by address)
        self.limit_dt = np.array([float(limit), float(dt)])
        self.value = np.zeros(3)  # I * integral [m/s²]

    @property
    def limit(self) -> float:
        """Clamp of each component [m/s²]."""
        return float(self.limit_dt[0])

    @limit.setter
    def limit(self, value: float) -> None:
        self.limit_dt[0] = float(value)

    @property
    def dt(self) -> float:
        """Integration step [s]."""
        return float(self.limit_dt[1])

    @dt.setter
    def dt(self, value: float) -> None:
        self.limit_dt[1] = float(value)

    def update(self, error: NDArray[np.float64]) -> NDArray[np.float64]:
        if not self.gain.any():
            return np.zeros(3)
        kernels.advance_integral(self.value, self.gain, np.ascontiguousarray(error, dtype=float),
                                 self.dt, self.limit)
        return self.value.copy()

    def reset(self) -> None:
        """Forget the accumulated error."""
        self.value[:] = 0.0


class _Gain:
    """A task gain: a scalar or ``size``-vector, finite, >= 0 (validated when set), read as a
    ``(size,)`` array. Stored as ``_<name>``, the attribute the row kernels read; once set, a
    new value is copied into that same array (a stack's compiled plan reads it by address), so
    an array read from the attribute follows later settings, and writing into that array sets
    the value without the setter's validation (for a caller that has checked the value, e.g.
    a target written every tick)."""

    def __init__(self, size: int, doc: str) -> None:
        self.size, self.__doc__ = size, doc

    def __set_name__(self, owner: type, name: str) -> None:
        self.name, self.attr = name, "_" + name

    def __get__(self, task: Task | None, owner: type | None = None) -> NDArray[np.float64]:
        if task is None:
            return self  # type: ignore[return-value]  # the descriptor itself, for help()
        return getattr(task, self.attr)  # type: ignore[no-any-return]

    def __set__(self, task: Task, value: float | ArrayLike) -> None:
        self._store(task, check_gain(task.name, self.name, value, self.size))

    def _store(self, task: Task, checked: NDArray[np.float64]) -> None:
        current = task.__dict__.get(self.attr)
        if isinstance(current, np.ndarray) and current.shape == checked.shape:
            np.copyto(current, checked)
        else:
            setattr(task, self.attr, checked)


class _Target(_Gain):
    """A task target: a finite ``size``-vector (validated when set, copied into the same array
    as a gain is)."""

    def __set__(self, task: Task, value: ArrayLike) -> None:
        current = task.__dict__.get(self.attr)  # validated straight into it: 0.6 us a target
        checked = check_vector(task.name, self.name, value, self.size,
                               out=current if isinstance(current, np.ndarray) else None)
        if checked is not current:
            setattr(task, self.attr, checked)


class _CoMFeedback(Task):
    """What :class:`MomentumTask` and :class:`CoMTask` share: the realisation ``mode``, the CoM
    gain ``P``, the desired CoM (captured at the first compute when not set) and the clamped
    integral on the CoM error."""

    P = _Gain(3, "CoM position gain [1/s²], ``(3,)``.")
    com_des = _Target(3, "Desired CoM [m] (None until set or captured).")

    def __init__(
        self,
        name: str,
        weight: float | ArrayLike,
        mode: Mode,
        P: float | ArrayLike,
        D: float | ArrayLike,
        com_des: ArrayLike | None,
        I: float | ArrayLike,
        integral_limit: float,
        dt: float,
    ) -> None:
        super().__init__(name, weight)
        self.mode = mode
        self.P = P
        self.D = D  # type: ignore[attr-defined]  # the derivative gain, sized by each task
        self.integral = _Integral(self.name, I, integral_limit, dt)
        self._com_des: NDArray[np.float64] | None = None
        if com_des is not None:
            self.com_des = com_des

    @property
    def mode(self) -> Mode:
        """``"kinematic"`` (Eq. 18; the CoM task: ``J_com`` rows) or ``"force"`` (Eq. 19)."""
        return self._mode

    @mode.setter
    def mode(self, value: Mode) -> None:
        self._mode = _check_mode(self.name, value)
        self._structure_changed()

    def _capture_com_des(self, state: RobotState) -> None:
        if self._com_des is None:
            self._com_des = state.com.copy()


class MomentumTask(_CoMFeedback):
    """PD control of the centroidal momentum, Eq. 17, realised by Eq. 18 or Eq. 19.

    ``ḣ_ref = [P ⊙ m (x_G,des - x_G); 0] + D ⊙ (h_des - h) + ḣ_des`` (Eq. 17), then either

    * ``mode="kinematic"`` (Eq. 18): ``H_G qdd + Ḣ_G v - ḣ_ref = 0``;
    * ``mode="force"`` (Eq. 19): ``sum_c G_c lambda_c + [m g; 0] - ḣ_ref = 0``.

    ``components`` selects the linear rows (3), the angular rows (3) or both (6).

    Args:
        P: CoM gain [1/s²], scalar or 3-vector (Eq. 17 uses it on the linear part only).
        D: momentum gain [1/s], scalar or 6-vector.
        mode: ``"kinematic"`` (Table II) or ``"force"``.
        components: ``"both"``, ``"linear"`` or ``"angular"``.
        com_des: desired CoM [m]; None: the CoM at the first compute.
        h_des: desired momentum [kg·m/s, kg·m²/s], 6-vector (default 0).
        hdot_des: feed-forward momentum rate [N, N·m], 6-vector (default 0).
        name: task name. weight: row weight.
    """

    D = _Gain(6, "Momentum gain [1/s], ``(6,)``.")
    h_des = _Target(6, "Desired centroidal momentum, ``(6,)``.")
    hdot_des = _Target(6, "Feed-forward momentum rate, ``(6,)``.")

    def __init__(
        self,
        P: float | ArrayLike = 25.0,
        D: float | ArrayLike = 10.0,
        mode: Mode = "kinematic",
        components: Components = "both",
        com_des: ArrayLike | None = None,
        h_des: ArrayLike | None = None,
        hdot_des: ArrayLike | None = None,
        name: str = "momentum",
        weight: float | ArrayLike = 1.0,
        I: float | ArrayLike = 0.0,
        integral_limit: float = 0.5,
        dt: float = 0.001,
    ) -> None:
        super().__init__(name, weight, mode, P, D, com_des, I, integral_limit, dt)
        self.components = components
        self.h_des = np.zeros(6) if h_des is None else h_des
        self.hdot_des = np.zeros(6) if hdot_des is None else hdot_des

    @property
    def components(self) -> Components:
        """Controlled rows: ``"both"``, ``"linear"`` or ``"angular"``."""
        return self._components

    @components.setter
    def components(self, value: Components) -> None:
        if value not in _COMPONENT_ROWS:
            raise ConfigurationError(
                f"task {self.name!r}: components must be 'both', 'linear' or 'angular', got {value!r}"
            )
        self._components = value
        self._structure_changed()

    def reference(self, state: RobotState) -> NDArray[np.float64]:
        """``ḣ_ref`` of Eq. 17 [N, N·m], ``(6,)``."""
        self._capture_com_des(state)
        hdot = np.empty(6)
        integral = self.integral
        kernels.momentum_rate_reference(self._D, self._h_des, state.centroidal_momentum,
                                        self._hdot_des, self._com_des, state.com, state.mass,
                                        self._P, integral.gain, integral.value, integral.limit,
                                        integral.dt, hdot)
        return hdot

    def compute_blocks(self, state: RobotState, layout: VariableLayout) -> Blocks:
        rows = _COMPONENT_ROWS[self._components]
        hdot_ref = self.reference(state)
        if self._mode == "kinematic":  # Eq. 18
            return Blocks(
                "equality",
                c=state.centroidal_drift[rows] - hdot_ref[rows],
                qdd=state.centroidal_momentum_matrix[rows].copy(),
            )
        lam, gravity_wrench = momentum_rate_from_wrenches(state, layout)  # Eq. 19
        return Blocks(
            "equality",
            c=gravity_wrench[rows] - hdot_ref[rows],
            lam={c: G[rows] for c, G in lam.items()},
        )

    def row_counts(self, state: RobotState, layout: VariableLayout) -> tuple[int, int]:
        rows = _COMPONENT_ROWS[self._components]
        return rows.stop - rows.start, 0

    def prepare_rows(self, state, layout, B, b, A, a):
        rows = _COMPONENT_ROWS[self._components]
        if self._mode == "force":  # the identity blocks of G_c (Eq. 19)
            for _c, s in layout.contact_slices:
                B[:, s] = np.eye(6)[rows]
        return rows

    def fused_rows(self, state, layout, B, b, A, a, prepared):
        if (self._mode != "kinematic" or type(self).reference is not MomentumTask.reference
                or type(self).write_rows is not MomentumTask.write_rows):
            return None
        self._capture_com_des(state)  # now, not at the first write: the plan holds its address
        integral = self.integral
        return (fused.KINEMATIC_MOMENTUM,
                (self._D, self._h_des, state.centroidal_momentum, self._hdot_des, self._com_des,
                 state.com, self._P, integral.gain, integral.value, integral.limit_dt,
                 state.centroidal_momentum_matrix, state.centroidal_drift, B, b),
                (state.mass, prepared.start))

    def write_rows(self, state, layout, B, b, A, a, prepared=None) -> None:
        rows = prepared
        if self._mode == "kinematic" and type(self).reference is MomentumTask.reference:
            # Eq. 18 with Eq. 17 in one compiled pass (a subclass's own reference: below)
            self._capture_com_des(state)
            integral = self.integral
            kernels.kinematic_momentum_rows(
                self._D, self._h_des, state.centroidal_momentum, self._hdot_des, self._com_des,
                state.com, state.mass, self._P, integral.gain, integral.value, integral.limit,
                integral.dt, state.centroidal_momentum_matrix, state.centroidal_drift,
                rows.start, B, b)
            return
        hdot_ref = self.reference(state)
        if self._mode == "kinematic":  # Eq. 18
            B[:, : state.nv] = state.centroidal_momentum_matrix[rows]
            np.subtract(state.centroidal_drift[rows], hdot_ref[rows], out=b)
            return
        # Eq. 19: rows of sum_c G_c lambda_c + [m g; 0] - hdot_ref; G_c's lower-left block is
        # [x_c - x_G]x, on the forces
        xG = state.com
        for c, s in layout.contact_slices:
            if rows.stop > 3:
                S = skew(state.frame_placement(c).translation - xG)
                B[3 - rows.start :, s.start : s.start + 3] = S
        b[:] = -hdot_ref[rows]
        if rows.start == 0:
            b[:3] += state.mass * state.gravity


class CoMTask(_CoMFeedback):
    """PD control of the centre of mass (3 equalities).

    ``ẍ_ref = ẍ_des + D ⊙ (ẋ_des - ẋ_G) + P ⊙ (x_des - x_G)``, realised either as

    * ``mode="force"`` (Eq. 19, linear rows; Table III): ``sum_c f_c + m g - m ẍ_ref = 0`` [N];
    * ``mode="kinematic"``: ``J_com qdd + J̇_com v - ẍ_ref = 0`` [m/s²].

    Args:
        P: [1/s²], D: [1/s]; scalars or 3-vectors.
        mode: ``"force"`` (default, as in the paper) or ``"kinematic"``.
        com_des: desired CoM [m]; None: the CoM at the first compute.
        vcom_des: desired CoM velocity [m/s] (default 0).
        acom_des: feed-forward CoM acceleration [m/s²] (default 0).
        I: integral gain [1/s³] on the CoM error (0: the paper's PD), which removes the steady
            sag that unmodelled mass causes.
        integral_limit: bound on each component of the integral term [m/s²] (anti-windup).
        dt: control period [s] (the integral advances by dt at each compute).
        name: task name. weight: row weight.
    """

    D = _Gain(3, "Velocity gain [1/s], ``(3,)``.")
    vcom_des = _Target(3, "Desired CoM velocity [m/s].")
    acom_des = _Target(3, "Feed-forward CoM acceleration [m/s²].")

    def __init__(
        self,
        P: float | ArrayLike = 25.0,
        D: float | ArrayLike = 10.0,
        mode: Mode = "force",
        com_des: ArrayLike | None = None,
        vcom_des: ArrayLike | None = None,
        acom_des: ArrayLike | None = None,
        name: str = "com",
        weight: float | ArrayLike = 1.0,
        I: float | ArrayLike = 0.0,
        integral_limit: float = 0.5,
        dt: float = 0.001,
    ) -> None:
        super().__init__(name, weight, mode, P, D, com_des, I, integral_limit, dt)
        self.vcom_des = np.zeros(3) if vcom_des is None else vcom_des
        self.acom_des = np.zeros(3) if acom_des is None else acom_des

    def set_target(
        self,
        com: ArrayLike,
        velocity: ArrayLike | None = None,
        acceleration: ArrayLike | None = None,
    ) -> None:
        """Set position [m], velocity [m/s] and acceleration [m/s²] targets at once."""
        self.com_des = com
        self.vcom_des = np.zeros(3) if velocity is None else velocity
        self.acom_des = np.zeros(3) if acceleration is None else acceleration

    def reference(self, state: RobotState) -> NDArray[np.float64]:
        """``ẍ_ref`` [m/s²], ``(3,)``."""
        self._capture_com_des(state)
        xdd = np.empty(3)
        integral = self.integral
        kernels.com_acceleration_reference(self._acom_des, self._D, self._vcom_des,
                                           state.com_velocity, self._P, self._com_des, state.com,
                                           integral.gain, integral.value, integral.limit,
                                           integral.dt, xdd)
        return xdd

    def compute_blocks(self, state: RobotState, layout: VariableLayout) -> Blocks:
        xdd_ref = self.reference(state)
        if self._mode == "kinematic":
            return Blocks("equality", c=state.com_drift - xdd_ref, qdd=state.com_jacobian.copy())
        lam = {}
        for c in layout.active_contacts:
            block = np.zeros((3, 6))
            block[:, :3] = np.eye(3)
            lam[c] = block
        return Blocks("equality", c=state.mass * (state.gravity - xdd_ref), lam=lam)

    def row_counts(self, state: RobotState, layout: VariableLayout) -> tuple[int, int]:
        return 3, 0

    def prepare_rows(self, state, layout, B, b, A, a):
        if self._mode == "force":  # sum of the contact forces
            for _c, s in layout.contact_slices:
                B[:, s.start : s.start + 3] = np.eye(3)

    def fused_rows(self, state, layout, B, b, A, a, prepared):
        if (type(self).reference is not CoMTask.reference
                or type(self).write_rows is not CoMTask.write_rows):
            return None
        self._capture_com_des(state)  # now, not at the first write: the plan holds its address
        integral = self.integral
        return (fused.COM,
                (self._acom_des, self._D, self._vcom_des, state.com_velocity, self._P,
                 self._com_des, state.com, integral.gain, integral.value, integral.limit_dt,
                 state.com_jacobian, state.com_drift, state.gravity, B, b),
                (state.mass, float(self._mode == "kinematic")))

    def write_rows(self, state, layout, B, b, A, a, prepared=None) -> None:
        xdd_ref = self.reference(state)
        if self._mode == "kinematic":
            B[:, : state.nv] = state.com_jacobian
            np.subtract(state.com_drift, xdd_ref, out=b)
        else:
            np.subtract(state.gravity, xdd_ref, out=b)
            b *= state.mass


class PostureTask(Task):
    """PD posture regulariser on the joints and the floating base (``na`` + 6 equalities).

    ``qdd - (P ⊙ e + D ⊙ (v_ref - v) + a_ref) = 0`` with ``e = q_ref ⊖ q``
    (``pin.difference``): for the joints ``q_ref - q``, for the base ``log6(oMb⁻¹ oMb_ref)`` in
    the LOCAL base frame, matching ``v``. The paper's "14 + 6 eq" (Tables II-III) is 14 joint
    rows plus these 6 base rows; by default the base position is not servoed (zero gains, the
    rows then damp nothing and only ask for zero base linear acceleration) while its orientation
    is.

    Args:
        q_ref: reference configuration, ``(nq,)`` (base pose and joints).
        P: joint stiffness gains [1/s²], scalar or ``(na,)``.
        D: joint damping gains [1/s], scalar or ``(na,)``.
        base_P: base stiffness gains, scalar or 6-vector ``[linear; angular]``
            (default ``[0, 0, 0, P, P, P]`` from a joint scalar).
        base_D: base damping gains, scalar or 6-vector ``[linear; angular]``
            (default ``[0, 0, 0, D, D, D]`` from a joint scalar).
        include_base: add the 6 base rows (default True).
        name: task name. weight: row weight.
    """

    def __init__(
        self,
        q_ref: ArrayLike,
        P: float | ArrayLike = 100.0,
        D: float | ArrayLike = 20.0,
        base_P: float | ArrayLike | None = None,
        base_D: float | ArrayLike | None = None,
        include_base: bool = True,
        name: str = "posture",
        weight: float | ArrayLike = 1.0,
    ) -> None:
        super().__init__(name, weight)
        self.q_ref = q_ref  # type: ignore[assignment]
        na = self._q_ref.shape[0] - 7
        self.P = P  # type: ignore[assignment]
        self.D = D  # type: ignore[assignment]
        p0 = float(np.mean(self._P)) if na else 0.0
        d0 = float(np.mean(self._D)) if na else 0.0
        self.base_P = [0, 0, 0, p0, p0, p0] if base_P is None else base_P  # type: ignore[assignment]
        self.base_D = [0, 0, 0, d0, d0, d0] if base_D is None else base_D  # type: ignore[assignment]
        self.include_base = include_base
        self._v_ref = np.zeros(na + 6)
        self._a_ref = np.zeros(na + 6)

    @property
    def include_base(self) -> bool:
        """Whether the 6 base rows are part of the task."""
        return self._include_base

    @include_base.setter
    def include_base(self, value: bool) -> None:
        self._include_base = bool(value)
        self._structure_changed()

    @property
    def na(self) -> int:
        """Number of actuated joints of the reference."""
        return int(self._q_ref.shape[0] - 7)

    @property
    def q_ref(self) -> NDArray[np.float64]:
        """Reference configuration, ``(nq,)`` (quaternion normalised)."""
        return self._q_ref

    @q_ref.setter
    def q_ref(self, value: ArrayLike) -> None:
        q = check_vector(self.name, "q_ref", value)
        if q.shape[0] < 7:
            raise InputShapeError(
                f"task {self.name!r}: q_ref must hold a free-flyer pose (7) and the joints, "
                f"got shape {q.shape}"
            )
        if hasattr(self, "_q_ref") and q.shape != self._q_ref.shape:
            raise InputShapeError(
                f"task {self.name!r}: q_ref must have shape {self._q_ref.shape}, got {q.shape}"
            )
        norm = np.linalg.norm(q[3:7])
        if norm < 1e-9:
            raise ConfigurationError(f"task {self.name!r}: q_ref has a zero base quaternion")
        q[3:7] /= norm
        if hasattr(self, "_q_ref"):  # into the same array: a stack's compiled plan reads it
            np.copyto(self._q_ref, q)
        else:
            self._q_ref = q

    def set_velocity_reference(self, v_ref: ArrayLike, a_ref: ArrayLike | None = None) -> None:
        """Reference velocity ``(nv,)`` and feed-forward acceleration ``(nv,)`` (default 0)."""
        nv = self.na + 6
        v_ref = check_vector(self.name, "v_ref", v_ref, nv)
        a_ref = np.zeros(nv) if a_ref is None else check_vector(self.name, "a_ref", a_ref, nv)
        np.copyto(self._v_ref, v_ref)  # into the same arrays: a compiled plan reads them
        np.copyto(self._a_ref, a_ref)

    @property
    def P(self) -> NDArray[np.float64]:
        """Joint position gains [1/s²], ``(na,)``."""
        return self._P

    @P.setter
    def P(self, value: float | ArrayLike) -> None:
        self._P = check_gain(self.name, "P", value, self.na)
        self._update_gains()

    @property
    def D(self) -> NDArray[np.float64]:
        """Joint velocity gains [1/s], ``(na,)``."""
        return self._D

    @D.setter
    def D(self, value: float | ArrayLike) -> None:
        self._D = check_gain(self.name, "D", value, self.na)
        self._update_gains()

    @property
    def base_P(self) -> NDArray[np.float64]:
        """Base gains ``[linear; angular]`` [1/s²], ``(6,)``."""
        return self._base_P

    @base_P.setter
    def base_P(self, value: float | ArrayLike) -> None:
        self._base_P = check_gain(self.name, "base_P", value, 6)
        self._update_gains()

    @property
    def base_D(self) -> NDArray[np.float64]:
        """Base damping ``[linear; angular]`` [1/s], ``(6,)``."""
        return self._base_D

    @base_D.setter
    def base_D(self, value: float | ArrayLike) -> None:
        self._base_D = check_gain(self.name, "base_D", value, 6)
        self._update_gains()

    def _update_gains(self) -> None:
        """``[base; joints]`` position and velocity gains, rows of one ``(2, nv)`` array
        written in place (a stack's compiled plan reads it), once all four gains are set."""
        parts = [getattr(self, k, None) for k in ("_base_P", "_P", "_base_D", "_D")]
        if any(x is None for x in parts):
            self._gains = None
            return
        rows = getattr(self, "_gain_rows", None)
        if rows is None:
            rows = self._gain_rows = np.empty((2, 6 + self.na))
        rows[0, :6], rows[0, 6:], rows[1, :6], rows[1, 6:] = parts
        self._gains = (rows[0], rows[1])

    def fused_rows(self, state, layout, B, b, A, a, prepared):
        if (type(self).reference is not PostureTask.reference
                or type(self).write_rows is not PostureTask.write_rows or self._gains is None
                or state.nq != self._q_ref.shape[0] or not _one_coordinate_joints(state.model)):
            return None
        error = np.zeros(state.nv)  # q_ref - q, written by the compiled call
        return (fused.POSTURE,
                (state.q, self._q_ref, self._gain_rows, self._v_ref, state.v, self._a_ref, error,
                 b), (prepared.start,))

    def reference(self, state: RobotState) -> NDArray[np.float64]:
        """Reference acceleration ``(nv,)`` [m/s², rad/s²]."""
        if state.nq != self._q_ref.shape[0]:
            raise InputShapeError(
                f"task {self.name!r}: q_ref has size {self._q_ref.shape[0]}, the robot nq={state.nq}"
            )
        e = state.configuration_error(self._q_ref)
        if self._gains is None:  # [base; joints], rebuilt after a gain change
            self._gains = (np.concatenate([self._base_P, self._P]),
                           np.concatenate([self._base_D, self._D]))
        out = np.empty(state.nv)
        kernels.posture_reference(e, self._gains[0], self._gains[1], self._v_ref, state.v,
                                  self._a_ref, out)
        return out

    def compute_blocks(self, state: RobotState, layout: VariableLayout) -> Blocks:
        qdd_ref = self.reference(state)
        rows = slice(0, state.nv) if self.include_base else slice(6, state.nv)
        return Blocks("equality", c=-qdd_ref[rows], qdd=np.eye(state.nv)[rows])

    def row_counts(self, state: RobotState, layout: VariableLayout) -> tuple[int, int]:
        return (state.nv if self._include_base else state.na), 0

    def prepare_rows(self, state, layout, B, b, A, a):
        rows = slice(0, state.nv) if self._include_base else slice(6, state.nv)
        B[:, : state.nv] = np.eye(state.nv)[rows]
        return rows

    def write_rows(self, state, layout, B, b, A, a, prepared=None) -> None:
        if (type(self).reference is not PostureTask.reference or self._gains is None
                or state.nq != self._q_ref.shape[0]):
            # a subclass's own reference, the first tick after a gain change, a wrong q_ref
            np.negative(self.reference(state)[prepared], out=b)
            return
        kernels.posture_rows(state.configuration_error(self._q_ref), self._gains[0],
                             self._gains[1], self._v_ref, state.v, self._a_ref,
                             prepared.start, b)


def _one_coordinate_joints(model) -> bool:
    """Whether ``pin.difference`` on ``model`` is :func:`hidyn.model.lie.free_flyer_difference`:
    a free-flyer root and joints of one coordinate each (revolute, prismatic; not unbounded)."""
    joints = model.joints
    return (model.njoints >= 2 and joints[1].shortname() == "JointModelFreeFlyer"
            and all(joints[j].nq == 1 and joints[j].nv == 1 for j in range(2, model.njoints)))


class FrameTask(Task):
    """6D Cartesian PD on a frame (e.g. the swing foot), LOCAL_WORLD_ALIGNED (6 equalities).

    ``J qdd + J̇ v - a_ref = 0`` with
    ``a_ref = a_des + D ⊙ (v_des - V) + P ⊙ e``, ``V = J v`` the LWA frame velocity and
    ``e = [p_des - p; log3(R_des R^T)]`` the placement error (world axes).

    Args:
        frame: frame name (must be registered in the :class:`RobotState`).
        P: [1/s²], D: [1/s]; scalars or 6-vectors ``[linear; angular]``.
        target: desired placement ``oMf_des``; None: the placement at the first compute.
        name: task name (default ``"frame:<frame>"``). weight: row weight.
    """

    P = _Gain(6, "Placement gain [1/s²], ``(6,)``.")
    D = _Gain(6, "Velocity gain [1/s], ``(6,)``.")

    def __init__(
        self,
        frame: str,
        P: float | ArrayLike = 100.0,
        D: float | ArrayLike = 20.0,
        target: pin.SE3 | None = None,
        name: str | None = None,
        weight: float | ArrayLike = 1.0,
    ) -> None:
        super().__init__(f"frame:{frame}" if name is None else name, weight)
        self.frame = str(frame)
        self.P = P
        self.D = D
        # the target placement as two arrays, written in place (a compiled plan reads them)
        self._target_p = np.zeros(3)
        self._target_R = np.eye(3)
        self._has_target = False
        if target is not None:
            self.target = target
        self._v_des = np.zeros(6)
        self._a_des = np.zeros(6)

    @property
    def target(self) -> pin.SE3 | None:
        """Desired placement ``oMf_des`` (a copy; None until set or captured)."""
        return pin.SE3(self._target_R, self._target_p) if self._has_target else None

    @target.setter
    def target(self, value: pin.SE3) -> None:
        if not isinstance(value, pin.SE3):
            raise ConfigurationError(
                f"task {self.name!r}: target must be a pinocchio.SE3, got {type(value).__name__}"
            )
        if not (np.isfinite(value.translation).all() and np.isfinite(value.rotation).all()):
            raise ConfigurationError(f"task {self.name!r}: target holds NaN or inf")
        self._target_p[:] = value.translation
        self._target_R[:] = value.rotation
        self._has_target = True

    def set_target(
        self,
        oMf_des: pin.SE3,
        velocity: ArrayLike | None = None,
        acceleration: ArrayLike | None = None,
    ) -> None:
        """Placement, LWA velocity ``(6,)`` [m/s, rad/s] and acceleration ``(6,)`` targets."""
        self.target = oMf_des
        v_des = np.zeros(6) if velocity is None else check_vector(self.name, "velocity", velocity, 6)
        a_des = (np.zeros(6) if acceleration is None
                 else check_vector(self.name, "acceleration", acceleration, 6))
        np.copyto(self._v_des, v_des)  # into the same arrays: a compiled plan reads them
        np.copyto(self._a_des, a_des)

    def _capture_target(self, state: RobotState) -> None:
        if not self._has_target:
            self.target = state.frame_placement(self.frame)

    def error(self, state: RobotState) -> NDArray[np.float64]:
        """``[p_des - p; log3(R_des R^T)]`` [m, rad] (world axes), ``(6,)``."""
        oMf = state.frame_placement(self.frame)
        self._capture_target(state)
        return np.concatenate(
            [
                self._target_p - oMf.translation,
                pin.log3(self._target_R @ oMf.rotation.T),
            ]
        )

    def reference(self, state: RobotState) -> NDArray[np.float64]:
        """``a_ref`` [m/s², rad/s²], ``(6,)``."""
        e = self.error(state)
        return (
            self._a_des + self._D * (self._v_des - state.frame_velocity(self.frame)) + self._P * e
        )

    def compute_blocks(self, state: RobotState, layout: VariableLayout) -> Blocks:
        a_ref = self.reference(state)
        return Blocks(
            "equality",
            c=state.frame_drift(self.frame) - a_ref,
            qdd=state.frame_jacobian(self.frame).copy(),
        )

    def row_counts(self, state: RobotState, layout: VariableLayout) -> tuple[int, int]:
        return 6, 0

    def fused_rows(self, state, layout, B, b, A, a, prepared):
        if (type(self).reference is not FrameTask.reference
                or type(self).error is not FrameTask.error
                or type(self).write_rows is not FrameTask.write_rows):
            return None
        self._capture_target(state)  # now, not at the first write: the plan holds its address
        J_all, drift_all, vel_all, _W = state.stacked
        # the frame's live placement views; the rotation is column-major: its transpose, R^T,
        # is C-ordered
        return (fused.FRAME,
                (self._target_p, self._target_R, state.frame_translation(self.frame),
                 state.frame_rotation(self.frame).T, J_all, drift_all, vel_all, self._P, self._D,
                 self._v_des, self._a_des, B, b), (state.frame_index(self.frame),))

    def write_rows(self, state, layout, B, b, A, a, prepared=None) -> None:
        a_ref = self.reference(state)
        B[:, : state.nv] = state.frame_jacobian(self.frame)
        np.subtract(state.frame_drift(self.frame), a_ref, out=b)
