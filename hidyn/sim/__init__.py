"""hidyn.sim: the MuJoCo plant and real-robot conditions.

The controller sees only :class:`SensorReadings` (through an estimator), never the plant's true
state, which is for metrics.

Typical use::

    conditions = Conditions.real()
    plant = Plant.from_robot(robot, conditions.plant)
    sensors = Sensors(plant, conditions.sensors)
    estimator = make_estimator(conditions.estimator, robot.model, [c.frame for c in robot.contacts],
                               plant.imu_in_base())
    plant.reset(robot.reference_q); sensors.reset(); estimator.reset(robot.reference_q)
    for _ in range(n):
        q, v = estimator.update(sensors.read())
        plant.step(controller(q, v))
"""

from hidyn.sim.actuators import (
    ActuatorConfig,
    FirstOrderLagActuator,
    HydraulicActuator,
    HydraulicConfig,
    IdealActuator,
    LagConfig,
    TorqueLog,
    make_actuator,
)
from hidyn.sim.conditions import Conditions
from hidyn.sim.estimation import (
    EstimatorConfig,
    ImuIntegrationEstimator,
    LegImuEstimator,
    MocapEstimator,
    make_estimator,
)
from hidyn.sim.plant import Block, GroundConfig, ModelErrorConfig, Plant, PlantConfig, Push
from hidyn.sim.sensors import (
    EncoderConfig,
    ForceTorqueConfig,
    ImuConfig,
    JointVelocityConfig,
    MocapConfig,
    SensorConfig,
    SensorReadings,
    Sensors,
)
from hidyn.sim.state_mapping import StateMapping
from hidyn.sim.urdf_to_mjcf import urdf_to_mjcf, urdf_to_spec

__all__ = [
    "ActuatorConfig",
    "Block",
    "Conditions",
    "EncoderConfig",
    "EstimatorConfig",
    "FirstOrderLagActuator",
    "ForceTorqueConfig",
    "GroundConfig",
    "HydraulicActuator",
    "HydraulicConfig",
    "IdealActuator",
    "ImuConfig",
    "ImuIntegrationEstimator",
    "JointVelocityConfig",
    "LagConfig",
    "LegImuEstimator",
    "MocapConfig",
    "MocapEstimator",
    "ModelErrorConfig",
    "Plant",
    "PlantConfig",
    "Push",
    "SensorConfig",
    "SensorReadings",
    "Sensors",
    "StateMapping",
    "TorqueLog",
    "make_actuator",
    "make_estimator",
    "urdf_to_mjcf",
    "urdf_to_spec",
]
