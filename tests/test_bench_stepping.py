"""The stepping case of ``hidyn bench controller``: the supervisor and the controller timed per
phase of a real step, in closed loop."""

from __future__ import annotations

import pytest

from hidyn.tools import bench_stepping


def test_the_stepping_benchmark_times_every_phase_it_went_through():
    result = bench_stepping.run(conditions="ideal", duration=1.6)
    phases = result["phases"]
    assert list(phases)[:3] == ["stand", "unload", "swing"]  # a step was decided and lifted
    assert result["steps"] and result["steps"][0]["t_lift_s"] is not None
    ticks = sum(st["tick"].samples for st in phases.values())
    assert ticks == result["all"]["tick"].samples == 1600
    for st in [*phases.values(), result["all"]]:
        update, step, tick = st["update"], st["step"], st["tick"]
        assert 0.0 < step.median < 0.05 and 0.0 < update.median < 0.05  # [s]: measured, sane
        assert tick.max <= update.max + step.max + 1e-12  # the tick is their sum
        assert tick.median >= step.median
    text = bench_stepping.report(result)
    assert "unload" in text and "swing" in text and f"{len(result['steps'])} step(s)" in text


def test_the_stepping_benchmark_refuses_a_run_that_ends_before_the_push():
    with pytest.raises(SystemExit):
        bench_stepping.main(["--duration", "1.0"])
