"""A simulated robot behind a driver: MuJoCo stepped in real time, in its own process.

:class:`SimServer` behaves like a torque-controlled robot's driver. At every point of its 1 kHz
wall-clock grid it takes the newest torque command, publishes the sensor readings of the
current state (the readings the controller sees in :class:`hidyn.experiments.loop.ClosedLoop`,
same :class:`~hidyn.sim.sensors.Sensors` and conditions) and, apart, the true state for
evaluation, both prepared during the previous period, then steps the plant by one control
period with that command and prepares the next readings. Publishing at the grid point costs a
copy (the ``publish`` time ``hidyn sim-server`` prints when it stops), so the controller gets
almost the whole period; a command
answering sample ``k`` (published at grid point ``k``) is applied from grid point ``k + 1`` on:
one period of latency by design, as a robot's driver that samples and applies on the same clock.
A command that arrives after that apply point is late (``late_commands``). It starts
*waiting* (the robot hangs at its reference posture, readings published, physics paused) until
the first command, which becomes the actuators' initial torque, as
``ClosedLoop.reset`` does. A watchdog switches to joint damping (``tau = -D qdot``) when no
fresh command has come for ``watchdog_ms``; fresh commands resume torque control. Each trip is
counted and published. ``hidyn sim-server`` runs one.

The truth record published at every grid point carries the driver's mode and counters
(:data:`~hidyn.sim.shm.DRIVER_COUNTERS`), updated at the tick where each event happened: the
first command, a watchdog trip, the ticks in damping, the return to torque control. A
supervisor (or a test) waits on those with :meth:`hidyn.sim.shm.TruthTap.wait`, never on a
fixed time.
"""

from __future__ import annotations

import gc
import signal
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from hidyn.errors import ConfigurationError, SimulationError
from hidyn.sim.conditions import Conditions
from hidyn.sim.links import driver_end
from hidyn.sim.plant import Plant
from hidyn.sim.robot_io import realtime_setup, wait_until
from hidyn.sim.sensors import Sensors
from hidyn.sim.shm import (
    DRIVER_COUNTERS,
    MODE_DAMPING,
    MODE_RUNNING,
    MODE_WAITING,
    Layout,
    pack_readings,
    truth_slices,
)


@dataclass(frozen=True)
class PushEvent:
    """A push the server applies, on the robot's clock after the first command.

    Attributes:
        start: robot time [s].
        force: world force [N].
        duration: [s].
        body: MuJoCo body (None: the root body, i.e. the pelvis).
    """

    start: float
    force: tuple[float, float, float]
    duration: float = 0.1
    body: str | None = None


@dataclass(frozen=True)
class ServerConfig:
    """Options of the simulated driver.

    Attributes:
        endpoint: ``shm://NAME`` (this host) or ``zenoh://KEY[?listen=...]`` (see
            :mod:`hidyn.sim.zenoh_link`).
        watchdog_ms: no fresh command for this long -> joint damping [ms].
        damping: joint damping gain in the watchdog's safe mode [N m s/rad].
        pushes: disturbances (the scenario's).
        spin_ns: the last part of each period waited by spinning, not sleeping [ns].
        cpu: pin the server to this CPU (None: the OS chooses).
        rt_priority: SCHED_FIFO priority (None: the normal scheduler); see
            :func:`hidyn.sim.robot_io.realtime_setup`.
    """

    endpoint: str = "shm://hidyn"
    watchdog_ms: float = 20.0
    damping: float = 40.0
    pushes: tuple[PushEvent, ...] = field(default_factory=tuple)
    spin_ns: int = 200_000
    cpu: int | None = None
    rt_priority: int | None = None

    def __post_init__(self) -> None:
        if self.watchdog_ms <= 0:
            raise ConfigurationError(f"watchdog_ms must be > 0, got {self.watchdog_ms}")
        if self.damping < 0:
            raise ConfigurationError(f"damping must be >= 0, got {self.damping}")


class SimServer:
    """The simulated robot driver.

    Args:
        robot: a :class:`hidyn.model.robots.Robot` (its MuJoCo plant is built here).
        conditions: plant and sensor conditions (``Conditions.real()`` by default).
        config: driver options.
        on_tick: optional ``f(server)`` called after each published tick (e.g. a viewer sync).

    Attributes:
        counters: watchdog_trips, overruns (ticks started more than a period late: the grid
            points missed are skipped), ticks, commands (received), damping_ticks,
            stale_commands (answering an older sample than one already received, or not
            finite), damp_requests (the controller asked for the safe mode: damping without a
            watchdog trip), late_commands (grid points, under torque control, at which the
            newest command did not answer the sample published at the previous grid point:
            the controller missed its apply point and the older command is applied again).
        timings: per-tick durations of the last :data:`TIMING_TICKS` ticks [ns] (rows:
            :data:`TIMING_NAMES`), see :meth:`timing_stats`.
    """

    def __init__(self, robot, conditions: Conditions | None = None,
                 config: ServerConfig | None = None,
                 on_tick: Callable[[SimServer], None] | None = None) -> None:
        self.robot = robot
        # the robot's own actuators where the conditions say "robot" (as ClosedLoop does)
        self.conditions = (conditions or Conditions.real()).for_robot(robot)
        self.config = config or ServerConfig()
        self.plant = Plant.from_robot(robot, self.conditions.plant)
        self.sensors = Sensors(self.plant, self.conditions.sensors)
        self.frames = tuple(c.frame for c in robot.contacts)
        self.q0 = np.array(robot.reference_q, dtype=float)
        self.period_ns = round(self.plant.config.control_dt * 1e9)
        self.plant.reset(self.q0)
        self.sensors.reset()
        nj = len(self.sensors.read().joint_position)
        self.layout = Layout(nj=nj, na=self.plant.n_actuated, nc=len(self.frames))
        self.end = driver_end(self.config.endpoint, robot.name, self.layout,
                              self.plant.imu_in_base(), self.period_ns)
        self.on_tick = on_tick
        self.mode = MODE_WAITING
        self.tick = 0
        self.counters = dict.fromkeys(DRIVER_COUNTERS, 0)
        self._damp_requested = False
        self._sample = np.zeros(self.layout.sample_size)
        self._truth = np.zeros(self.layout.truth_size)
        self._slices = truth_slices(self.layout)
        self._counters_at = self._slices["counters"].start
        self._tau = np.zeros(self.layout.na)
        self._last_command_ns = 0
        self._last_answered = -1
        self._stamps = np.zeros(_STAMPS, dtype=np.int64)  # publish stamp of sample seq % _STAMPS
        self._round_trip_ns = float("nan")
        self._pin_data = robot.model.createData()
        self._loaded = max(self.plant.config.contact_threshold, 0.05 * robot.total_mass * 9.81)
        self._root_body = self.plant.model.body(self.plant.root_body).name
        self.timings = np.zeros((len(TIMING_NAMES), TIMING_TICKS), dtype=np.int64)
        self.gc_collections = 0  # garbage collections inside serve()
        self._stop = False
        self._prepare()

    # ---------------------------------------------------------------- commands
    def _take_command(self, now: int) -> None:
        cmd = self.end.poll_command()
        if cmd is None:
            return
        self.counters["commands"] += 1
        answered, damp = int(cmd[0]), cmd[2] > 0.5
        if damp:
            # the controller asks for the safe mode: damping until its next torque command
            if not self._damp_requested:
                self.counters["damp_requests"] += 1
            self._damp_requested = True
            return
        if answered < self._last_answered:
            self.counters["stale_commands"] += 1
            return
        if 0 < answered <= self.tick and self.tick - answered < _STAMPS:
            # the answered sample's publication -> this grid point (where it is applied)
            self._round_trip_ns = float(now - self._stamps[answered % _STAMPS])
        self._last_answered = answered
        # the command's write (the controller's clock: meaningful on one host) -> taken here
        self.timings[_COMMAND_AGE, self.tick % TIMING_TICKS] = now - int(cmd[1])
        tau = cmd[3:]
        if not np.all(np.isfinite(tau)):
            self.counters["stale_commands"] += 1
            return
        if self.mode == MODE_WAITING:
            # lower the robot with the actuators at the first command (as ClosedLoop.reset)
            self.plant.reset(self.q0, tau=tau)
            self.sensors.reset()
            for p in self.config.pushes:
                body = p.body or self._root_body
                self.plant.apply_push(body, p.force, start=p.start, duration=p.duration)
        self._tau[:] = tau
        self._last_command_ns = now
        self._damp_requested = False

    # -------------------------------------------------------------------- tick
    def _tau_to_apply(self, now: int) -> np.ndarray:
        fresh = now - self._last_command_ns <= self.config.watchdog_ms * 1e6
        if self.mode == MODE_WAITING:
            if self._last_command_ns:
                self.mode = MODE_RUNNING
            return self._tau
        if fresh and self._last_command_ns and not self._damp_requested:
            self.mode = MODE_RUNNING
            return self._tau
        if self.mode != MODE_DAMPING and not self._damp_requested:
            self.counters["watchdog_trips"] += 1
            self.mode = MODE_DAMPING
        self.counters["damping_ticks"] += 1
        v = self.plant.mapping.actuated_velocity(self.plant.data.qvel)
        return -self.config.damping * v

    def step(self, now: int) -> None:
        """One driver tick at grid point ``now`` [ns]: take the newest command, publish the
        prepared sample and truth, step the physics with the command, prepare the next ones."""
        timings, row = self.timings, self.tick % TIMING_TICKS
        running = self.mode == MODE_RUNNING and not self._damp_requested
        timings[_COMMAND_AGE, row] = 0
        self._take_command(now)
        if running and self._last_answered < self.tick:
            self.counters["late_commands"] += 1  # the answer to the last sample missed this point
        self.tick += 1
        self.counters["ticks"] += 1
        stamp = time.perf_counter_ns()
        sample = self._sample
        sample[0], sample[1] = self.tick, stamp
        self.end.publish_sample(sample)
        self._stamps[self.tick % _STAMPS] = stamp
        self._publish_truth()
        published = time.perf_counter_ns()
        tau = self._tau_to_apply(now)
        if self.mode != MODE_WAITING:
            try:
                self.plant.step(tau)
            except SimulationError:
                # a diverged plant: start over waiting at the reference posture
                self.plant.reset(self.q0)
                self.sensors.reset()
                self.mode = MODE_WAITING
                self._last_command_ns = 0
        stepped = time.perf_counter_ns()
        sensed = self._prepare()
        done = time.perf_counter_ns()
        timings[0, row] = published - now
        timings[1, row] = stepped - published
        timings[2, row] = sensed - stepped
        timings[3, row] = done - sensed
        timings[4, row] = done - now

    def _prepare(self) -> int:
        """Read the sensors into the next sample and the true state into the next truth record
        (published at the next grid point); returns the time between the two [ns]."""
        pack_readings(self._sample, self.tick + 1, 0, self.sensors.read(), self.frames)
        sensed = time.perf_counter_ns()
        self._prepare_truth()
        return sensed

    def _prepare_truth(self) -> None:
        a, s, plant = self._truth, self._slices, self.plant
        q, v = plant.true_q(), plant.true_v()
        pin.computeCentroidalMomentum(self.robot.model, self._pin_data, q, v)
        a[s["time"]] = plant.time
        a[s["com"]] = plant.com()
        a[s["com_vel"]] = plant.com_velocity()
        a[s["momentum"]] = self._pin_data.hg.vector
        a[s["base_q"]] = q[:7]
        a[s["tau_applied"]] = plant.last_applied_torque
        a[s["push_force"]] = plant.push_force()
        loaded = self._loaded
        cop = a[s["cop"]].reshape(-1, 2)
        soles = a[s["soles"]].reshape(-1, 3)
        slip = plant.foot_slip()
        for j, frame in enumerate(self.frames):
            w = plant.foot_wrench(frame, local=True)
            cop[j] = (-w[4] / w[2], w[3] / w[2]) if w[2] > loaded else (np.nan, np.nan)
            soles[j] = plant.sole_pose(frame).translation
            a[s["slip"].start + j] = slip[frame]

    def _publish_truth(self) -> None:
        """Publish the prepared truth record with the sample's seq, the mode and counters."""
        a, s, c, i = self._truth, self._slices, self.counters, self._counters_at
        a[s["seq"]] = self.tick
        a[s["mode"]] = self.mode
        for name in DRIVER_COUNTERS:
            a[i] = c[name]
            i += 1
        a[s["round_trip_ns"]] = self._round_trip_ns
        self.end.publish_truth(a)

    def timing_stats(self) -> dict[str, dict[str, float]]:
        """Median, p99 and max [ms] of each per-tick duration over the last ticks (at most
        :data:`TIMING_TICKS`): ``publish`` (grid point -> sample and truth published),
        ``physics`` (the plant's step), ``sensors`` (readings of the next sample),
        ``truth`` (the true state for the metrics), ``busy`` (the whole tick), ``late``
        (grid point -> the tick's start) and ``command_age`` (a new command's write on the
        controller's clock -> taken at a grid point; over ticks that took one)."""
        n = min(self.tick, TIMING_TICKS)
        out = {}
        for j, name in enumerate(TIMING_NAMES):
            x = self.timings[j, :n].astype(float) / 1e6
            if name == "command_age":
                x = x[x != 0]
            out[name] = ({"median": float(np.median(x)), "p99": float(np.percentile(x, 99)),
                          "max": float(x.max())} if x.size else {})
        return out

    # --------------------------------------------------------------------- run
    def stop(self, *_args) -> None:
        """Ask :meth:`serve` to return after the current tick (also a signal handler)."""
        self._stop = True

    def serve(self, duration: float | None = None, handle_signals: bool = False) -> dict:
        """Run the 1 kHz grid until :meth:`stop` (or SIGINT/SIGTERM with ``handle_signals``)
        or for ``duration`` [s] of wall time; returns the counters. Closes the endpoint."""
        if handle_signals:
            signal.signal(signal.SIGTERM, self.stop)
            signal.signal(signal.SIGINT, self.stop)
        self.realtime = realtime_setup(self.config.cpu, self.config.rt_priority)
        gc.collect()
        gc.freeze()  # what lives now is never scanned by the collections the loop may trigger
        collections = sum(g["collections"] for g in gc.get_stats())
        period, spin = self.period_ns, self.config.spin_ns
        late_row = TIMING_NAMES.index("late")
        t0 = time.perf_counter_ns()
        self.end.set_grid(t0)
        end = None if duration is None else t0 + int(duration * 1e9)
        k = 0
        try:
            while not self._stop and (end is None or t0 + k * period < end):
                target = t0 + k * period
                now = time.perf_counter_ns()
                if now > target + period:
                    # more than a period late: count it and skip the missed grid points
                    self.counters["overruns"] += 1
                    k = (now - t0) // period
                    target = t0 + k * period
                now = wait_until(target, spin)
                self.timings[late_row, self.tick % TIMING_TICKS] = now - target
                self.step(now)
                if self.on_tick is not None:
                    self.on_tick(self)
                k += 1
        finally:
            self.gc_collections = sum(g["collections"] for g in gc.get_stats()) - collections
            gc.unfreeze()
            self.end.close()
        return dict(self.counters)


def server_pushes(scenario: str, robot_mass: float, impulse: float | None = None,
                  direction_deg: float | None = None) -> tuple[PushEvent, ...]:
    """The disturbances of a scenario the server can play: ``stand`` (none) or ``push`` (as
    ``hidyn run push``: 8 N s at the pelvis over 0.1 s, 1 s after the start).

    Raises:
        ConfigurationError: another scenario.
    """
    if scenario == "stand":
        return ()
    if scenario == "push":
        impulse = 8.0 if impulse is None else impulse
        d = np.radians(0.0 if direction_deg is None else direction_deg)
        f = impulse / 0.1
        return (PushEvent(1.0, (f * np.cos(d), f * np.sin(d), 0.0), 0.1),)
    raise ConfigurationError(f"the sim server plays the scenarios stand and push, not {scenario!r}")


SERVER_SCENARIOS: Sequence[str] = ("stand", "push")

#: per-tick durations the server keeps (rows of :attr:`SimServer.timings`)
TIMING_NAMES = ("publish", "physics", "sensors", "truth", "busy", "late", "command_age")
#: how many ticks of timings are kept (a ring)
TIMING_TICKS = 1 << 16
_COMMAND_AGE = TIMING_NAMES.index("command_age")
_STAMPS = 1024  # publish stamps kept, to time the commands that answer them

__all__ = ["SERVER_SCENARIOS", "TIMING_NAMES", "TIMING_TICKS", "PushEvent", "ServerConfig",
           "SimServer", "server_pushes"]
