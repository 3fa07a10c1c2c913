"""The fast per-tick simulation paths against their straightforward references.

Contact wrenches (compiled, one pass, cached per state) against the per-point formula the plant
used before; the first physics step of a tick (``mj_step2`` on the last forward pass) against
plain ``mj_step``; the compiled hydraulic actuator against its numpy version; the sensor
readings (one noise draw per tick) against one draw per sensor, for a fixed seed.

A compiled kernel and the numpy (or MuJoCo) code it replaces are compared to a few ulps
(:func:`hidyn.testing.ulps.assert_ulp_close`): whether a compiler fuses ``a * b + c`` or a BLAS
sums in another order depends on the CPU. Bit for bit only where the same code runs on both
sides (the first physics step's stages are MuJoCo's own functions on the same state).
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from hidyn.model.robots import load_robot
from hidyn.sim import Conditions, GroundConfig, Plant, SensorConfig, Sensors
from hidyn.sim.actuators import HydraulicActuator, HydraulicConfig
from hidyn.sim.sensors import _quat_mul_xyzw, _small_rotation_xyzw
from hidyn.sim.state_mapping import quat_wxyz_to_xyzw
from hidyn.testing.ulps import assert_ulp_close

SHALLOW = {"reference_hip_fe": -0.25, "reference_knee": 0.5, "reference_ankle_fe": -0.25}


@pytest.fixture(scope="module")
def sarcos():  # type: ignore[no-untyped-def]
    return load_robot("sarcos-lower-body", **SHALLOW)


def _hold(plant: Plant, q_ref: np.ndarray) -> np.ndarray:
    """Joint PD on the true state (test scaffolding, not a controller)."""
    q, v = plant.true_q(), plant.true_v()
    return 1500.0 * (q_ref[7:] - q[7:]) - 30.0 * v[6:]


def _reference_foot_wrench(plant: Plant, frame: str, local: bool) -> np.ndarray:
    """The plant's former per-contact-point loop, kept as the reference."""
    site = plant._sole_site[frame]
    geoms = plant._foot_geoms[frame]
    origin = plant.data.site_xpos[site]
    force_w, torque_w, f6 = np.zeros(3), np.zeros(3), np.zeros(6)
    for i in range(plant.data.ncon):
        contact = plant.data.contact[i]
        if contact.geom1 in geoms:
            sign = -1.0
        elif contact.geom2 in geoms:
            sign = 1.0
        else:
            continue
        mujoco.mj_contactForce(plant.model, plant.data, i, f6)
        axes = contact.frame.reshape(3, 3)
        force = sign * axes.T @ f6[:3]
        force_w += force
        torque_w += np.cross(contact.pos - origin, force) + sign * axes.T @ f6[3:]
    if local:
        rotation = plant.data.site_xmat[site].reshape(3, 3)
        return np.concatenate([rotation.T @ force_w, rotation.T @ torque_w])
    return np.concatenate([force_w, torque_w])


def _check_wrenches(plant: Plant) -> float:
    """Compare every sole's wrench with the reference; returns the largest normal force."""
    largest = 0.0
    for local in (False, True):
        fast = plant.foot_wrenches(local)
        for frame in plant.sole_frames:
            expected = _reference_foot_wrench(plant, frame, local)
            scale = max(1.0, float(np.abs(expected).max()))
            np.testing.assert_allclose(fast[frame], expected, rtol=0, atol=1e-12 * scale)
            np.testing.assert_allclose(plant.foot_wrench(frame, local), expected, rtol=0,
                                       atol=1e-12 * scale)
            largest = max(largest, abs(expected[2]))
    return largest


@pytest.mark.parametrize("ground", ["floor", "platform"])
def test_contact_wrenches_match_the_per_point_formula(sarcos, ground: str) -> None:  # type: ignore[no-untyped-def]
    # the platform's contacts are condim 6: torsional and rolling torques in the contact frame
    config = Conditions.real().plant
    if ground == "platform":
        config = type(config)(**{**config.__dict__, "ground": GroundConfig(platform=True)})
    plant = Plant.from_robot(sarcos, config)
    q0 = sarcos.reference_q.copy()
    q0[2] += 0.02  # drop onto the ground: landing, sliding, standing
    plant.reset(q0)
    plant.apply_push("pelvis" if "pelvis" in plant.body_names() else plant.body_names()[1],
                     [60.0, 40.0, 0.0], start=0.15, duration=0.1)
    loaded = 0
    for tick in range(400):
        plant.step(_hold(plant, sarcos.reference_q))
        if ground == "platform" and tick >= 200:
            plant.set_ground_pose([0.0, 0.0, 0.0], [0.0, 0.002 * (tick - 200) / 200, 0.0])
        if tick % 20 == 0:
            loaded += _check_wrenches(plant) > 50.0
    assert loaded > 10  # the states compared carried the robot's weight
    assert plant.data.ncon > 2
    plant.check_warnings()


def test_wrench_cache_follows_the_state(sarcos) -> None:  # type: ignore[no-untyped-def]
    plant = Plant.from_robot(sarcos)
    plant.reset(sarcos.reference_q)
    for _ in range(50):
        plant.step(_hold(plant, sarcos.reference_q))
    before = plant.foot_wrenches()
    # someone moves the robot and runs MuJoCo on the plant's data directly
    plant.data.qpos[2] -= 0.002
    mujoco.mj_forward(plant.model, plant.data)
    _check_wrenches(plant)
    assert any(not np.allclose(before[f], plant.foot_wrench(f)) for f in plant.sole_frames)
    plant.reset(sarcos.reference_q + np.r_[0.0, 0.0, 1.0, np.zeros(sarcos.model.nq - 3)])
    for frame in plant.sole_frames:  # in the air after the reset
        np.testing.assert_array_equal(plant.foot_wrench(frame), np.zeros(6))


def test_first_substep_reuse_is_mj_step_to_the_last_bit(sarcos) -> None:  # type: ignore[no-untyped-def]
    # the same MuJoCo functions on the same state on both sides (mj_step2 after the tick's
    # last forward pass, or mj_step): any difference is a stage reused when it is stale
    config = Conditions.real().plant  # hydraulic actuators, 2 substeps, noslip, delay
    config = type(config)(**{**config.__dict__, "ground": GroundConfig(platform=True)})
    plants = [Plant.from_robot(sarcos, config) for _ in range(2)]
    plants[1]._reuse_stages = False
    for plant in plants:
        plant.reset(sarcos.reference_q)
        plant.apply_push(plant.body_names()[1], [80.0, -30.0, 0.0], start=0.1, duration=0.1)
    for tick in range(300):
        tau = _hold(plants[1], sarcos.reference_q)
        for plant in plants:
            if tick >= 150:  # a moving ground between ticks: the stages must be recomputed
                plant.set_ground_pose([0.0, 0.0, 0.0], [0.0, 0.003 * (tick - 150) / 150, 0.0])
            plant.step(tau)
        a, b = plants[0].data, plants[1].data
        np.testing.assert_array_equal(a.qpos, b.qpos)
        np.testing.assert_array_equal(a.qvel, b.qvel)
        np.testing.assert_array_equal(a.qacc_warmstart, b.qacc_warmstart)
        np.testing.assert_array_equal(a.efc_force, b.efc_force)
    assert plants[0].data.ncon > 2
    np.testing.assert_array_equal(plants[0].torque_log.actual, plants[1].torque_log.actual)
    assert plants[0].foot_slip() == plants[1].foot_slip()
    plants[0].check_warnings()


@pytest.mark.parametrize(
    "config",
    [HydraulicConfig(), HydraulicConfig(kd=0.001, leakage=0.5, valve_bias=0.3, bias=-0.1,
                                        max_flow=0.5, internal_steps=4)],
)
def test_compiled_hydraulic_actuator_matches_numpy(config: HydraulicConfig) -> None:
    rng = np.random.default_rng(4)
    limits = rng.uniform(20.0, 150.0, 12)
    fast, reference = HydraulicActuator(config, limits), HydraulicActuator(config, limits)
    tau0 = rng.normal(0.0, 40.0, 12)
    fast.reset(tau0)
    reference.reset(tau0)
    saturated = 0
    scale = config.max_torque_scale * limits  # the torques' magnitude [N m]
    for _ in range(2000):
        tau, qdot = rng.normal(0.0, 120.0, 12), rng.normal(0.0, 2.0, 12)
        out, expected = fast.update(tau, qdot, 5e-4), reference.update_reference(tau, qdot, 5e-4)
        # one update from the same state, so round-off does not add up over the steps; within
        # it, a 1-ulp change of the state moves the torques by up to ~20 ulps of their scale
        assert_ulp_close(out, expected, ulps=64, scale=scale)
        assert_ulp_close(fast.force, reference.force, ulps=64, scale=scale)
        for name in ("_force", "_flow", "_integral", "_previous_error"):
            getattr(reference, name)[...] = getattr(fast, name)
        saturated += int(np.any(np.abs(fast.force) >= config.max_torque_scale * limits))
    assert saturated > 0  # the force bound was active in some steps
    with pytest.raises(Exception, match="shape"):
        fast.update(np.zeros(11), np.zeros(12), 5e-4)


class _ReferenceSensors(Sensors):
    """The former reading code: one draw per sensor, the per-point wrench formula."""

    def read(self):  # type: ignore[no-untyped-def]
        plant, rng = self.plant, self.rng
        encoders = self.config.encoders
        position = plant.data.qpos[self._joint_q_index].copy()
        position += rng.normal(0.0, encoders.noise_std, position.shape)
        position = np.round(position / encoders.resolution) * encoders.resolution
        velocity = self._joint_velocity(position, plant.time)
        motion = np.zeros(6)
        site = plant.imu_site
        mujoco.mj_objectVelocity(plant.model, plant.data, mujoco.mjtObj.mjOBJ_SITE, site, motion, 1)
        gyro = motion[:3].copy()
        mujoco.mj_objectAcceleration(plant.model, plant.data, mujoco.mjtObj.mjOBJ_SITE, site,
                                     motion, 1)
        accel = motion[3:].copy()
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, plant.data.site_xmat[site])
        orientation = quat_wxyz_to_xyzw(quat)
        imu = self.config.imu
        gyro += self.gyro_bias + rng.normal(0.0, imu.gyro_noise_std, 3)
        accel += self.accel_bias + rng.normal(0.0, imu.accel_noise_std, 3)
        noise = _small_rotation_xyzw(rng.normal(0.0, imu.orientation_noise_std, 3))
        orientation = _quat_mul_xyzw(orientation, noise)
        ft = self.config.force_torque
        wrenches = {f: _reference_foot_wrench(plant, f, True) for f in plant.sole_frames}
        for wrench in wrenches.values():
            wrench[:3] += rng.normal(0.0, ft.force_noise_std, 3)
            wrench[3:] += rng.normal(0.0, ft.torque_noise_std, 3)
        return (position, velocity, gyro, accel, orientation / np.linalg.norm(orientation),
                wrenches)


def test_sensor_readings_unchanged_for_a_fixed_seed(sarcos) -> None:  # type: ignore[no-untyped-def]
    plant = Plant.from_robot(sarcos, Conditions.real().plant)
    plant.reset(sarcos.reference_q)
    config = SensorConfig(seed=11)
    sensors, reference = Sensors(plant, config), _ReferenceSensors(plant, config)
    # the biases: the same draw of the same generator (the same code on both sides)
    np.testing.assert_array_equal(sensors.gyro_bias, reference.gyro_bias)
    np.testing.assert_array_equal(sensors.accel_bias, reference.accel_bias)
    for _ in range(200):
        plant.step(_hold(plant, sarcos.reference_q))
        r = sensors.read()
        position, velocity, gyro, accel, orientation, wrenches = reference.read()
        # the compiled readings against the numpy code to a few ulps of the readings' scale:
        # angles [rad], rates [rad/s], gravity's [m/s^2], a unit quaternion's
        assert_ulp_close(r.joint_position, position, scale=1.0)
        assert_ulp_close(r.joint_velocity, velocity, scale=1.0)
        assert_ulp_close(r.imu_angular_velocity, gyro, scale=1.0)
        assert_ulp_close(r.imu_linear_acceleration, accel, scale=9.81)
        assert_ulp_close(r.imu_orientation, orientation, scale=1.0)
        for frame, wrench in wrenches.items():  # the wrench itself agrees to round-off
            np.testing.assert_allclose(r.foot_wrench[frame], wrench, rtol=0, atol=1e-9)
    # both generators consumed the same variates
    assert sensors.rng.standard_normal() == reference.rng.standard_normal()
    assert max(abs(w[2]) for w in r.foot_wrench.values()) > 50.0


def test_cross3_is_numpy_cross() -> None:
    from hidyn.sim.kernels import cross3

    rng = np.random.default_rng(5)
    for _ in range(2000):
        a, b = rng.normal(size=(2, 3)) * 10.0 ** rng.uniform(-4, 4, (2, 1))
        # to a few ulps of the products' size (the difference of two may cancel)
        assert_ulp_close(cross3(a, b), np.cross(a, b), scale=np.abs(a).max() * np.abs(b).max())


def test_clip_to_ctrl_is_numpy_clip_scatter_and_sum() -> None:
    from hidyn.sim.kernels import clip_to_ctrl

    rng = np.random.default_rng(6)
    limits = rng.uniform(1.0, 100.0, 9)
    order = rng.permutation(12)[:9].astype(np.int64)
    total, expected_total = np.zeros(9), np.zeros(9)
    for _ in range(200):
        applied = rng.normal(0.0, 80.0, 9)
        applied[rng.integers(9)] = rng.choice([np.nan, np.inf, -np.inf, -0.0])
        ctrl, expected_ctrl, out = np.zeros(12), np.zeros(12), np.empty(9)
        clip_to_ctrl(applied, limits, ctrl, order, out, total)
        clipped = np.clip(applied, -limits, limits)
        expected_ctrl[order] = clipped
        expected_total += clipped
        # clipping and copying are exact and the sum one addition per tick: any difference is
        # a wrong element, bound or NaN, which a few ulps do not hide
        assert_ulp_close(out, clipped)
        assert_ulp_close(ctrl, expected_ctrl)
        assert_ulp_close(total, expected_total)


def test_encoder_and_velocity_kernels_are_the_numpy_formulas() -> None:
    from hidyn.sim.kernels import encoders, low_pass_velocity

    rng = np.random.default_rng(7)
    qpos = rng.normal(0.0, 1.0, 20)
    index = rng.permutation(20)[:12].astype(np.int64)
    resolution, std = 2.0 * np.pi / 2**16, 5e-5
    previous = None
    velocity = np.zeros(12)
    for _ in range(100):
        qpos += rng.normal(0.0, 1e-3, 20)
        noise = rng.standard_normal(12)
        out = np.empty(12)
        encoders(qpos, index, noise, std, resolution, out)
        expected = qpos[index] + std * noise
        expected = np.round(expected / resolution) * resolution
        assert_ulp_close(out, expected)
        clean = np.empty(12)
        encoders(qpos, index, np.zeros(0), 0.0, 0.0, clean)
        assert_ulp_close(clean, qpos[index])
        if previous is not None:
            alpha = 1.0 - np.exp(-2.0 * np.pi * 50.0 * 1e-3)
            raw_expected = (out - previous) / 1e-3
            expected_velocity = velocity + alpha * (raw_expected - velocity)
            low_pass_velocity(out, previous, 1e-3, alpha, velocity)
            assert_ulp_close(velocity, expected_velocity, scale=np.abs(raw_expected).max())
            raw = np.empty(12)
            low_pass_velocity(out, previous, 1e-3, -1.0, raw)
            assert_ulp_close(raw, raw_expected)
        previous = out


def test_touching_feet_is_the_set_of_contact_geoms() -> None:
    from hidyn.sim.kernels import touching_feet

    rng = np.random.default_rng(8)
    member = np.zeros((2, 30), dtype=np.bool_)
    member[0, [3, 4, 5]] = True
    member[1, [10, 11]] = True
    out = np.zeros(2, dtype=np.bool_)
    for _ in range(300):
        geom = rng.integers(0, 30, (int(rng.integers(0, 6)), 2)).astype(np.int32)
        touching_feet(geom, member, out)
        touched = set(geom.ravel().tolist())
        assert out.tolist() == [bool(touched & {3, 4, 5}), bool(touched & {10, 11})]


def test_guard_fast_path_is_the_field_by_field_check(sarcos) -> None:  # type: ignore[no-untyped-def]
    import dataclasses

    from hidyn.sim.sensor_guard import GuardedSensors

    plant = Plant.from_robot(sarcos, Conditions.real().plant)
    plant.reset(sarcos.reference_q)

    class Faulty:  # clean readings with a bad field now and then
        def __init__(self) -> None:
            self.inner, self.tick = Sensors(plant, SensorConfig(seed=3)), 0

        def reset(self) -> None:
            self.inner.reset()

        def read(self):  # type: ignore[no-untyped-def]
            r = self.inner.read()
            self.tick += 1
            if self.tick % 37 == 5:
                r = dataclasses.replace(r, joint_velocity=np.full_like(r.joint_velocity, np.nan))
            elif self.tick % 37 == 11:
                r = dataclasses.replace(r, imu_orientation=2.0 * r.imu_orientation)
            elif self.tick % 37 == 17:
                r = dataclasses.replace(r, foot_wrench={k: w[:3] for k, w in r.foot_wrench.items()})
            elif self.tick % 37 == 23:
                r = dataclasses.replace(r, time=r.time - 0.01)  # stale
            return r

    fast = GuardedSensors(Faulty(), hold_ticks=2)
    slow = GuardedSensors(Faulty(), hold_ticks=2)
    slow._valid_reading = lambda raw: None  # every reading takes the field-by-field check
    fast_hits = 0
    for _ in range(300):
        plant.step(_hold(plant, sarcos.reference_q))
        a, b = fast.read(), slow.read()
        fast_hits += fast.problem == ""
        for field in dataclasses.fields(a):
            x, y = getattr(a, field.name), getattr(b, field.name)
            # the same readings (two sensors of one seed) passed on or held by the same guard:
            # the values are copies, so bit for bit
            if isinstance(x, dict):
                assert x.keys() == y.keys()
                for k in x:
                    np.testing.assert_array_equal(x[k], y[k])
            elif isinstance(x, np.ndarray):
                np.testing.assert_array_equal(x, y)
            else:
                assert x == y, field.name
        assert (fast.problem, fast.last_problem, fast.substituted_ticks, fast.stale_ticks,
                fast.passed_invalid_ticks) == (slow.problem, slow.last_problem,
                                               slow.substituted_ticks, slow.stale_ticks,
                                               slow.passed_invalid_ticks)
    assert fast.substituted_ticks > 10 and fast_hits > 250


@pytest.mark.parametrize("conditions", ["real", "ideal", "imu_integration", "platform"])
def test_closed_loop_compiles_no_sim_kernel(conditions: str) -> None:
    import dataclasses

    import numba

    import hidyn.sim.kernels as sim_kernels
    from hidyn.experiments.loop import ClosedLoop

    def signatures() -> dict[str, int]:
        return {name: len(f.overloads) for name in dir(sim_kernels)
                if isinstance(f := getattr(sim_kernels, name), numba.core.registry.CPUDispatcher)}

    chosen = {"real": Conditions.real(), "ideal": Conditions.ideal(),
              "imu_integration": Conditions.real(estimator="imu_integration"),
              "platform": Conditions.real()}[conditions]
    plant_config = None
    if conditions == "platform":  # condim-6 contacts, elliptic cones
        plant_config = dataclasses.replace(
            chosen.plant, ground=GroundConfig(platform=True, friction_cone="elliptic"))
    loop = ClosedLoop("sarcos-lower-body", chosen, plant_config=plant_config)
    loop.reset()
    before = signatures()
    loop.plant.apply_push("pelvis", [60.0, 0.0, 0.0], start=0.05, duration=0.05)
    loop.run(0.15)
    assert signatures() == before
    assert set(before) >= {"clip_to_ctrl", "touching_feet", "encoders", "low_pass_velocity",
                           "imu_to_base", "observer_update", "leg_imu_fuse"}


def test_noise_rotation_is_the_product_of_the_two_quaternions() -> None:
    from hidyn.sim.sensors import _rotate_xyzw

    rng = np.random.default_rng(9)
    for k in range(3000):
        quat = rng.normal(size=4)
        quat /= np.linalg.norm(quat)
        rotation = rng.normal(0.0, 0.002, 3) if k % 100 else np.zeros(3)
        assert_ulp_close(_rotate_xyzw(quat, rotation),
                         _quat_mul_xyzw(quat, _small_rotation_xyzw(rotation)), scale=1.0)


@pytest.mark.parametrize("cone", ["pyramidal", "elliptic"])
def test_contact_forces_are_mj_contact_force(sarcos, cone: str) -> None:  # type: ignore[no-untyped-def]
    # floor contacts (condim 3) and the platform's (condim 6), both friction cones
    config = Conditions.real().plant
    config = type(config)(**{**config.__dict__,
                             "ground": GroundConfig(platform=True, friction_cone=cone)})
    plant = Plant.from_robot(sarcos, config)
    q0 = sarcos.reference_q.copy()
    q0[2] += 0.01
    plant.reset(q0)
    plant.apply_push(plant.body_names()[1], [60.0, 40.0, 0.0], start=0.1, duration=0.1)
    expected, compared, dims = np.zeros(6), 0, set()
    for tick in range(250):
        plant.step(_hold(plant, sarcos.reference_q))
        plant.foot_wrenches()  # computes the contact forces of this state
        for i in range(plant.data.ncon):
            mujoco.mj_contactForce(plant.model, plant.data, i, expected)
            # to a few ulps of the contact's largest component (the normal force)
            assert_ulp_close(plant._contact_force[i], expected, scale=np.abs(expected).max())
            compared += 1
        dims.update(int(x) for x in plant.data.contact.dim)
    assert compared > 500 and plant.data.ncon > 2
    assert 6 in dims  # the platform's contacts: torsional and rolling friction too


def test_transpose_times_is_numpy_product() -> None:
    from hidyn.sim.kernels import transpose_times

    rng = np.random.default_rng(12)
    out = np.zeros(3)
    for _ in range(5000):
        R, x = rng.normal(size=(3, 3)), rng.normal(size=3) * rng.uniform(1e-3, 1e3)
        transpose_times(R, x, out)
        expected = R.T @ x
        np.testing.assert_allclose(out, expected, rtol=0.0, atol=4e-16 * np.abs(R).max() * np.abs(x).sum())
        # where numpy's BLAS uses the same fused multiply-adds the kernel's numbers are its to
        # the last bit; a BLAS summing in another order agrees to round-off


def test_slip_kernel_is_the_per_foot_site_velocity(sarcos) -> None:  # type: ignore[no-untyped-def]
    import math

    plant = Plant.from_robot(sarcos, Conditions.real().plant)
    q0 = sarcos.reference_q.copy()
    q0[2] += 0.01  # drop: landing, sliding, standing
    plant.reset(q0)
    plant.apply_push(plant.body_names()[1], [90.0, 60.0, 0.0], start=0.1, duration=0.15)
    expected = np.zeros(len(plant.sole_frames))
    velocity = np.zeros(6)
    for _ in range(300):
        before = plant._slip.copy()
        plant.step(_hold(plant, sarcos.reference_q))
        assert (plant._slip >= before).all()
    # a direct replay of the last physics step with mj_objectVelocity
    plant._slip[:] = 0.0
    plant._accumulate_slip(1e-3)
    d = plant.data
    for k, frame in enumerate(plant.sole_frames):
        if plant._touching[k]:
            mujoco.mj_objectVelocity(plant.model, d, mujoco.mjtObj.mjOBJ_SITE,
                                     plant._sole_site[frame], velocity, 0)
            h = velocity[3:5]
            expected[k] = math.sqrt(h.dot(h)) * 1e-3
    assert plant._touching.any()
    np.testing.assert_allclose(plant._slip, expected, rtol=1e-15, atol=0.0)
    assert max(plant.foot_slip().values()) == float(plant._slip.max())
