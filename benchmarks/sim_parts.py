"""Median cost of each simulation part of a tick, each timed alone on the states of a run.

Runs ``hidyn run push`` (real conditions) for ``--ticks`` ticks; at every ``--every``-th tick
it saves the MuJoCo state and times, on copies of it, ``Plant.step`` (with the tick's torque),
``Sensors.read``, ``GuardedSensors.read``, ``plant.foot_wrenches`` (first call after a step
and cached), the actuator update and ``estimator.update``, each ``--repeat`` times; prints the
median, p99 and max of the per-call thread CPU times [us]. No wrapper sits inside the timed
calls, so the figures are not inflated by the timing itself.

    PYTHONPATH=$PWD python benchmarks/sim_parts.py --ticks 1500
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np

from hidyn.experiments.scenarios import SCENARIOS, ScenarioOptions, make_loop


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=1500)
    parser.add_argument("--every", type=int, default=25)
    parser.add_argument("--repeat", type=int, default=20)
    args = parser.parse_args()
    loop = make_loop(ScenarioOptions(), SCENARIOS["push"].stack)
    loop.plant.apply_push("pelvis" if "pelvis" in loop.plant.body_names() else
                          loop.plant.body_names()[1], [80.0, 0.0, 0.0], start=1.0, duration=0.1)
    plant, guard = loop.plant, loop.sensors
    sensors = getattr(guard, "inner", guard)
    m, d = plant.model, plant.data
    saved = mujoco.MjData(m)
    times: dict[str, list[int]] = {}
    clock = time.thread_time_ns

    def timed(name, fn, restore):
        out = times.setdefault(name, [])
        for _ in range(args.repeat):
            restore()
            c0 = clock()
            fn()
            out.append(clock() - c0)

    for tick in range(args.ticks):
        if tick % args.every == 0 and tick > 0:
            tau = loop.last_output.tau
            mujoco.mj_copyData(saved, m, d)
            state = (plant._step_count, dict(plant._slip), list(plant._commands))
            actuator = plant._actuator
            act_state = {k: (v.copy() if isinstance(v, np.ndarray) else v)
                         for k, v in vars(actuator).items()}

            def restore():
                mujoco.mj_copyData(d, m, saved)
                plant._step_count, plant._slip = state[0], dict(state[1])
                plant._commands.clear()
                plant._commands.extend(state[2])
                for k, v in act_state.items():
                    setattr(actuator, k, v.copy() if isinstance(v, np.ndarray) else v)
                if hasattr(plant, "_refresh_count"):  # new state: nothing cached
                    plant._refresh_count += 1
                    plant._forwarded = plant._stage_inputs()

            timed("plant.step", lambda: plant.step(tau), restore)
            timed("plant.foot_wrenches (after a step)", lambda: plant.foot_wrenches(True), restore)
            timed("plant.foot_wrench (one sole, again)", lambda: plant.foot_wrench(plant.sole_frames[0]),
                  lambda: None)
            qdot = d.qvel[plant.mapping.tau_dof_index].copy()
            timed(f"{type(actuator).__name__}.update",
                  lambda: actuator.update(tau, qdot, plant.config.physics_dt), restore)
            timed("mujoco.mj_step", lambda: mujoco.mj_step(m, d), restore)
            timed("mujoco.mj_forward", lambda: mujoco.mj_forward(m, d), restore)
            rng_state = sensors.rng.bit_generator.state
            velocity_state = (sensors._previous_position, sensors._previous_time,
                              sensors._velocity)

            def restore_sensors():
                restore()
                sensors.rng.bit_generator.state = rng_state
                (sensors._previous_position, sensors._previous_time,
                 sensors._velocity) = velocity_state

            timed("Sensors.read", sensors.read, restore_sensors)
            timed("GuardedSensors.read (incl. Sensors.read)", guard.read, restore_sensors)
            restore_sensors()
            readings = sensors.read()
            est = loop.estimator
            est_state = {k: (v.copy() if isinstance(v, np.ndarray) else v)
                         for k, v in vars(est).items()}

            def restore_est():
                for k, v in est_state.items():
                    setattr(est, k, v.copy() if isinstance(v, np.ndarray) else v)

            timed(f"{type(est).__name__}.update", lambda: est.update(readings), restore_est)
            restore_sensors()
            restore_est()
        loop.step()
    print(f"push, real conditions, sarcos-lower-body: {args.ticks} ticks, "
          f"{len(times['plant.step']) // args.repeat} states x {args.repeat} calls each")
    print(f"{'part':42s} {'median':>8s} {'p99':>8s} {'max':>8s}   [us thread CPU]")
    for name, ts in times.items():
        t = np.asarray(ts) / 1e3
        print(f"{name:42s} {np.median(t):8.1f} {np.percentile(t, 99):8.1f} {t.max():8.1f}")


if __name__ == "__main__":
    main()
