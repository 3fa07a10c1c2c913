"""Experiment conditions: every plant, sensor and estimator switch in one frozen object.

``Conditions.real()`` reproduces the paper's robot (Sect. III): noisy sensors, the paper's
IMU-integration estimator, a CAD model that misses mass and friction, the robot's own actuators
(hydraulic on the Sarcos models, an electric drive's current loop on URDF robots:
:meth:`Conditions.for_robot`) and one control cycle of delay. ``Conditions.ideal()`` is the baseline: exact sensors with
base motion capture, ideal actuators, no delay, no model error. ``to_dict`` / ``from_dict``
round-trip through JSON for ``metrics.json``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal, TypeVar

from hidyn.errors import ConfigurationError
from hidyn.sim.actuators import ActuatorConfig, ElectricConfig, HydraulicConfig, LagConfig
from hidyn.sim.estimation import EstimatorConfig
from hidyn.sim.plant import Block, GroundConfig, ModelErrorConfig, PlantConfig
from hidyn.sim.sensors import (
    EncoderConfig,
    ForceTorqueConfig,
    ImuConfig,
    JointVelocityConfig,
    MocapConfig,
    SensorConfig,
)

T = TypeVar("T")

#: MuJoCo no-slip iterations of the presets: without them feet standing on a slope or under a
#: steady push creep by cm/s through MuJoCo's soft friction (measured 16 mm in 5 s under a 40 N
#: push, 1.6 cm/s on a 9.5 degree board); 5 iterations bring that below 1 mm. (A stiff joint-PD
#: hold of the shallow-crouched robot chatters with it, so the plain PlantConfig keeps 0.)
_NOSLIP = 5


@dataclass(frozen=True)
class Conditions:
    """All simulation conditions of one experiment.

    Attributes:
        name: Label written to the metrics.
        plant: Physics, actuators, delay, model error, ground.
        sensors: Sensor imperfections.
        estimator: Base state estimator.
    """

    name: str = "custom"
    plant: PlantConfig = field(default_factory=PlantConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)

    def __post_init__(self) -> None:
        if self.estimator.kind == "mocap" and not self.sensors.mocap.enabled:
            raise ConfigurationError("the 'mocap' estimator needs sensors.mocap.enabled=True")

    @classmethod
    def ideal(cls, **overrides: Any) -> Conditions:
        """Exact sensors and base motion capture, ideal actuators, no delay, exact model."""
        base = cls(
            name="ideal",
            plant=PlantConfig(actuator=ActuatorConfig(kind="ideal"), control_delay_ticks=0,
                              noslip_iterations=_NOSLIP),
            sensors=SensorConfig.ideal(mocap=True),
            estimator=EstimatorConfig(kind="mocap"),
        )
        return dataclasses.replace(base, **overrides)

    @classmethod
    def real(
        cls,
        estimator: Literal["imu_integration", "leg_imu"] = "leg_imu",
        actuator: Literal["robot", "electric", "lag", "hydraulic"] = "robot",
        seed: int = 0,
        **overrides: Any,
    ) -> Conditions:
        """The paper's robot: noise, simple estimation, CAD model error, torque lag, 1-tick delay.

        The estimator's noise filters are on (:meth:`EstimatorConfig.filtered`); for the raw
        readings, ``dataclasses.replace(Conditions.real(), estimator=EstimatorConfig(kind=...))``.

        Args:
            estimator: ``"leg_imu"`` (leg kinematics + IMU, the default: its world CoM
                estimate drifts 0.2 mm in 60 s of quiet standing against 382 mm for the
                paper's, ``python benchmarks/quiet_standing.py imu_integration leg_imu``) or
                ``"imu_integration"`` (the paper's, Sect. III-C).
            actuator: ``"robot"`` (the robot's own, the default: ``robot.actuator``, resolved
                by :meth:`for_robot` when the plant is built), ``"hydraulic"`` (Eq. 15 loop,
                tuned for Sarcos), ``"electric"`` (a drive's current loop) or ``"lag"``
                (first-order lag + delay).
            seed: Sensor noise seed.
            **overrides: Fields of :class:`Conditions` to replace.
        """
        base = cls(
            name=f"real-{estimator}-{actuator}",
            plant=PlantConfig(
                substeps=2,
                noslip_iterations=_NOSLIP,
                control_delay_ticks=1,
                actuator=ActuatorConfig(
                    kind=actuator, lag=LagConfig(), hydraulic=HydraulicConfig(),
                    electric=ElectricConfig(),
                ),
                model_error=ModelErrorConfig(
                    base_added_mass=2.0, joint_damping=0.2, joint_friction=0.5
                ),
            ),
            sensors=SensorConfig(seed=seed),
            estimator=EstimatorConfig.filtered(kind=estimator),
        )
        return dataclasses.replace(base, **overrides)

    def for_robot(self, robot: Any) -> Conditions:
        """These conditions with actuator kind ``"robot"`` replaced by the robot's own
        (:meth:`ActuatorConfig.for_robot`), the name saying which (``real-leg_imu-electric``);
        unchanged for any other kind."""
        actuator = self.plant.actuator.for_robot(robot)
        if actuator is self.plant.actuator:
            return self
        name = self.name
        if name.endswith("-robot"):
            name = name[: -len("robot")] + actuator.kind
        return dataclasses.replace(self, name=name,
                                   plant=dataclasses.replace(self.plant, actuator=actuator))

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON dictionary of every setting (tuples as lists)."""
        return _jsonable(dataclasses.asdict(self))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Conditions:
        """Inverse of :meth:`to_dict`.

        Raises:
            ConfigurationError: Unknown keys.
        """
        return _build(cls, data)


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    return x


_NESTED: dict[tuple[type, str], type] = {
    (Conditions, "plant"): PlantConfig,
    (Conditions, "sensors"): SensorConfig,
    (Conditions, "estimator"): EstimatorConfig,
    (PlantConfig, "actuator"): ActuatorConfig,
    (PlantConfig, "model_error"): ModelErrorConfig,
    (PlantConfig, "ground"): GroundConfig,
    (ActuatorConfig, "lag"): LagConfig,
    (ActuatorConfig, "hydraulic"): HydraulicConfig,
    (ActuatorConfig, "electric"): ElectricConfig,
    (SensorConfig, "encoders"): EncoderConfig,
    (SensorConfig, "joint_velocity"): JointVelocityConfig,
    (SensorConfig, "imu"): ImuConfig,
    (SensorConfig, "force_torque"): ForceTorqueConfig,
    (SensorConfig, "mocap"): MocapConfig,
}


def _build(kind: type[T], data: dict[str, Any]) -> T:
    names = {f.name for f in dataclasses.fields(kind)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigurationError(
            f"{kind.__name__} has no fields {unknown}; fields are {sorted(names)}"
        )
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        nested = _NESTED.get((kind, key))
        if nested is not None:
            kwargs[key] = _build(nested, value)
        elif kind is GroundConfig and key == "blocks":
            kwargs[key] = tuple(
                Block(tuple(b["center"]), tuple(b["size"]), b["height"]) for b in value
            )
        elif isinstance(value, list):
            kwargs[key] = tuple(value)
        else:
            kwargs[key] = value
    return kind(**kwargs)


__all__ = ["Conditions"]
