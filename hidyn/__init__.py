"""hidyn: hierarchical inverse dynamics for torque-controlled humanoids.

Layers (imports run one way: errors <- hqp <- model <- tasks <- controller; sim on model only;
experiments on controller and sim; studies on experiments; tools and the CLI on top):
  * :mod:`hidyn.hqp`        strict-priority QP cascade (pure linear algebra)
  * :mod:`hidyn.model`      robot descriptions and the per-tick Pinocchio state
  * :mod:`hidyn.tasks`      tasks and constraints as affine rows over the variables
  * :mod:`hidyn.controller` stacks of tasks by priority, the whole-body controller
  * :mod:`hidyn.sim`        MuJoCo plant, sensors, estimators, actuators, faults
  * :mod:`hidyn.experiments` the closed loop, its wiring and monitors, the paper's scenarios
  * :mod:`hidyn.studies`    Fig. 3, the balance envelope, sweeps
  * :mod:`hidyn.tools`      benchmarks, fuzz, soak, compare
  * :mod:`hidyn.testing`    the independent references the tests and ``hidyn fuzz`` use
"""

from hidyn.errors import HidynError

__version__ = "0.2.0"

__all__ = ["HidynError", "__version__"]
