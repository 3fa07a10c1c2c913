"""The robot type and its loaders under one name: :class:`Robot` and :class:`ContactSurface`
(:mod:`hidyn.model.robot`, :mod:`hidyn.model.contact_surface`) and :func:`load_robot`
(:mod:`hidyn.model.loading`). ``from hidyn.model.robots import Robot, load_robot`` keeps
working."""

from hidyn.model.contact_surface import ContactSurface
from hidyn.model.loading import (
    DATA_DIR,
    GENERATED_ROBOTS,
    available_robots,
    example_robot_data_dir,
    load_robot,
)
from hidyn.model.robot import ActuatorSpec, Robot

__all__ = [
    "DATA_DIR",
    "GENERATED_ROBOTS",
    "ActuatorSpec",
    "ContactSurface",
    "Robot",
    "available_robots",
    "example_robot_data_dir",
    "load_robot",
]
