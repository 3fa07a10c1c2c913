"""A stack of tasks by strict priority, turned into :class:`hidyn.hqp.Level` s each tick.

Priority and weight are given where a task is added (as in TSID's ``addMotionTask(task, weight,
level)``): the stack keeps the priority, and ``Stack.add(weight=)`` sets the task's own
``weight`` (so a task reweighted later, ``stack.task(name).weight = w``, takes effect at the
next tick). Tasks are named so they can be looked up, retargeted, reweighted or removed while
running.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from hidyn.errors import ConfigurationError, InputShapeError, NonFiniteInputError, StackError
from hidyn.hqp import Level
from hidyn.hqp.cascade import PackedLevels
from hidyn.model.state import RobotState
from hidyn.tasks import fused_rows
from hidyn.tasks import kernels as task_kernels
from hidyn.tasks.base import CONSTANT_ROWS, RowCountChanged, Rows, Task
from hidyn.tasks.layout import VariableLayout

_MAX_PLANS = 64  # plans kept per stack (per contact set, task set and structure)


@dataclass(frozen=True)
class TaskRowCount:
    """Rows one task produces in the current state (for the paper-style table)."""

    priority: int
    name: str
    kind: str
    equalities: int
    inequalities: int


class Stack:
    """Tasks grouped by priority; priority 1 is the highest.

    Args:
        name: the stack's name (e.g. ``"table2-balance"``).
        description: one line shown by ``hidyn stack show``.
    """

    def __init__(self, name: str = "stack", description: str = "") -> None:
        self.name = name
        self.description = description
        self._priority: dict[str, int] = {}
        self._tasks: dict[str, Task] = {}
        self._groups: list[list[Task]] | None = None  # priorities(), cached until an edit
        self._composition: tuple = ()  # the groups' task ids, made with _groups
        # plans per (layout id, composition, the tasks' structure keys): a plan made for tasks,
        # contacts and structures that come back (at every step of a walk) serves again
        self._plans: dict[tuple, _Plan] = {}
        self._current: dict[int, tuple[int, tuple, _Plan]] = {}  # per layout id: (epoch,
        # composition, plan) of the last assembly, the per-tick check
        #: changes at every edit (a task added, removed or moved): what a caller caching
        #: something found in the stack compares
        self.revision = 0

    # ----------------------------------------------------------------- editing
    def add(self, task: Task, priority: int, weight: float | np.ndarray | None = None) -> Task:
        """Add ``task`` at ``priority`` (1 = highest), optionally setting its row weight.

        Raises:
            StackError: a task of that name is already in the stack.
            ConfigurationError: priority is not a positive integer.
        """
        if not isinstance(task, Task):
            raise StackError(f"stack {self.name!r}: expected a Task, got {type(task).__name__}")
        if not isinstance(priority, (int, np.integer)) or priority < 1:
            raise ConfigurationError(
                f"stack {self.name!r}: priority of task {task.name!r} must be an integer >= 1, got {priority!r}"
            )
        if task.name in self._tasks:
            raise StackError(f"stack {self.name!r}: a task named {task.name!r} is already in the stack")
        if weight is not None:
            task.weight = weight
        self._tasks[task.name] = task
        self._priority[task.name] = int(priority)
        self._edited()
        return task

    def remove(self, name: str) -> Task:
        """Remove and return the task called ``name``.

        Raises:
            StackError: no such task (the message lists the tasks there are).
        """
        task = self.task(name)
        del self._tasks[name]
        del self._priority[name]
        self._edited()
        return task

    def _edited(self) -> None:
        self._groups = None
        self.revision += 1

    def task(self, name: str) -> Task:
        """The task called ``name``.

        Raises:
            StackError: no such task (the message lists the tasks there are).
        """
        try:
            return self._tasks[name]
        except KeyError:
            raise StackError(
                f"stack {self.name!r} has no task {name!r}; tasks: {sorted(self._tasks)}"
            ) from None

    def __contains__(self, name: str) -> bool:
        return name in self._tasks

    def __iter__(self) -> Iterator[Task]:
        return iter(self._tasks.values())

    def priority_of(self, name: str) -> int:
        """Priority of the task called ``name``."""
        self.task(name)
        return self._priority[name]

    def set_priority(self, name: str, priority: int) -> None:
        """Move a task to another priority."""
        task = self.remove(name)
        self.add(task, priority)

    def priorities(self) -> list[list[Task]]:
        """Tasks per priority, highest first; empty priorities in between are dropped."""
        if self._groups is None:
            order = sorted(set(self._priority.values()))
            self._groups = [[t for n, t in self._tasks.items() if self._priority[n] == p]
                            for p in order]
            self._composition = tuple(tuple(id(t) for t in group) for group in self._groups)
        return [list(group) for group in self._groups]

    # ---------------------------------------------------------------- per tick
    def compute_rows(self, state: RobotState, layout: VariableLayout) -> list[list[Rows]]:
        """Every task's rows for this tick, grouped by priority."""
        return [[task.compute(state, layout) for task in group] for group in self.priorities()]

    def build_levels(self, state: RobotState, layout: VariableLayout) -> list[Level]:
        """The hierarchy of this tick: one :class:`Level` per priority (Eqs. 3-4), weighted.

        Equal to stacking every task's ``compute`` rows; the arrays are this call's own
        (the controller's hot path uses :meth:`assemble`, which reuses its buffers).
        """
        packed, _cut = self.assemble(state, layout)
        return [Level.trusted(lv.A.copy(), lv.a.copy(), lv.B.copy(), lv.b.copy(), lv.name)
                for lv in (packed.level(k) for k in range(packed.num_levels))]

    def prepare(self, state: RobotState, layout: VariableLayout) -> None:
        """Make the plan of ``layout`` now (row ranges, constant entries), so that the first
        :meth:`assemble` for it does not (a controller calls this at construction and when
        the contact set changes, outside its ticks). Writes no rows."""
        if not state.is_updated:
            raise ConfigurationError("Stack.prepare: RobotState.update(q, v) must come first")
        self._plan_for(state, layout)

    def _plan_for(self, state: RobotState, layout: VariableLayout) -> _Plan:
        groups = self.priorities() if self._groups is None else self._groups
        current = self._current.get(id(layout))
        if (current is not None and current[0] == Task.structure_epoch
                and current[1] is self._composition and current[2].layout is layout
                and current[2].state is state):
            return current[2]  # nothing changed since the last assembly (every tick)
        key = (id(layout), self._composition,
               tuple(task.structure_key() for group in groups for task in group))
        plan = self._plans.get(key)
        if plan is None or plan.layout is not layout or plan.state is not state:
            if len(self._plans) >= _MAX_PLANS:  # callers that make a layout per call
                self._plans.clear()
                self._current.clear()
            plan = self._plans[key] = _Plan(self.priorities(), state, layout)
        plan.key = key
        self._current[id(layout)] = (Task.structure_epoch, self._composition, plan)
        return plan

    def assemble(self, state: RobotState, layout: VariableLayout,
                 deadline: float | None = None) -> tuple[PackedLevels, int]:
        """Write this tick's rows of every level into the stack's preallocated matrices.

        Each task has a fixed row range per layout (the plan, made the first time a contact
        set, task set and the tasks' structure keys occur, and kept for when they come back);
        it writes only its changing entries, and the row weights are applied in one compiled
        pass.

        Args:
            state: the updated robot state.
            layout: the variable layout of the active contacts.
            deadline: ``time.perf_counter()`` value after which no further level is
                assembled (the levels before are complete).

        Returns:
            ``(packed levels, number of complete levels)``; the packed matrices are reused
            by the next call.

        Raises:
            ConfigurationError: the state has not been updated.
        """
        if not state.is_updated:
            raise ConfigurationError("Stack.assemble: RobotState.update(q, v) must come first")
        plan = self._plan_for(state, layout)
        try:
            complete = plan.write(state, layout, deadline)
        except RowCountChanged:
            key = plan.key
            plan = self._plans[key] = _Plan(self.priorities(), state, layout)
            plan.key = key
            self._current[id(layout)] = (Task.structure_epoch, self._composition, plan)
            complete = plan.write(state, layout, deadline)
        return plan.packed, complete

    def _level_names(self) -> list[str]:
        return ["+".join(t.name for t in group) for group in self.priorities()]

    def row_counts(self, state: RobotState, layout: VariableLayout) -> list[TaskRowCount]:
        """How many rows each task gives in this state, in priority order."""
        out = []
        for rank, group in enumerate(self.priorities(), start=1):
            for task in group:
                rows = task.compute(state, layout)
                out.append(TaskRowCount(rank, task.name, type(task).__name__,
                                        rows.n_equalities, rows.n_inequalities))
        return out

    def table(self, state: RobotState, layout: VariableLayout) -> str:
        """The stack in the layout of the paper's Tables I-IV."""
        counts = self.row_counts(state, layout)
        lines = [f"{self.name}: {self.description}".rstrip(": "),
                 f"{'Priority':<9}{'eq':>5}{'ineq':>6}  Constraint/Task"]
        last = None
        for c in counts:
            shown = str(c.priority) if c.priority != last else ""
            last = c.priority
            lines.append(f"{shown:<9}{c.equalities:>5}{c.inequalities:>6}  {c.name} ({c.kind})")
        total_eq = sum(c.equalities for c in counts)
        total_in = sum(c.inequalities for c in counts)
        lines.append(f"{'total':<9}{total_eq:>5}{total_in:>6}")
        lines.append(f"DoFs: {state.na}   variables: {layout.n} ({layout.formulation} formulation, "
                     f"contacts: {', '.join(layout.active_contacts) or 'none'})")
        return "\n".join(lines)


class _Plan:
    """Row ranges, constant entries and row weights of every task for one layout.

    Raw (unweighted) rows live in ``A_raw``/``B_raw``; tasks write into views of them. The
    writers of the built-in tasks whose inputs live as long as the plan run inside one
    compiled call (:mod:`hidyn.tasks.fused_rows`, ``Task.fused_rows``), after the others'
    ``write_rows``; the same call copies the raw rows, times the per-row weights, into the
    packed matrices the cascade reads.
    """

    def __init__(self, groups: list[list[Task]], state: RobotState, layout: VariableLayout) -> None:
        task_kernels.warm_up()  # loaded at Controller construction already; a no-op then
        fused_rows.warm_up()
        self.fused = fused_rows.FusedRows()
        self.layout = layout
        self.state = state  # tasks may keep live views of this state's arrays
        self.key: tuple = ()  # the stack's key of this plan
        n = layout.n
        counts = [[task.row_counts(state, layout) for task in group] for group in groups]
        n_eq = sum(e for group in counts for e, _ in group)
        n_in = sum(i for group in counts for _, i in group)
        self.B_raw, self.b_raw = np.zeros((n_eq, n)), np.zeros(n_eq)
        self.A_raw, self.a_raw = np.zeros((n_in, n)), np.zeros(n_in)
        self.wB, self.wA = np.ones(n_eq), np.ones(n_in)
        B, b = np.zeros((n_eq, n)), np.zeros(n_eq)
        A, a = np.zeros((n_in, n)), np.zeros(n_in)
        io = np.zeros(len(groups) + 1, dtype=np.int64)
        eo = np.zeros(len(groups) + 1, dtype=np.int64)
        # per level: [(task, B, b, A, a views, what prepare_rows returned, eq and ineq slices)]
        self.levels: list[list[tuple]] = []
        self.calls: list[list[tuple]] = []
        re = ri = 0
        for k, (group, group_counts) in enumerate(zip(groups, counts, strict=True)):
            entries = []
            for task, (ne, ni) in zip(group, group_counts, strict=True):
                se, si = slice(re, re + ne), slice(ri, ri + ni)
                views = (self.B_raw[se], self.b_raw[se], self.A_raw[si], self.a_raw[si])
                prepared = task.prepare_rows(state, layout, *views)
                entries.append((task, *views, prepared, se, si))
                re += ne
                ri += ni
            self.levels.append(entries)
            # what write() calls per tick: the tasks that have rows here, bound once, unless
            # their writer runs in the fused call (or has nothing to write per tick)
            calls = []
            for entry in entries:
                if entry[6].stop == entry[6].start and entry[7].stop == entry[7].start:
                    continue
                form = entry[0].fused_rows(state, layout, *entry[1:6])
                if form is CONSTANT_ROWS:
                    continue
                if form is not None and self.fused.add(*form[:3]):
                    if len(form) > 3 and form[3] is not None:  # the part left to Python
                        calls.append((form[3], entry[1:6]))
                    continue
                calls.append((entry[0].write_rows, entry[1:6]))
            self.calls.append(calls)
            io[k + 1], eo[k + 1] = ri, re
        self.weight_epoch = -1
        self.packed = PackedLevels(A, a, B, b, io, eo,
                                   ["+".join(t.name for t in group) for group in groups])

    def _refresh_weights(self) -> None:
        """Per-row weights from the tasks (equalities first, then inequalities, per task)."""
        for entries in self.levels:
            for task, _B, _b, _A, _a, _prepared, se, si in entries:
                w = np.asarray(task.weight, dtype=float)
                ne = se.stop - se.start
                if w.ndim == 0:
                    self.wB[se] = w
                    self.wA[si] = w
                    continue
                if w.shape != (ne + si.stop - si.start,):
                    raise InputShapeError(
                        f"task {task.name!r}: weight has shape {w.shape} but the task has "
                        f"{ne + si.stop - si.start} rows ({ne} equalities then "
                        f"{si.stop - si.start} inequalities)")
                self.wB[se] = w[:ne]
                self.wA[si] = w[ne:]
        self.weight_epoch = Task.weight_epoch

    def write(self, state: RobotState, layout: VariableLayout, deadline: float | None) -> int:
        """Write every level's rows; returns how many levels are complete (all unless the
        deadline passed)."""
        if self.weight_epoch != Task.weight_epoch:
            self._refresh_weights()
        complete = 0
        for calls in self.calls:
            for write_rows, (B, b, A, a, prepared) in calls:
                write_rows(state, layout, B, b, A, a, prepared)
            complete += 1
            if deadline is not None and complete < len(self.levels) and time.perf_counter() > deadline:
                break
        packed = self.packed
        bad_in, bad_eq = self.fused.run(self.A_raw, self.a_raw, self.wA, packed.A, packed.a,
                                        self.B_raw, self.b_raw, self.wB, packed.B, packed.b)
        if bad_in >= 0 or bad_eq >= 0:
            raise NonFiniteInputError(self._describe_row(bad_eq, bad_in))
        return complete

    def _describe_row(self, bad_eq: int, bad_in: int) -> str:
        """Which task wrote the first non-finite row."""
        for entries in self.levels:
            for task, _B, _b, _A, _a, _prepared, se, si in entries:
                for row, rows, kind in ((bad_eq, se, "equality"), (bad_in, si, "inequality")):
                    if rows.start <= row < rows.stop:
                        return (f"task {task.name!r} produced NaN or inf in its {kind} row "
                                f"{row - rows.start}")
        return "the stack produced NaN or inf"  # pragma: no cover
