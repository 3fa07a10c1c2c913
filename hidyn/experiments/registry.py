"""The table of every scenario that ``hidyn run`` knows, filled from the listed families.

A family is a module whose scenario functions are declared with
:func:`hidyn.experiments.scenarios.base.scenario`; :data:`FAMILIES` lists them, in the order of
``hidyn run --list``. Adding a family means adding its module here: nothing registers by being
imported at the bottom of another module.
"""

from __future__ import annotations

import dataclasses

from hidyn.errors import ConfigurationError
from hidyn.experiments.scenarios import (
    base,
    block,
    moving_ground,
    push,
    single_support,
    stepping,
    tracking,
)
from hidyn.experiments.scenarios.base import Scenario, ScenarioOptions, ScenarioResult

#: the scenario families, in the order of ``hidyn run --list``: the paper's pushes and CoM
#: tracking, then the block, the platform and the board, single support and stepping
FAMILIES = (push, tracking, block, moving_ground, single_support, stepping)


def _family_scenarios(family) -> list[Scenario]:
    return [s for s in base.SCENARIOS.values() if s.run.__module__ == family.__name__]


#: every scenario by name, family by family
SCENARIOS: dict[str, Scenario] = {
    s.name: s for family in FAMILIES for s in _family_scenarios(family)
}


def get_scenario(name: str) -> Scenario:
    """The scenario called ``name``.

    Raises:
        ConfigurationError: unknown name (the message lists the scenarios).
    """
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ConfigurationError(
            f"unknown scenario {name!r}; scenarios: {', '.join(SCENARIOS)}") from None


def run_scenario(name: str, opts: ScenarioOptions | None = None, **options) -> ScenarioResult:
    """Run the scenario called ``name`` with ``opts`` (or keyword options).

    The metrics start with what the run was: scenario, robot, controller, seed, conditions, the
    actuator model the plant ran (the robot's own under real conditions) and the formulation the controller actually solved (not merely the one asked for).
    """
    opts = dataclasses.replace(opts or ScenarioOptions(), **options)
    result = get_scenario(name).run(opts)
    faults = getattr(result.loop, "faults", None)
    result.metrics["faults"] = faults.describe() if faults is not None else []
    robot = result.loop.robot
    where = {} if robot.name == opts.robot else {"robot_source": str(opts.robot)}
    result.metrics = {"scenario": name, "robot": robot.name, **where, "controller": opts.controller,
                      "seed": opts.seed, "conditions": opts.conditions,
                      "actuator": result.loop.plant.config.actuator.describe(),
                      "formulation": result.loop.controller.formulation, **result.metrics}
    return result


__all__ = ["FAMILIES", "SCENARIOS", "get_scenario", "run_scenario"]
