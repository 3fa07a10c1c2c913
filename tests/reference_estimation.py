"""The estimators' former numpy implementation (hidyn 0.x before the compiled kernels of
:mod:`hidyn.sim.kernels`), kept as the reference the tests compare the compiled ones with.

Copied from ``hidyn/sim/estimation.py`` as it was (the joint observer's gains since taken
from the library's closed form, whose reference is the Riccati recursion
:func:`riccati_gains`); not used by the library.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pinocchio as pin

from hidyn.errors import ConfigurationError, InputShapeError
from hidyn.sim.estimation import GRAVITY, EstimatorConfig, stationary_gains
from hidyn.sim.kernels import cross3
from hidyn.sim.sensors import SensorReadings


def riccati_gains(dt: float, acceleration_std: float, position_std: float,
                  max_steps: int = 1_000_000) -> tuple[float, float, float]:
    """``(k_q, k_v, innovation std)`` of :class:`JointObserver`'s filter by its Riccati
    recursion iterated until the gains change by less than 1e-15 (relative) per step: the
    reference of :func:`hidyn.sim.estimation.stationary_gains`' closed form. In plain floats,
    the covariance ``[[a, b], [b, c]]`` predicted with ``F = [[1, dt], [0, 1]]`` and the
    piecewise-constant white acceleration ``G = (dt^2 / 2, dt)``, then corrected by a position
    measurement; its fixed point carries a round-off of up to ~1e-11 (relative) for tracking
    indices ~1e-4 (the closed form is exact to ~1e-16 there, checked against this recursion
    in 40 decimal digits)."""
    h = 0.5 * dt * dt
    w = acceleration_std * acceleration_std
    q00, q01, q11 = h * h * w, h * dt * w, dt * dt * w
    r = position_std * position_std
    a, b, c = r, 0.0, r / (dt * dt)
    kq = kv = 0.0
    for _ in range(max_steps):
        a, b, c = a + dt * (2.0 * b + dt * c) + q00, b + dt * c + q01, c + q11
        s = a + r
        kq_new, kv_new = a / s, b / s
        a, b, c = a - kq_new * a, b - kq_new * b, c - kv_new * b
        if abs(kq_new - kq) <= 1e-15 * kq_new and abs(kv_new - kv) <= 1e-15 * kv_new:
            return kq_new, kv_new, float(np.sqrt(s))
        kq, kv = kq_new, kv_new
    raise RuntimeError(f"the Riccati recursion did not converge in {max_steps} steps")


class JointObserver:
    """Joint positions and velocities from the encoders by a steady-state Kalman filter.

    Per joint the state ``(q, v)`` follows ``q+ = q + dt v + dt^2/2 u``, ``v+ = v + dt u``
    with ``u`` the planned acceleration (0 when none is given) and a white acceleration error
    of ``acceleration_std``; the encoder reading (noise ``position_std``) corrects it with the
    stationary Kalman gain (computed once per period ``dt``). Against finite differences and a
    low-pass this filters the encoder noise and quantisation while the planned acceleration
    carries the motion through, so the velocity lags less for the same noise.

    Args:
        n: number of joints.
        acceleration_std: process noise [rad/s^2].
        position_std: measurement noise [rad].
    """

    def __init__(self, n: int, acceleration_std: float, position_std: float,
                 gate: float = 0.0, fast_acceleration_std: float = 30.0,
                 fast_hold: float = 0.05) -> None:
        self.n = int(n)
        self.acceleration_std = float(acceleration_std)
        self.position_std = float(position_std)
        self.gate, self.fast_acceleration_std = float(gate), float(fast_acceleration_std)
        self.fast_hold = float(fast_hold)
        self.q = np.zeros(self.n)
        self.v = np.zeros(self.n)
        self.u = np.zeros(self.n)
        self.fast = np.zeros(self.n, dtype=int)
        self._started = False
        self._gain: tuple = (float("nan"), 0.0, 0.0)  # (dt, kq, kv, fast kq, kv, gate, hold)

    def reset(self, q: np.ndarray, v: np.ndarray) -> None:
        """Start at joint positions ``q`` [rad] and velocities ``v`` [rad/s]."""
        self.q = np.array(q, dtype=float)
        self.v = np.array(v, dtype=float)
        self.u = np.zeros(self.n)
        self.fast = np.zeros(self.n, dtype=int)
        self._started = True

    def gains(self, dt: float) -> tuple[float, float]:
        """The stationary Kalman gains ``(k_q, k_v)`` of period ``dt`` [s] (to the
        nanosecond) by the library's closed form, as the compiled observer takes them: the
        comparison is of the filter's arithmetic (the closed form's own reference is
        :func:`riccati_gains`)."""
        dt = max(round(dt * 1e9), 1) / 1e9
        if self._gain[0] != dt:
            kq, kv, innovation = stationary_gains(dt, self.acceleration_std, self.position_std)
            kq_fast, kv_fast, _ = stationary_gains(dt, self.fast_acceleration_std,
                                                   self.position_std)
            self._gain = (dt, kq, kv, kq_fast, kv_fast, self.gate * innovation,
                          max(1, round(self.fast_hold / dt)))
        return self._gain[1], self._gain[2]

    def update(self, position: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Take one encoder reading [rad] after ``dt`` [s]; returns (q, v) (views)."""
        if not self._started or dt <= 0.0:
            if not self._started:
                self.q = np.array(position, dtype=float)
                self.v = np.zeros(self.n)
                self._started = True
            return self.q, self.v
        kq, kv = self.gains(dt)
        u = self.u
        q_pred = self.q + dt * self.v + (0.5 * dt * dt) * u
        v_pred = self.v + dt * u
        residual = position - q_pred
        if self.gate > 0:  # the innovation gate: fast gains for a while after a large residual
            _, _, _, kq_fast, kv_fast, gate, hold = self._gain
            self.fast = np.where(np.abs(residual) > gate, hold, self.fast)
            on = self.fast > 0
            self.fast = np.where(on, self.fast - 1, self.fast)
            kq, kv = np.where(on, kq_fast, kq), np.where(on, kv_fast, kv)
        self.q = q_pred + kq * residual
        self.v = v_pred + kv * residual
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
        self._imu_rotation: np.ndarray | None = None
        self._omega: np.ndarray | None = None
        self.joint_observer = (
            JointObserver(model.nv - 6, config.observer_acceleration_std,
                          config.observer_position_std, config.observer_gate,
                          config.observer_fast_acceleration_std, config.observer_fast_hold)
            if config.joint_velocity == "observer" else None)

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
        self._imu_rotation = None
        self._omega = None
        self._initial_position = self.q[:3].copy()
        if self.joint_observer is not None:
            self.joint_observer.reset(self.q[7:], self.v[6:])
        rotation = pin.Quaternion(self.q[3:7]).toRotationMatrix()
        self._world_velocity = rotation @ self.v[:3]

    def _imu_to_base(self, readings: SensorReadings) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Base rotation, local angular velocity and world origin acceleration from the IMU."""
        rotation_imu = pin.Quaternion(np.asarray(readings.imu_orientation)).toRotationMatrix()
        blend = self.config.orientation_blend_time
        if blend > 0:
            rotation_imu = self._blend_orientation(rotation_imu, readings, blend)
        rotation_bi = self.imu_in_base.rotation
        rotation = rotation_imu @ rotation_bi.T
        omega = rotation_bi @ readings.imu_angular_velocity
        blend = self.config.angular_velocity_blend_time
        if blend > 0:
            omega = self._blend_angular_velocity(omega, blend)
        acceleration = rotation_imu @ readings.imu_linear_acceleration + GRAVITY
        # Move the acceleration from the IMU to the base origin (angular acceleration neglected).
        offset = rotation @ self.imu_in_base.translation
        omega_world = rotation @ omega
        acceleration -= cross3(omega_world, cross3(omega_world, offset))
        return rotation, omega, acceleration

    def _blend_orientation(self, measured: np.ndarray, readings: SensorReadings,
                           blend: float) -> np.ndarray:
        """The IMU orientation through the complementary filter (gyro integrated, pulled
        towards the measured orientation with time constant ``blend``)."""
        previous = self._imu_rotation
        dt = self._last_dt  # the tick's period (_dt runs first)
        if previous is None:
            self._imu_rotation = measured
            return measured
        predicted = previous @ pin.exp3(np.asarray(readings.imu_angular_velocity) * dt)
        gain = 1.0 - np.exp(-dt / blend)
        rotation = predicted @ pin.exp3(gain * pin.log3(predicted.T @ measured))
        self._imu_rotation = rotation
        return rotation

    def _blend_angular_velocity(self, measured: np.ndarray, blend: float) -> np.ndarray:
        """The base angular velocity through the first-order low-pass."""
        previous = self._omega
        dt = self._last_dt
        if previous is None or dt <= 0.0:
            self._omega = measured.copy()
            return measured
        gain = 1.0 - np.exp(-dt / blend)
        self._omega = previous + gain * (measured - previous)
        return self._omega.copy()

    def _dt(self, readings: SensorReadings) -> float:
        dt = 0.0 if self._time is None else readings.time - self._time
        self._time = readings.time
        self._last_dt = max(dt, 0.0)
        return self._last_dt

    def set_planned_acceleration(self, qdd: np.ndarray | None) -> None:
        """The controller's planned accelerations ``(nv,)`` for the coming tick (None: none),
        which drive the joint observer's prediction (ignored without one)."""
        valid = (qdd is not None and np.shape(qdd) == (self.model.nv,)
                 and self.config.use_planned_acceleration)
        observer = self.joint_observer
        if observer is None:
            return
        if not valid:
            observer.u[:] = 0.0
        else:
            observer.u[:] = qdd[6:]
            if not np.isfinite(observer.u).all():
                observer.u[:] = 0.0

    def _joints(self, readings: SensorReadings) -> None:
        self.q[7:] = readings.joint_position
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
        rotation, omega, acceleration = self._imu_to_base(readings)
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
        self.q[3:7] = pin.Quaternion(rotation).coeffs()
        self.v[:3] = rotation.T @ self._world_velocity
        self.v[3:6] = omega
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
        self.reset(pin.neutral(model))

    def reset(self, q: np.ndarray, v: np.ndarray | None = None) -> None:
        """Start from a known state; feet anchors are re-taken at the next contact."""
        super().reset(q, v)
        self._anchors: dict[str, np.ndarray] = {}

    def stance_feet(self, readings: SensorReadings) -> list[str]:
        """Feet loaded above the contact threshold."""
        return [
            f
            for f in self.foot_frames
            if f in readings.foot_wrench
            and readings.foot_wrench[f][2] > self.config.contact_force_threshold
        ]

    def update(self, readings: SensorReadings) -> tuple[np.ndarray, np.ndarray]:
        """Fuse one tick; return (q, v) (copies)."""
        dt = self._dt(readings)
        rotation, omega, acceleration = self._imu_to_base(readings)
        self.q[3:7] = pin.Quaternion(rotation).coeffs()
        self._joints(readings)
        self.v[3:6] = omega
        # Predict with the IMU.
        self._world_velocity = self._world_velocity + dt * acceleration
        position = self.q[:3] + dt * self._world_velocity
        stance = self.stance_feet(readings)
        for frame in list(self._anchors):
            if frame not in stance:
                del self._anchors[frame]
        if stance:
            model, data = self.model, self.data
            q_kin = self.q.copy()
            q_kin[:3] = 0.0
            pin.forwardKinematics(model, data, q_kin)
            pin.updateFramePlacements(model, data)
            velocity_sum = np.zeros(3)
            position_sum = np.zeros(3)
            weight_sum = 0.0
            v_joint = self.v.copy()
            v_joint[:3] = 0.0
            for frame in stance:
                frame_id = self._foot_ids[frame]
                J = pin.computeFrameJacobian(model, data, q_kin, frame_id, pin.LOCAL_WORLD_ALIGNED)
                # Foot linear velocity = R v_lin + (rest): zero when stationary.
                rest = J[:3] @ v_joint
                base_velocity_world = -rest  # J[:3, :3] = R, so R v_lin = -rest
                foot_offset = data.oMf[frame_id].translation  # foot - base, world axes
                if frame not in self._anchors:
                    self._anchors[frame] = position + foot_offset
                weight = float(readings.foot_wrench[frame][2])
                velocity_sum += weight * base_velocity_world
                position_sum += weight * (self._anchors[frame] - foot_offset)
                weight_sum += weight
            config = self.config
            velocity_gain = 1.0 - np.exp(-dt / config.velocity_blend_time)
            position_gain = 1.0 - np.exp(-dt / config.position_blend_time)
            self._world_velocity += velocity_gain * (
                velocity_sum / weight_sum - self._world_velocity
            )
            position += position_gain * (position_sum / weight_sum - position)
        self.q[:3] = position
        self.v[:3] = rotation.T @ self._world_velocity
        return self.q.copy(), self.v.copy()
