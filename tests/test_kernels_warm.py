"""No compilation inside the control loop: every compiled kernel is loaded at construction
(Controller, RobotState, HierarchicalSolver) for the very array types the loop passes."""

from __future__ import annotations

import numba
import numpy as np

import hidyn.hqp.kernels as hqp_kernels
import hidyn.model.state as state_module
import hidyn.tasks.kernels as task_kernels
from hidyn.controller.controller import Controller
from hidyn.controller.stacks import build_stack
from hidyn.model.robots import load_robot
from hidyn.tools.bench_controller import state_sequence


def compiled_signatures() -> dict[str, int]:
    out = {}
    for module in (hqp_kernels, task_kernels, state_module):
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
    before = compiled_signatures()
    sequence = state_sequence(robot, 120)
    qps = 0
    for controller in controllers:
        task = controller.stack.task("momentum" if "momentum" in controller.stack else "com")
        for t, q, v, com_des in sequence:
            task.com_des = com_des
            out = controller.step(q, v, t)
            qps += out.solution.qp_solves
        controller.set_active_contacts((robot.contacts[0].name,))  # a new plan and solver
        for t, q, v, _ in sequence[:10]:
            controller.step(q, v, t)
    assert qps > 0  # the QP path ran too
    assert compiled_signatures() == before
    assert all(np.isfinite(c.setup_time_s) for c in controllers)
