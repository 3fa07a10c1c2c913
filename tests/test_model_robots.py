"""Tests of hidyn.model.robots: loading generated, example-robot-data and JSON robots."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from hidyn.errors import ConfigurationError, FrameNotFoundError, ModelError
from hidyn.model import ContactSurface, Robot, SarcosParameters, available_robots, load_robot
from hidyn.model.robots import DATA_DIR, example_robot_data_dir

EXPECTED_NA = {"sarcos-lower-body": 14, "sarcos-full": 25, "talos": 32, "talos-legs": 12, "g1": 29}


@pytest.fixture(scope="module", params=sorted(EXPECTED_NA))
def robot(request: pytest.FixtureRequest) -> Robot:
    return load_robot(request.param)


def test_available_robots_lists_builtin_ones() -> None:
    assert set(EXPECTED_NA) <= set(available_robots())


def test_model_shapes_and_limits(robot: Robot) -> None:
    na = EXPECTED_NA[robot.name]
    m = robot.model
    assert m.joints[1].shortname() == "JointModelFreeFlyer"
    assert (m.nq, m.nv, robot.na) == (7 + na, 6 + na, na)
    assert robot.actuated_joint_names == tuple(m.names[2:])
    assert robot.torque_limits.shape == (na,) and np.all(robot.torque_limits > 0)
    assert robot.reference_q.shape == (m.nq,)
    assert robot.total_mass == pytest.approx(pin.computeTotalMass(m))
    assert robot.source["kind"] in ("generated", "urdf")


def test_reference_posture_has_soles_flat_on_ground(robot: Robot) -> None:
    m = robot.model
    q = robot.reference_q
    np.testing.assert_allclose(np.linalg.norm(q[3:7]), 1.0, atol=1e-12)
    assert np.all(q[7:] >= m.lowerPositionLimit[7:]) and np.all(q[7:] <= m.upperPositionLimit[7:])
    data = m.createData()
    pin.framesForwardKinematics(m, data, q)
    names = {c.name for c in robot.contacts}
    assert {"left_foot", "right_foot"} <= names
    for c in robot.contacts:
        oMf = data.oMf[robot.frame_id(c.frame)]
        assert oMf.translation[2] == pytest.approx(0.0, abs=1e-9)
        np.testing.assert_allclose(oMf.rotation[:, 2], [0.0, 0.0, 1.0], atol=1e-9)
    left = data.oMf[robot.frame_id(robot.contact("left_foot").frame)].translation
    right = data.oMf[robot.frame_id(robot.contact("right_foot").frame)].translation
    assert left[1] > right[1]  # left is +y
    com = pin.centerOfMass(m, data, q)
    assert com[2] > 0.3


def test_sarcos_lower_body_specification() -> None:
    r = load_robot("sarcos-lower-body")
    assert r.na == 14
    assert r.total_mass == pytest.approx(51.0, abs=1e-9)
    for c in r.contacts:
        assert (c.length, c.width, c.toe_joint_from_tip) == (0.25, 0.09, 0.10)
    assert r.contacts == r.description.soles  # one sole type: the description's soles are the contacts
    assert 0.65 < r.reference_q[2] < 0.82  # 0.82 m legs, knees bent (room for 6 cm CoM motion)
    ref = r.reference_joint_positions()
    assert (ref["left_hip_fe"], ref["left_knee"], ref["left_ankle_fe"]) == (-0.6, 1.2, -0.6)
    assert r.source["kind"] == "generated" and r.imu_frame == "imu"


def test_generated_robots_ship_a_compiling_plant() -> None:
    for name in ("sarcos-lower-body", "sarcos-full"):
        r = load_robot(name)
        assert r.mjcf_xml is not None
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            mj = mujoco.MjModel.from_xml_string(r.mjcf_xml)
        assert mj.nu == r.na and [mj.joint(i).name for i in range(1, mj.njnt)] == list(
            r.actuated_joint_names
        )
        assert float(np.sum(mj.body_mass)) == pytest.approx(r.total_mass, abs=1e-12)
        key = mj.key("reference")  # Pinocchio (x, y, z, w) -> MuJoCo (w, x, y, z)
        np.testing.assert_allclose(key.qpos[:3], r.reference_q[:3])
        np.testing.assert_allclose(key.qpos[7:], r.reference_q[7:])


def test_overrides_for_model_error_experiments() -> None:
    heavy = load_robot("sarcos-lower-body", mass_scale=1.1)
    assert heavy.total_mass == pytest.approx(56.1, rel=1e-12)
    longer = load_robot(
        "sarcos-lower-body", parameters=SarcosParameters(thigh_length=0.38, leg_height=0.84)
    )
    assert longer.reference_q[2] > load_robot("sarcos-lower-body").reference_q[2]
    toe = load_robot("sarcos-lower-body", toe_joint=True, timestep=0.002)
    mj = mujoco.MjModel.from_xml_string(toe.mjcf_xml)
    assert mj.nv == toe.model.nv + 2 and mj.opt.timestep == 0.002
    assert "toe" not in " ".join(toe.model.names)  # the controller model keeps the toe rigid
    with pytest.raises(ConfigurationError, match="Unknown Sarcos parameters.*mass_scael"):
        load_robot("sarcos-lower-body", mass_scael=1.1)
    with pytest.raises(ConfigurationError, match="must be a SarcosParameters"):
        load_robot("sarcos-full", parameters={"mass_scale": 1.0})


def test_third_party_robots_have_declared_frames() -> None:
    talos = load_robot("talos")
    legs = load_robot("talos-legs")
    g1 = load_robot("g1")
    assert talos.mjcf_xml is None and talos.source["kind"] == "urdf"
    assert Path(talos.source["model_path"]).is_file()
    for r, frame in ((talos, "left_sole_link"), (legs, "right_sole_link"), (g1, "left_sole")):
        assert frame in {c.frame for c in r.contacts}
        r.frame_id(frame)
    assert talos.contact("left_foot") == ContactSurface("left_foot", "left_sole_link", 0.21, 0.13)
    # talos-legs: all but the legs locked at half-sitting, mass unchanged
    assert set(legs.source["locked_joints"]) == set(talos.actuated_joint_names) - set(
        legs.actuated_joint_names
    )
    assert legs.source["locked_joints"]["arm_left_4_joint"] == pytest.approx(-0.525366)
    assert legs.total_mass == pytest.approx(talos.total_mass, abs=1e-9)
    np.testing.assert_allclose(legs.reference_q[:7], talos.reference_q[:7], atol=1e-12)
    assert talos.reference_q[2] == pytest.approx(1.01927, abs=2e-3)  # SRDF half-sitting height
    # g1: sole frame added on its contact-sphere plane
    assert g1.source["added_frames"][0]["parent_frame"] == "left_ankle_roll_link"
    data = g1.model.createData()
    pin.framesForwardKinematics(g1.model, data, g1.reference_q)
    ankle = data.oMf[g1.frame_id("left_ankle_roll_link")]
    sole = data.oMf[g1.frame_id("left_sole")]
    np.testing.assert_allclose(ankle.actInv(sole).translation, [0.035, 0.0, -0.035], atol=1e-12)


def test_meshes_resolve_and_robots_are_independent() -> None:
    a, b = load_robot("talos-legs"), load_robot("talos-legs")
    assert a.model is not b.model
    a.model.effortLimit[6] = 1.0
    assert b.model.effortLimit[6] == 100.0
    geom = a.visual_model
    assert geom.ngeoms > 0
    meshes = [
        g.meshPath
        for g in geom.geometryObjects
        if g.meshPath.lower().endswith((".stl", ".dae", ".obj"))
    ]
    assert meshes and all(Path(m).is_file() for m in meshes)
    assert load_robot("sarcos-full").collision_model.ngeoms == 2  # the two sole boxes


def test_frame_id_lists_valid_frames() -> None:
    r = load_robot("sarcos-lower-body")
    with pytest.raises(
        FrameNotFoundError, match=r"No frame 'left_toe'.*frames: \[.*'left_sole'"
    ) as info:
        r.frame_id("left_toe")
    assert isinstance(info.value, KeyError)
    with pytest.raises(FrameNotFoundError, match="no contact 'hand'"):
        r.contact("hand")


# --------------------------------------------------------------------------- JSON robots


def _write(tmp_path: Path, spec: dict, name: str = "robot.json") -> Path:
    path = tmp_path / name
    path.write_text(json.dumps(spec))
    return path


def _sarcos_json(tmp_path: Path) -> dict:
    (tmp_path / "robot.urdf").write_text(load_robot("sarcos-lower-body").urdf_xml)
    return {
        "name": "my-biped",
        "urdf": "robot.urdf",
        "reference_posture": {
            "left_knee": 0.4,
            "left_hip_fe": -0.2,
            "left_ankle_fe": -0.2,
            "right_knee": 0.4,
            "right_hip_fe": -0.2,
            "right_ankle_fe": -0.2,
        },
        "contacts": [
            {"name": "left_foot", "frame": "left_sole", "length": 0.25, "width": 0.09},
            {
                "name": "right_foot",
                "frame": "right_sole",
                "length": 0.25,
                "width": 0.09,
                "toe_joint_from_tip": 0.1,
            },
        ],
    }


def test_json_robot_from_temporary_file(tmp_path: Path) -> None:
    r = load_robot(_write(tmp_path, _sarcos_json(tmp_path)))
    assert r.name == "my-biped" and r.na == 14
    assert r.total_mass == pytest.approx(51.0, abs=1e-9)
    assert r.contact("right_foot").toe_joint_from_tip == 0.1
    assert r.reference_joint_positions()["left_knee"] == 0.4


def test_json_robot_copied_from_builtin_with_absolute_urdf(tmp_path: Path) -> None:
    spec = json.loads((DATA_DIR / "g1.json").read_text())
    spec["urdf"] = str(example_robot_data_dir() / spec["urdf"])
    spec["name"] = "g1-copy"
    r = load_robot(str(_write(tmp_path, spec)))
    assert r.na == 29 and r.name == "g1-copy"


def test_unknown_robot_lists_available() -> None:
    with pytest.raises(
        ModelError,
        match=r"Unknown robot 'atlas'; available robots: \[.*'sarcos-lower-body'.*'talos'",
    ):
        load_robot("atlas")


def test_missing_json_file(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="Robot JSON file .*nope.json does not exist"):
        load_robot(tmp_path / "nope.json")


def test_invalid_json(tmp_path: Path) -> None:
    path = tmp_path / "bad.json"
    path.write_text("{not json")
    with pytest.raises(ModelError, match="bad.json is not valid JSON"):
        load_robot(path)
    spec = _sarcos_json(tmp_path)
    del spec["contacts"]
    with pytest.raises(ModelError, match="missing key 'contacts'"):
        load_robot(_write(tmp_path, spec))


def test_missing_urdf_file(tmp_path: Path) -> None:
    spec = _sarcos_json(tmp_path)
    spec["urdf"] = "missing_robot.urdf"
    with pytest.raises(
        ModelError, match="URDF file 'missing_robot.urdf' of robot 'my-biped' does not exist"
    ):
        load_robot(_write(tmp_path, spec))


def test_malformed_urdf_file(tmp_path: Path) -> None:
    spec = _sarcos_json(tmp_path)
    (tmp_path / "broken.urdf").write_text("<robot name='x'><link name='a'></robot>")
    spec["urdf"] = "broken.urdf"
    with pytest.raises(ModelError, match=r"URDF file .*broken.urdf is malformed") as info:
        load_robot(_write(tmp_path, spec))
    assert info.value.__cause__ is not None


def test_json_missing_frame_lists_frames(tmp_path: Path) -> None:
    spec = _sarcos_json(tmp_path)
    spec["contacts"][0]["frame"] = "left_heel"
    with pytest.raises(
        FrameNotFoundError,
        match=r"No frame 'left_heel' in robot 'my-biped'.*frames: \[.*'left_sole'",
    ):
        load_robot(_write(tmp_path, spec))
    spec["contacts"][0].update(frame="left_heel", parent_frame="left_ankle")
    with pytest.raises(FrameNotFoundError, match=r"No frame 'left_ankle'.*'left_foot'"):
        load_robot(_write(tmp_path, spec))


def test_json_unknown_joint_and_tilted_posture(tmp_path: Path) -> None:
    spec = _sarcos_json(tmp_path)
    spec["reference_posture"]["left_kne"] = 0.3
    with pytest.raises(FrameNotFoundError, match="no joint 'left_kne'; joints: .*'left_knee'"):
        load_robot(_write(tmp_path, spec))
    with pytest.raises(ModelError, match="does not put the soles flat"):
        load_robot("g1", reference_posture={"left_ankle_roll_joint": 0.1})
