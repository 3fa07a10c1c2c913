"""Soak run: long simulated standing with random pushes inside the envelope and random faults.

Run: ``hidyn soak [--sim-time 3600] [--seed 0] [--segment 60] [--workers 2] [--json] [--out FILE]``
(or ``python -m hidyn.tools.soak``). The segments are independent (each has its own random
generator, from the seed and its index), so ``--workers N`` runs them in N processes with the
same falls, faults and pushes; only the cycle times change when processes share cores.

The run is a sequence of segments (default 60 s each) of the ``table2-balance`` stack on the
Sarcos lower body under real conditions (noise, IMU-integration estimation, hydraulic lag,
1-tick delay, CAD model error). Each segment draws its own faults
(:func:`hidyn.sim.faults.random_faults`): the plant's masses x U(0.9, 1.1) (MASS_RANGE), sometimes
2 extra ticks of delay, and at random times
sensor dropouts (frozen or NaN), F/T spikes, IMU bias steps and a saturated joint; and pelvis
pushes of 2-8 N s (over 0.1 s) in random horizontal directions every 3-6 s. A fall ends the
segment early (and is counted); the next one starts standing.

Reported: falls, ticks with a non-finite command, commands beyond the torque limits and
commands at a limit (the controller clips what goes beyond, so both are counted), deadline
misses (controller cycles over 1 ms of wall time), cascades cut by the time budget, the max
cycle time, the controller's modes, and the simulated/wall time ratio.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from hidyn.experiments.argtypes import nonnegative_int, positive_float, positive_int
from hidyn.experiments.wiring import apply_faults
from hidyn.hqp import LevelStatus
from hidyn.sim.faults import (  # noqa: F401 -- MASS_RANGE, SATURABLE: re-exported names
    MASS_RANGE,
    SATURABLE,
    random_faults,
    saturable_joints,
)

#: push impulse range [N s], duration [s] and interval between pushes [s]
PUSH_RANGE_NS = (2.0, 8.0)
PUSH_DURATION_S = 0.1
PUSH_INTERVAL_S = (3.0, 6.0)


@dataclass
class SoakReport:
    """Figures of a soak run."""

    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    seed: int = 0
    segments: int = 0
    falls: int = 0
    fall_reasons: list[str] = field(default_factory=list)
    pushes: int = 0
    faults: int = 0
    nan_commands: int = 0
    torque_limit_violations: int = 0
    # commands with a torque at its limit: the controller clips what the cascade asked beyond
    # the limits (and says so); the count says how often "0 beyond the limits" was clipping
    clipped_commands: int = 0
    deadline_misses: int = 0  # controller cycles over 1 ms
    budget_cuts: int = 0  # cascades that returned DEADLINE levels
    max_cycle_time_ms: float = 0.0
    p99_cycle_time_ms: float = 0.0
    median_cycle_time_ms: float = 0.0
    # the same from the controller thread's CPU time: what preemption by other processes
    # does not inflate (the wall-time figures above include it on a shared machine)
    max_cycle_cpu_time_ms: float = 0.0
    p99_cycle_cpu_time_ms: float = 0.0
    median_cycle_cpu_time_ms: float = 0.0
    cpu_deadline_misses: int = 0  # cycles over 1 ms of CPU time
    modes: dict[str, int] = field(default_factory=dict)
    guard_substituted_ticks: int = 0
    exceptions: list[str] = field(default_factory=list)
    workers: int = 1
    elapsed_wall_s: float = 0.0  # the whole run, all workers together

    @property
    def realtime_factor(self) -> float:
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else 0.0


@dataclass
class SegmentResult:
    """What one segment measured (picklable, so segments can run in worker processes)."""

    index: int
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    pushes: int = 0
    faults: int = 0
    nan_commands: int = 0
    torque_limit_violations: int = 0
    clipped_commands: int = 0
    budget_cuts: int = 0
    modes: dict[str, int] = field(default_factory=dict)
    guard_substituted_ticks: int = 0
    fall: str = ""
    exception: str = ""
    cycle_times_s: np.ndarray | None = None
    cycle_cpu_times_s: np.ndarray | None = None
    summary: str = ""


def segment_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of segment ``index``: independent of the other segments and of the order
    (or the process) in which segments run."""
    return np.random.default_rng([seed, index])


def run_segment(index: int, seed: int, duration: float,
                time_budget_s: float | None = None) -> SegmentResult:
    """Segment ``index`` of the soak of ``seed``: a fresh standing robot, its faults and pushes."""
    from hidyn.experiments.metrics import detect_fall
    from hidyn.experiments.scenarios import ScenarioOptions, make_loop, push_body

    rng = segment_rng(seed, index)
    result = SegmentResult(index)
    # the paper's Table II as printed (momentum PD, Eq. 17), whose soak figures the docs give
    loop = make_loop(ScenarioOptions(seed=seed * 100_003 + index, balance="paper"),
                     "table2-balance")
    faults = random_faults(rng, duration, [c.frame for c in loop.robot.contacts],
                           saturable=saturable_joints(loop.robot.actuated_joint_names,
                                                      loop.robot.torque_limits))
    installed = apply_faults(loop, faults)
    loop.controller.time_budget_s = time_budget_s
    body = push_body(loop, "pelvis")
    pushes: list[tuple[float, float, float]] = []  # (start [s], impulse [N s], direction [deg])
    t = float(rng.uniform(1.0, 3.0))
    while t < duration - 0.2:
        impulse, angle = float(rng.uniform(*PUSH_RANGE_NS)), float(rng.uniform(0, 2 * np.pi))
        force = impulse / PUSH_DURATION_S * np.array([np.cos(angle), np.sin(angle), 0.0])
        loop.plant.apply_push(body, force, start=t, duration=PUSH_DURATION_S)
        pushes.append((t, impulse, float(np.degrees(angle))))
        t += float(rng.uniform(*PUSH_INTERVAL_S))
    cuts = [0]

    def count_cuts(lp, _t) -> None:
        out = lp.last_output
        if out is not None and out.solution is not None and any(
                lv.status is LevelStatus.DEADLINE for lv in out.solution.levels):
            cuts[0] += 1

    loop.on_tick.append(count_cuts)
    reason = ""
    try:
        reason = loop.run(duration, stop=detect_fall)
    except Exception as e:  # noqa: BLE001 - a soak reports whatever escapes, it must not die
        result.exception = f"segment {index}: {type(e).__name__}: {e}"
    a = loop.log.arrays()
    tau = a["tau_des"]
    limits = np.asarray(loop.robot.torque_limits)
    finite = np.isfinite(tau).all(axis=1) if tau.size else np.zeros(0, bool)
    end = float(a["t"].size * loop.dt)
    result.sim_time_s = end
    result.wall_time_s = loop.wall_time
    result.pushes = sum(1 for start, _, _ in pushes if start < end)
    result.faults = len(faults.describe())
    result.nan_commands = int(np.count_nonzero(~finite))
    if tau.size:
        result.torque_limit_violations = int(np.count_nonzero(
            (np.abs(np.where(np.isfinite(tau), tau, 0.0)) > limits + 1e-6).any(axis=1)))
        result.clipped_commands = int(np.count_nonzero(
            (np.abs(np.where(np.isfinite(tau), tau, 0.0)) >= limits * (1 - 1e-9)).any(axis=1)))
    result.cycle_times_s = np.asarray(a["step_time"], dtype=float)
    result.cycle_cpu_times_s = np.asarray(a["step_cpu_time"], dtype=float)
    result.budget_cuts = cuts[0]
    for mode in set(loop.log.mode):
        result.modes[str(mode)] = loop.log.mode.count(mode)
    if installed.guard is not None:
        result.guard_substituted_ticks = installed.guard.substituted_ticks
    fault_text = "; ".join(faults.describe())
    if reason:
        before = [p for p in pushes if p[0] <= end]
        last = (f"; last push {before[-1][1]:.1f} N s towards {before[-1][2]:.0f} deg at "
                f"{before[-1][0]:.2f} s" if before else "; no push yet")
        result.fall = f"segment {index} at {end:.2f} s: {reason}{last} (faults: {fault_text})"
    result.summary = (f"segment {index}: {end:.1f} s, {result.pushes} pushes, "
                      f"{'FELL: ' + reason if reason else 'stood'}; faults: {fault_text}")
    return result


def _add(report: SoakReport, r: SegmentResult) -> None:
    report.segments += 1
    report.sim_time_s += r.sim_time_s
    report.wall_time_s += r.wall_time_s
    report.pushes += r.pushes
    report.faults += r.faults
    report.nan_commands += r.nan_commands
    report.torque_limit_violations += r.torque_limit_violations
    report.clipped_commands += r.clipped_commands
    report.budget_cuts += r.budget_cuts
    if r.cycle_times_s is not None and r.cycle_times_s.size:
        report.max_cycle_time_ms = max(report.max_cycle_time_ms, float(r.cycle_times_s.max() * 1e3))
        report.deadline_misses += int(np.count_nonzero(r.cycle_times_s > 1e-3))
    if r.cycle_cpu_times_s is not None and r.cycle_cpu_times_s.size:
        report.max_cycle_cpu_time_ms = max(report.max_cycle_cpu_time_ms,
                                           float(r.cycle_cpu_times_s.max() * 1e3))
        report.cpu_deadline_misses += int(np.count_nonzero(r.cycle_cpu_times_s > 1e-3))
    for mode, n in r.modes.items():
        report.modes[mode] = report.modes.get(mode, 0) + n
    report.guard_substituted_ticks += r.guard_substituted_ticks
    if r.fall:
        report.falls += 1
        report.fall_reasons.append(r.fall)
    if r.exception:
        report.exceptions.append(r.exception)


def _segment_task(args: tuple) -> SegmentResult:
    return run_segment(*args)


def run(sim_time: float = 3600.0, seed: int = 0, segment: float = 60.0,
        time_budget_s: float | None = None, verbose: bool = False, workers: int = 1) -> SoakReport:
    """Soak for ``sim_time`` [s] of planned simulated time in segments of ``segment`` [s].

    The segments are planned up front (``ceil(sim_time / segment)`` of them); a fall ends its
    segment early, so the simulated time reported can be shorter than planned. With
    ``workers > 1`` the segments run in that many processes; the figures do not depend on
    ``workers`` (each segment has its own generator), except the cycle times, which do
    when the processes compete for cores.
    """
    count = max(1, int(np.ceil(sim_time / segment - 1e-9)))
    durations = [max(min(segment, sim_time - k * segment), 1.0) for k in range(count)]
    tasks = [(k, seed, durations[k], time_budget_s) for k in range(count)]
    report = SoakReport(seed=seed, workers=workers)
    results: list[SegmentResult] = []
    start = time.perf_counter()
    if workers <= 1:
        for task in tasks:
            results.append(_segment_task(task))
            if verbose:
                print(results[-1].summary, file=sys.stderr, flush=True)
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor
        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
            for result in pool.map(_segment_task, tasks):
                results.append(result)
                if verbose:
                    print(result.summary, file=sys.stderr, flush=True)
    report.elapsed_wall_s = time.perf_counter() - start
    for result in results:
        _add(report, result)
    all_times = [r.cycle_times_s for r in results if r.cycle_times_s is not None and r.cycle_times_s.size]
    if all_times:
        times_ms = np.concatenate(all_times) * 1e3
        report.median_cycle_time_ms = float(np.median(times_ms))
        report.p99_cycle_time_ms = float(np.percentile(times_ms, 99))
    cpu_times = [r.cycle_cpu_times_s for r in results
                 if r.cycle_cpu_times_s is not None and r.cycle_cpu_times_s.size]
    if cpu_times:
        cpu_ms = np.concatenate(cpu_times) * 1e3
        report.median_cycle_cpu_time_ms = float(np.median(cpu_ms))
        report.p99_cycle_cpu_time_ms = float(np.percentile(cpu_ms, 99))
    return report


def format_report(r: SoakReport) -> str:
    """The human-readable summary printed by ``hidyn soak``."""
    ticks = sum(r.modes.values())
    return "\n".join([
        (f"soak: {r.sim_time_s:.1f} s simulated in {r.wall_time_s:.1f} s wall "
        f"(x{r.realtime_factor:.2f} real time; 1 h simulated takes {3600 / max(r.realtime_factor, 1e-9) / 3600:.2f} h), "
        f"{r.segments} segments, seed {r.seed}, {r.workers} worker(s), {r.elapsed_wall_s:.0f} s elapsed"),
        f"  pushes {r.pushes} ({PUSH_RANGE_NS[0]:g}-{PUSH_RANGE_NS[1]:g} N s at the pelvis), faults {r.faults}",
        f"  falls                    {r.falls}",
        f"  non-finite commands      {r.nan_commands}",
        f"  beyond torque limits     {r.torque_limit_violations}",
        f"  at a limit (clipped)     {r.clipped_commands}",
        (f"  deadline misses (>1 ms)  {r.deadline_misses} of {ticks} cycles "
        f"({100 * r.deadline_misses / max(ticks, 1):.2f} %)"),
        f"  cut by the time budget   {r.budget_cuts}",
        (f"  cycle time [ms]          median {r.median_cycle_time_ms:.3f}  p99 {r.p99_cycle_time_ms:.3f}"
        f"  max {r.max_cycle_time_ms:.3f} (wall)"),
        (f"  cycle CPU time [ms]      median {r.median_cycle_cpu_time_ms:.3f}  p99 {r.p99_cycle_cpu_time_ms:.3f}"
        f"  max {r.max_cycle_cpu_time_ms:.3f}; over 1 ms: {r.cpu_deadline_misses}"),
        f"  modes                    {dict(sorted(r.modes.items()))}",
        f"  guard substitutions      {r.guard_substituted_ticks}",
        f"  exceptions               {len(r.exceptions)}",
    ] + [f"  fall: {reason}" for reason in r.fall_reasons] + [f"  exception: {e}" for e in r.exceptions])


def main(argv: list[str] | None = None) -> int:
    """``hidyn soak``: returns 0 when nothing fell, went non-finite, or escaped; else 1."""
    parser = argparse.ArgumentParser(prog="hidyn soak", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sim-time", type=positive_float, default=3600.0, help="simulated time [s] (default 3600)")
    parser.add_argument("--seed", type=nonnegative_int, default=0)
    parser.add_argument("--segment", type=positive_float, default=60.0, help="segment length [s] (default 60)")
    parser.add_argument("--time-budget-ms", type=positive_float, default=None,
                        help="per-cycle budget of the cascade [ms] (default: none)")
    parser.add_argument("--workers", type=positive_int, default=1,
                        help="segments run in this many processes (default 1; the figures do not "
                             "depend on it, the cycle times do)")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    parser.add_argument("--out", default=None, help="also write the figures as JSON to this file")
    parser.add_argument("--verbose", action="store_true", help="one line per segment on stderr")
    args = parser.parse_args(argv)
    if args.sim_time <= 0 or args.segment < 1.0:
        parser.error("--sim-time must be > 0 and --segment >= 1")
    if args.workers < 1:
        parser.error("--workers must be >= 1")
    budget = None if args.time_budget_ms is None else args.time_budget_ms * 1e-3
    report = run(args.sim_time, args.seed, args.segment, budget, args.verbose, args.workers)
    figures = json.dumps({**asdict(report), "realtime_factor": report.realtime_factor}, indent=2)
    if args.out:
        from pathlib import Path

        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(figures + "\n")
    if args.json:
        print(figures)
    else:
        print(format_report(report))
    bad = report.falls or report.nan_commands or report.torque_limit_violations or report.exceptions
    return 1 if bad else 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
