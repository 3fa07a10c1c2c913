"""What the real robot tells the controller: encoders, joint velocities, pelvis IMU, foot F/T.

:class:`Sensors` reads a :class:`hidyn.sim.plant.Plant` once per control tick and returns a
:class:`SensorReadings`; this is all a controller and a state estimator may see. Each sensor's
imperfections can be switched off (``noisy=False``) for an ideal reading. Defaults resemble the
paper's hydraulic robot (Sect. III-A): joint position sensors, velocities by finite differences
and low-pass filtering, a pelvis IMU, 6-axis force sensors in the feet, commands at 1 kHz.

Noise is drawn from one seeded :class:`numpy.random.Generator`, so runs are repeatable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import mujoco
import numpy as np

from hidyn.errors import ConfigurationError
from hidyn.sim import kernels
from hidyn.sim.plant import Plant


def _positive(owner: str, **values: float) -> None:
    for name, value in values.items():
        if value < 0:
            raise ConfigurationError(f"{owner}.{name} must be >= 0, got {value}")


@dataclass(frozen=True)
class EncoderConfig:
    """Joint position sensors.

    Attributes:
        noisy: Apply quantisation and noise.
        resolution: Quantisation step [rad].
        noise_std: White noise standard deviation [rad].
    """

    noisy: bool = True
    resolution: float = 2.0 * np.pi / 2**16
    noise_std: float = 5.0e-5

    def __post_init__(self) -> None:
        _positive("EncoderConfig", resolution=self.resolution, noise_std=self.noise_std)


@dataclass(frozen=True)
class JointVelocityConfig:
    """Joint velocity estimation.

    Attributes:
        source: ``"finite_difference"`` (of the encoder readings, then a first-order low-pass)
            or ``"tachometer"`` (MuJoCo's joint velocity: ideal).
        cutoff_frequency: Low-pass cut-off [Hz]; 0 for no filter.
    """

    source: Literal["finite_difference", "tachometer"] = "finite_difference"
    cutoff_frequency: float = 50.0

    def __post_init__(self) -> None:
        if self.source not in ("finite_difference", "tachometer"):
            raise ConfigurationError(f"unknown joint velocity source {self.source!r}")
        _positive("JointVelocityConfig", cutoff_frequency=self.cutoff_frequency)


@dataclass(frozen=True)
class ImuConfig:
    """Pelvis IMU (gyroscope, accelerometer, orientation filter output).

    Attributes:
        noisy: Apply noise and biases.
        gyro_noise_std: Gyro white noise per sample [rad/s].
        gyro_bias_std: Std of the constant gyro bias drawn at reset [rad/s].
        accel_noise_std: Accelerometer white noise per sample [m/s^2].
        accel_bias_std: Std of the constant accelerometer bias drawn at reset [m/s^2].
        orientation_noise_std: Orientation noise per axis (rotation vector) [rad].
    """

    noisy: bool = True
    gyro_noise_std: float = 0.005
    gyro_bias_std: float = 0.002
    accel_noise_std: float = 0.05
    accel_bias_std: float = 0.02
    orientation_noise_std: float = 0.002

    def __post_init__(self) -> None:
        _positive(
            "ImuConfig",
            gyro_noise_std=self.gyro_noise_std,
            gyro_bias_std=self.gyro_bias_std,
            accel_noise_std=self.accel_noise_std,
            accel_bias_std=self.accel_bias_std,
            orientation_noise_std=self.orientation_noise_std,
        )


@dataclass(frozen=True)
class ForceTorqueConfig:
    """6-axis force/torque sensor per foot.

    Attributes:
        noisy: Apply noise.
        force_noise_std: Force noise [N].
        torque_noise_std: Torque noise [N m].
    """

    noisy: bool = True
    force_noise_std: float = 2.0
    torque_noise_std: float = 0.1

    def __post_init__(self) -> None:
        _positive(
            "ForceTorqueConfig",
            force_noise_std=self.force_noise_std,
            torque_noise_std=self.torque_noise_std,
        )


@dataclass(frozen=True)
class MocapConfig:
    """Motion capture of the base (a lab's ground-truth-like base pose and twist).

    Attributes:
        enabled: Provide :attr:`SensorReadings.mocap_q` and :attr:`SensorReadings.mocap_v`.
    """

    enabled: bool = False


@dataclass(frozen=True)
class SensorConfig:
    """All sensors of the robot.

    Attributes:
        encoders: Joint position sensors.
        joint_velocity: Joint velocity estimation.
        imu: Pelvis IMU.
        force_torque: Foot F/T sensors.
        mocap: Base motion capture.
        seed: Seed of the noise generator.
    """

    encoders: EncoderConfig = field(default_factory=EncoderConfig)
    joint_velocity: JointVelocityConfig = field(default_factory=JointVelocityConfig)
    imu: ImuConfig = field(default_factory=ImuConfig)
    force_torque: ForceTorqueConfig = field(default_factory=ForceTorqueConfig)
    mocap: MocapConfig = field(default_factory=MocapConfig)
    seed: int = 0

    @classmethod
    def ideal(cls, mocap: bool = True) -> SensorConfig:
        """Noise-free sensors, exact joint velocities and (by default) base motion capture."""
        return cls(
            encoders=EncoderConfig(noisy=False),
            joint_velocity=JointVelocityConfig(source="tachometer", cutoff_frequency=0.0),
            imu=ImuConfig(noisy=False),
            force_torque=ForceTorqueConfig(noisy=False),
            mocap=MocapConfig(enabled=mocap),
        )


@dataclass(frozen=True)
class SensorReadings:
    """One tick of sensor data.

    Joint vectors are in Pinocchio joint order (``q[7:]``, ``v[6:]``).

    Attributes:
        time: Time stamp [s].
        joint_position: Encoder readings [rad].
        joint_velocity: Joint velocities [rad/s].
        joint_torque: Load-cell torques (applied over the last tick) [N m], actuated order.
        imu_angular_velocity: Gyro, IMU frame [rad/s].
        imu_linear_acceleration: Accelerometer specific force (acceleration minus gravity),
            IMU frame [m/s^2]; reads about +9.81 along the up axis at rest.
        imu_orientation: IMU frame orientation in the world, quaternion (x, y, z, w).
        foot_wrench: Sole frame -> ground-on-foot wrench (force [N], torque [N m]) in the sole
            frame about its origin.
        mocap_q: Base pose (x, y, z, qx, qy, qz, qw) when motion capture is on.
        mocap_v: Base twist (local linear [m/s], local angular [rad/s]) when motion capture is on.
    """

    time: float
    joint_position: np.ndarray
    joint_velocity: np.ndarray
    joint_torque: np.ndarray
    imu_angular_velocity: np.ndarray
    imu_linear_acceleration: np.ndarray
    imu_orientation: np.ndarray
    foot_wrench: dict[str, np.ndarray]
    mocap_q: np.ndarray | None = None
    mocap_v: np.ndarray | None = None


_SITE = mujoco.mjtObj.mjOBJ_SITE

#: MuJoCo's (w, x, y, z) indices of Pinocchio's (x, y, z, w)
_WXYZ_TO_XYZW = np.array([1, 2, 3, 0])


def _quat_mul_xyzw(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ax, ay, az, aw = a.tolist()  # Python floats: the same IEEE products, without numpy scalars
    bx, by, bz, bw = b.tolist()
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def _small_rotation_xyzw(rotation_vector: np.ndarray) -> np.ndarray:
    angle = math.sqrt(rotation_vector.dot(rotation_vector))  # = np.linalg.norm
    if angle < 1e-12:
        return np.array([0.0, 0.0, 0.0, 1.0])
    s = float(np.sin(angle / 2))  # numpy's sin and cos, as before (not math's)
    x, y, z = rotation_vector.tolist()  # (v / angle) * sin(angle / 2), entry by entry
    return np.array([x / angle * s, y / angle * s, z / angle * s, float(np.cos(angle / 2))])


def _rotate_xyzw(quat: np.ndarray, rotation_vector: np.ndarray) -> np.ndarray:
    """``_quat_mul_xyzw(quat, _small_rotation_xyzw(rotation_vector))`` in Python floats, with
    the same operations in the same order (one array, not three)."""
    angle = math.sqrt(rotation_vector.dot(rotation_vector))  # = np.linalg.norm
    ax, ay, az, aw = quat.tolist()
    if angle < 1e-12:
        bx = by = bz = 0.0
        bw = 1.0
    else:
        s = float(np.sin(angle / 2))
        x, y, z = rotation_vector.tolist()
        bx, by, bz, bw = x / angle * s, y / angle * s, z / angle * s, float(np.cos(angle / 2))
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def make_readings(time, joint_position, joint_velocity, joint_torque, imu_angular_velocity,
                  imu_linear_acceleration, imu_orientation, foot_wrench, mocap_q=None,
                  mocap_v=None) -> SensorReadings:
    """``SensorReadings(...)`` with the fields in their order, built without the frozen
    dataclass's per-field ``object.__setattr__`` (the slower part of a reading's construction).
    The fields are taken as given (as the constructor does)."""
    readings = object.__new__(SensorReadings)
    readings.__dict__.update(
        time=time, joint_position=joint_position, joint_velocity=joint_velocity,
        joint_torque=joint_torque, imu_angular_velocity=imu_angular_velocity,
        imu_linear_acceleration=imu_linear_acceleration, imu_orientation=imu_orientation,
        foot_wrench=foot_wrench, mocap_q=mocap_q, mocap_v=mocap_v)
    return readings


class Sensors:
    """Sensor suite reading a plant.

    Args:
        plant: The simulated robot.
        config: Sensor options.

    Call :meth:`reset` after :meth:`Plant.reset` and :meth:`read` after every
    :meth:`Plant.step`.
    """

    def __init__(self, plant: Plant, config: SensorConfig | None = None) -> None:
        self.plant = plant
        self.config = config or SensorConfig()
        mapping = plant.mapping
        # MuJoCo qpos / qvel indices of the Pinocchio joint order (q[7:], v[6:]).
        self._joint_q_index = np.ascontiguousarray(mapping.q_index[7:], dtype=np.int64)
        self._joint_v_index = mapping.v_index[6:]
        kernels.warm_up()
        self.reset()

    def reset(self) -> None:
        """Restart the noise generator, draw new biases and restart the velocity filter."""
        self.rng = np.random.default_rng(self.config.seed)
        imu = self.config.imu
        noisy = imu.noisy
        self.gyro_bias = self.rng.normal(0.0, imu.gyro_bias_std, 3) if noisy else np.zeros(3)
        self.accel_bias = self.rng.normal(0.0, imu.accel_bias_std, 3) if noisy else np.zeros(3)
        self._previous_position: np.ndarray | None = None
        self._previous_time = 0.0
        self._velocity = np.zeros(len(self._joint_v_index))
        self._plan_noise()

    def _plan_noise(self) -> None:
        """Where each sensor's white noise sits in the one standard-normal draw per reading.

        :meth:`read` draws all of a tick's noise at once, in the order the sensors read
        (encoders, gyro, accelerometer, orientation, then force and torque of each foot):
        ``normal(0, s, n)`` is ``s * standard_normal(n)`` and a generator's variates come in
        sequence, so the readings are those of one draw per sensor, to the last bit.
        """
        c = self.config
        size = 0
        self._encoder_noise = self._imu_noise = self._wrench_noise = slice(0, 0)
        if c.encoders.noisy:
            self._encoder_noise = slice(size, size + len(self._joint_q_index))
            size += len(self._joint_q_index)
        if c.imu.noisy:
            self._imu_noise = slice(size, size + 9)
            size += 9
        if c.force_torque.noisy:
            feet = len(self.plant.sole_frames)
            self._wrench_noise = slice(size, size + 6 * feet)
            size += 6 * feet
            ft = c.force_torque
            self._wrench_scale = np.array([ft.force_noise_std] * 3 + [ft.torque_noise_std] * 3)
        self._noise = np.zeros(size)
        self._no_noise = np.zeros(0)
        self._motion = np.zeros(6)
        self._motion_acc = np.zeros(6)
        self._quat = np.zeros(4)
        self._alpha = (float("nan"), 0.0)  # (dt, low-pass gain over dt)

    def _encoders(self, noise: np.ndarray | None = None) -> np.ndarray:
        """Encoder readings: noise (``noise`` holds this tick's standard-normal draws, else they
        are drawn here) and quantisation, in one compiled pass (:func:`kernels.encoders`)."""
        encoders = self.config.encoders
        position = np.empty(len(self._joint_q_index))
        if not encoders.noisy:
            kernels.encoders(self.plant.data.qpos, self._joint_q_index, self._no_noise, 0.0, 0.0,
                             position)
            return position
        scale = float(encoders.noise_std)
        if noise is None:
            noise, scale = self.rng.normal(0.0, encoders.noise_std, len(position)), 1.0
        kernels.encoders(self.plant.data.qpos, self._joint_q_index,
                         np.ascontiguousarray(noise, dtype=float), scale,
                         float(encoders.resolution), position)
        return position

    def _joint_velocity(self, position: np.ndarray, time: float) -> np.ndarray:
        config = self.config.joint_velocity
        if config.source == "tachometer":
            return self.plant.data.qvel[self._joint_v_index].copy()
        previous = self._previous_position
        if previous is None or time <= self._previous_time:
            previous, step = position, 0.0  # no difference yet: a zero raw velocity
        else:
            step = time - self._previous_time
        dt = max(time - self._previous_time, 0.0)
        self._previous_position = position
        self._previous_time = time
        if config.cutoff_frequency <= 0 or dt == 0.0:
            alpha = -1.0  # the raw difference
            self._velocity = np.empty_like(position)
        else:
            if self._alpha[0] != dt:
                self._alpha = (dt, 1.0 - np.exp(-2.0 * np.pi * config.cutoff_frequency * dt))
            alpha = float(self._alpha[1])
            self._velocity = self._velocity.copy()
        kernels.low_pass_velocity(position, previous, step, alpha, self._velocity)
        return self._velocity.copy()

    def _imu(self, noise: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Gyro, accelerometer and orientation (x, y, z, w) of the IMU site: MuJoCo's local
        site velocity and acceleration, with bias and noise (``noise`` holds this tick's
        standard-normal draws, else they are drawn here), in one compiled pass
        (:func:`kernels.imu_reading`)."""
        plant = self.plant
        site = plant.imu_site
        model, data = plant.model, plant.data
        velocity, acceleration, quat = self._motion, self._motion_acc, self._quat
        mujoco.mj_objectVelocity(model, data, _SITE, site, velocity, 1)
        mujoco.mj_objectAcceleration(model, data, _SITE, site, acceleration, 1)  # specific force
        mujoco.mju_mat2Quat(quat, data.site_xmat[site])
        imu = self.config.imu
        if imu.noisy and noise is None:
            noise = np.concatenate([self.rng.normal(0.0, imu.gyro_noise_std, 3),
                                    self.rng.normal(0.0, imu.accel_noise_std, 3),
                                    self.rng.normal(0.0, imu.orientation_noise_std, 3)])
            stds = (1.0, 1.0, 1.0)  # drawn at their scales
        else:
            stds = (imu.gyro_noise_std, imu.accel_noise_std, imu.orientation_noise_std)
        gyro, accel, orientation = np.empty(3), np.empty(3), np.empty(4)
        kernels.imu_reading(velocity, acceleration, quat, self.gyro_bias, self.accel_bias,
                            self._no_noise if noise is None else noise, imu.noisy,
                            float(stds[0]), float(stds[1]), float(stds[2]), gyro, accel,
                            orientation)
        return gyro, accel, orientation

    def _force_torque(self, noise: np.ndarray | None = None) -> dict[str, np.ndarray]:
        ft = self.config.force_torque
        plant = self.plant
        if ft.noisy and noise is not None and hasattr(plant, "sole_wrench_array"):
            # all feet at once: one (feet, 6) array, a row per foot (the readings' own array)
            wrenches = plant.sole_wrench_array(local=True)
            wrenches += noise.reshape(-1, 6) * self._wrench_scale
            return dict(zip(plant.sole_frames, wrenches))
        wrenches = plant.foot_wrenches(local=True)
        if ft.noisy:
            if noise is None:
                for wrench in wrenches.values():
                    wrench[:3] += self.rng.normal(0.0, ft.force_noise_std, 3)
                    wrench[3:] += self.rng.normal(0.0, ft.torque_noise_std, 3)
            else:
                scaled = noise.reshape(-1, 6) * self._wrench_scale
                for k, wrench in enumerate(wrenches.values()):
                    wrench += scaled[k]
        return wrenches

    def snapshot(self) -> tuple:
        """What :meth:`read` changes, to undo a read with :meth:`restore` (the noise
        generator's state, the velocity filter's, and the contents of the per-read buffers;
        the arrays a read replaces are kept by reference)."""
        return (self.rng.bit_generator.state, self._previous_position, self._previous_time,
                self._velocity, self._alpha, self._noise.copy(), self._motion.copy(),
                self._motion_acc.copy(), self._quat.copy())

    def restore(self, snapshot: tuple) -> None:
        """Undo the reads since :meth:`snapshot` gave ``snapshot``."""
        (state, self._previous_position, self._previous_time, self._velocity, self._alpha,
         noise, motion, motion_acc, quat) = snapshot
        self.rng.bit_generator.state = state
        self._noise[...] = noise
        self._motion[...] = motion
        self._motion_acc[...] = motion_acc
        self._quat[...] = quat

    def read(self) -> SensorReadings:
        """Read every sensor at the plant's current time."""
        time = self.plant.time
        noise = self._noise
        if noise.size:
            self.rng.standard_normal(out=noise)
        position = self._encoders(noise[self._encoder_noise])
        velocity = self._joint_velocity(position, time)
        gyro, accel, orientation = self._imu(noise[self._imu_noise])
        mocap_q = mocap_v = None
        if self.config.mocap.enabled:
            mocap_q = self.plant.true_q()[:7]
            mocap_v = self.plant.true_v()[:6]
        return make_readings(time, position, velocity, self.plant.last_applied_torque, gyro,
                             accel, orientation, self._force_torque(noise[self._wrench_noise]),
                             mocap_q, mocap_v)


__all__ = [
    "EncoderConfig",
    "ForceTorqueConfig",
    "ImuConfig",
    "JointVelocityConfig",
    "MocapConfig",
    "SensorConfig",
    "SensorReadings",
    "Sensors",
    "make_readings",
]
