"""The soak tool (hidyn.tools.soak) on short runs; the long run is ``hidyn soak``."""

from __future__ import annotations

import numpy as np
import pytest

from hidyn.tools import soak


def test_random_faults_depend_only_on_seed_and_segment():
    feet = ["left_sole", "right_sole"]
    a = soak.random_faults(soak.segment_rng(3, 7), 60.0, feet)
    b = soak.random_faults(soak.segment_rng(3, 7), 60.0, feet)
    c = soak.random_faults(soak.segment_rng(3, 8), 60.0, feet)
    assert a == b
    assert a != c
    scales = [soak.random_faults(soak.segment_rng(0, k), 60.0, feet).mass_scale for k in range(200)]
    assert soak.MASS_RANGE[0] <= min(scales) and max(scales) <= soak.MASS_RANGE[1]
    assert max(scales) - min(scales) > 0.15  # the whole +/-10 % is exercised


def test_segment_reports_safe_commands_and_its_pushes():
    result = soak.run_segment(0, seed=5, duration=2.0)
    assert result.exception == ""
    assert result.sim_time_s == pytest.approx(2.0, abs=2e-3)
    assert result.nan_commands == 0 and result.torque_limit_violations == 0
    # no command reached a limit either: "0 beyond the limits" is not the clipping's doing
    assert result.clipped_commands == 0 and set(result.modes) == {"ok"}, result.modes
    assert sum(result.modes.values()) == result.cycle_times_s.size == 2000
    cpu, wall = result.cycle_cpu_times_s, result.cycle_times_s
    assert cpu.shape == wall.shape and (cpu > 0).all()
    # thread CPU time does not exceed the wall time (per tick up to the clocks' offsets)
    assert cpu.sum() <= 1.01 * wall.sum() + 1e-3
    assert np.median(cpu) <= 1.1 * np.median(wall)
    assert result.pushes == 1  # the first push comes at 1-3 s, the next >= 3 s later
    assert result.summary.startswith("segment 0: 2.0 s, 1 pushes")


def test_workers_do_not_change_the_figures():
    serial = soak.run(sim_time=3.0, seed=2, segment=1.5, workers=1)
    parallel = soak.run(sim_time=3.0, seed=2, segment=1.5, workers=2)
    for name in ("segments", "sim_time_s", "falls", "fall_reasons", "pushes", "faults",
                 "nan_commands", "torque_limit_violations", "clipped_commands", "modes",
                 "guard_substituted_ticks", "exceptions"):
        assert getattr(serial, name) == getattr(parallel, name), name
    assert serial.segments == 2 and serial.sim_time_s == pytest.approx(3.0, abs=4e-3)
    assert parallel.workers == 2 and parallel.elapsed_wall_s > 0
    text = soak.format_report(parallel)
    assert "2 worker(s)" in text and "falls" in text


def test_segment_results_add_up_in_the_report():
    report = soak.SoakReport()
    result = soak.SegmentResult(0, sim_time_s=1.0, pushes=1, fall="segment 0 at 1.00 s: x",
                                cycle_times_s=np.array([1e-4, 2e-3]), modes={"ok": 2},
                                clipped_commands=3)
    soak._add(report, result)
    assert report.clipped_commands == 3 and "at a limit (clipped)     3" in soak.format_report(report)
    assert report.falls == 1 and report.fall_reasons == [result.fall]
    assert report.deadline_misses == 1  # the 2 ms cycle
    assert report.max_cycle_time_ms == pytest.approx(2.0)


@pytest.mark.parametrize("argv, message", [
    (["--sim-time", "0"], "argument --sim-time: '0' is not > 0"),
    (["--sim-time", "nan"], "argument --sim-time: 'nan' is not a finite number"),
    (["--segment", "0.5"], "--segment >= 1"),
    (["--workers", "0"], "argument --workers: '0' is not >= 1"),
    (["--seed", "-1"], "argument --seed: '-1' is not >= 0"),
])
def test_bad_arguments_are_refused(argv, message, capsys):
    with pytest.raises(SystemExit):
        soak.main(argv)
    assert message in capsys.readouterr().err
