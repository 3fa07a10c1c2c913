"""A stack of tasks by strict priority, turned into :class:`hidyn.hqp.Level` s each tick.

Priority and weight are set where a task is added (as in TSID's ``addMotionTask(task, weight,
level)``), not inside the task; tasks are named so they can be looked up, retargeted,
reweighted or removed while running.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from hidyn.errors import ConfigurationError, StackError
from hidyn.hqp import Level
from hidyn.model.state import RobotState
from hidyn.tasks.base import Rows, Task, apply_row_weight
from hidyn.tasks.layout import VariableLayout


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
        return task

    def remove(self, name: str) -> Task:
        """Remove and return the task called ``name``.

        Raises:
            StackError: no such task (the message lists the tasks there are).
        """
        task = self.task(name)
        del self._tasks[name]
        del self._priority[name]
        return task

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
        order = sorted(set(self._priority.values()))
        return [[t for n, t in self._tasks.items() if self._priority[n] == p] for p in order]

    # ---------------------------------------------------------------- per tick
    def compute_rows(self, state: RobotState, layout: VariableLayout) -> list[list[Rows]]:
        """Every task's rows for this tick, grouped by priority."""
        return [[task.compute(state, layout) for task in group] for group in self.priorities()]

    def build_levels(self, state: RobotState, layout: VariableLayout) -> list[Level]:
        """The hierarchy of this tick: one :class:`Level` per priority (Eqs. 3-4).

        Each task's blocks are written straight into the level's matrices (one allocation per
        level and kind), weighted in place; equal to stacking ``task.compute`` rows.
        """
        if not state.is_updated:
            raise ConfigurationError("Stack.build_levels: RobotState.update(q, v) must come first")
        n = layout.n
        levels = []
        for group, name in zip(self.priorities(), self._level_names(), strict=True):
            parts = []  # (task, blocks, weight)
            sizes = {"equality": 0, "inequality": 0}
            for task in group:
                blocks = task.compute_blocks(state, layout)
                if not isinstance(blocks, (list, tuple)):
                    blocks = (blocks,)
                for blk in blocks:
                    sizes[blk.kind] += blk.c.shape[0]
                parts.append((task, blocks))
            B = np.zeros((sizes["equality"], n))
            b = np.zeros(sizes["equality"])
            A = np.zeros((sizes["inequality"], n))
            a = np.zeros(sizes["inequality"])
            rows = {"equality": 0, "inequality": 0}
            for task, blocks in parts:
                start = dict(rows)
                for blk in blocks:
                    C, cvec = (B, b) if blk.kind == "equality" else (A, a)
                    r0 = rows[blk.kind]
                    r1 = r0 + blk.c.shape[0]
                    layout.write_rows(blk, state, C[r0:r1], cvec[r0:r1])
                    rows[blk.kind] = r1
                eq = slice(start["equality"], rows["equality"])
                ineq = slice(start["inequality"], rows["inequality"])
                apply_row_weight(task.name, task.weight, A[ineq], a[ineq], B[eq], b[eq])
            levels.append(Level.trusted(A, a, B, b, name))
        return levels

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
