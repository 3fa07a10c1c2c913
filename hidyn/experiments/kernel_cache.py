"""Compile hidyn's kernels in a child process when their cache is cold, so the run's process
stays lean.

hidyn's compiled kernels (numba, ``cache=True``) compile once per machine, at construction,
and load from their cache afterwards. A process that compiled them keeps the compiler's memory,
several times what a process that loaded them holds, most of it private pages; the two-process
loop (:mod:`hidyn.experiments.parallel`) breaks every such page's copy-on-write after its fork,
so a first run spent its start copying them and ran slower than the runs after it.
:func:`compile_apart` runs the compile in a child process instead, which fills the cache and
exits; the run then loads the kernels as every later run does.
"""

from __future__ import annotations

import importlib
import pickle
import subprocess
import sys
import time

__all__ = ["ENTRY_KERNELS", "compile_apart", "uncached_kernels"]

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


def uncached_kernels() -> list[str] | None:
    """The kernels of :data:`ENTRY_KERNELS` without a valid cache entry, or None where that
    cannot be told (numba's cache is not laid out as this reads it)."""
    try:
        missing = []
        for entry in ENTRY_KERNELS:
            module, _, name = entry.partition(":")
            kernel = getattr(importlib.import_module(module), name)
            if not kernel._cache._cache_file._load_index():  # {} when missing or stale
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
