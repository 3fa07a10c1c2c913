"""``hidyn stack show`` and ``hidyn stack solve``: a stack in the paper's table form, one tick as JSON.

Examples::

    hidyn stack show table3-tracking --robot sarcos-lower-body
    hidyn stack show table4-single-support --robot sarcos-lower-body --contacts left_foot \\
        --swing right_foot
    hidyn stack solve table1-stepping --robot sarcos-full --formulation full --json tick.json

``stack solve`` runs one :meth:`~hidyn.controller.controller.Controller.step` at the robot's
standing reference posture (``q = robot.reference_q``, ``v = 0``, both soles flat) and writes
everything needed to check the answer independently of hidyn: how to rebuild the very same
Pinocchio model (``model_path``: the robot's :attr:`~hidyn.model.robots.Robot.source`, with the
locked joints and their positions), ``q``, ``v``, ``qdd``, ``tau`` in Pinocchio's conventions and
the contact wrenches, LOCAL_WORLD_ALIGNED at their frames, so that Eq. 1
``M qdd + h = S^T tau + sum_c J_c^T lambda_c`` can be evaluated with Pinocchio alone.
"""

from __future__ import annotations

import argparse
import inspect
import json
import math
import time
from typing import Any

import numpy as np

from hidyn.controller.controller import Controller, ControlOutput
from hidyn.controller.paper_stacks import STACKS, build_stack
from hidyn.errors import ConfigurationError
from hidyn.model.robots import Robot, available_robots, load_robot

__all__ = ["add_stack_parser", "run_stack_command", "show_stack", "solve_tick"]


def add_stack_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``stack show`` and ``stack solve`` on the ``hidyn`` command's subparsers."""
    stack = subparsers.add_parser(
        "stack", help="show a task stack in the paper's table form, or solve one tick",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    actions = stack.add_subparsers(dest="stack_command", metavar="{show,solve}")
    actions.required = True

    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument("stack", choices=list(STACKS), help="a named stack (Tables I-IV)")
        p.add_argument("--robot", required=True, metavar="ROBOT",
                       help=f"robot name ({', '.join(available_robots())}) or robot JSON file")
        p.add_argument("--formulation", choices=["reduced", "full"], default="reduced",
                       help="reduced (Sect. II-C, default) or full (Eq. 12 kept)")
        p.add_argument("--contacts", default=None, metavar="C1,C2",
                       help="active contacts, comma separated (default: all of the robot's)")
        p.add_argument("--swing", default=None, metavar="CONTACT",
                       help="add the swing-foot task of this contact (table1/table4 stacks)")

    show = actions.add_parser("show", help="print the stack as in the paper's Tables I-IV")
    common(show)
    solve = actions.add_parser("solve", help="one control tick at the standing reference posture")
    common(solve)
    solve.add_argument("--json", metavar="FILE", default=None, help="write the tick to FILE")
    solve.add_argument("--backend", default="daqp", help="QP back-end of the cascade")
    return stack


def run_stack_command(args: argparse.Namespace) -> int:
    """Run ``stack show`` / ``stack solve``; returns the exit code (1: the tick was not "ok").

    Raises:
        HidynError: unknown robot, contact or stack option (``hidyn`` prints it, exit code 2).
    """
    if args.stack_command == "show":
        print(show_stack(args.stack, args.robot, args.formulation,
                         _contacts_arg(args.contacts), args.swing))
        return 0
    if args.stack_command == "solve":
        record = solve_tick(args.stack, args.robot, args.formulation,
                            _contacts_arg(args.contacts), args.swing, backend=args.backend)
        print(summary(record))
        if args.json:
            with open(args.json, "w") as fh:
                json.dump(record, fh, indent=2, allow_nan=False)
            print(f"wrote {args.json}")
        return 0 if record["mode"] == "ok" else 1
    raise ConfigurationError(f"unknown stack command {args.stack_command!r} (show, solve)")


# ------------------------------------------------------------------------------ the work
def _contacts_arg(text: str | None) -> tuple[str, ...] | None:
    if text is None:
        return None
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if not names:
        raise ConfigurationError("--contacts needs at least one contact name")
    return names


def _controller(stack_name: str, robot: Robot, formulation: str,
                contacts: tuple[str, ...] | None, swing: str | None,
                backend: str = "daqp") -> Controller:
    options: dict[str, Any] = {}
    if swing is not None:
        if "swing" not in inspect.signature(STACKS[stack_name]).parameters:
            raise ConfigurationError(f"stack {stack_name!r} has no swing-foot task (--swing)")
        options["swing"] = swing
    stack = build_stack(stack_name, robot, **options)
    return Controller(robot, stack, formulation=formulation,  # type: ignore[arg-type]
                      backend=backend, active_contacts=contacts)


def show_stack(stack_name: str, robot_name: str, formulation: str = "reduced",
               contacts: tuple[str, ...] | None = None, swing: str | None = None) -> str:
    """The stack's rows per task at the robot's reference posture, in the paper's table form."""
    robot = load_robot(robot_name)
    controller = _controller(stack_name, robot, formulation, contacts, swing)
    controller.state.update(np.asarray(robot.reference_q), np.zeros(robot.model.nv))
    header = f"robot {robot.name} (na = {robot.na}, {robot.total_mass:.2f} kg), reference posture"
    return header + "\n" + controller.stack.table(controller.state, controller.layout)


def _floats(x: Any) -> Any:
    """Arrays to lists; non-finite floats to None (strict JSON)."""
    if isinstance(x, np.ndarray):
        return [_floats(v) for v in x.tolist()]
    if isinstance(x, dict):
        return {str(k): _floats(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_floats(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def solve_tick(stack_name: str, robot_name: str, formulation: str = "reduced",
               contacts: tuple[str, ...] | None = None, swing: str | None = None,
               backend: str = "daqp") -> dict[str, Any]:
    """One tick at ``q = robot.reference_q``, ``v = 0``, as a JSON-ready dict (see module doc).

    Keys: ``robot``, ``stack``, ``formulation``, ``model_path`` (``robot.source``: kind, URDF
    path or generated name and ``parameters``, ``package_dirs``, ``locked_joints`` {name: [rad]},
    ``added_frames``, ``root_joint``), ``locked_joints`` (repeated for convenience), ``q``, ``v``,
    ``qdd``, ``tau``, ``contacts`` ([{frame, contact, wrench [fx, fy, fz, mx, my, mz]}],
    LOCAL_WORLD_ALIGNED at the frame [N, N m]), ``cop`` ({contact: [x, y]} in the sole frame
    [m]), ``levels`` ([{name, status, cost, rank}]), ``timings`` (model, tasks, solve, total of
    the tick [s], and ``setup`` for loading the robot and building the controller), ``mode``,
    ``message``, ``mass`` [kg], ``gravity`` [m/s^2].
    """
    t0 = time.perf_counter()
    robot = load_robot(robot_name)
    controller = _controller(stack_name, robot, formulation, contacts, swing, backend)
    setup = time.perf_counter() - t0
    q = np.array(robot.reference_q)
    v = np.zeros(robot.model.nv)
    out: ControlOutput = controller.step(q, v)
    frames = {c.name: c.frame for c in robot.contacts}
    source = dict(robot.source)
    source["root_joint"] = "free_flyer"
    levels = [] if out.solution is None else [
        {"name": lv.name, "status": lv.status.value, "cost": lv.cost, "rank": lv.rank}
        for lv in out.solution.levels]
    record = {
        "robot": robot.name,
        "stack": stack_name,
        "formulation": formulation,
        "backend": backend,
        "model_path": source,
        "locked_joints": dict(robot.source.get("locked_joints", {})),
        "mass": robot.total_mass,
        "gravity": np.asarray(robot.model.gravity.linear),
        "mode": out.mode,
        "message": out.message,
        "q": q,
        "v": v,
        "qdd": out.qdd,
        "tau": out.tau,
        "active_contacts": list(controller.active_contacts),
        "contacts": [{"frame": frames[c], "contact": c, "wrench": w}
                     for c, w in out.wrenches.items()],
        "cop": out.cop,
        "levels": levels,
        "timings": {**out.timings, "setup": setup},
    }
    return _floats(record)


def summary(record: dict[str, Any]) -> str:
    """A few human lines about a :func:`solve_tick` record."""
    lines = [f"{record['stack']} on {record['robot']} ({record['formulation']} formulation): "
             f"mode {record['mode']}" + (f" - {record['message']}" if record["message"] else "")]
    weight = record["mass"] * -record["gravity"][2]
    if record["contacts"]:
        fz = sum(c["wrench"][2] for c in record["contacts"])
        lines.append(f"  total normal force {fz:.3f} N (m g = {weight:.3f} N)")
    for c in record["contacts"]:
        cop = record["cop"].get(c["contact"])
        cop_text = "-" if cop is None or None in cop else f"({cop[0]:+.4f}, {cop[1]:+.4f}) m"
        lines.append(f"  {c['contact']:<12} f = ({c['wrench'][0]:+8.2f}, {c['wrench'][1]:+8.2f}, "
                     f"{c['wrench'][2]:+8.2f}) N   CoP {cop_text}")
    tau = record["tau"]
    lines.append(f"  max |tau| {max(abs(t) for t in tau):.2f} N m over {len(tau)} joints")
    for k, lv in enumerate(record["levels"], start=1):
        lines.append(f"  {k}. {lv['name']:<60} {lv['status']:<22} cost {lv['cost']:.3e} "
                     f"rank {lv['rank']}")
    t = record["timings"]
    lines.append("  tick " + ", ".join(f"{k} {t[k] * 1e3:.3f} ms"
                                       for k in ("model", "tasks", "solve", "total") if k in t))
    return "\n".join(lines)
