"""The controller at 1 kHz wall clock against a robot driver (``hidyn control``).

:class:`WallClockRunner` keeps its own tick grid on the host monotonic clock
(``time.perf_counter_ns``; sleep most of the wait, spin the last ``spin_ns``), aligned ``phase``
after the driver's grid when the driver publishes one. Each tick it reads the newest sample
through a :class:`~hidyn.sim.robot_io.RobotInterface`, waits up to ``wait`` for a new one,
runs the estimator and controller (:class:`~hidyn.experiments.loop.ControlSide`) on a fresh
sample and writes the torques. Nothing in the loop raises or blocks unboundedly; every
irregularity is counted:

- ``ticks``: grid points of the run (``duration`` times the rate), of which ``control_ticks``
  ran the controller on a fresh sample;
- ``overruns``: ticks whose command was written after the driver's next grid point, or never
  (``skipped_ticks``: the loop was more than a period late and skipped grid points);
- ``stale_readings``: ticks without a fresh sample (the last command is held), of which
  ``duplicate_readings`` saw a sample already used and ``out_of_order_readings`` an older one;
- ``missing_readings``: samples never seen (gaps in the driver's sequence);
- ``late_readings``: fresh samples older than one period when read;
- ``link_losses``: no fresh sample for ``link_loss_ms``: the runner asks the driver for its
  safe mode (damping) until samples come back;
- ``driver_restarts``: the driver's epoch changed (a restarted driver): the controller starts
  over from the new driver's first sample (``controller_restarts``).

The driver's truth (:class:`~hidyn.sim.shm.TruthTap`) is logged for the metrics only.
"""

from __future__ import annotations

import os
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from hidyn.errors import ConfigurationError
from hidyn.experiments.loop import ControlSide, TickLog
from hidyn.sim.robot_io import RobotInterface, Sample, wait_until
from hidyn.sim.shm import DRIVER_COUNTERS


@dataclass(frozen=True)
class RunnerConfig:
    """Options of the wall-clock runner.

    Attributes:
        duration: wall time to run [s].
        period_ms: tick period [ms] (the driver's, when it publishes one).
        phase_ms: tick offset after the driver's grid point [ms].
        wait_ms: how long a tick waits for a fresh sample [ms].
        link_loss_ms: no fresh sample for this long -> safe mode and report [ms].
        spin_ns: the last part of each wait spun rather than slept [ns].
    """

    duration: float = 10.0
    period_ms: float = 1.0
    phase_ms: float = 0.2
    wait_ms: float = 0.3
    link_loss_ms: float = 20.0
    spin_ns: int = 300_000

    def __post_init__(self) -> None:
        if self.duration <= 0 or self.period_ms <= 0:
            raise ConfigurationError(f"duration and period_ms must be > 0, got {self.duration}, "
                                     f"{self.period_ms}")
        if not 0 <= self.phase_ms + self.wait_ms < self.period_ms:
            raise ConfigurationError("phase_ms + wait_ms must lie in [0, period_ms)")


COUNTERS = ("ticks", "control_ticks", "overruns", "skipped_ticks", "stale_readings", "duplicate_readings",
            "out_of_order_readings", "missing_readings", "late_readings", "link_losses",
            "driver_restarts", "controller_restarts")


def initial_configuration(robot, readings, imu_in_base: pin.SE3) -> np.ndarray:
    """A configuration from one sample: joints from the encoders, base orientation from the
    IMU, base height such that the lowest sole is at the reference's sole height (the base
    position is not measured; the CoM target is kept relative to the feet anyway)."""
    q = np.array(robot.reference_q, dtype=float)
    q[7:] = readings.joint_position
    quat = np.asarray(readings.imu_orientation, dtype=float)
    world_imu = pin.Quaternion(quat[3], quat[0], quat[1], quat[2]).toRotationMatrix()
    rot = world_imu @ imu_in_base.rotation.T
    q[3:7] = pin.Quaternion(rot).coeffs()
    data = robot.model.createData()

    def lowest(config):
        pin.framesForwardKinematics(robot.model, data, config)
        return min(data.oMf[robot.frame_id(c.frame)].translation[2] for c in robot.contacts)

    ref = lowest(np.asarray(robot.reference_q, dtype=float))
    q[2] += ref - lowest(q)
    return q


class FaultyLink:
    """A :class:`RobotInterface` wrapper that corrupts the samples between driver and
    controller over windows of the driver's samples, counted from the first one it sees.

    Args:
        inner: the link.
        late: (first seq, length): samples arrive ``delay`` samples late.
        duplicate: (first seq, length): for every other new sample the previous one is delivered.
        reorder: (first seq, length): for every other new sample the one before the last is
            delivered.
        drop: (first seq, length): no sample arrives (the last delivered one stays).
        delay: samples of delay for ``late``.

    Attributes:
        injected: reads corrupted per fault.
    """

    def __init__(self, inner: RobotInterface, late: tuple[int, int] | None = None,
                 duplicate: tuple[int, int] | None = None, reorder: tuple[int, int] | None = None,
                 drop: tuple[int, int] | None = None, delay: int = 3) -> None:
        self.inner = inner
        self.windows = {"late": late, "duplicate": duplicate, "reorder": reorder, "drop": drop}
        self.delay = delay
        self.history: deque[Sample] = deque(maxlen=max(delay, 2) + 1)
        self.delivered = Sample(None, -1, 0)
        self.injected = dict.fromkeys(self.windows, 0)
        self.first_seq: int | None = None
        self.arrivals = 0  # new samples seen (every other one is duplicated or reordered)

    def _on(self, name: str, seq: int) -> bool:
        w = self.windows[name]
        if w is None or self.first_seq is None:
            return False
        return w[0] <= seq - self.first_seq < w[0] + w[1]

    def read(self) -> Sample:
        sample = self.inner.read()
        if self.first_seq is None and sample.readings is not None:
            self.first_seq = sample.seq
        if not self.history or sample.seq != self.history[-1].seq:
            self.history.append(sample)
            self.arrivals += 1
        seq, out, odd = sample.seq, sample, self.arrivals % 2
        if self._on("drop", seq):
            self.injected["drop"] += 1
            out = self.delivered
        elif self._on("duplicate", seq) and odd:
            self.injected["duplicate"] += 1
            out = self.delivered
        elif self._on("late", seq) and len(self.history) > self.delay:
            self.injected["late"] += 1
            out = self.history[-1 - self.delay]
        elif self._on("reorder", seq) and odd and len(self.history) >= 3:
            self.injected["reorder"] += 1
            out = self.history[-3]
        self.delivered = out
        return out

    def write(self, tau: np.ndarray, seq: int) -> None:
        self.inner.write(tau, seq)

    def damp(self) -> None:
        self.inner.damp()  # type: ignore[attr-defined]

    def __getattr__(self, name: str):
        return getattr(self.inner, name)


@dataclass
class RunReport:
    """What a wall-clock run measured.

    Attributes:
        counters: see the module docstring.
        period_ns: intervals between consecutive tick starts [ns].
        round_trip_ns: per fresh sample, driver publish -> command written [ns] (includes the
            controller's computation); ``transport_ns`` excludes it (sample age at read plus
            the command's trip measured by the driver, when the link provides it).
        log: the controller's and the truth's series, as in ``ClosedLoop.log``.
        events: (wall time [s], message) of link losses, restarts.
    """

    counters: dict[str, int]
    period_ns: np.ndarray
    round_trip_ns: np.ndarray
    read_age_ns: np.ndarray
    log: TickLog
    events: list[tuple[float, str]] = field(default_factory=list)
    driver: dict[str, float] = field(default_factory=dict)
    wall_time: float = 0.0
    min_base_up: float = 1.0  # lowest z of the pelvis's up axis in the driver's truth


class WallClockRunner:
    """The 1 kHz wall-clock loop of one controller against one robot driver.

    Args:
        control: the controller side (estimator, controller, CoM target).
        io: the robot's driver (``read``, ``write``; ``damp`` if it has a safe mode).
        config: runner options.
        truth: optional truth source (``read() -> Truth | None``) logged for metrics only.
        grid: (t0_ns, period_ns) of the driver's tick grid, to align the runner's ticks.
        recorder: optional :class:`~hidyn.experiments.recording.RerunRecorder` (the robot is
            drawn at the controller's estimate, the CoM and momentum are the driver's truth).
    """

    def __init__(self, control: ControlSide, io: RobotInterface, config: RunnerConfig,
                 truth=None, grid: tuple[int, int] | None = None, recorder=None) -> None:
        self.recorder = recorder
        self.last_truth = None
        self.min_base_up = 1.0
        self.control = control
        self.io = io
        self.config = config
        self.truth = truth
        self.grid = grid
        self.robot = control.robot
        self.imu_in_base = getattr(io, "imu_in_base", pin.SE3.Identity())
        self._target_bias: np.ndarray | None = None

    def _restart_control(self, readings) -> np.ndarray:
        q0 = initial_configuration(self.robot, readings, self.imu_in_base)
        out = self.control.start(q0)
        self._target_bias = None
        return out.tau

    def run(self, stop: Callable[[], bool] | None = None) -> RunReport:
        """Run for ``config.duration`` of wall time, or until ``stop()`` (checked after each
        tick) is true; never raises from inside the loop."""
        cfg = self.config
        period = round(cfg.period_ms * 1e6)
        if self.grid is not None and self.grid[1] > 0:
            period = self.grid[1]
        n_ticks = round(cfg.duration * 1e9 / period)
        phase, wait, spin = int(cfg.phase_ms * 1e6), int(cfg.wait_ms * 1e6), cfg.spin_ns
        link_loss = int(cfg.link_loss_ms * 1e6)
        counters = self.counters = dict.fromkeys(COUNTERS, 0)  # live, for ``stop``
        starts = np.zeros(n_ticks, dtype=np.int64)
        round_trip = np.full(n_ticks, np.nan)
        read_age = np.full(n_ticks, np.nan)
        log = TickLog([c.name for c in self.robot.contacts], self.robot.na, capacity=n_ticks)
        events: list[tuple[float, str]] = []
        now = time.perf_counter_ns()
        if self.grid is not None and self.grid[0] > 0:
            # the first grid point (+ phase) of the driver's grid after now
            t0 = self.grid[0] + phase + ((now - self.grid[0]) // period + 1) * period
        else:
            t0 = now
        wall0 = now
        last_seq, last_fresh_ns, started, lost = -1, now, False, False
        epoch_changes = getattr(self.io, "epoch_changes", 0)
        hold: np.ndarray | None = None
        hold_seq = -1
        k = 0
        while k < n_ticks:
            target = t0 + k * period
            now = time.perf_counter_ns()
            if now > target + period:  # fell behind by more than a period: skip grid points
                skipped = min((now - target) // period, n_ticks - k)
                counters["overruns"] += int(skipped)  # their commands were never sent
                counters["skipped_ticks"] += int(skipped)
                k = min(k + int(skipped), n_ticks)
                if k >= n_ticks:
                    break
                target = t0 + k * period
            now = wait_until(target, spin)
            starts[k] = now
            counters["ticks"] += 1
            sample = self.io.read()
            while sample.seq <= last_seq and time.perf_counter_ns() < target + wait:
                os.sched_yield()
                sample = self.io.read()
            changes = getattr(self.io, "epoch_changes", 0)
            if changes != epoch_changes:
                epoch_changes = changes
                counters["driver_restarts"] += 1
                events.append(((now - wall0) / 1e9, "driver restarted (new epoch)"))
                last_seq, started = -1, False
            fresh = sample.readings is not None and sample.seq > last_seq
            if not fresh:
                counters["stale_readings"] += 1
                if sample.readings is not None and sample.seq == last_seq:
                    counters["duplicate_readings"] += 1
                elif sample.readings is not None and sample.seq < last_seq:
                    counters["out_of_order_readings"] += 1
                silent = time.perf_counter_ns() - last_fresh_ns
                if silent > link_loss and not lost:
                    lost = True
                    counters["link_losses"] += 1
                    events.append(((now - wall0) / 1e9,
                                   f"no fresh sample for {silent / 1e6:.0f} ms: safe mode requested"))
                if lost:
                    damp = getattr(self.io, "damp", None)
                    if damp is not None:
                        damp()
                elif hold is not None:
                    self.io.write(hold, hold_seq)  # hold the last command
                self._count_overrun(counters, target, phase, period)
                k += 1
                continue
            if last_seq >= 0 and sample.seq > last_seq + 1:
                counters["missing_readings"] += sample.seq - last_seq - 1
            age = time.perf_counter_ns() - sample.stamp_ns
            read_age[k] = age
            if age > period:
                counters["late_readings"] += 1
            last_seq, last_fresh_ns = sample.seq, time.perf_counter_ns()
            readings = sample.readings
            if lost:
                # the estimator integrates over the gap (its dt comes from the robot's clock)
                events.append(((now - wall0) / 1e9, "fresh samples again: torque control resumed"))
                lost = False
            if not started:
                if counters["control_ticks"]:
                    counters["controller_restarts"] += 1
                    events.append(((now - wall0) / 1e9, "controller restarted on the new driver"))
                self._restart_control(readings)
                started = True
            out, com_des, times = self.control.control(readings, readings.time)
            self.io.write(out.tau, sample.seq)
            written = time.perf_counter_ns()
            round_trip[k] = written - sample.stamp_ns
            hold, hold_seq = out.tau, sample.seq
            counters["control_ticks"] += 1
            self._count_overrun(counters, target, phase, period, written)
            self._record(log, readings, out, com_des, times)
            k += 1
            if stop is not None and stop():
                break
        counters["ticks"] += counters["skipped_ticks"]
        last = self.truth.read() if self.truth is not None else None  # before the hand-over
        damp = getattr(self.io, "damp", None)
        if damp is not None:
            damp()  # hand the robot over to its safe mode
        wall = (time.perf_counter_ns() - wall0) / 1e9
        used = starts[starts > 0]
        report = RunReport(counters, np.diff(used), round_trip[~np.isnan(round_trip)],
                           read_age[~np.isnan(read_age)], log, events, wall_time=wall,
                           min_base_up=self.min_base_up)
        if last is not None:
            report.driver = {n: float(v) for n, v in zip(DRIVER_COUNTERS, last.counters)}
            report.driver["last_round_trip_ns"] = last.round_trip_ns
        return report

    @staticmethod
    def _count_overrun(counters, target, phase, period, written=None) -> None:
        written = time.perf_counter_ns() if written is None else written
        if written > target - phase + period:  # after the driver's next grid point
            counters["overruns"] += 1

    def _record(self, log: TickLog, readings, out, com_des, times) -> None:
        control = self.control
        k = control.record_control(log, readings.time, out, readings, times)
        truth = self.truth.read() if self.truth is not None else None
        if truth is None:  # a torn read (the driver writing): the last one stands in
            truth = self.last_truth
        if truth is None:
            log.array("com")[k] = np.nan
            log.array("base_height")[k] = np.nan
            return
        log.array("com")[k] = truth.com
        log.array("com_vel")[k] = truth.com_vel
        log.array("momentum")[k] = truth.momentum
        log.array("base_height")[k] = truth.base_q[2]
        qx, qy = truth.base_q[3], truth.base_q[4]  # (x, y, z, w): R[2, 2] = 1 - 2 (x^2 + y^2)
        self.min_base_up = min(self.min_base_up, 1.0 - 2.0 * (qx * qx + qy * qy))
        log.array("tau_applied")[k] = truth.tau_applied
        log.array("push_force")[k] = truth.push_force
        log.array("cop_true")[k] = truth.cop
        index = {c.name: j for j, c in enumerate(self.robot.contacts)}
        soles = [truth.soles[index[c]] for c in control.controller.active_contacts]
        target = (np.mean(soles, axis=0) + control.com_offset) if soles else com_des
        if self._target_bias is None:
            self._target_bias = truth.com - target
        log.array("com_des")[k] = target + self._target_bias
        self.last_truth = truth
        if self.recorder is not None:
            cop = {c: log.array("cop_meas")[k, j] for j, c in enumerate(log.contacts)
                   if not np.isnan(log.array("cop_meas")[k, j, 0])}
            self.recorder.log(readings.time, control.controller.state.q, truth.com,
                              log.array("com_des")[k], out, cop, truth.momentum, truth.tau_applied)


__all__ = ["COUNTERS", "FaultyLink", "RunReport", "RunnerConfig", "WallClockRunner",
           "initial_configuration"]
