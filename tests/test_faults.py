"""Faults of hidyn.sim.faults (installed by hidyn.experiments.wiring), checked where they land.

Short closed-loop runs (Sarcos lower body, real conditions, table2-balance) record three
streams of readings: as the sensors took them, after the fault injection (beneath the sensor
guard) and as the controller got them (above it), and the state estimate the controller was
given. A sensor fault must show in the readings the controller got at the stated ticks with
the stated magnitude and nowhere else; a plant fault in the torques the plant applied (delay,
saturation) or in the plant's masses. The controller's answer is checked too: its modes, the
guard's or the loop's fallback, the recovery afterwards and the robot standing.

The timed faults start at 0.55 s, after the load calibration of the first 0.5 s (which reads
the F/T sensors). An unfaulted run with the same seed is the reference: up to a sensor fault
both runs compute the same thing, so their commands agree bit for bit until the fault's first
tick. Real conditions already add 2 kg to the pelvis; a plant mass factor comes on top of it.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
import pytest

from hidyn.controller.output import ControlMode
from hidyn.errors import ConfigurationError, FrameNotFoundError, HidynError
from hidyn.experiments.loop import ClosedLoop
from hidyn.experiments.metrics import detect_fall
from hidyn.experiments.scenarios import ScenarioOptions, fault_config, make_loop
from hidyn.experiments.wiring import InstalledFaults, apply_faults
from hidyn.model.robots import load_robot
from hidyn.sim.faults import (
    SATURABLE,
    FaultConfig,
    ForceSpike,
    ImuBiasStep,
    SensorDropout,
    TorqueSaturation,
    random_faults,
    saturable_joints,
)
from hidyn.sim.sensor_guard import GuardedSensors

DT = 0.001  # the control period of the runs [s]
START = 0.55  # [s] the timed faults' start
K0 = round(START / DT)  # its tick
RUN = 0.75  # [s] one run
FEET = ("left_sole", "right_sole")
FIELDS = ("time", "joint_position", "joint_velocity", "joint_torque", "imu_angular_velocity",
          "imu_linear_acceleration", "imu_orientation") + tuple(f"wrench:{f}" for f in FEET)
OK = {ControlMode.OK}


class _Tap:
    """Sensors wrapper keeping a copy of every reading it passes on."""

    def __init__(self, inner):
        self.inner = inner
        self.readings = []

    def reset(self):
        self.inner.reset()
        self.readings = []

    def read(self):
        r = self.inner.read()
        self.readings.append(copy.deepcopy(r))
        return r


def _stack(readings) -> dict[str, np.ndarray]:
    """Readings as one array per field (ticks first; "wrench:<sole>" for the F/T sensors)."""
    out = {name: np.array([getattr(r, name) for r in readings], dtype=float)
           for name in FIELDS if not name.startswith("wrench:")}
    for foot in FEET:
        out[f"wrench:{foot}"] = np.array([r.foot_wrench[foot] for r in readings], dtype=float)
    return out


@dataclass
class _Run:
    loop: ClosedLoop
    installed: InstalledFaults
    reason: str
    measured: dict  # the readings as the sensors took them
    injected: dict  # after the fault injection, beneath the guard
    got: dict  # what the controller read
    q: np.ndarray  # (ticks, nq) the configuration the controller was given
    v: np.ndarray  # (ticks, nv) and the velocity

    def log(self, key: str) -> np.ndarray:
        return self.loop.log.arrays()[key]


_RUNS: dict = {}
NO_FAULTS = FaultConfig()
KICK = 5.0  # [N m] added to every joint's command at one tick (the delay's probe)


def _run(faults: FaultConfig = NO_FAULTS, duration: float = RUN,
         kick_tick: int | None = None) -> _Run:
    """One run with ``faults`` (memoised: the unfaulted one is every test's reference);
    ``kick_tick``: the command of that tick gets :data:`KICK` on every joint."""
    key = (faults, duration, kick_tick)
    if key not in _RUNS:
        loop = make_loop(ScenarioOptions(balance="paper"), "table2-balance")
        installed = apply_faults(loop, faults)
        measured = _Tap(installed.sensors.inner)
        installed.sensors.inner = measured
        injected = _Tap(installed.sensors)
        if installed.guard is not None:
            installed.guard.inner = injected
            got = _Tap(loop.sensors)
        else:
            got = injected
        loop.sensors = got
        states = []
        step = loop.controller.step

        def recorded_step(q, v, t=0.0):
            states.append((np.array(q, dtype=float), np.array(v, dtype=float)))
            return step(q, v, t)

        loop.controller.step = recorded_step
        if kick_tick is not None:
            write = loop.io.write
            loop.io.write = lambda tau, seq=-1: write(tau + KICK if loop.tick == kick_tick else tau,
                                                      seq)
        reason = loop.run(duration, stop=detect_fall)
        _RUNS[key] = _Run(loop, installed, reason, _stack(measured.readings),
                          _stack(injected.readings), _stack(got.readings),
                          np.array([q for q, _ in states]), np.array([v for _, v in states]))
    return _RUNS[key]


def _first_difference(a: np.ndarray, b: np.ndarray) -> int:
    """The first row in which two logs differ (their length if none)."""
    rows = np.flatnonzero((a != b).reshape(len(a), -1).any(axis=1))
    return int(rows[0]) if rows.size else len(a)


def _assert_readings(actual: dict, expected: dict) -> None:
    """Every field, to rounding (the guard renormalises the orientation; a fault adds to
    values of a few hundred at most)."""
    for name in FIELDS:
        np.testing.assert_allclose(actual[name], expected[name], rtol=1e-13, atol=1e-12,
                                   equal_nan=True, err_msg=name)


def _assert_stands(run: _Run, duration: float = RUN, com_tolerance: float = 0.03) -> None:
    """The run went to its end without a fall, the CoM within ``com_tolerance`` [m] of where
    it started, every command finite and within the limits, no MuJoCo warning."""
    assert run.reason == "", run.reason
    a = run.loop.log.arrays()
    assert len(a["t"]) == round(duration / DT)
    assert np.linalg.norm(a["com"] - a["com"][0], axis=1).max() < com_tolerance
    assert np.isfinite(a["tau_des"]).all()
    assert (np.abs(a["tau_des"]) <= np.asarray(run.loop.robot.torque_limits) + 1e-9).all()
    assert run.loop.plant.warnings() == []


# ----------------------------------------------------------------------------- dropouts
def test_frozen_readings_reach_the_controller_at_the_stated_ticks_and_the_guard_bridges_them():
    ticks = 15
    run, clean = _run(FaultConfig(dropouts=SensorDropout(START, ticks, "freeze"))), _run()
    window = slice(K0, K0 + ticks)
    expected = {name: x.copy() for name, x in run.measured.items()}
    for x in expected.values():
        x[window] = x[K0 - 1]  # the last reading, time stamp included, for exactly `ticks`
    _assert_readings(run.injected, expected)
    _assert_readings(run.got, expected)  # the guard passes them on, flagged stale
    guard = run.installed.guard
    assert run.installed.sensors.injected["dropout"] == ticks
    assert (guard.stale_ticks, guard.substituted_ticks, guard.passed_invalid_ticks) == (ticks, ticks, 0)
    assert guard.problem == ""  # fresh readings again after the window
    # the controller acts on them from the first frozen tick, in its normal mode, and the
    # robot stands
    assert _first_difference(run.log("tau_des"), clean.log("tau_des")) == K0
    assert set(run.loop.log.mode) == OK and run.loop.estimator_faults == 0
    _assert_stands(run)


def test_nan_readings_are_replaced_by_the_last_valid_ones_for_the_stated_ticks():
    ticks = 10
    run, clean = _run(FaultConfig(dropouts=SensorDropout(START, ticks, "nan"))), _run()
    window = slice(K0, K0 + ticks)
    injected = {name: x.copy() for name, x in run.measured.items()}
    got = {name: x.copy() for name, x in run.measured.items()}
    for name in FIELDS:
        if name != "time":  # the time stamps stay true
            injected[name][window] = np.nan
            got[name][window] = got[name][K0 - 1]
    _assert_readings(run.injected, injected)
    _assert_readings(run.got, got)
    guard = run.installed.guard
    assert run.installed.sensors.injected["dropout"] == ticks
    assert (guard.substituted_ticks, guard.stale_ticks, guard.passed_invalid_ticks) == (ticks, 0, 0)
    assert "NaN" in guard.last_problem and guard.problem == ""
    assert np.isfinite(run.q).all() and np.isfinite(run.v).all()
    assert _first_difference(run.log("tau_des"), clean.log("tau_des")) == K0
    assert set(run.loop.log.mode) == OK and run.loop.estimator_faults == 0
    _assert_stands(run)


def test_guard_gives_up_after_its_hold_and_the_loop_keeps_the_last_estimate():
    # 30 NaN ticks from 0.3 s, a hold of 4: the guard bridges 4, then passes the NaNs on;
    # the loop's estimate check keeps the last valid estimate for the remaining 26
    start, ticks, hold = 300, 30, 4
    run = _run(FaultConfig(dropouts=SensorDropout(start * DT, ticks, "nan"), guard_hold_ticks=hold),
               duration=0.35)
    guard = run.installed.guard
    assert (guard.substituted_ticks, guard.passed_invalid_ticks) == (hold, ticks - hold)
    assert "NaN" in guard.last_problem
    wrench = run.got["wrench:left_sole"]
    np.testing.assert_array_equal(wrench[start:start + hold], run.measured["wrench:left_sole"][[start - 1] * hold])
    assert np.isnan(wrench[start + hold:start + ticks]).all()
    np.testing.assert_array_equal(wrench[start + ticks:], run.measured["wrench:left_sole"][start + ticks:])
    assert run.loop.estimator_faults == ticks - hold
    last = start + hold - 1  # the last tick with a valid estimate
    np.testing.assert_array_equal(run.q[last + 1:start + ticks], run.q[[last] * (ticks - hold)])
    np.testing.assert_array_equal(run.v[last + 1:start + ticks], run.v[[last] * (ticks - hold)])
    assert np.isfinite(run.q).all() and np.isfinite(run.v).all()
    assert set(run.loop.log.mode) == OK
    _assert_stands(run, duration=0.35)


def test_unguarded_nan_dropout_is_caught_by_the_loop_never_an_exception():
    # without the guard the NaN readings reach the estimator; the loop keeps the last valid
    # estimate and restarts the estimator from it, so the controller never sees a NaN and
    # the estimator is not poisoned for good (the IMU-integration state would stay NaN)
    start, ticks = 300, 3
    run = _run(FaultConfig(dropouts=SensorDropout(start * DT, ticks, "nan"), guard=False),
               duration=0.35)
    assert run.installed.guard is None
    assert np.isnan(run.got["imu_angular_velocity"][start:start + ticks]).all()
    assert np.isfinite(run.got["imu_angular_velocity"][start + ticks:]).all()
    assert run.loop.estimator_faults == ticks
    problem = run.loop.last_estimator_problem
    assert "non-finite" in problem or "NaN" in problem
    np.testing.assert_array_equal(run.q[start:start + ticks], run.q[[start - 1] * ticks])
    assert np.isfinite(run.q).all() and np.isfinite(run.v).all()
    assert np.isfinite(run.loop.estimator.q).all() and np.isfinite(run.loop.estimator.v).all()
    assert set(run.loop.log.mode) == OK
    _assert_stands(run, duration=0.35)


# ------------------------------------------------------------------------- F/T spikes
def test_force_spikes_appear_in_the_readings_at_the_stated_ticks_and_feet():
    both = ForceSpike(START, 5, force=(40.0, -40.0, 400.0), torque=(15.0, 15.0, 5.0))
    left = ForceSpike(START + 0.05, 3, force=(-30.0, 20.0, -150.0), torque=(-5.0, 8.0, 2.0),
                      foot="left_sole")
    run, clean = _run(FaultConfig(force_spikes=(both, left))), _run()
    expected = {name: x.copy() for name, x in run.measured.items()}
    for spike, k in ((both, K0), (left, K0 + 50)):
        for foot in FEET if spike.foot is None else (spike.foot,):
            expected[f"wrench:{foot}"][k:k + spike.ticks] += np.r_[spike.force, spike.torque]
    _assert_readings(run.got, expected)
    np.testing.assert_allclose(run.got["wrench:right_sole"][K0] - run.measured["wrench:right_sole"][K0],
                               [40.0, -40.0, 400.0, 15.0, 15.0, 5.0], atol=1e-12)
    assert run.installed.sensors.injected["spike"] == 8
    # the controller's estimator weighs the legs by the measured normal forces, nothing more:
    # the command changes from the spike's first tick, by little, in the normal mode
    assert _first_difference(run.log("tau_des"), clean.log("tau_des")) == K0
    assert np.abs(run.log("tau_des") - clean.log("tau_des")).max() < 0.1  # [N m] (0.009 as run)
    assert set(run.loop.log.mode) == OK
    _assert_stands(run)


# ---------------------------------------------------------------------------- IMU bias
def test_imu_bias_steps_shift_gyro_and_accelerometer_from_the_stated_time():
    # one step of 0.1 s from 0.55 s (as random_faults draws them: with a duration) and one to
    # the end from 0.6 s: their biases add up while they overlap
    first = ImuBiasStep(START, gyro=(0.01, -0.01, 0.005), accel=(0.1, -0.1, 0.05), duration=0.1)
    second = ImuBiasStep(START + 0.05, gyro=(-0.004, 0.006, 0.002), accel=(0.05, 0.08, -0.1))
    run, clean = _run(FaultConfig(imu_bias_steps=(first, second))), _run()
    expected = {name: x.copy() for name, x in run.measured.items()}
    for bias, rows in ((first, slice(K0, K0 + 100)), (second, slice(K0 + 50, None))):
        expected["imu_angular_velocity"][rows] += bias.gyro
        expected["imu_linear_acceleration"][rows] += bias.accel
    _assert_readings(run.got, expected)
    assert run.installed.sensors.injected["imu_bias"] == round((RUN - START) / DT)
    # the estimator passes the gyro bias on to the base's angular velocity (IMU axes = base
    # axes on this robot); the controller acts on it from the first tick, in its normal mode
    shift = (run.v - clean.v)[K0 + 10:K0 + 50, 3:6].mean(axis=0)
    gyro = np.asarray(first.gyro)
    assert shift @ gyro > 0.3 * gyro @ gyro, shift
    assert _first_difference(run.log("tau_des"), clean.log("tau_des")) == K0
    assert set(run.loop.log.mode) == OK
    _assert_stands(run)


# ----------------------------------------------------------------------- saturation
def test_saturated_joints_apply_at_most_their_limit_while_the_controller_asks_for_more():
    # standing needs about 11.5 N m at each ankle_fe: both limits bite; one for 0.1 s (as
    # random_faults draws them), one to the end
    brief = TorqueSaturation("left_ankle_fe", 5.0, START, 0.1)
    lasting = TorqueSaturation("right_ankle_fe", 8.0, START + 0.05)
    run, clean = _run(FaultConfig(saturations=(brief, lasting))), _run()
    names = list(run.loop.robot.actuated_joint_names)
    applied, commanded = np.abs(run.log("tau_applied")), np.abs(run.log("tau_des"))
    for s, begin, end in ((brief, K0, K0 + 100), (lasting, K0 + 50, len(applied))):
        k = names.index(s.joint)
        assert applied[begin:end, k].max() <= s.limit + 1e-9
        assert applied[begin - 1, k] > s.limit  # not before
        assert commanded[begin:end, k].max() > s.limit + 1.0  # the controller is not told
    after = applied[K0 + 100:K0 + 120, names.index("left_ankle_fe")]
    assert after[0] > 5.0 and after.max() > 6.0  # and not after
    assert run.installed.saturated == {"right_ankle_fe": 8.0}
    limits = np.asarray(run.loop.robot.torque_limits, dtype=float)
    np.testing.assert_array_equal(run.loop.controller.safe_command.limits, limits)
    np.testing.assert_array_equal(np.delete(run.loop.plant.torque_limits, names.index("right_ankle_fe")),
                                  np.delete(limits, names.index("right_ankle_fe")))
    assert _first_difference(run.log("tau_applied"), clean.log("tau_applied")) == K0
    assert set(run.loop.log.mode) == OK
    _assert_stands(run)


# --------------------------------------------------------------------------- delay
def test_extra_delay_shifts_the_applied_commands_by_its_ticks():
    # a kick added to one tick's command reaches the applied torques 1 tick later in the
    # unfaulted run (real conditions' own delay) and 1 + 2 ticks later with the fault
    kick, probe, extra = 100, 0.12, 2
    faults = FaultConfig(extra_delay_ticks=extra)
    clean, clean_kicked = _run(), _run(duration=probe, kick_tick=kick)
    faulted, faulted_kicked = _run(faults, duration=probe), _run(faults, kick_tick=kick)
    n = round(probe / DT)
    base = clean.loop.plant.config.control_delay_ticks
    assert base == 1 and faulted.loop.plant.config.control_delay_ticks == base + extra
    assert _first_difference(clean_kicked.log("tau_applied"), clean.log("tau_applied")[:n]) == kick + base
    assert _first_difference(faulted_kicked.log("tau_applied")[:n],
                             faulted.log("tau_applied")) == kick + base + extra
    # the controller stands with the longer delay (and the kick), in its normal mode
    assert set(faulted_kicked.loop.log.mode) == OK
    _assert_stands(faulted_kicked)


# ---------------------------------------------------------------------------- masses
@pytest.mark.parametrize("scale", [0.9, 1.1])
def test_mass_fault_scales_the_plant_but_not_the_controllers_model(scale):
    run, clean = _run(FaultConfig(mass_scale=scale)), _run()
    plant, clean_plant = run.loop.plant.model, clean.loop.plant.model
    added = clean.loop.plant.config.model_error.base_added_mass  # real conditions: on the pelvis
    assert added == 2.0
    others = np.arange(2, plant.nbody)  # every body but the world and the pelvis
    np.testing.assert_allclose(plant.body_mass[others], scale * clean_plant.body_mass[others], rtol=1e-12)
    np.testing.assert_allclose(plant.body_inertia[others], scale * clean_plant.body_inertia[others],
                               rtol=1e-12)
    mass, clean_mass = plant.body_mass.sum(), clean_plant.body_mass.sum()
    assert mass - added == pytest.approx(scale * (clean_mass - added), rel=1e-12)
    model_mass = clean.loop.robot.total_mass
    assert run.loop.robot.total_mass == model_mass == run.loop.controller.state.mass
    # the feet carry the plant's weight: the F/T readings the controller got say so
    fz = sum(run.got[f"wrench:{f}"][300:500, 2] for f in FEET).mean()
    clean_fz = sum(clean.got[f"wrench:{f}"][300:500, 2] for f in FEET).mean()
    assert fz / clean_fz == pytest.approx(mass / clean_mass, rel=0.01)
    # the controller side's load calibration (the first 0.5 s) finds the weight its model
    # misses, and the robot stands in its normal mode
    assert run.loop.load.force == pytest.approx((mass - model_mass) * 9.81, abs=3.0)
    assert clean.loop.load.force == pytest.approx((clean_mass - model_mass) * 9.81, abs=3.0)
    assert set(run.loop.log.mode) == OK
    _assert_stands(run)


@pytest.mark.parametrize("mass_scale", [1.0, 1.1])
def test_pelvis_stays_upright_under_unmodelled_load(mass_scale):
    # regression: with the posture's base rows at the joint rows' weight 0.1 the angular-momentum
    # rows of the same level vetoed the slow correction; the unmodelled 2 kg on the pelvis
    # tipped it back by 14 degrees in 3 s (26 in 10 s) and pushes then tipped it over
    run = _run(FaultConfig(mass_scale=mass_scale), duration=3.0)
    # the plant: the controller's model (the CAD masses) times the factor, plus the 2 kg
    added = run.loop.plant.config.model_error.base_added_mass
    assert run.loop.plant.model.body_mass.sum() - added == pytest.approx(
        mass_scale * run.loop.robot.total_mass, rel=1e-12)
    x, y = run.loop.plant.true_q()[3:5]  # Pinocchio quaternion (x, y, z, w)
    tilt = np.degrees(np.arccos(np.clip(1 - 2 * (x * x + y * y), -1, 1)))  # of the pelvis z axis
    assert tilt < 4.0, f"pelvis tilted by {tilt:.1f} degrees"
    _assert_stands(run, duration=3.0)


# ------------------------------------------------------------------------ random faults
def _expected_injection(faults: FaultConfig, measured: dict) -> tuple[dict, dict]:
    """What the sensor faults make of the measured readings, from their specs counted in
    ticks: (beneath the guard, what the controller gets). Biases and spikes add; a dropout
    repeats the last reading outside a dropout (its time stamp too) or NaNs every value
    (the guard then gives the last valid values, with the true time stamps)."""
    out = {name: x.copy() for name, x in measured.items()}
    for b in faults.imu_bias_steps:
        rows = slice(round(b.start / DT), None if b.duration is None else round((b.start + b.duration) / DT))
        out["imu_angular_velocity"][rows] += b.gyro
        out["imu_linear_acceleration"][rows] += b.accel
    for s in faults.force_spikes:
        k = round(s.start / DT)
        for foot in FEET if s.foot is None else (s.foot,):
            out[f"wrench:{foot}"][k:k + s.ticks] += np.r_[s.force, s.torque]
    got = {name: x.copy() for name, x in out.items()}
    bad = np.zeros(len(out["time"]), dtype=bool)
    for d in faults.dropouts:
        bad[round(d.start / DT):round(d.start / DT) + d.ticks] = True
    for d in sorted(faults.dropouts, key=lambda d: d.start):
        k = round(d.start / DT)
        last = np.flatnonzero(~bad[:k])[-1]
        for name in FIELDS:
            if d.mode == "freeze":
                out[name][k:k + d.ticks] = got[name][k:k + d.ticks] = out[name][last]
            elif name != "time":
                out[name][k:k + d.ticks] = np.nan
                got[name][k:k + d.ticks] = got[name][last]
    return out, got


def test_random_faults_land_as_drawn():
    """A draw of :func:`random_faults` with every kind: two dropouts (frozen and NaN), a spike
    on one foot, a bias step, a saturated joint (limits that bite while standing), the extra
    delay and a mass factor, each checked in the readings or the plant."""
    run_time = 1.3
    faults = random_faults(np.random.default_rng(762), 1.5, list(FEET), rate=6.0,
                           saturable={"left_ankle_fe": 5.0, "right_ankle_fe": 5.0})
    assert sorted(d.mode for d in faults.dropouts) == ["freeze", "nan"]
    assert [s.foot for s in faults.force_spikes] == ["right_sole"]
    assert len(faults.imu_bias_steps) == len(faults.saturations) == 1
    assert faults.extra_delay_ticks == 2 and faults.mass_scale != 1.0
    timed = faults.dropouts + faults.force_spikes + faults.imu_bias_steps + faults.saturations
    assert max(f.start for f in timed) < run_time - 0.05
    run, clean = _run(faults, duration=run_time), _run()
    injected, got = _expected_injection(faults, run.measured)
    _assert_readings(run.injected, injected)
    _assert_readings(run.got, got)
    counts = run.installed.sensors.injected
    assert counts["dropout"] == sum(d.ticks for d in faults.dropouts)
    assert counts["spike"] == sum(s.ticks for s in faults.force_spikes)
    # the dropouts (both after the step) carry no bias: they repeat an older reading or NaN
    assert counts["imu_bias"] == round((run_time - faults.imu_bias_steps[0].start) / DT) - counts["dropout"]
    assert run.installed.guard.substituted_ticks == counts["dropout"]
    saturation = faults.saturations[0]
    k = list(run.loop.robot.actuated_joint_names).index(saturation.joint)
    applied = np.abs(run.log("tau_applied")[:, k])
    begin = round(saturation.start / DT)
    assert applied[begin:].max() <= saturation.limit + 1e-9 < applied[begin - 1]
    assert run.loop.plant.config.control_delay_ticks == clean.loop.plant.config.control_delay_ticks + 2
    assert run.loop.plant.model.body_mass[2:].sum() == pytest.approx(
        faults.mass_scale * clean.loop.plant.model.body_mass[2:].sum(), rel=1e-12)
    assert set(run.loop.log.mode) == OK and run.loop.estimator_faults == 0
    _assert_stands(run, duration=run_time)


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
