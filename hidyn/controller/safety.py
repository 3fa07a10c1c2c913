"""The safe-command policy every controller of :mod:`hidyn.controller` owns one of.

Inside the control loop nothing raises: when a tick cannot produce a valid command (bad input,
failed solve, non-finite torques), the controller returns the safe command instead: the last
valid torques for ``hold_ticks`` ticks, then joint damping ``-damping * v_joints``, within the
torque limits like every other command. Valid commands are clipped to the same limits, and the
clipped joints are reported: the last safety net, not the way the limits are kept. The
hierarchical controller's stacks hold the torque limits in their first level (with a back-off
inside the cascade's round-off, :data:`hidyn.controller.paper_stacks.TORQUE_LIMIT_BACK_OFF`),
so a command whose first level is feasible is within the limits as planned; only a
contradictory first level (solved with slack: say a lost contact still held, or a
demand no torque within the limits can meet) yields torques beyond them, which are then
clipped, as the actuators would saturate, and reported as degraded. :class:`SafeCommand` holds
that policy, its configuration (:class:`SafetyConfig`) and its memory (the last valid command,
the run of bad ticks); the hierarchical :class:`~hidyn.controller.controller.Controller` and
the :class:`~hidyn.controller.baseline.BaselineController` each hold one (composition).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numba as nb
import numpy as np
import pinocchio as pin

from hidyn.controller.output import ControlMode, ControlOutput
from hidyn.hqp import HierarchySolution


@nb.njit(cache=True, nogil=True)
def usable_state(q, v, quaternion_tolerance):
    """True when every entry of q and v is finite and ``| |q[3:7]| - 1 | <= tolerance``."""
    for x in q:
        if not np.isfinite(x):
            return False
    for x in v:
        if not np.isfinite(x):
            return False
    n2 = q[3] * q[3] + q[4] * q[4] + q[5] * q[5] + q[6] * q[6]
    return abs(np.sqrt(n2) - 1.0) <= quaternion_tolerance


@dataclass(frozen=True)
class SafetyConfig:
    """What the controller does when a tick cannot produce a valid command.

    Attributes:
        hold_ticks: ticks during which the last valid torques are repeated.
        damping: [N m s/rad] joint damping gain of the fallback mode after that.
        max_unit_quaternion_error: tolerated | ||quat|| - 1 | of the base orientation.
        physics_tolerance: largest residual of level 1 (physics) still reported as "ok".
        min_solved_levels: the command is used only if at least this many leading levels
            were solved. None (default): every level up to the one holding the balance task
            (momentum or CoM), since a command that only satisfies physics does not hold the
            robot up; 1 = physics alone is enough.
    """

    hold_ticks: int = 5
    damping: float = 5.0
    physics_tolerance: float = 1e-6
    max_unit_quaternion_error: float = 1e-3
    min_solved_levels: int | None = None


class Clipped(NamedTuple):
    """A command within the torque limits.

    Attributes:
        tau: (na,) the torques, clipped [N m].
        joints: the clipped joints (empty if none).
        message: "" or the message naming them.
    """

    tau: np.ndarray
    joints: tuple[str, ...]
    message: str


class SafeCommand:
    """Input check, torque clipping and the hold-then-damping fallback of one controller.

    Args:
        config: the safety settings.
        model: the controller's Pinocchio model (the shapes of q and v).
        limits: (na,) torque limits the commands are clipped to [N m].
        joint_names: the actuated joints, for the messages.
    """

    def __init__(self, config: SafetyConfig, model: pin.Model, limits: np.ndarray,
                 joint_names: Sequence[str]) -> None:
        self.config = config
        self.model = model
        self._shapes = ((model.nq,), (model.nv,))  # read once: Pinocchio attributes are slow
        self._quaternion_tolerance = float(config.max_unit_quaternion_error)
        usable_state(np.zeros(model.nq), np.zeros(model.nv), 0.0)  # compiled (or loaded) here
        self.limits = np.asarray(limits, dtype=float)
        self._limits_tolerance = self.limits * (1 + 1e-9) + 1e-9
        self.joint_names = tuple(joint_names)
        self.na = self.limits.size
        self.last_tau = np.zeros(self.na)
        self.has_valid = False
        self.bad_ticks = 0

    def check_input(self, q, v) -> str:
        """Why (q, v) cannot be used ("" when it can): shape, NaN/inf, non-unit quaternion."""
        q_shape, v_shape = self._shapes
        # the common case, compiled (for exactly these array types: nothing compiles in a
        # tick): finite entries and a unit quaternion
        if (type(q) is np.ndarray and type(v) is np.ndarray and q.dtype == np.float64
                and v.dtype == np.float64 and q.shape == q_shape and v.shape == v_shape
                and q.flags.c_contiguous and v.flags.c_contiguous
                and usable_state(q, v, self._quaternion_tolerance)):
            return ""
        model = self.model
        try:
            q = np.asarray(q, dtype=float)
            v = np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            return "q or v is not numeric"
        if q.shape != (model.nq,):
            return f"q has shape {q.shape}, expected ({model.nq},)"
        if v.shape != (model.nv,):
            return f"v has shape {v.shape}, expected ({model.nv},)"
        if not np.isfinite(q).all():
            return f"q holds NaN or inf at {np.flatnonzero(~np.isfinite(q)).tolist()}"
        if not np.isfinite(v).all():
            return f"v holds NaN or inf at {np.flatnonzero(~np.isfinite(v)).tolist()}"
        norm = float(np.linalg.norm(q[3:7]))
        if abs(norm - 1.0) > self.config.max_unit_quaternion_error:
            return f"base quaternion is not unit (norm {norm:.6f})"
        return ""

    @property
    def clip_bound(self) -> np.ndarray:
        """``|tau|`` above which :meth:`clip` clips a joint [N·m], ``(na,)`` (the limits plus
        1e-9 relative and absolute)."""
        return self._limits_tolerance

    def clip(self, tau: np.ndarray) -> Clipped:
        """``tau`` within the torque limits (beyond them by more than 1e-9 relative: clipped),
        with the clipped joints and the message naming them."""
        limits = self.limits
        excess = np.abs(tau)
        excess -= self._limits_tolerance
        if excess.max(initial=0.0) <= 0.0:
            return Clipped(tau, (), "")
        names = tuple(self.joint_names[k] for k in np.flatnonzero(excess > 0.0))
        return Clipped(np.clip(tau, -limits, limits), names,
                       f"torques clipped at joints {list(names)}")

    def accept(self, tau: np.ndarray) -> None:
        """Record ``tau`` as the last valid command (the next bad tick holds it)."""
        self.last_tau = tau
        self.has_valid = True
        self.bad_ticks = 0

    def fallback(self, message: str, v, t0: float, t: float,
                 solution: HierarchySolution | None = None) -> ControlOutput:
        """The safe command of a bad tick: the last valid torques for ``hold_ticks`` ticks in a
        row (mode "hold"), then joint damping clipped to the limits (mode "damping").

        Args:
            message: what went wrong.
            v: the tick's velocity (its joint part drives the damping; NaN entries count 0).
            t0: ``time.perf_counter()`` at the start of the tick [s].
            t: the tick's time [s].
            solution: the cascade's result, if it got that far.
        """
        self.bad_ticks += 1
        if self.has_valid and self.bad_ticks <= self.config.hold_ticks:
            tau, mode = self.last_tau.copy(), ControlMode.HOLD
        else:
            vj = (np.asarray(v, dtype=float).reshape(-1)[6:] if np.size(v) == self.model.nv
                  else np.zeros(self.na))
            vj = np.where(np.isfinite(vj), vj, 0.0)
            tau = np.clip(-self.config.damping * vj, -self.limits, self.limits)
            mode = ControlMode.DAMPING
        return ControlOutput(tau=tau, mode=mode, message=message, solution=solution,
                             timings={"total": time.perf_counter() - t0}, t=t)


__all__ = ["Clipped", "SafeCommand", "SafetyConfig"]
