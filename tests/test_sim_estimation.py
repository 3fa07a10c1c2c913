"""Base estimators track the true base velocity on a recorded pushed-standing trajectory."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from hidyn.errors import ConfigurationError
from hidyn.model.robots import load_robot
from hidyn.sim import (
    Conditions,
    EstimatorConfig,
    ImuIntegrationEstimator,
    LegImuEstimator,
    MocapEstimator,
    Plant,
    Sensors,
    make_estimator,
)


@pytest.fixture(scope="module")
def recording():  # type: ignore[no-untyped-def]
    """1.5 s of the robot held by a joint PD on its encoders, pushed at 0.2 s; real sensors."""
    robot = load_robot("sarcos-lower-body")
    conditions = Conditions.real(seed=11)
    plant = Plant.from_robot(robot, conditions.plant)
    sensors = Sensors(plant, conditions.sensors)
    plant.reset(robot.reference_q)
    sensors.reset()
    plant.apply_push("pelvis", [60.0, 30.0, 0.0], start=0.2, duration=0.1)
    readings, true_velocity = [], []
    reading = sensors.read()
    for _ in range(1500):
        tau = (
            800.0 * (robot.reference_q[7:] - reading.joint_position) - 20.0 * reading.joint_velocity
        )
        plant.step(tau)
        reading = sensors.read()
        q, v = plant.true_q(), plant.true_v()
        readings.append(reading)
        true_velocity.append(pin.Quaternion(q[3:7]).toRotationMatrix() @ v[:3])
    plant.check_warnings()
    return robot, plant, readings, np.array(true_velocity)


def _velocity_errors(estimator, robot, readings, true_velocity) -> np.ndarray:  # type: ignore[no-untyped-def]
    estimator.reset(robot.reference_q)
    estimated = []
    for reading in readings:
        q, v = estimator.update(reading)
        estimated.append(pin.Quaternion(q[3:7]).toRotationMatrix() @ v[:3])
    return np.array(estimated) - true_velocity


def test_trajectory_has_base_motion(recording) -> None:  # type: ignore[no-untyped-def]
    _, _, _, true_velocity = recording
    assert np.abs(true_velocity).max() > 0.05


def test_paper_and_fused_estimators_track_base_velocity(recording) -> None:  # type: ignore[no-untyped-def]
    robot, plant, readings, true_velocity = recording
    feet = [c.frame for c in robot.contacts]
    paper = _velocity_errors(
        ImuIntegrationEstimator(robot.model, plant.imu_in_base()), robot, readings, true_velocity
    )
    fused = _velocity_errors(
        LegImuEstimator(robot.model, feet, plant.imu_in_base()), robot, readings, true_velocity
    )
    rms_paper = np.sqrt(np.mean(np.sum(paper**2, axis=1)))
    rms_fused = np.sqrt(np.mean(np.sum(fused**2, axis=1)))
    assert rms_paper < 0.03  # [m/s]; accel bias x decay time is the floor
    assert rms_fused < 0.012
    assert rms_fused < 0.7 * rms_paper


def test_fused_estimator_holds_base_position(recording) -> None:  # type: ignore[no-untyped-def]
    robot, plant, readings, _ = recording
    feet = [c.frame for c in robot.contacts]
    estimator = LegImuEstimator(robot.model, feet, plant.imu_in_base())
    estimator.reset(robot.reference_q)
    for reading in readings:
        q, _ = estimator.update(reading)
    np.testing.assert_allclose(q[:3], plant.true_q()[:3], atol=0.01)
    np.testing.assert_allclose(q[7:], plant.true_q()[7:], atol=1e-3)


def test_mocap_estimator_needs_mocap(recording) -> None:  # type: ignore[no-untyped-def]
    robot, _, readings, _ = recording
    estimator = MocapEstimator(robot.model)
    with pytest.raises(ConfigurationError, match="mocap"):
        estimator.update(readings[0])


def test_factory_and_config_errors() -> None:
    robot = load_robot("sarcos-lower-body")
    feet = [c.frame for c in robot.contacts]
    assert isinstance(
        make_estimator(EstimatorConfig(kind="leg_imu"), robot.model, feet), LegImuEstimator
    )
    with pytest.raises(ConfigurationError, match="unknown estimator"):
        EstimatorConfig(kind="kalman")  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="foot frame 'nope'"):
        LegImuEstimator(robot.model, ["nope"])
