"""Bad input and failing back-ends: specific HidynError subclasses with telling messages."""

from __future__ import annotations

import numpy as np
import pytest

import hidyn.hqp.backends as backends_mod
from hidyn import HidynError
from hidyn.errors import (
    BackendNotAvailableError,
    InputShapeError,
    NonFiniteInputError,
    SolverError,
    UnknownBackendError,
)
from hidyn.hqp import HierarchicalSolver, Level, LevelStatus, solve_hierarchy
from hidyn.hqp.backends import QPBackend, QPResult, QPStatus

ERRORS = (InputShapeError, NonFiniteInputError, SolverError, UnknownBackendError,
          BackendNotAvailableError)


def test_all_error_types_derive_from_hidyn_error():
    for cls in ERRORS:
        assert issubclass(cls, HidynError)


# ----------------------------------------------------------------------------- shapes
def test_A_rows_do_not_match_a():
    with pytest.raises(InputShapeError) as e:
        Level(A=np.ones((2, 3)), a=np.ones(3), name="limits")
    msg = str(e.value)
    assert "'limits'" in msg and "A" in msg and "a has 3" in msg


def test_B_rows_do_not_match_b():
    with pytest.raises(InputShapeError, match=r"'task'.*B has 2 rows but b has 4"):
        Level(B=np.ones((2, 3)), b=np.ones(4), name="task")


def test_A_and_B_widths_disagree():
    with pytest.raises(InputShapeError, match=r"'mixed'.*A has 3 columns but B has 4"):
        Level(A=np.ones((1, 3)), a=[0.0], B=np.ones((1, 4)), b=[0.0], name="mixed")


def test_matrix_without_offset_and_offset_without_matrix():
    with pytest.raises(InputShapeError, match=r"'x'.*A and a"):
        Level(A=np.ones((1, 2)), name="x")
    with pytest.raises(InputShapeError, match=r"'x'.*B and b"):
        Level(b=np.ones(1), name="x")


@pytest.mark.parametrize("what", ["A", "B"])
def test_three_dimensional_matrix(what):
    kwargs = {"A": None, "a": None, "B": None, "b": None}
    kwargs[what] = np.ones((2, 2, 2))
    kwargs[what.lower()] = np.ones(2)
    with pytest.raises(InputShapeError) as e:
        Level(name="cube", **kwargs)
    msg = str(e.value)
    assert "'cube'" in msg and f"{what} must be a 2-D matrix" in msg and "(2, 2, 2)" in msg


@pytest.mark.parametrize("what", ["a", "b"])
def test_three_dimensional_or_matrix_offset(what):
    kwargs = {"A": None, "a": None, "B": None, "b": None}
    kwargs[what.upper()] = np.ones((2, 2))
    for bad in (np.ones((1, 1, 2)), np.ones((2, 2))):
        kwargs[what] = bad
        with pytest.raises(InputShapeError) as e:
            Level(name="off", **kwargs)
        assert "'off'" in str(e.value) and f"{what} must be a 1-D vector" in str(e.value)


def test_one_dimensional_matrix_is_rejected():
    with pytest.raises(InputShapeError, match=r"'row'.*A must be a 2-D matrix"):
        Level(A=np.ones(3), a=np.ones(1), name="row")


@pytest.mark.parametrize("what,rows", [("V", 2), ("W", 3)])
def test_weight_of_wrong_shape(what, rows):
    kwargs = {"A": np.ones((2, 2)), "a": np.ones(2), "B": np.ones((3, 2)), "b": np.ones(3), "name": "wt"}
    kwargs[what] = np.ones(rows + 1)
    with pytest.raises(InputShapeError, match=rf"'wt'.*{what} has {rows + 1} weights for {rows} rows"):
        Level(**kwargs)
    kwargs[what] = np.ones((rows, rows + 1))
    with pytest.raises(InputShapeError, match=rf"'wt'.*{what} must be"):
        Level(**kwargs)


def test_B_columns_do_not_match_solver_n():
    good = Level(B=np.eye(3), b=np.zeros(3), name="ok")
    bad = Level(B=np.ones((2, 4)), b=np.zeros(2), name="wide")
    with pytest.raises(InputShapeError) as e:
        solve_hierarchy([good, bad], n=3)
    msg = str(e.value)
    assert "level 1" in msg and "'wide'" in msg and "B has 4 columns" in msg and "n = 3" in msg


def test_A_columns_do_not_match_solver_n():
    with pytest.raises(InputShapeError, match=r"level 0 \('narrow'\): A has 2 columns.*n = 5"):
        HierarchicalSolver(5).solve([Level(A=np.ones((1, 2)), a=[0.0], name="narrow")])


def test_solver_rejects_something_that_is_not_a_level():
    with pytest.raises(InputShapeError, match=r"level 0: expected a hqp.Level"):
        solve_hierarchy([(np.eye(2), np.zeros(2))], n=2)


def test_empty_level_of_other_width_fits_any_n():
    sol = solve_hierarchy([Level(A=np.zeros((0, 7)), a=np.zeros(0))], n=3)
    assert sol.ok and sol.levels[0].status is LevelStatus.EMPTY


# ----------------------------------------------------------------------------- non-finite
def _arrays():
    return {"A": np.ones((2, 3)), "a": np.ones(2), "B": np.ones((1, 3)), "b": np.ones(1),
                "V": np.ones(2), "W": np.ones(1)}


@pytest.mark.parametrize("what", ["A", "a", "B", "b", "V", "W"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_entries(what, bad):
    kwargs = _arrays()
    arr = kwargs[what].copy()
    arr.flat[-1] = bad
    kwargs[what] = arr
    with pytest.raises(NonFiniteInputError) as e:
        Level(name="sensor", **kwargs)
    msg = str(e.value)
    assert "'sensor'" in msg and f"{what} holds NaN or inf" in msg


@pytest.mark.parametrize("what", ["V", "W"])
def test_non_finite_scalar_and_matrix_weights(what):
    for bad in (np.nan, np.diag([1.0, np.inf]) if what == "V" else np.array([[np.nan]])):
        kwargs = _arrays()
        kwargs[what] = bad
        with pytest.raises(NonFiniteInputError, match=rf"'w'.*{what} holds NaN or inf"):
            Level(name="w", **kwargs)


# ----------------------------------------------------------------------------- configuration
def test_n_must_be_a_non_negative_integer():
    from hidyn.errors import ConfigurationError

    for n in (-1, 2.5, "3"):
        with pytest.raises(ConfigurationError, match="n must be"):
            HierarchicalSolver(n)  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- back-ends
def test_unknown_backend_lists_the_known_ones():
    with pytest.raises(UnknownBackendError) as e:
        solve_hierarchy([Level(B=np.eye(1), b=[0.0])], 1, backend="gurobi")
    msg = str(e.value)
    assert "'gurobi'" in msg
    for name in ("daqp", "proxqp", "quadprog"):
        assert name in msg
    with pytest.raises(UnknownBackendError):
        HierarchicalSolver(1, backend=None)  # type: ignore[arg-type]


def test_backend_that_is_not_installed(monkeypatch):
    monkeypatch.setitem(
        backends_mod.BACKENDS, "fancyqp",
        ("hidyn_tests_nonexistent_module_xyz", "FancyBackend", "fancyqp-solver>=2"),
    )
    with pytest.raises(BackendNotAvailableError) as e:
        HierarchicalSolver(2, backend="fancyqp")
    msg = str(e.value)
    assert "'fancyqp'" in msg and "pip install fancyqp-solver>=2" in msg
    assert isinstance(e.value, ImportError)
    assert "fancyqp" not in backends_mod.available_backends()
    assert set(backends_mod.available_backends()) >= {"daqp", "proxqp", "quadprog"}


def test_installed_backend_shadowed_by_a_missing_module(monkeypatch):
    monkeypatch.setitem(backends_mod.BACKENDS, "daqp",
                        ("hidyn_tests_missing_daqp", "DaqpBackend", "daqp"))
    with pytest.raises(BackendNotAvailableError, match=r"pip install daqp"):
        solve_hierarchy([Level(B=np.eye(1), b=[0.0])], 1, backend="daqp")


class FakeBackend(QPBackend):
    """A back-end that always answers ``status`` (optionally with a given x)."""

    name = "fake"

    def __init__(self, status: QPStatus, x_value: float = 0.0) -> None:
        self.status = status
        self.x_value = x_value
        self.calls = 0

    def solve(self, H, f, G, upper, warm_active=None, **kwargs) -> QPResult:
        self.calls += 1
        return QPResult(
            x=np.full(H.shape[0], self.x_value), status=self.status, raw_status="fake-code-42",
            multipliers=np.zeros(G.shape[0]),
        )


def _failing_stack():
    top = Level(B=np.array([[1.0, 0.0]]), b=[-2.0], name="top")  # y0 = 2: least squares, no QP
    mid = Level(A=np.array([[0.0, 1.0]]), a=[1.0], B=np.array([[0.0, 1.0]]), b=[0.0],
                name="mid")  # y1 <= -1 and y1 = 0 conflict -> QP
    low = Level(B=np.eye(2), b=np.zeros(2), name="low")
    return [top, mid, low]


@pytest.mark.parametrize("status", [QPStatus.FAILED, QPStatus.UNKNOWN, QPStatus.INFEASIBLE,
                                    QPStatus.ITERATION_LIMIT])
def test_failing_backend_keeps_higher_levels(status):
    fake = FakeBackend(status)
    sol = solve_hierarchy(_failing_stack(), 2, backend=fake, fallback=None)
    assert fake.calls >= 1
    assert [lv.status for lv in sol.levels] == [
        LevelStatus.OPTIMAL_LEAST_SQUARES, LevelStatus.FAILED, LevelStatus.NOT_SOLVED]
    assert not sol.ok
    assert sol.num_solved_levels == 1
    np.testing.assert_allclose(sol.y, [2.0, 0.0], atol=1e-12)  # the top level's solution
    assert np.isfinite(sol.y).all()
    assert "fake-code-42" in sol.levels[1].message
    assert status.value in sol.levels[1].message
    assert sol.backend == "fake"
    # the failed level is reported at the returned y
    np.testing.assert_allclose(sol.levels[1].v, [1.0])
    np.testing.assert_allclose(sol.levels[1].w, [0.0])


def test_backend_returning_non_finite_x_counts_as_failure():
    sol = solve_hierarchy(_failing_stack(), 2, backend=FakeBackend(QPStatus.OPTIMAL, np.nan),
                          fallback=None)
    assert sol.levels[1].status is LevelStatus.FAILED
    assert sol.levels[2].status is LevelStatus.NOT_SOLVED
    assert not sol.ok and np.isfinite(sol.y).all()


@pytest.mark.parametrize("status", [QPStatus.FAILED, QPStatus.UNKNOWN])
def test_failing_backend_with_strict_raises(status):
    with pytest.raises(SolverError) as e:
        solve_hierarchy(_failing_stack(), 2, backend=FakeBackend(status), strict=True,
                        fallback=None)
    msg = str(e.value)
    assert "level 1" in msg and "'mid'" in msg and "fake-code-42" in msg


def test_failure_at_the_top_level_returns_zero_y():
    top = Level(A=np.array([[1.0], [-1.0]]), a=[-1.0, 2.0], name="clash")
    sol = solve_hierarchy([top, Level(B=np.eye(1), b=[0.0])], 1,
                          backend=FakeBackend(QPStatus.FAILED), fallback=None)
    assert [lv.status for lv in sol.levels] == [LevelStatus.FAILED, LevelStatus.NOT_SOLVED]
    np.testing.assert_array_equal(sol.y, [0.0])


def test_failing_backend_not_called_when_least_squares_suffices():
    fake = FakeBackend(QPStatus.FAILED)
    sol = solve_hierarchy([Level(B=np.eye(2), b=[1.0, 2.0])], 2, backend=fake)
    assert sol.ok and fake.calls == 0
    np.testing.assert_allclose(sol.y, [-1.0, -2.0])


def test_fallback_backend_rescues_a_failing_level():
    """With the default fallback (ProxQP), a level whose main back-end fails is still solved."""
    fake = FakeBackend(QPStatus.FAILED)
    sol = solve_hierarchy(_failing_stack(), 2, backend=fake)
    assert fake.calls >= 1
    assert sol.ok, sol.summary()
    ref = solve_hierarchy(_failing_stack(), 2, backend="daqp")
    np.testing.assert_allclose(sol.y, ref.y, atol=1e-6)


def test_negative_weights_are_rejected():
    with pytest.raises(HidynError, match="negative"):
        Level(A=np.eye(2), a=np.zeros(2), V=[1.0, -1.0], name="flip")


def test_a_failing_fallback_is_named_in_the_message():
    """When the fallback back-end fails too, the level's message names the fallback (it used
    to name the main back-end with the fallback's exit code)."""
    from hidyn.hqp.cascade import HierarchicalSolver

    solver = HierarchicalSolver(2, backend=FakeBackend(QPStatus.FAILED), fallback=None)

    class Fallback(FakeBackend):
        name = "fake-fallback"

        def solve(self, H, f, G, upper, warm_active=None, **kwargs) -> QPResult:
            self.calls += 1
            return QPResult(x=np.zeros(H.shape[0]), status=QPStatus.ITERATION_LIMIT,
                            raw_status="fallback-code-7", multipliers=np.zeros(G.shape[0]))

    solver.fallback = Fallback(QPStatus.ITERATION_LIMIT)
    sol = solver.solve(_failing_stack())
    assert solver.fallback.calls >= 1
    assert sol.levels[1].status is LevelStatus.FAILED
    assert "fake-fallback" in sol.levels[1].message
    assert "fallback-code-7" in sol.levels[1].message
