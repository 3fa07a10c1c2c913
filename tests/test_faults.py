"""Faults of hidyn.sim.faults (installed by hidyn.experiments.wiring) in short closed-loop runs
(Sarcos lower body, real conditions).

Each run stands 1.0 s with the fault from 0.3 s; the robot must keep its balance (no fall, CoM
within 3 cm of where it started), every commanded torque must stay finite and within the
limits, the controller's modes are reported and no MuJoCo warning is raised.
Real conditions already add 2 kg to the pelvis; +10 % plant mass comes on top of that.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from hidyn.errors import ConfigurationError, FrameNotFoundError, HidynError
from hidyn.experiments.metrics import detect_fall
from hidyn.experiments.scenarios import ScenarioOptions, fault_config, make_loop
from hidyn.experiments.wiring import apply_faults
from hidyn.model.robots import load_robot
from hidyn.sim.faults import (
    SATURABLE,
    FaultConfig,
    ForceSpike,
    ImuBiasStep,
    SensorDropout,
    TorqueSaturation,
    saturable_joints,
)
from hidyn.sim.sensor_guard import GuardedSensors

MODES = {"ok", "degraded", "hold", "damping"}

FAULTS = {
    "dropout_freeze": FaultConfig(dropouts=SensorDropout(0.3, 15, "freeze")),
    "dropout_nan_guarded": FaultConfig(dropouts=SensorDropout(0.3, 10, "nan")),
    "ft_spike": FaultConfig(force_spikes=ForceSpike(0.3, 5, force=(40.0, -40.0, 400.0))),
    "imu_bias_step": FaultConfig(imu_bias_steps=ImuBiasStep(0.3)),
    "torque_saturated_joint": FaultConfig(saturations=TorqueSaturation("left_hip_aa", 5.0, 0.3)),
    "two_cycle_delay": FaultConfig(extra_delay_ticks=2),
    "mass_minus_10pct": FaultConfig(mass_scale=0.9),
    "mass_plus_10pct": FaultConfig(mass_scale=1.1),
}


def _run(faults: FaultConfig, duration: float = 1.0):
    loop = make_loop(ScenarioOptions(), "table2-balance")
    installed = apply_faults(loop, faults)
    reason = loop.run(duration, stop=detect_fall)
    return loop, installed, reason


def _assert_safe_torques(loop):
    tau = loop.log.arrays()["tau_des"]
    assert np.isfinite(tau).all()
    assert (np.abs(tau) <= np.asarray(loop.robot.torque_limits) + 1e-9).all()
    assert loop.log.mode and set(loop.log.mode) <= MODES


@pytest.mark.parametrize("name", list(FAULTS))
def test_robot_keeps_balance_under_fault(name):
    loop, installed, reason = _run(FAULTS[name])
    assert reason == "", reason
    a = loop.log.arrays()
    assert a["t"][-1] >= 0.99
    assert np.linalg.norm(a["com"] - a["com"][0], axis=1).max() < 0.03
    _assert_safe_torques(loop)
    assert loop.plant.warnings() == []
    summary = installed.summary()
    assert summary["faults"] == FAULTS[name].describe()
    if FAULTS[name].dropouts:
        assert summary["injected_ticks"]["dropout"] == FAULTS[name].dropouts[0].ticks
        assert summary["guard_substituted_ticks"] == FAULTS[name].dropouts[0].ticks
    if FAULTS[name].saturations:
        assert installed.saturated == {"left_hip_aa": 5.0}
        assert np.abs(np.asarray(loop.log.tau_applied)[:, 1]).max() <= 5.0 + 1e-9


@pytest.mark.parametrize("mass_scale", [1.0, 1.1])
def test_pelvis_stays_upright_under_unmodelled_load(mass_scale):
    # regression: with the posture's base rows at the joint rows' weight 0.1 the angular-momentum
    # rows of the same level vetoed the slow correction; the unmodelled 2 kg on the pelvis
    # tipped it back by 14 degrees in 3 s (26 in 10 s) and pushes then tipped it over
    loop, _, reason = _run(FaultConfig(mass_scale=mass_scale), duration=3.0)
    assert reason == "", reason
    x, y = loop.plant.true_q()[3:5]  # Pinocchio quaternion (x, y, z, w)
    tilt = np.degrees(np.arccos(np.clip(1 - 2 * (x * x + y * y), -1, 1)))  # of the pelvis z axis
    assert tilt < 4.0, f"pelvis tilted by {tilt:.1f} degrees"
    _assert_safe_torques(loop)


def test_unguarded_nan_dropout_is_caught_by_the_loop_never_an_exception():
    # without the guard the NaN readings reach the estimator; the loop keeps the last valid
    # estimate and restarts the estimator from it, so the controller never sees a NaN and
    # the estimator is not poisoned for good (the IMU-integration state would stay NaN)
    loop, installed, reason = _run(FaultConfig(dropouts=SensorDropout(0.3, 3, "nan"), guard=False),
                                   duration=0.45)
    assert installed.guard is None
    assert loop.estimator_faults >= 3
    assert "non-finite" in loop.last_estimator_problem or "NaN" in loop.last_estimator_problem
    assert set(loop.log.mode) <= {"ok", "degraded"}
    assert np.isfinite(loop.estimator.q).all() and np.isfinite(loop.estimator.v).all()
    _assert_safe_torques(loop)
    assert reason == ""


def test_guard_gives_up_after_its_hold_and_passes_the_fault_on():
    loop, installed, _ = _run(FaultConfig(dropouts=SensorDropout(0.3, 30, "nan"), guard_hold_ticks=4),
                              duration=0.36)
    assert installed.guard.substituted_ticks == 4
    assert installed.guard.passed_invalid_ticks > 0
    assert "NaN" in installed.guard.last_problem
    # what the guard passes on is then caught by the loop's estimate check
    assert loop.estimator_faults > 0
    _assert_safe_torques(loop)


class _Scripted:
    """Sensors returning prepared readings (for the guard's unit tests)."""

    def __init__(self, readings):
        self.readings = list(readings)

    def reset(self):
        self.k = 0

    def read(self):
        r = self.readings[self.k]
        self.k += 1
        return r


def _readings(t, **changes):
    import dataclasses

    from hidyn.sim.sensors import SensorReadings

    base = SensorReadings(time=t, joint_position=np.zeros(3), joint_velocity=np.zeros(3),
                          joint_torque=np.zeros(3), imu_angular_velocity=np.zeros(3),
                          imu_linear_acceleration=np.array([0, 0, 9.81]),
                          imu_orientation=np.array([0, 0, 0, 1.0]),
                          foot_wrench={"l": np.arange(6.0), "r": np.arange(6.0)})
    return dataclasses.replace(base, **changes)


def test_guard_replaces_wrong_shape_nan_and_non_unit_quaternion():
    good = _readings(0.0, joint_position=np.array([0.1, 0.2, 0.3]))
    bad = [
        _readings(0.001, joint_position=np.zeros(4)),
        _readings(0.002, imu_angular_velocity=np.array([np.nan, 0, 0])),
        _readings(0.003, imu_orientation=np.array([0, 0, 0, 2.0])),
        _readings(0.004, foot_wrench={"l": np.full(6, np.inf), "r": np.zeros(5)}),
    ]
    guard = GuardedSensors(_Scripted([good, *bad]))
    first = guard.read()
    assert guard.problem == "" and first.time == good.time
    r = guard.read()
    assert "joint_position has shape (4,), expected (3,)" in guard.problem
    np.testing.assert_array_equal(r.joint_position, [0.1, 0.2, 0.3])
    r = guard.read()
    assert "imu_angular_velocity holds NaN or inf" in guard.problem
    assert np.isfinite(r.imu_angular_velocity).all()
    r = guard.read()
    assert "not a unit quaternion (norm 2.0000)" in guard.problem
    np.testing.assert_array_equal(r.imu_orientation, [0, 0, 0, 1.0])
    r = guard.read()
    assert "foot_wrench['l'] invalid" in guard.problem and "foot_wrench['r'] invalid" in guard.problem
    np.testing.assert_array_equal(r.foot_wrench["l"], np.arange(6.0))
    assert guard.substituted_ticks == 4


@pytest.mark.parametrize("make, error, message", [
    (lambda: SensorDropout(mode="zero"), ConfigurationError, "must be 'freeze' or 'nan'"),
    (lambda: SensorDropout(ticks=-1), ConfigurationError, "SensorDropout.ticks must be a finite number >= 0"),
    (lambda: ForceSpike(force=(1.0, 2.0)), ConfigurationError, "ForceSpike.force must be 3 finite numbers"),
    (lambda: ImuBiasStep(gyro=(np.nan, 0, 0)), ConfigurationError, "ImuBiasStep.gyro must be 3 finite"),
    (lambda: TorqueSaturation(limit=-1.0), ConfigurationError, "TorqueSaturation.limit must be"),
    (lambda: FaultConfig(mass_scale=3.0), ConfigurationError, r"mass_scale must be in \[0.5, 2\]"),
    (lambda: FaultConfig(extra_delay_ticks=1.5), ConfigurationError, "extra_delay_ticks must be an integer"),
    (lambda: FaultConfig(dropouts=(ForceSpike(),)), ConfigurationError, "must hold SensorDropout"),
])
def test_fault_config_validation(make, error, message):
    with pytest.raises(error, match=message):
        make()


def test_unknown_saturated_joint_or_foot_lists_the_valid_names():
    loop = make_loop(ScenarioOptions(), "table2-balance")
    with pytest.raises(FrameNotFoundError, match=r"no actuated joint 'left_elbow'; joints: \[.*'left_knee'"):
        apply_faults(loop, FaultConfig(saturations=TorqueSaturation("left_elbow")))
    with pytest.raises(HidynError, match=r"no sole frame 'left_toe'; sole frames: \["):
        apply_faults(loop, FaultConfig(force_spikes=ForceSpike(foot="left_toe")))


def test_random_faults_saturate_the_robots_own_joints():
    """``--faults random`` on a robot that is not a Sarcos: every drawn saturation names one of
    its actuated joints (it used to draw from a Sarcos table, and installing it raised)."""
    robot = load_robot("talos-legs")
    drawn = []
    for seed in range(20):
        opts = ScenarioOptions(robot="talos-legs", faults="random", seed=seed, duration=60.0)
        drawn += [s.joint for s in fault_config(opts, SimpleNamespace(robot=robot)).saturations]
    assert drawn, "no seed drew a saturation"
    assert set(drawn) <= set(robot.actuated_joint_names), drawn
    limits = dict(zip(robot.actuated_joint_names, robot.torque_limits, strict=True))
    sarcos = load_robot("sarcos-lower-body")
    assert saturable_joints(sarcos.actuated_joint_names, sarcos.torque_limits) == SATURABLE
    for joint, limit in saturable_joints(robot.actuated_joint_names, robot.torque_limits).items():
        assert limit == pytest.approx(0.1 * limits[joint])


def test_random_faults_install_on_another_robot():
    seed = next(s for s in range(50) if fault_config(
        ScenarioOptions(robot="talos-legs", faults="random", seed=s, duration=3.0),
        SimpleNamespace(robot=load_robot("talos-legs"))).saturations)
    loop = make_loop(ScenarioOptions(robot="talos-legs", faults="random", seed=seed, duration=3.0),
                     "table2-balance")
    assert loop.faults is not None and loop.faults.saturations
