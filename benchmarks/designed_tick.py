"""The Table II tick with a designed momentum feedback (``balance`` "lqr" / "dcm") against the
paper's PD, in the same run.

    python benchmarks/designed_tick.py [--robot sarcos-lower-body] [--ticks 3000] [--block 250]

One controller per feedback, built once; the same state sequence
(:func:`hidyn.tools.bench_controller.state_sequence`: small sinusoids around the reference
posture, the tracking experiment's CoM target, 1 kHz) in blocks of ``--block`` ticks taken in
turn by each controller (PD, LQR, DCM, PD, ...), after 100 untimed warm-up ticks each. Prints
median, p99 and max of ``Controller.step`` per tick [us] (wall, ``time.perf_counter``) and the
ratio of each median to the PD's. Nothing is stored.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from hidyn.controller.controller import Controller
from hidyn.controller.paper_stacks import StackGains, build_stack
from hidyn.model.robots import load_robot
from hidyn.tools.bench_controller import state_sequence
from hidyn.tools.machine import format_machine_header

FEEDBACKS = ("paper", "lqr", "dcm")
WARMUP = 100


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robot", default="sarcos-lower-body")
    p.add_argument("--ticks", type=int, default=3000, help="timed ticks per feedback")
    p.add_argument("--block", type=int, default=250, help="ticks per turn")
    args = p.parse_args()
    robot = load_robot(args.robot)
    sequence = state_sequence(robot, WARMUP + args.ticks)
    controllers = {}
    for law in FEEDBACKS:
        gains = StackGains.for_robot(robot, balance=law)
        ctrl = Controller(robot, build_stack("table2-balance", robot, gains))
        task = ctrl.stack.task("momentum")
        for t, q, v, com_des in sequence[:WARMUP]:
            task.com_des = com_des
            ctrl.step(q, v, t)
        controllers[law] = (ctrl, task)
    samples: dict[str, list[float]] = {law: [] for law in FEEDBACKS}
    clock = time.perf_counter
    for start in range(WARMUP, len(sequence), args.block):
        for law in FEEDBACKS:
            ctrl, task = controllers[law]
            for t, q, v, com_des in sequence[start:start + args.block]:
                task.com_des = com_des
                t0 = clock()
                ctrl.step(q, v, t)
                samples[law].append(clock() - t0)
    base = float(np.median(samples["paper"]))
    print(format_machine_header())
    print(f"Table II on {robot.name}, Controller.step per tick [us], {args.ticks} ticks each")
    print(f"{'feedback':10s} {'median':>8s} {'p99':>8s} {'max':>8s} {'median / paper':>12s}")
    for law in FEEDBACKS:
        x = np.asarray(samples[law]) * 1e6
        print(f"{law:10s} {np.median(x):8.1f} {np.percentile(x, 99):8.1f} {x.max():8.1f} "
              f"{np.median(x) / (base * 1e6):12.2f}")


if __name__ == "__main__":
    main()
