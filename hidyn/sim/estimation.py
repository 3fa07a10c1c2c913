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
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
import pinocchio as pin

from hidyn.errors import ConfigurationError, InputShapeError
from hidyn.sim.kernels import cross3
from hidyn.sim.sensors import SensorReadings

GRAVITY = np.array([0.0, 0.0, -9.81])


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
    """

    kind: Literal["imu_integration", "leg_imu", "mocap"] = "imu_integration"
    velocity_decay_time: float = 0.5
    position_decay_time: float = 0.0
    velocity_blend_time: float = 0.02
    position_blend_time: float = 0.05
    contact_force_threshold: float = 30.0

    def __post_init__(self) -> None:
        if self.kind not in ("imu_integration", "leg_imu", "mocap"):
            raise ConfigurationError(
                f"unknown estimator {self.kind!r}; use 'imu_integration', 'leg_imu' or 'mocap'"
            )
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
        self._initial_position = self.q[:3].copy()
        rotation = pin.Quaternion(self.q[3:7]).toRotationMatrix()
        self._world_velocity = rotation @ self.v[:3]

    def _imu_to_base(self, readings: SensorReadings) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Base rotation, local angular velocity and world origin acceleration from the IMU."""
        rotation_imu = pin.Quaternion(np.asarray(readings.imu_orientation)).toRotationMatrix()
        rotation_bi = self.imu_in_base.rotation
        rotation = rotation_imu @ rotation_bi.T
        omega = rotation_bi @ readings.imu_angular_velocity
        acceleration = rotation_imu @ readings.imu_linear_acceleration + GRAVITY
        # Move the acceleration from the IMU to the base origin (angular acceleration neglected).
        offset = rotation @ self.imu_in_base.translation
        omega_world = rotation @ omega
        acceleration -= cross3(omega_world, cross3(omega_world, offset))
        return rotation, omega, acceleration

    def _dt(self, readings: SensorReadings) -> float:
        dt = 0.0 if self._time is None else readings.time - self._time
        self._time = readings.time
        return max(dt, 0.0)

    def _joints(self, readings: SensorReadings) -> None:
        self.q[7:] = readings.joint_position
        self.v[6:] = readings.joint_velocity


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
        self.q[:7] = readings.mocap_q
        self.v[:6] = readings.mocap_v
        self._joints(readings)
        return self.q.copy(), self.v.copy()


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
    "LegImuEstimator",
    "MocapEstimator",
    "make_estimator",
]
