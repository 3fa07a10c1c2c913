"""Faults injected into a closed loop, switchable per scenario; and the guards that contain them.

A :class:`FaultConfig` says which faults happen and when (each one is off unless given):

* :class:`SensorDropout`: for N ticks every reading is frozen at its last value, or NaN;
* :class:`ForceSpike`: an added force/torque on a foot F/T sensor for a few ticks;
* :class:`ImuBiasStep`: gyro and accelerometer biases that jump at a time (and stay, or end);
* :class:`TorqueSaturation`: one joint whose actuator saturates at a low torque [N m];
* ``extra_delay_ticks``: more control ticks between command and application (e.g. 2);
* ``mass_scale``: every plant body's mass and inertia times a factor (e.g. 0.9 or 1.1, the
  +/-10 % model error; on top of the conditions' own model error).

:func:`apply_faults` installs them on a :class:`hidyn.experiments.loop.ClosedLoop`: the plant
is rebuilt if its configuration changes (mass, delay), the sensors are wrapped by
:class:`FaultySensors` and, by default, by :class:`GuardedSensors` (which replaces invalid
readings by the last valid ones for a bounded number of ticks and counts them), the torque
saturation is switched on by an ``on_tick`` hook. :class:`ContactMonitor` (also a sensor
wrapper) flags a contact that the controller still uses but whose F/T sensor reads no load;
:class:`CommandGuard` (a controller wrapper) turns a command that breaks the hard constraints
(an infeasible first level, torques beyond the limits) into the safe command.

Every wrapper has the ``read()`` / ``reset()`` interface of :class:`hidyn.sim.Sensors`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

import numpy as np

from hidyn.errors import ConfigurationError, FrameNotFoundError
from hidyn.sim.plant import Plant
from hidyn.sim.sensors import SensorReadings, Sensors

if TYPE_CHECKING:  # pragma: no cover
    from hidyn.experiments.loop import ClosedLoop


def _nonneg(owner: str, **values: float) -> None:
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
        _nonneg("SensorDropout", start=self.start, ticks=self.ticks)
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
        _nonneg("ForceSpike", start=self.start, ticks=self.ticks)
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
        _nonneg("ImuBiasStep", start=self.start)
        if self.duration is not None:
            _nonneg("ImuBiasStep", duration=self.duration)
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
        _nonneg("TorqueSaturation", limit=self.limit, start=self.start)
        if self.duration is not None:
            _nonneg("TorqueSaturation", duration=self.duration)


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
                for b in self.imu_bias_steps]
        out += [f"{s.joint} saturated at {s.limit:.1f} N m from {s.start:.3f} s" for s in self.saturations]
        if self.extra_delay_ticks:
            out.append(f"{self.extra_delay_ticks} extra ticks of delay")
        if self.mass_scale != 1.0:
            out.append(f"plant masses x {self.mass_scale:.3f}")
        return out


def _window(start: float, ticks: int, time: float, dt: float) -> bool:
    return start - 0.5 * dt <= time < start + (ticks - 0.5) * dt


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
            if t >= b.start - 0.5 * self.dt and (b.duration is None or t < b.start + b.duration):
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


_VECTOR_FIELDS = ("joint_position", "joint_velocity", "joint_torque", "imu_angular_velocity",
                  "imu_linear_acceleration", "imu_orientation", "mocap_q", "mocap_v")


class GuardedSensors:
    """Validates every reading; an invalid value is replaced by the last valid one, for a while.

    A field is invalid when its shape differs from the first valid reading's, when it holds
    NaN or inf, or (orientation) when its quaternion norm is off by more than
    ``quaternion_tolerance``; a reading whose time stamp does not advance is stale. Invalid
    fields are replaced by their last valid values for at most ``hold_ticks`` ticks in a row;
    after that the raw reading is passed on, so the controller's own checks see the fault
    and go to their safe command (hold, then damping) instead of acting on ever older data.

    Args:
        inner: the sensors to wrap.
        hold_ticks: longest run of substituted readings [-].
        quaternion_tolerance: tolerated | ||quat|| - 1 | (a valid one is renormalised).

    Attributes:
        substituted_ticks: readings in which at least one field was replaced.
        passed_invalid_ticks: invalid readings passed on (the hold was exhausted).
        stale_ticks: readings whose time stamp did not advance.
        last_problem: what was wrong with the last invalid reading ("" if none yet).
        problem: what is wrong with the current reading ("" when it is valid).
    """

    def __init__(self, inner, hold_ticks: int = 20, quaternion_tolerance: float = 0.01) -> None:
        if hold_ticks < 0:
            raise ConfigurationError(f"hold_ticks must be >= 0, got {hold_ticks}")
        self.inner = inner
        self.hold_ticks = int(hold_ticks)
        self.quaternion_tolerance = float(quaternion_tolerance)
        self.reset()

    def reset(self) -> None:
        self.inner.reset()
        self._valid: dict[str, np.ndarray] = {}
        self._valid_wrench: dict[str, np.ndarray] = {}
        self._time: float | None = None
        self._run = 0
        self.substituted_ticks = 0
        self.passed_invalid_ticks = 0
        self.stale_ticks = 0
        self.last_problem = ""
        self.problem = ""

    def _check(self, name: str, value) -> str:
        if value is None:
            return "" if name not in self._valid else f"{name} missing"
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            return f"{name} is not numeric"
        ref = self._valid.get(name)
        if ref is not None and arr.shape != ref.shape:
            return f"{name} has shape {arr.shape}, expected {ref.shape}"
        if arr.ndim != 1:
            return f"{name} has shape {arr.shape}, expected a vector"
        if not np.isfinite(arr).all():
            return f"{name} holds NaN or inf"
        if name == "imu_orientation" and abs(np.linalg.norm(arr) - 1.0) > self.quaternion_tolerance:
            return f"imu_orientation is not a unit quaternion (norm {np.linalg.norm(arr):.4f})"
        return ""

    def read(self) -> SensorReadings:
        raw = self.inner.read()
        problems: list[str] = []
        fixed: dict = {}
        for name in _VECTOR_FIELDS:
            value = getattr(raw, name)
            problem = self._check(name, value)
            if problem:
                problems.append(problem)
                if name in self._valid:
                    fixed[name] = self._valid[name].copy()
            elif value is not None:
                arr = np.asarray(value, dtype=float)
                if name == "imu_orientation":
                    arr = arr / np.linalg.norm(arr)
                    fixed[name] = arr
                self._valid[name] = arr.copy()
        wrenches = {}
        for frame in set(raw.foot_wrench) | set(self._valid_wrench):
            w = raw.foot_wrench.get(frame)
            arr = None if w is None else np.asarray(w, dtype=float)
            if arr is None or arr.shape != (6,) or not np.isfinite(arr).all():
                problems.append(f"foot_wrench[{frame!r}] invalid")
                if frame in self._valid_wrench:
                    wrenches[frame] = self._valid_wrench[frame].copy()
            else:
                wrenches[frame] = arr
                self._valid_wrench[frame] = arr.copy()
        if self._time is not None and raw.time <= self._time:
            problems.append("time stamp did not advance (stale reading)")
            self.stale_ticks += 1
        self._time = max(raw.time, self._time) if self._time is not None else raw.time
        self.problem = "; ".join(problems)
        if not problems:
            self._run = 0
            return dataclasses.replace(raw, foot_wrench=wrenches, **fixed) if fixed else raw
        self.last_problem = self.problem
        self._run += 1
        if self._run > self.hold_ticks:
            self.passed_invalid_ticks += 1
            return raw
        self.substituted_ticks += 1
        return dataclasses.replace(raw, foot_wrench=wrenches, **fixed)


@dataclass
class ContactEvent:
    """A contact the controller uses while its F/T sensor reads no load."""

    time: float
    contact: str
    planned_normal_force: float  # [N]
    measured_normal_force: float  # [N]


class ContactMonitor:
    """Flags a contact lost without being removed: planned load, no measured load.

    Wraps the sensors of a loop: each :meth:`read` compares, for every contact the controller
    still has active, the normal force it planned on the last tick (``loop.last_output``) with
    the foot F/T reading. When the plan asks for more than ``planned_threshold`` and the sensor
    reads less than ``measured_threshold`` for ``ticks`` ticks in a row, the contact is
    reported lost (an event, and ``lost``); with ``remove=True`` it is also taken out of the
    controller's contact set (if another contact remains).

    Args:
        inner: the sensors to wrap.
        loop: the closed loop (for the controller, its last output and the robot's contacts).
        planned_threshold: [N].
        measured_threshold: [N] (default: the plant's contact threshold).
        ticks: consecutive ticks before a loss is reported [-].
        remove: deactivate a lost contact in the controller.
    """

    def __init__(self, inner, loop: ClosedLoop, planned_threshold: float = 50.0,
                 measured_threshold: float | None = None, ticks: int = 5,
                 remove: bool = False) -> None:
        _nonneg("ContactMonitor", planned_threshold=planned_threshold, ticks=ticks)
        self.inner = inner
        self.loop = loop
        self.planned_threshold = float(planned_threshold)
        self.measured_threshold = float(loop.plant.config.contact_threshold
                                        if measured_threshold is None else measured_threshold)
        self.ticks = int(ticks)
        self.remove = bool(remove)
        self._frames = {c.name: c.frame for c in loop.robot.contacts}
        self.reset()

    def reset(self) -> None:
        self.inner.reset()
        self._count = dict.fromkeys(self._frames, 0)
        self.lost: set[str] = set()
        self.events: list[ContactEvent] = []

    def read(self) -> SensorReadings:
        readings = self.inner.read()
        out = self.loop.last_output
        controller = self.loop.controller
        if out is None or not out.wrenches:
            return readings
        for contact in tuple(getattr(controller, "active_contacts", ())):
            wrench = out.wrenches.get(contact)
            measured = readings.foot_wrench.get(self._frames[contact])
            if wrench is None or measured is None or not np.isfinite(measured[2]):
                continue
            planned = float(wrench[2])
            if planned > self.planned_threshold and measured[2] < self.measured_threshold:
                self._count[contact] += 1
            else:
                self._count[contact] = 0
                self.lost.discard(contact)
            if self._count[contact] == self.ticks:
                self.lost.add(contact)
                self.events.append(ContactEvent(readings.time, contact, planned, float(measured[2])))
                remaining = tuple(c for c in controller.active_contacts if c != contact)
                if self.remove and remaining:
                    controller.set_active_contacts(remaining)
        return readings

    @property
    def message(self) -> str:
        """Diagnostics line ("" when every active contact is loaded as planned)."""
        return f"contact lost without being removed: {sorted(self.lost)}" if self.lost else ""


class CommandGuard:
    """Wraps a controller: a command that breaks a hard constraint becomes the safe command.

    The cascade never reports "infeasible": a contradictory first level is solved in the
    least-squares sense, with slack. The torques are then inconsistent with the physics that
    level stands for, and may exceed the torque limits, while the tick says "ok". The guard
    checks, after every step, that (1) the first ``hard_levels`` levels hold within
    ``slack_tol`` (max |w| and max v of their weighted rows) and (2) every torque is finite
    and within the robot's limits; if not, it returns the safe command (the last valid torques
    for ``hold_ticks`` ticks, then joint damping ``-damping * v_joints``) with the reason in
    ``message``. Everything else is delegated to the wrapped controller.

    Args:
        controller: a :class:`hidyn.controller.Controller`.
        hard_levels: leading levels that must hold exactly [-].
        slack_tol: tolerated slack of those levels (weighted rows).
        hold_ticks, damping: safe command (default: the controller's SafetyConfig).

    Attributes:
        trips: ticks on which the guard replaced the command.
    """

    def __init__(self, controller, hard_levels: int = 1, slack_tol: float = 1e-6,
                 hold_ticks: int | None = None, damping: float | None = None) -> None:
        _nonneg("CommandGuard", hard_levels=hard_levels, slack_tol=slack_tol)
        self.controller = controller
        self.hard_levels = int(hard_levels)
        self.slack_tol = float(slack_tol)
        safety = getattr(controller, "safety", None)
        self.hold_ticks = int(hold_ticks if hold_ticks is not None else getattr(safety, "hold_ticks", 5))
        self.damping = float(damping if damping is not None else getattr(safety, "damping", 5.0))
        self.limits = np.asarray(controller.robot.torque_limits, dtype=float)
        self._last_tau: np.ndarray | None = None
        self._bad = 0
        self.trips = 0

    def __getattr__(self, name: str):
        return getattr(self.controller, name)

    def problem(self, out) -> str:
        """Why a command must not be applied ("" when it may)."""
        tau = np.asarray(out.tau, dtype=float)
        if tau.shape != self.limits.shape or not np.isfinite(tau).all():
            return "non-finite or wrongly shaped torques"
        sol = out.solution
        if out.mode in ("ok", "degraded") and sol is not None:
            for k, level in enumerate(sol.levels[:self.hard_levels]):
                slack = level.max_residual
                if slack > self.slack_tol:
                    return (f"level {k + 1} ({level.name}) infeasible: slack {slack:.3g} > "
                            f"{self.slack_tol:g} (contradictory or infeasible hard constraints)")
        over = np.flatnonzero(np.abs(tau) > self.limits * (1 + 1e-9))
        if over.size:
            names = [self.controller.robot.actuated_joint_names[k] for k in over]
            return f"torques beyond the limits at {names}"
        return ""

    def step(self, q, v, t: float = 0.0):
        out = self.controller.step(q, v, t)
        problem = self.problem(out)
        if not problem:
            if out.mode in ("ok", "degraded"):
                self._last_tau = np.asarray(out.tau, dtype=float).copy()
                self._bad = 0
            return out
        self.trips += 1
        self._bad += 1
        if self._last_tau is not None and self._bad <= self.hold_ticks:
            tau, mode = self._last_tau.copy(), "hold"
        else:
            vj = np.asarray(v, dtype=float).reshape(-1)
            vj = vj[6:] if vj.size == self.limits.size + 6 else np.zeros(self.limits.size)
            tau = np.clip(-self.damping * np.where(np.isfinite(vj), vj, 0.0), -self.limits, self.limits)
            mode = "damping"
        message = f"command guard: {problem}" + (f"; {out.message}" if out.message else "")
        return dataclasses.replace(out, tau=tau, mode=mode, message=message, qdd=None,
                                   wrenches={}, cop={})


@dataclass
class InstalledFaults:
    """What :func:`apply_faults` installed, for the report of a run."""

    config: FaultConfig
    sensors: FaultySensors
    guard: GuardedSensors | None
    saturated: dict[str, float] = field(default_factory=dict)  # joint -> limit now in force

    def summary(self) -> dict:
        """Counts of injected faults and of the guard's substitutions."""
        out = {"faults": self.config.describe(), "injected_ticks": dict(self.sensors.injected)}
        if self.guard is not None:
            out.update(guard_substituted_ticks=self.guard.substituted_ticks,
                       guard_passed_invalid_ticks=self.guard.passed_invalid_ticks,
                       guard_stale_ticks=self.guard.stale_ticks)
        return out


def faulty_plant_config(config, faults: FaultConfig):
    """The plant configuration with the plant-side faults (extra delay, mass error) applied."""
    model_error = dataclasses.replace(config.model_error,
                                      mass_scale=config.model_error.mass_scale * faults.mass_scale)
    return dataclasses.replace(config, model_error=model_error,
                               control_delay_ticks=config.control_delay_ticks + faults.extra_delay_ticks)


def apply_faults(loop: ClosedLoop, faults: FaultConfig) -> InstalledFaults:
    """Install the faults on a closed loop and reset it; call before scheduling pushes.

    The plant is rebuilt when the delay or the masses change (the loop's pushes are cleared
    by the reset anyway), ``loop.sensors`` is replaced by the fault wrapper (and the guard), and
    an ``on_tick`` hook switches the torque saturations on and off.

    Raises:
        FrameNotFoundError: a saturated joint or a spiking foot that the robot does not have
            (the message lists the valid names).
    """
    joints = list(loop.plant.mapping.actuated_joint_names)
    for s in faults.saturations:
        if s.joint not in joints:
            raise FrameNotFoundError(f"TorqueSaturation: no actuated joint {s.joint!r}; joints: {joints}")
    feet = [c.frame for c in loop.robot.contacts]
    for s in faults.force_spikes:
        if s.foot is not None and s.foot not in feet:
            raise FrameNotFoundError(f"ForceSpike: no sole frame {s.foot!r}; sole frames: {feet}")
    if faults.extra_delay_ticks or faults.mass_scale != 1.0:
        loop.plant = Plant.from_robot(loop.robot, faulty_plant_config(loop.plant.config, faults))
        loop.sensors = Sensors(loop.plant, loop.conditions.sensors)
    elif isinstance(loop.sensors, GuardedSensors):
        loop.sensors = loop.sensors.inner  # the loop's own guard: the faults go beneath one guard
    faulty = FaultySensors(loop.sensors, faults, loop.dt)
    guard = GuardedSensors(faulty, faults.guard_hold_ticks) if faults.guard else None
    loop.sensors = guard if guard is not None else faulty
    installed = InstalledFaults(faults, faulty, guard)
    if faults.saturations:
        nominal = loop.plant.torque_limits.copy()
        index = {name: k for k, name in enumerate(joints)}

        def saturate(lp: ClosedLoop, t: float) -> None:
            # the plant's limits array is also its actuator's: one write limits both
            limits = lp.plant.torque_limits
            limits[:] = nominal
            installed.saturated.clear()
            for s in faults.saturations:
                if t >= s.start and (s.duration is None or t < s.start + s.duration):
                    k = index[s.joint]
                    limits[k] = min(limits[k], s.limit)
                    installed.saturated[s.joint] = float(limits[k])

        loop.on_tick.append(saturate)
    loop.reset()
    return installed


__all__ = [
    "CommandGuard",
    "ContactEvent",
    "ContactMonitor",
    "FaultConfig",
    "FaultySensors",
    "ForceSpike",
    "GuardedSensors",
    "ImuBiasStep",
    "InstalledFaults",
    "SensorDropout",
    "TorqueSaturation",
    "apply_faults",
    "faulty_plant_config",
]
