"""Typed results of the cascade: per-level outcome and the whole solution."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np


class LevelStatus(enum.Enum):
    """How one priority level ended."""

    #: the least-squares step met every carried and own inequality: no QP was needed
    OPTIMAL_LEAST_SQUARES = "optimal_least_squares"
    #: the least-squares step broke inequalities; a step with rows held at their bounds (the
    #: rows held in the last solve, those the step broke, or a primal active-set method's
    #: working set) broke none and was certified optimal by the KKT conditions (no QP)
    OPTIMAL_PINNED = "optimal_pinned"
    #: solved by a QP of the back-end
    OPTIMAL_QP = "optimal_qp"
    #: the higher levels left no freedom; the level was only evaluated
    NO_FREEDOM = "no_freedom"
    #: the level had no rows
    EMPTY = "empty"
    #: the level's QP failed; the solution is the one of the levels above
    FAILED = "failed"
    #: not attempted, because a level above failed
    NOT_SOLVED = "not_solved"
    #: not attempted, because the time budget ran out
    DEADLINE = "deadline"

    @property
    def solved(self) -> bool:
        """True when the level's rows were optimised (or evaluated) at the returned y."""
        return self in _SOLVED


_SOLVED = frozenset({LevelStatus.OPTIMAL_LEAST_SQUARES, LevelStatus.OPTIMAL_PINNED,
                     LevelStatus.OPTIMAL_QP, LevelStatus.NO_FREEDOM, LevelStatus.EMPTY})


@dataclass
class LevelResult:
    """Outcome of one level (Eqs. 5-7 at the returned y).

    Attributes:
        name: the level's name.
        status: how it ended.
        v: (m,) optimal inequality slacks ``max(0, Ā y + ā)`` (Eq. 6), >= 0.
        w: (p,) equality residual ``B̄ y + b̄`` (Eq. 7).
        active: (m,) bool, inequality rows at their bound (or relaxed) at the solution.
        rank: rank of this level's equalities in the nullspace of the levels above.
        nullspace_dim: dimension left for the levels below.
        qp_iterations: back-end iterations summed over this level's QP solves (0 if none).
        qp_solves: how many QPs this level needed (0 when the least-squares step sufficed).
        time_s: wall time spent on the level [s].
        message: a human-readable note when something went wrong.
    """

    name: str
    status: LevelStatus
    v: np.ndarray
    w: np.ndarray
    active: np.ndarray
    rank: int = 0
    nullspace_dim: int = 0
    qp_iterations: int = 0
    qp_solves: int = 0
    time_s: float = 0.0
    message: str = ""
    #: ``max(|w|, v)`` when the producer computed it already (see :attr:`max_residual`)
    residual: float | None = None

    @property
    def cost(self) -> float:
        """The level's objective ``||v||^2 + ||w||^2`` (Eq. 5)."""
        return float(self.v @ self.v + self.w @ self.w)

    @property
    def max_residual(self) -> float:
        """Largest slack of the level, ``max(|w|, v)`` (0 when it holds exactly)."""
        if self.residual is not None:
            return self.residual
        return max(float(np.abs(self.w).max(initial=0.0)), float(self.v.max(initial=0.0)))


@dataclass
class HierarchySolution:
    """The cascade's answer.

    Attributes:
        y: (n,) solution; always finite and usable, even when a level failed (it is then the
            solution of the levels above the failed one).
        levels: one :class:`LevelResult` per input level, in priority order.
        time_s: wall time of the whole solve [s].
        backend: name of the QP back-end used.
    """

    y: np.ndarray
    levels: list[LevelResult] = field(default_factory=list)
    time_s: float = 0.0
    backend: str = ""

    @property
    def ok(self) -> bool:
        """True when every level was solved."""
        return all(level.status.solved for level in self.levels)

    @property
    def num_solved_levels(self) -> int:
        """Number of leading levels that were solved (the prefix that y is optimal for)."""
        count = 0
        for level in self.levels:
            if not level.status.solved:
                break
            count += 1
        return count

    @property
    def qp_solves(self) -> int:
        """Total QPs solved over all levels."""
        return sum(level.qp_solves for level in self.levels)

    @property
    def num_levels(self) -> int:
        """``len(levels)``."""
        return len(self.levels)

    def level_residual(self, k: int) -> float:
        """``levels[k].max_residual`` (without building the level results where the solver
        keeps them packed)."""
        return self.levels[k].max_residual

    def summary(self) -> str:
        """One line per level: name, status, cost, rank, QPs, time."""
        lines = [f"hierarchy: {len(self.levels)} levels, {self.time_s * 1e6:.1f} us, backend {self.backend}"]
        for k, lv in enumerate(self.levels):
            lines.append(
                f"  {k + 1}. {lv.name or '-':<24} {lv.status.value:<22} cost {lv.cost:10.3e}"
                f"  rank {lv.rank:3d}  free {lv.nullspace_dim:3d}  QPs {lv.qp_solves}"
                f"  {lv.time_s * 1e6:7.1f} us" + (f"  ({lv.message})" if lv.message else "")
            )
        return "\n".join(lines)


class PackedSolution(HierarchySolution):
    """A :class:`HierarchySolution` whose every level was solved, with the per-level results
    built only when :attr:`levels` is first read (a control tick reads ``y``, :attr:`ok`, the
    QP count and the top level's residual: building the level objects would cost more than
    the least-squares cascade of a small stack).

    Args:
        y: (n,) solution.
        build: ``build() -> list[LevelResult]``, called once, on first access.
        qp_solves: total QPs of the solve.
        residuals: (K,) ``max_residual`` per level.
        time_s: wall time of the solve [s]. backend: the QP back-end's name.
    """

    def __init__(self, y: np.ndarray, build, qp_solves: int, residuals: np.ndarray,
                 time_s: float, backend: str) -> None:
        self.y = y
        self.time_s = time_s
        self.backend = backend
        self._build = build
        self._levels: list[LevelResult] | None = None
        self._qp_solves = qp_solves
        self._residuals = residuals

    @property  # type: ignore[override]
    def levels(self) -> list[LevelResult]:
        if self._levels is None:
            self._levels = self._build()
        return self._levels

    @levels.setter
    def levels(self, value: list[LevelResult]) -> None:
        self._levels = value

    @property
    def ok(self) -> bool:
        return True

    @property
    def num_solved_levels(self) -> int:
        return int(self._residuals.shape[0])

    @property
    def num_levels(self) -> int:
        return int(self._residuals.shape[0])

    @property
    def qp_solves(self) -> int:
        return self._qp_solves

    def level_residual(self, k: int) -> float:
        return float(self._residuals[k])

    def __repr__(self) -> str:
        return (f"PackedSolution(y={self.y!r}, levels={self.levels!r}, time_s={self.time_s!r}, "
                f"backend={self.backend!r})")

    def __eq__(self, other) -> bool:
        if not isinstance(other, HierarchySolution):
            return NotImplemented
        return (self.y is other.y or np.array_equal(self.y, other.y)) and \
            self.levels == other.levels and self.backend == other.backend
