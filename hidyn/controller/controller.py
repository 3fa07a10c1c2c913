"""The whole-body controller: state in, joint torques out, once per control tick.

Per tick: one :class:`~hidyn.model.state.RobotState` update (Pinocchio), every task's rows for
the active contacts and formulation, the strict-priority cascade, then the torques (Eq. 14 in
the reduced formulation, read off ``y`` in the full one). Inside the loop nothing raises: a bad
input or a failed solve yields a defined safe command (hold the last valid torques for a few
ticks, then joint damping), reported in :class:`ControlOutput`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from hidyn.controller.stack import Stack
from hidyn.errors import ConfigurationError, HidynError
from hidyn.hqp import HierarchicalSolver, HierarchySolution
from hidyn.model.robot import Robot
from hidyn.model.state import RobotState
from hidyn.tasks import kernels as task_kernels
from hidyn.tasks.layout import Formulation, VariableLayout
from hidyn.tasks.motion import CoMTask, FrameTask, MomentumTask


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


@dataclass
class ControlOutput:
    """One tick's command and diagnostics.

    Attributes:
        tau: (na,) joint torques to apply [N m], Pinocchio's actuated-joint order.
        mode: "ok" (every level solved), "degraded" (lower levels failed or cut by the
            deadline; the command satisfies the solved ones), "hold" (last valid torques
            repeated) or "damping" (fallback).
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
    mode: str = "ok"
    message: str = ""
    qdd: np.ndarray | None = None
    wrenches: dict[str, np.ndarray] = field(default_factory=dict)
    cop: dict[str, np.ndarray] = field(default_factory=dict)
    solution: HierarchySolution | None = None
    timings: dict[str, float] = field(default_factory=dict)
    t: float = 0.0

    @property
    def ok(self) -> bool:
        return self.mode == "ok"


class Controller:
    """Hierarchical inverse dynamics for one robot and one stack.

    Args:
        robot: the robot model (:func:`hidyn.model.robots.load_robot`).
        stack: the task stack (:func:`hidyn.controller.paper_stacks.build_stack`).
        formulation: "reduced" (Sect. II-C, default) or "full" (Eq. 12 kept as an equality).
        backend: QP back-end of the cascade.
        active_contacts: contacts in contact at start (default: all of the robot's).
        time_budget_s: per-tick budget [s] counted from the start of :meth:`step` (state
            update, row assembly and cascade); levels not assembled or not started when it
            runs out are skipped (reported as DEADLINE, mode "degraded"; the command
            satisfies the levels solved). Checked between levels: one level's QP can overrun.
        safety: fallback behaviour.

    Raises:
        ConfigurationError: unknown formulation or contact.
    """

    def __init__(
        self,
        robot: Robot,
        stack: Stack,
        formulation: Formulation = "reduced",
        backend: str = "daqp",
        active_contacts: tuple[str, ...] | None = None,
        time_budget_s: float | None = None,
        safety: SafetyConfig = SafetyConfig(),
    ) -> None:
        if formulation not in ("reduced", "full"):
            raise ConfigurationError(f"formulation must be 'reduced' or 'full', got {formulation!r}")
        self.robot = robot
        self.stack = stack
        self.formulation: Formulation = formulation
        self.backend = backend
        self.time_budget_s = time_budget_s
        self.safety = safety
        extra_frames = [t.frame for t in stack if isinstance(t, FrameTask)]
        self.state = RobotState(robot.model, {c.name: c.frame for c in robot.contacts},
                                frames=extra_frames)
        self.na = robot.model.nv - 6
        start = time.perf_counter()
        task_kernels.warm_up()  # compiled row kernels: loaded (or compiled) here, not in step
        self._layouts: dict[tuple[str, ...], VariableLayout] = {}
        self._solvers: dict[tuple[str, ...], HierarchicalSolver] = {}
        self._active: tuple[str, ...] = ()
        self.set_active_contacts(active_contacts if active_contacts is not None
                                 else tuple(c.name for c in robot.contacts))
        self._required_for: tuple = (None, 1)  # (stack groups, levels a command needs)
        self._limits = np.asarray(robot.torque_limits, dtype=float)
        self._limits_tolerance = self._limits * (1 + 1e-9) + 1e-9
        #: seconds spent at construction loading (first time on a machine: compiling) the
        #: compiled kernels of the row assembly and the cascade
        self.setup_time_s = time.perf_counter() - start
        self._last_tau = np.zeros(self.na)
        self.last_time = 0.0
        self._has_valid = False
        self._bad_ticks = 0
        self.ticks = 0

    # ---------------------------------------------------------------- contacts
    @property
    def active_contacts(self) -> tuple[str, ...]:
        """Contacts whose wrenches are variables this tick."""
        return self._active

    def set_active_contacts(self, names) -> None:
        """Change the contact set (e.g. remove a foot after unloading it).

        Raises:
            ConfigurationError: a name that is not one of the robot's contacts.
        """
        names = tuple(names)
        known = [c.name for c in self.robot.contacts]
        unknown = [n for n in names if n not in known]
        if unknown:
            raise ConfigurationError(f"unknown contacts {unknown}; the robot's contacts: {known}")
        if names not in self._layouts:
            layout = VariableLayout(self.robot.model.nv, names, self.formulation)
            self._layouts[names] = layout
            self._solvers[names] = HierarchicalSolver(layout.n, backend=self.backend,
                                                      start_from_previous=True)
        self._active = names
        self._prepare_plan()

    def _prepare_plan(self) -> None:
        """Plan the stack's rows for the current contact set now, not in the next tick (at the
        last state, or the reference posture before the first tick); a task that cannot be
        planned yet is planned at the tick instead."""
        state = self.state
        if not state.is_updated:
            state.update(np.asarray(self.robot.reference_q, dtype=float), np.zeros(state.nv))
        try:
            self.stack.prepare(state, self.layout)
        except HidynError:
            pass  # planned (and reported) by the tick that needs it

    @property
    def layout(self) -> VariableLayout:
        """The variable layout of the current contact set."""
        return self._layouts[self._active]

    # -------------------------------------------------------------------- tick
    def step(self, q: np.ndarray, v: np.ndarray, t: float = 0.0) -> ControlOutput:
        """Compute the joint torques for state (q, v) at time t [s]; never raises.

        Args:
            q: (nq,) configuration, Pinocchio conventions (base position, quaternion x,y,z,w,
                joints).
            v: (nv,) velocity (base linear and angular in the base frame, joints).
            t: the tick's time [s]; returned as ``ControlOutput.t`` for the caller's records
                (the tasks take their references from the caller, set before the tick).
        """
        t0 = time.perf_counter()
        self.ticks += 1
        self.last_time = float(t)
        problem = self._check_input(q, v)
        if problem:
            return self._fallback(problem, v, t0)
        try:
            self.state.update(q, v, checked=True)
            t1 = time.perf_counter()
            layout = self.layout
            budget = self.time_budget_s
            packed, complete = self.stack.assemble(
                self.state, layout, None if budget is None else t0 + budget)
            t2 = time.perf_counter()
            sol = self._solvers[self._active].solve_packed(
                packed, deadline_s=budget, start=t0, cut_at=complete)
            t3 = time.perf_counter()
        except HidynError as e:
            return self._fallback(f"{type(e).__name__}: {e}", v, t0)
        solved = sol.num_solved_levels
        if solved < min(self._required_levels(), len(sol.levels)):
            failed = sol.levels[solved]
            return self._fallback(f"level {solved + 1} ({failed.name}) {failed.status.value}: "
                                  f"{failed.message}", v, t0, sol)
        y = sol.y
        tau = layout.torques(y, self.state)
        if not np.isfinite(tau).all():
            return self._fallback("non-finite torques", v, t0, sol)
        mode, message = "ok", ""
        if not sol.ok:
            bad = sol.levels[solved]
            mode = "degraded"
            message = f"levels from {solved + 1} ({bad.name}) not solved: {bad.status.value} {bad.message}".strip()
        # physics first: a slackened top level (e.g. joints beyond their limits, a lost
        # contact) means the plan is not consistent; the torques are clipped and it is said
        top = sol.levels[0] if sol.levels else None
        if top is not None:
            residual = top.max_residual
            if residual > self.safety.physics_tolerance:
                mode = "degraded"
                message = (f"level 1 ({top.name}) not satisfiable: residual {residual:.3g}; "
                           + message).strip("; ")
        limits = self._limits
        excess = np.abs(tau)
        excess -= self._limits_tolerance
        if excess.max() > 0.0:
            over = np.flatnonzero(excess > 0.0)
            tau = np.clip(tau, -limits, limits)
            mode = "degraded"
            message = (message + f"; torques clipped at joints {over.tolist()}").strip("; ")
        wrenches = layout.wrenches(y)
        self._last_tau = tau
        self._has_valid = True
        self._bad_ticks = 0
        t4 = time.perf_counter()
        return ControlOutput(
            tau=tau, mode=mode, message=message, qdd=layout.accelerations(y).copy(),
            wrenches=wrenches, cop={c: self.cop_in_sole(c, w) for c, w in wrenches.items()},
            solution=sol,
            timings={"model": t1 - t0, "tasks": t2 - t1, "solve": t3 - t2, "total": t4 - t0},
            t=self.last_time,
        )

    def cop_in_sole(self, contact: str, wrench: np.ndarray) -> np.ndarray:
        """Centre of pressure [m] in the sole frame of a LOCAL_WORLD_ALIGNED wrench at the sole."""
        _fx, _fy, fz, mx, my, _mz = (self.state.wrench_to_sole(contact) @ wrench).tolist()
        if fz <= 1e-9:
            return np.full(2, np.nan)
        return np.array([-my / fz, mx / fz])

    # --------------------------------------------------------------- internals
    def _required_levels(self) -> int:
        if self.safety.min_solved_levels is not None:
            return self.safety.min_solved_levels
        groups = self.stack._groups
        if groups is None or groups is not self._required_for[0]:
            groups = self.stack.priorities() and self.stack._groups
            required = 1
            for rank, group in enumerate(groups or (), start=1):
                if any(isinstance(t, (MomentumTask, CoMTask)) for t in group):
                    required = rank
                    break
            self._required_for = (groups, required)
        return self._required_for[1]

    def _check_input(self, q, v) -> str:
        model = self.robot.model
        if (type(q) is np.ndarray and type(v) is np.ndarray and q.dtype == np.float64
                and v.dtype == np.float64 and q.shape == (model.nq,) and v.shape == (model.nv,)):
            # the common case in two reductions: finite sums mean finite entries (or values
            # beyond 1e308, which the detailed check below then reports)
            quat = q[3:7]
            if (math.isfinite(float(q.sum()) + float(v.sum()))
                    and abs(math.sqrt(float(quat @ quat)) - 1.0)
                    <= self.safety.max_unit_quaternion_error):
                return ""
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
        if abs(norm - 1.0) > self.safety.max_unit_quaternion_error:
            return f"base quaternion is not unit (norm {norm:.6f})"
        return ""

    def _fallback(self, message: str, v, t0: float, sol: HierarchySolution | None = None) -> ControlOutput:
        self._bad_ticks += 1
        if self._has_valid and self._bad_ticks <= self.safety.hold_ticks:
            tau, mode = self._last_tau.copy(), "hold"
        else:
            vj = np.asarray(v, dtype=float).reshape(-1)[6:] if np.size(v) == self.robot.model.nv else np.zeros(self.na)
            vj = np.where(np.isfinite(vj), vj, 0.0)
            # joint damping, within the torque limits like every other command
            tau, mode = np.clip(-self.safety.damping * vj, -self._limits, self._limits), "damping"
        return ControlOutput(tau=tau, mode=mode, message=message, solution=sol,
                             timings={"total": time.perf_counter() - t0}, t=self.last_time)
