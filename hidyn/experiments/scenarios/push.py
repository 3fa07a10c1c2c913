"""Pushes in double support (Sect. IV-B, Fig. 4): an impulsive push at a point and
direction, and a constant force."""

from __future__ import annotations

import numpy as np

from hidyn.experiments.metrics import compute_metrics
from hidyn.experiments.scenarios.base import (
    SCENARIOS,
    ScenarioOptions,
    ScenarioResult,
    make_loop,
    push_body,
    run_phases,
    scenario,
)
from hidyn.experiments.scenarios.phases import constant_push_force, push_impulse


# ---------------------------------------------------------------------- scenarios
@scenario("push", "double support, impulsive push at a point and direction (Sect. IV-B, Fig. 4)",
          4.0, "table2-balance")
def push(opts: ScenarioOptions) -> ScenarioResult:
    """Stand 1 s, push impulsively for 0.1 s, recover (Sect. IV-B, Fig. 4)."""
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
    fell, reason = run_phases(loop, duration)
    metrics = compute_metrics(loop, fell, reason, disturbance_end=t_push + width)
    metrics.update(impulse_ns=impulse, direction_deg=float(np.degrees(direction)), push_body=body)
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


