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
