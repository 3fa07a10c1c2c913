"""Each robot's own actuator model under real conditions (issue 14): hydraulic on the Sarcos
models (the paper's torque loop, tuned for them), an electric drive's current loop on URDF
robots, chosen in the robot's JSON, resolved when the plant is built and reported in metrics."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hidyn.errors import ConfigurationError, ModelError
from hidyn.model.robots import DATA_DIR, ActuatorSpec, load_robot
from hidyn.sim import Conditions, Plant
from hidyn.sim.actuators import (
    ActuatorConfig,
    ElectricActuator,
    ElectricConfig,
    HydraulicActuator,
    make_actuator,
)


def test_each_robot_kind_gets_its_own_actuators() -> None:
    real = Conditions.real()
    assert load_robot("sarcos-lower-body").actuator == ActuatorSpec("hydraulic")
    assert load_robot("sarcos-full").actuator.kind == "hydraulic"
    g1 = load_robot("g1")
    assert g1.actuator.kind == "electric"
    resolved = real.for_robot(g1)
    assert resolved.plant.actuator.kind == "electric"
    assert resolved.name == "real-leg_imu-electric"
    assert resolved.plant.actuator.electric == ElectricConfig()
    assert real.for_robot(load_robot("sarcos-lower-body")).name == "real-leg_imu-hydraulic"
    # an explicit kind is kept, whatever the robot
    forced = Conditions.real(actuator="hydraulic")
    assert forced.for_robot(g1) is forced
    assert isinstance(Plant.from_robot(g1, real.plant)._actuator, ElectricActuator)
    sarcos = load_robot("sarcos-lower-body")
    assert isinstance(Plant.from_robot(sarcos, real.plant)._actuator, HydraulicActuator)


def test_the_json_chooses_the_actuator(tmp_path) -> None:  # type: ignore[no-untyped-def]
    spec = json.loads((DATA_DIR / "g1.json").read_text())
    spec["actuator"] = {"kind": "electric", "bandwidth_hz": 250.0, "delay_steps": 2}
    path = tmp_path / "g1_slow.json"
    # the URDF path of the shipped file is relative to example-robot-data: still found
    path.write_text(json.dumps(spec))
    robot = load_robot(path)
    assert robot.actuator == ActuatorSpec("electric", {"bandwidth_hz": 250.0, "delay_steps": 2})
    config = ActuatorConfig(kind="robot").for_robot(robot)
    assert config.electric == ElectricConfig(bandwidth_hz=250.0, delay_steps=2)
    assert config.describe() == {"kind": "electric", "bandwidth_hz": 250.0, "delay_steps": 2}
    assert load_robot(path, actuator={"kind": "hydraulic"}).actuator.kind == "hydraulic"
    for bad, match in (({"kind": "pneumatic"}, "pneumatic"),
                       ({"kind": "electric", "bandwith_hz": 3}, "bandwith_hz"),
                       ({"kind": "electric", "bandwidth_hz": -1}, "positive"),
                       ({"kind": "hydraulic", "bandwidth_hz": 100}, "no parameters"),
                       ("electric", "must be an object")):
        with pytest.raises(ModelError, match=match):
            load_robot(path, actuator=bad)


def test_the_electric_drive_is_a_delayed_first_order_lag_clipped_at_the_limit() -> None:
    limits = np.array([10.0, 100.0])
    config = ElectricConfig(bandwidth_hz=100.0, delay_steps=2)
    drive = make_actuator(ActuatorConfig(kind="electric", electric=config), limits)
    dt = 1e-4
    drive.reset(np.zeros(2))
    out = [drive.update(np.array([50.0, 50.0]), np.zeros(2), dt) for _ in range(200)]
    np.testing.assert_array_equal(out[0], 0.0)  # the delay
    np.testing.assert_array_equal(out[1], 0.0)
    tau = 1.0 / (2 * np.pi * 100.0)
    # after the delay, 1 - exp(-t / T) of the clipped command
    t = 18 * dt
    np.testing.assert_allclose(out[19], [10.0 * (1 - np.exp(-t / tau)),
                                         50.0 * (1 - np.exp(-t / tau))], rtol=1e-12)
    assert abs(out[-1][0]) <= 10.0 and abs(out[-1][0] - 10.0) < 1e-3


def test_an_unresolved_robot_kind_and_bad_parameters_are_errors() -> None:
    with pytest.raises(ConfigurationError, match="for_robot"):
        make_actuator(ActuatorConfig(kind="robot"), np.ones(2))
    with pytest.raises(ConfigurationError, match="bandwidth_hz"):
        ElectricConfig(bandwidth_hz=0.0)
    with pytest.raises(ConfigurationError, match="actuator"):
        ActuatorConfig(kind="robot").for_robot(object())


def test_the_metrics_name_the_actuator_model() -> None:
    from hidyn.experiments.registry import run_scenario

    m = run_scenario("push", robot="talos-legs", duration=0.05).metrics
    assert m["actuator"] == {"kind": "electric", "bandwidth_hz": 1000.0, "delay_steps": 1}
    m = run_scenario("push", duration=0.05).metrics
    assert m["actuator"]["kind"] == "hydraulic"
    m = run_scenario("push", duration=0.05, conditions="ideal").metrics
    assert m["actuator"] == {"kind": "ideal"}


def test_the_sarcos_sized_track_and_block_are_scaled_to_the_robot() -> None:
    """The tracking sine's vertical amplitude by the legs' headroom over Sarcos' (g1's CoM
    cannot rise 3 cm), the block's push capped like ``push``'s; the Sarcos models keep the
    paper's 3 cm and 8 N s."""
    from hidyn.experiments.registry import run_scenario
    from hidyn.experiments.scenarios.tracking import SARCOS_LEG_HEADROOM

    sarcos, g1 = load_robot("sarcos-lower-body"), load_robot("g1")
    assert sarcos.leg_extension_headroom() >= SARCOS_LEG_HEADROOM
    assert load_robot("sarcos-full").leg_extension_headroom() >= SARCOS_LEG_HEADROOM
    room = g1.leg_extension_headroom()
    assert 0.03 < room < 0.045
    assert run_scenario("track", duration=0.02).metrics["amplitude_m"] == [0.02, 0.0, 0.03]
    m = run_scenario("track", robot="g1", duration=0.02).metrics
    assert m["amplitude_m"][2] == pytest.approx(0.03 * room / SARCOS_LEG_HEADROOM)
    assert run_scenario("block", duration=0.02).metrics["impulse_ns"] == 8.0
    assert 3.0 < run_scenario("block", robot="g1", duration=0.02).metrics["impulse_ns"] < 5.0
