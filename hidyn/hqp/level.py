"""One priority level of a hierarchy: inequalities ``A y + a <= 0`` and equalities ``B y + b = 0``.

Mirrors Eqs. (3)-(4) of Herzog et al. (2014); the optional row weights are the diagonal (or full)
matrices V and W of Eq. (5): the level is stored already weighted, ``Ā = V A``, ``ā = V a``,
``B̄ = W B``, ``b̄ = W b``, which is what the cascade works on.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hidyn.errors import ConfigurationError, InputShapeError, NonFiniteInputError

_EMPTY = np.zeros(0)


def _as_float(value, what: str, owner: str) -> np.ndarray:
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError) as e:
        raise InputShapeError(f"{owner}: {what} is not a numeric array ({e})") from e


def _as_matrix(value, what: str, owner: str) -> np.ndarray | None:
    if value is None:
        return None
    arr = _as_float(value, what, owner)
    if arr.ndim == 1 and arr.size == 0:
        arr = arr.reshape(0, 0)
    if arr.ndim != 2:
        raise InputShapeError(f"{owner}: {what} must be a 2-D matrix, got shape {arr.shape}")
    return arr


def _as_vector(value, what: str, owner: str) -> np.ndarray | None:
    if value is None:
        return None
    arr = _as_float(value, what, owner)
    if arr.ndim == 2 and 1 in arr.shape:
        arr = arr.reshape(-1)
    if arr.ndim != 1:
        raise InputShapeError(f"{owner}: {what} must be a 1-D vector, got shape {arr.shape}")
    return arr


def _check_finite(arr: np.ndarray, what: str, owner: str) -> None:
    if arr.size and not np.isfinite(arr).all():
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise NonFiniteInputError(
            f"{owner}: {what} holds NaN or inf (first at index {tuple(int(i) for i in bad)})"
        )


def _weighted(M: np.ndarray, m: np.ndarray, weight, what: str, owner: str):
    if weight is None:
        return M, m
    w = _as_float(weight, what, owner)
    rows = M.shape[0]
    if w.ndim == 0:
        w = np.full(rows, float(w))
    if w.ndim == 1:
        if w.shape[0] != rows:
            raise InputShapeError(
                f"{owner}: {what} has {w.shape[0]} weights for {rows} rows"
            )
        _check_finite(w, what, owner)
        if (w < 0).any():
            raise ConfigurationError(f"{owner}: {what} has negative weights (they would flip rows)")
        return M * w[:, None], m * w
    if w.shape != (rows, rows):
        raise InputShapeError(f"{owner}: {what} must be ({rows},) or ({rows}, {rows}), got {w.shape}")
    _check_finite(w, what, owner)
    return w @ M, w @ m


@dataclass(frozen=True, eq=False)
class Level:
    """The rows of one priority level.

    Args:
        A: (m, n) inequality matrix of ``A y + a <= 0`` (Eq. 3), or None for no inequalities.
        a: (m,) inequality offset.
        B: (p, n) equality matrix of ``B y + b = 0`` (Eq. 4), or None for no equalities.
        b: (p,) equality offset.
        V: weights of the inequality rows (Eq. 5): a scalar, an (m,) vector (diagonal) or (m, m).
        W: weights of the equality rows: a scalar, a (p,) vector or (p, p).
        name: shown in diagnostics and error messages.

    Raises:
        InputShapeError: a matrix or vector of the wrong shape; the message names the level and
            the matrix.
        NonFiniteInputError: NaN or inf anywhere.
    """

    A: np.ndarray | None = None
    a: np.ndarray | None = None
    B: np.ndarray | None = None
    b: np.ndarray | None = None
    V: object = None
    W: object = None
    name: str = ""
    n: int = field(init=False)

    def __post_init__(self) -> None:
        owner = f"level {self.name!r}" if self.name else "level"
        A = _as_matrix(self.A, "A", owner)
        a = _as_vector(self.a, "a", owner)
        B = _as_matrix(self.B, "B", owner)
        b = _as_vector(self.b, "b", owner)
        if (A is None) != (a is None):
            raise InputShapeError(f"{owner}: A and a must be given together")
        if (B is None) != (b is None):
            raise InputShapeError(f"{owner}: B and b must be given together")
        widths = {M.shape[1] for M in (A, B) if M is not None and M.shape[0] > 0}
        if len(widths) > 1:
            raise InputShapeError(
                f"{owner}: A has {A.shape[1]} columns but B has {B.shape[1]}"  # type: ignore[union-attr]
            )
        n = widths.pop() if widths else max(
            [M.shape[1] for M in (A, B) if M is not None] or [0]
        )
        if A is None:
            A, a = np.zeros((0, n)), _EMPTY
        if B is None:
            B, b = np.zeros((0, n)), _EMPTY
        if A.shape[0] != a.shape[0]:
            raise InputShapeError(f"{owner}: A has {A.shape[0]} rows but a has {a.shape[0]}")
        if B.shape[0] != b.shape[0]:
            raise InputShapeError(f"{owner}: B has {B.shape[0]} rows but b has {b.shape[0]}")
        for arr, what in ((A, "A"), (a, "a"), (B, "B"), (b, "b")):
            _check_finite(arr, what, owner)
        A, a = _weighted(A, a, self.V, "V", owner)
        B, b = _weighted(B, b, self.W, "W", owner)
        if A.shape[0] == 0:
            A = np.zeros((0, n))
        if B.shape[0] == 0:
            B = np.zeros((0, n))
        object.__setattr__(self, "A", np.ascontiguousarray(A))
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "B", np.ascontiguousarray(B))
        object.__setattr__(self, "b", b)
        object.__setattr__(self, "n", int(n))

    @classmethod
    def trusted(cls, A: np.ndarray, a: np.ndarray, B: np.ndarray, b: np.ndarray,
                name: str = "") -> Level:
        """A level from arrays already of the right shapes and dtype, without re-validation.

        For producers that guarantee shapes themselves (the controller's stack assembly, once
        per tick); only finiteness is checked, with one call per array.

        Raises:
            NonFiniteInputError: NaN or inf anywhere.
        """
        owner = f"level {name!r}" if name else "level"
        for arr, what in ((A, "A"), (a, "a"), (B, "B"), (b, "b")):
            _check_finite(arr, what, owner)
        level = object.__new__(cls)
        for key, value in (("A", A), ("a", a), ("B", B), ("b", b), ("V", None), ("W", None),
                           ("name", name), ("n", int(A.shape[1]))):
            object.__setattr__(level, key, value)
        return level

    @classmethod
    def _view(cls, A: np.ndarray, a: np.ndarray, B: np.ndarray, b: np.ndarray, name: str) -> Level:
        """A level over arrays the caller guarantees (shapes, dtype, finite): no checks."""
        level = object.__new__(cls)
        for key, value in (("A", A), ("a", a), ("B", B), ("b", b), ("V", None), ("W", None),
                           ("name", name), ("n", int(A.shape[1]))):
            object.__setattr__(level, key, value)
        return level

    @property
    def num_inequalities(self) -> int:
        """Number of inequality rows m."""
        return self.A.shape[0]  # type: ignore[union-attr]

    @property
    def num_equalities(self) -> int:
        """Number of equality rows p."""
        return self.B.shape[0]  # type: ignore[union-attr]

    def check_width(self, n: int, index: int) -> None:
        """Raise InputShapeError unless both matrices have n columns (empty levels always fit)."""
        for M, what in ((self.A, "A"), (self.B, "B")):
            if M.shape[0] and M.shape[1] != n:  # type: ignore[union-attr]
                label = f"level {index}" + (f" ({self.name!r})" if self.name else "")
                raise InputShapeError(
                    f"{label}: {what} has {M.shape[1]} columns, the problem has n = {n} variables"  # type: ignore[union-attr]
                )

    def __repr__(self) -> str:
        return (
            f"Level(name={self.name!r}, n={self.n}, equalities={self.num_equalities}, "
            f"inequalities={self.num_inequalities})"
        )
