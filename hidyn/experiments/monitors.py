"""Monitors and wrappers of a closed loop: a lost-contact monitor and a command guard.

:class:`ContactMonitor` (a sensor wrapper with the ``read()`` / ``reset()`` interface of
:class:`hidyn.sim.Sensors`) flags a contact that the controller still uses but whose F/T sensor
reads no load; :class:`CommandGuard` (a controller wrapper) turns a command that breaks the hard
constraints (an infeasible first level, torques beyond the limits) into the safe command.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from hidyn.controller.safety import SafeCommand, SafetyConfig
from hidyn.sim.faults import check_nonnegative
from hidyn.sim.sensors import SensorReadings

if TYPE_CHECKING:  # pragma: no cover
    from hidyn.experiments.loop import ClosedLoop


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
        check_nonnegative("ContactMonitor", planned_threshold=planned_threshold, ticks=ticks)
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
        check_nonnegative("CommandGuard", hard_levels=hard_levels, slack_tol=slack_tol)
        self.controller = controller
        self.hard_levels = int(hard_levels)
        self.slack_tol = float(slack_tol)
        safety = getattr(controller, "safety", None) or SafetyConfig()
        self.hold_ticks = int(hold_ticks if hold_ticks is not None else safety.hold_ticks)
        self.damping = float(damping if damping is not None else safety.damping)
        robot = controller.robot
        self.limits = np.asarray(robot.torque_limits, dtype=float)
        # the controllers' own safe-command policy, with the guard's hold and damping
        self._safe = SafeCommand(dataclasses.replace(safety, hold_ticks=self.hold_ticks,
                                                     damping=self.damping),
                                 robot.model, self.limits, robot.actuated_joint_names)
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
            for k in range(min(self.hard_levels, sol.num_levels)):
                slack = sol.level_residual(k)
                if slack > self.slack_tol:
                    level = sol.levels[k]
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
                self._safe.accept(np.asarray(out.tau, dtype=float).copy())
            return out
        self.trips += 1
        message = f"command guard: {problem}" + (f"; {out.message}" if out.message else "")
        safe = self._safe.fallback(message, v, time.perf_counter(), out.t)
        return dataclasses.replace(out, tau=safe.tau, mode=safe.mode, message=message, qdd=None,
                                   wrenches={}, cop={})


__all__ = ["CommandGuard", "ContactEvent", "ContactMonitor"]
