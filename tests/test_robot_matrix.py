"""Every shipped robot through every balance scenario under real conditions, each for the
scenario's own duration (push included: the single-support push comes at 5 s, the platform's
last phase moves x, y and yaw at once over 7-9 s), judged by the criteria the scenario tests
(tests/test_scenarios.py) hold sarcos-lower-body to: it stands (no fall, the CoPs of the
controller's F/T readings inside the soles but for their noise, the true CoPs inside them, the
feet slipping less than 1 cm, 5 mm on the platform, no MuJoCo warning), the push scenario's
rest rule, the paper's CoM RMSE in track, both feet down after the block's push, the
soles flat on the board, and in single support the push recovered, the swing foot up and the
torques continuous at the switch. The commands are smooth (the median tick-to-tick torque change
is a small share of the robot's largest torque limit). The gains are scaled to the robot
(:meth:`StackGains.for_robot`), the actuators the robot's own (``robot.actuator``: hydraulic on
the Sarcos models, electric on the URDF robots).

The full matrix is ``-m slow``: 42 runs of 6.5-34 s of CPU each (measured; the 10 s platform and
board runs the longest), about 11 CPU-minutes in all, the bulk of the slow tests' time (run them
in parallel: ``pytest -m slow -n 2``).
The robots the other test modules do not take through the scenarios stay in the default suite
for two scenarios. ``hidyn compare --robot R`` prints the same runs as the README's per-robot
table.

Known failures are ``xfail(strict=True)`` naming what happens physically: the day one of them
stands, the test fails and says so.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hidyn.experiments.registry import get_scenario, run_scenario
from hidyn.model.robots import load_robot

ALEXANDER_JSON = str(Path(__file__).resolve().parents[1] / "examples" / "robots" / "alexander.json")

#: the shipped robots, and a robot described only by a user's JSON file next to an
#: example-robot-data URDF
ROBOTS = ("sarcos-lower-body", "sarcos-full", "talos", "talos-legs", "g1", ALEXANDER_JSON)

#: each run for the scenario's own duration [s] (the board's is its motion plus 1.5 s, at
#: least this)
SCENARIO_NAMES = ("push", "constant-push", "track", "block", "platform", "board",
                  "single-support")

#: (robot, scenario): what happens, measured (real conditions, seed 0, full duration)
KNOWN_FAILURES: dict[tuple[str, str], str] = {
    ("sarcos-lower-body", "single-support"): (
        "the right sole slides 16.5 mm (1 cm allowed) while the CoM comes over the left foot and "
        "the right one is unloaded (1.65-2.55 s, the lightly loaded foot, before its lift at "
        "3.2 s); no fall, the push at 5 s recovered"),
    ("sarcos-full", "single-support"): (
        "a sole slides 14.8 mm (1 cm allowed) with the legs and script of sarcos-lower-body, "
        "whose right sole slides while it is unloaded before the lift; no fall"),
    ("talos-legs", "platform"): (
        "both soles creep on the platform once it turns: 0.45 mm/s in the yaw phase (5-7 s), "
        "2.8 mm/s in the x-y-yaw phase (7-9 s), 6.4 mm in all (5 mm allowed; talos "
        "4.4 mm); no fall"),
}

#: run in the default suite: robots the rest of the tests do not take through the scenarios
QUICK = {("talos-legs", "push"), ("talos-legs", "single-support")}

#: the median tick-to-tick torque change of the worst joint, against the robot's largest
#: torque limit (measured: 1-9 %; Talos in track was 17 % with the Sarcos gains)
MAX_MEDIAN_TORQUE_STEP = 0.10

#: the largest torque jump at the single-support switch, against the robot's largest torque
#: limit: the 1 N m tests/test_scenarios.py holds sarcos-lower-body (200 N m) to
MAX_SWITCH_TORQUE_JUMP = 1.0 / 200.0


def _label(robot: str) -> str:
    return Path(robot).stem if robot.endswith(".json") else robot


def _cases():
    for robot in ROBOTS:
        for scenario in SCENARIO_NAMES:
            key = (_label(robot), scenario)
            marks = [] if key in QUICK else [pytest.mark.slow]
            if key in KNOWN_FAILURES:
                marks.append(pytest.mark.xfail(strict=True, reason=KNOWN_FAILURES[key]))
            yield pytest.param(robot, scenario, marks=marks, id=f"{key[0]}-{scenario}")


@pytest.mark.parametrize("robot, scenario", list(_cases()))
def test_robot_stands_in_scenario(robot: str, scenario: str) -> None:
    m = run_scenario(scenario, robot=robot, balance="paper").metrics  # the matrix's measurements
    assert m["duration_s"] >= get_scenario(scenario).default_duration - 2e-3, m["duration_s"]
    assert not m["fell"], f"fell at {m['fall_time_s']} s: {m['fall_reason']}"
    assert m["mujoco_warnings"] == []
    measured = m["min_measured_cop_margin_m"]  # the F/T readings' CoPs, 5 sigma of noise granted
    assert measured is not None and measured >= 0.0, measured
    # the true CoPs: 0 = on an edge (MuJoCo puts edge contacts up to ~0.5 mm outside); below
    # -1 mm is a bug
    true = m["min_true_cop_margin_m"]
    assert true is not None and true > -1e-3, true
    slip = 0.005 if scenario == "platform" else 0.01
    assert m["max_foot_slip_m"] < slip, m["max_foot_slip_m"]
    largest = float(np.max(load_robot(robot).torque_limits))
    step = m["torque_step_nm"]["median"]
    assert step < MAX_MEDIAN_TORQUE_STEP * largest, (step, largest)
    if scenario == "push":
        assert m["survived"], m["judgement"]
    elif scenario == "track":
        assert m["com_rmse_m"] <= m["paper_com_rmse_m"], m["com_rmse_m"]
    elif scenario == "block":
        assert all(m["feet_in_contact_end"].values()), m["feet_in_contact_end"]
    elif scenario == "board":
        assert m["max_sole_tilt_from_board_deg"] < 2.0, m["max_sole_tilt_from_board_deg"]
    elif scenario == "single-support":
        assert m["recovery_time_s"] is not None
        assert not m["swing_foot_in_contact_end"]
        jump = m["max_torque_jump_nm"]
        assert jump < MAX_SWITCH_TORQUE_JUMP * largest, (jump, largest)


def test_compare_gives_the_table_of_a_robot(capsys) -> None:
    """``hidyn compare --robot R``: one row per scenario naming the robot (its name, not the
    JSON path), a fall shown with its time, a bad robot as an error row (the others still run)."""
    from hidyn.tools.compare import main, table

    assert main(["--robot", f"{ALEXANDER_JSON},no-such-robot", "--controllers", "hidyn",
                 "--scenarios", "push", "--duration", "0.2"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("| robot | scenario | controller | stood |")
    assert out[2].startswith("| alexander | push | hidyn | yes |")
    assert out[3].startswith("| no-such-robot | push | hidyn | error: ")
    fell = table([("g1", "push", "hidyn", {"fell": True, "fall_time_s": 1.87, "duration_s": 1.87})])
    assert fell[2].startswith("| g1 | push | hidyn | **fell** at 1.87 s |")
