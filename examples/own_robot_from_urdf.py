"""A robot of one's own: from a URDF and a short description of its feet to joint torques.

hidyn loads a URDF robot from a JSON file that names the URDF and says what the URDF does not:
which frames are the soles and how large they are (hidyn adds a sole frame under a given link
when the URDF has none), the standing posture, and optionally joints to lock. This script
writes such a file for the Unitree G1 of the installed ``example-robot-data`` package, with
the arms and waist locked (a 12-joint lower body), loads it, builds the paper's balance stack
(Table II) and takes one controller step standing still. It prints the torques and the
planned contact forces, which carry the robot's weight.

    python examples/own_robot_from_urdf.py
    python examples/own_robot_from_urdf.py --urdf /path/to/robot.urdf --json my_robot.json

With ``--urdf`` the contact frames and posture below must be edited to match the robot. The
written JSON file runs in the experiments as it is: ``hidyn run push --robot my_robot.json``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from hidyn.controller import Controller, build_stack
from hidyn.model import load_robot
from hidyn.model.robots import example_robot_data_dir

LEG_JOINTS = [f"{side}_{joint}_joint" for side in ("left", "right")
              for joint in ("hip_pitch", "hip_roll", "hip_yaw", "knee", "ankle_pitch",
                            "ankle_roll")]


def describe(urdf: Path) -> dict:
    """The robot JSON for the G1's URDF at ``urdf`` (every key: hidyn/model/data/g1.json)."""
    # G1's URDF has no sole frame: add one under each ankle roll link, 3.5 cm ahead of and
    # below the ankle, on the plane the foot's contact spheres touch [m]
    sole = {"xyz": [0.035, 0.0, -0.035], "length": 0.17, "width": 0.05}
    return {
        "name": "my-g1-legs",
        "urdf": str(urdf),  # absolute, or relative to the JSON file or to example-robot-data
        "keep_joints": LEG_JOINTS,  # every other joint is locked at the posture below
        "reference_posture": {  # [rad]; hip + knee + ankle pitch = 0 keeps the soles flat
            "left_hip_pitch_joint": -0.312, "left_knee_joint": 0.669,
            "left_ankle_pitch_joint": -0.357,
            "right_hip_pitch_joint": -0.312, "right_knee_joint": 0.669,
            "right_ankle_pitch_joint": -0.357,
        },
        "contacts": [  # hidyn needs a "left_foot" and a "right_foot"
            {"name": "left_foot", "frame": "left_sole", "parent_frame": "left_ankle_roll_link",
             **sole},
            {"name": "right_foot", "frame": "right_sole",
             "parent_frame": "right_ankle_roll_link", **sole},
        ],
        "imu_frame": "imu_in_pelvis",
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--urdf", type=Path, help="URDF file (default: example-robot-data's G1)")
    parser.add_argument("--json", type=Path, help="where to write the robot JSON (default: a "
                        "temporary file)")
    args = parser.parse_args(argv)

    urdf = args.urdf or example_robot_data_dir() / "g1_description/urdf/g1_29dof_rev_1_0.urdf"
    with tempfile.TemporaryDirectory() as tmp:
        path = args.json or Path(tmp) / "my_robot.json"
        path.write_text(json.dumps(describe(urdf), indent=2))
        robot = load_robot(path)  # a ModelError or FrameNotFoundError says what is wrong
    print(f"{robot.name}: {robot.na} joints, mass {robot.total_mass:.2f} kg, "
          f"soles {[c.frame for c in robot.contacts]}")

    # the balance stack of the paper's Table II, gains scaled to the robot's mass and size
    controller = Controller(robot, build_stack("table2-balance", robot))
    q = np.asarray(robot.reference_q)  # standing, both soles flat on z = 0
    out = controller.step(q, np.zeros(robot.model.nv), t=0.0)

    print(f"mode: {out.mode.value}")
    print(out.solution.summary())
    print("joint torques [N m]:")
    for name, tau in zip(robot.actuated_joint_names, out.tau):
        print(f"  {name:28s} {tau:+8.3f}")
    fz = sum(w[2] for w in out.wrenches.values())
    print(f"vertical contact force {fz:.1f} N, weight {robot.total_mass * 9.81:.1f} N")
    return 0 if out.ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
