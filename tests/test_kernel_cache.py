"""Tests of hidyn.experiments.kernel_cache: a cold kernel cache is told from a warm one (an
entry compiled for another CPU or from other code is cold), and the compile then runs in a
child process with two serial ticks of the same scenario."""

from __future__ import annotations

import pickle
import subprocess

import llvmlite.binding
import numba
import pytest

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


@pytest.mark.parametrize("moved", ["cpu", "features", "code"])
def test_an_entry_for_another_cpu_or_other_code_is_no_entry(monkeypatch, moved: str) -> None:
    # a cache filled on another machine (a shared home, a copied tree) or by an older version
    # of the function: numba does not load it here, so the cache is cold
    from hidyn.hqp import kernels

    kernels.warm_up()
    kernel = kernels.run_levels
    cache_file = kernel._cache._cache_file
    index = cache_file._load_index()
    here = kernel.targetctx.codegen().magic_tuple()  # (triple, CPU name, CPU features)
    assert here[1] == (numba.config.CPU_NAME or llvmlite.binding.get_host_cpu_name())
    assert any(key[1] == here for key in index), "no entry for this CPU after the warm-up"
    sig = next(key[0] for key in index if key[1] == here)
    assert kernel._cache.load_overload(sig, kernel.targetctx) is not None
    assert kernel_cache.cached_for_this_cpu(kernel)

    def elsewhere(key: tuple) -> tuple:
        sig, (triple, cpu, features), code = key
        if moved == "cpu":
            return sig, (triple, "skylake-avx512", features), code
        if moved == "features":
            return sig, (triple, cpu, features + ",+avx512f"), code
        return sig, (triple, cpu, features), (code[0][::-1], code[1])

    monkeypatch.setattr(cache_file, "_load_index",
                        lambda: {elsewhere(key): name for key, name in index.items()})
    assert not kernel_cache.cached_for_this_cpu(kernel)
    monkeypatch.setattr(kernel_cache, "ENTRY_KERNELS", ("hidyn.hqp.kernels:run_levels",))
    assert kernel_cache.uncached_kernels() == ["hidyn.hqp.kernels:run_levels"]
    # numba agrees: it finds nothing to load for this CPU and this code
    assert kernel._cache.load_overload(sig, kernel.targetctx) is None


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
