"""``hidyn stack show`` / ``hidyn stack solve``: the table output, and the JSON of one tick checked
the way a user would, by rebuilding the model from the JSON alone with Pinocchio."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pinocchio as pin
import pytest

from hidyn.controller.paper_stacks import STACKS
from hidyn.errors import ConfigurationError, HidynError
from hidyn.model.robots import load_robot
from hidyn.tools.stack_cli import add_stack_parser, run_stack_command

ROBOTS = ["sarcos-lower-body", "sarcos-full", "talos", "talos-legs", "g1"]


def run(argv):
    parser = argparse.ArgumentParser(prog="hidyn")
    add_stack_parser(parser.add_subparsers(dest="command"))
    return run_stack_command(parser.parse_args(argv))


def test_show_prints_the_tasks_and_row_counts(capsys):
    assert run(["stack", "show", "table3-tracking", "--robot", "sarcos-lower-body"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    for task in ("newton_euler", "torque_limits", "contact_constraint", "cop_constraint",
                 "friction_pyramid", "joint_acceleration_limits", "com", "posture",
                 "force_regularizer"):
        assert any(task in line for line in lines), task

    def row(task):
        line = next(ln for ln in lines if f" {task} (" in ln)
        fields = line.split()
        if fields[0].isdigit() and len(fields) > 4:  # priority column shown on this line
            fields = fields[1:]
        return int(fields[0]), int(fields[1])

    assert row("newton_euler") == (6, 0)
    assert row("torque_limits") == (0, 28)
    assert row("contact_constraint") == (12, 0)
    assert row("joint_acceleration_limits") == (0, 28)
    assert row("com") == (3, 0)
    assert row("posture") == (20, 0)
    assert "DoFs: 14" in out and "reduced formulation" in out


def test_show_single_support_with_swing_and_full_formulation(capsys):
    assert run(["stack", "show", "table4-single-support", "--robot", "sarcos-lower-body",
                "--formulation", "full", "--contacts", "left_foot", "--swing", "right_foot"]) == 0
    out = capsys.readouterr().out
    assert "swing_foot" in out and "full formulation" in out and "contacts: left_foot" in out
    line = next(ln for ln in out.splitlines() if "full_dynamics" in ln)
    assert line.split()[1] == "14"  # Eq. 12 rows in the full formulation


def test_bad_options_raise_hidyn_errors():
    with pytest.raises(HidynError, match="Unknown robot"):
        run(["stack", "show", "table2-balance", "--robot", "no-such-robot"])
    with pytest.raises(ConfigurationError, match="unknown contacts"):
        run(["stack", "show", "table2-balance", "--robot", "sarcos-lower-body",
             "--contacts", "left_hand"])
    with pytest.raises(ConfigurationError, match="no swing-foot task"):
        run(["stack", "show", "table2-balance", "--robot", "sarcos-lower-body",
             "--swing", "right_foot"])
    with pytest.raises(SystemExit):
        run(["stack", "show", "table9", "--robot", "sarcos-lower-body"])


# ------------------------------------------------------------------ independent Eq. 1 check
def rebuild_model(record):
    """The Pinocchio model described by the JSON, built without hidyn's loader where possible."""
    src = record["model_path"]
    assert src["root_joint"] == "free_flyer"
    if src["kind"] == "generated":
        from hidyn.model.sarcos import SarcosParameters

        params = {k: tuple(v) if isinstance(v, list) else v for k, v in src["parameters"].items()}
        return load_robot(src["model_path"], parameters=SarcosParameters(**params)).model
    full = pin.buildModelFromUrdf(src["model_path"], pin.JointModelFreeFlyer())
    locked = record["locked_joints"]
    assert locked == src["locked_joints"]
    if locked:
        q = pin.neutral(full)
        for name, value in locked.items():
            q[full.idx_qs[full.getJointId(name)]] = value
        model = pin.buildReducedModel(full, [full.getJointId(n) for n in locked], q)
    else:
        model = full
    for frame in src["added_frames"]:
        parent = model.getFrameId(frame["parent_frame"])
        pf = model.frames[parent]
        placement = pin.SE3(pin.rpy.rpyToMatrix(np.array(frame["rpy"])), np.array(frame["xyz"]))
        model.addFrame(pin.Frame(frame["name"], pf.parentJoint, parent, pf.placement * placement,
                                 pin.FrameType.OP_FRAME))
    return model


def check_eq1(record):
    model = rebuild_model(record)
    data = model.createData()
    q, v = np.array(record["q"]), np.array(record["v"])
    qdd, tau = np.array(record["qdd"]), np.array(record["tau"])
    assert q.shape == (model.nq,) and v.shape == (model.nv,) and tau.shape == (model.nv - 6,)
    M = pin.crba(model, data, q)
    M = np.triu(M) + np.triu(M, 1).T
    h = pin.nonLinearEffects(model, data, q, v)
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    rhs = np.r_[np.zeros(6), tau]
    for c in record["contacts"]:
        J = pin.getFrameJacobian(model, data, model.getFrameId(c["frame"]),
                                 pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        rhs += J.T @ np.array(c["wrench"])
    residual = M @ qdd + h - rhs
    assert np.abs(residual).max() <= 1e-8 * max(1.0, np.abs(h).max()), residual
    # the soles are flat and the weight is carried
    weight = pin.computeTotalMass(model) * 9.81
    assert sum(c["wrench"][2] for c in record["contacts"]) == pytest.approx(weight, rel=1e-6)


@pytest.mark.parametrize("robot_name", ROBOTS)
@pytest.mark.parametrize("stack_name", list(STACKS))
def test_solve_json_rebuilds_the_model_and_eq1_holds(tmp_path, capsys, robot_name, stack_name):
    path = tmp_path / "tick.json"
    formulation = "full" if stack_name == "table1-stepping" else "reduced"
    assert run(["stack", "solve", stack_name, "--robot", robot_name,
                "--formulation", formulation, "--json", str(path)]) == 0
    out = capsys.readouterr().out
    assert "mode ok" in out and "total normal force" in out
    record = json.loads(path.read_text())
    for key in ("robot", "stack", "formulation", "model_path", "q", "v", "qdd", "tau",
                "contacts", "cop", "levels", "timings"):
        assert key in record, key
    assert record["robot"] == robot_name and record["stack"] == stack_name
    assert record["formulation"] == formulation
    assert {c["contact"] for c in record["contacts"]} == {"left_foot", "right_foot"}
    robot = load_robot(robot_name)
    assert {c["frame"] for c in record["contacts"]} == {c.frame for c in robot.contacts}
    assert all(lv["status"] in ("optimal_least_squares", "optimal_pinned", "optimal_qp", "empty",
                                "no_freedom") for lv in record["levels"])
    assert {"name", "status", "cost", "rank"} <= set(record["levels"][0])
    assert {"model", "tasks", "solve", "total"} <= set(record["timings"])
    np.testing.assert_array_equal(record["q"], robot.reference_q)
    assert not any(record["v"])
    check_eq1(record)
