"""``hidyn run SCENARIO``: one experiment, its metrics.json and its plots."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

from hidyn.controller.balance import (
    BALANCE_LAWS,
    COP_REGIONS,
    DEFAULT_BALANCE,
    DEFAULT_COP_REGION,
    DEPRECATED_BALANCE,
    DEPRECATED_COP_REGION,
)
from hidyn.controller.paper_stacks import BALANCE_STACKS
from hidyn.experiments.argtypes import (
    finite_float,
    nonnegative_float,
    nonnegative_int,
    positive_float,
    renamed,
)
from hidyn.experiments.parallel import ParallelOptions
from hidyn.experiments.registry import SCENARIOS, run_scenario
from hidyn.experiments.scenarios import ScenarioOptions
from hidyn.experiments.scheduling import DEFAULT_RT_PRIORITY


def add_run_parser(subparsers) -> None:
    """Register ``hidyn run`` on an argparse subparsers object."""
    p = subparsers.add_parser(
        "run", help="run a paper experiment in MuJoCo (hidyn run --list)",
        description="Run one of the paper's experiments (Sect. IV) in MuJoCo; writes "
                    "DIR/metrics.json, DIR/log.npz and the plots.")
    p.add_argument("scenario", nargs="?", help="scenario name (see --list)")
    p.add_argument("--list", action="store_true", help="list the scenarios and exit")
    p.add_argument("--robot", default="sarcos-lower-body",
                   help="robot name (hidyn robots; default sarcos-lower-body)")
    p.add_argument("--controller", default="hidyn", choices=["hidyn", "baseline"],
                   help="hidyn (the hierarchical stacks, default) or baseline (ID + force "
                        "optimisation [8])")
    p.add_argument("--conditions", default="real", choices=["real", "ideal"],
                   help="real (sensor noise, delay, actuators, model error; default) or ideal")
    p.add_argument("--balance", default=DEFAULT_BALANCE, choices=list(BALANCE_LAWS),
                   type=renamed("--balance", DEPRECATED_BALANCE),
                   help="hidyn's momentum feedback in the balance stacks (Tables II, IV; not "
                        "track, stepping): lqr (the designed LQR, default), dcm (capture-point "
                        "feedback) or paper (the paper's PD, Eq. 17; 'pd' before)")
    p.add_argument("--cop-region", default=DEFAULT_COP_REGION, choices=list(COP_REGIONS),
                   type=renamed("--cop-region", DEPRECATED_COP_REGION),
                   help="where the lqr and dcm laws keep the demanded CoP: octagon (the support "
                        "box with its corners cut, default; 'diamond' before) or box; the sweeps "
                        "name the pair hidyn-BALANCE-REGION, e.g. hidyn-lqr-octagon")
    p.add_argument("--recovery", default="none", choices=["none", "step"],
                   help="what hidyn does when the feet cannot hold a push: none (default: the "
                        "feet stay) or step (experimental: the controller steps, re-planning "
                        "where and when from the measured capture point; one step recovers "
                        "some pushes beyond the fixed-support bound to either side of forward, "
                        "elsewhere the robot still falls)")
    p.add_argument("--estimator", default="leg_imu", choices=["imu_integration", "leg_imu"],
                   help="base estimator under real conditions (imu_integration: the paper's; "
                        "leg_imu: leg kinematics + IMU, the default)")
    p.add_argument("--formulation", default="reduced", choices=["reduced", "full"],
                   help="reduced (the floating-base rows of the dynamics, default) or full")
    p.add_argument("--seed", type=nonnegative_int, default=0, help="sensor-noise seed (default 0)")
    p.add_argument("--duration", type=positive_float,
                   help="simulated time [s] (default: the scenario's, see --list)")
    p.add_argument("--impulse", type=finite_float,
                   help="push impulse [N s] (default: the scenario's, 8 for push)")
    p.add_argument("--direction", type=finite_float,
                   help="push direction [deg], 0 = forward, 90 = left (default 0)")
    p.add_argument("--point", help="push point: pelvis (default), left_hip, right_hip, left_knee, "
                   "right_knee (found by their role in the kinematic tree) or a body of the robot")
    p.add_argument("--variant", help="scenario variant (track: 0.3hz|0.25hz; board: sagittal|lateral[:AMPLITUDE_DEG[:RATE_DEG_S]]; "
                        "platform: told|blind|blind-pd|compliant)")
    p.add_argument("--faults", default="", help="comma-separated faults from t = 1 s: dropout, "
                   "dropout-nan, ft-spike, imu-bias, saturation, delay, mass+10, mass-10, random")
    p.add_argument("--video", action="store_true", help="also render DIR/video.mp4 (offscreen)")
    p.add_argument("--rerun", metavar="FILE.rrd", help="also write a rerun recording")
    p.add_argument("--viewer", action="store_true", help="MuJoCo's interactive viewer (needs a display)")
    p.add_argument("--processes", choices=["1", "2", "auto"], default="auto",
                   help="2: the plant and the controller of each tick in two processes at once "
                        "(the same results bit for bit; serial, with the reason in metrics.json, "
                        "where that cannot be exact, e.g. --conditions ideal); auto (default): "
                        "2 when two CPUs are idle, else 1 (two processes on busy cores are "
                        "slower than one)")
    p.add_argument("--rt-priority", type=_rt_priority, default="auto", metavar="auto|none|P",
                   help="run the loop under SCHED_FIFO at priority P (1-99; needs root or "
                        "CAP_SYS_NICE, else the normal scheduler with the reason printed), as a "
                        "robot's control loop runs; auto (default): FIFO at priority "
                        f"{DEFAULT_RT_PRIORITY} when two processes are asked for (--processes 2, or auto "
                        "found two idle CPUs), else the normal scheduler (a FIFO loop takes its "
                        "CPU from every normal process); none: the normal scheduler")
    defaults = ParallelOptions()
    p.add_argument("--spin-us", type=nonnegative_float, default=defaults.spin_us, metavar="US",
                   help="with two processes: how long [us] a side waiting for the other spins "
                        "before it sleeps (0: sleep at once, which leaves the CPU to other "
                        "processes but wakes tens of us late; default %(default)g)")
    p.add_argument("--pin", choices=["on", "off"], default=_on_off(defaults.pin),
                   help="with two processes: pin them to two different CPUs (on) or let the "
                        "kernel migrate them (off); default %(default)s")
    p.add_argument("--prefault", choices=["on", "off"], default=_on_off(defaults.prefault),
                   help="with two processes: copy the pages shared after the fork before tick 0 "
                        "(on) or on first write during the run (off); default %(default)s")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument("--out", default="out/run", help="output directory (default out/run)")


def balance_preset(opts: ScenarioOptions) -> str:
    """What the run's momentum feedback is, in words: the paper's preset or the design."""
    if opts.balance == "paper":
        return "--balance paper: the paper's momentum PD, Eq. 17"
    default = (opts.balance, opts.cop_region) == (DEFAULT_BALANCE, DEFAULT_COP_REGION)
    return (f"--balance {opts.balance} --cop-region {opts.cop_region}"
            + (": the default; --balance paper for the paper's PD" if default else ""))


def _on_off(value: bool) -> str:
    return "on" if value else "off"


def parallel_options(args) -> ParallelOptions:
    """The two-process loop's options from ``hidyn run``'s flags (the rest: the defaults)."""
    return ParallelOptions(spin_us=args.spin_us, pin=args.pin == "on",
                           prefault=args.prefault == "on")


def _rt_priority(text: str) -> int | str | None:
    if text in ("auto", "none"):
        return None if text == "none" else text
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not auto, none or an integer") from None
    if not 1 <= value <= 99:
        raise argparse.ArgumentTypeError(f"{text!r} is not in 1-99")
    return value


def _auto_processes() -> tuple[int, str]:
    from hidyn.experiments.parallel import auto_processes

    return auto_processes()


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return x


def run_command(args) -> int:
    """Execute ``hidyn run`` from parsed arguments; returns the exit code."""
    if args.list or not args.scenario:
        for s in SCENARIOS.values():
            print(f"{s.name:<16} {s.description} [stack {s.stack}, {s.default_duration:g} s]")
        return 0
    processes, chosen = (int(args.processes), "") if args.processes != "auto" else \
        _auto_processes()
    rt_priority = args.rt_priority
    if rt_priority == "auto":
        rt_priority = DEFAULT_RT_PRIORITY if processes == 2 else None
    opts = ScenarioOptions(robot=args.robot, controller=args.controller, conditions=args.conditions,
                           estimator=args.estimator, seed=args.seed, duration=args.duration,
                           impulse=args.impulse, direction=args.direction, point=args.point,
                           formulation=args.formulation, variant=args.variant,
                           record_video=args.video, faults=args.faults, rerun=args.rerun,
                           viewer=args.viewer, processes=processes,
                           balance=args.balance, cop_region=args.cop_region,
                           rt_priority=rt_priority, parallel=parallel_options(args),
                           recovery=args.recovery)
    out = Path(args.out)
    from hidyn.experiments.kernel_cache import compile_apart, uncached_kernels

    if processes == 2 and uncached_kernels():  # the fork would copy the compiler's memory
        print("compiling hidyn's kernels once for this machine, in a separate process "
              "(about a minute)")
        compile_apart(args.scenario, opts)
    result = run_scenario(args.scenario, opts)  # bad options raise before anything is written
    out.mkdir(parents=True, exist_ok=True)
    if result.loop.recorder is not None:
        result.loop.recorder.close()
    metrics = _jsonable(result.metrics)
    # the law run (a scenario's variant may pick one); none where the stack has no balance law
    takes_balance = opts.controller == "hidyn" and SCENARIOS[args.scenario].stack in BALANCE_STACKS
    metrics["balance"] = result.options.balance if takes_balance else None
    metrics["cop_region"] = (result.options.cop_region
                             if takes_balance and result.options.balance != "paper" else None)
    metrics["conditions_detail"] = result.loop.conditions.to_dict()
    metrics["processes"] = result.loop.processes_used
    metrics["processes_choice"] = chosen or f"--processes {args.processes}"
    metrics["parallel_fallback"] = result.loop.parallel_fallback
    metrics["scheduler"] = result.loop.scheduler_used
    metrics["parallel_options"] = dataclasses.asdict(result.loop.parallel_options)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    from hidyn.experiments.plots import extra_arrays

    np.savez_compressed(out / "log.npz", **result.loop.log.arrays(), **extra_arrays(result))
    written = ["metrics.json", "log.npz"] + ([args.rerun] if args.rerun else [])
    if not args.no_plots:
        from hidyn.experiments.plots import plot_result

        written += [p.name for p in plot_result(result, out)]
    if args.video:
        import warnings

        from hidyn.experiments.video import MISSING_VIDEO_EXTRA, render_video

        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="an MP4 needs")
            video = render_video(result, out / "video.mp4")
        written.append(video.name)
        if video.suffix != ".mp4":
            print(f"note: {MISSING_VIDEO_EXTRA}")
    m = result.metrics
    if m["fell"]:
        status = f"FELL at t = {m['fall_time_s']:.2f} s ({m['fall_reason']})"
    elif m.get("survived") is False:  # scenarios judged by the rest rule (push)
        status = f"NOT BACK AT REST ({m['judgement']})"
    else:
        status = "stood" + (f", degraded: {'; '.join(m['health'])}" if m.get("health") else "")
    who = opts.controller + (f" ({balance_preset(result.options)})" if takes_balance else "")
    print(f"{args.scenario} on {m['robot']} with {who} under {opts.conditions} conditions: {status}")
    for repair in result.loop.robot.source.get("inertia_repairs", []):
        print(f"  inertia repaired (inertia_fix hidyn): {repair['link']}: {repair['kind']}")
    if m.get("judgement"):
        print(f"  {'judgement':<24} {m['judgement']}")
    if m.get("capture_bound_ns"):
        share = m["impulse_ns"] / m["capture_bound_ns"]
        print(f"  {'impulse_ns':<24} {m['impulse_ns']:.4g} ({share:.2f} of the capture-point "
              f"bound {m['capture_bound_ns']:.4g} N s)")
    for key in ("max_com_deviation_m", "recovery_time_s", "min_true_cop_margin_m",
                "min_measured_cop_margin_m", "max_foot_slip_m", "cop_prediction_error_m",
                "com_rmse_m", "max_torque_jump_nm", "torque_jump_floor_nm", "deadline_misses",
                "realtime_factor"):
        if m.get(key) is not None:
            value = m[key]
            print(f"  {key:<24} {value:.4g}" if isinstance(value, float) else f"  {key:<24} {value}")
    for i, step in enumerate(m.get("steps") or []):
        print(f"  {'step ' + str(i + 1):<24} {_step_line(step)}")
    if result.loop.parallel_fallback:
        print(f"  processes                1 ({result.loop.parallel_fallback})")
    elif chosen:
        print(f"  processes                {result.loop.processes_used} ({chosen})")
    schedulers = sorted(set(result.loop.scheduler_used.values()))
    if schedulers:
        print(f"  scheduler                {'; '.join(schedulers)}")
    print(f"  solve_ms                 median {m['solve_ms']['median']:.3f}  p99 {m['solve_ms']['p99']:.3f}  max {m['solve_ms']['max']:.3f}")
    step = m["torque_step_nm"]
    print(f"  torque_step_nm           median {step['median']:.3g}  p99 {step['p99']:.3g}  max {step['max']:.3g}  (tick to tick, worst joint)")
    saturated = m["torque_saturation"]["joints"]
    if saturated:
        print(f"  torque_saturation        {100 * m['torque_saturation']['fraction']:.2g} % of ticks: "
              + ", ".join(f"{j} from {v['first_s']:.2f} s" for j, v in list(saturated.items())[:6]))
    print(f"wrote {', '.join(written)} to {out}/")
    return 0


def _step_line(step: dict) -> str:
    """One step of ``metrics.json``'s ``steps`` as a summary line."""

    def at(key: str) -> str:
        return "-" if step.get(key) is None else f"{step[key]:.3f} s"

    def nm(key: str) -> str:
        return "-" if step.get(key) is None else f"{step[key]:.3g}"

    where = step.get("position_m")
    landed = "" if where is None else f" at ({where[0]:.3f}, {where[1]:.3f}) m"
    slip = step.get("stance_slip_m")
    return (f"{step['foot']} lifted {at('t_lift_s')}, landed {at('t_touch_s')}{landed}; "
            f"torque jump {nm('torque_jump_liftoff_nm')} / {nm('torque_jump_touchdown_nm')} N m "
            f"(lift-off / touch-down); stance slip "
            + ("-" if slip is None else f"{1e3 * slip:.1f} mm"))
