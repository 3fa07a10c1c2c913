"""Tests of hidyn.experiments.scheduling: the loop under SCHED_FIFO where the process may use
it (the normal scheduler and the reason where not), the scheduler restored afterwards, the
release sleep between ticks, and the options that ask for it."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from hidyn.errors import ConfigurationError
from hidyn.experiments import scheduling
from hidyn.experiments.cli import _rt_priority
from hidyn.experiments.registry import run_scenario
from hidyn.experiments.scenarios import ScenarioOptions
from hidyn.experiments.scheduling import FifoScheduling


def _may_use_fifo() -> bool:
    try:
        saved = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except (AttributeError, OSError):
        return False
    os.sched_setscheduler(0, *saved)
    return True


FIFO = _may_use_fifo()


def test_no_priority_changes_nothing() -> None:
    before = os.sched_getscheduler(0)
    with FifoScheduling(None) as fifo:
        assert os.sched_getscheduler(0) == before and not fifo.active
        fifo.release()
    assert fifo.applied == "normal scheduler" and fifo.releases == 0


def test_fifo_while_entered_and_the_old_scheduler_after() -> None:
    before = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
    with FifoScheduling(7) as fifo:
        inside = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
    assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == before
    if FIFO:
        assert inside == (os.SCHED_FIFO, 7) and fifo.applied == "SCHED_FIFO 7"
    else:  # not allowed here: the normal scheduler, with the reason
        assert inside == before and fifo.applied.startswith("normal scheduler: ")


def test_a_bad_priority_is_reported_not_raised() -> None:
    with FifoScheduling(1000) as fifo:
        assert not fifo.active
    assert fifo.applied.startswith("normal scheduler: ")


@pytest.mark.skipif(not FIFO, reason="this process may not use SCHED_FIFO")
def test_release_sleeps_once_a_period() -> None:
    with FifoScheduling(1) as fifo:
        fifo.release()  # just entered: no sleep
        assert fifo.releases == 0
    with FifoScheduling(1, release_period_s=0.0) as fifo:
        fifo.release()
        fifo.release()
    assert fifo.releases == 2 and fifo.slept >= 2 * scheduling.RELEASE_SLEEP_S


@pytest.mark.skipif(not FIFO, reason="this process may not use SCHED_FIFO")
def test_a_busy_loop_leaves_its_idle_share() -> None:
    with FifoScheduling(1, release_period_s=0.05) as fifo:
        end = time.perf_counter() + 0.06
        while time.perf_counter() < end:  # busy, as a serial loop is
            pass
        fifo.release()
    # ~6 % of the 60 ms, less what other tasks took from the thread meanwhile
    assert fifo.releases == 1
    assert 0.5 * scheduling.IDLE_SHARE * 0.06 <= fifo.slept <= 2 * scheduling.IDLE_SHARE * 0.06


@pytest.mark.skipif(not FIFO, reason="this process may not use SCHED_FIFO")
@pytest.mark.parametrize("processes", [1, 2])
def test_a_fifo_run_gives_the_normal_runs_results(processes) -> None:
    runs = [run_scenario("push", ScenarioOptions(duration=1.2, processes=processes,
                                                 rt_priority=p)) for p in (None, 5)]
    normal, fifo = (r.loop for r in runs)
    assert fifo.processes_used == processes
    names = ["loop"] if processes == 1 else ["controller", "plant"]
    assert fifo.scheduler_used == dict.fromkeys(names, "SCHED_FIFO 5")
    assert set(normal.scheduler_used.values()) == {"normal scheduler"}
    assert os.sched_getscheduler(0) != os.SCHED_FIFO  # restored after the run
    a, b = normal.log.arrays(), fifo.log.arrays()
    assert a.keys() == b.keys()
    for key in a.keys() - {"step_time", "step_cpu_time"}:
        assert np.array_equal(a[key], b[key], equal_nan=a[key].dtype.kind == "f"), key


@pytest.mark.parametrize("bad", [0, 100, 2.5, "10", True])
def test_scenario_options_refuse_a_bad_priority(bad) -> None:
    with pytest.raises(ConfigurationError, match="rt_priority"):
        ScenarioOptions(rt_priority=bad)


def test_the_cli_option() -> None:
    import argparse

    assert _rt_priority("auto") == "auto" and _rt_priority("none") is None
    assert _rt_priority("10") == 10
    for bad in ("0", "100", "x"):
        with pytest.raises(argparse.ArgumentTypeError):
            _rt_priority(bad)


@pytest.mark.parametrize("period", [-0.1, float("nan"), "0.1", True])
def test_a_bad_release_period_is_refused_at_set_up(period) -> None:
    with pytest.raises(ConfigurationError, match=r"release_period_s must be a finite number >= 0"):
        FifoScheduling(1, release_period_s=period)


@pytest.mark.skipif(not FIFO, reason="this process may not use SCHED_FIFO")
def test_blas_runs_on_one_thread_under_fifo() -> None:
    """While FIFO is applied, numpy's and scipy's BLAS compute on one thread (their workers,
    on the normal scheduler, would wait behind the FIFO thread on its CPU); after, as before."""
    import scipy.linalg  # noqa: F401  (loads scipy's BLAS too)
    from threadpoolctl import threadpool_info

    def blas_threads() -> list[int]:
        return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]

    before = blas_threads()
    assert before
    with FifoScheduling(5) as fifo:
        assert fifo.active and blas_threads() == [1] * len(before)
    assert blas_threads() == before


@pytest.mark.skipif(not FIFO, reason="this process may not use SCHED_FIFO")
def test_a_fifo_run_of_a_fall_ends_at_the_fall(tmp_path) -> None:
    """`hidyn run push` with its defaults (two pinned processes under FIFO where allowed) and a
    push the robot falls from stops at the fall as the serial run does, within seconds (it
    once took minutes: the designed law's Riccati solve waited on starved BLAS threads)."""
    import subprocess
    import sys

    def fall_line(*extra: str) -> str:
        done = subprocess.run([sys.executable, "-m", "hidyn.cli", "run", "push", "--impulse",
                               "40", "--no-plots", "--out", str(tmp_path), *extra],
                              capture_output=True, text=True, timeout=240, check=True)
        return done.stdout.splitlines()[0]

    fifo = fall_line("--processes", "2")
    assert "FELL at t = " in fifo, fifo
    assert fall_line("--processes", "1", "--rt-priority", "none").split("FELL at")[1] == \
        fifo.split("FELL at")[1]
