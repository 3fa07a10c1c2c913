"""Probe the balance envelope of a designed momentum feedback in chosen directions.

A bisection on the push impulse per direction, one episode at a time (the envelope sweep's
episodes, :func:`hidyn.studies.sweep.run_episode`, judged the same way), with fields of the
LQR's :class:`~hidyn.controller.balance.BalanceDesign` replaced: for quick, targeted runs
before a full ``hidyn sweep envelope``. It prints every episode and one ``RESULT`` line per
direction (the largest survived impulse and the smallest fallen one)::

    python benchmarks/balance_probe.py --controller hidyn-lqr-octagon-split --directions 45,135 \\
        --min-impulse 20 --max-impulse 34 --resolution 1.8 --design corner_cut=2.0

``--scan`` runs every impulse from ``--min-impulse`` plus one ``--resolution`` to
``--max-impulse`` instead (for survival that is not monotone in the impulse) and reports the
largest survived, the first fallen and the pattern (``+`` survived, ``-`` fell).

``--trace J`` runs one episode of ``J`` N s in the first direction instead and prints, every
``--every`` ticks from the push on, the true CoM (relative to the first sole) and its
velocity, the estimated velocity, the centroidal angular momentum, the CoP the designed
demand asks for (relative to the first sole), each sole's normal force, true CoP (sole frame)
and tilt [deg], then ("planned") each sole's normal force and CoP in the controller's plan::

    python benchmarks/balance_probe.py --controller hidyn-lqr-octagon-split --directions 45 \\
        --trace 26

``--gains`` likewise replaces fields of the designed controllers'
:class:`~hidyn.controller.paper_stacks.StackGains` (e.g. ``contact_damping=10``).
``--design`` replaces fields of the design the controller key gives (the double-support one;
on one sole :attr:`BalanceDesign.single_support` still applies on top).

``--conditions real|ideal`` (double support) starts from the envelope sweep's real conditions
(:func:`hidyn.studies.sweep.make_loop`'s) or from ``Conditions.ideal()``; ``--without A,B``
removes components of the real ones, one at a time or together (:data:`WITHOUT`)::

    python benchmarks/balance_probe.py --directions 45,90,135 --without estimator

Nothing is stored.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import time

from hidyn.studies.sweep import CONTROLLERS, DEFAULT_CONTROLLER


def _overrides(text: str) -> dict:
    """``"a=1,b=(1, 2)"`` -> ``{"a": 1, "b": (1, 2)}`` (commas inside brackets kept)."""
    items, depth, start = [], 0, 0
    for k, ch in enumerate(text + ","):
        depth += (ch in "([{") - (ch in ")]}")
        if ch == "," and depth == 0:
            items.append(text[start:k])
            start = k + 1
    out = {}
    for item in filter(None, (s.strip() for s in items)):
        key, _, value = item.partition("=")
        try:
            out[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            out[key] = value
    return out


def _patch_design(overrides: dict) -> None:
    """Make the stacks build the designed momentum task with ``overrides``."""
    import hidyn.controller.paper_stacks as stacks

    build = stacks._momentum

    def momentum(gains, mode="kinematic", robot=None):
        if gains.balance != "paper":
            gains = dataclasses.replace(gains, balance_design=dataclasses.replace(
                gains.balance_design, **overrides))
        return build(gains, mode, robot)

    stacks._momentum = momentum


def _no_noise(c):
    s = c.sensors
    return dataclasses.replace(c, sensors=dataclasses.replace(
        s, encoders=dataclasses.replace(s.encoders, noisy=False),
        imu=dataclasses.replace(s.imu, noisy=False),
        force_torque=dataclasses.replace(s.force_torque, noisy=False)))


def _true_base(c):
    from hidyn.sim.sensors import MocapConfig

    return dataclasses.replace(
        c, sensors=dataclasses.replace(c.sensors, mocap=MocapConfig(enabled=True)),
        estimator=dataclasses.replace(c.estimator, kind="mocap"))


def _true_joints(c):
    from hidyn.sim.sensors import JointVelocityConfig

    return dataclasses.replace(
        c, sensors=dataclasses.replace(c.sensors, joint_velocity=JointVelocityConfig(
            source="tachometer", cutoff_frequency=0.0)),
        estimator=dataclasses.replace(c.estimator, joint_velocity="sensor"))


def _plant(**fields):
    return lambda c: dataclasses.replace(c, plant=dataclasses.replace(c.plant, **fields))


#: the components ``--without`` removes from the real conditions: what replaces each
WITHOUT = {
    # encoders, IMU and F/T without noise, biases and quantisation (the filters stay)
    "noise": _no_noise,
    # the base pose and twist from motion capture (exact) instead of leg kinematics + IMU
    "base": _true_base,
    # exact joint velocities (MuJoCo's) instead of the joint observer on the encoders
    "joints": _true_joints,
    # both: the estimator's output is the true state (up to encoder noise)
    "estimator": lambda c: _true_joints(_true_base(c)),
    # the desired torque applied as it is (no hydraulic torque loop)
    "actuator": lambda c: _plant(actuator=dataclasses.replace(c.plant.actuator,
                                                              kind="ideal"))(c),
    # no control cycle of delay
    "delay": _plant(control_delay_ticks=0),
    # the plant is the controller's model (no added base mass, joint damping or friction)
    "model": lambda c: _plant(model_error=type(c.plant.model_error)())(c),
    # of the model error, the added base mass only / the joints' damping and friction only
    "mass": lambda c: _plant(model_error=dataclasses.replace(c.plant.model_error,
                                                             base_added_mass=0.0))(c),
    "friction": lambda c: _plant(model_error=dataclasses.replace(
        c.plant.model_error, joint_damping=0.0, joint_friction=0.0))(c),
}


def _patch_conditions(name: str, without: list[str]) -> None:
    """Make the double-support episodes run under ``name`` conditions less ``without``."""
    from hidyn.sim import Conditions
    from hidyn.studies import sweep

    real = sweep._conditions

    def conditions(episode):
        cond = Conditions.ideal() if name == "ideal" else real(episode)
        for component in without:
            cond = WITHOUT[component](cond)
        return cond

    sweep._conditions = conditions


def _patch_gains(overrides: dict) -> None:
    """Make the envelope's designed controllers build their stack with ``overrides`` of
    :class:`~hidyn.controller.paper_stacks.StackGains`."""
    import hidyn.controller.paper_stacks as stacks

    for_robot = stacks.StackGains.for_robot

    def patched(robot, **fields):
        designed = fields.get("balance", "paper") != "paper"
        return for_robot(robot, **({**fields, **overrides} if designed else fields))

    # read by hidyn.studies.sweep.make_loop at each episode of a designed controller
    stacks.StackGains.for_robot = patched  # type: ignore[method-assign]


def _trace_hook(rows: list):
    import numpy as np

    def hook(loop, t: float) -> None:
        state, plant = loop.controller.state, loop.plant
        try:
            task = loop.stack.task("momentum")
        except Exception:  # noqa: BLE001 - a controller without the task
            task = None
        sole0 = plant.sole_pose(loop.robot.contacts[0].frame).translation[:2]
        soles = []
        for contact in loop.robot.contacts:
            w = plant.foot_wrench(contact.frame, local=True)
            cop = [-w[4] / w[2], w[3] / w[2]] if w[2] > 10 else [np.nan, np.nan]
            tilt = np.degrees(np.arccos(min(1.0, plant.sole_pose(contact.frame).rotation[2, 2])))
            soles.append(f"{w[2]:4.0f} N ({cop[0]:+.3f}, {cop[1]:+.3f}) {tilt:4.1f} deg")
        out = loop.last_output
        planned = []
        for contact in loop.robot.contacts:
            w = None if out is None else out.wrenches.get(contact.name)
            cop = None if out is None else out.cop.get(contact.name)
            planned.append("-" if w is None else
                           f"{w[2]:4.0f} N ({cop[0]:+.3f}, {cop[1]:+.3f})")
        demand = getattr(task, "last_cop", None)
        h = state.centroidal_momentum
        text = (f"{t:.3f} com-sole0 {np.round(plant.com()[:2] - sole0, 3)} "
                f"v {np.round(plant.com_velocity()[:2], 3)} "
                f"v_est {np.round(h[:2] / state.mass, 3)} L {np.round(h[3:5], 2)} "
                f"demand-sole0 "
                f"{None if demand is None else np.round(demand - sole0, 3)} "
                f"soles {' | '.join(soles)} planned {' | '.join(planned)}")
        rows.append((t, text))

    return hook


def _trace(args, duration: float) -> None:
    """One episode with its tick log (see the module doc)."""
    from hidyn.studies import sweep

    direction = float(args.directions.split(",")[0])
    rows: list = []
    hook = _trace_hook(rows)
    if args.support == "double":
        make = sweep.make_loop

        def make_loop(episode):
            loop = make(episode)
            loop.on_tick.append(hook)
            return loop

        sweep.make_loop = make_loop
        t0 = sweep.PUSH_START
    else:
        import hidyn.experiments.scenarios.single_support as scenario

        build = scenario.scenario_loop

        def scenario_loop(opts, stack):
            loop = build(opts, stack)
            loop.on_tick.append(hook)
            return loop

        scenario.scenario_loop = scenario_loop
        t0 = 5.0
    row = sweep.run_episode(sweep.Episode(sweep="envelope", controller=args.controller,
                                          support=args.support, direction_deg=direction,
                                          impulse_ns=args.trace, seed=args.seed,
                                          duration=duration).to_dict())
    for k, (t, text) in enumerate(r for r in rows if r[0] >= t0 - 0.05):
        if k % args.every == 0:
            print(text)
    print(f"{direction:g} deg {args.trace:g} N s: "
          f"{'survived' if row['survived'] else 'fell'} ({row['judgement']})")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--controller", default=DEFAULT_CONTROLLER,
                   help=f"a controller key of the sweeps: {', '.join(CONTROLLERS)} "
                        f"(default {DEFAULT_CONTROLLER})")
    p.add_argument("--support", default="double", choices=["double", "single"])
    p.add_argument("--directions", default="45", help="comma-separated [deg]")
    p.add_argument("--min-impulse", type=float, default=0.0, help="taken as survived [N s]")
    p.add_argument("--max-impulse", type=float, default=32.0, help="taken as fallen [N s]")
    p.add_argument("--resolution", type=float, default=1.0, help="stop below this [N s]")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float, help="[s] (default 6 double, 9.5 single)")
    p.add_argument("--design", default="", help="BalanceDesign fields, e.g. corner_cut=2.0")
    p.add_argument("--scan", action="store_true",
                   help="every impulse from min + resolution to max instead of a bisection")
    p.add_argument("--gains", default="",
                   help="StackGains fields of the designed controllers, e.g. contact_damping=10")
    p.add_argument("--trace", type=float, help="one episode of this impulse [N s], its log")
    p.add_argument("--every", type=int, default=20, help="--trace: print every N ticks")
    p.add_argument("--conditions", default="real", choices=["real", "ideal"],
                   help="double support: the envelope's real conditions or Conditions.ideal()")
    p.add_argument("--without", default="",
                   help=f"real components to remove, comma-separated: {', '.join(WITHOUT)}")
    args = p.parse_args()
    without = [w for w in (s.strip() for s in args.without.split(",")) if w]
    unknown = sorted(set(without) - set(WITHOUT))
    if unknown or (without and args.conditions == "ideal"):
        p.error(f"--without takes {', '.join(WITHOUT)} with --conditions real; got {without}")
    if (without or args.conditions != "real") and args.support != "double":
        p.error("--conditions and --without apply to double support only")
    if without or args.conditions != "real":
        _patch_conditions(args.conditions, without)
        print(f"conditions {args.conditions}{' without ' + ', '.join(without) if without else ''}",
              flush=True)
    overrides = _overrides(args.design)
    if overrides:
        from hidyn.controller.balance import BalanceDesign

        BalanceDesign(**overrides)  # fails here on a bad field or value
        _patch_design(overrides)
        print(f"design overrides {overrides}", flush=True)
    gains = _overrides(args.gains)
    if gains:
        from hidyn.controller.paper_stacks import StackGains

        StackGains(**gains)  # fails here on a bad field or value
        _patch_gains(gains)
        print(f"gains overrides {gains}", flush=True)
    from hidyn.studies.sweep import Episode, run_episode

    duration = args.duration or (9.5 if args.support == "single" else 6.0)
    if args.trace is not None:
        _trace(args, duration)
        return
    for direction in (float(d) for d in args.directions.split(",")):
        start = time.perf_counter()

        def survives(impulse: float, direction: float = direction) -> bool:
            row = run_episode(Episode(sweep="envelope", controller=args.controller,
                                      support=args.support, direction_deg=direction,
                                      impulse_ns=impulse, seed=args.seed,
                                      duration=duration).to_dict())
            print(f"  {direction:g} deg {impulse:.2f} N s: "
                  f"{'survived' if row['survived'] else 'fell'} ({row['judgement']}) "
                  f"{row['error']}", flush=True)
            return bool(row["survived"])

        if args.scan:
            steps = round((args.max_impulse - args.min_impulse) / args.resolution)
            grid = [args.min_impulse + k * args.resolution for k in range(1, steps + 1)]
            alive = [survives(impulse) for impulse in grid]
            first_fall = next((i for i, a in zip(grid, alive, strict=True) if not a), None)
            best = max((i for i, a in zip(grid, alive, strict=True) if a),
                       default=args.min_impulse)
            print(f"RESULT {args.controller} {args.support} {direction:g} deg: largest survived "
                  f"{best:.2f} N s, first fall {first_fall} N s, survived "
                  f"{''.join('+' if a else '-' for a in alive)} "
                  f"[{time.perf_counter() - start:.0f} s]", flush=True)
            continue
        lo, hi = args.min_impulse, args.max_impulse
        while hi - lo > args.resolution + 1e-9:
            impulse = 0.5 * (lo + hi)
            lo, hi = (impulse, hi) if survives(impulse) else (lo, impulse)
        print(f"RESULT {args.controller} {args.support} {direction:g} deg: survived {lo:.2f} "
              f"N s, fell {hi:.2f} N s [{time.perf_counter() - start:.0f} s]", flush=True)

if __name__ == "__main__":
    main()
