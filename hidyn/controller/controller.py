"""The whole-body controller: state in, joint torques out, once per control tick.

Per tick: one :class:`~hidyn.model.state.RobotState` update (Pinocchio), every task's rows for
the active contacts and formulation, the strict-priority cascade, then the torques (Eq. 14 in
the reduced formulation, read off ``y`` in the full one). Inside the loop nothing raises: a bad
input or a failed solve yields a defined safe command (hold the last valid torques for a few
ticks, then joint damping), reported in :class:`ControlOutput`.
"""

from __future__ import annotations

import time

import numpy as np

from hidyn.controller.output import ControlMode, ControlOutput, centre_of_pressure
from hidyn.controller.safety import SafeCommand, SafetyConfig
from hidyn.controller.stack import Stack
from hidyn.errors import ConfigurationError, HidynError
from hidyn.hqp import HierarchicalSolver, HierarchySolution
from hidyn.model.robot import Robot
from hidyn.model.state import RobotState
from hidyn.tasks import fused_rows
from hidyn.tasks import kernels as task_kernels
from hidyn.tasks.layout import Formulation, VariableLayout
from hidyn.tasks.motion import CoMTask, FrameTask, MomentumTask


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
        safety: fallback behaviour (the policy: :attr:`safe_command`).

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
        safety: SafetyConfig = SafetyConfig(),  # noqa: B008 -- frozen, never mutated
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
        fused_rows.warm_up()  # the stack's one call to them
        self._layouts: dict[tuple[str, ...], VariableLayout] = {}
        self._solvers: dict[tuple[str, ...], HierarchicalSolver] = {}
        self._active: tuple[str, ...] = ()
        self.set_active_contacts(active_contacts if active_contacts is not None
                                 else tuple(c.name for c in robot.contacts))
        self._required_for: tuple = (None, 1)  # (stack groups, levels a command needs)
        #: input check, clipping and the hold-then-damping fallback
        self.safe_command = SafeCommand(safety, robot.model, robot.torque_limits,
                                        robot.actuated_joint_names)
        #: seconds spent at construction loading (first time on a machine: compiling) the
        #: compiled kernels of the row assembly and the cascade
        self.setup_time_s = time.perf_counter() - start
        self.last_time = 0.0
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
        names = self.robot.check_contact_names(names)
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
        problem = self.safe_command.check_input(q, v)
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
        if not sol.ok and solved < min(self._required_levels(), sol.num_levels):
            failed = sol.levels[solved]
            return self._fallback(f"level {solved + 1} ({failed.name}) {failed.status.value}: "
                                  f"{failed.message}", v, t0, sol)
        y = sol.y
        if layout.tau is None:  # Eq. 14, qdd and the CoPs in one compiled pass
            tau, qdd, cop_rows, beyond = layout.reduced_outputs(
                y, self.state, self.safe_command.clip_bound, checked=True)
            cops = dict(zip(layout.active_contacts, cop_rows, strict=True))
        else:
            tau = layout.torques(y, self.state)
            beyond = 0 if np.isfinite(tau).all() else -1
            qdd, cops = layout.accelerations(y).copy(), layout.cops(y, self.state)
        if beyond < 0:
            return self._fallback("non-finite torques", v, t0, sol)
        mode, message = ControlMode.OK, ""
        if not sol.ok:
            bad = sol.levels[solved]
            mode = ControlMode.DEGRADED
            message = f"levels from {solved + 1} ({bad.name}) not solved: {bad.status.value} {bad.message}".strip()
        # physics first: a slackened top level (e.g. joints beyond their limits, a lost
        # contact) means the plan is not consistent; its torques may break the limits, which
        # that level holds otherwise: they are clipped (the last safety net) and it is said
        if packed.num_levels:
            residual = sol.level_residual(0)
            if residual > self.safety.physics_tolerance:
                mode = ControlMode.DEGRADED
                message = (f"level 1 ({sol.levels[0].name}) not satisfiable: residual "
                           f"{residual:.3g}; " + message).strip("; ")
        if beyond or layout.tau is not None:
            tau, _, clipped = self.safe_command.clip(tau)
            if clipped:
                mode = ControlMode.DEGRADED
                message = (message + "; " + clipped).strip("; ")
        wrenches = {c: y[s] for c, s in layout.contact_slices}
        self.safe_command.accept(tau)
        t4 = time.perf_counter()
        return ControlOutput(
            tau=tau, mode=mode, message=message, qdd=qdd, wrenches=wrenches, cop=cops,
            solution=sol,
            timings={"model": t1 - t0, "tasks": t2 - t1, "solve": t3 - t2, "total": t4 - t0},
            t=self.last_time,
        )

    def cop_in_sole(self, contact: str, wrench: np.ndarray) -> np.ndarray:
        """Centre of pressure [m] in the sole frame of a LOCAL_WORLD_ALIGNED wrench at the sole."""
        return centre_of_pressure(self.state, contact, wrench)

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

    def _fallback(self, message: str, v, t0: float, sol: HierarchySolution | None = None) -> ControlOutput:
        return self.safe_command.fallback(message, v, t0, self.last_time, sol)


__all__ = ["ControlMode", "ControlOutput", "Controller", "SafetyConfig"]
