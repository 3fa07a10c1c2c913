"""The sensor guard of every run: invalid readings bridged with the last valid ones, for a while.

A real robot's drivers sanity-check their readings; :class:`GuardedSensors` does the same for
:class:`hidyn.sim.Sensors` (or any object with its ``read()`` / ``reset()`` interface). Every
:class:`hidyn.experiments.loop.ClosedLoop` reads its sensors through one; the injected faults of
:mod:`hidyn.sim.faults` go beneath it.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from hidyn.errors import ConfigurationError
from hidyn.sim.sensors import SensorReadings, make_readings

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

    def _valid_reading(self, raw) -> SensorReadings | None:
        """The guarded reading when every field of ``raw`` is valid (the common case), checked
        with a few scalar operations per field; None when anything needs a closer look (then
        :meth:`read` checks field by field). Changes nothing unless it returns a reading."""
        if type(raw) is not SensorReadings or (self._time is not None and raw.time <= self._time):
            return None
        valid = self._valid
        orientation = None
        present = []
        for name in _VECTOR_FIELDS:
            value = getattr(raw, name)
            if value is None:
                if name in valid:
                    return None
                continue
            present.append((name, value))
            if type(value) is not np.ndarray or value.dtype != np.float64 or value.ndim != 1:
                return None
            ref = valid.get(name)
            if ref is not None and value.shape != ref.shape:
                return None
            # x . x is finite exactly when every entry is (or overflowed: the detailed check)
            squared = value.dot(value)
            if not math.isfinite(squared):
                return None
            if name == "imu_orientation":
                norm = math.sqrt(squared)  # = np.linalg.norm
                if abs(norm - 1.0) > self.quaternion_tolerance:
                    return None
                orientation = value / norm
                present[-1] = (name, orientation)
        wrenches = raw.foot_wrench
        valid_wrench = self._valid_wrench
        if valid_wrench and (len(wrenches) != len(valid_wrench)
                             or any(frame not in valid_wrench for frame in wrenches)):
            return None
        for w in wrenches.values():
            if (type(w) is not np.ndarray or w.dtype != np.float64 or w.shape != (6,)
                    or not math.isfinite(w.dot(w))):
                return None
        # all valid: remember them and pass the reading on (the orientation renormalised)
        for name, value in present:
            valid[name] = value.copy()
        for frame, w in wrenches.items():
            valid_wrench[frame] = w.copy()
        self._time = raw.time
        self.problem = ""
        self._run = 0
        return make_readings(
            raw.time, raw.joint_position, raw.joint_velocity, raw.joint_torque,
            raw.imu_angular_velocity, raw.imu_linear_acceleration,
            raw.imu_orientation if orientation is None else orientation, dict(wrenches),
            raw.mocap_q, raw.mocap_v)

    def read(self) -> SensorReadings:
        return self.guard(self.inner.read())

    def guard(self, raw) -> SensorReadings:
        """The guarded reading of one raw reading of ``inner`` (what :meth:`read` returns; a
        driver in another process calls this on the readings it receives)."""
        reading = self._valid_reading(raw)
        if reading is not None:
            return reading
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


__all__ = ["GuardedSensors"]
