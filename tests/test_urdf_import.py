"""URDF import of published files: invalid inertias, massless roots, a user's JSON robot.

hidyn.model.urdf_inertia (checks and repair), its use by hidyn.model.robots (``inertia_fix``) and
hidyn.sim.urdf_to_mjcf / hidyn.sim.plant (messages, MuJoCo balancing, model error on a massless
root link).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from hidyn.errors import ModelError
from hidyn.model import load_robot
from hidyn.model.robots import example_robot_data_dir
from hidyn.model.urdf_inertia import (
    REPAIR_MASS,
    inertia_problems,
    repair_inertias,
)
from hidyn.sim import ModelErrorConfig, Plant, PlantConfig
from hidyn.sim.urdf_to_mjcf import clean_urdf

ALEXANDER_JSON = Path(__file__).resolve().parents[1] / "examples" / "robots" / "alexander.json"


def _compiles(urdf_xml: str) -> bool:
    spec = mujoco.MjSpec.from_string(clean_urdf(urdf_xml))
    spec.worldbody.first_body().add_freejoint()
    try:
        spec.compile()
    except ValueError:
        return False
    return True


def _sarcos_json(tmp_path: Path, urdf_xml: str, **extra: object) -> Path:
    """A JSON robot next to a (modified) URDF of the generated Sarcos lower body."""
    sarcos = load_robot("sarcos-lower-body")
    (tmp_path / "robot.urdf").write_text(urdf_xml)
    spec = {
        "name": "my-biped",
        "urdf": "robot.urdf",
        "reference_posture": sarcos.reference_joint_positions(),
        "contacts": [
            {"name": c.name, "frame": c.frame, "length": c.length, "width": c.width}
            for c in sarcos.contacts
        ],
        **extra,
    }
    path = tmp_path / "robot.json"
    path.write_text(json.dumps(spec))
    return path


def _with_bad_knee(urdf_xml: str) -> str:
    """Sarcos URDF whose left knee link violates A + B >= C (a typo in izz)."""
    start = urdf_xml.index('<link name="left_shank">')
    end = urdf_xml.index("</link>", start)
    link = re.sub(r'izz="[^"]*"', 'izz="5.0"', urdf_xml[start:end])
    return urdf_xml[:start] + link + urdf_xml[end:]


# --------------------------------------------------------------------------- checks


def _one_link_urdf(inertial: str, joint: str = "revolute") -> str:
    return f"""<robot name="t">
  <link name="base"><inertial><mass value="1"/>
    <inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="arm">{inertial}</link>
  <joint name="j" type="{joint}"><parent link="base"/><child link="arm"/><axis xyz="0 0 1"/>
    <limit effort="1" lower="-1" upper="1" velocity="1"/></joint>
</robot>"""


@pytest.mark.parametrize(
    ("inertial", "kind"),
    [
        (
            (
                '<inertial><mass value="1"/><inertia ixx="0.1" iyy="0.1" izz="0.3" ixy="0" '
                'ixz="0" iyz="0"/></inertial>'
            ),
            "triangle inequality",
        ),
        (
            (
                '<inertial><mass value="1"/><inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0.2" '
                'ixz="0" iyz="0"/></inertial>'
            ),
            "not positive definite",
        ),
        ("", "massless moving link"),
    ],
)
def test_problems_match_what_mujoco_rejects_and_repair_fixes_them(inertial: str, kind: str) -> None:
    urdf = _one_link_urdf(inertial)
    problems = inertia_problems(urdf)
    assert [(p.link, p.kind) for p in problems] == [("arm", kind)]
    assert not _compiles(urdf)
    repaired, repairs = repair_inertias(urdf)
    assert [(r.link, r.kind) for r in repairs] == [("arm", kind)]
    assert inertia_problems(repaired) == [] and _compiles(repaired)
    # Pinocchio reads the repaired inertia
    model = pin.buildModelFromXML(repaired)
    inertia = model.inertias[model.getJointId("j")]
    assert np.all(np.linalg.eigvalsh(inertia.inertia) > 0)
    if kind == "massless moving link":
        assert inertia.mass == pytest.approx(REPAIR_MASS)


def test_valid_and_welded_massless_links_are_accepted() -> None:
    valid = _one_link_urdf(
        '<inertial><mass value="1"/><inertia ixx="0.1" iyy="0.1" izz="0.2" ixy="0" ixz="0" '
        'iyz="0"/></inertial>'
    )
    welded = _one_link_urdf("", joint="fixed")  # a massless frame link on a fixed joint
    for urdf in (valid, welded):
        assert inertia_problems(urdf) == [] and _compiles(urdf)
        assert repair_inertias(urdf) == (urdf, [])


def test_triangle_repair_is_the_nearest_valid_inertia() -> None:
    urdf = _one_link_urdf(
        '<inertial><mass value="1"/><inertia ixx="0.1" iyy="0.1" izz="0.3" ixy="0" ixz="0" '
        'iyz="0"/></inertial>'
    )
    (repair,) = repair_inertias(urdf)[1]
    a, b, c = repair.moments_after
    assert a + b >= c and a + b == pytest.approx(c, rel=1e-5)
    # the projection onto A + B = C moves the three moments by the same amount
    np.testing.assert_allclose(
        np.array(repair.moments_after) - repair.moments_before, [1 / 30, 1 / 30, -1 / 30], rtol=1e-4
    )
    assert "arm: triangle inequality" in repair.describe()


@pytest.mark.parametrize(
    ("urdf", "link"),
    [
        ("romeo_description/urdf/romeo_small.urdf", "RShoulderYawLink"),
        ("icub_description/robots/icub_reduced.urdf", "l_ankle_2"),
        ("human_description/robots/human.urdf", "left_upperleg_virtual"),
    ],
)
def test_published_urdfs_mujoco_rejects_are_diagnosed_and_repaired(urdf: str, link: str) -> None:
    text = (example_robot_data_dir() / urdf).read_text()
    assert link in {p.link for p in inertia_problems(text)}
    assert not _compiles(text)
    repaired, repairs = repair_inertias(text)
    assert link in {r.link for r in repairs} and _compiles(repaired)


# --------------------------------------------------------------------------- robots and plants


def test_bad_inertia_stops_the_plant_naming_link_and_fix(tmp_path: Path) -> None:
    urdf = _with_bad_knee(load_robot("sarcos-lower-body").urdf_xml)
    robot = load_robot(_sarcos_json(tmp_path, urdf))  # the controller's model loads
    with pytest.raises(ModelError) as info:
        Plant.from_robot(robot)
    message = str(info.value)
    assert "'my-biped'" in message and "'left_shank'" in message
    assert "triangle inequality" in message and '"inertia_fix": "hidyn"' in message


def test_inertia_fix_hidyn_repairs_both_models_and_reports(tmp_path: Path) -> None:
    urdf = _with_bad_knee(load_robot("sarcos-lower-body").urdf_xml)
    robot = load_robot(_sarcos_json(tmp_path, urdf, inertia_fix="hidyn"))
    (repair,) = robot.source["inertia_repairs"]
    assert repair["link"] == "left_shank" and repair["kind"] == "triangle inequality"
    plant = Plant.from_robot(robot)
    # the plant and the controller's model hold the same repaired inertia
    model = robot.model
    knee = model.inertias[model.getJointId("left_knee")]
    body = plant.model.body("left_shank")
    np.testing.assert_allclose(
        np.sort(body.inertia), np.sort(np.linalg.eigvalsh(knee.inertia)), rtol=1e-6
    )
    assert plant.total_mass() == pytest.approx(robot.total_mass)


def test_inertia_fix_mujoco_balances_in_the_plant_only(tmp_path: Path) -> None:
    urdf = _with_bad_knee(load_robot("sarcos-lower-body").urdf_xml)
    robot = load_robot(_sarcos_json(tmp_path, urdf, inertia_fix="mujoco"))
    assert robot.source["inertia_repairs"] == []
    plant = Plant.from_robot(robot)
    moments = plant.model.body("left_shank").inertia
    np.testing.assert_allclose(moments, np.full(3, np.mean(moments)))  # balanceinertia's mean


def test_unknown_inertia_fix_is_rejected(tmp_path: Path) -> None:
    urdf = load_robot("sarcos-lower-body").urdf_xml
    with pytest.raises(ModelError, match=r"'inertia_fix' must be one of \['none', 'mujoco', 'hidyn'\]"):
        load_robot(_sarcos_json(tmp_path, urdf, inertia_fix="balance"))


def test_massless_root_link_takes_the_model_error_in_its_welded_child(tmp_path: Path) -> None:
    urdf = load_robot("sarcos-lower-body").urdf_xml
    start = urdf.index('<link name="pelvis">')
    # a massless root link above the pelvis (as many published URDFs have), turned by 90 deg
    urdf = (
        urdf[:start]
        + '<link name="base_link"/>\n<joint name="base_fixed" type="fixed"><parent link="base_link"/>'
        '<child link="pelvis"/><origin xyz="0 0 0" rpy="0 0 1.5707963267948966"/></joint>\n'
        + urdf[start:]
    )
    robot = load_robot(_sarcos_json(tmp_path, urdf))
    reference = Plant.from_robot(robot)
    reference.reset(robot.reference_q)
    error = ModelErrorConfig(base_added_mass=3.0, base_com_offset=(0.02, 0.0, 0.0))
    plant = Plant.from_robot(robot, PlantConfig(model_error=error))
    plant.reset(robot.reference_q)
    assert plant.total_mass() == pytest.approx(robot.total_mass + 3.0)
    assert plant.model.body("base_link").mass[0] == 0.0
    # the added mass sits at the pelvis CoM shifted by 2 cm along the ROOT frame's x
    m0, m1 = reference.total_mass(), plant.total_mass()
    pelvis = robot.model.inertias[1]
    root_rotation = pin.XYZQUATToSE3(robot.reference_q[:7]).rotation
    moved = m1 * plant.com() - m0 * reference.com()
    expected = (pelvis.mass + 3.0) * (pelvis.lever + [0.02, 0.0, 0.0]) - pelvis.mass * pelvis.lever
    np.testing.assert_allclose(moved, root_rotation @ expected + 3.0 * robot.reference_q[:3], atol=1e-9)


def test_user_json_robot_from_example_robot_data_stands_a_push() -> None:
    """A robot hidyn does not ship (only examples/robots/alexander.json next to the
    example-robot-data URDF, upper-case link names) survives a push under real conditions."""
    from hidyn.experiments.registry import run_scenario

    result = run_scenario(
        "push", robot=str(ALEXANDER_JSON), conditions="real", duration=1.6, impulse=8.0,
        point="left_hip", balance="paper",
    )
    m = result.metrics
    assert m["robot"] == "alexander"
    assert m["push_body"] == "LEFT_THIGH"
    assert not m["fell"], m["fall_reason"]
    assert m["max_com_deviation_m"] > 1e-3  # the push moved it
    assert m["mujoco_warnings"] == []


@pytest.mark.slow
def test_user_json_robot_single_support() -> None:
    from hidyn.experiments.registry import run_scenario

    m = run_scenario("single-support", robot=str(ALEXANDER_JSON), conditions="real",
                     balance="paper").metrics
    assert not m["fell"], m["fall_reason"]
    assert m["swing_foot_height_m"] > 0.09 and not m["swing_foot_in_contact_end"]
