"""A stack of one's own: three priorities, built with ``Stack.add(task, priority, weight)``.

1. physics: Newton-Euler (Eq. 13), torque limits, rigid contacts (Eq. 2), CoPs in the soles
   and friction pyramids;
2. the centre of mass moved 2 cm to the left (a CoM PD as a force task, Eq. 19) and a posture
   regulariser, weighted 0.1 against it within the level;
3. a regulariser on the contact wrenches.

The controller then runs against the MuJoCo plant under ideal conditions (true state fed
back, ideal actuators) and prints the stack in the paper's table form, the CoM error at the
end and the control modes it reported.

    python examples/custom_stack.py --duration 1.0
"""

from __future__ import annotations

import argparse
from collections import Counter

import numpy as np

from hidyn.controller import Controller, Stack, StackGains
from hidyn.model import load_robot
from hidyn.sim import Conditions, Plant
from hidyn.tasks import (
    CoMTask,
    ContactConstraint,
    CoPConstraint,
    ForceRegularizer,
    FrictionPyramid,
    NewtonEuler,
    PostureTask,
    TorqueLimits,
)


def build(robot) -> Stack:
    """The three-level stack for ``robot``, gains scaled to it from the paper's defaults."""
    gains = StackGains.for_robot(robot)
    soles = {c.name: (c.length, c.width) for c in robot.contacts}
    stack = Stack("custom", "CoM shift with posture and force regularisation")
    stack.add(NewtonEuler(), 1)
    stack.add(TorqueLimits(tau_max=np.asarray(robot.torque_limits)), 1)
    stack.add(ContactConstraint(), 1)
    stack.add(CoPConstraint(soles, margin=gains.cop_margin), 1)
    stack.add(FrictionPyramid(mu=gains.mu), 1)
    stack.add(CoMTask(P=gains.com_P, D=gains.com_D, I=gains.com_I, mode="force"), 2)
    stack.add(PostureTask(np.asarray(robot.reference_q), P=np.asarray(gains.posture_P),
                          D=np.asarray(gains.posture_D)), 2, weight=0.1)
    stack.add(ForceRegularizer(), 3, weight=gains.force_regularizer_weight)
    return stack


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--robot", default="sarcos-lower-body")
    parser.add_argument("--duration", type=float, default=2.0, help="simulated time [s]")
    parser.add_argument("--shift", type=float, default=0.02, help="CoM shift to the left [m]")
    args = parser.parse_args(argv)

    robot = load_robot(args.robot)
    stack = build(robot)
    controller = Controller(robot, stack)  # reduced formulation (Eq. 14), all contacts active
    conditions = Conditions.ideal().for_robot(robot)
    plant = Plant.from_robot(robot, conditions.plant)
    q0 = np.asarray(robot.reference_q, dtype=float)
    plant.reset(q0)

    # the CoM target: where the CoM starts, moved sideways (world y is the robot's left)
    com0 = controller.state.com.copy()  # the reference posture's, computed at construction
    target = com0 + np.array([0.0, args.shift, 0.0])
    stack.task("com").set_target(target)

    modes: Counter[str] = Counter()
    dt = plant.config.control_dt
    for tick in range(round(args.duration / dt)):
        out = controller.step(plant.true_q(), plant.true_v(), tick * dt)
        modes[str(out.mode.value)] += 1
        plant.step(out.tau)

    print(stack.table(controller.state, controller.layout))
    error = np.linalg.norm(controller.state.com - target)
    print(f"\nafter {plant.time:.3f} s: CoM error {1000 * error:.1f} mm "
          f"(target {1000 * args.shift:.0f} mm to the left)")
    print("control modes:", dict(modes))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
