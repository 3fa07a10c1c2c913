"""Cost of the step-recovery supervisor in the control tick, by phase.

Runs ``hidyn run push --recovery step`` (sarcos-lower-body, the designed LQR, a push of
``--share`` times the fixed-support bound at 1 s, ``--direction`` degrees from forward; by
default 1.3 x at 22.5 degrees under real conditions, a push one step recovers) tick by tick in one process and
times, per tick, the supervisor's update (``StepRecovery.update``: the trigger test while
standing, the step QP and the swing path each tick of the swing) and ``Controller.step``
(thread CPU time, which preemption by other processes does not inflate). Prints per phase the
median, p99 and max [us] of both and of their sum, and the supervisor's median as a share of
``Controller.step``'s, from the same run; then the steps taken.

    PYTHONPATH=$PWD python benchmarks/step_tick.py [--share 1.3] [--direction 22.5]
        [--conditions real]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from hidyn.experiments.metrics import detect_fall
from hidyn.experiments.scenarios import ScenarioOptions, make_loop
from hidyn.experiments.scenarios.base import push_body
from hidyn.experiments.scenarios.phases import capture_bound
from hidyn.experiments.scenarios.push import push_conditions
from hidyn.tools.machine import format_machine_header


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--share", type=float, default=1.3,
                        help="the push as a share of the fixed-support bound B0 (default 1.3)")
    parser.add_argument("--direction", type=float, default=22.5,
                        help="[deg] from forward, counter-clockwise (default 22.5)")
    parser.add_argument("--conditions", default="real", choices=["ideal", "real"])
    parser.add_argument("--duration", type=float, default=3.0, help="[s] (default 3)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    opts = ScenarioOptions(balance="lqr", recovery="step", conditions=args.conditions,
                           seed=args.seed)
    bound = capture_bound(make_loop(dataclasses.replace(opts, recovery="none"),
                                    "table2-balance"), args.direction)
    loop = make_loop(opts, "table2-balance", conditions=push_conditions(opts))
    impulse = args.share * bound
    heading = np.radians(args.direction)
    loop.plant.apply_push(push_body(loop, "pelvis"),
                          impulse / 0.1 * np.array([np.cos(heading), np.sin(heading), 0.0]),
                          start=1.0, duration=0.1)
    recovery, controller = loop.recovery, loop.controller
    times: dict[str, list[tuple[int, int]]] = {}
    update, step = recovery.update, controller.step
    cell: dict[str, int] = {}

    def timed_update(*a, **k):
        t0 = time.thread_time_ns()
        update(*a, **k)
        cell["update"] = time.thread_time_ns() - t0

    def timed_step(*a, **k):
        t0 = time.thread_time_ns()
        out = step(*a, **k)
        cell["step"] = time.thread_time_ns() - t0
        return out

    recovery.update, controller.step = timed_update, timed_step
    reason = ""
    for _ in range(round(args.duration / loop.dt)):
        phase = recovery.phase  # the phase the tick starts in
        loop.step()
        times.setdefault(phase, []).append((cell.get("update", 0), cell.get("step", 0)))
        reason = detect_fall(loop)
        if reason:
            break
    print(format_machine_header())
    outcome = f"fell at {loop.tick * loop.dt:.3f} s ({reason})" if reason else "stood"
    print(f"push {impulse:.1f} N s at {args.direction:g} deg ({args.share} x B0 = {bound:.1f} N s), "
          f"{args.conditions} conditions, seed {args.seed}: {outcome}")
    print(f"{'phase':8s} {'ticks':>6s} {'update med/p99/max [us]':>26s} "
          f"{'Controller.step med/p99/max [us]':>34s} {'sum med [us]':>13s} {'update/step':>11s}")
    for phase, rows in times.items():
        a = np.array(rows, dtype=float) / 1e3
        u, s = a[:, 0], a[:, 1]

        def stats(x):
            return f"{np.median(x):7.1f} {np.percentile(x, 99):7.1f} {x.max():8.1f}"

        print(f"{phase:8s} {len(rows):6d} {stats(u):>26s} {stats(s):>34s} "
              f"{np.median(u + s):13.1f} {np.median(u) / np.median(s):11.2f}")
    for record in recovery.steps:
        print("step:", record.to_dict())


if __name__ == "__main__":
    main()
