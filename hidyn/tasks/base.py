"""Task rows, the abstract task, and parameter validation shared by all tasks.

A task turns the :class:`~hidyn.model.state.RobotState` of the current tick into affine rows
over the QP variable ``y`` (paper Eqs. 3-4, the ``hidyn.hqp`` convention):

* equalities ``B y + b = 0``;
* inequalities ``A y + a <= 0``.

Tasks are written once, in terms of the physical blocks ``qdd``, ``lambda_c`` and ``tau``
(:class:`Blocks`); the :class:`~hidyn.tasks.layout.VariableLayout` maps them onto ``y`` in the
full or the reduced (Eq. 14) formulation. The task's weight (the ``V``/``W`` of Eqs. 6-7, a
scalar or one value per row) multiplies its rows.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hidyn.errors import ConfigurationError, HidynError, InputShapeError, NonFiniteInputError
from hidyn.tasks.layout import Blocks, VariableLayout

if TYPE_CHECKING:
    from hidyn.model.state import RobotState

__all__ = [
    "Blocks",
    "RowCountChanged",
    "Rows",
    "Task",
    "active_contacts",
    "apply_row_weight",
    "check_gain",
    "check_vector",
    "contact_columns",
    "stack_rows",
]

@dataclass(frozen=True, slots=True)
class Rows:
    """One task's affine rows over ``y`` for the current tick.

    ``A y + a <= 0`` (Eq. 3) and ``B y + b = 0`` (Eq. 4); either may have zero rows.

    Attributes:
        name: name of the task that produced the rows.
        A: ``(m, n)``; a: ``(m,)``; B: ``(k, n)``; b: ``(k,)``.
    """

    name: str
    A: NDArray[np.float64]
    a: NDArray[np.float64]
    B: NDArray[np.float64]
    b: NDArray[np.float64]

    @property
    def n(self) -> int:
        """Number of variables (columns)."""
        return int(self.A.shape[1])

    @property
    def n_equalities(self) -> int:
        """Number of equality rows."""
        return int(self.B.shape[0])

    @property
    def n_inequalities(self) -> int:
        """Number of inequality rows."""
        return int(self.A.shape[0])

    @classmethod
    def from_blocks(
        cls,
        name: str,
        blocks: Blocks | Sequence[Blocks],
        layout: VariableLayout,
        state: RobotState,
        weight: float | NDArray[np.float64] = 1.0,
    ) -> Rows:
        """Convert block rows through the layout, multiply by the weight, split by kind."""
        n = layout.n
        if isinstance(blocks, Blocks):  # fast path: one kind of rows
            C, c = layout.to_matrix(blocks, state)
            empty_C, empty_c = np.zeros((0, n)), np.zeros(0)
            if blocks.kind == "equality":
                A, a, B, b = empty_C, empty_c, C, c
            else:
                A, a, B, b = C, c, empty_C, empty_c
        else:
            eq_C, eq_c, in_C, in_c = [], [], [], []
            for blk in blocks:
                C, c = layout.to_matrix(blk, state)
                (eq_C if blk.kind == "equality" else in_C).append(C)
                (eq_c if blk.kind == "equality" else in_c).append(c)
            B = np.vstack(eq_C) if eq_C else np.zeros((0, n))
            b = np.concatenate(eq_c) if eq_c else np.zeros(0)
            A = np.vstack(in_C) if in_C else np.zeros((0, n))
            a = np.concatenate(in_c) if in_c else np.zeros(0)
        apply_row_weight(name, weight, A, a, B, b)
        return cls(name=name, A=A, a=a, B=B, b=b)


def apply_row_weight(name: str, weight: float | NDArray[np.float64], A: NDArray[np.float64],
                     a: NDArray[np.float64], B: NDArray[np.float64], b: NDArray[np.float64]) -> None:
    """Multiply a task's rows by its weight (the ``V``/``W`` of Eqs. 6-7), in place.

    ``weight`` is a scalar or one value per row, equalities (``B``, ``b``) first, then
    inequalities (``A``, ``a``).

    Raises:
        InputShapeError: a per-row weight whose length is not the task's row count.
    """
    w = np.asarray(weight, dtype=float)
    if w.ndim == 0:
        if w != 1.0:
            for M in (A, a, B, b):
                M *= w
        return
    k = B.shape[0]
    if w.shape != (k + A.shape[0],):
        raise InputShapeError(
            f"task {name!r}: weight has shape {w.shape} but the task has {k + A.shape[0]} rows "
            f"({k} equalities then {A.shape[0]} inequalities)"
        )
    B *= w[:k, None]
    b *= w[:k]
    A *= w[k:, None]
    a *= w[k:]


def stack_rows(
    rows: Sequence[Rows], n: int
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Stack the rows of several tasks of one priority level (Eqs. 3-4).

    Args:
        rows: the tasks' rows, all over the same ``y`` of size ``n``.
        n: number of variables.

    Returns:
        ``(A, a, B, b)`` with ``A y + a <= 0`` and ``B y + b = 0``; a kind without rows gives
        ``(0, n)`` / ``(0,)`` arrays.

    Raises:
        InputShapeError: some rows do not have ``n`` columns.
    """
    for r in rows:
        if r.A.shape[1] != n or r.B.shape[1] != n:
            raise InputShapeError(
                f"stack_rows: task {r.name!r} has {r.A.shape[1]} columns, expected {n}"
            )
    A = [r.A for r in rows if r.A.shape[0]]
    a = [r.a for r in rows if r.A.shape[0]]
    B = [r.B for r in rows if r.B.shape[0]]
    b = [r.b for r in rows if r.B.shape[0]]
    return (
        np.vstack(A) if A else np.zeros((0, n)),
        np.concatenate(a) if a else np.zeros(0),
        np.vstack(B) if B else np.zeros((0, n)),
        np.concatenate(b) if b else np.zeros(0),
    )


# ------------------------------------------------------------------------ validation
def check_vector(
    owner: str, param: str, value: ArrayLike, size: int | None = None, *, allow_scalar: bool = False,
    out: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """Validate a finite vector parameter and return it as a float array (copy).

    Args:
        owner: name used in error messages (the task's name).
        param: parameter name used in error messages.
        value: the value.
        size: required length (None: any 1-D length).
        allow_scalar: broadcast a scalar to ``size``.
        out: an array of the validated shape to copy the value into (and return); nothing is
            written when the value is rejected.

    Raises:
        InputShapeError: wrong shape. NonFiniteInputError: NaN or inf.
    """
    if (type(value) is np.ndarray and value.dtype == np.float64 and value.ndim == 1
            and (size is None or value.shape[0] == size)
            and math.isfinite(value.dot(value))):  # finite exactly when every entry is
        # the per-tick case (a target set every tick): 0.5 us, not 1.8
        if out is not None and out.shape == value.shape:
            np.copyto(out, value)
            return out
        return value.copy()
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as e:
        raise InputShapeError(f"task {owner!r}: {param} must be numeric, got {value!r}") from e
    if arr.ndim == 0 and allow_scalar and size is not None:
        arr = np.full(size, float(arr))
    if arr.ndim != 1 or (size is not None and arr.shape != (size,)):
        want = f"({size},)" if size is not None else "a 1-D array"
        raise InputShapeError(f"task {owner!r}: {param} must have shape {want}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise NonFiniteInputError(f"task {owner!r}: {param} holds NaN or inf: {arr}")
    if out is not None and out.shape == arr.shape:
        np.copyto(out, arr)
        return out
    return arr


def check_gain(owner: str, param: str, value: ArrayLike, size: int) -> NDArray[np.float64]:
    """Validate a gain (scalar or ``size``-vector, finite, >= 0); returns a ``(size,)`` array.

    Raises:
        InputShapeError: wrong shape. NonFiniteInputError: NaN/inf.
        ConfigurationError: a negative entry.
    """
    arr = np.array(value, dtype=float) if not isinstance(value, np.ndarray) else value.astype(float)
    if arr.ndim == 0:
        arr = np.full(size, float(arr))
    if arr.shape != (size,):
        raise InputShapeError(
            f"task {owner!r}: gain {param} must be a scalar or have shape ({size},), got {arr.shape}"
        )
    if not np.isfinite(arr).all():
        raise NonFiniteInputError(f"task {owner!r}: gain {param} holds NaN or inf: {arr}")
    if (arr < 0).any():
        raise ConfigurationError(f"task {owner!r}: gain {param} must be >= 0, got {arr}")
    return arr


class RowCountChanged(HidynError):
    """A task's rows no longer fit the rows reserved for it (the stack re-plans)."""


class _StructureChange:
    """``task._structure_changed(aspect=None, value=None)``: tell stacks that the task's row
    count or constant rows changed. With ``aspect`` (a name) and ``value`` (hashable: the
    new value of what changed, e.g. the set of contacts being unloaded), a plan made earlier
    for that value serves again once it is back; without, the change counts as new, as does
    ``Task._structure_changed()`` called on the class (for every task's plans). A setter that
    replaces an array a plan may address declares no value: the old array's plan must not
    serve the new one."""

    #: changes declared on the class, not by a task
    unattributed = 0

    def __get__(self, task: Task | None, owner: type) -> Callable[..., None]:
        def changed(aspect: str | None = None, value: Hashable = None) -> None:
            Task.structure_epoch += 1
            if task is None:
                _StructureChange.unattributed += 1
            elif aspect is None:
                task.__dict__["_structure_changes"] = task.__dict__.get("_structure_changes", 0) + 1
            else:
                task.__dict__.setdefault("_structure_values", {})[aspect] = value
        return changed


class Task(ABC):
    """A named control objective or constraint producing affine rows each tick.

    Subclasses implement :meth:`compute_blocks`; :meth:`compute` converts the blocks through
    the layout and applies the weight.

    The controller's hot path does not go through blocks: a stack reserves a fixed row range
    per task (:meth:`row_counts`, once per contact set), lets the task write its constant
    entries once (:meth:`prepare_rows`) and then only its changing entries each tick
    (:meth:`write_rows`), unweighted, straight into the level matrices. The default
    implementations derive all three from :meth:`compute_blocks`, so a task written in
    Python with blocks only works unchanged (just slower). A task whose row count or
    constant entries change calls ``self._structure_changed()``, with the aspect and its new
    value where a plan made for that value may serve again (:meth:`structure_key`).

    Args:
        name: unique name of the task in a stack (used to retarget / remove it).
        weight: scalar or per-row weight (``V``/``W`` of Eqs. 6-7), > 0.
    """

    #: incremented whenever any task's row count or constant rows change (stacks re-plan)
    structure_epoch: int = 0
    #: incremented whenever any task's weight changes (stacks refresh their row weights)
    weight_epoch: int = 0

    def __init__(self, name: str, weight: float | ArrayLike = 1.0) -> None:
        if not isinstance(name, str) or not name:
            raise ConfigurationError(f"task name must be a non-empty string, got {name!r}")
        self._name = name
        self._weight: float | NDArray[np.float64] = 1.0
        self.weight = weight  # type: ignore[assignment]

    @property
    def name(self) -> str:
        """Name of the task."""
        return self._name

    @property
    def weight(self) -> float | NDArray[np.float64]:
        """Scalar or per-row weight multiplying the rows (Eqs. 6-7)."""
        return self._weight

    @weight.setter
    def weight(self, value: float | ArrayLike) -> None:
        arr = np.array(value, dtype=float)
        if arr.ndim > 1:
            raise InputShapeError(
                f"task {self._name!r}: weight must be a scalar or a 1-D array, got shape {arr.shape}"
            )
        if not np.isfinite(arr).all():
            raise NonFiniteInputError(f"task {self._name!r}: weight holds NaN or inf")
        if (arr <= 0).any():
            raise ConfigurationError(f"task {self._name!r}: weight must be > 0, got {arr}")
        self._weight = float(arr) if arr.ndim == 0 else arr
        Task.weight_epoch += 1

    _structure_changed = _StructureChange()

    def structure_key(self) -> tuple:
        """What a stack's plan of this task's rows was made for (hashable): the values this
        task's structural changes declared (``_structure_changed`` with an aspect), and
        how many changes it declared without one. A plan a stack made for the same tasks,
        contact set and keys serves again, without re-planning (a foot's unloading, its
        normal-force cap or a CoP margin going and coming back at every step)."""
        return (_StructureChange.unattributed, self.__dict__.get("_structure_changes", 0),
                tuple(sorted(self.__dict__.get("_structure_values", {}).items())))

    # ----------------------------------------------------------- fast assembly
    def row_counts(self, state: RobotState, layout: VariableLayout) -> tuple[int, int]:
        """``(equalities, inequalities)`` the task gives for this layout (fixed until
        :meth:`_structure_changed`)."""
        blocks = self.compute_blocks(state, layout)
        if isinstance(blocks, Blocks):
            blocks = (blocks,)
        eq = sum(blk.m for blk in blocks if blk.kind == "equality")
        return eq, sum(blk.m for blk in blocks if blk.kind != "equality")

    def fused_rows(self, state: RobotState, layout: VariableLayout, B, b, A, a, prepared):
        """How the stack may run :meth:`write_rows` inside its one compiled call
        (:mod:`hidyn.tasks.fused_rows`): ``(op code, arrays, scalars)``, with arrays that live as
        long as the plan (a setter that replaces one calls :meth:`_structure_changed`), and
        optionally a fourth item: a writer with :meth:`write_rows`' signature for what the
        compiled kernel does not write, called each tick before it; :data:`CONSTANT_ROWS` when
        the rows do not change from tick to tick; None (the default): the stack calls
        :meth:`write_rows`."""
        return

    def prepare_rows(self, state: RobotState, layout: VariableLayout, B: NDArray[np.float64],
                     b: NDArray[np.float64], A: NDArray[np.float64], a: NDArray[np.float64]):
        """Write the entries that do not change from tick to tick into zeroed views (once per
        contact set and stack plan); returns what :meth:`write_rows` needs for this plan (kept
        by the plan, since one task may serve several contact sets). Default: nothing."""
        return

    def write_rows(self, state: RobotState, layout: VariableLayout, B: NDArray[np.float64],
                   b: NDArray[np.float64], A: NDArray[np.float64], a: NDArray[np.float64],
                   prepared=None) -> None:
        """Write this tick's unweighted rows ``B y + b = 0``, ``A y + a <= 0`` into the views
        reserved for the task (entries written by :meth:`prepare_rows` are kept).

        Default: from :meth:`compute_blocks` through the layout (every entry rewritten).
        ``prepared`` is what :meth:`prepare_rows` returned for this plan.

        Raises:
            RowCountChanged: the blocks do not fill the reserved rows.
        """
        blocks = self.compute_blocks(state, layout)
        if isinstance(blocks, Blocks):
            blocks = (blocks,)
        for M in (B, b, A, a):
            M[...] = 0.0
        used = {"equality": 0, "inequality": 0}
        for blk in blocks:
            C, c = (B, b) if blk.kind == "equality" else (A, a)
            r0 = used[blk.kind]
            r1 = r0 + blk.m
            if r1 > C.shape[0]:
                raise RowCountChanged(f"task {self._name!r}: more {blk.kind} rows than planned")
            layout.write_rows(blk, state, C[r0:r1], c[r0:r1])
            used[blk.kind] = r1
        if used["equality"] != B.shape[0] or used["inequality"] != A.shape[0]:
            raise RowCountChanged(f"task {self._name!r}: fewer rows than planned")

    @abstractmethod
    def compute_blocks(
        self, state: RobotState, layout: VariableLayout
    ) -> Blocks | Sequence[Blocks]:
        """Rows of the task on the blocks ``qdd``, ``lambda_c``, ``tau`` for this tick."""

    def compute(self, state: RobotState, layout: VariableLayout) -> Rows:
        """Rows of the task over ``y`` for this tick (weighted).

        Raises:
            ConfigurationError: the state has not been updated yet.
        """
        if not state.is_updated:
            raise ConfigurationError(
                f"task {self._name!r}: RobotState.update(q, v) must be called before compute()"
            )
        return Rows.from_blocks(
            self._name, self.compute_blocks(state, layout), layout, state, self._weight
        )

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self._name!r})"


#: :meth:`Task.fused_rows`' answer for a task whose rows are all written by prepare_rows
CONSTANT_ROWS = (0, (), ())


def contact_columns(state: RobotState, contacts: Sequence[str],
                    layout: VariableLayout) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """``(frames, cols)`` for the row kernels: each contact's index in the state's stacked
    arrays and the first column of its wrench in y."""
    frames = np.array([state.contact_index(c) for c in contacts], dtype=np.int64)
    cols = np.array([layout.contact_slice(c).start for c in contacts], dtype=np.int64)
    return frames, cols


def active_contacts(contacts: Sequence[str] | None, layout: VariableLayout) -> tuple[str, ...]:
    """The contacts of a contact task that are active in the layout (None: all active)."""
    if contacts is None:
        return layout.active_contacts
    return tuple(c for c in contacts if layout.is_active(c))
