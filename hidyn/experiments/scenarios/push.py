"""Pushes in double support (Sect. IV-B, Fig. 4): an impulsive push at a point and
direction, and a constant force."""

from __future__ import annotations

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
    constant_push_force,
    push_impulse,
    recovery_metrics,
)


# ---------------------------------------------------------------------- scenarios
@scenario("push", "double support, impulsive push at a point and direction, judged by the "
          "robot coming back to rest for 2 s (Sect. IV-B, Fig. 4)", 5.0, "table2-balance")
def push(opts: ScenarioOptions) -> ScenarioResult:
    """Stand 1 s, push impulsively for 0.1 s, recover (Sect. IV-B, Fig. 4).

    Survival is the envelope's rule (:class:`~hidyn.experiments.rest.RestMonitor`, true
    state): back at rest (CoM and pelvis still, pelvis upright, soles flat and down) for an
    uninterrupted 2 s after the push, within the run; the default 5 s leaves 1.9 s to come to
    rest. A run that tips a sole over 15 degrees or the pelvis over 25 degrees has fallen and
    stops there. Metrics: ``survived`` (None for a run that ends before the push does),
    ``judgement``, ``rest_since_s``.
    """
    loop = make_loop(opts, SCENARIOS["push"].stack)
    direction = np.radians(0.0 if opts.direction is None else opts.direction)
    # 8 N s, less on a robot whose capture-point bound is small (phases.push_impulse)
    impulse = (push_impulse(loop, float(np.degrees(direction))) if opts.impulse is None
               else opts.impulse)
    body = push_body(loop, opts.point or "pelvis")
    t_push, width = 1.0, 0.1
    force = impulse / width * np.array([np.cos(direction), np.sin(direction), 0.0])
    loop.plant.apply_push(body, force, start=t_push, duration=width)
    duration = opts.duration or SCENARIOS["push"].default_duration
    monitor = RestMonitor(loop, [c.frame for c in loop.robot.contacts], t_push + width,
                          RestCriteria(), stop_when_survived=False)

    @plant_side  # the true state and the log only: the parallel loop may run it with the plant
    def stop(lp) -> str:
        return detect_fall(lp) or monitor(lp)

    stop.prepare = monitor.prepare  # type: ignore[attr-defined]

    reason = loop.run(duration, stop=stop)
    fell = bool(reason)
    metrics = compute_metrics(loop, fell, reason, disturbance_end=t_push + width)
    metrics.update(impulse_ns=impulse, direction_deg=float(np.degrees(direction)), push_body=body)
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


