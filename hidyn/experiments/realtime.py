"""The controller at 1 kHz wall clock against a robot driver (``hidyn control``).

:class:`WallClockRunner` follows the driver's tick grid on the host monotonic clock
(``time.perf_counter_ns``) when the driver publishes one (its own 1 kHz grid otherwise). The
driver publishes sample ``k`` at grid point ``G_k`` and applies the newest command at every grid
point, so the command answering sample ``k`` is due at ``G_{k+1}``, its *apply point* (one
period of latency by design). A driver without a grid on this host's clock (another host, or a
driver of one's own: ``grid=None``) is followed by its samples: the next grid point is expected
one period after the last sample's arrival stamp. Each tick the runner wakes ``lead_ms`` before
``G_k`` (sleep, then spin the last ``spin_ns``), spins on the link until sample ``k`` arrives
(at most until ``G_k + wait_ms``), runs the estimator and controller
(:class:`~hidyn.experiments.loop.ControlSide`) at once and writes the torques; logging comes
after the write. Nothing in the loop raises or blocks unboundedly; every irregularity is
counted:

- ``ticks``: grid points of the run, of which ``control_ticks`` ran on a fresh sample;
- ``overruns``: ticks whose command came after its apply point, plus ``skipped_ticks`` (the
  loop was more than a period late and skipped grid points: their commands were never sent);
  the driver counts the same from its side (``late_commands``);
- ``stale_readings``: ticks without a fresh sample by ``G_k + wait_ms`` (the last command is
  held), of which ``duplicate_readings`` saw one already used, ``out_of_order_readings`` an older;
- ``missing_readings``: samples never seen (gaps in the driver's sequence);
- ``late_readings``: fresh samples older than one period when read;
- ``link_losses``: no fresh sample for ``link_loss_ms``: the runner asks the driver for its
  safe mode (damping) until samples come back;
- ``driver_restarts``: the driver's epoch changed: the controller starts over from the new
  driver's first sample (``controller_restarts``);
- ``gc_collections``: garbage collections in the loop; ``standby_ticks``: grid points spent
  in stand-by, not in ``ticks``.

A *stand-by* runner (``run(standby=...)``) is a second controller kept warm beside the one that
drives the robot: it follows the driver's grid and samples (asleep until ``wait_ms`` after each
grid point, then one read) but neither controls nor writes (nor asks for the safe mode) until
``standby()`` returns True (checked once per grid point); then it starts the controller on that
tick's sample, as after a driver restart: the take-over costs the check's tick and one
controller start, not a process start, an import or a compile. :class:`RunReport` takes apart
the time a sample spends between the processes (the link's own, the operating system's
wake-up, the wait for the read).
The driver's truth (:class:`~hidyn.sim.shm.TruthTap`) is logged for the metrics only.
"""

from __future__ import annotations

import gc
import os
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from hidyn.errors import ConfigurationError
from hidyn.experiments.loop import ControlSide, TickLog
from hidyn.sim.robot_io import RobotInterface, Sample, realtime_setup, wait_until
from hidyn.sim.shm import DRIVER_COUNTERS


@dataclass(frozen=True)
class RunnerConfig:
    """Options of the wall-clock runner.

    Attributes:
        duration: wall time to run [s].
        period_ms: tick period [ms] (the driver's, when it publishes one).
        lead_ms: wake this long before the driver's grid point, to be polling when the sample
            comes [ms].
        wait_ms: wait for the tick's sample until this long after the grid point [ms].
        link_loss_ms: no fresh sample for this long -> safe mode and report [ms].
        spin_ns: the last part of each wait spun rather than slept [ns].
        cpu: pin the controller to this CPU (None: the OS chooses).
        rt_priority: SCHED_FIFO priority (None: the normal scheduler); see
            :func:`hidyn.sim.robot_io.realtime_setup`.
        gc_freeze: move every object alive before the loop out of the garbage collector's
            generations (``gc.freeze``), so the collections that the controller's per-tick
            allocations trigger do not scan the models and solvers (the collector stays on).
    """

    duration: float = 10.0
    period_ms: float = 1.0
    lead_ms: float = 0.05
    wait_ms: float = 0.5
    link_loss_ms: float = 20.0
    spin_ns: int = 200_000
    cpu: int | None = None
    rt_priority: int | None = None
    gc_freeze: bool = True

    def __post_init__(self) -> None:
        if self.duration <= 0 or self.period_ms <= 0:
            raise ConfigurationError(f"duration and period_ms must be > 0, got {self.duration}, "
                                     f"{self.period_ms}")
        if self.lead_ms < 0 or self.wait_ms < 0 or self.lead_ms + self.wait_ms >= self.period_ms:
            raise ConfigurationError(
                f"lead_ms ({self.lead_ms}) and wait_ms ({self.wait_ms}) must be >= 0 with a sum "
                f"below period_ms ({self.period_ms})")


COUNTERS = ("ticks", "control_ticks", "overruns", "skipped_ticks", "stale_readings",
            "duplicate_readings", "out_of_order_readings", "missing_readings", "late_readings",
            "link_losses", "driver_restarts", "controller_restarts", "gc_collections",
            "standby_ticks")
#: per-tick instants the runner keeps (host monotonic clock [ns], 0 where none): the start of
#: the wait for the tick, the intended wake-up (``lead_ms`` before the grid point) and the actual one, the start of the read call
#: that returned the fresh sample and its return (seen), the sample's publication stamp,
#: command write started and returned, the command's apply point, tick done (logging included)
TIMELINE = ("waited", "intended", "wake", "read", "seen", "stamp", "write", "written", "apply",
            "done")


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
        period_ns: the control period: intervals between the instants the controller started
            on a fresh sample, at consecutive grid points [ns] (jitter = |interval - period|).
        round_trip_ns: per fresh sample, the link's own time both ways [ns]: the sample's
            direction (:attr:`link_sample_ns`: publication, or the start of the read call that
            returned it if that came later, -> the read returned) plus the command's
            (:attr:`link_command_ns`: the write call; a shared-memory command is visible to the
            driver when it returns). The operating system's part is apart:
            :attr:`wake_latency_ns`, :attr:`receive_wait_ns`. The controller's computation is
            in ``compute_ns``, publication -> command written in ``sample_to_command_ns``.
        read_age_ns: per fresh sample, publication -> seen [ns] (``receive_wait_ns`` plus
            ``link_sample_ns``).
        log: the controller's and the truth's series, as in ``ClosedLoop.log``.
        events: (wall time [s], message) of link losses, restarts.
        timeline: per tick, the instants of :data:`TIMELINE` [ns] (0 where none).
        gc_max_ns: the longest garbage collection during the loop [ns].
        realtime: what :func:`~hidyn.sim.robot_io.realtime_setup` applied.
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
    timeline: dict[str, np.ndarray] = field(default_factory=dict)
    gc_max_ns: int = 0
    realtime: dict[str, object] = field(default_factory=dict)

    def _fresh(self) -> np.ndarray:
        return self.timeline["written"] > 0

    @property
    def wake_latency_ns(self) -> np.ndarray:
        """Per tick the loop waited for (its wait began before the intended wake-up): intended
        wake-up -> actual [ns], the operating system's wake-up of the sleeping process (and the
        yields of the spin before the target). A tick that began after its intended wake-up
        (the previous one ran late) is the loop's own lateness, not a wake-up: not here."""
        t = self.timeline
        slept = (t["wake"] > 0) & (t["waited"] < t["intended"])
        return t["wake"][slept] - t["intended"][slept]

    @property
    def link_sample_ns(self) -> np.ndarray:
        """Per fresh sample, the sample's direction of the link [ns]: from its publication (or
        from the start of the read call that returned it, when the sample was already
        published then) to that call's return."""
        t = self.timeline
        f = self._fresh()
        return t["seen"][f] - np.maximum(t["stamp"][f], t["read"][f])

    @property
    def link_command_ns(self) -> np.ndarray:
        """Per fresh sample, the command's direction of the link: the write call [ns]."""
        t = self.timeline
        f = self._fresh()
        return t["written"][f] - t["write"][f]

    @property
    def receive_wait_ns(self) -> np.ndarray:
        """Per fresh sample: publication -> the start of the read call that returned it [ns]
        (0 when the loop was reading already): the time the published sample waited for the
        loop (a late wake-up, preemption, the polls' yields to other processes)."""
        t = self.timeline
        f = self._fresh()
        return np.maximum(t["read"][f] - t["stamp"][f], 0)

    @property
    def compute_ns(self) -> np.ndarray:
        """Per fresh sample: seen -> command write started (estimator and controller) [ns]."""
        t = self.timeline
        f = self._fresh()
        return t["write"][f] - t["seen"][f]

    @property
    def sample_to_command_ns(self) -> np.ndarray:
        """Per fresh sample: publication -> command written [ns] (link and controller)."""
        t = self.timeline
        f = self._fresh()
        return t["written"][f] - t["stamp"][f]

    @property
    def slack_ns(self) -> np.ndarray:
        """Per fresh sample: command written -> its apply point [ns] (negative: an overrun)."""
        t = self.timeline
        f = self._fresh()
        return t["apply"][f] - t["written"][f]

    @property
    def tick_busy_ns(self) -> np.ndarray:
        """Per fresh sample: seen -> tick done, logging included [ns]."""
        t = self.timeline
        f = self._fresh() & (self.timeline["done"] > 0)
        return t["done"][f] - t["seen"][f]


class WallClockRunner:
    """The 1 kHz wall-clock loop of one controller against one robot driver.

    Args:
        control: the controller side (estimator, controller, CoM target).
        io: the robot's driver (``read``, ``write``; ``damp`` if it has a safe mode).
        config: runner options.
        truth: optional truth source (``read() -> Truth | None``) logged for metrics only.
        grid: (t0_ns, period_ns) of the driver's tick grid on this host's ``perf_counter_ns``
            clock, to align the runner's ticks (default: ``io.grid`` if the link has one;
            None: follow the samples).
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
        self.grid = grid if grid is not None else getattr(io, "grid", None)
        self.robot = control.robot
        self.imu_in_base = getattr(io, "imu_in_base", pin.SE3.Identity())
        self._target_bias: np.ndarray | None = None
        #: the live counters of the current (or last) run (:data:`COUNTERS`), for ``stop``,
        #: ``standby`` and a supervisor in another thread
        self.counters: dict[str, int] = dict.fromkeys(COUNTERS, 0)

    def _restart_control(self, readings) -> np.ndarray:
        q0 = initial_configuration(self.robot, readings, self.imu_in_base)
        out = self.control.start(q0, dt=self.config.period_ms * 1e-3)
        self._target_bias = None
        return out.tau

    def run(self, stop: Callable[[], bool] | None = None,
            standby: Callable[[], bool] | None = None) -> RunReport:
        """Run for ``config.duration`` of wall time, or until ``stop()`` (checked after each
        tick) is true; never raises from inside the loop.

        Args:
            stop: checked after each tick; True ends the run.
            standby: None, or the stand-by's take-over condition (see the module docstring):
                until it returns True (checked at each grid point, after the sample's read) the
                runner follows the driver without controlling or writing. ``duration`` counts
                the stand-by too.
        """
        cfg = self.config
        period = round(cfg.period_ms * 1e6)
        if self.grid is not None and self.grid[1] > 0:
            period = self.grid[1]
        n_ticks = round(cfg.duration * 1e9 / period)
        lead, wait, spin = int(cfg.lead_ms * 1e6), int(cfg.wait_ms * 1e6), cfg.spin_ns
        link_loss = int(cfg.link_loss_ms * 1e6)
        counters = self.counters = dict.fromkeys(COUNTERS, 0)  # live, for ``stop``
        line = np.zeros((len(TIMELINE), n_ticks), dtype=np.int64)
        waited_, intended_, wake_, _read, seen_, stamp_, _write, written_, _apply, done_ = line
        log = TickLog([c.name for c in self.robot.contacts], self.robot.na, capacity=n_ticks)
        events: list[tuple[float, str]] = []
        realtime = realtime_setup(cfg.cpu, cfg.rt_priority)
        if cfg.gc_freeze:  # before the first grid point is chosen: a full collection is slow
            gc.collect()
            gc.freeze()
        now = time.perf_counter_ns()
        grid0 = self.grid[0] if self.grid is not None and self.grid[0] > 0 else 0
        follow = not grid0  # no grid on this host's clock: follow the samples' stamps
        # the driver's first grid point at least one period from now
        grid_point = grid0 + ((now - grid0) // period + 2) * period if grid0 else now + period
        wall0 = now
        last_seq, last_fresh_ns, started, lost = -1, now, False, False
        epoch_changes = getattr(self.io, "epoch_changes", 0)
        damp = getattr(self.io, "damp", None)
        hold: np.ndarray | None = None
        hold_seq = -1
        gc_state = [0, 0, 0]  # collections, start of the current one, longest [ns]
        standing_by = standby is not None

        def on_gc(phase: str, _info) -> None:
            t = time.perf_counter_ns()
            if phase == "start":
                gc_state[1] = t
            else:
                gc_state[0] += 1
                gc_state[2] = max(gc_state[2], t - gc_state[1])

        gc.callbacks.append(on_gc)
        i = 0
        try:
            while i < n_ticks:
                now = time.perf_counter_ns()
                if now > grid_point + period:  # more than a period late: skip grid points
                    skipped = min((now - grid_point) // period, n_ticks - i)
                    if standing_by:
                        counters["standby_ticks"] += int(skipped)
                    else:
                        counters["overruns"] += int(skipped)  # their commands were never sent
                        counters["skipped_ticks"] += int(skipped)
                    i += int(skipped)
                    if i >= n_ticks:
                        break
                    grid_point += int(skipped) * period
                due = grid_point - lead
                # in stand-by: asleep until the sample is out, one read (no spinning: the CPU
                # stays with the controller that drives the robot)
                intended_[i] = grid_point + wait if standing_by else due
                waited_[i] = time.perf_counter_ns()
                wake_[i] = wait_until(intended_[i], 0 if standing_by else spin)
                # this grid point's sample: newer than the last one used and published from
                # the grid point on (a newer one published before it is a period old: used
                # only if none comes by the deadline)
                read = time.perf_counter_ns()
                sample = self.io.read()
                while ((sample.seq <= last_seq or sample.stamp_ns < due) and not standing_by
                       and time.perf_counter_ns() < grid_point + wait):
                    os.sched_yield()
                    read = time.perf_counter_ns()
                    sample = self.io.read()
                seen = time.perf_counter_ns()
                if standing_by:
                    if standby():  # type: ignore[misc]
                        standing_by = False
                        events.append(((seen - wall0) / 1e9, "taking over from stand-by"))
                    else:  # follow the driver: no control, no command, no safe-mode request
                        counters["standby_ticks"] += 1
                        if sample.readings is not None and sample.seq > last_seq:
                            last_seq, last_fresh_ns = sample.seq, seen
                        if getattr(self.io, "epoch_changes", 0) != epoch_changes:
                            epoch_changes = self.io.epoch_changes  # type: ignore[attr-defined]
                            last_seq = -1
                        i += 1
                        grid_point += period
                        if stop is not None and stop():
                            break
                        continue
                counters["ticks"] += 1
                changes = getattr(self.io, "epoch_changes", 0)
                if changes != epoch_changes:
                    epoch_changes = changes
                    counters["driver_restarts"] += 1
                    events.append(((seen - wall0) / 1e9, "driver restarted (new epoch)"))
                    last_seq, started = -1, False
                if sample.readings is None or sample.seq <= last_seq:
                    counters["stale_readings"] += 1
                    if sample.readings is not None and sample.seq == last_seq:
                        counters["duplicate_readings"] += 1
                    elif sample.readings is not None and sample.seq < last_seq:
                        counters["out_of_order_readings"] += 1
                    silent = seen - last_fresh_ns
                    if silent > link_loss and not lost:
                        lost = True
                        counters["link_losses"] += 1
                        message = f"no fresh sample for {silent / 1e6:.0f} ms: safe mode requested"
                        events.append(((seen - wall0) / 1e9, message))
                    if lost:
                        if damp is not None:
                            damp()
                    elif hold is not None:
                        self.io.write(hold, hold_seq)  # hold the last command
                else:
                    self._fresh_tick(i, sample, read, seen, last_seq, period,
                                     0 if follow else grid0, grid_point, line, log, events, wall0,
                                     lost, started)
                    if follow and abs(sample.stamp_ns - grid_point) < period:
                        grid_point = sample.stamp_ns  # the driver's clock, as its samples show it
                    last_seq, last_fresh_ns, lost, started = sample.seq, seen, False, True
                    hold, hold_seq = self.control.last_output.tau, sample.seq
                    done_[i] = time.perf_counter_ns()
                i += 1
                grid_point += period
                if stop is not None and stop():
                    break
        finally:
            gc.callbacks.remove(on_gc)
            if cfg.gc_freeze:
                gc.unfreeze()
        counters["gc_collections"] = gc_state[0]
        counters["ticks"] += counters["skipped_ticks"]
        last = self.truth.read() if self.truth is not None else None  # before the hand-over
        if damp is not None:
            damp()  # hand the robot over to its safe mode
        wall = (time.perf_counter_ns() - wall0) / 1e9
        seen_at = seen_[:i]
        both = (seen_at[1:] > 0) & (seen_at[:-1] > 0)
        fresh = written_ > 0
        report = RunReport(
            counters, (seen_at[1:] - seen_at[:-1])[both], np.zeros(0, dtype=np.int64),
            (seen_ - stamp_)[fresh], log, events, wall_time=wall, min_base_up=self.min_base_up,
            timeline={name: line[j, :i].copy() for j, name in enumerate(TIMELINE)},
            gc_max_ns=gc_state[2], realtime=realtime)
        report.round_trip_ns = report.link_sample_ns + report.link_command_ns
        if last is not None:
            report.driver = {n: float(v) for n, v in zip(DRIVER_COUNTERS, last.counters)}
            report.driver["last_round_trip_ns"] = last.round_trip_ns
        return report

    def _fresh_tick(self, i, sample, read, seen, last_seq, period, grid0, grid_point, line,
                    log, events, wall0, lost, started) -> None:
        """Control on a fresh sample: estimate, control, write, then log (after the write)."""
        counters = self.counters
        if last_seq >= 0 and sample.seq > last_seq + 1:
            counters["missing_readings"] += sample.seq - last_seq - 1
        if seen - sample.stamp_ns > period:
            counters["late_readings"] += 1
        readings = sample.readings
        if lost:
            # the estimator integrates over the gap (its dt comes from the robot's clock)
            events.append(((seen - wall0) / 1e9, "fresh samples again: torque control resumed"))
        if not started:
            if counters["control_ticks"]:
                counters["controller_restarts"] += 1
                events.append(((seen - wall0) / 1e9, "controller restarted on the new driver"))
            self._restart_control(readings)
        out, com_des, times = self.control.control(readings, readings.time)
        write = time.perf_counter_ns()
        self.io.write(out.tau, sample.seq)
        written = time.perf_counter_ns()
        # the apply point: the driver's first grid point after the sample's publication (the
        # runner's next grid point when the link's stamp is not on this host's clock)
        stamp = sample.stamp_ns
        if grid0 and grid0 < stamp <= seen:
            apply = grid0 + ((stamp - grid0) // period + 1) * period
        elif not grid0 and abs(stamp - grid_point) < period:
            apply = stamp + period  # following the samples: the next one's arrival
        else:
            apply = grid_point + period
        line[3:9, i] = (read, seen, stamp, write, written, apply)
        counters["control_ticks"] += 1
        if written > apply:
            counters["overruns"] += 1
        self._record(log, readings, out, com_des, times)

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


__all__ = ["COUNTERS", "TIMELINE", "FaultyLink", "RunReport", "RunnerConfig", "WallClockRunner",
           "initial_configuration"]
