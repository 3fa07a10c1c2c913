"""``hidyn sim-server`` and ``hidyn control``: a simulated robot driver in its own process and
the controller against it at 1 kHz wall clock, over shared memory on one host."""

from __future__ import annotations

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
from hidyn.errors import ConfigurationError
from hidyn.experiments.argtypes import renamed

DEFAULT_ENDPOINT = "shm://hidyn"


def add_robot_parsers(subparsers) -> None:
    """Register ``sim-server`` and ``control`` on an argparse subparsers object."""
    s = subparsers.add_parser(
        "sim-server", help="a simulated robot driver (MuJoCo in real time at 1 kHz)",
        description="Run the robot stand-in until stopped (Ctrl-C): MuJoCo stepped at 1 kHz wall "
                    "clock, sensor readings published and the newest torque command applied over "
                    "shared memory; no fresh command for --watchdog-ms -> joint damping.")
    s.add_argument("--robot", default="sarcos-lower-body")
    s.add_argument("--conditions", default="real", choices=["real", "ideal"])
    s.add_argument("--scenario", default="stand", choices=["stand", "push"],
                   help="disturbances: none, or the push of `hidyn run push` 1 s after the start")
    s.add_argument("--impulse", type=float, help="push impulse [N s] (default 8)")
    s.add_argument("--direction", type=float, help="push direction [deg] (default 0, forward)")
    s.add_argument("--endpoint", default=DEFAULT_ENDPOINT,
                   help="shm://NAME (this host) or zenoh://KEY[?listen=tcp/0.0.0.0:7447] "
                        "(default %(default)s)")
    s.add_argument("--watchdog-ms", type=float, default=20.0)
    s.add_argument("--damping", type=float, default=40.0, help="watchdog damping [N m s/rad]")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--duration", type=float, help="stop after this wall time [s] (default: never)")
    s.add_argument("--viewer", action="store_true", help="MuJoCo's passive viewer (needs a display)")
    _add_realtime_options(s)
    c = subparsers.add_parser(
        "control", help="the controller against a robot driver at 1 kHz wall clock",
        description="Run the controller against the driver at --endpoint (e.g. `hidyn sim-server`) "
                    "at 1 kHz wall clock for --duration s; writes DIR/metrics.json and DIR/log.npz.")
    c.add_argument("--robot", default="sarcos-lower-body",
                   help="robot name (must match the server's; default sarcos-lower-body)")
    c.add_argument("--stack", default="table2-balance",
                   help="hidyn's stack: table1-stepping, table2-balance (default), "
                        "table3-tracking or table4-single-support")
    c.add_argument("--controller", default="hidyn", choices=["hidyn", "baseline"],
                   help="hidyn (default) or baseline (ID + force optimisation [8])")
    c.add_argument("--balance", default=DEFAULT_BALANCE, choices=list(BALANCE_LAWS),
                   type=renamed("--balance", DEPRECATED_BALANCE),
                   help="hidyn's momentum feedback in the balance stacks, as 'hidyn run "
                        "--balance': lqr (the designed LQR, the default, as for hidyn run), "
                        "paper (the paper's PD, Eq. 17; ~0.75x the LQR's tick) or dcm "
                        "(capture-point feedback)")
    c.add_argument("--cop-region", default=DEFAULT_COP_REGION, choices=list(COP_REGIONS),
                   type=renamed("--cop-region", DEPRECATED_COP_REGION),
                   help="where lqr and dcm keep the demanded CoP, as 'hidyn run --cop-region': "
                        "octagon (default) or box")
    c.add_argument("--conditions", default="real", choices=["real", "ideal"],
                   help="the estimator's conditions (must match the server's sensors)")
    c.add_argument("--endpoint", default=DEFAULT_ENDPOINT,
                   help="shm://NAME or zenoh://KEY[?connect=tcp/HOST:7447] (default %(default)s)")
    c.add_argument("--duration", type=float, required=True, help="wall time [s]")
    c.add_argument("--out", required=True, help="output directory")
    c.add_argument("--timeout", type=float, default=30.0, help="wait for the driver [s]")
    c.add_argument("--time-budget-ms", type=float, default=0.8,
                   help="hidyn's per-tick budget [ms] (Controller.time_budget_s): levels not "
                        "started when it runs out are skipped and the command satisfies those "
                        "solved (mode degraded); 0: none (default %(default)s)")
    c.add_argument("--rerun", metavar="FILE.rrd", help="also write a rerun recording")
    c.add_argument("--rerun-every", type=int, default=10,
                   help="record one control tick in N (logging costs time in the loop)")
    _add_realtime_options(c)


def _add_realtime_options(p) -> None:
    p.add_argument("--cpu", type=int, help="pin the process to this CPU (e.g. 0 for the "
                   "server, 1 for the controller on a 2-core machine)")
    p.add_argument("--rt-priority", type=int, metavar="P",
                   help="run under SCHED_FIFO at priority P (1-99; needs root or CAP_SYS_NICE; "
                        "takes the CPU from every normal process when it wants it)")
    p.add_argument("--spin-us", type=float, default=200.0, metavar="US",
                   help="spin the last US microseconds of each wait for the next tick instead "
                        "of sleeping (default 200; the period, e.g. 1000, never sleeps: the "
                        "CPU stays awake, which on a virtual machine or a CPU with deep idle "
                        "states shortens the compute and the late ticks, for a busy core)")


def _spin_ns(args) -> int:
    """``--spin-us`` as whole nanoseconds, checked."""
    if not (args.spin_us >= 0 and np.isfinite(args.spin_us)):
        raise ConfigurationError(f"--spin-us must be a finite number >= 0, got {args.spin_us}")
    return round(args.spin_us * 1e3)


def _conditions(name: str, seed: int = 0):
    from hidyn.sim import Conditions

    return Conditions.ideal() if name == "ideal" else Conditions.real(seed=seed)


def sim_server_command(args) -> int:
    """Execute ``hidyn sim-server``; returns the exit code."""
    from hidyn.model.robots import load_robot
    from hidyn.sim.sim_server import ServerConfig, SimServer, server_pushes

    spin_ns = _spin_ns(args)
    robot = load_robot(args.robot)
    pushes = server_pushes(args.scenario, robot.total_mass, args.impulse, args.direction)
    config = ServerConfig(endpoint=args.endpoint, watchdog_ms=args.watchdog_ms,
                          damping=args.damping, pushes=pushes, cpu=args.cpu,
                          rt_priority=args.rt_priority, spin_ns=spin_ns)
    server = SimServer(robot, _conditions(args.conditions, args.seed), config)
    viewer = None
    if args.viewer:
        try:
            viewer = open_viewer(server.plant)
        except ConfigurationError:
            server.end.close()
            raise
        server.on_tick = lambda srv: viewer.sync() if srv.tick % 33 == 0 else None
    print(f"sim-server: {robot.name} ({args.conditions}, scenario {args.scenario}) at "
          f"{args.endpoint}, 1 kHz, watchdog {args.watchdog_ms:g} ms; Ctrl-C to stop", flush=True)
    try:
        counters = server.serve(args.duration, handle_signals=True)
    finally:
        if viewer is not None:
            viewer.close()
    print("sim-server stopped: " + ", ".join(f"{k} {v}" for k, v in counters.items()), flush=True)
    print("sim-server tick [ms] (median / p99 / max): " + "; ".join(
        f"{name} {st['median']:.3f} / {st['p99']:.3f} / {st['max']:.3f}"
        for name, st in server.timing_stats().items() if st), flush=True)
    print(f"sim-server real-time setup: {getattr(server, 'realtime', {})}; garbage collections "
          f"in the loop: {server.gc_collections}", flush=True)
    return 0


def open_viewer(plant):
    """MuJoCo's passive viewer on a plant (``sync()`` it to redraw).

    Raises:
        ConfigurationError: no display (set DISPLAY, or run without --viewer).
    """
    import os

    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise ConfigurationError("--viewer needs a display (DISPLAY or WAYLAND_DISPLAY is unset)")
    import mujoco.viewer

    try:
        return mujoco.viewer.launch_passive(plant.model, plant.data)
    except Exception as e:  # GLFW without a usable display
        raise ConfigurationError(f"cannot open the MuJoCo viewer: {e}") from e


def attach_viewer(loop, every: int = 33):
    """Show a :class:`~hidyn.experiments.loop.ClosedLoop` in MuJoCo's passive viewer, redrawn
    every ``every`` ticks (``hidyn run --viewer``); the window closes with the process.

    Raises:
        ConfigurationError: no display.
    """
    viewer = open_viewer(loop.plant)

    def hook(lp, _t: float) -> None:
        if lp.tick % every == 0 and viewer.is_running():
            viewer.sync()

    loop.on_tick.append(hook)
    return viewer


def _stats_ms(x: np.ndarray) -> dict:
    x = np.asarray(x, dtype=float)
    if not x.size:
        return {"median": None, "p99": None, "max": None}
    return {"median": float(np.median(x) / 1e6), "p99": float(np.percentile(x, 99) / 1e6),
            "max": float(x.max() / 1e6)}


class _RemoteLoop:
    """What :func:`hidyn.experiments.metrics.compute_metrics` reads of a loop, from a remote run."""

    def __init__(self, robot, log, dt, wall_time, slip: dict[str, float]) -> None:
        self.robot, self.log, self.dt, self.wall_time = robot, log, dt, wall_time
        self.plant = self
        self._slip = slip

    def foot_slip(self) -> dict[str, float]:
        return self._slip

    def warnings(self) -> list[str]:
        return []


def remote_metrics(report, robot, dt: float) -> dict:
    """metrics.json of a wall-clock run: the runner's counters and timings, the driver's
    counters, and the balance metrics of ``hidyn run`` computed from the driver's truth."""
    from hidyn.experiments.metrics import compute_metrics

    c = report.counters
    period = report.period_ns.astype(float)
    jitter = np.abs(period - dt * 1e9)
    wake = report.timeline["wake"] if report.timeline else np.zeros(0, dtype=np.int64)
    wake = wake[wake > 0].astype(float)
    wake_jitter = np.abs(np.diff(wake) - dt * 1e9)
    a = report.log.arrays()
    fell, reason = False, ""
    h = a["base_height"]
    h = h[np.isfinite(h)] if h.size else h
    if h.size and h.min() < 0.7 * h[0]:
        fell, reason = True, f"pelvis height {h.min():.3f} m < 70 % of {h[0]:.3f} m"
    elif report.min_base_up < np.cos(np.pi / 4):  # as hidyn run's detect_fall
        tilt = np.degrees(np.arccos(np.clip(report.min_base_up, -1.0, 1.0)))
        fell, reason = True, f"pelvis tilted by {tilt:.0f} degrees"
    slip = {}
    truth = getattr(report, "last_truth", None)
    if truth is not None:
        slip = {c.frame: float(s) for c, s in zip(robot.contacts, truth.slip)}
    pushes = np.flatnonzero(np.linalg.norm(a["push_force"], axis=1) > 0) if a["t"].size else []
    disturbance_end = float(a["t"][pushes[-1]]) if len(pushes) else None
    balance = compute_metrics(_RemoteLoop(robot, report.log, dt, report.wall_time, slip), fell,
                              reason, disturbance_end=disturbance_end)
    balance.pop("mujoco_warnings", None)
    balance.pop("realtime_factor", None)
    out = {
        "fell": fell, "fall_reason": reason,
        "ticks": c["ticks"], "control_ticks": c["control_ticks"], "overruns": c["overruns"],
        "overrun_fraction": c["overruns"] / max(c["ticks"], 1),
        "late_commands_at_driver": int(report.driver.get("late_commands", 0)),
        "period_jitter_p99_ms": float(np.percentile(jitter, 99) / 1e6) if jitter.size else None,
        "period_jitter_ms": _stats_ms(jitter),
        "period_ms": _stats_ms(period),
        "wake_jitter_ms": _stats_ms(wake_jitter),
        # the link's own time (both directions); the operating system's part beside it
        "round_trip_p99_ms": _stats_ms(report.round_trip_ns)["p99"],
        "round_trip_ms": _stats_ms(report.round_trip_ns),
        "link_sample_ms": _stats_ms(report.link_sample_ns),
        "link_command_ms": _stats_ms(report.link_command_ns),
        "wake_latency_p99_ms": _stats_ms(report.wake_latency_ns)["p99"],
        "wake_latency_ms": _stats_ms(report.wake_latency_ns),
        "receive_wait_ms": _stats_ms(report.receive_wait_ns),
        "read_age_ms": _stats_ms(report.read_age_ns),
        "compute_ms": _stats_ms(report.compute_ns),
        "sample_to_command_ms": _stats_ms(report.sample_to_command_ns),
        "slack_to_apply_point_ms": _stats_ms(report.slack_ns),
        "tick_busy_ms": _stats_ms(report.tick_busy_ns),
        "stale_readings": c["stale_readings"],
        "watchdog_trips": int(report.driver.get("watchdog_trips", 0)),
        "gc_collections": c.get("gc_collections", 0),
        "gc_max_ms": report.gc_max_ns / 1e6,
        "realtime_setup": report.realtime,
        "counters": c, "driver": report.driver, "events": report.events,
        "wall_time_s": report.wall_time,
    }
    for key, value in balance.items():
        out.setdefault(key, value)
    return out


def control_command(args) -> int:
    """Execute ``hidyn control``; returns the exit code."""
    from hidyn.experiments.loop import ControlSide
    from hidyn.experiments.realtime import RunnerConfig, WallClockRunner
    from hidyn.model.robots import load_robot
    from hidyn.sim.links import connect
    from hidyn.sim.shm import Layout, TruthTap

    if not args.time_budget_ms >= 0:
        raise ConfigurationError(
            f"--time-budget-ms must be >= 0 (0: no budget), got {args.time_budget_ms}")
    spin_ns = _spin_ns(args)

    robot = load_robot(args.robot)
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    nj = robot.model.nq - 7
    layout = Layout(nj=nj, na=robot.na, nc=len(robot.contacts))
    io = connect(args.endpoint, robot.name, tuple(c.frame for c in robot.contacts), layout,
                 timeout_s=args.timeout)
    recorder = None
    try:
        options = None  # the paper's PD: the stacks' default
        if args.balance != "paper":
            from hidyn.controller.balance import BalanceDesign
            from hidyn.controller.paper_stacks import StackGains

            # as ScenarioOptions.stack_options (hidyn run)
            options = {"gains": StackGains.for_robot(robot, balance=args.balance, balance_design=(
                BalanceDesign(cop_region=args.cop_region)))}
        control = ControlSide(robot, _conditions(args.conditions), controller=args.controller,
                              stack=args.stack, imu_in_base=io.imu_in_base,
                              stack_options=options)
        if args.controller == "hidyn" and args.time_budget_ms > 0:
            control.controller.time_budget_s = args.time_budget_ms * 1e-3
        grid = io.grid  # None over zenoh: the runner follows the samples
        period = grid[1] if grid is not None else round(io.info["period_ns"])
        config = RunnerConfig(duration=args.duration, period_ms=period / 1e6, cpu=args.cpu,
                              rt_priority=args.rt_priority, spin_ns=spin_ns)
        if args.rerun:
            from hidyn.experiments.recording import RerunRecorder

            recorder = RerunRecorder(args.rerun, robot, every=args.rerun_every)
        runner = WallClockRunner(control, io, config, truth=TruthTap(io), grid=grid,
                                 recorder=recorder)
        who = args.controller + (f", --balance {args.balance}" if args.controller == "hidyn"
                                 else "")
        print(f"control: {robot.name} with {who} ({args.stack}) at {args.endpoint}, "
              f"{1e9 / period:.0f} Hz for {args.duration:g} s", flush=True)
        report = runner.run()
        report.last_truth = getattr(runner, "last_truth", None)
        delays = getattr(io, "delays_ns", None)  # zenoh: arrival - the driver's stamp
        if delays is not None:
            delays = delays[:min(io.samples_received, delays.size)]
    finally:
        io.close()
        if recorder is not None:
            recorder.close()
    metrics = remote_metrics(report, robot, period / 1e9)
    metrics["spin_us"] = spin_ns / 1e3
    metrics["time_budget_ms"] = (args.time_budget_ms if args.controller == "hidyn"
                                 and args.time_budget_ms > 0 else None)
    if delays is not None:  # meaningful when both ends share the host's clock
        metrics["sample_delay_same_host_ms"] = _stats_ms(delays)
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2, default=float))
    np.savez_compressed(out_dir / "log.npz", **report.log.arrays(),
                        period_ns=report.period_ns, round_trip_ns=report.round_trip_ns,
                        wake_latency_ns=report.wake_latency_ns,
                        **{f"timeline_{k}": v for k, v in report.timeline.items()})
    written = ["metrics.json", "log.npz"]
    if args.rerun:
        written.append(args.rerun)
    status = f"FELL ({metrics['fall_reason']})" if metrics["fell"] else "stood"
    def ms(key: str) -> str:
        st = metrics[key]
        return "-" if st["median"] is None else f"{st['median']:.3f} / {st['p99']:.3f}"

    jitter = metrics["period_jitter_p99_ms"]
    print(f"{status}; ticks {metrics['ticks']}, overruns {metrics['overruns']} (driver: "
          f"{metrics['late_commands_at_driver']} late commands), stale "
          f"{metrics['stale_readings']}, watchdog trips {metrics['watchdog_trips']}, jitter p99 "
          f"{'-' if jitter is None else f'{jitter:.3f}'} ms; median / p99 [ms]: round trip "
          f"(the link's own) {ms('round_trip_ms')}, the OS's wake-up latency "
          f"{ms('wake_latency_ms')}, sample waiting for the read {ms('receive_wait_ms')}, "
          f"compute {ms('compute_ms')}, sample -> command {ms('sample_to_command_ms')}, slack "
          f"to the apply point {ms('slack_to_apply_point_ms')}")
    if (metrics["overrun_fraction"] > 0.01
            and not isinstance(metrics["realtime_setup"].get("rt_priority"), int)):
        print("hint: a loaded machine wakes normal processes late; run both ends with --cpu N "
              "--rt-priority 50 (see the documentation, 'Robot drivers')")
    print(f"wrote {', '.join(written)} to {out_dir}/")
    return 0
