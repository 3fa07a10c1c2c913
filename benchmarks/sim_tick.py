"""Per-part cost of a closed-loop tick of a scenario (``hidyn run push`` by default).

Runs the scenario as ``hidyn run`` does and times every part of the tick with wrappers
installed on the loop's objects: thread CPU time (which preemption by other processes on a
loaded machine does not inflate) and wall time, median / p99 / max in microseconds per call.
Parts nest (``plant.step`` includes ``actuator.update`` and the MuJoCo calls); the wrappers
add about 0.2-1 us to every timed call. ``stop (scenario)`` is the scenario's per-tick stop
callback (fall detection, rest monitor): outside the tick, inside the run's wall time.

    PYTHONPATH=$PWD python benchmarks/sim_tick.py --duration 2
    PYTHONPATH=$PWD python benchmarks/sim_tick.py --scenario push --conditions ideal
    PYTHONPATH=$PWD python benchmarks/sim_tick.py --duration 3 --whole
    PYTHONPATH=$PWD python benchmarks/sim_tick.py --duration 5 --processes 2

``--processes 2`` runs the two-process loop (:mod:`hidyn.experiments.parallel`, no wrappers:
they would time the parent only) and prints each side's wall time per tick, mean over the
run, split into its parts and its waits for the other side.
"""

from __future__ import annotations

import argparse
import functools
import time

import mujoco
import numpy as np

from hidyn.experiments.loop import ClosedLoop
from hidyn.experiments.parallel import ParallelOptions
from hidyn.experiments.registry import run_scenario
from hidyn.experiments.scenarios import ScenarioOptions
from hidyn.tools.machine import format_machine_header

_MUJOCO_CALLS = ("mj_step", "mj_step2", "mj_forward", "mj_forwardSkip", "mj_implicit", "mj_Euler",
                 "mj_RungeKutta", "mj_contactForce", "mj_rnePostConstraint")


class Timers:
    """Thread CPU and wall time per call of each wrapped callable."""

    def __init__(self) -> None:
        self.cpu: dict[str, list[int]] = {}
        self.wall: dict[str, list[int]] = {}

    def wrap(self, name: str, fn):
        cpu = self.cpu.setdefault(name, [])
        wall = self.wall.setdefault(name, [])
        thread_ns, perf_ns = time.thread_time_ns, time.perf_counter_ns

        @functools.wraps(fn)
        def timed(*args, **kwargs):
            c0, w0 = thread_ns(), perf_ns()
            out = fn(*args, **kwargs)
            cpu.append(thread_ns() - c0)
            wall.append(perf_ns() - w0)
            return out

        return timed

    def on(self, obj, attr: str, name: str) -> None:
        if obj is not None and hasattr(obj, attr):
            setattr(obj, attr, self.wrap(name, getattr(obj, attr)))

    def report(self, ticks: int) -> str:
        rows = [(f"{'part':32s} {'calls/tick':>10s} {'cpu med':>8s} {'p99':>8s} {'max':>9s} "
                 f"{'wall med':>9s} {'cpu/tick':>9s}   [us]")]
        for name, cpu in self.cpu.items():
            if not cpu:
                continue
            c = np.asarray(cpu) / 1e3
            w = np.asarray(self.wall[name]) / 1e3
            rows.append(f"{name:32s} {len(c) / ticks:10.2f} {np.median(c):8.1f} "
                        f"{np.percentile(c, 99):8.1f} {c.max():9.1f} {np.median(w):9.1f} "
                        f"{c.sum() / ticks:9.1f}")
        return "\n".join(rows)


def install(loop, timers: Timers) -> None:
    """Wrap the parts of one closed loop's tick."""
    plant = loop.plant
    timers.on(loop, "step", "tick (ClosedLoop.step)")
    timers.on(loop, "_record", "loop._record (logging)")
    timers.on(loop, "_apply_com_target", "loop._apply_com_target")
    timers.on(loop.controller, "step", "controller.step")
    timers.on(loop.estimator, "update", "estimator.update")
    sensors = loop.sensors
    timers.on(sensors, "read", f"sensors.read ({type(sensors).__name__})")
    while hasattr(sensors, "inner"):
        sensors = sensors.inner
        timers.on(sensors, "read", f"  {type(sensors).__name__}.read")
    for part in ("_encoders", "_joint_velocity", "_imu", "_force_torque"):
        timers.on(sensors, part, f"    Sensors.{part}")
    timers.on(plant, "step", "plant.step")
    timers.on(plant._actuator, "update", f"  {type(plant._actuator).__name__}.update")
    for part in ("_apply_pushes", "_accumulate_slip", "_refresh"):
        timers.on(plant, part, f"  plant.{part}")
    timers.on(plant, "foot_wrenches", "plant.foot_wrenches")
    timers.on(plant, "foot_wrench", "plant.foot_wrench")
    for part in ("true_q", "true_v", "com_velocity", "sole_pose", "push_force"):
        timers.on(plant, part, f"plant.{part}")
    # the scenario's stop callback (fall detection, rest monitor) runs after every tick, in the
    # loop's wall time but outside ClosedLoop.step
    run = loop.run

    def run_with_timed_stop(duration, stop=None):
        return run(duration, stop=None if stop is None else timers.wrap("stop (scenario)", stop))

    loop.run = run_with_timed_stop


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="push")
    parser.add_argument("--duration", type=float, default=2.0, help="simulated time [s]")
    parser.add_argument("--conditions", default="real", choices=("real", "ideal"))
    parser.add_argument("--robot", default="sarcos-lower-body")
    parser.add_argument("--no-mujoco", action="store_true", help="do not time MuJoCo calls")
    parser.add_argument("--whole", action="store_true",
                        help="time only the whole run (no wrappers inside the tick): realtime "
                             "factor on wall time (as metrics.json) and on thread CPU time")
    parser.add_argument("--processes", type=int, choices=(1, 2), default=1,
                        help="2: the two-process loop, each side's split (implies --whole)")
    parser.add_argument("--cpu", action="store_true",
                        help="with --processes 2: each side's split in thread CPU time")
    args = parser.parse_args()
    args.whole = args.whole or args.processes == 2
    timers = Timers()
    reset = ClosedLoop.reset
    whole: dict[str, float] = {}
    installed: set[int] = set()

    def timed_reset(loop) -> None:  # every scenario's loop is reset before it runs
        reset(loop)
        if id(loop) in installed:
            return
        installed.add(id(loop))
        if not args.whole:
            install(loop, timers)
            return
        run = loop.run

        def timed_run(*ra, **rk):
            c0, w0 = time.thread_time(), time.perf_counter()
            out = run(*ra, **rk)
            whole["cpu"] = whole.get("cpu", 0.0) + time.thread_time() - c0
            whole["wall"] = whole.get("wall", 0.0) + time.perf_counter() - w0
            return out

        loop.run = timed_run

    ClosedLoop.reset = timed_reset
    if not args.no_mujoco and not args.whole:
        for name in _MUJOCO_CALLS:
            if hasattr(mujoco, name):
                setattr(mujoco, name, timers.wrap(f"  mujoco.{name}", getattr(mujoco, name)))
    c0, w0 = time.process_time(), time.perf_counter()
    result = run_scenario(args.scenario, ScenarioOptions(robot=args.robot, duration=args.duration,
                                                         conditions=args.conditions,
                                                         processes=args.processes,
                                                         parallel=ParallelOptions(
                                                             cpu_clock=args.cpu)))
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    ticks = len(result.loop.log.t)
    print(format_machine_header())
    print(f"{args.scenario} on {args.robot}, {args.conditions} conditions, {ticks} ticks, "
          f"fell {result.metrics.get('fell')}; scenario cpu {cpu:.2f} s, wall {wall:.2f} s")
    if args.whole:
        sim_time = ticks * result.loop.dt
        print(f"realtime_factor {result.metrics['realtime_factor']:.3f} (wall), "
              f"{sim_time / whole['cpu']:.3f} (thread CPU); per tick {whole['cpu'] / ticks * 1e6:.1f} us "
              f"CPU, {whole['wall'] / ticks * 1e6:.1f} us wall; deadline_misses "
              f"{result.metrics['deadline_misses']}")
        seconds = getattr(result.loop, "parallel_seconds", None)
        if args.processes == 2 and result.loop.processes_used == 2 and seconds:
            for side, parts in seconds.items():
                if side == "prefault":  # copy-on-write pages broken after the fork, per side
                    print(f"  prefault          {parts}")
                    continue
                print(f"  {side + ' side':17s} " + "  ".join(
                    f"{k} {v / ticks * 1e6:.1f}" for k, v in parts.items())
                      + f"  [us/tick, {'thread CPU' if args.cpu else 'wall'}]")
        elif args.processes == 2:
            print(f"  serial: {result.loop.parallel_fallback}")
    else:
        print(timers.report(ticks))


if __name__ == "__main__":
    main()
