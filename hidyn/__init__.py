"""hidyn: hierarchical inverse dynamics for torque-controlled humanoids.

Layers (each imports only the ones above it):
  * :mod:`hidyn.hqp`        strict-priority QP cascade (pure linear algebra)
  * :mod:`hidyn.model`      robot descriptions and the per-tick Pinocchio state
  * :mod:`hidyn.tasks`      tasks and constraints as affine rows over the variables
  * :mod:`hidyn.controller` stacks of tasks by priority, the whole-body controller
  * :mod:`hidyn.sim`        MuJoCo plant, sensors, estimators, actuators
  * :mod:`hidyn.experiments` the paper's scenarios
"""

from hidyn.errors import HidynError

__version__ = "0.1.0"

__all__ = ["HidynError", "__version__"]
