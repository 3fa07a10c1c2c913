"""Faults injected into a closed loop, switchable per scenario: their specs and the sensor side.

A :class:`FaultConfig` says which faults happen and when (each one is off unless given):

* :class:`SensorDropout`: for N ticks every reading is frozen at its last value, or NaN;
* :class:`ForceSpike`: an added force/torque on a foot F/T sensor for a few ticks;
* :class:`ImuBiasStep`: gyro and accelerometer biases that jump at a time (and stay, or end);
* :class:`TorqueSaturation`: one joint whose actuator saturates at a low torque [N m];
* ``extra_delay_ticks``: more control ticks between command and application (e.g. 2);
* ``mass_scale``: every plant body's mass and inertia times a factor (e.g. 0.9 or 1.1, the
  +/-10 % model error; on top of the conditions' own model error).

:class:`FaultySensors` injects the sensor faults into the readings (it has the ``read()`` /
``reset()`` interface of :class:`hidyn.sim.Sensors`), :func:`faulty_plant_config` applies the
plant-side ones to a plant configuration and :func:`random_faults` draws a configuration (the
soak run's, and ``--faults random``). Installing them on a loop is
:func:`hidyn.experiments.wiring.apply_faults`; the guard that bridges invalid readings is
:class:`hidyn.sim.sensor_guard.GuardedSensors` (re-exported here); the lost-contact monitor and
the command guard are in :mod:`hidyn.experiments.monitors`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from hidyn.errors import ConfigurationError
from hidyn.sim.sensor_guard import GuardedSensors
from hidyn.sim.sensors import SensorReadings


def check_nonnegative(owner: str, **values: float) -> None:
    """Raise :class:`ConfigurationError` naming ``owner.name`` unless every value is finite, >= 0."""
    for name, value in values.items():
        if not (np.isfinite(value) and value >= 0):
            raise ConfigurationError(f"{owner}.{name} must be a finite number >= 0, got {value!r}")


def _vector3(owner: str, name: str, value) -> tuple[float, float, float]:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (3,) or not np.isfinite(arr).all():
        raise ConfigurationError(f"{owner}.{name} must be 3 finite numbers, got {value!r}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


@dataclass(frozen=True)
class SensorDropout:
    """Every sensor stops updating for ``ticks`` control ticks from ``start``.

    Attributes:
        start: time of the first bad reading [s].
        ticks: number of bad readings [-].
        mode: "freeze" (the last reading is repeated, time stamp included) or "nan" (every
            value NaN, the time stamp true).
    """

    start: float = 1.0
    ticks: int = 10
    mode: Literal["freeze", "nan"] = "freeze"

    def __post_init__(self) -> None:
        check_nonnegative("SensorDropout", start=self.start, ticks=self.ticks)
        if self.mode not in ("freeze", "nan"):
            raise ConfigurationError(f"SensorDropout.mode must be 'freeze' or 'nan', got {self.mode!r}")


@dataclass(frozen=True)
class ForceSpike:
    """A wrench added to a foot F/T reading (sole frame) for ``ticks`` ticks from ``start``.

    Attributes:
        start: [s].
        ticks: [-].
        force: added force [N], sole frame.
        torque: added torque [N m], sole frame.
        foot: sole frame name (None: every foot).
    """

    start: float = 1.0
    ticks: int = 3
    force: tuple[float, float, float] = (30.0, -30.0, 400.0)
    torque: tuple[float, float, float] = (15.0, 15.0, 5.0)
    foot: str | None = None

    def __post_init__(self) -> None:
        check_nonnegative("ForceSpike", start=self.start, ticks=self.ticks)
        object.__setattr__(self, "force", _vector3("ForceSpike", "force", self.force))
        object.__setattr__(self, "torque", _vector3("ForceSpike", "torque", self.torque))


@dataclass(frozen=True)
class ImuBiasStep:
    """Gyro and accelerometer biases that step at ``start`` (IMU frame).

    Attributes:
        start: [s].
        gyro: added angular-velocity bias [rad/s].
        accel: added specific-force bias [m/s^2].
        duration: how long the bias lasts [s] (None: to the end of the run).
    """

    start: float = 1.0
    gyro: tuple[float, float, float] = (0.01, -0.01, 0.005)
    accel: tuple[float, float, float] = (0.1, -0.1, 0.05)
    duration: float | None = None

    def __post_init__(self) -> None:
        check_nonnegative("ImuBiasStep", start=self.start)
        if self.duration is not None:
            check_nonnegative("ImuBiasStep", duration=self.duration)
        object.__setattr__(self, "gyro", _vector3("ImuBiasStep", "gyro", self.gyro))
        object.__setattr__(self, "accel", _vector3("ImuBiasStep", "accel", self.accel))


@dataclass(frozen=True)
class TorqueSaturation:
    """One actuated joint saturates at ``limit`` [N m] from ``start`` (the controller is not told).

    Attributes:
        joint: actuated joint name.
        limit: its torque limit while the fault lasts [N m].
        start: [s].
        duration: [s] (None: to the end of the run).
    """

    joint: str = "left_hip_aa"
    limit: float = 10.0
    start: float = 0.0
    duration: float | None = None

    def __post_init__(self) -> None:
        check_nonnegative("TorqueSaturation", limit=self.limit, start=self.start)
        if self.duration is not None:
            check_nonnegative("TorqueSaturation", duration=self.duration)


@dataclass(frozen=True)
class FaultConfig:
    """Every fault of one run; each is off unless given.

    Attributes:
        dropouts: sensor dropouts.
        force_spikes: F/T spikes.
        imu_bias_steps: IMU bias steps (their biases add up while they overlap).
        saturations: saturated joints.
        extra_delay_ticks: ticks of delay added to the plant's ``control_delay_ticks`` [-].
        mass_scale: factor on every plant body's mass and inertia [-] (0.9 / 1.1: +/-10 %).
        guard: wrap the faulty sensors in :class:`GuardedSensors`.
        guard_hold_ticks: how many ticks in a row the guard may substitute readings.
    """

    dropouts: tuple[SensorDropout, ...] = ()
    force_spikes: tuple[ForceSpike, ...] = ()
    imu_bias_steps: tuple[ImuBiasStep, ...] = ()
    saturations: tuple[TorqueSaturation, ...] = ()
    extra_delay_ticks: int = 0
    mass_scale: float = 1.0
    guard: bool = True
    guard_hold_ticks: int = 20

    def __post_init__(self) -> None:
        for name, kind in (("dropouts", SensorDropout), ("force_spikes", ForceSpike),
                           ("imu_bias_steps", ImuBiasStep), ("saturations", TorqueSaturation)):
            value = getattr(self, name)
            if isinstance(value, kind):
                value = (value,)
                object.__setattr__(self, name, value)
            value = tuple(value)
            object.__setattr__(self, name, value)
            if not all(isinstance(x, kind) for x in value):
                raise ConfigurationError(f"FaultConfig.{name} must hold {kind.__name__} objects")
        if int(self.extra_delay_ticks) != self.extra_delay_ticks or self.extra_delay_ticks < 0:
            raise ConfigurationError(f"extra_delay_ticks must be an integer >= 0, got {self.extra_delay_ticks!r}")
        if not (np.isfinite(self.mass_scale) and 0.5 <= self.mass_scale <= 2.0):
            raise ConfigurationError(f"mass_scale must be in [0.5, 2], got {self.mass_scale!r}")
        if self.guard_hold_ticks < 0:
            raise ConfigurationError("guard_hold_ticks must be >= 0")

    def describe(self) -> list[str]:
        """One line per active fault."""
        out = [f"dropout {d.mode} {d.ticks} ticks at {d.start:.3f} s" for d in self.dropouts]
        out += [f"F/T spike {s.force} N on {s.foot or 'both feet'} for {s.ticks} ticks at {s.start:.3f} s"
                for s in self.force_spikes]
        out += [f"IMU bias step gyro {b.gyro} rad/s accel {b.accel} m/s^2 at {b.start:.3f} s"
                + _lasting(b.duration) for b in self.imu_bias_steps]
        out += [f"{s.joint} saturated at {s.limit:.1f} N m from {s.start:.3f} s" + _lasting(s.duration)
                for s in self.saturations]
        if self.extra_delay_ticks:
            out.append(f"{self.extra_delay_ticks} extra ticks of delay")
        if self.mass_scale != 1.0:
            out.append(f"plant masses x {self.mass_scale:.3f}")
        return out


def _lasting(duration: float | None) -> str:
    return "" if duration is None else f" for {duration:.3f} s"


def _window(start: float, ticks: int, time: float, dt: float) -> bool:
    return start - 0.5 * dt <= time < start + (ticks - 0.5) * dt


def active(start: float, duration: float | None, time: float, dt: float) -> bool:
    """Whether a fault from ``start`` lasting ``duration`` [s] (None: to the end) is on at
    ``time`` [s]: ``round(duration / dt)`` ticks of period ``dt`` [s] from the tick at
    ``start``, whatever the rounding of the time stamps (half a tick either way)."""
    return start - 0.5 * dt <= time and (duration is None or time < start + duration - 0.5 * dt)


class FaultySensors:
    """Sensors whose readings suffer the sensor faults of a :class:`FaultConfig`.

    Args:
        inner: the sensors to wrap (:class:`hidyn.sim.Sensors` or another wrapper).
        faults: which faults.
        dt: control period [s] (to count ticks from the readings' time stamps).

    Attributes:
        injected: ticks with an injected fault, per kind ("dropout", "spike", "imu_bias").
    """

    def __init__(self, inner, faults: FaultConfig, dt: float) -> None:
        self.inner = inner
        self.faults = faults
        self.dt = float(dt)
        self.reset()

    def reset(self) -> None:
        self.inner.reset()
        self._last: SensorReadings | None = None
        self.injected = {"dropout": 0, "spike": 0, "imu_bias": 0}

    def read(self) -> SensorReadings:
        readings = self.inner.read()
        t = readings.time
        for d in self.faults.dropouts:
            if _window(d.start, d.ticks, t, self.dt):
                self.injected["dropout"] += 1
                if d.mode == "freeze" and self._last is not None:
                    return self._last
                return _nan_readings(readings)
        gyro = np.zeros(3)
        accel = np.zeros(3)
        for b in self.faults.imu_bias_steps:
            if active(b.start, b.duration, t, self.dt):
                gyro += b.gyro
                accel += b.accel
        wrenches = readings.foot_wrench
        spiking = [s for s in self.faults.force_spikes if _window(s.start, s.ticks, t, self.dt)]
        if spiking:
            wrenches = {k: w.copy() for k, w in wrenches.items()}
            for s in spiking:
                for frame, w in wrenches.items():
                    if s.foot is None or s.foot == frame:
                        w[:3] += s.force
                        w[3:] += s.torque
            self.injected["spike"] += 1
        if gyro.any() or accel.any():
            self.injected["imu_bias"] += 1
            readings = dataclasses.replace(
                readings, imu_angular_velocity=readings.imu_angular_velocity + gyro,
                imu_linear_acceleration=readings.imu_linear_acceleration + accel,
                foot_wrench=wrenches)
        elif spiking:
            readings = dataclasses.replace(readings, foot_wrench=wrenches)
        self._last = readings
        return readings


def _nan_readings(r: SensorReadings) -> SensorReadings:
    def nan(x):
        return None if x is None else np.full(np.shape(x), np.nan)

    return SensorReadings(
        time=r.time, joint_position=nan(r.joint_position), joint_velocity=nan(r.joint_velocity),
        joint_torque=nan(r.joint_torque), imu_angular_velocity=nan(r.imu_angular_velocity),
        imu_linear_acceleration=nan(r.imu_linear_acceleration),
        imu_orientation=nan(r.imu_orientation),
        foot_wrench={k: nan(w) for k, w in r.foot_wrench.items()},
        mocap_q=nan(r.mocap_q), mocap_v=nan(r.mocap_v))



def faulty_plant_config(config, faults: FaultConfig):
    """The plant configuration with the plant-side faults (extra delay, mass error) applied."""
    model_error = dataclasses.replace(config.model_error,
                                      mass_scale=config.model_error.mass_scale * faults.mass_scale)
    return dataclasses.replace(config, model_error=model_error,
                               control_delay_ticks=config.control_delay_ticks + faults.extra_delay_ticks)


#: joints of the Sarcos robots that a random saturation may hit, with their low limit [N m]
SATURABLE = {"left_hip_aa": 10.0, "right_hip_aa": 10.0, "left_hip_rot": 5.0,
             "right_ankle_aa": 5.0, "left_ankle_fe": 30.0}

#: plant mass factor range of the random faults, the +/-10 % model error, on top of the 2 kg
#: (4 %) that real conditions already add to the pelvis.
MASS_RANGE = (0.9, 1.1)


def saturable_joints(joint_names: Sequence[str], torque_limits) -> dict[str, float]:
    """The joints of a robot that a random saturation may hit, with the limit it imposes [N m].

    The entries of :data:`SATURABLE` that the robot has; for a robot with none of them (not a
    Sarcos), its hip and ankle joints (every actuated joint if none is named so) at 10 % of
    their torque limits.

    Args:
        joint_names: the actuated joints, in order.
        torque_limits: their limits [N m], same order.
    """
    names = list(joint_names)
    known = {j: limit for j, limit in SATURABLE.items() if j in names}
    if known:
        return known
    limits = np.asarray(torque_limits, dtype=float)
    picked = [k for k, n in enumerate(names) if "hip" in n or "ankle" in n] or range(len(names))
    return {names[k]: 0.1 * float(limits[k]) for k in picked}


def random_faults(rng: np.random.Generator, duration: float, feet: list[str],
                  rate: float = 1 / 10.0, mass_range: tuple[float, float] = MASS_RANGE,
                  saturable: Mapping[str, float] = SATURABLE) -> FaultConfig:
    """Random faults over a segment of ``duration`` [s], about ``rate`` timed faults per second.

    Args:
        rng: the generator.
        duration: [s].
        feet: sole frames a F/T spike may hit.
        rate: [1/s].
        mass_range: (low, high) factor on the plant's masses.
        saturable: joints a saturation may hit -> the limit it imposes [N m] (default: the
            Sarcos joints; :func:`saturable_joints` gives them for any robot).

    Raises:
        ConfigurationError: ``saturable`` empty.
    """
    if not saturable:
        raise ConfigurationError("random_faults: no joint that a saturation may hit (saturable is empty)")
    count = int(rng.poisson(rate * duration))
    dropouts, spikes, biases, saturations = [], [], [], []
    for _ in range(count):
        start = float(rng.uniform(1.0, max(duration - 0.5, 1.5)))
        kind = int(rng.integers(0, 4))
        if kind == 0:
            dropouts.append(SensorDropout(start, int(rng.integers(1, 16)),
                                          "freeze" if rng.random() < 0.5 else "nan"))
        elif kind == 1:
            force = (rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-400, 400))
            torque = tuple(rng.uniform(-15, 15, 3))
            foot = None if rng.random() < 0.3 else feet[int(rng.integers(0, len(feet)))]
            spikes.append(ForceSpike(start, int(rng.integers(1, 6)), force, torque, foot))
        elif kind == 2:
            biases.append(ImuBiasStep(start, tuple(rng.uniform(-0.01, 0.01, 3)),
                                      tuple(rng.uniform(-0.1, 0.1, 3)), float(rng.uniform(1.0, 10.0))))
        else:
            joint = list(saturable)[int(rng.integers(0, len(saturable)))]
            saturations.append(TorqueSaturation(joint, saturable[joint], start, float(rng.uniform(0.5, 5.0))))
    return FaultConfig(dropouts=tuple(dropouts), force_spikes=tuple(spikes), imu_bias_steps=tuple(biases),
                       saturations=tuple(saturations),
                       extra_delay_ticks=2 if rng.random() < 0.25 else 0,
                       mass_scale=float(rng.uniform(*mass_range)))


__all__ = [
    "MASS_RANGE",
    "SATURABLE",
    "FaultConfig",
    "FaultySensors",
    "ForceSpike",
    "GuardedSensors",
    "ImuBiasStep",
    "SensorDropout",
    "TorqueSaturation",
    "active",
    "check_nonnegative",
    "faulty_plant_config",
    "random_faults",
    "saturable_joints",
]
