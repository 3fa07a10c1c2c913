"""The MuJoCo plant: landing, contacts, pushes, ground hooks, model error, warnings."""

from __future__ import annotations

import numpy as np
import pytest

from hidyn.errors import ConfigurationError, InputShapeError, NonFiniteInputError, SimulationError
from hidyn.model.robots import load_robot
from hidyn.sim import Block, GroundConfig, ModelErrorConfig, Plant, PlantConfig
from hidyn.sim.urdf_to_mjcf import FLOOR_GEOM, SOLE_GEOM_SUFFIX


@pytest.fixture(scope="module")
def talos():  # type: ignore[no-untyped-def]
    return load_robot("talos-legs")


@pytest.fixture(scope="module")
def sarcos():  # type: ignore[no-untyped-def]
    return load_robot("sarcos-lower-body")


def _hold_posture(
    plant: Plant, q_ref: np.ndarray, kp: float = 1500.0, kd: float = 30.0
) -> np.ndarray:
    """Joint PD on the true state (test scaffolding only, not a controller)."""
    q, v = plant.true_q(), plant.true_v()
    return kp * (q_ref[7:] - q[7:]) - kd * v[6:]


# a shallow crouch that a plain joint PD can hold (the default crouch is deeper, for the
# paper's 6 cm vertical CoM tracking, and needs a whole-body controller)
SHALLOW = {"reference_hip_fe": -0.25, "reference_knee": 0.5, "reference_ankle_fe": -0.25}


@pytest.mark.parametrize("name", ["talos-legs", "sarcos-lower-body"])
def test_drop_lands_on_soles_and_carries_the_weight(name: str) -> None:
    robot = load_robot(name, **(SHALLOW if name.startswith("sarcos") else {}))
    plant = Plant.from_robot(robot)
    q0 = robot.reference_q.copy()
    q0[2] += 0.03
    plant.reset(q0)
    for _ in range(1000):
        plant.step(_hold_posture(plant, robot.reference_q))
    slip_after_landing = max(plant.foot_slip().values())
    for _ in range(500):
        plant.step(_hold_posture(plant, robot.reference_q))
    plant.check_warnings()
    soles = {c.frame + SOLE_GEOM_SUFFIX for c in robot.contacts}
    pairs = set(plant.contact_pairs())
    assert pairs, "the robot does not touch the ground"
    for pair in pairs:
        assert FLOOR_GEOM in pair and (set(pair) - {FLOOR_GEOM}) <= soles, pair
    normal = sum(plant.foot_wrench(c.frame)[2] for c in robot.contacts)
    weight = plant.total_mass() * 9.81
    assert normal == pytest.approx(weight, rel=0.02)
    assert plant.true_q()[2] == pytest.approx(robot.reference_q[2], abs=0.01)
    for c in robot.contacts:
        cop = plant.center_of_pressure(c.frame)
        assert cop is not None and abs(cop[0]) < c.length / 2 and abs(cop[1]) < c.width / 2
    assert slip_after_landing < 0.01  # the impact rocks the feet a little
    assert max(plant.foot_slip().values()) - slip_after_landing < 0.001  # no creep standing


def test_push_gives_force_times_duration_in_zero_gravity(sarcos) -> None:  # type: ignore[no-untyped-def]
    plant = Plant.from_robot(sarcos, PlantConfig(substeps=2))
    plant.model.opt.gravity[:] = 0.0
    q0 = sarcos.reference_q.copy()
    q0[2] += 1.0  # far from the floor
    plant.reset(q0)
    force = np.array([30.0, -20.0, 10.0])
    duration = 0.05
    plant.apply_push("pelvis", force, point=[0.05, 0.0, 0.1], start=0.01, duration=duration)
    p0 = plant.linear_momentum()
    for _ in range(100):
        plant.step(np.zeros(plant.n_actuated))
    assert plant.contact_pairs() == []
    # Semi-implicit integration conserves momentum to O(dt) while the body rotates: 0.1 %.
    np.testing.assert_allclose(plant.linear_momentum() - p0, force * duration, rtol=2e-3, atol=2e-3)
    plant.check_warnings()


def test_platform_pose_moves_the_support(sarcos) -> None:  # type: ignore[no-untyped-def]
    plant = Plant.from_robot(sarcos, PlantConfig(ground=GroundConfig(platform=True)))
    plant.reset(sarcos.reference_q)
    plant.set_ground_pose([0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    for _ in range(300):
        plant.step(_hold_posture(plant, sarcos.reference_q))
    assert {pair[0] for pair in plant.contact_pairs()} | {
        pair[1] for pair in plant.contact_pairs()
    } >= {"platform"}
    z_before = plant.true_q()[2]
    for k in range(300):  # raise the platform slowly by 3 cm
        plant.set_ground_pose([0.0, 0.0, 0.03 * (k + 1) / 300], [0.0, 0.0, 0.0])
        plant.step(_hold_posture(plant, sarcos.reference_q))
    for _ in range(200):
        plant.step(_hold_posture(plant, sarcos.reference_q))
    assert plant.true_q()[2] - z_before == pytest.approx(0.03, abs=0.005)
    plant.check_warnings()


def test_sole_positions_at_logged_states_leave_the_plant_as_it_is(sarcos) -> None:  # type: ignore[no-untyped-def]
    """The soles at a logged qpos are those the plant had in that state (rows in the order
    of ``sole_frames``); the plant's own state does not move; a wrong width is refused."""
    plant = Plant.from_robot(sarcos)
    plant.reset(sarcos.reference_q)
    rows = [plant.data.qpos.copy()]
    soles = [plant.sole_positions().copy()]
    for _ in range(200):
        plant.step(np.zeros(plant.n_actuated))  # the robot sags: the soles move relative to it
    rows.append(plant.data.qpos.copy())
    soles.append(plant.sole_positions().copy())
    qpos_now = plant.data.qpos.copy()
    got = plant.sole_positions_at(np.array(rows))
    assert got.shape == (2, len(plant.sole_frames), 3)
    np.testing.assert_allclose(got, np.array(soles), rtol=0, atol=1e-12)
    rotations = plant.sole_placements_at(np.array(rows))[1]
    for k, frame in enumerate(plant.sole_frames):
        np.testing.assert_allclose(rotations[1, k], plant.sole_pose(frame).rotation, atol=1e-12)
    assert np.abs(soles[1] - soles[0]).max() > 1e-4  # two different states were compared
    np.testing.assert_array_equal(plant.data.qpos, qpos_now)
    np.testing.assert_array_equal(plant.sole_positions(), soles[1])
    with pytest.raises(InputShapeError, match="sole_placements_at"):
        plant.sole_positions_at(np.zeros((2, plant.model.nq + 1)))


def test_block_under_one_foot(sarcos) -> None:  # type: ignore[no-untyped-def]
    left = sarcos.contacts[0]
    plant = Plant.from_robot(sarcos)
    plant.reset(sarcos.reference_q)
    x, y = plant.sole_pose(left.frame).translation[:2]
    blocked = Plant.from_robot(
        sarcos, PlantConfig(ground=GroundConfig(blocks=(Block((x, y), (0.4, 0.15), 0.05),)))
    )
    q0 = sarcos.reference_q.copy()
    q0[2] += 0.06
    blocked.reset(q0)
    for _ in range(500):
        blocked.step(np.zeros(blocked.n_actuated))
    assert ("block_0", left.frame + SOLE_GEOM_SUFFIX) in blocked.contact_pairs()


def test_model_error_changes_the_plant_not_the_model(sarcos) -> None:  # type: ignore[no-untyped-def]
    nominal = Plant.from_robot(sarcos)
    heavier = Plant.from_robot(
        sarcos, PlantConfig(model_error=ModelErrorConfig(base_added_mass=2.0, joint_friction=0.5))
    )
    assert heavier.total_mass() == pytest.approx(nominal.total_mass() + 2.0)
    assert nominal.total_mass() == pytest.approx(sarcos.total_mass)
    assert np.all(heavier.model.dof_frictionloss[6:] == 0.5)


def test_control_delay_shifts_the_command(sarcos) -> None:  # type: ignore[no-untyped-def]
    plant = Plant.from_robot(sarcos, PlantConfig(control_delay_ticks=1))
    plant.reset(sarcos.reference_q)
    tau = np.full(plant.n_actuated, 5.0)
    assert np.all(plant.step(tau) == 0.0)
    np.testing.assert_allclose(plant.step(tau), tau)
    np.testing.assert_allclose(plant.torque_log.desired[0], tau)
    np.testing.assert_allclose(plant.torque_log.actual[0], 0.0)


def test_the_command_queued_last_can_be_amended_before_it_applies(sarcos) -> None:  # type: ignore[no-untyped-def]
    """A loop that steps the plant with a placeholder fills in the real command afterwards:
    the amended command is the one applied a tick later and the one the torque log shows;
    without a delay line there is nothing to amend."""
    plant = Plant.from_robot(sarcos, PlantConfig(control_delay_ticks=1))
    plant.reset(sarcos.reference_q)
    placeholder = np.zeros(plant.n_actuated)
    np.testing.assert_array_equal(plant.last_queued_command(), placeholder)
    plant.step(placeholder)
    tau = np.full(plant.n_actuated, 5.0)
    plant.amend_last_command(tau)
    np.testing.assert_array_equal(plant.last_queued_command(), tau)
    np.testing.assert_array_equal(plant.torque_log.desired[-1], tau)
    np.testing.assert_allclose(plant.step(placeholder), tau)
    undelayed = Plant.from_robot(sarcos, PlantConfig(control_delay_ticks=0))
    undelayed.reset(sarcos.reference_q)
    with pytest.raises(SimulationError, match="no control delay"):
        undelayed.amend_last_command(tau)
    with pytest.raises(SimulationError, match="no control delay"):
        undelayed.last_queued_command()


def test_bad_input_is_reported(sarcos) -> None:  # type: ignore[no-untyped-def]
    plant = Plant.from_robot(sarcos)
    with pytest.raises(InputShapeError, match="tau has shape"):
        plant.step(np.zeros(3))
    with pytest.raises(NonFiniteInputError, match="tau"):
        plant.step(np.full(plant.n_actuated, np.nan))
    with pytest.raises(ConfigurationError, match="unknown body 'nope'"):
        plant.apply_push("nope", [1.0, 0.0, 0.0])
    with pytest.raises(ConfigurationError, match="no platform"):
        plant.set_ground_pose([0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    with pytest.raises(ConfigurationError, match="substeps"):
        PlantConfig(substeps=0)


def test_warnings_are_reported(sarcos) -> None:  # type: ignore[no-untyped-def]
    plant = Plant.from_robot(sarcos)
    plant.reset(sarcos.reference_q)
    assert plant.warnings() == []
    plant.data.warning[0].number = 2
    assert plant.warnings() == ["mjWARN_INERTIA x2"]
    with pytest.raises(SimulationError, match="mjWARN_INERTIA"):
        plant.check_warnings()


def test_driven_platform_carries_the_feet(sarcos) -> None:  # type: ignore[no-untyped-def]
    """The platform is a body on six driven joints (not a teleported mocap body): moved at
    5 cm/s after an acceleration, friction carries the standing robot along (no slip)."""
    plant = Plant.from_robot(sarcos, PlantConfig(ground=GroundConfig(platform=True),
                                                 substeps=2, noslip_iterations=5))
    assert len(plant.mapping.other_joints) == 6  # the platform's, skipped by the mapping
    plant.reset(sarcos.reference_q)
    for _ in range(300):
        plant.step(_hold_posture(plant, sarcos.reference_q))
    frame = sarcos.contacts[0].frame
    start = plant.sole_pose(frame).translation.copy()
    slip0 = plant.foot_slip()[frame]
    for k in range(400):  # 0.1 s at 0.5 m/s^2, then 0.3 s at 5 cm/s
        t = k * 1e-3
        if t < 0.1:
            pos, vel, acc = 0.25 * t**2, 0.5 * t, 0.5
        else:
            pos, vel, acc = 0.0025 + 0.05 * (t - 0.1), 0.05, 0.0
        plant.set_ground_pose([pos, 0.0, 0.0], [0.0, 0.0, 0.0], [vel, 0.0, 0.0], None,
                              [acc, 0.0, 0.0])
        plant.step(_hold_posture(plant, sarcos.reference_q))
    moved = plant.sole_pose(frame).translation - start
    platform = plant.data.qpos[plant._platform_q[0]]
    assert moved[0] == pytest.approx(platform, abs=5e-4)
    assert plant.foot_slip()[frame] - slip0 < 1e-3
    np.testing.assert_allclose(plant.ground_velocity_at(plant.sole_pose(frame).translation),
                               [0.05, 0.0, 0.0], atol=1e-4)
    plant.check_warnings()


def test_ground_config_errors() -> None:
    with pytest.raises(ConfigurationError, match="friction_cone"):
        GroundConfig(friction_cone="round")  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="impratio"):
        GroundConfig(impratio=0.0)
