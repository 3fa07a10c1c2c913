"""Tests of hidyn.experiments.kernel_cache: a cold kernel cache is told from a warm one, and
the compile then runs in a child process with two serial ticks of the same scenario."""

from __future__ import annotations

import pickle
import subprocess

from hidyn.experiments import kernel_cache
from hidyn.experiments.scenarios import ScenarioOptions


def test_a_kernel_without_a_cache_entry_is_reported(monkeypatch) -> None:
    from hidyn.hqp import kernels

    kernels.warm_up()  # loads run_levels from its cache, or compiles and caches it
    monkeypatch.setattr(kernel_cache, "ENTRY_KERNELS", ("hidyn.hqp.kernels:run_levels",))
    assert kernel_cache.uncached_kernels() == []
    cache_file = kernels.run_levels._cache._cache_file
    monkeypatch.setattr(cache_file, "_load_index", dict)  # {}: as with no index or a stale one
    assert kernel_cache.uncached_kernels() == ["hidyn.hqp.kernels:run_levels"]


def test_an_unreadable_cache_layout_is_unknown_not_cold(monkeypatch) -> None:
    monkeypatch.setattr(kernel_cache, "ENTRY_KERNELS", ("os:getcwd",))  # not a numba kernel
    assert kernel_cache.uncached_kernels() is None


def test_compile_apart_runs_two_serial_ticks_in_a_child(monkeypatch) -> None:
    calls = []

    def fake_run(cmd, input, **kwargs):
        calls.append(pickle.loads(input))
        return subprocess.CompletedProcess(cmd, 0)

    monkeypatch.setattr(subprocess, "run", fake_run)
    opts = ScenarioOptions(processes=2, rt_priority=10, impulse=12.0, seed=3)
    assert kernel_cache.compile_apart("push", opts) >= 0.0
    (name, child), = calls
    assert name == "push" and (child.duration, child.processes, child.rt_priority) == (0.002, 1, None)
    assert (child.impulse, child.seed) == (12.0, 3)  # the run's own options otherwise
