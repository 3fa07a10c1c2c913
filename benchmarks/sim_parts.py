"""Median cost of each simulation part of a tick, each timed alone on the states of a run.

Runs ``hidyn run push`` (real conditions, sarcos-lower-body) for ``--ticks`` ticks; at every
``--every``-th tick it saves the MuJoCo state and times, each ``--repeat`` times on that state,
``Plant.step`` (with the tick's torque), ``plant.foot_wrenches`` (first call after a step) and
``foot_wrench`` (again), the actuator update, ``mj_step`` and ``mj_forward``, ``Sensors.read``,
``GuardedSensors.read`` and ``estimator.update``; prints the median, p99 and max of the per-call
thread CPU times [us]. No wrapper sits inside the timed calls.

    PYTHONPATH=$PWD python benchmarks/sim_parts.py --ticks 1500
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np

from hidyn.experiments.registry import SCENARIOS
from hidyn.experiments.scenarios import ScenarioOptions, make_loop
from hidyn.tools.machine import format_machine_header


def _snapshot(obj) -> dict:
    return {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in vars(obj).items()}


def _restore(obj, snapshot: dict) -> None:
    for k, v in snapshot.items():
        setattr(obj, k, v.copy() if isinstance(v, np.ndarray) else v)


def time_state(loop, times: dict, repeat: int) -> None:
    """Time every part on copies of the loop's current state."""
    plant, guard, est = loop.plant, loop.sensors, loop.estimator
    sensors = getattr(guard, "inner", guard)
    actuator = plant._actuator
    m, d = plant.model, plant.data
    tau = loop.last_output.tau
    saved = mujoco.MjData(m)
    mujoco.mj_copyData(saved, m, d)
    plant_state = (plant._step_count, plant._slip.copy(), [c.copy() for c in plant._commands])
    actuator_state, estimator_state = _snapshot(actuator), _snapshot(est)
    rng_state = sensors.rng.bit_generator.state
    filter_state = (sensors._previous_position, sensors._previous_time, sensors._velocity)
    # the guard's last valid reading and time (else the repeated reading is stale for it)
    guard_state = {k: (dict(v) if isinstance(v, dict) else v) for k, v in vars(guard).items()
                   if k != "inner"} if guard is not sensors else {}

    def restore() -> None:
        mujoco.mj_copyData(d, m, saved)
        plant._step_count, plant._slip = plant_state[0], plant_state[1].copy()
        plant._commands.clear()
        plant._commands.extend(c.copy() for c in plant_state[2])
        _restore(actuator, actuator_state)
        _restore(est, estimator_state)
        sensors.rng.bit_generator.state = rng_state
        sensors._previous_position, sensors._previous_time, sensors._velocity = filter_state
        for k, v in guard_state.items():
            setattr(guard, k, dict(v) if isinstance(v, dict) else v)
        if hasattr(plant, "_refresh_count"):  # a state the plant has not seen: nothing cached
            plant._refresh_count += 1
            plant._forwarded = plant._stage_inputs()

    def timed(name: str, fn, before=restore) -> None:
        out = times.setdefault(name, [])
        for _ in range(repeat):
            before()
            c0 = time.thread_time_ns()
            fn()
            out.append(time.thread_time_ns() - c0)

    qdot = d.qvel[plant.mapping.tau_dof_index].copy()
    timed("plant.step", lambda: plant.step(tau))
    timed("plant.foot_wrenches (after a step)", lambda: plant.foot_wrenches(True))
    timed("plant.foot_wrench (one sole, again)", lambda: plant.foot_wrench(plant.sole_frames[0]),
          lambda: None)
    timed(f"{type(actuator).__name__}.update",
          lambda: actuator.update(tau, qdot, plant.config.physics_dt))
    timed("mujoco.mj_step", lambda: mujoco.mj_step(m, d))
    timed("mujoco.mj_forward", lambda: mujoco.mj_forward(m, d))
    timed("Sensors.read", sensors.read)
    timed(f"{type(guard).__name__}.read (incl. Sensors.read)", guard.read)
    restore()
    readings = sensors.read()
    timed(f"{type(est).__name__}.update", lambda: est.update(readings))
    restore()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=1500)
    parser.add_argument("--every", type=int, default=25)
    parser.add_argument("--repeat", type=int, default=20)
    args = parser.parse_args()
    loop = make_loop(ScenarioOptions(), SCENARIOS["push"].stack)
    names = loop.plant.body_names()
    loop.plant.apply_push("pelvis" if "pelvis" in names else names[1], [80.0, 0.0, 0.0],
                          start=1.0, duration=0.1)
    times: dict[str, list[int]] = {}
    for tick in range(args.ticks):
        if tick % args.every == 0 and tick > 0:
            time_state(loop, times, args.repeat)
        loop.step()
    print(format_machine_header())
    print(f"push, real conditions, sarcos-lower-body: {args.ticks} ticks, "
          f"{len(times['plant.step']) // args.repeat} states x {args.repeat} calls each")
    print(f"{'part':42s} {'median':>8s} {'p99':>8s} {'max':>8s}   [us thread CPU]")
    for name, ts in times.items():
        t = np.asarray(ts) / 1e3
        print(f"{name:42s} {np.median(t):8.1f} {np.percentile(t, 99):8.1f} {t.max():8.1f}")


if __name__ == "__main__":
    main()
