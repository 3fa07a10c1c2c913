"""Actuator models: lag time constant and delay as configured; Eq. (15) loop tracks a step."""

from __future__ import annotations

import numpy as np
import pytest

from hidyn.errors import ConfigurationError
from hidyn.model.robots import load_robot
from hidyn.sim import (
    ActuatorConfig,
    FirstOrderLagActuator,
    HydraulicActuator,
    HydraulicConfig,
    LagConfig,
    Plant,
    PlantConfig,
)

DT = 0.0005


def _step_response(actuator, n: int, amplitude: float = 100.0, velocity: float = 0.0) -> np.ndarray:  # type: ignore[no-untyped-def]
    actuator.reset(np.zeros(1))
    return np.array(
        [actuator.update(np.array([amplitude]), np.array([velocity]), DT)[0] for _ in range(n)]
    )


def _time_to(fraction: float, response: np.ndarray, amplitude: float = 100.0) -> float:
    return (int(np.argmax(response >= fraction * amplitude)) + 1) * DT


def test_lag_time_constant_and_delay_match_config() -> None:
    config = LagConfig(time_constant=0.01, delay_steps=4)
    response = _step_response(FirstOrderLagActuator(config, np.array([200.0])), 400)
    assert np.all(response[:4] == 0.0)
    # 63.2 % after delay + one time constant (sampled at DT)
    measured = _time_to(1 - np.exp(-1), response) - config.delay_steps * DT
    assert measured == pytest.approx(config.time_constant, abs=DT)
    assert response[-1] == pytest.approx(100.0, rel=1e-6)


def test_hydraulic_loop_tracks_a_step_within_its_bandwidth() -> None:
    config = HydraulicConfig()
    actuator = HydraulicActuator(config, np.array([200.0]))
    response = _step_response(actuator, 400)  # 0.2 s
    bandwidth = config.stiffness * config.kp  # [rad/s], P loop
    rise = _time_to(0.9, response)
    assert rise < 3.0 / bandwidth  # about 2.3 / bandwidth for a first-order loop
    assert response.max() < 110.0  # small overshoot
    assert response[-1] == pytest.approx(100.0, rel=0.01)


def test_piston_velocity_feedback_rejects_joint_motion() -> None:
    # Joint moving at 1 rad/s: without K x_dot the oil column is unloaded by the motion.
    with_k = _step_response(
        HydraulicActuator(HydraulicConfig(ki=0.0), np.array([200.0])), 400, velocity=1.0
    )
    without_k = _step_response(
        HydraulicActuator(HydraulicConfig(velocity_gain=0.0, ki=0.0), np.array([200.0])),
        400,
        velocity=1.0,
    )
    assert abs(with_k[-1] - 100.0) < 0.01
    assert abs(without_k[-1] - 100.0) > 50.0  # P loop alone: error = stiffness qdot / bandwidth


def test_hydraulic_saturates_at_supply_pressure() -> None:
    config = HydraulicConfig(max_torque_scale=1.0)
    response = _step_response(HydraulicActuator(config, np.array([50.0])), 400, amplitude=100.0)
    assert response.max() <= 50.0 + 1e-9


def test_plant_logs_desired_and_actual_torque() -> None:
    # a shallow crouch that a plain joint PD holds
    robot = load_robot("sarcos-lower-body", reference_hip_fe=-0.25, reference_knee=0.5,
                       reference_ankle_fe=-0.25)
    plant = Plant.from_robot(
        robot, PlantConfig(actuator=ActuatorConfig(kind="hydraulic"), substeps=2)
    )
    plant.reset(robot.reference_q)
    for _ in range(500):  # joint PD on the true state, standing (test scaffolding)
        q, v = plant.true_q(), plant.true_v()
        plant.step(800.0 * (robot.reference_q[7:] - q[7:]) - 20.0 * v[6:])
    log = plant.torque_log
    assert len(log) == 500 and log.desired.shape == (500, plant.n_actuated)
    assert np.all(np.abs(log.actual[0]) <= np.abs(log.desired[0]) + 1e-9)  # lags at first
    settled = slice(200, None)
    error = np.sqrt(np.mean((log.actual[settled] - log.desired[settled]) ** 2))
    assert error < 0.05 * np.sqrt(np.mean(log.desired[settled] ** 2))
    assert np.all(log.rms_error() > 0)
    plant.check_warnings()


def test_bad_config_is_reported() -> None:
    with pytest.raises(ConfigurationError, match="time_constant must be >= 0"):
        LagConfig(time_constant=-1.0)
    with pytest.raises(ConfigurationError, match="unknown actuator kind"):
        ActuatorConfig(kind="pneumatic")  # type: ignore[arg-type]
