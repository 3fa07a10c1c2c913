"""Cost of each part of the controller side's tick (``ControlSide.control``) in a push run.

Runs ``hidyn run push`` (real conditions, sarcos-lower-body, the 8 N s push at 1 s) for
``--ticks`` ticks in one process. Every tick the controller side runs in its parts, each timed
on its own, in the order ``ControlSide.control`` runs them (the same calls on the same
numbers, so the run is the one ``hidyn run push`` makes): the estimator's update (with the
fault check, ``ControlSide._estimate``), the load calibration (its first 0.5 s only), the CoM
target (``ControlSide._apply_com_target``), ``Controller.step`` and the planned accelerations
handed to the estimator; every ``--whole``-th tick instead runs ``ControlSide.control`` as one
call, timed as a whole. Every ``--every``-th tick the pieces of the CoM target are timed
``--repeat`` times each on that tick's state (they change nothing): the support centre and
velocity, the balance task's look-up, the whole target.

Prints per part the median, p99 and max [us] of thread CPU time (preemption by other
processes does not inflate it) and of wall time, and each median's ratio to
``Controller.step``'s, all from the same run; the target is ``control / step`` (the whole
call, the estimator and the CoM target included) against ``hidyn run push``'s ``solve_ms``,
which is ``Controller.step`` alone.

    PYTHONPATH=$PWD python benchmarks/control_side.py --ticks 3000
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from hidyn.experiments.registry import SCENARIOS
from hidyn.experiments.scenarios import ScenarioOptions, make_loop
from hidyn.experiments.scenarios.phases import push_impulse


def _timer(parts: dict, name: str):
    wall, cpu = parts.setdefault(name, ([], []))

    def stop(w0: int, c0: int) -> None:
        cpu.append(time.thread_time_ns() - c0)
        wall.append(time.perf_counter_ns() - w0)

    return stop


def control_in_parts(loop, readings, t: float, parts: dict):
    """``ControlSide.control`` with each part timed (the same calls in the same order)."""
    w0, c0 = time.perf_counter_ns(), time.thread_time_ns()
    q, v = loop._estimate(readings)
    _timer(parts, "estimate")(w0, c0)
    if not loop.load.finished(readings.time) and loop.controller.state.is_updated:
        w0, c0 = time.perf_counter_ns(), time.thread_time_ns()
        loop.load.update(readings, loop._sole_rotations())
        _timer(parts, "load calibration (first 0.5 s)")(w0, c0)
    w0, c0 = time.perf_counter_ns(), time.thread_time_ns()
    com_des = loop._apply_com_target()
    _timer(parts, "com target")(w0, c0)
    w0, c0 = time.perf_counter_ns(), time.thread_time_ns()
    out = loop.controller.step(q, v, t)
    _timer(parts, "Controller.step")(w0, c0)
    times = ((parts["Controller.step"][0][-1]) * 1e-9, parts["Controller.step"][1][-1] * 1e-9)
    loop.last_output = out
    w0, c0 = time.perf_counter_ns(), time.thread_time_ns()
    loop.estimator.set_planned_acceleration(out.qdd)
    _timer(parts, "planned acceleration")(w0, c0)
    return out, com_des, times


def time_com_pieces(loop, parts: dict, repeat: int) -> None:
    """The CoM target's pieces, each ``repeat`` times on the current state (idempotent)."""
    pieces = [("  support_center", loop.support_center),
              ("  support_velocity", loop.support_velocity),
              ("  balance_task", loop.balance_task),
              ("  _apply_com_target (again)", loop._apply_com_target)]
    for name, fn in pieces:
        stop = _timer(parts, name)
        for _ in range(repeat):
            w0, c0 = time.perf_counter_ns(), time.thread_time_ns()
            fn()
            stop(w0, c0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=3000)
    parser.add_argument("--whole", type=int, default=2,
                        help="every WHOLE-th tick runs ControlSide.control as one call")
    parser.add_argument("--every", type=int, default=50)
    parser.add_argument("--repeat", type=int, default=20)
    args = parser.parse_args()
    loop = make_loop(ScenarioOptions(), SCENARIOS["push"].stack)
    body = "pelvis" if "pelvis" in loop.plant.body_names() else loop.plant.body_names()[1]
    impulse, width = push_impulse(loop, 0.0), 0.1
    loop.plant.apply_push(body, [impulse / width, 0.0, 0.0], start=1.0, duration=width)
    loop.log.reserve(args.ticks)
    parts: dict[str, tuple[list[int], list[int]]] = {}
    whole = _timer(parts, "control (one call)")
    for tick in range(args.ticks):
        t = loop.tick * loop.dt
        for hook in loop.on_tick:
            hook(loop, t)
        sample = loop.io.read()
        if args.whole > 0 and tick % args.whole == 0:
            w0, c0 = time.perf_counter_ns(), time.thread_time_ns()
            out, com_des, times = loop.control(sample.readings, t)
            whole(w0, c0)
        else:
            out, com_des, times = control_in_parts(loop, sample.readings, t, parts)
        loop.io.write(out.tau, sample.seq)
        loop._record(t, out, sample.readings, com_des, times, loop.io.applied)
        loop.tick += 1
        if args.every > 0 and tick % args.every == args.every - 1:
            time_com_pieces(loop, parts, args.repeat)
    step_wall, step_cpu = (np.median(x) for x in parts["Controller.step"])
    print(f"push, real conditions, sarcos-lower-body: {args.ticks} ticks "
          f"(t = {loop.tick * loop.dt:.2f} s), load average "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"{'part':34s} {'n':>6s} | {'thread CPU [us]: median':>23s} {'p99':>7s} {'max':>8s}"
          f" {'/step':>6s} | {'wall [us]: median':>17s} {'p99':>7s} {'max':>8s} {'/step':>6s}")
    for name, (wall, cpu) in parts.items():
        if not wall:
            continue
        w, c = np.asarray(wall) / 1e3, np.asarray(cpu) / 1e3
        print(f"{name:34s} {len(w):6d} | {np.median(c):23.1f} {np.percentile(c, 99):7.1f} "
              f"{c.max():8.1f} {np.median(cpu) / step_cpu:6.2f} | {np.median(w):17.1f} "
              f"{np.percentile(w, 99):7.1f} {w.max():8.1f} {np.median(wall) / step_wall:6.2f}")


if __name__ == "__main__":
    main()
