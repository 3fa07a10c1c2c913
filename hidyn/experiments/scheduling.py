"""The closed loop under the real-time scheduler (``SCHED_FIFO``), as a robot's control loop runs.

A control loop on a normal scheduler is preempted by whatever else the machine runs: on this
project's 2-core VM, the two-process ``hidyn run push`` missed the 1 ms deadline in 1-3 of 4000
ticks (1.3-4.2 ms of wall time at 0.2-0.4 ms of CPU: the tick was not running), with
``chrt -f 10`` in 0-1. Robot frameworks run their loop under ``SCHED_FIFO`` where they may
(ros2_control's controller manager asks for priority 50 and warns if it cannot).

One thing more is needed under FIFO. A FIFO task that never blocks starves the normal tasks
of its CPU, per-CPU kernel work included (the 1 s ``vmstat`` update); the kernel then gives them
their reserved share (``sched_rt_runtime_us``, 50 ms a second) in one block: measured, a 12 s
FIFO run of the two-process loop stalled 46-47 ms twice, at 1.1 s intervals. So a FIFO loop
sleeps :data:`RELEASE_SLEEP_S` once every :data:`RELEASE_PERIOD_S`, between ticks (outside the
timed control step), and the starved work runs then.

:class:`FifoScheduling` does both for the calling thread, and never raises: where the process may
not use FIFO (it needs root or ``CAP_SYS_NICE``) or the platform lacks it, the loop runs on the
normal scheduler and :attr:`FifoScheduling.applied` says why.
"""

from __future__ import annotations

import os
import time
from typing import Self

__all__ = ["DEFAULT_RT_PRIORITY", "FifoScheduling"]

#: the CLI's default FIFO priority: low among real-time tasks (the kernel's own run at 50-99)
DEFAULT_RT_PRIORITY = 10

#: [s] longest run of a FIFO loop without a sleep (the kernel's deferred fair share starts after
#: about 0.95 s without one)
RELEASE_PERIOD_S = 0.1

#: [s] the sleep that leaves the CPU to the normal tasks starved meanwhile
RELEASE_SLEEP_S = 20e-6


class FifoScheduling:
    """The calling thread under ``SCHED_FIFO`` at ``priority`` while the context is entered,
    with a short sleep every :data:`RELEASE_PERIOD_S` through :meth:`release`.

    Args:
        priority: 1-99; None: nothing changes (``release`` does nothing).

    Use::

        with FifoScheduling(10) as fifo:
            for _ in range(ticks):
                step()
                fifo.release()  # between ticks
        fifo.applied  # "SCHED_FIFO 10", or why not
    """

    def __init__(self, priority: int | None) -> None:
        self.priority = priority
        self.active = False
        #: what was applied: "SCHED_FIFO P", "normal scheduler" (no priority asked for) or
        #: "normal scheduler: <why FIFO could not be used>"
        self.applied = "normal scheduler"
        #: sleeps :meth:`release` took
        self.releases = 0
        self._saved: tuple[int, os.sched_param] | None = None
        self._last = 0.0

    def __enter__(self) -> Self:
        if self.priority is None:
            return self
        try:
            self._saved = (os.sched_getscheduler(0), os.sched_getparam(0))
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(self.priority)))
        except (AttributeError, OSError, ValueError, TypeError) as e:
            self._saved = None
            self.applied = f"normal scheduler: {e}"
            return self
        self.active = True
        self.applied = f"SCHED_FIFO {int(self.priority)}"
        self._last = time.perf_counter()
        return self

    def release(self) -> None:
        """Sleep :data:`RELEASE_SLEEP_S` if the last sleep is :data:`RELEASE_PERIOD_S` ago."""
        if not self.active:
            return
        now = time.perf_counter()
        if now - self._last >= RELEASE_PERIOD_S:
            time.sleep(RELEASE_SLEEP_S)
            self.releases += 1
            self._last = time.perf_counter()

    def __exit__(self, *exc) -> None:
        if self.active and self._saved is not None:
            policy, param = self._saved
            try:
                os.sched_setscheduler(0, policy, param)
            except OSError:
                pass
        self.active = False
