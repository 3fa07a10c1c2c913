"""Tests of the parametric description, its URDF/MJCF exporters and the Sarcos models."""

from __future__ import annotations

import warnings

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from hidyn.errors import ConfigurationError, ModelError
from hidyn.model.description import (
    Inertial,
    Joint,
    Link,
    RobotDescription,
    rpy_to_matrix,
    rpy_to_quat_wxyz,
)
from hidyn.model.export_mjcf import to_mjcf
from hidyn.model.export_urdf import to_urdf
from hidyn.model.sarcos import SarcosParameters, reference_joint_positions, sarcos_description


def compile_mjcf(xml: str) -> mujoco.MjModel:
    """Compile, failing on any MuJoCo warning (compile time or first forward pass)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model = mujoco.MjModel.from_xml_string(xml)
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
    assert all(int(w.number) == 0 for w in data.warning), "MuJoCo reported warnings"
    return model


def pin_model(description: RobotDescription) -> pin.Model:
    return pin.buildModelFromXML(to_urdf(description), pin.JointModelFreeFlyer())


@pytest.fixture(params=[False, True], ids=["lower-body", "full"])
def sarcos(request: pytest.FixtureRequest) -> RobotDescription:
    return sarcos_description(full=request.param)


def test_lower_body_matches_paper() -> None:
    d = sarcos_description()
    model = pin_model(d)
    assert model.nv - 6 == 14 and model.nq == 21
    assert pin.computeTotalMass(model) == pytest.approx(51.0, abs=1e-9)
    assert d.total_mass == pytest.approx(51.0, abs=1e-9)
    data = model.createData()
    pin.framesForwardKinematics(model, data, pin.neutral(model))
    for side in ("left", "right"):
        hip = data.oMi[model.getJointId(f"{side}_hip_fe")].translation
        sole = data.oMf[model.getFrameId(f"{side}_sole")]
        assert hip[2] - sole.translation[2] == pytest.approx(0.82, abs=1e-12)
        np.testing.assert_allclose(sole.rotation, np.eye(3), atol=1e-12)
    assert {(s.length, s.width, s.toe_joint_from_tip) for s in d.soles} == {(0.25, 0.09, 0.10)}


def test_full_has_25_dofs_and_documented_mass() -> None:
    model = pin_model(sarcos_description(full=True))
    assert model.nv - 6 == 25
    assert pin.computeTotalMass(model) == pytest.approx(67.0, abs=1e-9)
    assert set(pin_model(sarcos_description()).names[2:]) < set(model.names[2:])


def test_seven_actuated_joints_per_leg() -> None:
    names = [j.name for j in sarcos_description().actuated_joints]
    for side in ("left", "right"):
        assert [n for n in names if n.startswith(side)] == [
            f"{side}_{j}"
            for j in ("hip_fe", "hip_aa", "hip_rot", "knee", "ankle_rot", "ankle_fe", "ankle_aa")
        ]


def test_mass_scale_scales_every_link() -> None:
    d = sarcos_description(SarcosParameters(mass_scale=1.1))
    assert d.total_mass == pytest.approx(51.0 * 1.1, rel=1e-12)


def test_urdf_and_mjcf_describe_the_same_robot(sarcos: RobotDescription) -> None:
    model = pin_model(sarcos)
    mj = compile_mjcf(to_mjcf(sarcos))
    mj_joints = [mj.joint(i).name for i in range(mj.njnt)]
    assert mj_joints[0] == "root_joint" and mj.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE
    assert mj_joints[1:] == list(model.names[2:])
    assert (mj.nq, mj.nv, mj.nu) == (model.nq, model.nv, model.nv - 6)
    assert float(np.sum(mj.body_mass)) == pytest.approx(pin.computeTotalMass(model), abs=1e-12)
    for jid in range(1, model.njoints):
        body = mj.body(_child_link(sarcos, model.names[jid]))
        assert body.mass[0] == pytest.approx(model.inertias[jid].mass, abs=1e-12)
    for i, name in enumerate(model.names[2:]):
        j = mj.joint(name)
        assert j.limited[0] == 1
        np.testing.assert_allclose(
            j.range, [model.lowerPositionLimit[7 + i], model.upperPositionLimit[7 + i]]
        )
        act = mj.actuator(name)
        np.testing.assert_allclose(
            act.ctrlrange, [-model.effortLimit[6 + i], model.effortLimit[6 + i]]
        )
    for link in sarcos.links:  # body names = link names, site names = fixed-frame names
        assert mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, link.name) >= 0
        if link.inertial is None:
            assert mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_SITE, link.name) >= 0
            assert model.existFrame(link.name)


def _child_link(d: RobotDescription, joint: str) -> str:
    return d.root if joint == "root_joint" else next(j.child for j in d.joints if j.name == joint)


def test_mass_matrices_agree(sarcos: RobotDescription) -> None:
    model = pin_model(sarcos)
    mj = compile_mjcf(to_mjcf(sarcos))
    rng = np.random.default_rng(0)
    q = pin.neutral(model)
    q[:3] = [0.1, -0.2, 0.9]  # identity base orientation: free-flyer velocity conventions coincide
    q[7:] = rng.uniform(-0.4, 0.4, model.nq - 7)
    q[7:] = np.clip(q[7:], model.lowerPositionLimit[7:], model.upperPositionLimit[7:])
    M = pin.crba(model, model.createData(), q)
    M = np.triu(M) + np.triu(M, 1).T
    data = mujoco.MjData(mj)
    data.qpos[:3], data.qpos[3:7], data.qpos[7:] = q[:3], [1, 0, 0, 0], q[7:]
    mujoco.mj_forward(mj, data)
    M_mj = np.zeros((mj.nv, mj.nv))
    mujoco.mj_fullM(mj, data, M_mj)  # MuJoCo >= 3.5 signature
    np.testing.assert_allclose(M, M_mj, atol=1e-10)


def test_mjcf_plant_elements() -> None:
    d = sarcos_description()
    xml = to_mjcf(d, timestep=0.002)
    mj = compile_mjcf(xml)
    assert mj.opt.timestep == 0.002
    np.testing.assert_allclose(mj.opt.gravity, [0, 0, -9.81])
    sensors = {mj.sensor(i).name: mj.sensor_type[i] for i in range(mj.nsensor)}
    t = mujoco.mjtSensor
    assert sensors == {
        "left_sole_force": t.mjSENS_FORCE,
        "left_sole_torque": t.mjSENS_TORQUE,
        "right_sole_force": t.mjSENS_FORCE,
        "right_sole_torque": t.mjSENS_TORQUE,
        "imu_gyro": t.mjSENS_GYRO,
        "imu_accelerometer": t.mjSENS_ACCELEROMETER,
        "imu_quat": t.mjSENS_FRAMEQUAT,
    }
    assert mj.site_bodyid[mj.site("imu").id] == mj.body("imu").id
    assert mj.body("imu").parentid[0] == mj.body("pelvis").id
    floor = mj.geom("floor")
    assert floor.friction[0] == pytest.approx(1.0)
    colliding = [
        mj.geom(g).name for g in range(mj.ngeom) if mj.geom_contype[g] or mj.geom_conaffinity[g]
    ]
    assert sorted(colliding) == ["floor", "left_sole_box", "right_sole_box"]


def test_mjcf_reference_keyframe_stands_on_soles_only() -> None:
    """At the reference posture only the sole boxes touch the floor, with the robot's weight."""
    # a shallow crouch that the plain joint PD below can hold
    p = SarcosParameters(reference_hip_fe=-0.25, reference_knee=0.5, reference_ankle_fe=-0.25)
    d = sarcos_description(p)
    model = pin_model(d)
    q = pin.neutral(model)
    for name, value in reference_joint_positions(p).items():
        q[model.idx_qs[model.getJointId(name)]] = value
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    z0 = -data.oMf[model.getFrameId("left_sole")].translation[2]
    key = {"base_pos": (0.0, 0.0, z0), "joints": reference_joint_positions(p)}
    mj = compile_mjcf(to_mjcf(d, root_pos=(0.0, 0.0, z0), keyframes={"reference": key}))
    mjd = mujoco.MjData(mj)
    mujoco.mj_resetDataKeyframe(mj, mjd, 0)
    for _ in range(300):  # 0.3 s, gravity compensation by holding the posture with PD
        mjd.ctrl[:] = 400.0 * (mj.key_qpos[0, 7:] - mjd.qpos[7:]) - 20.0 * mjd.qvel[6:]
        mujoco.mj_step(mj, mjd)
    geoms = {
        frozenset((mj.geom(c.geom1).name, mj.geom(c.geom2).name)) for c in mjd.contact[: mjd.ncon]
    }
    assert geoms == {frozenset(("floor", "left_sole_box")), frozenset(("floor", "right_sole_box"))}
    assert abs(mjd.qpos[2] - z0) < 0.01  # the pelvis stayed up
    fz = sum(-mjd.sensor(f"{s}_sole_force").data[2] for s in ("left", "right"))
    assert fz == pytest.approx(51.0 * 9.81, rel=0.05)


def test_toe_joint_only_when_asked() -> None:
    d = sarcos_description()
    rigid = compile_mjcf(to_mjcf(d))
    toe = compile_mjcf(to_mjcf(d, toe_joint=True))
    assert toe.nv == rigid.nv + 2 and toe.nu == rigid.nu
    j = toe.joint("left_sole_toe_joint")
    assert j.stiffness[0] > 1000.0
    assert float(np.sum(toe.body_mass)) == pytest.approx(51.0, abs=1e-12)
    # hinge 0.10 m behind the tip of the 0.25 m sole (sole frame at the centre)
    assert toe.body("left_sole_toe").pos[0] == pytest.approx(0.125 - 0.10)
    assert toe.geom("left_sole_box").size[0] * 2 == pytest.approx(0.15)
    assert toe.geom("left_sole_toe_box").size[0] * 2 == pytest.approx(0.10)


def test_rpy_helpers_agree_with_pinocchio() -> None:
    rpy = (0.3, -0.7, 1.2)
    np.testing.assert_allclose(rpy_to_matrix(rpy), pin.rpy.rpyToMatrix(*rpy), atol=1e-14)
    w, x, y, z = rpy_to_quat_wxyz(rpy)
    np.testing.assert_allclose(pin.Quaternion(w, x, y, z).matrix(), rpy_to_matrix(rpy), atol=1e-14)


def test_invalid_descriptions_raise() -> None:
    with pytest.raises(ConfigurationError, match="mass must be > 0"):
        Inertial(0.0)
    with pytest.raises(ConfigurationError, match="lower limit"):
        Joint("j", "a", "b", lower=1.0, upper=0.0)
    base = Link("base", Inertial.box(1.0, (0.1, 0.1, 0.1)))
    with pytest.raises(ModelError, match="unknown link 'missing'"):
        RobotDescription("r", "base", (base,), (Joint("j", "base", "missing"),))
    with pytest.raises(ModelError, match="has no mass"):
        RobotDescription("r", "base", (base, Link("b", None)), (Joint("j", "base", "b"),))
    with pytest.raises(ConfigurationError, match="Unknown Sarcos parameters"):
        SarcosParameters().with_overrides(leg_lenght=1.0)
    with pytest.raises(ConfigurationError, match="leaves no room"):
        SarcosParameters(leg_height=0.7)
    with pytest.raises(ConfigurationError, match="timestep"):
        to_mjcf(sarcos_description(), timestep=0.0)
