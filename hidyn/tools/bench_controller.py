"""Benchmark of the full control cycle, :meth:`Controller.step` (state in, torques out, Pinocchio
included), for the paper's stacks in the reduced and the full formulation, in the same run.

Run: ``hidyn bench controller [--ticks N] [--json out.json]``.

Configurations: Tables II, III and IV on ``sarcos-lower-body`` (14 DoF) and Table I on
``sarcos-full`` (25 DoF), as in Sect. IV-A of the paper. The state sequence is the standing
reference posture with small sinusoidal joint motions (0.02 rad, 0.5-1.3 Hz) and base
velocities, and the CoM target moves as in the tracking experiment (0.3 Hz, 0.02 m forward,
0.03 m up), ticks at 1 kHz. Prints median, p99 and max per tick [ms], the split into
model / tasks / solve from :attr:`ControlOutput.timings`, and the full/reduced ratio per table
(the paper reports about 40% less time with the reduction in the worst case, Fig. 3).

Then the stepping case (``--no-stepping`` leaves it out): the control tick while the robot
recovers from a push by stepping, per phase of the step, in closed loop in MuJoCo
(:mod:`hidyn.tools.bench_stepping`).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import pinocchio as pin

from hidyn.controller.controller import Controller
from hidyn.controller.paper_stacks import build_stack
from hidyn.model.robots import Robot, load_robot
from hidyn.tools.machine import format_machine_header, machine_header
from hidyn.tools.timing import TimingStats

CONFIGURATIONS = (
    ("table2-balance", "sarcos-lower-body"),
    ("table3-tracking", "sarcos-lower-body"),
    ("table4-single-support", "sarcos-lower-body"),
    ("table1-stepping", "sarcos-full"),
)
FORMULATIONS = ("reduced", "full")
DT = 1e-3  # [s] control period
WARMUP = 20


def state_sequence(robot: Robot, ticks: int, seed: int = 0):
    """(t, q, v, com_des) per tick: slow sinusoids around the reference posture (kept inside
    the joints' position limits)."""
    rng = np.random.default_rng(seed)
    model = robot.model
    na = robot.na
    q_ref = np.array(robot.reference_q, dtype=float)
    amp = np.r_[np.full(3, 0.002), np.full(3, 0.01), np.full(na, 0.02)]  # [m], [rad]
    # joints whose reference sits on a position limit (Talos' grippers) oscillate next to it,
    # not beyond: a state past a limit is not one a controller meets on a robot
    lower, upper = model.lowerPositionLimit[7:], model.upperPositionLimit[7:]
    margin = amp[6:] + 1e-3
    inside = upper - lower > 2 * margin
    q_ref[7:] = np.where(inside, np.clip(q_ref[7:], lower + margin, upper - margin), q_ref[7:])
    freq = rng.uniform(0.5, 1.3, model.nv)  # [Hz]
    phase = rng.uniform(0, 2 * np.pi, model.nv)
    com0 = pin.centerOfMass(model, model.createData(), q_ref).copy()
    out = []
    for k in range(ticks):
        t = k * DT
        w = 2 * np.pi * freq
        dq = amp * np.sin(w * t + phase)
        q = pin.integrate(model, q_ref, dq)
        v = amp * w * np.cos(w * t + phase)  # approximate tangent velocity (small motions)
        s = np.sin(2 * np.pi * 0.3 * t)
        com_des = com0 + np.array([0.02 * s, 0.0, 0.03 * s])
        out.append((t, q, v, com_des))
    return out


def _com_task(controller: Controller):
    stack = controller.stack
    for name in ("com", "momentum"):
        if name in stack:
            return stack.task(name)
    return None


def bench_one(stack_name: str, robot: Robot, formulation: str, sequence) -> dict:
    """Time Controller.step over the sequence; returns the statistics and the modes seen."""
    controller = Controller(robot, build_stack(stack_name, robot), formulation=formulation)  # type: ignore[arg-type]
    task = _com_task(controller)
    totals, cpu, parts = [], [], {"model": [], "tasks": [], "solve": []}
    modes: dict[str, int] = {}
    qp_solves = 0
    clock, cpu_clock = time.perf_counter, time.thread_time
    for k, (t, q, v, com_des) in enumerate(sequence):
        if task is not None:
            task.com_des = com_des
        c0 = cpu_clock()
        t0 = clock()
        out = controller.step(q, v, t)
        elapsed = clock() - t0
        cpu_elapsed = cpu_clock() - c0
        if k < WARMUP:
            continue
        totals.append(elapsed)
        cpu.append(cpu_elapsed)
        modes[out.mode] = modes.get(out.mode, 0) + 1
        for key, series in parts.items():
            series.append(out.timings.get(key, np.nan))
        if out.solution is not None:
            qp_solves += out.solution.qp_solves
    n = max(1, len(totals))
    label = f"{stack_name} {robot.name} {formulation}"
    stats = TimingStats.from_samples(label, totals)
    cpu_stats = TimingStats.from_samples(label + " (thread CPU)", cpu)
    split = {key: TimingStats.from_samples(key, [x for x in vals if np.isfinite(x)] or [np.nan])
             for key, vals in parts.items()}
    return {"stack": stack_name, "robot": robot.name, "formulation": formulation,
            "n": controller.layout.n, "total": stats, "cpu": cpu_stats, "split": split,
            "modes": modes, "setup_s": controller.setup_time_s,
            "qp_solves_per_tick": qp_solves / n}


def run(ticks: int = 2000, seed: int = 0) -> list[dict]:
    """Every configuration, reduced and full, on the same state sequence per robot."""
    robots: dict[str, Robot] = {}
    sequences = {}
    results = []
    for stack_name, robot_name in CONFIGURATIONS:
        if robot_name not in robots:
            robots[robot_name] = load_robot(robot_name)
            sequences[robot_name] = state_sequence(robots[robot_name], ticks + WARMUP, seed)
        for formulation in FORMULATIONS:
            results.append(bench_one(stack_name, robots[robot_name], formulation,
                                     sequences[robot_name]))
    return results


def _ms(x: float) -> str:
    return f"{x * 1e3:8.3f}"


def report(results: list[dict]) -> str:
    lines = [("[ms] per tick (wall; cpu = thread CPU time, which preemption on a shared machine "
              "does not inflate); model / tasks / solve are medians of ControlOutput.timings; "
              "n = QP variables"),
             (f"{'configuration':<50} {'n':>3} {'median':>8} {'p99':>8} {'max':>8} "
              f"{'cpu med':>8} {'cpu p99':>8} {'cpu max':>8}   "
              f"{'model':>7} {'tasks':>7} {'solve':>7}  QPs/tick  modes")]
    for r in results:
        s, c, sp = r["total"], r["cpu"], r["split"]
        lines.append(
            f"{r['stack'] + ' ' + r['robot'] + ' ' + r['formulation']:<50} {r['n']:>3} "
            f"{_ms(s.median)} {_ms(s.p99)} {_ms(s.max)} {_ms(c.median)} {_ms(c.p99)} "
            f"{_ms(c.max)}   {_ms(sp['model'].median)[1:]} "
            f"{_ms(sp['tasks'].median)[1:]} {_ms(sp['solve'].median)[1:]}  "
            f"{r['qp_solves_per_tick']:8.2f}  "
            + ", ".join(f"{m} {c}" for m, c in sorted(r["modes"].items())))
    lines.append("")
    lines.append("full / reduced ratio      median     p99     max")
    for stack_name, robot_name in CONFIGURATIONS:
        red = next(r for r in results if r["stack"] == stack_name and r["formulation"] == "reduced")
        full = next(r for r in results if r["stack"] == stack_name and r["formulation"] == "full")
        a, b = full["total"], red["total"]
        lines.append(f"{stack_name:<24} {a.median / b.median:7.2f} {a.p99 / b.p99:7.2f} "
                     f"{a.max / b.max:7.2f}")
    return "\n".join(lines)


def as_json(results: list[dict]) -> dict:
    out: dict = {"machine": machine_header(), "configurations": []}
    for r in results:
        out["configurations"].append({
            "stack": r["stack"], "robot": r["robot"], "formulation": r["formulation"],
            "variables": r["n"], "total": r["total"].as_dict(), "cpu": r["cpu"].as_dict(),
            "setup_s": r["setup_s"],
            "split": {k: v.as_dict() for k, v in r["split"].items()},
            "modes": r["modes"], "qp_solves_per_tick": r["qp_solves_per_tick"]})
    ratios = {}
    for stack_name, _ in CONFIGURATIONS:
        red = next(r for r in results if r["stack"] == stack_name and r["formulation"] == "reduced")
        full = next(r for r in results if r["stack"] == stack_name and r["formulation"] == "full")
        ratios[stack_name] = {k: getattr(full["total"], k) / getattr(red["total"], k)
                              for k in ("median", "p99", "max")}
    out["full_over_reduced"] = ratios
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="hidyn bench controller", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ticks", type=int, default=2000, help="timed ticks per configuration")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", help="also write the figures to this file")
    parser.add_argument("--no-stepping", action="store_true",
                        help="leave out the stepping case (a push recovered by a step, in MuJoCo)")
    args = parser.parse_args(argv)
    if args.ticks < 1:
        parser.error("--ticks must be >= 1")
    results = run(args.ticks, args.seed)
    print(format_machine_header())
    print(f"Controller.step, {args.ticks} ticks per configuration after {WARMUP} warm-up ticks, "
          f"backend daqp")
    print(report(results))
    figures = as_json(results)
    if not args.no_stepping:
        from hidyn.tools import bench_stepping

        stepping = bench_stepping.run(seed=args.seed)
        print()
        print(bench_stepping.report(stepping))
        figures["stepping"] = bench_stepping.as_json(stepping)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(figures, fh, indent=2)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
