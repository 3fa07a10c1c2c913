"""Base estimators track the true base velocity on a recorded pushed-standing trajectory."""

from __future__ import annotations

import time

import numpy as np
import pinocchio as pin
import pytest

from hidyn.errors import ConfigurationError
from hidyn.model.robots import load_robot
from hidyn.sim import (
    Conditions,
    EstimatorConfig,
    ImuIntegrationEstimator,
    LegImuEstimator,
    MocapEstimator,
    Plant,
    Sensors,
    make_estimator,
)


@pytest.fixture(scope="module")
def recording():  # type: ignore[no-untyped-def]
    """1.5 s of the robot held by a joint PD on its encoders, pushed at 0.2 s; real sensors."""
    robot = load_robot("sarcos-lower-body")
    conditions = Conditions.real(seed=11)
    plant = Plant.from_robot(robot, conditions.plant)
    sensors = Sensors(plant, conditions.sensors)
    plant.reset(robot.reference_q)
    sensors.reset()
    plant.apply_push("pelvis", [60.0, 30.0, 0.0], start=0.2, duration=0.1)
    readings, true_velocity = [], []
    reading = sensors.read()
    for _ in range(1500):
        tau = (
            800.0 * (robot.reference_q[7:] - reading.joint_position) - 20.0 * reading.joint_velocity
        )
        plant.step(tau)
        reading = sensors.read()
        q, v = plant.true_q(), plant.true_v()
        readings.append(reading)
        true_velocity.append(pin.Quaternion(q[3:7]).toRotationMatrix() @ v[:3])
    plant.check_warnings()
    return robot, plant, readings, np.array(true_velocity)


def _velocity_errors(estimator, robot, readings, true_velocity) -> np.ndarray:  # type: ignore[no-untyped-def]
    estimator.reset(robot.reference_q)
    estimated = []
    for reading in readings:
        q, v = estimator.update(reading)
        estimated.append(pin.Quaternion(q[3:7]).toRotationMatrix() @ v[:3])
    return np.array(estimated) - true_velocity


def test_trajectory_has_base_motion(recording) -> None:  # type: ignore[no-untyped-def]
    _, _, _, true_velocity = recording
    assert np.abs(true_velocity).max() > 0.05


def test_paper_and_fused_estimators_track_base_velocity(recording) -> None:  # type: ignore[no-untyped-def]
    robot, plant, readings, true_velocity = recording
    feet = [c.frame for c in robot.contacts]
    paper = _velocity_errors(
        ImuIntegrationEstimator(robot.model, plant.imu_in_base()), robot, readings, true_velocity
    )
    fused = _velocity_errors(
        LegImuEstimator(robot.model, feet, plant.imu_in_base()), robot, readings, true_velocity
    )
    rms_paper = np.sqrt(np.mean(np.sum(paper**2, axis=1)))
    rms_fused = np.sqrt(np.mean(np.sum(fused**2, axis=1)))
    assert rms_paper < 0.03  # [m/s]; accel bias x decay time is the floor
    assert rms_fused < 0.012
    assert rms_fused < 0.7 * rms_paper


def test_fused_estimator_holds_base_position(recording) -> None:  # type: ignore[no-untyped-def]
    robot, plant, readings, _ = recording
    feet = [c.frame for c in robot.contacts]
    estimator = LegImuEstimator(robot.model, feet, plant.imu_in_base())
    estimator.reset(robot.reference_q)
    for reading in readings:
        q, _ = estimator.update(reading)
    np.testing.assert_allclose(q[:3], plant.true_q()[:3], atol=0.01)
    np.testing.assert_allclose(q[7:], plant.true_q()[7:], atol=1e-3)


def test_mocap_estimator_needs_mocap(recording) -> None:  # type: ignore[no-untyped-def]
    robot, _, readings, _ = recording
    estimator = MocapEstimator(robot.model)
    with pytest.raises(ConfigurationError, match="mocap"):
        estimator.update(readings[0])


def test_factory_and_config_errors() -> None:
    robot = load_robot("sarcos-lower-body")
    feet = [c.frame for c in robot.contacts]
    assert isinstance(
        make_estimator(EstimatorConfig(kind="leg_imu"), robot.model, feet), LegImuEstimator
    )
    with pytest.raises(ConfigurationError, match="unknown estimator"):
        EstimatorConfig(kind="kalman")  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="foot frame 'nope'"):
        LegImuEstimator(robot.model, ["nope"])


# ------------------------------------------------------------- noise filters
def test_joint_observer_follows_a_ramp_and_filters_encoder_noise() -> None:
    from hidyn.sim.estimation import JointObserver

    rng = np.random.default_rng(0)
    dt, n = 1e-3, 3000
    t = np.arange(n) * dt
    true_q = 0.2 * t  # a constant velocity of 0.2 rad/s
    measured = true_q + rng.normal(0.0, 6e-5, n)
    observer = JointObserver(1, acceleration_std=3.0, position_std=6e-5)
    observer.reset(measured[:1], np.zeros(1))
    velocity = np.array([observer.update(measured[k:k + 1], dt)[1][0] for k in range(1, n)])
    finite_difference = np.diff(measured) / dt
    settled = slice(500, None)
    assert abs(velocity[settled].mean() - 0.2) < 2e-3
    # the stationary Kalman gain filters the encoder noise far below finite differences
    assert velocity[settled].std() < 0.1 * finite_difference[settled].std()
    kq, kv = observer.gains(dt)
    assert 0 < kq < 1 and kv > 0
    # the planned acceleration drives the prediction: with the right input the observer
    # follows an accelerating joint without the lag it has without it
    accel = 5.0
    true_q = 0.5 * accel * t**2
    lagging, driven = JointObserver(1, 3.0, 6e-5), JointObserver(1, 3.0, 6e-5)
    for obs in (lagging, driven):
        obs.reset(true_q[:1], np.zeros(1))
    driven.u[:] = accel
    for k in range(1, n):
        v_lag = lagging.update(true_q[k:k + 1], dt)[1][0]
        v_drv = driven.update(true_q[k:k + 1], dt)[1][0]
    assert abs(v_drv - accel * t[-1]) < 1e-6 < abs(v_lag - accel * t[-1])


def test_joint_observer_gate_follows_an_unplanned_acceleration_and_not_the_noise() -> None:
    """An acceleration the plan does not know (a push) opens the innovation gate: the velocity
    lags far less than with the slow gains alone; encoder noise alone opens it (almost) never."""
    from hidyn.sim.estimation import JointObserver

    rng = np.random.default_rng(1)
    dt, n = 1e-3, 2000
    t = np.arange(n) * dt
    noise = rng.normal(0.0, 6e-5, n)
    quiet = JointObserver(1, 3.0, 6e-5, gate=4.5)
    quiet.reset(noise[:1], np.zeros(1))
    opened = 0
    for k in range(1, n):
        quiet.update(noise[k:k + 1], dt)
        opened += int(quiet.fast[0] > 0)
    assert opened < 0.01 * n
    accel = 20.0  # rad/s^2 for 0.1 s, unplanned
    true_q = 0.5 * accel * np.minimum(t, 0.1) ** 2 + accel * 0.1 * np.maximum(t - 0.1, 0.0)
    slow, gated = JointObserver(1, 3.0, 6e-5), JointObserver(1, 3.0, 6e-5, gate=4.5)
    for obs in (slow, gated):
        obs.reset(true_q[:1], np.zeros(1))
    for k in range(1, 100):
        v_slow = slow.update(true_q[k:k + 1], dt)[1][0]
        v_gated = gated.update(true_q[k:k + 1], dt)[1][0]
    true_v = accel * t[99]
    assert abs(v_gated - true_v) < 0.3 * abs(v_slow - true_v)
    assert gated.fast[0] > 0 and slow.fast[0] == 0


def test_filtered_estimator_is_what_real_conditions_use(recording) -> None:  # type: ignore[no-untyped-def]
    robot, _plant, readings, true_velocity = recording
    config = Conditions.real().estimator
    assert config == EstimatorConfig.filtered("leg_imu") and config.joint_velocity == "observer"
    estimator = make_estimator(config, robot.model, [c.frame for c in robot.contacts])
    estimator.set_planned_acceleration(np.zeros(robot.model.nv))  # the loop's call
    estimator.set_planned_acceleration(None)
    errors = _velocity_errors(estimator, robot, readings, true_velocity)
    assert np.isfinite(errors).all()
    estimator.reset(robot.reference_q)
    q, v = estimator.update(readings[0])
    assert np.isfinite(q).all() and np.isfinite(v).all()


def test_load_calibration_finds_an_unmodelled_weight() -> None:
    from hidyn.sim.estimation import LoadCalibration
    from hidyn.sim.sensors import SensorReadings

    mass, extra = 60.0, 2.0
    calibration = LoadCalibration(mass, duration=0.5, time_constant=0.02)
    identity = np.eye(3)

    def reading(t: float) -> SensorReadings:
        half = np.array([0.0, 0.0, (mass + extra) * 9.81 / 2, 0.0, 0.0, 0.0])
        return SensorReadings(time=t, joint_position=np.zeros(1), joint_velocity=np.zeros(1),
                              joint_torque=np.zeros(1), imu_angular_velocity=np.zeros(3),
                              imu_linear_acceleration=np.array([0.0, 0.0, 9.81]),
                              imu_orientation=np.array([0.0, 0.0, 0.0, 1.0]),
                              foot_wrench={"l": half, "r": half.copy()})

    for k in range(400):
        calibration.update(reading(k * 1e-3), {"l": identity, "r": identity})
    assert calibration.force == pytest.approx(extra * 9.81, rel=1e-3)
    frozen = calibration.force
    assert not calibration.finished(0.5) and calibration.finished(0.5001)
    calibration.update(reading(0.9), {"l": identity})  # after the calibration: frozen
    assert calibration.force == frozen
    assert LoadCalibration(mass, duration=0.0).finished(0.0)
    assert not LoadCalibration(mass, duration=0.5).finished(3.0)  # not started yet
    calibration.reset()
    assert calibration.force == 0.0
    with pytest.raises(ConfigurationError, match="LoadCalibration"):
        LoadCalibration(mass, duration=-1.0)


def test_filter_config_errors() -> None:
    with pytest.raises(ConfigurationError, match="joint_velocity"):
        EstimatorConfig(joint_velocity="kalman")  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="observer_acceleration_std"):
        EstimatorConfig(observer_acceleration_std=0.0)
    with pytest.raises(ConfigurationError, match="orientation_blend_time"):
        EstimatorConfig(orientation_blend_time=-1.0)


def test_joint_observer_gains_are_computed_once_per_period():
    """Tick-to-tick time differences of one nominal period differ in their last bits: they
    get the same gains, kept from the first."""
    from hidyn.sim.estimation import JointObserver

    observer = JointObserver(2, acceleration_std=3.0, position_std=6e-5)
    first = observer.gains(0.001)
    cached = observer._gain
    for dt in (0.0009999999999998899, 0.0009999999999999454, 0.001000000000000334):
        assert observer.gains(dt) == first
        assert observer._gain is cached  # not recomputed
    assert observer.gains(0.002) != first  # another period gets its own gains


def test_closed_form_gains_are_the_riccati_recursions_fixed_point():
    """Kalata's alpha-beta gains (closed form) against the filter's Riccati recursion over the
    periods and noises in use; and against the formula in 40 digits down to tracking indices
    of 1e-12 (no cancellation for the tiny nor the large)."""
    from decimal import Decimal, localcontext

    import reference_estimation as reference

    from hidyn.sim.estimation import stationary_gains

    periods = [*np.geomspace(1e-4, 2e-2, 9), 1e-3, 2e-3, 1.02e-3]
    for position_std in (6e-5, 1e-4):
        for acceleration_std in (3.0, 30.0, 50.0):
            for dt in periods:
                np.testing.assert_allclose(
                    stationary_gains(dt, acceleration_std, position_std),
                    reference.riccati_gains(dt, acceleration_std, position_std), rtol=1e-10,
                    atol=0.0, err_msg=f"dt {dt}, {acceleration_std}, {position_std}")
    with localcontext() as ctx:
        ctx.prec = 40
        for lam in (1e-12, 1e-8, 1e-4, 1.0, 1e3, 1e6):
            kq, kv, innovation = stationary_gains(1.0, lam, 1.0)  # dt = 1, std 1: lam itself
            x = Decimal(lam)
            root = (x * x + 8 * x).sqrt()
            alpha = -(x * x + 8 * x - (x + 4) * root) / 8
            beta = (x * x + 4 * x - x * root) / 4
            np.testing.assert_allclose([kq, kv, innovation],
                                       [float(alpha), float(beta), float((1 / (1 - alpha)).sqrt())],
                                       rtol=1e-14, atol=0.0, err_msg=f"lam {lam}")


def _interleaved_tick_costs(run_block, kinds, rounds: int = 5) -> dict:
    """Per-tick costs [ns] of ``run_block(kind)`` (a list of per-tick costs), the kinds
    interleaved block by block so that a loaded machine slows them alike."""
    costs: dict = {kind: [] for kind in kinds}
    for _ in range(rounds):
        for kind in kinds:
            costs[kind].extend(run_block(kind))
    return {kind: float(np.median(c)) for kind, c in costs.items()}


def _periods(kind: str, n: int, rng) -> np.ndarray:
    if kind == "fixed":
        return np.full(n, 1e-3)
    if kind == "alternating":  # 1 ms / 2 ms
        return np.where(np.arange(n) % 2 == 0, 1e-3, 2e-3)
    return 1e-3 + rng.uniform(-40e-6, 40e-6, n)  # a driver's clock: jittered by tens of us


# the per-tick cost with changing periods may exceed the fixed period's by this factor plus
# this allowance [ns]: the gains' closed form costs a few microseconds; the Riccati recursion
# it replaced cost milliseconds per change of the period
_COST_FACTOR, _COST_ALLOWANCE_NS = 3.0, 50_000


def test_joint_observer_tick_cost_does_not_depend_on_changing_periods():
    from hidyn.sim.estimation import JointObserver

    rng = np.random.default_rng(7)
    observer = JointObserver(12, 50.0, 1e-4, gate=3.0)
    observer.reset(np.zeros(12), np.zeros(12))
    positions = rng.normal(0.0, 1e-4, (64, 12))
    observer.update(positions[0], 1e-3)  # compiled kernels warm
    clock = time.perf_counter_ns

    def block(kind: str) -> list:
        out = []
        for k, dt in enumerate(_periods(kind, 64, rng)):
            start = clock()
            observer.update(positions[k], dt)
            out.append(clock() - start)
        return out

    cost = _interleaved_tick_costs(block, ("fixed", "alternating", "jittered"))
    for kind in ("alternating", "jittered"):
        assert cost[kind] <= _COST_FACTOR * cost["fixed"] + _COST_ALLOWANCE_NS, cost
    assert np.isfinite(observer.v).all()


@pytest.mark.parametrize("gate", [0.0, 6.0])
def test_estimator_tick_cost_does_not_depend_on_changing_periods(recording, gate) -> None:  # type: ignore[no-untyped-def]
    """The controller's default estimator (real conditions: the fused one with the joint
    observer), with and without the observer's gate, fed readings stamped 1 ms / 2 ms apart
    in turn and 1 ms +- tens of microseconds apart: its median tick costs about what it does
    at a fixed period."""
    import dataclasses

    robot, plant, readings, _ = recording
    config = dataclasses.replace(Conditions.real().estimator, observer_gate=gate)
    estimator = make_estimator(config, robot.model, [c.frame for c in robot.contacts],
                               plant.imu_in_base())
    estimator.reset(robot.reference_q)
    estimator.prepare(1e-3)  # as the loop does
    rng = np.random.default_rng(8)
    planned = np.zeros(robot.model.nv)
    for reading in readings[:5]:  # compiled kernels warm
        estimator.update(reading)
    clock = time.perf_counter_ns
    state = {"time": readings[4].time, "tick": 100}

    def block(kind: str) -> list:
        out = []
        for dt in _periods(kind, 60, rng):
            state["time"] += dt
            reading = dataclasses.replace(readings[state["tick"]], time=state["time"])
            state["tick"] += 1
            estimator.set_planned_acceleration(planned)
            start = clock()
            estimator.update(reading)
            out.append(clock() - start)
        return out

    cost = _interleaved_tick_costs(block, ("fixed", "alternating", "jittered"))
    for kind in ("alternating", "jittered"):
        assert cost[kind] <= _COST_FACTOR * cost["fixed"] + _COST_ALLOWANCE_NS, cost
    assert np.isfinite(estimator.v).all()


_NO_KERNEL_LOAD_IN_TICKS = r"""
import json

import numba
import numpy as np

import hidyn.sim.kernels as sim_kernels
from hidyn.model.robots import load_robot
from hidyn.sim import Conditions, EstimatorConfig, make_estimator
from hidyn.sim.sensors import SensorReadings
from hidyn.sim.shm import Layout, pack_readings, unpack_readings


def signatures():
    return {name: len(f.overloads) for name in dir(sim_kernels)
            if isinstance(f := getattr(sim_kernels, name), numba.core.registry.CPUDispatcher)}


robot = load_robot("sarcos-lower-body")
frames = tuple(c.frame for c in robot.contacts)
nv, nj = robot.model.nv, robot.model.nq - 7
real = Conditions.real().estimator
configs = [real, EstimatorConfig.filtered("leg_imu", observer_gate=6.0),
           EstimatorConfig.filtered("imu_integration"), EstimatorConfig(kind="leg_imu"),
           EstimatorConfig(kind="imu_integration")]
estimators = [make_estimator(c, robot.model, frames) for c in configs]
for e in estimators:
    e.reset(np.asarray(robot.reference_q, dtype=float))
before = signatures()
layout = Layout(nj=nj, na=robot.na, nc=len(frames))
block = np.zeros(layout.sample_size)
rng = np.random.default_rng(0)
for k in range(30):
    wrench = np.array([0.0, 0.0, 400.0 if k % 10 else 10.0, 0.0, 0.0, 0.0])
    r = SensorReadings(time=1e-3 * k + rng.uniform(0.0, 3e-5),
                       joint_position=np.asarray(robot.reference_q[7:]) + rng.normal(0, 1e-4, nj),
                       joint_velocity=rng.normal(0.0, 1e-2, nj), joint_torque=np.zeros(robot.na),
                       imu_angular_velocity=rng.normal(0.0, 1e-2, 3),
                       imu_linear_acceleration=np.array([0.0, 0.0, 9.81]),
                       imu_orientation=np.array([0.0, 0.0, 0.0, 1.0]),
                       foot_wrench={f: wrench for f in frames})
    pack_readings(block, k + 1, 0, r, frames)  # as a driver publishes it, and a controller
    readings = unpack_readings(block, layout, frames).readings  # reads it
    for e in estimators:
        e.set_planned_acceleration(rng.normal(0.0, 1.0, nv))
        e.update(readings)
print(json.dumps([before, signatures()]))
"""


def test_estimators_load_their_kernels_at_construction_not_in_a_tick():
    """A controller's process has no plant to load the compiled kernels
    (:func:`hidyn.sim.kernels.warm_up`); the estimators load theirs when they are built, so no
    tick of theirs (readings as they come over shared memory) compiles or loads one."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(root), *filter(None, [os.environ.get("PYTHONPATH")])]))
    result = subprocess.run([sys.executable, "-c", _NO_KERNEL_LOAD_IN_TICKS], capture_output=True,
                            text=True, env=env, timeout=600, check=False)
    assert result.returncode == 0, result.stderr[-3000:]
    before, after = json.loads(result.stdout.strip().splitlines()[-1])
    assert after == before
    assert all(before[name] > 0 for name in ("imu_to_base", "observer_update",
                                             "observer_update_gated", "imu_and_observed_joints",
                                             "leg_imu_fuse_kinematics", "transpose_times"))


# ------------------------------------------------- compiled kernels vs the numpy reference
@pytest.mark.parametrize("kind,filtered", [("leg_imu", True), ("imu_integration", True),
                                           ("leg_imu", False), ("imu_integration", False),
                                           ("leg_imu", "gated")])
def test_compiled_estimators_match_the_numpy_reference(recording, kind, filtered) -> None:  # type: ignore[no-untyped-def]
    """The estimators' arithmetic in kernels (IMU filters, joint observer with and without
    its gate, leg fusion) gives the former numpy implementation's (q, v) to round-off, tick by
    tick, through a reset."""
    import reference_estimation as reference

    robot, plant, readings, _ = recording
    feet = [c.frame for c in robot.contacts]
    gate = {"observer_gate": 3.0} if filtered == "gated" else {}
    config = (EstimatorConfig.filtered(kind, position_decay_time=2.0, **gate) if filtered
              else EstimatorConfig(kind=kind, position_decay_time=2.0))
    imu = plant.imu_in_base()
    if kind == "leg_imu":
        fast = LegImuEstimator(robot.model, feet, imu, config)
        slow = reference.LegImuEstimator(robot.model, feet, imu, config)
    else:
        fast = ImuIntegrationEstimator(robot.model, imu, config)
        slow = reference.ImuIntegrationEstimator(robot.model, imu, config)
    rng = np.random.default_rng(3)
    for estimator in (fast, slow):
        estimator.reset(robot.reference_q)
    for k, reading in enumerate(readings):
        if k == 900:  # a restart mid-run (the loop's recovery from a bad estimate)
            q_restart, v_restart = slow.q.copy(), slow.v.copy()
            fast.reset(q_restart, v_restart)
            slow.reset(q_restart, v_restart)
        qdd = None if k % 7 == 3 else rng.normal(0.0, 2.0, robot.model.nv)
        fast.set_planned_acceleration(qdd)
        slow.set_planned_acceleration(qdd)
        q_fast, v_fast = fast.update(reading)
        q_slow, v_slow = slow.update(reading)
        np.testing.assert_allclose(q_fast, q_slow, rtol=0.0, atol=1e-12)
        np.testing.assert_allclose(v_fast, v_slow, rtol=0.0, atol=1e-12)
        if gate and fast.joint_observer.fast.any():
            gate["opened"] = True
    assert not gate or gate.get("opened")  # the gated observer's fast gains were used
    if kind == "leg_imu":
        assert fast.stance_feet(readings[-1]) == slow.stance_feet(readings[-1])


def test_rotation_kernels_match_pinocchio() -> None:
    from hidyn.sim import kernels

    rng = np.random.default_rng(5)
    out3, out33, out4 = np.zeros(3), np.zeros((3, 3)), np.zeros(4)
    for k in range(3000):
        # small (the filters' corrections), tiny (the Taylor branches), large and near pi
        scale = (1e-3, 1e-6, 1.0, 1e-9)[k % 4]
        w = rng.normal(0.0, scale, 3)
        if k % 50 == 0:
            w = w / np.linalg.norm(w) * (np.pi - rng.uniform(0.0, 1e-3))
        kernels.exp3(w[0], w[1], w[2], out33)
        R = pin.exp3(w)
        np.testing.assert_allclose(out33, R, rtol=0.0, atol=1e-15)
        kernels.log3(R, out3)
        np.testing.assert_allclose(out3, pin.log3(R), rtol=0.0, atol=1e-13)
        quat = pin.Quaternion(R)
        kernels.matrix_to_quat(R, out4)
        np.testing.assert_allclose(out4, quat.coeffs(), rtol=0.0, atol=1e-15)
        x, y, z, s = quat.coeffs()
        kernels.quat_to_matrix(x, y, z, s, out33)
        np.testing.assert_allclose(out33, quat.toRotationMatrix(), rtol=0.0, atol=1e-15)


def test_estimators_refuse_imu_readings_of_the_wrong_size(recording) -> None:  # type: ignore[no-untyped-def]
    import dataclasses

    from hidyn.errors import InputShapeError

    robot, plant, readings, _ = recording
    estimator = LegImuEstimator(robot.model, [c.frame for c in robot.contacts], plant.imu_in_base(),
                                EstimatorConfig.filtered("leg_imu"))
    estimator.reset(robot.reference_q)
    estimator.update(readings[0])
    with pytest.raises(InputShapeError, match="IMU"):
        estimator.update(dataclasses.replace(readings[1], imu_angular_velocity=np.zeros(2)))
    with pytest.raises(InputShapeError, match="joint positions"):
        estimator.update(dataclasses.replace(readings[1], joint_position=np.zeros(3)))


def test_non_finite_planned_accelerations_are_ignored() -> None:
    robot = load_robot("sarcos-lower-body")
    estimator = LegImuEstimator(robot.model, [c.frame for c in robot.contacts],
                                config=EstimatorConfig.filtered("leg_imu"))
    qdd = np.full(robot.model.nv, 0.5)
    estimator.set_planned_acceleration(qdd)
    assert (estimator.joint_observer.u == 0.5).all()
    for bad in (np.nan, np.inf):
        qdd[9] = bad
        estimator.set_planned_acceleration(qdd)
        assert (estimator.joint_observer.u == 0.0).all()
    qdd[9] = 1e200  # finite, though its square overflows: kept
    with np.errstate(over="ignore"):
        estimator.set_planned_acceleration(qdd)
    assert estimator.joint_observer.u[3] == 1e200
    estimator.set_planned_acceleration(np.zeros(3))  # wrong size: none
    assert (estimator.joint_observer.u == 0.0).all()


def test_read_only_readings_compile_no_kernel(recording) -> None:  # type: ignore[no-untyped-def]
    import dataclasses

    import numba

    import hidyn.sim.kernels as sim_kernels

    robot, plant, readings, _ = recording
    estimator = LegImuEstimator(robot.model, [c.frame for c in robot.contacts], plant.imu_in_base(),
                                EstimatorConfig.filtered("leg_imu"))
    estimator.reset(robot.reference_q)
    estimator.update(readings[0])

    def signatures() -> dict[str, int]:
        return {name: len(f.overloads) for name in dir(sim_kernels)
                if isinstance(f := getattr(sim_kernels, name), numba.core.registry.CPUDispatcher)}

    before = signatures()
    fields = {}
    for name in ("joint_position", "imu_orientation", "imu_angular_velocity",
                 "imu_linear_acceleration"):
        value = getattr(readings[1], name).copy()
        value.setflags(write=False)  # e.g. np.frombuffer of a received message
        fields[name] = value
    q, v = estimator.update(dataclasses.replace(readings[1], **fields))
    assert np.isfinite(q).all() and np.isfinite(v).all()
    assert signatures() == before


def test_stance_feet_kinematics_is_pinocchios() -> None:
    """The fused estimator's compiled sole positions and velocities are Pinocchio's
    (``(oMi * placement).translation``, ``getFrameVelocity(..., LOCAL_WORLD_ALIGNED).linear``)
    to a few ulps, for random joints, sole placements and states; feet not in stance are left
    alone."""
    from hidyn.model.addresses import address_table
    from hidyn.sim import kernels

    model = load_robot("sarcos-lower-body").model
    data = model.createData()
    rng = np.random.default_rng(5)
    stance = np.array([True, False, True])
    for _ in range(100):
        q = pin.integrate(model, pin.neutral(model), rng.normal(0.0, 1.0, model.nv))
        v = rng.normal(0.0, 3.0, model.nv)
        pin.forwardKinematics(model, data, q, v)
        joints = [int(j) for j in rng.integers(1, model.njoints, size=3)]
        soles = [pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(0.0, 0.2, 3)) for _ in joints]
        views = [x for j in joints for x in (data.oMi[j].rotation, data.oMi[j].translation,
                                             data.v[j].vector)]
        addr, dims = address_table(views, [True, False, False] * len(joints))
        offsets, velocity = np.full((3, 3), 7.0), np.full((3, 3), 7.0)
        kernels.stance_feet_kinematics(addr, dims, np.array([s.translation for s in soles]),
                                       stance, offsets, velocity)
        for k, (j, sole) in enumerate(zip(joints, soles)):
            if not stance[k]:
                assert (offsets[k] == 7.0).all() and (velocity[k] == 7.0).all()
                continue
            position = (data.oMi[j] * sole).translation
            linear = pin.getFrameVelocity(model, data, j, sole, pin.LOCAL_WORLD_ALIGNED).linear
            np.testing.assert_allclose(offsets[k], position, rtol=1e-14,
                                       atol=1e-15 * np.abs(position).max())
            np.testing.assert_allclose(velocity[k], linear, rtol=1e-14,
                                       atol=1e-15 * np.abs(linear).max())
