"""What a controller returns each tick: :class:`ControlOutput` (the command and its
diagnostics), shared by every controller of :mod:`hidyn.controller`."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from hidyn.hqp import HierarchySolution
from hidyn.model.state import RobotState


class ControlMode(enum.StrEnum):
    """How a tick's command was made (a ``str`` Enum: ``ControlMode.OK == "ok"``, and it
    prints, formats and serialises as its value)."""

    #: every level solved
    OK = "ok"
    #: lower levels failed or cut by the deadline, a slackened physics level or clipped
    #: torques; the command satisfies the solved levels
    DEGRADED = "degraded"
    #: the last valid torques repeated (safe command of the first bad ticks)
    HOLD = "hold"
    #: joint damping (safe command after the hold)
    DAMPING = "damping"


@dataclass
class ControlOutput:
    """One tick's command and diagnostics.

    Attributes:
        tau: (na,) joint torques to apply [N m], Pinocchio's actuated-joint order.
        mode: a :class:`ControlMode` (equal to its string): "ok" (every level solved),
            "degraded" (lower levels failed or cut by the deadline; the command satisfies the
            solved ones), "hold" (last valid torques repeated) or "damping" (fallback).
        message: what went wrong, if anything.
        qdd: (nv,) planned accelerations (None in hold/damping).
        wrenches: {contact: (6,) [f; m]} planned contact wrenches, LOCAL_WORLD_ALIGNED at the
            contact frame [N, N m].
        cop: {contact: (2,)} planned centre of pressure in the sole frame [m].
        solution: the cascade's per-level result.
        timings: seconds spent in "model", "tasks", "solve", "total".
        t: the time given to :meth:`Controller.step` [s].
    """

    tau: np.ndarray
    mode: ControlMode = ControlMode.OK
    message: str = ""
    qdd: np.ndarray | None = None
    wrenches: dict[str, np.ndarray] = field(default_factory=dict)
    cop: dict[str, np.ndarray] = field(default_factory=dict)
    solution: HierarchySolution | None = None
    timings: dict[str, float] = field(default_factory=dict)
    t: float = 0.0

    @property
    def ok(self) -> bool:
        return self.mode == ControlMode.OK


def centre_of_pressure(state: RobotState, contact: str, wrench: np.ndarray) -> np.ndarray:
    """Centre of pressure [m] in the sole frame of a LOCAL_WORLD_ALIGNED wrench at the sole
    (NaN when the sole is not pressed)."""
    _fx, _fy, fz, mx, my, _mz = (state.wrench_to_sole(contact) @ wrench).tolist()
    if fz <= 1e-9:
        return np.full(2, np.nan)
    return np.array([-my / fz, mx / fz])


__all__ = ["ControlMode", "ControlOutput", "centre_of_pressure"]
