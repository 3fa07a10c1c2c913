"""The control tick while the robot steps: the step supervisor and ``Controller.step``, per phase.

The stepping case of ``hidyn bench controller`` (its last table); on its own:
``python -m hidyn.tools.bench_stepping [--share 1.3] [--direction 22.5] [--conditions real]
[--seed 0] [--duration 3]``.

Runs the push scenario's closed loop with step recovery in MuJoCo (sarcos-lower-body, the
designed LQR balance, a 0.1 s push at the pelvis at 1 s of ``share`` times the fixed-support
bound B0 in ``direction`` degrees from forward; by default 1.3 x B0 at 22.5 degrees under real
conditions, a push one step recovers), tick by tick in one process, and times per tick (thread
CPU time, which preemption by other processes does not inflate) the supervisor's update
(:meth:`~hidyn.controller.step_recovery.StepRecovery.update`: the trigger test while standing,
the step QP and the swing path each tick of a swing) and :meth:`Controller.step`. Prints per
phase the ticks and the median / p99 / max [ms] of both and of their sum, then the steps taken.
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
from hidyn.tools.timing import TimingStats

PHASES = ("stand", "unload", "swing", "land", "load")


def run(share: float = 1.3, direction: float = 22.5, conditions: str = "real", seed: int = 0,
        duration: float = 3.0) -> dict:
    """Time the supervisor and the controller over one push run.

    Returns ``{"impulse_ns", "bound_ns", "outcome", "steps", "phases": {phase: {"update",
    "step", "tick"}}, "all": {...}}`` with :class:`TimingStats` [s] (the phase a tick starts
    in; ``tick`` is update + step).
    """
    opts = ScenarioOptions(balance="lqr", recovery="step", conditions=conditions, seed=seed)
    bound = capture_bound(make_loop(dataclasses.replace(opts, recovery="none"),
                                    "table2-balance"), direction)
    loop = make_loop(opts, "table2-balance", conditions=push_conditions(opts))
    impulse = share * bound
    heading = np.radians(direction)
    loop.plant.apply_push(push_body(loop, "pelvis"),
                          impulse / 0.1 * np.array([np.cos(heading), np.sin(heading), 0.0]),
                          start=1.0, duration=0.1)
    recovery, controller = loop.recovery, loop.controller
    update, step = recovery.update, controller.step
    cell = {"update": 0, "step": 0}
    clock = time.thread_time_ns

    def timed_update(*args, **kwargs):
        t0 = clock()
        update(*args, **kwargs)
        cell["update"] = clock() - t0

    def timed_step(*args, **kwargs):
        t0 = clock()
        out = step(*args, **kwargs)
        cell["step"] = clock() - t0
        return out

    # the loop calls both through these attributes each tick
    recovery.update, controller.step = timed_update, timed_step
    rows: dict[str, list[tuple[int, int]]] = {}
    reason = ""
    try:
        for _ in range(round(duration / loop.dt)):
            phase = recovery.phase
            cell["update"] = cell["step"] = 0
            loop.step()
            rows.setdefault(phase, []).append((cell["update"], cell["step"]))
            reason = detect_fall(loop)
            if reason:
                break
    finally:
        del recovery.update, controller.step

    def stats(samples: np.ndarray) -> dict:
        return {name: TimingStats.from_samples(name, samples[:, k] * 1e-9)
                for k, name in enumerate(("update", "step", "tick"))}

    def with_sum(pairs) -> np.ndarray:
        a = np.asarray(pairs, dtype=float).reshape(-1, 2)
        return np.c_[a, a.sum(axis=1)]

    phases = {p: stats(with_sum(rows[p])) for p in PHASES if p in rows}
    every = with_sum([r for p in rows for r in rows[p]])
    outcome = f"fell at {loop.tick * loop.dt:.3f} s ({reason})" if reason else "stood"
    return {"impulse_ns": impulse, "bound_ns": bound, "share": share, "direction": direction,
            "conditions": conditions, "seed": seed, "outcome": outcome,
            "steps": [record.to_dict() for record in recovery.steps],
            "phases": phases, "all": stats(every)}


def report(result: dict) -> str:
    """The per-phase table [ms]."""
    lines = [(f"stepping: sarcos-lower-body, push {result['impulse_ns']:.1f} N s at "
             f"{result['direction']:g} deg ({result['share']:g} x B0 = {result['bound_ns']:.1f} "
             f"N s), {result['conditions']} conditions, seed {result['seed']}: "
             f"{result['outcome']}, {len(result['steps'])} step(s)"),
             ("[ms] thread CPU per tick; supervisor = StepRecovery.update, tick = supervisor + "
             "Controller.step"),
             (f"{'phase':<8} {'ticks':>6}   {'supervisor med / p99 / max':>27}   "
             f"{'Controller.step med / p99 / max':>32}   {'tick med / p99 / max':>23}")]

    def cells(s: TimingStats) -> str:
        return f"{s.median * 1e3:7.3f} {s.p99 * 1e3:7.3f} {s.max * 1e3:7.3f}"

    for phase, st in [*result["phases"].items(), ("all", result["all"])]:
        lines.append(f"{phase:<8} {st['tick'].samples:>6}   {cells(st['update']):>27}   "
                     f"{cells(st['step']):>32}   {cells(st['tick']):>23}")
    def when(t) -> str:
        return "-" if t is None else f"{t:.3f} s"

    for record in result["steps"]:
        lines.append(f"step: {record['foot']} lifted {when(record['t_lift_s'])}, landed "
                     f"{when(record['t_touch_s'])}")
    return "\n".join(lines)


def as_json(result: dict) -> dict:
    """``result`` with the statistics as dictionaries [us]."""
    def plain(st: dict) -> dict:
        return {k: v.as_dict() for k, v in st.items()}

    return {**{k: v for k, v in result.items() if k not in ("phases", "all")},
            "phases": {p: plain(st) for p, st in result["phases"].items()},
            "all": plain(result["all"])}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hidyn.tools.bench_stepping",
                                     description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--share", type=float, default=1.3,
                        help="the push as a share of the fixed-support bound B0 (default 1.3)")
    parser.add_argument("--direction", type=float, default=22.5,
                        help="[deg] from forward, counter-clockwise (default 22.5)")
    parser.add_argument("--conditions", default="real", choices=["ideal", "real"])
    parser.add_argument("--duration", type=float, default=3.0, help="[s] (default 3)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if not (args.share > 0 and args.duration > 1.1):
        parser.error("--share must be > 0 and --duration > 1.1 s (the push ends at 1.1 s)")
    result = run(args.share, args.direction, args.conditions, args.seed, args.duration)
    print(format_machine_header())
    print(report(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
