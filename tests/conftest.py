"""Suite-wide set-up: with pytest-xdist (``pytest -n N``), hidyn's compiled kernels are compiled
once, in a child process, before the workers start.

The kernels (numba, ``cache=True``) compile on first use and load from their cache afterwards.
On a fresh checkout every xdist worker would otherwise compile the same kernels at once: N
times the compile (minutes each on a slow machine), and writers racing on the same cache
entries. The child runs two ticks of each kind of run the suite builds (the paper's stacks, both
formulations, the baseline, hydraulic and electric actuators, the balance laws), which compiles
and caches the kernels; the workers then load them. With warm caches (nothing listed by
:func:`hidyn.experiments.kernel_cache.uncached_kernels`) nothing is run.
"""

from __future__ import annotations

import subprocess
import sys
import time

#: two ticks each: every stack, both formulations, the baseline, the balance laws, an
#: electric-drive robot and a full-body one
_WARM = """
from hidyn.experiments.registry import run_scenario
runs = [("push", {}), ("push", {"formulation": "full"}), ("push", {"controller": "baseline"}),
        ("push", {"balance": "dcm"}), ("push", {"balance": "paper"}), ("push", {"robot": "g1"}),
        ("push", {"robot": "talos"}), ("track", {}), ("single-support", {}), ("stepping", {}),
        ("platform", {}), ("board", {}), ("block", {}), ("constant-push", {})]
for name, opts in runs:
    run_scenario(name, duration=0.002, **opts)
"""


def warm_kernels(timeout_s: float = 1800.0) -> float:
    """Compile and cache the kernels in a child process; returns its wall time [s]. A failed
    child is reported on stderr and left to the tests (which then fail with the error)."""
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", _WARM], timeout=timeout_s, check=False,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    if done.returncode != 0:
        sys.stderr.write(f"kernel warm-up failed (exit {done.returncode}):\n{done.stdout}\n")
    return time.perf_counter() - start


def pytest_configure(config) -> None:
    workers = getattr(config.option, "numprocesses", None)
    if not workers or hasattr(config, "workerinput"):  # no xdist, or an xdist worker
        return
    from hidyn.experiments.kernel_cache import uncached_kernels

    cold = uncached_kernels()
    if cold == []:
        return
    seconds = warm_kernels()
    sys.stderr.write(f"compiled hidyn's kernels before the workers started ({seconds:.0f} s; "
                     f"cold: {', '.join(cold) if cold else 'unknown'})\n")


def pytest_collection_modifyitems(config, items) -> None:
    """On xdist workers, the slow tests first: the minute-long runs start at once and the
    short tests fill the end, so that no worker waits for another's last long test. (Every
    worker sorts the same collection the same way, as xdist requires.)"""
    if hasattr(config, "workerinput"):
        items.sort(key=lambda item: item.get_closest_marker("slow") is None)
