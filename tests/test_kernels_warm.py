"""No compilation inside the control loop: every compiled kernel is loaded at construction
(Controller, RobotState, HierarchicalSolver) for the very array types the loop passes."""

from __future__ import annotations

import numba
import numpy as np

import hidyn.hqp.kernels as hqp_kernels
import hidyn.model.state as state_module
import hidyn.tasks.kernels as task_kernels
from hidyn.controller import balance_kernels
from hidyn.controller.controller import Controller
from hidyn.controller.paper_stacks import StackGains, build_stack
from hidyn.hqp import HierarchicalSolver, Level, LevelStatus
from hidyn.model.robots import load_robot
from hidyn.tools.bench_controller import state_sequence


def compiled_signatures() -> dict[str, int]:
    out = {}
    for module in (hqp_kernels, task_kernels, state_module, balance_kernels):
        for name in dir(module):
            f = getattr(module, name)
            if isinstance(f, numba.core.registry.CPUDispatcher):
                out[f"{module.__name__}.{name}"] = len(f.overloads)
    return out


def test_stepping_compiles_nothing():
    robot = load_robot("sarcos-lower-body")
    controllers = [Controller(robot, build_stack(name, robot), formulation=formulation)
                   for name in ("table2-balance", "table3-tracking")
                   for formulation in ("reduced", "full")]
    # the designed feedbacks too (their law, CoP limits, row scales and LQR gains compiled)
    controllers += [Controller(robot, build_stack("table2-balance", robot,
                                                  StackGains.for_robot(robot, balance=law)))
                    for law in ("lqr", "dcm")]
    qp_solver = HierarchicalSolver(2, pinned_steps=False)  # the QP path, built here too
    top = Level(A=[[1.0, 0.0]], a=[-1.0], name="y0 <= 1")
    low = Level(B=np.eye(2), b=[-3.0, -2.0], name="y = (3, 2)")
    before = compiled_signatures()
    sequence = state_sequence(robot, 120)
    pinned = 0
    for controller in controllers:
        task = controller.stack.task("momentum" if "momentum" in controller.stack else "com")
        for t, q, v, com_des in sequence:
            task.com_des = com_des
            out = controller.step(q, v, t)
            pinned += sum(lv.status is LevelStatus.OPTIMAL_PINNED for lv in out.solution.levels)
        controller.set_active_contacts((robot.contacts[0].name,))  # a new plan and solver
        for t, q, v, _ in sequence[:10]:
            controller.step(q, v, t)
    assert pinned > 0  # the pinned steps ran
    assert qp_solver.solve([top, low]).qp_solves > 0  # and the QP path
    assert compiled_signatures() == before
    assert all(np.isfinite(c.setup_time_s) for c in controllers)
