"""The per-tick robot state: every Pinocchio quantity the tasks need, computed once per tick.

:class:`RobotState` is created once from a ``pin.Model`` with a free-flyer root joint and the
names of the contact frames (and, optionally, of other frames to track, e.g. a swing foot).
:meth:`RobotState.update` then runs Pinocchio's algorithms once per control tick and stores, in
preallocated arrays:

* the joint-space inertia matrix ``M`` (full, symmetric) and the nonlinear effects ``h`` (the
  ``N(q, qd)`` of Eq. 1: Coriolis, centrifugal and gravity);
* for every registered frame its placement ``oMf``, its 6D Jacobian ``J`` in
  ``LOCAL_WORLD_ALIGNED`` (origin of the frame, world-aligned axes) and its drift ``J̇ v``
  (the classical acceleration of the frame at ``qdd = 0``, same frame), used by Eq. 2;
* the centre of mass ``x_G``, its velocity, its Jacobian and its drift;
* the centroidal momentum ``h_G``, the centroidal momentum matrix ``H_G`` (Eq. 16) and
  ``Ḣ_G v`` (Eq. 18);
* total mass, gravity, joint position / velocity / torque limits.

Conventions are Pinocchio's: ``q = [base position, base quaternion (x, y, z, w), joints]``,
``v = [base linear velocity (LOCAL base frame), base angular velocity (LOCAL), joint
velocities]``. The first 6 rows of ``M`` belong to the floating base (the Newton-Euler rows of
Eq. 13), the last ``na`` rows to the actuated joints (Eq. 12).

Tasks read from this object and never call Pinocchio's dynamics algorithms themselves.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numba as nb
import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from hidyn.errors import (
    ConfigurationError,
    FrameNotFoundError,
    InputShapeError,
    NonFiniteInputError,
)
from hidyn.model.addresses import (
    address_table,
    array1,
    array2,
    array3,
    float_pointer,
    fortran_array2,
    uint8_array2,
)

__all__ = ["RobotState", "symmetrize_upper", "wrench_rotation"]


@nb.njit(cache=True, nogil=True)
def wrench_rotation(R, out):
    """``out = blockdiag(R^T, R^T)`` (6, 6): an LWA wrench ``[f; m]`` to the frame of R."""
    for i in range(3):
        for j in range(3):
            x = R[j, i]
            out[i, j] = x
            out[3 + i, 3 + j] = x


@nb.njit(cache=True, nogil=True)
def symmetrize_upper(upper, out):
    """``out`` = the symmetric matrix whose upper triangle is that of ``upper`` (CRBA's M)."""
    n = upper.shape[0]
    for i in range(n):
        for j in range(i, n):
            x = upper[i, j]
            out[i, j] = x
            out[j, i] = x

@nb.njit(cache=True, nogil=True)
def _cross_into(a, b, out):
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


@nb.njit(cache=True, nogil=True)
def _state_terms(data_M, M, data_nle, h, Ag, Jcom, v, hg, data_com, com, vcom, Ag_drift,
                 com_drift, mass, gravity, base_R, base_p, J_world, joint_R, joint_v, joint_a,
                 frame_R, frame_p, frame_offset, supports, J_all, drift_all, vel_all, W_all):
    """Everything :meth:`RobotState.update` derives from Pinocchio's ``data`` after ``crba``
    (WORLD convention: M's upper triangle, the WORLD joint Jacobians, the world placements and
    the composite inertia, whose lever is the CoM), ``nonLinearEffects`` (h, the joints'
    velocities and their accelerations at qdd = 0 with gravity, ``a_gf``) and
    ``updateFramePlacements``, in one compiled pass.

    * ``M`` symmetric, ``h``, ``x_G`` copied; the centroidal momentum matrix from the base
      rows, ``H_G = X_G^* M_1`` (``X_G^*`` the base-to-CoM force transform, world axes),
      ``J_com = H_G,lin / m``, ``h_G = H_G v`` (Eq. 16), ``ẋ_G = h_lin / m``; the momentum
      rate at qdd = 0, ``Ḣ_G v = X_G^* h_1 + (m g, 0)`` (Eq. 18: the base rows of Eq. 1 are
      the net external wrench), and ``ẍ_G`` at qdd = 0.
    * per registered frame f on joint i (world placement ``oR_i``; frame origin ``iP_f`` in
      the joint frame; world frame origin ``p_f``): the LWA Jacobian from Pinocchio's WORLD
      joint Jacobians (``J_lin - [p_f]x J_ang`` on the columns of the joints supporting i,
      as ``getFrameJacobian``), ``J v``, and the classical acceleration at qdd = 0
      (``oR_i (a_i + α_i x iP_f) + ω x v_f``, as ``getFrameClassicalAcceleration``); for the
      first ``W_all.shape[0]`` frames (the contacts) ``blockdiag(R_f^T, R_f^T)``.

    ``joint_R``, ``joint_v``, ``joint_a``, ``frame_R``, ``frame_p`` hold, per frame, the
    addresses of Pinocchio's live views (rotations column-major); ``supports`` is uint8.
    """
    n = M.shape[0]
    for i in range(n):
        h[i] = data_nle[i]
        for j in range(i, n):
            x = data_M[i, j]
            M[i, j] = x
            M[j, i] = x
    tmp = np.empty(3)
    loc = np.empty(3)
    vw = np.empty(3)
    ww = np.empty(3)
    for r in range(3):
        com[r] = data_com[r]
        loc[r] = base_p[r] - com[r]  # base origin relative to the CoM
    # H_G = X_G^* M_1 column by column, and X_G^* h_1: f = R f_1, n = R n_1 + (p - c) x f
    for j in range(n + 1):
        for r in range(3):
            if j < n:
                vw[r] = base_R[r, 0] * M[0, j] + base_R[r, 1] * M[1, j] + base_R[r, 2] * M[2, j]
                ww[r] = base_R[r, 0] * M[3, j] + base_R[r, 1] * M[4, j] + base_R[r, 2] * M[5, j]
            else:
                vw[r] = base_R[r, 0] * h[0] + base_R[r, 1] * h[1] + base_R[r, 2] * h[2]
                ww[r] = base_R[r, 0] * h[3] + base_R[r, 1] * h[4] + base_R[r, 2] * h[5]
        _cross_into(loc, vw, tmp)
        if j < n:
            for r in range(3):
                Ag[r, j] = vw[r]
                Ag[3 + r, j] = ww[r] + tmp[r]
                Jcom[r, j] = vw[r] / mass
        else:
            for r in range(3):
                Ag_drift[r] = vw[r] + mass * gravity[r]
                Ag_drift[3 + r] = ww[r] + tmp[r]
    for r in range(6):
        acc = 0.0
        for j in range(n):
            acc += Ag[r, j] * v[j]
        hg[r] = acc
    for r in range(3):
        vcom[r] = hg[r] / mass
        com_drift[r] = Ag_drift[r] / mass
    for f in range(J_all.shape[0]):
        R = nb.farray(float_pointer(joint_R[f]), (3, 3))  # the frames' live views of data
        p = nb.carray(float_pointer(frame_p[f]), (3,))
        off = frame_offset[f]
        J = J_all[f]
        for j in range(n):
            if supports[f, j]:
                wx = J_world[3, j]
                wy = J_world[4, j]
                wz = J_world[5, j]
                J[0, j] = J_world[0, j] - (p[1] * wz - p[2] * wy)
                J[1, j] = J_world[1, j] - (p[2] * wx - p[0] * wz)
                J[2, j] = J_world[2, j] - (p[0] * wy - p[1] * wx)
                J[3, j] = wx
                J[4, j] = wy
                J[5, j] = wz
            else:
                for r in range(6):
                    J[r, j] = 0.0
        vel = vel_all[f]
        for r in range(6):
            acc = 0.0
            for j in range(n):
                acc += J[r, j] * v[j]
            vel[r] = acc
        # classical acceleration of the frame origin at qdd = 0, world axes (a_gf holds the
        # root's -g as well: (R^T (-g), 0) in the joint frame, taken off here)
        vj = nb.carray(float_pointer(joint_v[f]), (6,))
        aj = nb.carray(float_pointer(joint_a[f]), (6,))
        _cross_into(aj[3:], off, tmp)
        for r in range(3):
            loc[r] = (aj[r] + tmp[r] + R[0, r] * gravity[0] + R[1, r] * gravity[1]
                      + R[2, r] * gravity[2])
        d = drift_all[f]
        for r in range(3):
            d[r] = R[r, 0] * loc[0] + R[r, 1] * loc[1] + R[r, 2] * loc[2]
            d[3 + r] = R[r, 0] * aj[3] + R[r, 1] * aj[4] + R[r, 2] * aj[5]
        _cross_into(vj[3:], off, tmp)
        for r in range(3):
            loc[r] = vj[r] + tmp[r]
        for r in range(3):
            vw[r] = R[r, 0] * loc[0] + R[r, 1] * loc[1] + R[r, 2] * loc[2]
            ww[r] = R[r, 0] * vj[3] + R[r, 1] * vj[4] + R[r, 2] * vj[5]
        _cross_into(ww, vw, tmp)
        for r in range(3):
            d[r] += tmp[r]
    for f in range(W_all.shape[0]):
        wrench_rotation(nb.farray(float_pointer(frame_R[f]), (3, 3)), W_all[f])


@nb.njit(cache=True, nogil=True)
def _state_terms_at(addr, dims, frames, mass):
    """:func:`_state_terms` on the arrays of an address table (:meth:`RobotState.__init__`
    builds it; :mod:`hidyn.model.addresses`): one call unboxes three arrays, not 34."""
    _state_terms(fortran_array2(addr, dims, 0), array2(addr, dims, 1), array1(addr, dims, 2),
                 array1(addr, dims, 3), array2(addr, dims, 4), array2(addr, dims, 5),
                 array1(addr, dims, 6), array1(addr, dims, 7), array1(addr, dims, 8),
                 array1(addr, dims, 9), array1(addr, dims, 10), array1(addr, dims, 11),
                 array1(addr, dims, 12), mass, array1(addr, dims, 13),
                 fortran_array2(addr, dims, 14), array1(addr, dims, 15),
                 fortran_array2(addr, dims, 16), frames[0], frames[1], frames[2], frames[3],
                 frames[4], array2(addr, dims, 17), uint8_array2(addr, dims, 18),
                 array3(addr, dims, 19), array2(addr, dims, 20), array2(addr, dims, 21),
                 array3(addr, dims, 22))


_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_WORLD = pin.Convention.WORLD
_UNBOUNDED = 1e30  # |limit| above this is treated as "no limit" (URDFs use 1.8e308)


def _finite_limits(values: NDArray[np.float64], sign: float) -> NDArray[np.float64]:
    """Replace Pinocchio's "no limit" sentinels (about ±1.8e308) by ±inf."""
    out = np.array(values, dtype=float, copy=True)
    out[np.abs(out) > _UNBOUNDED] = sign * np.inf
    return out


class RobotState:
    """Kinematic and dynamic quantities of a floating-base robot for one control tick.

    Args:
        model: Pinocchio model whose first joint is a free flyer (``nq = 7 + na``,
            ``nv = 6 + na``) and whose other joints all have one degree of freedom.
        contact_frames: the contact frames. Either a sequence of frame names (the contact is then
            named after its frame) or a mapping ``contact name -> frame name``.
        frames: further frames whose placement, Jacobian and drift are needed (e.g. the swing
            foot of a :class:`~hidyn.tasks.motion.FrameTask`). Contact frames are always
            included.

    Raises:
        ConfigurationError: the model has no free-flyer root or has multi-DoF actuated joints.
        FrameNotFoundError: a frame name is not in the model (the message lists valid ones).
    """

    def __init__(
        self,
        model: pin.Model,
        contact_frames: Sequence[str] | Mapping[str, str],
        frames: Sequence[str] = (),
    ) -> None:
        if model.njoints < 2 or model.joints[1].shortname() != "JointModelFreeFlyer":
            raise ConfigurationError(
                "RobotState: the model's first joint must be a free flyer "
                "(build it with pin.JointModelFreeFlyer())"
            )
        if model.nq - 7 != model.nv - 6:
            raise ConfigurationError(
                f"RobotState: every actuated joint must have one degree of freedom "
                f"(got nq={model.nq}, nv={model.nv})"
            )
        self.model: pin.Model = model
        self.data: pin.Data = model.createData()
        self.nq: int = model.nq
        self.nv: int = model.nv
        self.na: int = model.nv - 6

        if isinstance(contact_frames, Mapping):
            contacts = {str(k): str(f) for k, f in contact_frames.items()}
        else:
            contacts = {str(f): str(f) for f in contact_frames}
        if len(contacts) == 0:
            raise ConfigurationError("RobotState: at least one contact frame is required")
        self.contact_names: tuple[str, ...] = tuple(contacts)
        self.contact_frames: dict[str, str] = dict(contacts)

        valid = [f.name for f in model.frames]
        frame_names: list[str] = []
        for f in list(contacts.values()) + list(frames):
            if f not in frame_names:
                frame_names.append(f)
        self._frame_ids: dict[str, int] = {}
        for f in frame_names:
            if not model.existFrame(f):
                raise FrameNotFoundError(
                    f"RobotState: frame {f!r} is not in the model; valid frames: {valid}"
                )
            self._frame_ids[f] = model.getFrameId(f)
        self.frame_names: tuple[str, ...] = tuple(frame_names)

        nv = self.nv
        self._q = pin.neutral(model)
        self._v = np.zeros(nv)
        self._M = np.zeros((nv, nv))
        self._h = np.zeros(nv)
        # per frame (contact frames first), stacked so compiled row kernels take them at once
        nf = len(frame_names)
        self._J_all = np.zeros((nf, 6, nv))
        self._drift_all = np.zeros((nf, 6))
        self._vel_all = np.zeros((nf, 6))
        self._J = {f: self._J_all[i] for i, f in enumerate(frame_names)}
        self._drift = {f: self._drift_all[i] for i, f in enumerate(frame_names)}
        self._vel = {f: self._vel_all[i] for i, f in enumerate(frame_names)}
        self._frame_index = {f: i for i, f in enumerate(frame_names)}
        self._oMf: dict[str, pin.SE3] = {}  # this tick's placements, made when first read
        self._com = np.zeros(3)
        self._vcom = np.zeros(3)
        self._Jcom = np.zeros((3, nv))
        self._com_drift = np.zeros(3)
        self._Ag = np.zeros((6, nv))
        self._Ag_drift = np.zeros(6)
        self._hg = np.zeros(6)
        self._updated = False
        self._ticks = 0
        # views of Pinocchio's own storage (eigenpy shares the memory; read after each update)
        self._data_M = self.data.M
        self._data_nle = self.data.nle
        self._data_com = self.data.oYcrb[0].lever  # the whole tree's composite inertia (crba)
        self._data_J = self.data.J
        data = self.data
        self._base_R = data.oMi[1].rotation
        self._base_p = data.oMi[1].translation
        fids = [self._frame_ids[f] for f in frame_names]
        joints = [model.frames[fid].parentJoint for fid in fids]
        # per frame: its joint's world rotation, local velocity and acceleration, the frame's
        # world placement (all views of data, live), its origin in the joint frame, the
        # columns of the joints supporting it
        self._joint_R = tuple(data.oMi[j].rotation for j in joints)
        self._joint_v = tuple(data.v[j].vector for j in joints)
        self._joint_a = tuple(data.a_gf[j].vector for j in joints)
        self._frame_R = tuple(data.oMf[fid].rotation for fid in fids)
        self._frame_p = tuple(data.oMf[fid].translation for fid in fids)
        self._frame_offset = np.array([model.frames[fid].placement.translation for fid in fids],
                                      dtype=float).reshape(len(fids), 3)
        self._supports = np.zeros((len(fids), nv), dtype=np.uint8)
        for f, j in enumerate(joints):
            for s in model.supports[j]:
                if s > 0:
                    i0 = model.joints[s].idx_v
                    self._supports[f, i0:i0 + model.joints[s].nv] = 1
        # blockdiag(R^T, R^T) per contact frame: LWA wrench [f; m] -> sole-frame wrench
        # compiled (or loaded) here for the very array types update() passes, not in update()
        self._n_contact_frames = len(set(contacts.values()))
        self._W_all = np.zeros((self._n_contact_frames, 6, 6))
        self._wrench_rotation = {f: self._W_all[i] for i, f in enumerate(frame_names)
                                 if i < self._n_contact_frames}

        self.mass: float = float(pin.computeTotalMass(model))
        if not self.mass > 0.0:
            raise ConfigurationError(
                f"RobotState: the model's total mass is {self.mass} kg; a floating-base robot "
                "needs mass (check the URDF's inertial tags)")
        # the compiled pass loaded (or compiled) here for these very array types, not in update()
        self._gravity = np.array(model.gravity.linear, dtype=float)
        # the compiled pass's arrays by address (hidyn.model.addresses): this state's buffers
        # and views of Pinocchio's data, which live as long as the state (kept referenced here)
        self._terms_arrays = (
            self._data_M, self._M, self._data_nle, self._h, self._Ag, self._Jcom, self._v,
            self._hg, self._data_com, self._com, self._vcom, self._Ag_drift, self._com_drift,
            self._gravity, self._base_R, self._base_p, self._data_J, self._frame_offset,
            self._supports, self._J_all, self._drift_all, self._vel_all, self._W_all)
        column_major = {0, 14, 16}  # Eigen's M, the base rotation, the joint Jacobians
        per_frame = ((self._joint_R, True), (self._joint_v, False), (self._joint_a, False),
                     (self._frame_R, True), (self._frame_p, False))
        try:
            self._terms_addr, self._terms_dims = address_table(
                self._terms_arrays, [k in column_major for k in range(len(self._terms_arrays))])
            frame_addr = [address_table(views, [fortran] * len(views))[0]
                          for views, fortran in per_frame]
        except ValueError as e:
            raise ConfigurationError(f"RobotState: Pinocchio's data views: {e}") from e
        self._terms_frames = np.array(frame_addr, dtype=np.int64).reshape(5, len(fids))
        self._terms_args = (self._terms_addr, self._terms_dims, self._terms_frames, self.mass)
        _state_terms_at(*self._terms_args)
        self.gravity: NDArray[np.float64] = np.array(model.gravity.linear, dtype=float)

        # Limits of the actuated joints (ordered like q[7:] and v[6:]).
        self.joint_position_lower: NDArray[np.float64] = _finite_limits(
            model.lowerPositionLimit[7:], -1.0
        )
        self.joint_position_upper: NDArray[np.float64] = _finite_limits(
            model.upperPositionLimit[7:], 1.0
        )
        self.joint_velocity_limits: NDArray[np.float64] = _finite_limits(
            model.velocityLimit[6:], 1.0
        )
        self.torque_limits: NDArray[np.float64] = _finite_limits(model.effortLimit[6:], 1.0)

    # ----------------------------------------------------------------------------- update
    def update(self, q: NDArray[np.float64], v: NDArray[np.float64], checked: bool = False) -> None:
        """Compute every quantity of this tick for configuration ``q`` and velocity ``v``.

        Args:
            q: configuration, shape ``(nq,)`` (base position [m], base quaternion x, y, z, w,
                joint positions [rad]).
            v: generalised velocity, shape ``(nv,)`` (base linear [m/s] and angular [rad/s]
                velocity in the LOCAL base frame, joint velocities [rad/s]).
            checked: the caller has already checked that q and v are finite float arrays of
                the right shapes (the controller does, once per tick).

        Raises:
            InputShapeError: ``q`` or ``v`` has the wrong shape.
            NonFiniteInputError: ``q`` or ``v`` holds NaN or inf.
        """
        if not checked:
            self._check(q, v)
        self._compute(np.asarray(q, dtype=float), np.asarray(v, dtype=float))

    def _check(self, q, v) -> None:
        q = np.asarray(q, dtype=float)
        v = np.asarray(v, dtype=float)
        if q.shape != (self.nq,):
            raise InputShapeError(
                f"RobotState.update: q must have shape ({self.nq},), got {q.shape}"
            )
        if v.shape != (self.nv,):
            raise InputShapeError(
                f"RobotState.update: v must have shape ({self.nv},), got {v.shape}"
            )
        if not np.isfinite(q).all():
            raise NonFiniteInputError(f"RobotState.update: q (size {self.nq}) holds NaN or inf")
        if not np.isfinite(v).all():
            raise NonFiniteInputError(f"RobotState.update: v (size {self.nv}) holds NaN or inf")

    def _compute(self, q: NDArray[np.float64], v: NDArray[np.float64]) -> None:
        model, data = self.model, self.data
        np.copyto(self._q, q)
        np.copyto(self._v, v)
        # M (Eq. 1), the WORLD joint Jacobians, the placements and the CoM (the composite
        # inertia's lever); h = N and the joints' velocities and accelerations at qdd = 0; the
        # frames' placements. H_G, J_com and Ḣ_G v follow from M and h (_state_terms), which
        # takes half the time of computeAllTerms + computeCentroidalMomentumTimeVariation.
        pin.crba(model, data, q, _WORLD)
        pin.nonLinearEffects(model, data, q, v)
        pin.updateFramePlacements(model, data)
        _state_terms_at(*self._terms_args)
        self._oMf.clear()
        self._updated = True
        self._ticks += 1

    # ------------------------------------------------------------------------- accessors
    @property
    def is_updated(self) -> bool:
        """True once :meth:`update` has been called at least once."""
        return self._updated

    @property
    def ticks(self) -> int:
        """Number of calls to :meth:`update` so far."""
        return self._ticks

    @property
    def q(self) -> NDArray[np.float64]:
        """Configuration of the last update, ``(nq,)`` (read-only view)."""
        return self._q

    @property
    def v(self) -> NDArray[np.float64]:
        """Generalised velocity of the last update, ``(nv,)``."""
        return self._v

    @property
    def q_joints(self) -> NDArray[np.float64]:
        """Actuated joint positions [rad], ``(na,)``."""
        return self._q[7:]

    @property
    def v_joints(self) -> NDArray[np.float64]:
        """Actuated joint velocities [rad/s], ``(na,)``."""
        return self._v[6:]

    @property
    def M(self) -> NDArray[np.float64]:
        """Joint-space inertia matrix (Eq. 1), full and symmetric, ``(nv, nv)``."""
        return self._M

    @property
    def h(self) -> NDArray[np.float64]:
        """Nonlinear effects ``N(q, qd)`` of Eq. 1 (Coriolis, centrifugal, gravity), ``(nv,)``."""
        return self._h

    @property
    def com(self) -> NDArray[np.float64]:
        """Centre of mass ``x_G`` in the world frame [m], ``(3,)``."""
        return self._com

    @property
    def com_velocity(self) -> NDArray[np.float64]:
        """Velocity of the centre of mass [m/s], ``(3,)``."""
        return self._vcom

    @property
    def com_jacobian(self) -> NDArray[np.float64]:
        """Jacobian of the CoM, ``ẋ_G = J_com v``, ``(3, nv)``."""
        return self._Jcom

    @property
    def com_drift(self) -> NDArray[np.float64]:
        """CoM acceleration at ``qdd = 0`` (``J̇_com v``) [m/s²], ``(3,)``."""
        return self._com_drift

    @property
    def centroidal_momentum_matrix(self) -> NDArray[np.float64]:
        """``H_G`` of Eq. 16: ``h_G = H_G v`` (linear; angular about the CoM), ``(6, nv)``."""
        return self._Ag

    @property
    def centroidal_drift(self) -> NDArray[np.float64]:
        """``Ḣ_G v`` of Eq. 18 (momentum rate at ``qdd = 0``) [N, N·m], ``(6,)``."""
        return self._Ag_drift

    @property
    def centroidal_momentum(self) -> NDArray[np.float64]:
        """``h_G = [h_lin; h_ang]`` at the CoM, world axes [kg·m/s, kg·m²/s], ``(6,)``."""
        return self._hg

    def _frame(self, frame: str) -> str:
        if frame in self.contact_frames:  # a contact name
            return self.contact_frames[frame]
        if frame in self._J:
            return frame
        raise FrameNotFoundError(
            f"RobotState: frame {frame!r} was not registered; registered frames: "
            f"{list(self.frame_names)}, contacts: {list(self.contact_names)}"
        )

    def frame_jacobian(self, frame: str) -> NDArray[np.float64]:
        """6D Jacobian of a registered frame (or contact name), LOCAL_WORLD_ALIGNED, ``(6, nv)``.

        Raises:
            FrameNotFoundError: the frame was not registered at construction.
        """
        return self._J[self._frame(frame)]

    def frame_drift(self, frame: str) -> NDArray[np.float64]:
        """``J̇ v``: classical acceleration of the frame at ``qdd = 0``, LWA, ``(6,)`` (Eq. 2)."""
        return self._drift[self._frame(frame)]

    def frame_velocity(self, frame: str) -> NDArray[np.float64]:
        """Spatial velocity ``J v`` of the frame, LWA ([m/s] linear, [rad/s] angular), ``(6,)``."""
        return self._vel[self._frame(frame)]

    def wrench_to_sole(self, contact: str) -> NDArray[np.float64]:
        """``blockdiag(R^T, R^T)`` ``(6, 6)`` with ``R = oMf.rotation`` of a contact frame: maps
        an LWA wrench ``[f; m]`` to the sole-frame wrench ``[f_s; m_s]``.

        Raises:
            FrameNotFoundError: not a contact (or contact frame).
        """
        try:
            return self._wrench_rotation[self._frame(contact)]
        except KeyError:
            raise FrameNotFoundError(
                f"RobotState: {contact!r} is not a contact; contacts: {list(self.contact_names)}"
            ) from None

    def contact_index(self, contact: str) -> int:
        """Index of a contact's frame in the stacked arrays (:attr:`stacked`).

        Raises:
            FrameNotFoundError: unknown contact.
        """
        return self._frame_index[self.contact_frame(contact)]

    @property
    def stacked(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64],
                               NDArray[np.float64]]:
        """``(J (nf, 6, nv), J̇ v (nf, 6), J v (nf, 6), wrench_to_sole (nc, 6, 6))`` of every
        registered frame (contact frames first, see :meth:`contact_index`), updated in place
        at each :meth:`update`: for compiled row kernels."""
        return self._J_all, self._drift_all, self._vel_all, self._W_all

    def frame_placement(self, frame: str) -> pin.SE3:
        """Placement ``oMf`` of the frame in the world at the last update (a copy: the next
        update does not change it)."""
        name = self._frame(frame)
        oMf = self._oMf.get(name)
        if oMf is None:
            i = self._frame_index[name]
            oMf = self._oMf[name] = pin.SE3(self._frame_R[i], self._frame_p[i])
        return oMf

    def frame_index(self, frame: str) -> int:
        """Index of a registered frame (or contact name) in the stacked arrays (:attr:`stacked`).

        Raises:
            FrameNotFoundError: the frame was not registered at construction.
        """
        return self._frame_index[self._frame(frame)]

    def frame_rotation(self, frame: str) -> NDArray[np.float64]:
        """World rotation of a registered frame (or contact name), ``(3, 3)``: a read-only view
        of Pinocchio's (column-major) storage, updated in place by each :meth:`update`."""
        view = self._frame_R[self.frame_index(frame)].view()
        view.flags.writeable = False
        return view

    def frame_translation(self, frame: str) -> NDArray[np.float64]:
        """World position [m] of a registered frame (or contact name), ``(3,)``: a read-only
        view updated in place by each :meth:`update` (``frame_placement(f).translation``
        without making the placement)."""
        view = self._frame_p[self._frame_index[self._frame(frame)]].view()
        view.flags.writeable = False
        return view

    def contact_frame(self, contact: str) -> str:
        """Frame name of a contact.

        Raises:
            FrameNotFoundError: unknown contact name (the message lists the valid ones).
        """
        try:
            return self.contact_frames[contact]
        except KeyError as e:
            raise FrameNotFoundError(
                f"RobotState: unknown contact {contact!r}; contacts: {list(self.contact_names)}"
            ) from e

    def configuration_error(self, q_ref: NDArray[np.float64]) -> NDArray[np.float64]:
        """Tangent-space error ``q_ref ⊖ q`` (``pin.difference(q, q_ref)``), ``(nv,)``.

        The base part is ``log6(oMb⁻¹ oMb_ref)`` in the LOCAL base frame, the joint part is
        ``q_ref - q``.
        """
        return pin.difference(self.model, self._q, q_ref)
