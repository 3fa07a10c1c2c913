"""Floating-base state estimation from sensor readings only.

Every estimator turns a :class:`hidyn.sim.sensors.SensorReadings` per control tick into the
Pinocchio state ``(q, v)`` the controller uses (``v[0:6]`` local linear and angular velocity of
the base):

* :class:`ImuIntegrationEstimator` - the paper's (Sect. III-C): orientation and angular
  velocity from the IMU, base linear velocity by integrating the gravity-compensated IMU
  acceleration with a decay term (leaky integrator), base position by integrating that.
* :class:`LegImuEstimator` - stance-leg kinematics (feet loaded per the F/T sensors are assumed
  stationary) fused with the IMU acceleration by a complementary filter.
* :class:`MocapEstimator` - passes the motion-capture base state through (ideal conditions).

Joint velocities are the sensor's (finite differences, low-pass) unless
``EstimatorConfig.joint_velocity = "observer"``: then :class:`JointObserver`, a steady-state
Kalman filter per joint on the encoder positions, driven by the controller's planned joint
accelerations when it is given them (:meth:`set_planned_acceleration`), gives them with less
noise for the same lag.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
import pinocchio as pin

from hidyn.errors import ConfigurationError, InputShapeError
from hidyn.model.addresses import address_table
from hidyn.sim import kernels
from hidyn.sim.sensors import SensorReadings

GRAVITY = np.array([0.0, 0.0, -9.81])


def _kernel_input(x) -> np.ndarray:
    """``x`` as the contiguous, writeable float array the compiled kernels were built for (a
    read-only array would make numba compile another version, inside the loop)."""
    a = np.ascontiguousarray(x, dtype=float)
    return a if a.flags.writeable else a.copy()


@dataclass(frozen=True)
class EstimatorConfig:
    """Which base estimator to use and its parameters.

    Attributes:
        kind: ``"imu_integration"`` (paper), ``"leg_imu"`` (fused) or ``"mocap"``.
        velocity_decay_time: Time constant of the velocity decay of the IMU integration [s]
            (``dv/dt = a - v / T``).
        position_decay_time: Time constant pulling the integrated position back to its initial
            value [s]; 0 for none.
        velocity_blend_time: Complementary-filter time constant of the fused estimator [s]: the
            IMU integration dominates above ``1 / (2 pi T)``, leg kinematics below.
        position_blend_time: Same for the base position [s].
        contact_force_threshold: Normal force above which a foot is taken as stationary [N].
        joint_velocity: ``"sensor"`` (the readings' velocities) or ``"observer"``
            (:class:`JointObserver` on the encoder positions).
        observer_acceleration_std: The observer's process noise: how far the joints'
            accelerations may stray from the planned ones per tick [rad/s^2].
        observer_position_std: The encoders' noise the observer assumes [rad].
        use_planned_acceleration: Drive the joint observer's prediction with the
            controller's planned accelerations (False: zero, a plain kinematic filter).
        orientation_blend_time: Complementary filter of the base orientation [s]: the gyro
            integrated, pulled towards the IMU's orientation with this time constant (its
            white noise filtered, a gyro bias turned into an offset of ``bias * T``); 0 uses
            the IMU's orientation as it is (the paper's).
        load_calibration_time: [s] from the start during which the controller side estimates
            an unmodelled weight from the F/T sensors and the IMU (:class:`LoadCalibration`)
            and compensates it; 0 = off.
        angular_velocity_blend_time: Time constant [s] of a first-order low-pass of the
            gyro's base angular velocity (it lags by about that much); 0 uses the gyro as it
            is. (Predicting it with the planned base acceleration does worse than the raw
            gyro: the plan's base acceleration is not the robot's.)
        observer_gate: [standard deviations of the encoder innovation] beyond which a joint's
            observer takes the gains of ``observer_fast_acceleration_std`` [rad/s^2] for
            ``observer_fast_hold`` [s] (:class:`JointObserver`; 0: never). The planned
            accelerations do not know an external push: with the slow gains alone the CoM
            velocity from leg kinematics falls behind the true one after a push.
    """

    kind: Literal["imu_integration", "leg_imu", "mocap"] = "imu_integration"
    velocity_decay_time: float = 0.5
    position_decay_time: float = 0.0
    velocity_blend_time: float = 0.02
    position_blend_time: float = 0.05
    contact_force_threshold: float = 30.0
    joint_velocity: Literal["sensor", "observer"] = "sensor"
    observer_acceleration_std: float = 30.0
    observer_position_std: float = 6.0e-5
    use_planned_acceleration: bool = True
    orientation_blend_time: float = 0.0
    angular_velocity_blend_time: float = 0.0
    load_calibration_time: float = 0.0
    observer_gate: float = 0.0
    observer_fast_acceleration_std: float = 30.0
    observer_fast_hold: float = 0.05

    @classmethod
    def filtered(cls, kind: Literal["imu_integration", "leg_imu"] = "imu_integration",
                 **overrides) -> EstimatorConfig:
        """An estimator with the noise filters on (the real conditions' default): the joint
        observer, the orientation complementary filter (50 ms), the angular-velocity
        filter (10 ms) and the load calibration of the first 0.5 s;
        ``EstimatorConfig(kind=...)`` is the unfiltered (paper's) one.

        The filters take most of the sensor noise out of the desired torques in quiet
        standing. The observer's innovation gate (``observer_gate``, off here; on in the
        envelope sweep's double-support episodes,
        :data:`hidyn.studies.sweep.ENVELOPE_OBSERVER_GATE`) brings the CoM velocity after a
        push closer to the true one without adding noise at rest, but a touch-down impact opens
        it and raises the torque jump of the stepping and single-support contact switches: off
        by default (the measurements: the README, "Balance envelope").
        """
        values = {"kind": kind, "joint_velocity": "observer", "observer_acceleration_std": 3.0,
                  "orientation_blend_time": 0.05,
                  "angular_velocity_blend_time": 0.01, "load_calibration_time": 0.5}
        values.update(overrides)
        return cls(**values)  # type: ignore[arg-type]

    def __post_init__(self) -> None:
        if self.kind not in ("imu_integration", "leg_imu", "mocap"):
            raise ConfigurationError(
                f"unknown estimator {self.kind!r}; use 'imu_integration', 'leg_imu' or 'mocap'"
            )
        if self.joint_velocity not in ("sensor", "observer"):
            raise ConfigurationError(
                f"unknown joint_velocity {self.joint_velocity!r}; use 'sensor' or 'observer'")
        for name in ("orientation_blend_time", "angular_velocity_blend_time",
                     "load_calibration_time"):
            if not getattr(self, name) >= 0:
                raise ConfigurationError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("observer_gate", "observer_fast_hold"):
            if not getattr(self, name) >= 0:
                raise ConfigurationError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("observer_acceleration_std", "observer_position_std",
                     "observer_fast_acceleration_std"):
            if not getattr(self, name) > 0:
                raise ConfigurationError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("velocity_decay_time", "velocity_blend_time", "position_blend_time"):
            if getattr(self, name) <= 0:
                raise ConfigurationError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.position_decay_time < 0:
            raise ConfigurationError("position_decay_time must be >= 0")


class BaseEstimator(Protocol):
    """Interface of a base state estimator."""

    def reset(self, q: np.ndarray, v: np.ndarray | None = None) -> None:
        """Start from a known state (Pinocchio convention)."""

    def update(self, readings: SensorReadings) -> tuple[np.ndarray, np.ndarray]:
        """Take one tick of readings; return the estimated (q, v)."""

    def set_planned_acceleration(self, qdd: np.ndarray | None) -> None:
        """The controller's planned accelerations for the coming tick (None: none)."""


def stationary_gains(dt: float, acceleration_std: float,
                     position_std: float) -> tuple[float, float, float]:
    """``(k_q, k_v, innovation std)`` of the stationary Kalman filter of :class:`JointObserver`
    for the period ``dt`` [s], in closed form: ``k_q`` [-], ``k_v`` [1/s], the std of the
    innovation ``q_meas - q_pred`` [rad].

    The model is the double integrator with piecewise-constant white acceleration (std
    ``acceleration_std`` [rad/s^2]) and position measurement (std ``position_std`` [rad]),
    whose stationary gains are the alpha-beta filter of Kalata (1984): with the tracking
    index ``lam = acceleration_std dt^2 / position_std``,
    ``alpha = -(lam^2 + 8 lam - (lam + 4) sqrt(lam^2 + 8 lam)) / 8``,
    ``beta = (lam^2 + 4 lam - lam sqrt(lam^2 + 8 lam)) / 4``, ``k_q = alpha``,
    ``k_v = beta / dt`` and the innovation variance ``position_std^2 / (1 - alpha)``.
    Evaluated without cancellation: with ``s = sqrt(lam (lam + 8))`` and
    ``d = lam + 4 + s`` (so that ``lam + 4 - s = 16 / d``), ``alpha = 2 s / d``,
    ``beta = 4 lam / d``, ``1 - alpha = 16 / d^2``, innovation std ``position_std d / 4``;
    to round-off for any ``lam`` > 0, the tiny (``alpha ~ sqrt(2 lam)``) and the large
    (``alpha -> 1``) alike. It is the fixed point of the filter's Riccati recursion (the
    tests compare the two).
    """
    lam = acceleration_std * dt * dt / position_std
    s = math.sqrt(lam * (lam + 8.0))
    d = lam + 4.0 + s
    return 2.0 * s / d, 4.0 * lam / (d * dt), 0.25 * position_std * d


class JointObserver:
    """Joint positions and velocities from the encoders by a steady-state Kalman filter.

    Per joint the state ``(q, v)`` follows ``q+ = q + dt v + dt^2/2 u``, ``v+ = v + dt u``
    with ``u`` the planned acceleration (0 when none is given) and a white acceleration error
    of ``acceleration_std``; the encoder reading (noise ``position_std``) corrects it with the
    stationary Kalman gain of the period ``dt`` (in closed form, :func:`stationary_gains`).
    Against finite differences and a low-pass this filters the encoder noise and
    quantisation while the planned acceleration carries the motion through, so the velocity
    lags less for the same noise.

    With ``gate`` > 0 the filter adapts to accelerations the plan does not know (an external
    push): a joint whose encoder residual exceeds ``gate`` standard deviations of the filter's
    innovation takes the gains of ``fast_acceleration_std`` for ``fast_hold`` seconds.

    Args:
        n: number of joints.
        acceleration_std: process noise [rad/s^2].
        position_std: measurement noise [rad].
        gate: innovation gate [standard deviations] (0: never switch).
        fast_acceleration_std: process noise while a joint is switched [rad/s^2].
        fast_hold: [s] a switched joint keeps the fast gains after its last residual beyond
            the gate.
    """

    def __init__(self, n: int, acceleration_std: float, position_std: float,
                 gate: float = 0.0, fast_acceleration_std: float = 30.0,
                 fast_hold: float = 0.05) -> None:
        self.n = int(n)
        self.acceleration_std = float(acceleration_std)
        self.position_std = float(position_std)
        self.gate = float(gate)
        self.fast_acceleration_std = float(fast_acceleration_std)
        self.fast_hold = float(fast_hold)
        self.q = np.zeros(self.n)
        self.v = np.zeros(self.n)
        self.u = np.zeros(self.n)
        self.fast = np.zeros(self.n, dtype=np.int64)  # ticks left on the fast gains, per joint
        self._started = False
        self._gain: tuple[float, float, float] = (float("nan"), 0.0, 0.0)  # (dt, kq, kv)
        self._last_gains_dt = float("nan")  # the period of the last gains() call, unrounded
        # (dt, kq, kv, residual gate [rad], hold [ticks]) of the fast gains
        self._fast_gain: tuple[float, float, float, float, int] = (float("nan"), 0.0, 0.0, 0.0, 0)

    def reset(self, q: np.ndarray, v: np.ndarray) -> None:
        """Start at joint positions ``q`` [rad] and velocities ``v`` [rad/s]."""
        self.q = np.array(q, dtype=float)
        self.v = np.array(v, dtype=float)
        self.u = np.zeros(self.n)
        self.fast[:] = 0
        self._started = True

    def gains(self, dt: float) -> tuple[float, float]:
        """The stationary Kalman gains ``(k_q, k_v)`` of period ``dt`` [s] in closed form
        (:func:`stationary_gains`, a few microseconds), and with ``gate`` > 0 those of
        ``fast_acceleration_std`` and the residual gate. The period is taken to the nanosecond
        (tick-to-tick time differences of one nominal period differ in their last bits: they
        get the same gains) and kept with its gains until it changes."""
        if dt == self._last_gains_dt:  # the same period as the last call: the same gains
            return self._gain[1], self._gain[2]
        self._last_gains_dt = dt
        dt = max(round(dt * 1e9), 1) / 1e9
        if self._gain[0] != dt:
            kq, kv, innovation = stationary_gains(dt, self.acceleration_std, self.position_std)
            self._gain = (dt, kq, kv)
            if self.gate > 0:
                kq_fast, kv_fast, _ = stationary_gains(dt, self.fast_acceleration_std,
                                                       self.position_std)
                self._fast_gain = (dt, kq_fast, kv_fast, self.gate * innovation,
                                   max(1, round(self.fast_hold / dt)))
        return self._gain[1], self._gain[2]

    def update(self, position: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Take one encoder reading [rad] after ``dt`` [s]; returns (q, v) (the observer's
        arrays, updated in place by :func:`hidyn.sim.kernels.observer_update`).

        Raises:
            InputShapeError: ``position`` is not one reading per joint.
        """
        position = _kernel_input(position)
        if position.shape != (self.n,):
            raise InputShapeError(f"joint positions have shape {position.shape}, expected ({self.n},)")
        if not self._started or dt <= 0.0:
            if not self._started:
                self.q = position.copy()
                self.v = np.zeros(self.n)
                self._started = True
            return self.q, self.v
        kq, kv = self.gains(dt)
        if self.gate > 0:
            _, kq_fast, kv_fast, gate, hold = self._fast_gain
            kernels.observer_update_gated(position, float(dt), kq, kv, kq_fast, kv_fast, gate,
                                          hold, self.fast, self.q, self.v, self.u)
        else:
            kernels.observer_update(position, float(dt), kq, kv, self.q, self.v, self.u)
        return self.q, self.v


class _ImuBase:
    """Shared parts: IMU to base conversion and joint state."""

    def __init__(
        self, model: pin.Model, imu_in_base: pin.SE3 | None, config: EstimatorConfig
    ) -> None:
        if model.joints[1].shortname() != "JointModelFreeFlyer":
            raise ConfigurationError("the estimator needs a model with a free-flyer root joint")
        self.model = model
        self.data = model.createData()
        self.config = config
        self.imu_in_base = imu_in_base if imu_in_base is not None else pin.SE3.Identity()
        self.q = pin.neutral(model)
        self.v = np.zeros(model.nv)
        self._time: float | None = None
        self._last_dt = 0.0
        # the filters' states (orientation, angular velocity) and whether they hold one yet
        self._imu_rotation = np.eye(3)
        self._omega = np.zeros(3)
        self._filter_started = np.zeros(2, dtype=np.bool_)
        self._rotation = np.eye(3)  # this tick's base rotation and origin acceleration
        self._acceleration = np.zeros(3)
        self._rotation_bi = np.ascontiguousarray(self.imu_in_base.rotation, dtype=float)
        self._offset_bi = np.ascontiguousarray(self.imu_in_base.translation, dtype=float)
        self.joint_observer = (
            JointObserver(model.nv - 6, config.observer_acceleration_std,
                          config.observer_position_std, config.observer_gate,
                          config.observer_fast_acceleration_std, config.observer_fast_hold)
            if config.joint_velocity == "observer" else None)
        # the compiled kernels loaded here, not in the first tick: a controller's process has no
        # plant to load them (in the first tick that stalled it by ~0.6 s, a loaded 2-core machine)
        kernels.warm_up()

    def reset(self, q: np.ndarray, v: np.ndarray | None = None) -> None:
        """Start from a known state (Pinocchio convention)."""
        q = np.asarray(q, dtype=float)
        if q.shape != (self.model.nq,):
            raise InputShapeError(f"q has shape {q.shape}, expected ({self.model.nq},)")
        self.q = q.copy()
        self.v = np.zeros(self.model.nv) if v is None else np.asarray(v, dtype=float).copy()
        if self.v.shape != (self.model.nv,):
            raise InputShapeError(f"v has shape {self.v.shape}, expected ({self.model.nv},)")
        self._time = None
        self._filter_started[:] = False
        self._initial_position = self.q[:3].copy()
        if self.joint_observer is not None:
            self.joint_observer.reset(self.q[7:], self.v[6:])
        rotation = pin.Quaternion(self.q[3:7]).toRotationMatrix()
        self._world_velocity = np.ascontiguousarray(rotation @ self.v[:3])

    def prepare(self, dt: float) -> None:
        """Compute before a loop of period ``dt`` [s] what depends on it: the joint observer's
        Kalman gains (microseconds in closed form; the first tick finds them)."""
        if self.joint_observer is not None and dt > 0:
            self.joint_observer.gains(dt)

    def _imu_to_base(self, readings: SensorReadings) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Base rotation, local angular velocity and world origin acceleration from the IMU
        (the filters of ``orientation_blend_time`` and ``angular_velocity_blend_time`` in
        one compiled pass, :func:`hidyn.sim.kernels.imu_to_base`); also writes ``q[3:7]``
        and ``v[3:6]``. The arrays returned are the estimator's, overwritten next tick.

        The complementary filter of the orientation integrates the gyro over the tick from the
        last filtered orientation, ``R_pred = R_prev exp3(w dt)``, and pulls it towards the
        measured one, ``R_pred exp3(g log3(R_pred^T R_meas))`` with ``g = 1 - exp(-dt / T)``;
        the angular velocity is low-passed with ``omega += g (omega_meas - omega)``.

        Raises:
            InputShapeError: an IMU field of the wrong size.
        """
        quat = _kernel_input(readings.imu_orientation)
        gyro = _kernel_input(readings.imu_angular_velocity)
        accel = _kernel_input(readings.imu_linear_acceleration)
        if quat.shape != (4,) or gyro.shape != (3,) or accel.shape != (3,):
            raise InputShapeError(
                f"IMU readings have shapes {quat.shape}, {gyro.shape}, {accel.shape}; expected "
                "(4,), (3,), (3,)")
        config = self.config
        kernels.imu_to_base(quat, gyro, accel, self._last_dt, self._rotation_bi, self._offset_bi,
                            float(config.orientation_blend_time),
                            float(config.angular_velocity_blend_time),
                            self._imu_rotation, self._omega, self._filter_started, self.q,
                            self.v, self._rotation, self._acceleration)
        return self._rotation, self.v[3:6], self._acceleration

    def _dt(self, readings: SensorReadings) -> float:
        dt = 0.0 if self._time is None else readings.time - self._time
        self._time = readings.time
        self._last_dt = max(dt, 0.0)
        return self._last_dt

    def set_planned_acceleration(self, qdd: np.ndarray | None) -> None:
        """The controller's planned accelerations ``(nv,)`` for the coming tick (None: none),
        which drive the joint observer's prediction (ignored without one)."""
        observer = self.joint_observer
        if observer is None:
            return
        shape = qdd.shape if type(qdd) is np.ndarray else np.shape(qdd)
        valid = (qdd is not None and shape == (self.model.nv,)
                 and self.config.use_planned_acceleration)
        u = observer.u
        if not valid:
            u[:] = 0.0
        else:
            u[:] = qdd[6:]
            # u . u is finite exactly when every entry is (or overflowed: look closer)
            if not math.isfinite(u.dot(u)) and not np.isfinite(u).all():
                u[:] = 0.0

    def _joints(self, readings: SensorReadings) -> None:
        position = readings.joint_position
        shape = position.shape if type(position) is np.ndarray else np.shape(position)
        if shape != (self.model.nq - 7,):
            raise InputShapeError(f"joint positions have shape {np.shape(position)}, expected "
                                  f"({self.model.nq - 7},)")
        self.q[7:] = position
        if self.joint_observer is None:
            self.v[6:] = readings.joint_velocity
        else:
            _, velocity = self.joint_observer.update(
                np.asarray(readings.joint_position, dtype=float), self._last_dt)
            self.v[6:] = velocity


class ImuIntegrationEstimator(_ImuBase):
    """The paper's estimator: leaky integration of the IMU acceleration (Sect. III-C).

    Args:
        model: Pinocchio model (free flyer).
        imu_in_base: IMU placement in the base frame; identity by default.
        config: Decay time constants.
    """

    def __init__(
        self,
        model: pin.Model,
        imu_in_base: pin.SE3 | None = None,
        config: EstimatorConfig | None = None,
    ) -> None:
        super().__init__(model, imu_in_base, config or EstimatorConfig())
        self.reset(pin.neutral(model))

    def update(self, readings: SensorReadings) -> tuple[np.ndarray, np.ndarray]:
        """Integrate one tick; return (q, v) (copies)."""
        dt = self._dt(readings)
        rotation, _, acceleration = self._imu_to_base(readings)  # and q[3:7], v[3:6]
        config = self.config
        # dv/dt = a - v / T_decay, exact for constant a over the tick.
        decay = np.exp(-dt / config.velocity_decay_time)
        self._world_velocity = (
            decay * self._world_velocity + (1 - decay) * config.velocity_decay_time * acceleration
        )
        position = self.q[:3] + dt * self._world_velocity
        if config.position_decay_time > 0:
            pull = 1.0 - np.exp(-dt / config.position_decay_time)
            position += pull * (self._initial_position - position)
        self.q[:3] = position
        kernels.transpose_times(rotation, self._world_velocity, self.v[:3])  # = rotation.T @ w
        self._joints(readings)
        return self.q.copy(), self.v.copy()


class LegImuEstimator(_ImuBase):
    """Stance-leg kinematics fused with IMU integration (complementary filter).

    A foot whose F/T normal force exceeds the threshold is assumed not to move: its frame
    velocity ``J_foot v = 0`` gives the base linear velocity from the joint velocities and the
    gyro, and its position (anchored when it touched down) gives the base position. These
    low-frequency measurements correct the integrated IMU acceleration.

    Args:
        model: Pinocchio model (free flyer).
        foot_frames: Sole frame names (the F/T keys).
        imu_in_base: IMU placement in the base frame; identity by default.
        config: Filter time constants and contact threshold.

    Raises:
        ConfigurationError: A foot frame the model does not have.
    """

    def __init__(
        self,
        model: pin.Model,
        foot_frames: Sequence[str],
        imu_in_base: pin.SE3 | None = None,
        config: EstimatorConfig | None = None,
    ) -> None:
        super().__init__(model, imu_in_base, config or EstimatorConfig(kind="leg_imu"))
        self.foot_frames = tuple(foot_frames)
        for frame in self.foot_frames:
            if not model.existFrame(frame):
                raise ConfigurationError(
                    f"foot frame {frame!r} is not in the model; frames are {[f.name for f in model.frames]}"
                )
        self._foot_ids = {f: model.getFrameId(f) for f in self.foot_frames}
        # the kinematics pass's results the feet need, by address (hidyn.model.addresses):
        # per foot its parent joint's world rotation, translation and spatial velocity, views
        # of this estimator's Pinocchio data (kept referenced here, as long as the data), and
        # the sole's position in that joint
        joints = [model.frames[self._foot_ids[f]].parentJoint for f in self.foot_frames]
        data = self.data
        self._joint_views = tuple(view for j in joints for view in (
            data.oMi[j].rotation, data.oMi[j].translation, data.v[j].vector))
        try:
            self._joint_addr, self._joint_dims = address_table(
                self._joint_views, [True, False, False] * len(joints))
        except ValueError as e:
            raise ConfigurationError(f"LegImuEstimator: Pinocchio's data views: {e}") from e
        self._sole_in_joint = np.array(
            [model.frames[self._foot_ids[f]].placement.translation for f in self.foot_frames],
            dtype=float).reshape(len(joints), 3)
        nfeet = len(self.foot_frames)
        # per foot: in stance, normal force [N], foot - base [m] and foot velocity with the
        # base at rest [m/s] (world axes), anchor [m] and whether it holds one
        self._stance = np.zeros(nfeet, dtype=np.bool_)
        self._weights = np.zeros(nfeet)
        self._offsets = np.zeros((nfeet, 3))
        self._foot_velocity = np.zeros((nfeet, 3))
        self._anchor_position = np.zeros((nfeet, 3))
        self._anchored = np.zeros(nfeet, dtype=np.bool_)
        self._q_kin = np.zeros(model.nq)
        self._v_joint = np.zeros(model.nv)
        self.reset(pin.neutral(model))

    def reset(self, q: np.ndarray, v: np.ndarray | None = None) -> None:
        """Start from a known state; feet anchors are re-taken at the next contact."""
        super().reset(q, v)
        self._anchored[:] = False

    def _imu_and_joints(self, readings: SensorReadings) -> None:
        """:meth:`_imu_to_base` and :meth:`_joints`, then the kinematics pass's inputs
        ``q_kin`` and ``v_joint``: ``q`` and ``v`` with the base at the origin and its linear
        velocity zero. With the joint observer running (started, a period > 0) and readings
        of the right sizes, all of it in one compiled call
        (:func:`hidyn.sim.kernels.imu_and_observed_joints`: the same arithmetic); otherwise
        step by step (which raises on readings of the wrong size)."""
        observer = self.joint_observer
        dt = self._last_dt
        if observer is not None and observer._started and dt > 0.0:
            quat = _kernel_input(readings.imu_orientation)
            gyro = _kernel_input(readings.imu_angular_velocity)
            accel = _kernel_input(readings.imu_linear_acceleration)
            position = _kernel_input(readings.joint_position)
            if (quat.shape == (4,) and gyro.shape == (3,) and accel.shape == (3,)
                    and position.shape == (observer.n,)):
                kq, kv = observer.gains(dt)
                _, kq_fast, kv_fast, gate, hold = observer._fast_gain
                config = self.config
                kernels.imu_and_observed_joints(
                    quat, gyro, accel, dt, self._rotation_bi, self._offset_bi,
                    float(config.orientation_blend_time),
                    float(config.angular_velocity_blend_time), self._imu_rotation, self._omega,
                    self._filter_started, self._rotation, self._acceleration, position, kq, kv,
                    observer.gate > 0, kq_fast, kv_fast, gate, hold, observer.fast, observer.q,
                    observer.v, observer.u, self.q, self.v, self._q_kin, self._v_joint)
                return
        self._imu_to_base(readings)  # the shape checks, the observer's start
        self._joints(readings)
        q_kin, v_joint = self._q_kin, self._v_joint
        q_kin[:] = self.q
        q_kin[:3] = 0.0
        v_joint[:] = self.v
        v_joint[:3] = 0.0

    def stance_feet(self, readings: SensorReadings) -> list[str]:
        """Feet loaded above the contact threshold."""
        return [
            f
            for f in self.foot_frames
            if f in readings.foot_wrench
            and readings.foot_wrench[f][2] > self.config.contact_force_threshold
        ]

    def update(self, readings: SensorReadings) -> tuple[np.ndarray, np.ndarray]:
        """Fuse one tick; return (q, v) (copies).

        The IMU predicts the world velocity (``+ dt a``) and position; every foot loaded above
        ``contact_force_threshold`` gives the base velocity ``-v_foot`` (the foot's velocity
        with the base's linear velocity at zero, world axes: the foot is taken as stationary)
        and the base position ``anchor - (foot - base)`` (the anchor is where the foot was when
        it touched down); their means weighted by the normal forces pull the prediction with
        ``velocity_blend_time`` and ``position_blend_time``. One forward-kinematics pass of
        Pinocchio (placements and velocities), then the stance feet's positions and velocities
        and the arithmetic in one compiled call
        (:func:`hidyn.sim.kernels.leg_imu_fuse_kinematics`).
        """
        dt = self._dt(readings)
        self._imu_and_joints(readings)  # q[3:], v[3:], and q_kin, v_joint
        rotation, acceleration = self._rotation, self._acceleration  # the base's, this tick
        wrenches = readings.foot_wrench
        threshold = self.config.contact_force_threshold
        stance, weights = self._stance, self._weights
        any_stance = False
        for k, frame in enumerate(self.foot_frames):
            wrench = wrenches.get(frame)
            fz = float(wrench[2]) if wrench is not None else 0.0
            on = wrench is not None and fz > threshold
            stance[k] = on
            if on:
                weights[k] = fz
                any_stance = True
        if any_stance:
            pin.forwardKinematics(self.model, self.data, self._q_kin, self._v_joint)
        config = self.config
        # the stance feet's positions and velocities from that pass, then the fusion
        kernels.leg_imu_fuse_kinematics(
            self._joint_addr, self._joint_dims, self._sole_in_joint, float(dt), acceleration,
            rotation, stance, weights, self._offsets, self._foot_velocity, self._anchor_position,
            self._anchored, self._world_velocity, self.q, self.v,
            float(config.velocity_blend_time), float(config.position_blend_time))
        return self.q.copy(), self.v.copy()


class MocapEstimator(_ImuBase):
    """Base state from motion capture, joints from the encoders (ideal conditions)."""

    def __init__(self, model: pin.Model, config: EstimatorConfig | None = None) -> None:
        super().__init__(model, None, config or EstimatorConfig(kind="mocap"))
        self.reset(pin.neutral(model))

    def update(self, readings: SensorReadings) -> tuple[np.ndarray, np.ndarray]:
        """Copy the motion-capture base state; raise if motion capture is off."""
        if readings.mocap_q is None or readings.mocap_v is None:
            raise ConfigurationError(
                "MocapEstimator needs SensorConfig(mocap=MocapConfig(enabled=True))"
            )
        self._dt(readings)
        self.q[:7] = readings.mocap_q
        self.v[:6] = readings.mocap_v
        self._joints(readings)
        return self.q.copy(), self.v.copy()


class LoadCalibration:
    """The robot's unmodelled weight from its foot F/T sensors and IMU, at the start of a run.

    While the robot stands, the measured vertical contact force exceeds what the model's mass
    needs by ``d = F_z - m_model (g + a_z)`` (``a_z`` the IMU's vertical acceleration of the
    base, standing in for the CoM's): an unmodelled load (``d = dm g``). For the first
    ``duration`` seconds ``d`` is low-passed with time constant ``time_constant``, then it
    is frozen; the controller side adds it to the desired rate of vertical momentum, so the
    CoM does not sag under the load while an integral would still be winding up.

    Args:
        mass: the model's total mass [kg].
        duration: [s] calibration time from the start (0: off, ``force`` stays 0).
        time_constant: [s] of the low-pass while calibrating.
        min_force_fraction: the feet must carry this fraction of the model's weight for a
            sample to count.
    """

    def __init__(self, mass: float, duration: float, time_constant: float = 0.02,
                 min_force_fraction: float = 0.5) -> None:
        if duration < 0 or time_constant <= 0:
            raise ConfigurationError(
                f"LoadCalibration needs duration >= 0 and time_constant > 0, got {duration}, "
                f"{time_constant}")
        self.mass = float(mass)
        self.duration = float(duration)
        self.time_constant = float(time_constant)
        self.min_force_fraction = float(min_force_fraction)
        self.reset()

    def reset(self) -> None:
        """Forget the estimate (a new run)."""
        #: [N] the unmodelled vertical load (positive: heavier than the model)
        self.force = 0.0
        self._start: float | None = None
        self._last: float | None = None

    def finished(self, t: float) -> bool:
        """Whether the calibration is over at time ``t`` [s] (or off): :meth:`update` would
        return :attr:`force` unchanged, so a caller may skip building its arguments."""
        return self.duration <= 0 or (self._start is not None and t - self._start > self.duration)

    def update(self, readings: SensorReadings, sole_rotations: dict[str, np.ndarray]) -> float:
        """Take one tick of readings; ``sole_rotations`` maps each F/T frame to its world
        rotation (the controller's kinematics). Returns :attr:`force` [N]."""
        if self.duration <= 0:
            return self.force
        t = readings.time
        if self._start is None:
            self._start = t
        if t - self._start > self.duration:
            return self.force
        fz = 0.0
        for frame, rotation in sole_rotations.items():
            wrench = readings.foot_wrench.get(frame)
            if wrench is not None:
                fz += float(rotation[2] @ np.asarray(wrench[:3]))
        rotation_imu = pin.Quaternion(np.asarray(readings.imu_orientation)).toRotationMatrix()
        a_z = float(rotation_imu[2] @ readings.imu_linear_acceleration) + GRAVITY[2]
        dt = 0.0 if self._last is None else max(t - self._last, 0.0)
        self._last = t
        if not (math.isfinite(fz) and math.isfinite(a_z)) or fz < self.min_force_fraction * self.mass * 9.81:
            return self.force
        sample = fz - self.mass * (-GRAVITY[2] + a_z)
        if dt > 0:
            self.force += (1.0 - np.exp(-dt / self.time_constant)) * (sample - self.force)
        return self.force


def make_estimator(
    config: EstimatorConfig,
    model: pin.Model,
    foot_frames: Sequence[str],
    imu_in_base: pin.SE3 | None = None,
) -> BaseEstimator:
    """Build the estimator named by ``config.kind``."""
    if config.kind == "leg_imu":
        return LegImuEstimator(model, foot_frames, imu_in_base, config)
    if config.kind == "mocap":
        return MocapEstimator(model, config)
    return ImuIntegrationEstimator(model, imu_in_base, config)


__all__ = [
    "BaseEstimator",
    "EstimatorConfig",
    "ImuIntegrationEstimator",
    "JointObserver",
    "LegImuEstimator",
    "LoadCalibration",
    "MocapEstimator",
    "make_estimator",
    "stationary_gains",
]
