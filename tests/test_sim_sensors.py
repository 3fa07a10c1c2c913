"""Sensor readings: noise statistics for a fixed seed, ideal readings, F/T against gravity."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from hidyn.errors import ConfigurationError
from hidyn.model.robots import load_robot
from hidyn.sim import EncoderConfig, ImuConfig, Plant, SensorConfig, Sensors


@pytest.fixture(scope="module")
def robot():  # type: ignore[no-untyped-def]
    return load_robot("sarcos-lower-body")


def _floating_still(robot) -> Plant:  # type: ignore[no-untyped-def]
    """Robot at rest in zero gravity, away from the floor: true gyro = accel = 0."""
    plant = Plant.from_robot(robot)
    plant.model.opt.gravity[:] = 0.0
    q0 = robot.reference_q.copy()
    q0[2] += 1.0
    plant.reset(q0)
    return plant


def test_noise_statistics(robot) -> None:  # type: ignore[no-untyped-def]
    plant = _floating_still(robot)
    config = SensorConfig(seed=3)
    sensors = Sensors(plant, config)
    n = 2000
    readings = []
    for _ in range(n):
        plant.step(np.zeros(plant.n_actuated))
        readings.append(sensors.read())
    true_q = plant.true_q()
    gyro = np.array([r.imu_angular_velocity for r in readings])
    accel = np.array([r.imu_linear_acceleration for r in readings])
    encoder_error = np.array([r.joint_position for r in readings]) - true_q[7:]
    force = np.array([r.foot_wrench[robot.contacts[0].frame][:3] for r in readings])
    imu = config.imu
    # Means: the constant biases drawn at reset; stds: the white noise.
    np.testing.assert_allclose(
        gyro.mean(0), sensors.gyro_bias, atol=4 * imu.gyro_noise_std / np.sqrt(n)
    )
    np.testing.assert_allclose(
        accel.mean(0), sensors.accel_bias, atol=4 * imu.accel_noise_std / np.sqrt(n)
    )
    np.testing.assert_allclose(gyro.std(0), imu.gyro_noise_std, rtol=0.1)
    np.testing.assert_allclose(accel.std(0), imu.accel_noise_std, rtol=0.1)
    assert np.linalg.norm(sensors.gyro_bias) > 0
    enc = config.encoders
    expected = np.sqrt(enc.noise_std**2 + enc.resolution**2 / 12)
    assert abs(encoder_error.mean()) < 4 * expected / np.sqrt(encoder_error.size)
    assert encoder_error.std() == pytest.approx(expected, rel=0.1)
    np.testing.assert_allclose(force.std(0), config.force_torque.force_noise_std, rtol=0.1)
    assert np.all(np.abs(force.mean(0)) < 0.3)  # no contact: zero mean
    # Finite-differenced, low-passed velocities of a still robot: noise only, bounded.
    velocity = np.array([r.joint_velocity for r in readings[10:]])
    assert np.abs(velocity.mean()) < 0.01
    assert velocity.std() < 0.5
    # Orientation noise: small rotations around the true orientation.
    R_true = pin.Quaternion(true_q[3:7]).toRotationMatrix()
    angles = [
        np.linalg.norm(pin.log3(R_true.T @ pin.Quaternion(r.imu_orientation).toRotationMatrix()))
        for r in readings
    ]
    assert np.mean(angles) == pytest.approx(imu.orientation_noise_std * np.sqrt(8 / np.pi), rel=0.1)


def test_same_seed_same_readings(robot) -> None:  # type: ignore[no-untyped-def]
    plant = _floating_still(robot)
    sensors = Sensors(plant, SensorConfig(seed=7))
    plant.step(np.zeros(plant.n_actuated))
    first = sensors.read()
    sensors.reset()
    second = sensors.read()
    np.testing.assert_array_equal(first.imu_angular_velocity, second.imu_angular_velocity)


def test_ideal_sensors_read_the_truth(robot) -> None:  # type: ignore[no-untyped-def]
    plant = Plant.from_robot(robot)
    v0 = np.zeros(robot.model.nv)
    v0[:6] = [0.1, -0.2, 0.3, 0.4, -0.5, 0.6]
    v0[6:] = 0.3
    plant.reset(robot.reference_q + 0.0, v0)
    sensors = Sensors(plant, SensorConfig.ideal())
    plant.step(np.zeros(plant.n_actuated))
    r = sensors.read()
    q, v = plant.true_q(), plant.true_v()
    np.testing.assert_allclose(r.joint_position, q[7:])
    np.testing.assert_allclose(r.joint_velocity, v[6:])
    imu_in_base = plant.imu_in_base()
    np.testing.assert_allclose(r.imu_angular_velocity, imu_in_base.rotation.T @ v[3:6], atol=1e-12)
    np.testing.assert_allclose(r.mocap_q, q[:7])
    # Accelerometer = R' (a - g) at the IMU; at rest on the ground it reads +g up.
    plant.reset(robot.reference_q)
    for _ in range(1000):
        q, v = plant.true_q(), plant.true_v()
        plant.step(1500 * (robot.reference_q[7:] - q[7:]) - 30 * v[6:])
    r = sensors.read()
    R = pin.Quaternion(r.imu_orientation).toRotationMatrix()
    np.testing.assert_allclose(R @ r.imu_linear_acceleration, [0, 0, 9.81], atol=0.05)
    total = sum(w[2] for w in r.foot_wrench.values())
    assert total == pytest.approx(plant.total_mass() * 9.81, rel=0.01)


def test_bad_config_is_reported() -> None:
    with pytest.raises(ConfigurationError, match="noise_std must be >= 0"):
        EncoderConfig(noise_std=-1.0)
    with pytest.raises(ConfigurationError, match="gyro_bias_std"):
        ImuConfig(gyro_bias_std=-0.1)


def _flat(r) -> np.ndarray:  # type: ignore[no-untyped-def]
    return np.concatenate([[r.time], r.joint_position, r.joint_velocity, r.imu_angular_velocity,
                           r.imu_linear_acceleration, r.imu_orientation,
                           *[r.foot_wrench[k] for k in sorted(r.foot_wrench)]])


def test_restore_undoes_the_reads_since_the_snapshot(robot) -> None:  # type: ignore[no-untyped-def]
    # the two-process loop reads a sample ahead and undoes it when the run stops there
    plant = _floating_still(robot)
    sensors = Sensors(plant, SensorConfig(seed=5))
    for _ in range(3):
        plant.step(np.zeros(plant.n_actuated))
        sensors.read()
    snapshot = sensors.snapshot()
    first = _flat(sensors.read())
    sensors.read()  # noise drawn, the velocity filter moved on
    sensors.restore(snapshot)
    assert np.array_equal(_flat(sensors.read()), first)
