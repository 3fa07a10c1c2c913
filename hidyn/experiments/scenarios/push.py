"""Pushes in double support (Sect. IV-B, Fig. 4): an impulsive push at a point and
direction, and a constant force."""

from __future__ import annotations

import dataclasses

import numpy as np

from hidyn.experiments.loop import plant_side
from hidyn.experiments.metrics import compute_metrics, detect_fall
from hidyn.experiments.rest import RestCriteria, RestMonitor
from hidyn.experiments.scenarios.base import (
    SCENARIOS,
    ScenarioOptions,
    ScenarioResult,
    make_loop,
    push_body,
    run_phases,
    scenario,
)
from hidyn.experiments.scenarios.phases import (
    capture_bound,
    constant_push_force,
    push_impulse,
    recovery_metrics,
)
from hidyn.sim import Conditions

#: the rest and fall criteria of a push with step recovery: a sole that tips or lifts is no
#: fall while the robot steps (the swing foot lifts, the rear heel rises); the pelvis tilt and
#: height still are, and being at rest still needs both soles flat and down
STEPPING_REST = RestCriteria(fail_sole_tilt_deg=90.0, fail_sole_lift=1.0)


# ---------------------------------------------------------------------- scenarios
#: the joint observer's innovation gate [sd] of ``push`` under real conditions
#: (:class:`hidyn.sim.estimation.EstimatorConfig` ``observer_gate``; off in
#: ``Conditions.real()``, where the stepping touch-down's impact opens it and costs the torque
#: continuity): the balance envelope's double-support episodes are ``push`` runs with it
#: (:data:`hidyn.studies.sweep.ENVELOPE_OBSERVER_GATE`). With it the CoM velocity 0.3 s after
#: a push is 0.86-0.87 of the true one, not 0.78-0.79, and the LQR's envelope forward and
#: sideways one to two 0.5 N s steps larger (README, "Balance envelope").
PUSH_OBSERVER_GATE = 6.0
#: [s] the default length of ``push``, as the envelope's double-support episodes: 2.9 s after
#: the push to come to rest, and 2 s of it at rest
PUSH_DURATION = 6.0


def push_conditions(opts: ScenarioOptions) -> Conditions:
    """The conditions of ``push``: ``opts``'s, with :data:`PUSH_OBSERVER_GATE` under real
    conditions."""
    cond = opts.make_conditions()
    if opts.conditions != "real":
        return cond
    return dataclasses.replace(cond, estimator=dataclasses.replace(
        cond.estimator, observer_gate=PUSH_OBSERVER_GATE))


@scenario("push", "double support, impulsive push at a point and direction, judged by the "
          "robot coming back to rest for 2 s (Sect. IV-B, Fig. 4)", PUSH_DURATION,
          "table2-balance")
def push(opts: ScenarioOptions) -> ScenarioResult:
    """Stand 1 s, push impulsively for 0.1 s, recover (Sect. IV-B, Fig. 4).

    Survival is the envelope's rule (:class:`~hidyn.experiments.rest.RestMonitor`, true
    state): back at rest (CoM and pelvis still, pelvis upright, soles flat and down) for an
    uninterrupted 2 s after the push, within the run; the default 6 s leaves 2.9 s to come to
    rest. Under real conditions the estimator's joint observer has the innovation gate
    :data:`PUSH_OBSERVER_GATE`: a run is one episode of the balance envelope
    (:mod:`hidyn.studies.envelope`) with the same controller. A run that tips a sole over 15
    degrees or the pelvis over 25 degrees has fallen and
    stops there. Metrics: ``survived`` (None for a run that ends before the push does),
    ``judgement``, ``rest_since_s``, ``capture_bound_ns`` (the LIP bound on the impulse in
    the push's direction at the start, :func:`~hidyn.experiments.scenarios.phases.capture_bound`).
    """
    loop = make_loop(opts, SCENARIOS["push"].stack, conditions=push_conditions(opts))
    direction = np.radians(0.0 if opts.direction is None else opts.direction)
    # 8 N s, less on a robot whose capture-point bound is small (phases.push_impulse)
    impulse = (push_impulse(loop, float(np.degrees(direction))) if opts.impulse is None
               else opts.impulse)
    bound = capture_bound(loop, float(np.degrees(direction)))
    body = push_body(loop, opts.point or "pelvis")
    t_push, width = 1.0, 0.1
    force = impulse / width * np.array([np.cos(direction), np.sin(direction), 0.0])
    loop.plant.apply_push(body, force, start=t_push, duration=width)
    duration = opts.duration or SCENARIOS["push"].default_duration
    monitor = RestMonitor(loop, [c.frame for c in loop.robot.contacts], t_push + width,
                          STEPPING_REST if opts.recovery == "step" else RestCriteria(),
                          stop_when_survived=False)

    @plant_side  # the true state and the log only: the parallel loop may run it with the plant
    def stop(lp) -> str:
        return detect_fall(lp) or monitor(lp)

    stop.prepare = monitor.prepare  # type: ignore[attr-defined]

    reason = loop.run(duration, stop=stop)
    fell = bool(reason)
    metrics = compute_metrics(loop, fell, reason, disturbance_end=t_push + width)
    metrics.update(impulse_ns=impulse, direction_deg=float(np.degrees(direction)), push_body=body,
                   capture_bound_ns=bound)
    verdict = monitor.verdict()
    if fell and not monitor.failed:
        verdict["judgement"] = f"fell: {reason}"
    if not fell and metrics["duration_s"] < t_push + width - 1e-9:  # nothing to judge yet
        verdict = {"survived": None, "judgement": "the run ended before the push did",
                   "rest_since_s": None}
    metrics.update(verdict)
    if loop.recovery is not None:
        metrics.update(recovery_metrics(loop))
    if not fell and verdict["survived"] is False:
        metrics["status"] = "not at rest"
        metrics["health"] = [*metrics["health"], verdict["judgement"]]
    return ScenarioResult("push", opts, metrics, loop, {"push": (t_push, t_push + width)})


@scenario("constant-push", "double support, a constant force for 2 s (Sect. IV-B)", 5.0,
          "table2-balance")
def constant_push(opts: ScenarioOptions) -> ScenarioResult:
    """A steady push that the robot must lean into compliantly, then release."""
    loop = make_loop(opts, SCENARIOS["constant-push"].stack)
    direction = np.radians(0.0 if opts.direction is None else opts.direction)
    body = push_body(loop, opts.point or "pelvis")
    # 40 N, less on a robot that cannot carry 40 N standing (phases.constant_push_force)
    magnitude = (constant_push_force(loop, body, float(np.degrees(direction)))
                 if opts.impulse is None else opts.impulse / 2.0)  # impulse over the 2 s
    force = magnitude * np.array([np.cos(direction), np.sin(direction), 0.0])
    loop.plant.apply_push(body, force, start=1.0, duration=2.0)
    fell, reason = run_phases(loop, opts.duration or SCENARIOS["constant-push"].default_duration)
    metrics = compute_metrics(loop, fell, reason, disturbance_end=3.0)
    metrics.update(force_n=magnitude, direction_deg=float(np.degrees(direction)), push_body=body)
    return ScenarioResult("constant-push", opts, metrics, loop, {"push": (1.0, 3.0)})


