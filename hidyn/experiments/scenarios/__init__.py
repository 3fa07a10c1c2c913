"""The paper's experiments (Sect. IV) as scenario functions, one module per family.

Each scenario builds a :class:`~hidyn.experiments.loop.ClosedLoop`, scripts the disturbance or
reference, runs it with fall detection and returns a :class:`ScenarioResult` whose ``metrics``
are what ``hidyn run`` writes to metrics.json. What they share is in :mod:`.base`; the
families (:mod:`.push`, :mod:`.tracking`, :mod:`.block`, :mod:`.moving_ground`,
:mod:`.single_support`, :mod:`.stepping`) are listed, in order, in
:data:`hidyn.experiments.registry.FAMILIES`, which is where a scenario is looked up by name.
"""

from hidyn.experiments.scenarios.base import (
    FAULTS,
    PUSH_POINTS,
    Scenario,
    ScenarioOptions,
    ScenarioResult,
    fault_config,
    make_loop,
    prepare_loop,
    push_body,
    robot_bodies,
    run_phases,
    scenario,
)

__all__ = ["FAULTS", "PUSH_POINTS", "Scenario", "ScenarioOptions", "ScenarioResult",
           "fault_config", "make_loop", "prepare_loop", "push_body", "robot_bodies",
           "run_phases", "scenario"]
