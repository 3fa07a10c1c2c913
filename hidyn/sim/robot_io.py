"""The robot interface: what a controller needs from a robot's driver, and the in-process plant.

A controller talks to a robot through two calls, as to a real robot's driver:

- :meth:`RobotInterface.read` returns the latest :class:`Sample`: the sensor readings, the
  robot's sample counter ``seq`` and the host clock ``stamp_ns`` at which it was taken;
- :meth:`RobotInterface.write` sends the joint torques computed from sample ``seq``.

Implementations: :class:`InProcessRobot` (the MuJoCo plant stepped by the caller, as in
:class:`hidyn.experiments.loop.ClosedLoop`) and :class:`hidyn.sim.shm.RemoteRobot` (a driver in
another process, e.g. ``hidyn sim-server``, over shared memory). A driver of one's own robot
implements the same two methods (see the documentation's "Robot drivers" page).
"""

from __future__ import annotations

import os
import threading
import time
from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np

from hidyn.sim.sensors import SensorReadings


class Sample(NamedTuple):
    """One sample of the robot's sensors.

    Attributes:
        readings: the sensor readings (``readings.time`` is the robot's own clock [s]).
        seq: the robot's sample counter, +1 per robot tick (-1: no sample yet).
        stamp_ns: host monotonic clock (``time.perf_counter_ns``) when the sample was taken [ns].
    """

    readings: SensorReadings | None
    seq: int
    stamp_ns: int


@runtime_checkable
class RobotInterface(Protocol):
    """A robot's driver as the controller sees it.

    ``read`` must not block for longer than a fraction of a control period and returns the
    latest sample (the same one again if nothing new arrived: the caller counts it as stale);
    ``write`` must not block and sends one command (a driver applies the latest one it got).
    """

    def read(self) -> Sample:
        """The latest sensor sample."""
        ...

    def write(self, tau: np.ndarray, seq: int) -> None:
        """Send desired joint torques [N m] (actuated order) computed from sample ``seq``."""
        ...


class InProcessRobot:
    """The MuJoCo plant and its sensors in the caller's process: ``write`` steps the plant by
    one control period (so the next ``read`` sees its result).

    Args:
        plant: the plant (:class:`hidyn.sim.plant.Plant`).
        sensors: anything with ``read() -> SensorReadings`` (e.g. :class:`hidyn.sim.Sensors`,
            possibly wrapped by fault injectors and guards).

    Attributes:
        applied: torque applied over the last period [N m] (the plant's return of ``step``).
    """

    def __init__(self, plant=None, sensors=None) -> None:
        self.plant = plant
        self.sensors = sensors
        self.applied: np.ndarray | None = None

    def read(self) -> Sample:
        readings = self.sensors.read()
        return Sample(readings, self.plant.tick, time.perf_counter_ns())

    def write(self, tau: np.ndarray, seq: int = -1) -> None:
        self.applied = self.plant.step(tau)

def realtime_setup(cpu: int | None = None, rt_priority: int | None = None,
                   timer_slack_ns: int | None = 1000) -> dict[str, object]:
    """Prepare this process for a wall-clock loop, as far as the OS allows; never raises.

    Args:
        cpu: pin every thread of the process to this CPU (``os.sched_setaffinity``); None:
            leave it.
        rt_priority: run the calling thread under ``SCHED_FIFO`` at this priority and the
            process's other threads (a link library's sending and receiving threads) one above
            (1-99; needs the right to, e.g. root or ``CAP_SYS_NICE``); None: the normal
            scheduler. A FIFO loop preempts every
            normal process on its CPU, so on a shared machine it takes its CPU time first.
        timer_slack_ns: the kernel's timer slack for this thread (Linux ``prctl``): the default
            50 us lets ``time.sleep`` wake up to 50 us late; None: leave it.

    Returns:
        what was applied, and why not where it failed (for the run's metrics). The process
        keeps these settings after the loop (threads started later inherit them).
    """
    applied: dict[str, object] = {}
    try:  # every thread of the process (a link library's receiving threads too), on Linux
        threads = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        threads = [0]
    if cpu is not None:
        try:
            for tid in threads:
                os.sched_setaffinity(tid, {cpu})
            applied["cpu"] = cpu
        except (AttributeError, OSError, ValueError) as e:
            applied["cpu"] = f"not pinned: {e}"
    if rt_priority is not None:
        me = threading.get_native_id()
        try:
            for tid in threads:
                # the other threads (a link library's) one above: they preempt the loop at once
                prio = rt_priority if tid in (0, me) else min(rt_priority + 1, 99)
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(prio))
            applied["rt_priority"] = rt_priority
        except (AttributeError, OSError, ValueError) as e:
            applied["rt_priority"] = f"normal scheduler: {e}"
    if timer_slack_ns is not None:
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            if libc.prctl(29, int(timer_slack_ns), 0, 0, 0) == 0:  # PR_SET_TIMERSLACK
                applied["timer_slack_ns"] = int(timer_slack_ns)
        except (AttributeError, OSError):
            pass
    return applied


def wait_until(target_ns: int, spin_ns: int) -> int:
    """Wait for ``time.perf_counter_ns()`` to reach ``target_ns``: sleep most of the wait, then
    spin the last ``spin_ns`` yielding the CPU (a starved peer on a loaded machine still runs).
    Returns the time reached [ns]."""
    while True:
        now = time.perf_counter_ns()
        if now >= target_ns:
            return now
        if target_ns - now > spin_ns:
            time.sleep((target_ns - now - spin_ns) / 1e9)
        else:
            os.sched_yield()


__all__ = ["InProcessRobot", "RobotInterface", "Sample", "realtime_setup", "wait_until"]
