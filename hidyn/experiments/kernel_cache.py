"""Compile hidyn's kernels in a child process when their cache is cold, so the run's process
stays lean.

hidyn's compiled kernels (numba, ``cache=True``) compile once per machine, at construction,
and load from their cache afterwards. A process that compiled them keeps the compiler's memory,
several times what a process that loaded them holds, most of it private pages; the two-process
loop (:mod:`hidyn.experiments.parallel`) breaks every such page's copy-on-write after its fork,
so a first run spent its start copying them and ran slower than the runs after it.
:func:`compile_apart` runs the compile in a child process instead, which fills the cache and
exits; the run then loads the kernels as every later run does.

numba keys every cache entry by the CPU it was compiled for (LLVM's target triple, host CPU
name and feature string) and by the function's code: a cache directory that another machine
filled (a shared home, a copied tree, an image built elsewhere) holds entries numba does not
load on this CPU; it compiles again. :func:`uncached_kernels` reads the cache the same way: an
entry for another CPU is no entry.
"""

from __future__ import annotations

import importlib
import pickle
import subprocess
import sys
import time

__all__ = ["ENTRY_KERNELS", "cached_for_this_cpu", "compile_apart", "uncached_kernels"]

#: the kernels every run of the controller and the plant calls first, "module:name": when any
#: lacks a valid cache entry (none yet, or its module's source changed) the cache is cold.
#: Helpers that only compile inlined into their callers never get entries of their own, so
#: they cannot tell.
ENTRY_KERNELS = ("hidyn.hqp.kernels:run_levels", "hidyn.tasks.fused_rows:fused_rows",
                 "hidyn.tasks.kernels:reduced_outputs", "hidyn.model.state:_state_terms",
                 "hidyn.controller.safety:usable_state", "hidyn.sim.kernels:hydraulic_to_ctrl",
                 "hidyn.sim.kernels:contact_forces", "hidyn.sim.kernels:leg_imu_fuse")

_CHILD = """
import pickle, sys
from hidyn.experiments.registry import run_scenario
name, opts = pickle.loads(sys.stdin.buffer.read())
run_scenario(name, opts)
"""


def cached_for_this_cpu(kernel) -> bool:
    """Whether numba's cache holds an entry of ``kernel`` (a ``cache=True`` dispatcher) that
    it would load here: compiled for this CPU (its target triple, name and features) from the
    kernel's current code. Raises where the cache is not laid out as this reads it."""
    cache = kernel._cache
    index = cache._cache_file._load_index()  # {} when missing or stale (source changed)
    codegen = kernel.targetctx.codegen()
    _, cpu, code = cache._index_key(None, codegen)  # (signature, CPU, code hashes)
    return any(key[1] == cpu and key[2] == code for key in index)


def uncached_kernels() -> list[str] | None:
    """The kernels of :data:`ENTRY_KERNELS` without a cache entry numba would load on this CPU
    (:func:`cached_for_this_cpu`), or None where that cannot be told (numba's cache is not
    laid out as this reads it)."""
    try:
        missing = []
        for entry in ENTRY_KERNELS:
            module, _, name = entry.partition(":")
            kernel = getattr(importlib.import_module(module), name)
            if not cached_for_this_cpu(kernel):
                missing.append(entry)
        return missing
    except Exception:  # noqa: BLE001 - numba internals: unknown means "do not guess"
        return None


def compile_apart(scenario: str, opts, timeout_s: float = 900.0) -> float:
    """Run two ticks of ``scenario`` with ``opts`` (serially, no video, recording or viewer)
    in a child process, which compiles and caches the kernels the run needs (call it when
    :func:`uncached_kernels` lists some); returns the seconds that took. Never raises: a
    failed child leaves the compile to the run itself (which reports any error)."""
    import dataclasses

    child_opts = dataclasses.replace(opts, duration=0.002, processes=1, record_video=False,
                                     rerun=None, viewer=False, rt_priority=None)
    start = time.perf_counter()
    try:
        subprocess.run([sys.executable, "-c", _CHILD], input=pickle.dumps((scenario, child_opts)),
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=timeout_s,
                       check=False)
    except (OSError, subprocess.SubprocessError, pickle.PicklingError):
        pass
    return time.perf_counter() - start
