"""Tests of hidyn.experiments.loop's log: deferred series, mode runs, and a closed loop's log
against the plant's true state."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from hidyn.errors import ConfigurationError
from hidyn.experiments.loop import ClosedLoop, TickLog
from hidyn.sim import Conditions


def test_deferred_series_is_computed_when_read_from_its_raw_rows() -> None:
    log = TickLog(["left_foot"], na=2, capacity=2)
    calls = []

    def momentum(a, b):  # type: ignore[no-untyped-def]
        calls.append(1)
        return np.r_[a, b, 0.0, 0.0]

    log.defer("momentum", {"raw_a": 2, "raw_b": 2}, momentum)
    for k in range(5):  # beyond the capacity: the raw series grow with the others
        row = log.next_row()
        log.array("raw_a")[row] = (k, 2 * k)
        log.array("raw_b")[row] = (-k, 1.0)
    assert not calls  # nothing computed inside the ticks
    assert np.asarray(log.momentum)[-1].tolist() == [4.0, 8.0, -4.0, 1.0, 0.0, 0.0]
    assert len(calls) == 5
    row = log.next_row()
    log.array("raw_a")[row] = (9.0, 9.0)
    assert log.arrays()["momentum"][-1, 0] == 9.0 and len(calls) == 6  # only the new row
    assert "raw_a" not in log.arrays()
    with pytest.raises(ConfigurationError, match="before the first tick"):
        log.defer("com", {"raw_c": 1}, lambda c: c)
    with pytest.raises(ConfigurationError, match="unknown series 'bogus'"):
        TickLog(["left_foot"], na=2).defer("bogus", {"x": 1}, lambda x: x)


def test_ends_with_mode() -> None:
    log = TickLog(["left_foot"], na=1)
    assert not log.ends_with_mode("damping", 3)
    for mode in ["ok", "damping", "damping", "damping"]:
        row = log.next_row()
        log.array("mode")[row] = log.mode_code(mode)
    assert log.ends_with_mode("damping", 3) and not log.ends_with_mode("damping", 4)
    assert not log.ends_with_mode("hold", 1) and not log.ends_with_mode("damping", 5)


def test_undo_takes_back_the_rows_cops_and_modes_since_the_marker() -> None:
    log = TickLog(["left_foot", "right_foot"], na=1, capacity=1)
    row = log.next_row()
    log.array("mode")[row] = log.mode_code("ok")
    log.array("cop_meas")[row, 0] = (0.01, 0.02)
    log.mark_cop(0)
    marker = log.marker()
    for mode in ("damping", "hold"):  # the second row grows the log
        row = log.next_row()
        log.array("mode")[row] = log.mode_code(mode)
        log.array("cop_meas")[row, 1] = (0.03, 0.04)
        log.array("tau_des")[row] = 7.0
    log.mark_cop(1)
    assert (log.n, log.mode_count, log.mode_name(2)) == (3, 3, "hold")
    log.undo(marker)
    assert (log.n, log.mode_count, list(log.mode)) == (1, 1, ["ok"])
    assert "cop_meas:right_foot" not in log.arrays() and "cop_meas:left_foot" in log.arrays()
    columns = log.columns()
    assert np.isnan(columns["cop_meas"][1:3]).all() and (columns["tau_des"][1:3] == 0).all()
    row = log.next_row()  # the next tick starts from clean cells
    assert row == 1 and log.mode_code("damping") == 1


def test_closed_loop_log_is_the_true_state() -> None:
    loop = ClosedLoop("sarcos-lower-body", Conditions.real())
    loop.reset()
    loop.plant.apply_push("pelvis", [60.0, 0.0, 0.0], start=0.02, duration=0.05)
    data = pin.Data(loop.robot.model)
    expected_momentum, expected_cop = [], []
    loaded = loop.loaded_threshold()
    for _ in range(80):
        loop.step()
        q, v = loop.plant.true_q(), loop.plant.true_v()
        pin.computeCentroidalMomentum(loop.robot.model, data, q, v)
        expected_momentum.append(data.hg.vector.copy())
        w = loop.plant.foot_wrench(loop.robot.contacts[0].frame, local=True)
        expected_cop.append([-w[4] / w[2], w[3] / w[2]] if w[2] > loaded else [np.nan] * 2)
        assert loop.log.base_height[-1] == q[2]
    a = loop.log.arrays()
    np.testing.assert_array_equal(a["momentum"], np.array(expected_momentum))
    np.testing.assert_array_equal(a[f"cop_true:{loop.robot.contacts[0].name}"],
                                  np.array(expected_cop))
    assert np.abs(a["momentum"][-1, :3]).max() > 0.1  # the push moved it


def test_closed_loop_leaves_nothing_to_the_garbage_collector() -> None:
    import gc

    loop = ClosedLoop("sarcos-lower-body", Conditions.real())
    loop.reset()
    loop.plant.apply_push("pelvis", [60.0, 0.0, 0.0], start=0.1, duration=0.1)
    loop.run(0.05)  # first ticks: lazily built caches
    collections = []

    def on_gc(phase: str, info: dict) -> None:
        if phase == "start":
            collections.append(info["generation"])

    def tracked_growth(duration: float) -> int:
        gc.collect()
        before = gc.get_count()[0]
        gc.callbacks.append(on_gc)
        try:
            loop.run(duration)  # the log's rows are allocated before the first tick
        finally:
            gc.callbacks.remove(on_gc)
        return gc.get_count()[0] - before

    short, long = tracked_growth(0.1), tracked_growth(0.5)
    # no collection ran, and the objects the collector tracks do not grow with the ticks (what
    # is left is a constant of the run itself): one per tick would mean a collection every
    # 700 ticks
    assert collections == []
    assert long - short < 40, (short, long)


def _targets(task) -> dict[str, np.ndarray]:
    names = ("com_des", "h_des", "hdot_des") if hasattr(task, "h_des") else (
        "com_des", "vcom_des", "acom_des")
    return {name: np.array(getattr(task, name)) for name in names}


@pytest.mark.parametrize("stack", ["table2-balance", "table3-tracking"])
def test_com_target_in_place_is_the_validated_setters(stack: str) -> None:
    """The per-tick CoM target (written into the balance task's own arrays) is what the
    validated setters of the task set from the support centre and velocity, for two feet and
    for one (the cached views follow the contact set), and the stack's plan reads it."""
    loop = ClosedLoop("sarcos-lower-body", Conditions.real(), stack=stack)
    loop.reset()
    loop.plant.apply_push("pelvis", [60.0, 0.0, 0.0], start=0.0, duration=0.03)
    loop.run(0.03)
    loop.set_com_target([0.01, -0.02, 0.003], [0.05, 0.01, -0.02], [0.3, -0.1, 0.2])
    loop.load.force = 12.5
    task = loop.balance_task()
    for contacts in (loop.controller.active_contacts, loop.controller.active_contacts[:1]):
        loop.controller.set_active_contacts(contacts)

        def not_in_place(task):  # type: ignore[no-untyped-def]
            raise AssertionError("the in-place path was not taken")

        def poison() -> None:  # each path must write every entry of every target
            for name, value in _targets(task).items():
                setattr(task, name, np.full(value.shape, 7.0))

        poison()
        loop._apply_com_target_general = not_in_place  # type: ignore[method-assign]
        com_des = loop._apply_com_target()
        del loop._apply_com_target_general
        fast = _targets(task)
        poison()
        reference = loop._apply_com_target_general(task)
        general = _targets(task)
        scale = np.abs(reference).max()
        np.testing.assert_allclose(com_des, reference, rtol=1e-14, atol=1e-15 * scale)
        for name in fast:
            np.testing.assert_allclose(fast[name], general[name], rtol=1e-14,
                                       atol=1e-14 * (1.0 + np.abs(general[name]).max()))
        assert com_des is not task.com_des  # a new array, not the task's
        state = loop.controller.state
        support = np.mean([state.frame_translation(c) for c in contacts], axis=0)
        np.testing.assert_allclose(com_des, support + loop.com_offset, rtol=1e-12, atol=1e-12)
        rotations = loop._sole_rotations()  # the load calibration's, for the same contacts
        assert list(rotations) == [c.frame for c in loop.robot.contacts if c.name in contacts]
        for c in contacts:
            np.testing.assert_array_equal(rotations[loop.robot.contact(c).frame],
                                          state.frame_placement(c).rotation)
    out = loop.step()  # the plan reads the arrays written in place
    assert out.mode == "ok" and np.isfinite(out.tau).all()


def test_com_target_bad_offset_raises_and_writes_nothing() -> None:
    from hidyn.errors import NonFiniteInputError

    loop = ClosedLoop("sarcos-lower-body", Conditions.real())
    loop.reset()
    loop.run(0.005)
    task = loop.balance_task()
    before = _targets(task)
    loop.com_offset = np.array([np.nan, 0.0, 0.0])
    with pytest.raises(NonFiniteInputError, match="com_des"):
        loop._apply_com_target()
    for name, value in _targets(task).items():
        np.testing.assert_array_equal(value, before[name])


def test_balance_task_follows_stack_edits() -> None:
    loop = ClosedLoop("sarcos-lower-body", Conditions.real())
    task = loop.balance_task()
    assert task is not None and loop.balance_task() is task
    loop.stack.remove(task.name)
    assert loop.balance_task() is None
    loop.stack.add(task, 3)
    assert loop.balance_task() is task
