"""The closed loop under the real-time scheduler (``SCHED_FIFO``), as a robot's control loop runs.

A control loop on the normal scheduler is preempted by whatever else the machine runs: the
two-process ``hidyn run push`` missed the 1 ms deadline in a few ticks a run on an idle 2-core
machine (preemptions: those ticks' wall time far above their CPU time), and in many more with
another job on it. Robot frameworks run their loop under ``SCHED_FIFO`` where they may (ros2_control's
controller manager asks for priority 50 and warns if it cannot).

One thing more is needed under FIFO. A FIFO task that never sleeps starves the normal tasks of
its CPU, per-CPU kernel work included; the kernel then serves them their reserve
(``sched_rt_runtime_us``: 50 ms a second) in one block, and the loop stalls for tens of
milliseconds. So a FIFO loop calls :meth:`FifoScheduling.release` between ticks (outside the
timed control step): every :data:`RELEASE_PERIOD_S` it sleeps what its thread's CPU time left
short of :data:`IDLE_SHARE` of the period, at least :data:`RELEASE_SLEEP_S`; the starved work
runs then, in pieces the loop chooses, at the cost of some of the loop's speed on an idle
machine. The measured deadline misses and realtime factors, with the commands, are on the
documentation's real-time page.

:class:`FifoScheduling` does this for the calling thread and never raises: where the process may
not use FIFO (it needs root or ``CAP_SYS_NICE``) or the platform lacks it, the loop runs on the
normal scheduler and :attr:`FifoScheduling.applied` says why.

And one more: while a thread runs under FIFO its process's BLAS (OpenBLAS, under numpy and
scipy) computes on one thread. Its worker threads run on the normal scheduler; a FIFO thread
pinned to their CPU that waits on them starves them, and a single LAPACK call (a Riccati
solve of the designed balance law) then took tens of milliseconds.
"""

from __future__ import annotations

import math
import numbers
import os
import time
from typing import Self

from threadpoolctl import threadpool_limits

from hidyn.errors import ConfigurationError

__all__ = ["DEFAULT_RT_PRIORITY", "FifoScheduling"]

#: the CLI's default FIFO priority: low among real-time tasks (the kernel's migration threads
#: here run at 99)
DEFAULT_RT_PRIORITY = 10

#: [s] longest run of a FIFO loop without a sleep (without one, the measured stalls came at
#: 1.1 s intervals)
RELEASE_PERIOD_S = 0.1

#: [s] the least sleep that leaves the CPU to the normal tasks starved meanwhile
RELEASE_SLEEP_S = 20e-6

#: the share of each :data:`RELEASE_PERIOD_S` left to other tasks (sleeping, or preempted): at
#: least the kernel's reserve for normal tasks (5 %), so that it never has to take it in a block
IDLE_SHARE = 0.06


class FifoScheduling:
    """The calling thread under ``SCHED_FIFO`` at ``priority`` while the context is entered,
    with a short sleep every ``release_period_s`` through :meth:`release`.

    Args:
        priority: 1-99; None: nothing changes (``release`` does nothing).
        release_period_s: [s] longest run without a sleep (>= 0; default
            :data:`RELEASE_PERIOD_S`).

    Raises:
        ConfigurationError: ``release_period_s`` is not a finite number >= 0.

    Use::

        with FifoScheduling(10) as fifo:
            for _ in range(ticks):
                step()
                fifo.release()  # between ticks
        fifo.applied  # "SCHED_FIFO 10", or why not
    """

    def __init__(self, priority: int | None, release_period_s: float = RELEASE_PERIOD_S) -> None:
        if isinstance(release_period_s, bool) or not isinstance(release_period_s, numbers.Real) \
                or not math.isfinite(release_period_s) or release_period_s < 0:
            raise ConfigurationError(f"FifoScheduling.release_period_s must be a finite number "
                                     f">= 0 [s], got {release_period_s!r}")
        self.priority = priority
        self.release_period_s = float(release_period_s)
        self.active = False
        #: what was applied: "SCHED_FIFO P", "normal scheduler" (no priority asked for) or
        #: "normal scheduler: <why FIFO could not be used>"
        self.applied = "normal scheduler"
        #: sleeps :meth:`release` took, and their total [s]
        self.releases = 0
        self.slept = 0.0
        self._saved: tuple[int, os.sched_param] | None = None  # while active
        self._blas: threadpool_limits | None = None  # the BLAS thread limit while active
        self._last = self._cpu = 0.0

    def __enter__(self) -> Self:
        if self.priority is None:
            return self
        try:
            self._saved = (os.sched_getscheduler(0), os.sched_getparam(0))
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(self.priority)))
        except (AttributeError, OSError, ValueError, TypeError) as e:
            self.applied = f"normal scheduler: {e}"
            return self
        self.active = True
        self.applied = f"SCHED_FIFO {int(self.priority)}"
        self._blas = threadpool_limits(limits=1, user_api="blas")
        self._last, self._cpu = time.perf_counter(), time.thread_time()
        return self

    def release(self) -> None:
        """Once every ``release_period_s``: sleep what the thread's CPU time since the last
        release leaves short of :data:`IDLE_SHARE` of the period, at least
        :data:`RELEASE_SLEEP_S` (a loop that waits on something already sleeps enough)."""
        if not self.active:
            return
        now = time.perf_counter()
        period = now - self._last
        if period >= self.release_period_s:
            cpu = time.thread_time()
            idle = period - (cpu - self._cpu)
            sleep = max(IDLE_SHARE * period - idle, RELEASE_SLEEP_S)
            time.sleep(sleep)
            self.releases += 1
            self.slept += sleep
            self._last, self._cpu = time.perf_counter(), time.thread_time()

    def __exit__(self, *exc) -> None:
        if self._blas is not None:
            self._blas.restore_original_limits()
            self._blas = None
        if self.active:
            policy, param = self._saved  # type: ignore[misc]
            try:
                os.sched_setscheduler(0, policy, param)
            except OSError:
                pass
        self.active = False
