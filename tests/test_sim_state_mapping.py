"""MuJoCo <-> Pinocchio state mapping: dynamics agree through the velocity transformation."""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from hidyn.errors import InputShapeError
from hidyn.model.robots import load_robot
from hidyn.sim import Plant
from hidyn.testing.ulps import assert_ulp_close


@pytest.fixture(scope="module", params=["talos-legs", "sarcos-lower-body", "g1"])
def plant(request: pytest.FixtureRequest) -> Plant:
    return Plant.from_robot(load_robot(request.param))


def _random_state(plant: Plant, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    model = plant.pin_model
    q = pin.randomConfiguration(model, -np.ones(model.nq), np.ones(model.nq))
    return q, rng.standard_normal(model.nv)


def test_mass_matrix_and_bias_match_pinocchio(plant: Plant) -> None:
    rng = np.random.default_rng(1)
    model, data = plant.pin_model, plant.pin_model.createData()
    m, d, mapping = plant.model, plant.data, plant.mapping
    for _ in range(5):
        q, v = _random_state(plant, rng)
        d.qpos[:] = mapping.pin_to_mj_q(q)
        d.qvel[:] = mapping.pin_to_mj_v(q, v)
        mujoco.mj_forward(m, d)
        M_mj = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M_mj)
        T = mapping.velocity_transform(q)
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        np.testing.assert_allclose(T.T @ M_mj @ T, M, rtol=0, atol=1e-10)
        # h_pin = T' (h_mj + M_mj dT/dt v), dT/dt v = [R (omega x v_lin); 0]
        T_dot_v = np.zeros(m.nv)
        T_dot_v[:3] = T[:3, :3] @ np.cross(v[3:6], v[:3])
        h = pin.nonLinearEffects(model, data, q, v)
        np.testing.assert_allclose(T.T @ (d.qfrc_bias + M_mj @ T_dot_v), h, rtol=0, atol=1e-9)


def test_state_round_trip(plant: Plant) -> None:
    rng = np.random.default_rng(2)
    mapping = plant.mapping
    q, v = _random_state(plant, rng)
    qpos = mapping.pin_to_mj_q(q)
    np.testing.assert_allclose(qpos[3:7], [q[6], q[3], q[4], q[5]])  # w, x, y, z
    np.testing.assert_allclose(mapping.mj_to_pin_q(qpos), q, atol=1e-15)
    qvel = mapping.pin_to_mj_v(q, v)
    np.testing.assert_allclose(qvel[3:6], v[3:6])  # angular: local in both
    R = pin.Quaternion(q[3:7]).toRotationMatrix()
    np.testing.assert_allclose(qvel[0:3], R @ v[0:3])  # linear: world in MuJoCo
    np.testing.assert_allclose(mapping.mj_to_pin_v(qpos, qvel), v, atol=1e-14)


def test_joint_order_by_name(plant: Plant) -> None:
    mapping, m = plant.mapping, plant.model
    tau = np.arange(1.0, plant.n_actuated + 1)
    ctrl = mapping.tau_to_ctrl(tau)
    for i, name in enumerate(mapping.actuated_joint_names):
        actuator = [a for a in range(m.nu) if m.joint(m.actuator_trnid[a, 0]).name == name]
        assert ctrl[actuator[0]] == tau[i]
    np.testing.assert_array_equal(mapping.ctrl_to_tau(ctrl), tau)
    q = pin.neutral(plant.pin_model)
    q[7:] = joint_values = np.linspace(-0.5, 0.5, plant.pin_model.nq - 7)
    qpos = mapping.pin_to_mj_q(q)
    for joint_id in range(2, plant.pin_model.njoints):
        name = plant.pin_model.names[joint_id]
        idx_q = plant.pin_model.joints[joint_id].idx_q
        assert qpos[m.jnt_qposadr[m.joint(name).id]] == joint_values[idx_q - 7]


def test_bad_shapes_are_reported(plant: Plant) -> None:
    with pytest.raises(InputShapeError, match=r"q has shape \(3,\)"):
        plant.mapping.pin_to_mj_q(np.zeros(3))
    with pytest.raises(InputShapeError, match="tau"):
        plant.mapping.tau_to_ctrl(np.zeros(plant.n_actuated + 1))


def test_joints_that_are_not_the_robots_are_skipped() -> None:
    from hidyn.sim.plant import GroundConfig, PlantConfig

    robot = load_robot("sarcos-lower-body")
    plant = Plant.from_robot(robot, PlantConfig(ground=GroundConfig(platform=True)))
    mapping = plant.mapping
    assert mapping.mj_nq == mapping.nq + 6 and mapping.mj_nv == mapping.nv + 6
    assert len(mapping.other_joints) == 6 and all("platform" in n for n in mapping.other_joints)
    rng = np.random.default_rng(4)
    q = pin.randomConfiguration(robot.model, -np.ones(robot.model.nq), np.ones(robot.model.nq))
    v = rng.standard_normal(robot.model.nv)
    qpos, qvel = mapping.pin_to_mj_q(q), mapping.pin_to_mj_v(q, v)
    qpos[plant._platform_q] = 0.3  # the platform's state does not leak into the robot's
    qvel[plant._platform_v] = -2.0
    np.testing.assert_allclose(mapping.mj_to_pin_q(qpos), q, atol=1e-12)
    np.testing.assert_allclose(mapping.mj_to_pin_v(qpos, qvel), v, atol=1e-12)
    T = mapping.velocity_transform(q)
    assert T.shape == (mapping.mj_nv, mapping.nv)
    np.testing.assert_allclose(T @ v, mapping.pin_to_mj_v(q, v), atol=1e-12)


def test_mj_to_pin_q_is_the_reorder_and_numpy_norm() -> None:
    """The compiled conversion (kernels.mj_to_pin_q) against the numpy formula it replaced."""
    from hidyn.model.robots import load_robot
    from hidyn.sim import Conditions, Plant

    robot = load_robot("sarcos-lower-body")
    mapping = Plant.from_robot(robot, Conditions.real().plant).mapping
    rng = np.random.default_rng(2)
    for k in range(2000):
        qpos = rng.normal(size=mapping.mj_nq)
        if k % 2:
            qpos[3:7] /= np.linalg.norm(qpos[3:7])
        expected = qpos[mapping.q_index].copy()
        quat = np.array([qpos[4], qpos[5], qpos[6], qpos[3]])
        expected[3:7] = quat / np.linalg.norm(quat)
        q = mapping.mj_to_pin_q(qpos)
        # the reorder is exact, the quaternion to round-off of numpy's norm (bit for bit where
        # numpy's dot uses the kernel's fused multiply-adds)
        assert_ulp_close(q, expected, ulps=4)  # each component: the norm's relative error
        # a strided or list input is made contiguous and takes the same kernel: the same bits
        np.testing.assert_array_equal(mapping.mj_to_pin_q(list(qpos)), q)
        np.testing.assert_array_equal(mapping.mj_to_pin_q(np.repeat(qpos, 2)[::2]), q)
