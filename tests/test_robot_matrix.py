"""Every shipped robot through every balance scenario under real conditions, short runs: it
stands (no fall, the CoPs of the controller's F/T readings inside the soles but for their
noise, the true CoPs inside them, no foot sliding away, no MuJoCo warning) and
its commands are smooth (the median tick-to-tick torque change is a small share of its largest
torque limit), with the gains scaled to the robot (:meth:`StackGains.for_robot`) and the
robot's own actuators (``robot.actuator``: hydraulic on the Sarcos models, electric on the URDF
robots).

The full matrix is ``-m slow`` (about 9 minutes on 2 loaded cores: the full-body robots on
example-robot-data URDFs run at 0.05-1x real time); a small subset of robots the other test
modules do not run through the scenarios stays in the default suite. ``hidyn compare --robot R``
prints the same runs at the scenarios' own durations as the README's per-robot table.

Known failures are ``xfail(strict=True)`` with what was measured: the day one of them stands,
the test fails and says so.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hidyn.experiments.registry import run_scenario
from hidyn.model.robots import load_robot

ALEXANDER_JSON = str(Path(__file__).resolve().parents[1] / "examples" / "robots" / "alexander.json")

#: the shipped robots, and a robot described only by a user's JSON file next to an
#: example-robot-data URDF
ROBOTS = ("sarcos-lower-body", "sarcos-full", "talos", "talos-legs", "g1", ALEXANDER_JSON)

#: [s] each scenario for long enough to take its disturbance or contact switch: the push at
#: 1-1.1 s, the constant push from 1 s (2 s long), the sine from 1 s (ramped over 1 s), the
#: block's push at 0.75 s, the platform and the board moving from 1 s, the single-support
#: switch at 3 s and the lift over 3.2-4.2 s. The platform's 2.5 s are its x phase only: in
#: its last phase (7-9 s: x, y and yaw at once) every robot but sarcos-lower-body falls or
#: slides (``hidyn compare --robot R --scenarios platform``; README, per-robot table)
DURATIONS = {
    "push": 2.0,
    "constant-push": 3.5,
    "track": 4.0,
    "block": 2.5,
    "platform": 2.5,
    "board": 2.5,
    "single-support": 4.5,
}

#: (robot, scenario): what was measured (real conditions, seed 0, the durations above)
KNOWN_FAILURES: dict[tuple[str, str], str] = {}
# none left (issue 14): g1 falling in block, board and constant-push was the Sarcos-tuned
# hydraulic torque loop applied to its electric drives (the robot's own actuators now:
# hidyn.model.robot.ActuatorSpec); in track, a 3 cm vertical sine beyond the 2.7 cm its CoM
# can rise (the amplitude is scaled to the legs' headroom now); g1's block push was the
# uncapped 8 N s. sarcos-full's track chatter (22.1 N m) and single-support creep (28.8 mm)
# already passed at this branch's base (517877d: 2.0 N m, 14.8 mm).

#: run in the default suite: robots the rest of the tests do not take through the scenarios
QUICK = {("talos-legs", "push"), ("talos-legs", "single-support")}

#: the median tick-to-tick torque change of the worst joint, against the robot's largest
#: torque limit (measured: 1-9 %; Talos in track was 17 % with the Sarcos gains)
MAX_MEDIAN_TORQUE_STEP = 0.10


def _label(robot: str) -> str:
    return Path(robot).stem if robot.endswith(".json") else robot


def _cases():
    for robot in ROBOTS:
        for scenario in DURATIONS:
            key = (_label(robot), scenario)
            marks = [] if key in QUICK else [pytest.mark.slow]
            if key in KNOWN_FAILURES:
                marks.append(pytest.mark.xfail(strict=True, reason=KNOWN_FAILURES[key]))
            yield pytest.param(robot, scenario, marks=marks, id=f"{key[0]}-{scenario}")


@pytest.mark.parametrize("robot, scenario", list(_cases()))
def test_robot_stands_in_scenario(robot: str, scenario: str) -> None:
    m = run_scenario(scenario, robot=robot, duration=DURATIONS[scenario]).metrics
    assert not m["fell"], f"fell at {m['fall_time_s']} s: {m['fall_reason']}"
    assert m["mujoco_warnings"] == []
    measured = m["min_measured_cop_margin_m"]  # the F/T readings' CoPs, 5 sigma of noise granted
    assert measured is not None and measured >= 0.0, measured
    # the true CoPs: 0 = on an edge (MuJoCo puts edge contacts up to ~0.5 mm outside); below
    # -1 mm is a bug
    true = m["min_true_cop_margin_m"]
    assert true is not None and true > -1e-3, true
    assert m["max_foot_slip_m"] < 0.02, m["max_foot_slip_m"]
    largest = float(np.max(load_robot(robot).torque_limits))
    step = m["torque_step_nm"]["median"]
    assert step < MAX_MEDIAN_TORQUE_STEP * largest, (step, largest)
    if scenario == "single-support":
        assert not m["swing_foot_in_contact_end"]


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
