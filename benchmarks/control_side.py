"""Cost of each part of the controller side's tick (``ControlSide.control``) in a push run.

Runs ``hidyn run push`` (real conditions, sarcos-lower-body, the 8 N s push at 1 s) tick by
tick for ``--ticks`` ticks in one process (``ClosedLoop.step``: the same run). Every other tick
``ControlSide.control`` is timed as one call; on the ticks between, the parts it calls are
timed each (wrappers installed on the loop's objects for that tick only, ~0.3-1 us each): the
estimate (``ControlSide._estimate``: the estimator's update and the fault check), the load
calibration's update (its first 0.5 s only), the CoM target
(``ControlSide._apply_com_target``), ``Controller.step`` and the planned accelerations handed
to the estimator; ``rest`` is the control call less its parts on those ticks (what
``control`` does itself, with the inner wrappers' own cost). Every ``--every``-th tick the pieces of the CoM target are timed
``--repeat`` times each on that tick's state (they change nothing).

Prints per part the median, p99 and max [us] of thread CPU time (which preemption by other
processes does not inflate) and of wall time, and each median's ratio to
``Controller.step``'s, all from the same run. ``control / Controller.step`` is what
``hidyn control``'s compute is to ``hidyn run push``'s ``solve_ms`` (``Controller.step``
alone) when both run warm in one process. Runs against any hidyn tree (``PYTHONPATH``).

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


class Parts:
    """Wall and thread CPU time [ns] per call of the wrapped callables."""

    def __init__(self) -> None:
        self.times: dict[str, tuple[list[int], list[int]]] = {}

    def wrap(self, name: str, fn):
        wall, cpu = self.times.setdefault(name, ([], []))
        perf_ns, thread_ns = time.perf_counter_ns, time.thread_time_ns

        def timed(*args, **kwargs):
            w0, c0 = perf_ns(), thread_ns()
            out = fn(*args, **kwargs)
            cpu.append(thread_ns() - c0)
            wall.append(perf_ns() - w0)
            return out

        return timed

    def last(self, name: str) -> tuple[int, int]:
        wall, cpu = self.times[name]
        return wall[-1], cpu[-1]


def install(loop, parts: Parts, names: list[tuple[object, str, str]]) -> None:
    for obj, attr, name in names:
        setattr(obj, attr, parts.wrap(name, getattr(obj, attr)))


def uninstall(names: list[tuple[object, str, str]]) -> None:
    for obj, attr, _ in names:
        delattr(obj, attr)  # the instance attribute: the class's method again


def time_com_pieces(loop, parts: Parts, repeat: int) -> None:
    """The CoM target's pieces, each ``repeat`` times on the current state (idempotent)."""
    for name, fn in (("  support_center", loop.support_center),
                     ("  support_velocity", loop.support_velocity),
                     ("  balance_task", loop.balance_task),
                     ("  _apply_com_target (again)", loop._apply_com_target)):
        timed = parts.wrap(name, fn)
        for _ in range(repeat):
            timed()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=3000)
    parser.add_argument("--every", type=int, default=50)
    parser.add_argument("--repeat", type=int, default=20)
    args = parser.parse_args()
    loop = make_loop(ScenarioOptions(), SCENARIOS["push"].stack)
    body = "pelvis" if "pelvis" in loop.plant.body_names() else loop.plant.body_names()[1]
    impulse, width = push_impulse(loop, 0.0), 0.1
    loop.plant.apply_push(body, [impulse / width, 0.0, 0.0], start=1.0, duration=width)
    loop.log.reserve(args.ticks)
    whole = Parts()
    parts = Parts()
    control = [(loop, "control", "control (one call)")]
    inner = [(loop, "control", "control (parts ticks)"),
             (loop, "_estimate", "estimate"),
             (loop.load, "update", "load calibration (first 0.5 s)"),
             (loop, "_apply_com_target", "com target"),
             (loop.controller, "step", "Controller.step"),
             (loop.estimator, "set_planned_acceleration", "planned acceleration")]
    rest: tuple[list[int], list[int]] = ([], [])
    for tick in range(args.ticks):
        if tick % 2 == 0:
            install(loop, whole, control)
            loop.step()
            uninstall(control)
        else:
            install(loop, parts, inner)
            calibration = parts.times["load calibration (first 0.5 s)"][0]
            calibrated = len(calibration)
            loop.step()
            uninstall(inner)
            wall, cpu = parts.last("control (parts ticks)")
            names = ["estimate", "com target", "Controller.step", "planned acceleration"]
            if len(calibration) > calibrated:  # calibrating this tick
                names.append("load calibration (first 0.5 s)")
            for name in names:
                w, c = parts.last(name)
                wall, cpu = wall - w, cpu - c
            rest[0].append(wall)
            rest[1].append(cpu)
        if args.every > 0 and tick % args.every == args.every - 1:
            time_com_pieces(loop, parts, args.repeat)
    del parts.times["control (parts ticks)"]
    table = {**whole.times, **parts.times, "rest (control less its parts)": rest}
    step_wall, step_cpu = (np.median(x) for x in table["Controller.step"])
    print(f"push, real conditions, sarcos-lower-body: {args.ticks} ticks "
          f"(t = {loop.tick * loop.dt:.2f} s), load average "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"{'part':34s} {'n':>6s} | {'thread CPU [us]: median':>23s} {'p99':>7s} {'max':>8s}"
          f" {'/step':>6s} | {'wall [us]: median':>17s} {'p99':>7s} {'max':>8s} {'/step':>6s}")
    for name, (wall, cpu) in table.items():
        if not wall:
            continue
        w, c = np.asarray(wall) / 1e3, np.asarray(cpu) / 1e3
        print(f"{name:34s} {len(w):6d} | {np.median(c):23.1f} {np.percentile(c, 99):7.1f} "
              f"{c.max():8.1f} {np.median(cpu) / step_cpu:6.2f} | {np.median(w):17.1f} "
              f"{np.percentile(w, 99):7.1f} {w.max():8.1f} {np.median(wall) / step_wall:6.2f}")


if __name__ == "__main__":
    main()
