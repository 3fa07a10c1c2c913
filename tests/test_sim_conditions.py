"""Conditions presets and their JSON round trip."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hidyn.errors import ConfigurationError
from hidyn.model.robots import load_robot
from hidyn.sim import Block, Conditions, GroundConfig, Plant, PlantConfig, Sensors, make_estimator


@pytest.mark.parametrize(
    "conditions",
    [
        Conditions.ideal(),
        Conditions.real(),
        Conditions.real(estimator="leg_imu", actuator="lag", seed=4),
        Conditions(
            plant=PlantConfig(
                ground=GroundConfig(platform=True, blocks=(Block((0.1, 0.1), (0.2, 0.1), 0.05),))
            )
        ),
    ],
)
def test_json_round_trip(conditions: Conditions) -> None:
    text = json.dumps(conditions.to_dict())
    assert Conditions.from_dict(json.loads(text)) == conditions


def test_presets_differ_where_the_paper_says() -> None:
    real, ideal = Conditions.real(), Conditions.ideal()
    assert real.plant.control_delay_ticks == 1 and ideal.plant.control_delay_ticks == 0
    # the robot's own actuators: hydraulic on Sarcos (tests/test_robot_actuators.py)
    assert real.plant.actuator.kind == "robot" and ideal.plant.actuator.kind == "ideal"
    sarcos = load_robot("sarcos-lower-body")
    assert real.for_robot(sarcos).plant.actuator.kind == "hydraulic"
    assert real.estimator.kind == "leg_imu" and ideal.estimator.kind == "mocap"
    assert real.sensors.imu.noisy and not ideal.sensors.imu.noisy
    assert real.plant.model_error.base_added_mass > 0


def test_presets_run_a_closed_loop_tick() -> None:
    robot = load_robot("sarcos-lower-body")
    feet = [c.frame for c in robot.contacts]
    for conditions in (Conditions.ideal(), Conditions.real()):
        plant = Plant.from_robot(robot, conditions.plant)
        sensors = Sensors(plant, conditions.sensors)
        estimator = make_estimator(conditions.estimator, robot.model, feet, plant.imu_in_base())
        plant.reset(robot.reference_q)
        sensors.reset()
        estimator.reset(robot.reference_q)
        for _ in range(20):
            q, v = estimator.update(sensors.read())
            plant.step(800.0 * (robot.reference_q[7:] - q[7:]) - 20.0 * v[6:])
        assert np.all(np.isfinite(q)) and np.all(np.isfinite(v))
        plant.check_warnings()


def test_unknown_keys_and_inconsistent_presets_are_reported() -> None:
    data = Conditions.real().to_dict()
    data["plant"]["substeps_typo"] = 3
    with pytest.raises(ConfigurationError, match="PlantConfig has no fields \\['substeps_typo'\\]"):
        Conditions.from_dict(data)
    with pytest.raises(ConfigurationError, match="mocap"):
        Conditions.ideal(sensors=Conditions.real().sensors)
