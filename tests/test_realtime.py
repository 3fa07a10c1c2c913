"""The robot interface, the shared-memory driver (``hidyn sim-server``) and the wall-clock
runner (``hidyn control``), with the faults at the process boundary.

Every run is short (1-3 s of wall time) and bounded: the server subprocess has its own
``--duration`` and is killed at teardown; the runner stops after its duration whatever the
link does. Nothing waits a fixed time for an event: the tests wait on the events themselves
(the driver's truth block: :meth:`TruthTap.wait`; the runner's live counters), each with a
timeout. No timing is asserted (the machine is shared) except the stand-by's take-over, in the
driver's ticks (the physics' steps), with a wide margin: otherwise only that each fault was
seen, counted, and survived (the robot still stands in the server's truth).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from hidyn.errors import ConfigurationError
from hidyn.experiments.loop import ClosedLoop, ControlSide, TickLog
from hidyn.experiments.realtime import FaultyLink, RunnerConfig, WallClockRunner
from hidyn.model.robots import load_robot
from hidyn.sim import Conditions
from hidyn.sim.robot_io import InProcessRobot, RobotInterface
from hidyn.sim.shm import (
    MODE_RUNNING,
    Layout,
    RemoteRobot,
    TransportError,
    TruthTap,
    pack_readings,
    segment_name,
    unpack_readings,
)

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module", autouse=True)
def warm_kernels():
    """Compile (or load) the kernels of the driver's plant and sensors and of the controller
    and its estimator in this process, into the kernel cache, before any test starts a
    subprocess: the subprocesses then load them (seconds) instead of compiling them (minutes
    with a cold cache, longer than any of the tests' timeouts)."""
    loop = ClosedLoop("sarcos-lower-body", Conditions.real())
    loop.reset()
    loop.run(0.003)
    ideal = ClosedLoop("sarcos-lower-body", Conditions.ideal())
    ideal.reset()
    ideal.run(0.003)


@pytest.fixture(scope="module")
def robot():
    return load_robot("sarcos-lower-body")


def _wait(condition, timeout_s: float, what: str) -> None:
    """Poll ``condition()`` until it holds; fail the test after ``timeout_s`` [s]."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"{what}: not within {timeout_s:g} s")
        time.sleep(0.002)


def _layout(robot) -> Layout:
    return Layout(nj=robot.model.nq - 7, na=robot.na, nc=len(robot.contacts))


def _frames(robot) -> tuple[str, ...]:
    return tuple(c.frame for c in robot.contacts)


class Server:
    """``hidyn sim-server`` in a subprocess on a fresh endpoint (killed at the test's end; its
    ``--duration`` only bounds a leaked one)."""

    def __init__(self, endpoint: str, *extra: str, duration: float = 600.0) -> None:
        self.endpoint = endpoint
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "hidyn.cli", "sim-server", "--endpoint", endpoint,
             "--duration", str(duration), *extra],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=10)

    def stop(self) -> str:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        out, _ = self.proc.communicate(timeout=20)
        return out


@pytest.fixture
def endpoint():
    name = f"shm://test-{uuid.uuid4().hex[:10]}"
    yield name
    try:  # a killed server leaves its segment behind
        from multiprocessing import shared_memory

        shm = shared_memory.SharedMemory(name=segment_name(name))
        shm.close()
        shm.unlink()
    except FileNotFoundError:
        pass


#: the tests' driver's watchdog [ms]: long enough that a controller starved by a loaded machine
#: (two shared cores) does not trip it between its ticks; a killed controller still trips it
WATCHDOG_MS = "200"


@pytest.fixture
def server(endpoint):
    srv = Server(endpoint, "--watchdog-ms", WATCHDOG_MS)
    yield srv
    srv.kill()


def _connect(robot, endpoint) -> RemoteRobot:
    return RemoteRobot(endpoint, robot.name, _frames(robot), _layout(robot), timeout_s=60.0)


def _runner(robot, io, duration: float) -> WallClockRunner:
    control = ControlSide(robot, Conditions.real(), imu_in_base=io.imu_in_base)
    inner = io.inner if isinstance(io, FaultyLink) else io
    return WallClockRunner(control, io, RunnerConfig(duration=duration), truth=TruthTap(inner),
                           grid=inner.grid)


def _stands(report) -> bool:
    h = report.log.arrays()["base_height"]
    h = h[np.isfinite(h)]
    return bool(h.size) and h.min() > 0.7 * h[0]


# ------------------------------------------------------------------- the preallocated log
def test_tick_log_rows_read_like_lists_and_grow():
    log = TickLog(["left_foot", "right_foot"], na=3, capacity=2)
    for k in range(5):  # beyond the capacity: doubles
        row = log.next_row()
        log.array("t")[row] = 0.001 * k
        log.array("mode")[row] = log.mode_code("ok" if k < 4 else "damping")
        log.array("cop_meas")[row, 1] = (0.01, -0.02)
        log.mark_cop(1)
    assert len(log.t) == 5 and log.t[-1] == pytest.approx(0.004) and log.t[0] == 0.0
    assert log.mode[-2:] == ["ok", "damping"] and log.mode.count("ok") == 4
    assert set(log.mode) == {"ok", "damping"}
    assert log.cop_meas[0].keys() == {"right_foot"}
    a = log.arrays()
    assert a["tau_des"].shape == (5, 3) and a["cop_meas:right_foot"].shape == (5, 2)
    assert "cop_meas:left_foot" not in a  # never predicted nor measured, as before
    with pytest.raises(AttributeError):
        _ = log.not_a_series


def test_closed_loop_log_creates_no_tracked_objects_per_tick():
    """The log of a run holds arrays only: the objects the garbage collector tracks do not
    grow with the number of ticks (the list log added three dicts per tick)."""
    import gc

    loop = ClosedLoop("sarcos-lower-body", Conditions.ideal())
    loop.reset()
    loop.run(0.05)
    gc.collect()
    before = len(gc.get_objects())
    loop.run(0.3)
    gc.collect()
    grown = len(gc.get_objects()) - before
    assert grown < 30, f"{grown} tracked objects more after 300 ticks"
    assert len(loop.log.t) == 350 and isinstance(loop.io, RobotInterface)
    assert isinstance(loop.io, InProcessRobot)


# ------------------------------------------------------------------------- the transport
def test_readings_pack_and_unpack_exactly(robot):
    loop = ClosedLoop(robot, Conditions.real())
    loop.reset()
    r = loop.sensors.read()
    layout = _layout(robot)
    flat = np.zeros(layout.sample_size)
    pack_readings(flat, 17, 123456789, r, _frames(robot))
    sample = unpack_readings(flat, layout, _frames(robot))
    assert sample.seq == 17 and sample.stamp_ns == 123456789
    for name in ("joint_position", "joint_velocity", "joint_torque", "imu_angular_velocity",
                 "imu_linear_acceleration", "imu_orientation"):
        np.testing.assert_array_equal(getattr(sample.readings, name), getattr(r, name))
    for f in _frames(robot):
        np.testing.assert_array_equal(sample.readings.foot_wrench[f], r.foot_wrench[f])
    assert sample.readings.time == r.time and sample.readings.mocap_q is None


def test_bad_endpoint_and_absent_driver_are_clear_errors(robot, endpoint):
    with pytest.raises(ConfigurationError, match="shm://NAME .* or zenoh://KEY"):
        segment_name("tcp://robot")
    with pytest.raises(TransportError, match="hidyn sim-server"):
        RemoteRobot(endpoint, robot.name, _frames(robot), _layout(robot), timeout_s=0.1)


@pytest.mark.parametrize("command", ["control", "sim-server"])
@pytest.mark.parametrize("spin", ["-1", "nan", "inf"])
def test_a_bad_spin_is_a_clear_error_before_anything_starts(command, spin, tmp_path, capsys):
    from hidyn.cli import main

    code = main([command, "--endpoint", "shm://hidyn-no-such-driver", "--spin-us", spin,
                 "--duration", "1"] + (["--out", str(tmp_path / "x")] if command == "control"
                                       else []))
    assert code != 0
    err = capsys.readouterr().err
    assert "--spin-us must be a finite number >= 0" in err  # not a failed connection


# ------------------------------------------------------------------ against the server
def test_control_command_writes_the_metrics(server, tmp_path):
    from hidyn.cli import main

    out = tmp_path / "run"
    rrd = tmp_path / "run.rrd"
    code = main(["control", "--endpoint", server.endpoint, "--duration", "1.5", "--out", str(out),
                 "--timeout", "60"] + (["--rerun", str(rrd)] if _has_rerun() else []))
    assert code == 0
    m = json.loads((out / "metrics.json").read_text())
    for key in ("fell", "ticks", "overruns", "period_jitter_p99_ms", "round_trip_p99_ms",
                "stale_readings", "watchdog_trips", "max_com_deviation_m", "min_true_cop_margin_m",
                "min_measured_cop_margin_m",
                "solve_ms", "late_commands_at_driver", "compute_ms", "sample_to_command_ms",
                "slack_to_apply_point_ms", "gc_collections", "round_trip_ms", "link_sample_ms",
                "link_command_ms", "wake_latency_p99_ms", "wake_latency_ms", "receive_wait_ms"):
        assert key in m, key
    assert m["ticks"] > 0 and m["control_ticks"] > 0 and m["driver"]["commands"] > 0
    assert m["time_budget_ms"] == 0.8  # the default budget of the hidyn controller
    assert m["spin_us"] == 200.0  # the default spin before each tick
    # the timeline is consistent: each command written after its sample was seen, and the
    # runner's overruns are the commands written after their apply point (plus skipped ticks)
    line = np.load(out / "log.npz")
    written, apply, seen = line["timeline_written"], line["timeline_apply"], line["timeline_seen"]
    stamp = line["timeline_stamp"]
    fresh = written > 0
    assert fresh.sum() == m["control_ticks"]
    assert np.all(written[fresh] >= seen[fresh]) and np.all(seen[fresh] >= stamp[fresh])
    assert np.all((apply[fresh] > stamp[fresh]) & (apply[fresh] <= stamp[fresh] + 1_000_000))
    assert m["overruns"] == int((written[fresh] > apply[fresh]).sum()) + m["counters"]["skipped_ticks"]
    # the sample's age is the wait for the read plus the link's own time, apart
    read, intended, wake = line["timeline_read"], line["timeline_intended"], line["timeline_wake"]
    assert np.all((read[fresh] > 0) & (read[fresh] <= seen[fresh]))
    waited = np.maximum(read[fresh] - stamp[fresh], 0)
    np.testing.assert_array_equal(seen[fresh] - stamp[fresh],
                                  waited + seen[fresh] - np.maximum(stamp[fresh], read[fresh]))
    slept = (wake > 0) & (line["timeline_waited"] < intended)
    np.testing.assert_array_equal(line["wake_latency_ns"], (wake - intended)[slept])
    assert np.all(line["wake_latency_ns"] >= 0)
    assert m["fell"] is False
    log = np.load(out / "log.npz")
    assert log["tau_des"].shape[1] == load_robot("sarcos-lower-body").na
    if _has_rerun():
        from hidyn.experiments.recording import read_back

        rows = read_back(rrd)
        assert rows.get("/world/com", 0) > 0 and rows.get("/tau/measured/left_knee", 0) > 0
    text = server.stop()
    assert "sim-server stopped" in text


def _has_rerun() -> bool:
    try:
        import rerun  # noqa: F401
    except ImportError:
        return False
    return True


def test_reading_faults_are_counted_and_survived(robot, server):
    io = FaultyLink(_connect(robot, server.endpoint), late=(30, 20), duplicate=(60, 20),
                    reorder=(90, 20), drop=(120, 40))
    # until every window has passed (the driver's pace depends on the machine's load)
    report = _runner(robot, io, 15.0).run(
        stop=lambda: io.first_seq is not None and io.history[-1].seq > io.first_seq + 200)
    c = report.counters
    assert all(n > 0 for n in io.injected.values()), (io.injected, c, report.driver)
    assert c["late_readings"] > 0
    assert c["duplicate_readings"] > 0 and c["stale_readings"] >= c["duplicate_readings"]
    assert c["out_of_order_readings"] > 0
    assert c["missing_readings"] > 0
    assert c["link_losses"] >= 1  # 30 reads without a fresh sample > 20 ms
    assert _stands(report)


#: the stand-by's take-over bound: the driver's ticks in damping between the watchdog's trip
#: and the stand-by's first command (its check and its controller's start: 29 measured with
#: the machine's load average at 11 on two cores; the robot sags by 5 % in 250 such ticks)
TAKEOVER_TICKS = 150


def _drive(endpoint: str) -> None:
    """A controller process's body: drive the robot at ``endpoint`` until killed."""
    robot = load_robot("sarcos-lower-body")
    _runner(robot, _connect(robot, endpoint), 600.0).run()


def test_controller_stopped_and_restarted(robot, server):
    """A controller process killed mid-run (no hand-over): the driver holds the robot in
    damping (its watchdog's); a stand-by controller, warm on the driver's grid before the kill, takes over
    within a bounded number of the driver's ticks and the robot stands."""
    import multiprocessing

    io = _connect(robot, server.endpoint)
    tap = TruthTap(io)
    standby = _runner(robot, io, 60.0)  # built beforehand
    # the first controller: a process forked from this one (no import or kernel load to wait
    # for; `hidyn control` as a process is the metrics test's)
    first = multiprocessing.get_context("fork").Process(target=_drive, args=(server.endpoint,),
                                                         daemon=True)
    first.start()
    killed: dict[str, object] = {}

    def damping(t) -> bool:  # since the kill (the watchdog's trip; or, when the controller
        # was asking for the safe mode as it died, that request's damping: no trip then)
        at_kill = killed["truth"]
        return (t.counter("watchdog_trips") > at_kill.counter("watchdog_trips")  # type: ignore
                or t.counter("damping_ticks") > at_kill.counter("damping_ticks"))  # type: ignore

    def take_over() -> bool:  # the first controller is dead and the driver damps
        truth = tap.read()
        return "dead" in killed and truth is not None and damping(truth)

    result: dict[str, object] = {}
    abort = threading.Event()  # set when the test fails: the runner's thread ends too
    thread = threading.Thread(daemon=True, target=lambda: result.update(report=standby.run(
        stop=lambda: standby.counters["control_ticks"] >= 500 or abort.is_set(),
        standby=take_over)))
    try:
        # the first controller drives the robot (its start: seconds, a minute on a loaded
        # machine)
        tap.wait(lambda t: t.mode == MODE_RUNNING and t.counter("commands") > 300,
                 timeout_s=240.0)
        thread.start()
        _wait(lambda: standby.counters["standby_ticks"] > 50 or not thread.is_alive(), 60.0,
              "the stand-by on the driver's grid")
        assert thread.is_alive() and standby.counters["control_ticks"] == 0, standby.counters
        killed["truth"] = tap.wait(lambda t: True, timeout_s=10.0)
    except BaseException:
        abort.set()
        raise
    finally:
        first.kill()
        first.join(timeout=10)
    killed["dead"] = not first.is_alive()
    at_kill = killed["truth"]
    try:
        tripped = tap.wait(damping, timeout_s=10.0)  # the driver's damping after the kill
        back = tap.wait(lambda t: t.mode == MODE_RUNNING and t.counter("commands")
                        > tripped.counter("commands"), timeout_s=30.0)  # the stand-by's commands
    except BaseException:
        abort.set()
        raise
    finally:
        thread.join(timeout=90)
    assert not thread.is_alive()
    report = result["report"]
    c = report.counters  # type: ignore[attr-defined]
    damped = back.counter("damping_ticks") - at_kill.counter("damping_ticks")  # type: ignore
    print(f"take-over: {damped} of the driver's ticks in damping")  # shown with -s
    assert 0 < damped <= TAKEOVER_TICKS, (damped, c)
    assert c["standby_ticks"] > 50 and c["control_ticks"] >= 500, c
    assert c["controller_restarts"] == 0 and "taking over from stand-by" in str(report.events)
    h = report.log.arrays()["base_height"]  # type: ignore[attr-defined]
    h = h[np.isfinite(h)]
    standing = at_kill.base_q[2]  # type: ignore[attr-defined]
    assert h.size and h.min() > 0.9 * standing, (h.min(), standing, damped)
    assert report.driver["commands"] > back.counter("commands"), report.driver  # type: ignore


def test_server_restarted(robot, endpoint):
    first = Server(endpoint)
    try:
        io = _connect(robot, endpoint)
        runner = _runner(robot, io, 60.0)
        after: list[int] = []

        def stop() -> bool:  # 200 control ticks on the new driver
            c = runner.counters
            if c["driver_restarts"] and not after:
                after.append(c["control_ticks"])
            return bool(after) and c["control_ticks"] > after[0] + 200

        result = {}
        thread = threading.Thread(target=lambda: result.update(report=runner.run(stop)),
                                  daemon=True)
        thread.start()
        _wait(lambda: runner.counters["control_ticks"] > 200 or not thread.is_alive(), 60.0,
              "the controller driving the first driver")
        first.kill()
        second = Server(endpoint)
        thread.join(timeout=120)
        assert not thread.is_alive()
        report = result["report"]
        c = report.counters
        assert c["link_losses"] >= 1, report.events
        assert c["driver_restarts"] == 1 and c["controller_restarts"] == 1, report.events
        assert report.driver["commands"] > 0  # the new driver got the commands
        second.stop()
    finally:
        first.kill()
        if "second" in locals():
            second.kill()


def test_driver_applies_each_answer_at_the_next_grid_point_and_counts_late_ones(robot, endpoint):
    """The driver's timeline without a wall clock (``step`` called by hand): sample k is
    published at grid point k, its answer is applied from grid point k + 1 on, and a grid point
    at which the newest command does not answer the last sample counts a late command."""
    from hidyn.sim.sim_server import ServerConfig, SimServer

    server = SimServer(robot, Conditions.ideal(), ServerConfig(endpoint=endpoint))
    t = time.perf_counter_ns()
    server.end.set_grid(t)  # what serve() does before its first tick
    io = _connect(robot, endpoint)
    try:
        server.step(t)
        first = io.read()
        assert first.seq == 1 and server.mode == 0  # waiting for the first command
        tau = ControlSide(robot, Conditions.ideal()).start(np.array(robot.reference_q)).tau
        io.write(tau, first.seq)
        for k in range(2, 6):  # a controller that answers every sample in time
            server.step(t + k * 1_000_000)
            sample = io.read()
            assert sample.seq == k and server.mode == 1
            io.write(tau, sample.seq)
        assert server.counters["late_commands"] == 0
        np.testing.assert_allclose(server._tau, tau)
        server.step(t + 6_000_000)  # applies the answer to 5; nothing answers 6:
        server.step(t + 7_000_000)
        server.step(t + 8_000_000)
        assert server.counters["late_commands"] == 2
        assert server.counters["commands"] == 5
        assert server.timing_stats()["physics"]["max"] > 0
    finally:
        io.close()
        server.end.close()


def test_sim_server_resolves_the_robots_own_actuators(robot, endpoint):
    """Like the closed loop, the server's default (real) conditions take the robot's own
    actuator model: "robot" is never left unresolved (sarcos-lower-body: hydraulic)."""
    from hidyn.sim.sim_server import ServerConfig, SimServer

    server = SimServer(robot, None, ServerConfig(endpoint=endpoint))
    try:
        assert Conditions.real().plant.actuator.kind == "robot"
        assert server.conditions.plant.actuator.kind == robot.actuator.kind == "hydraulic"
        assert server.conditions.name.endswith("hydraulic")
    finally:
        server.end.close()


class _GridLink:
    """A driver on a 1 kHz grid of this host's clock, in process: sample k is published at
    grid point k (the same readings, a new seq); every write is recorded with the newest
    sample at that time."""

    def __init__(self, readings) -> None:
        self.period = 1_000_000
        self.t0 = time.perf_counter_ns()
        self.grid = (self.t0, self.period)
        self.readings = readings
        self.writes: list[tuple[int, int]] = []

    def newest(self) -> int:
        return (time.perf_counter_ns() - self.t0) // self.period

    def read(self):
        from hidyn.sim.robot_io import Sample

        k = self.newest()
        return Sample(self.readings, int(k), self.t0 + k * self.period)

    def write(self, tau, seq) -> None:
        self.writes.append((seq, self.newest()))


def test_every_command_after_its_apply_point_is_an_overrun(robot):
    """Whatever the load: a command that answers sample k but is written after grid point
    k + 1 (a newer sample already out) is counted, as an overrun of a fresh tick or as the
    held command of a stale one."""
    loop = ClosedLoop(robot, Conditions.ideal())
    loop.reset()
    link = _GridLink(loop.sensors.read())
    control = ControlSide(robot, Conditions.ideal(), imu_in_base=loop.plant.imu_in_base())
    report = WallClockRunner(control, link, RunnerConfig(duration=0.4), grid=link.grid).run()
    c = report.counters
    late = sum(1 for answered, newest in link.writes if answered < newest)
    assert c["control_ticks"] > 0 and len(link.writes) >= c["control_ticks"]
    assert late <= c["overruns"] - c["skipped_ticks"] + c["stale_readings"], (late, c)


def test_wake_up_latency_is_reported_beside_the_round_trip_not_in_it(robot, monkeypatch):
    """An operating system that wakes the loop 0.3 ms late (``wait_until`` patched: it returns
    0.3 ms after its target): the lateness is in the wake-up latency and in the samples' wait
    for the read, not in the link's round trip (a read and a write call of an in-process
    link: microseconds)."""
    from hidyn.experiments import realtime

    def late_wait(target_ns: int, spin_ns: int) -> int:
        while (now := time.perf_counter_ns()) < target_ns + 300_000:
            pass
        return now

    monkeypatch.setattr(realtime, "wait_until", late_wait)
    loop = ClosedLoop(robot, Conditions.ideal())
    loop.reset()
    link = _GridLink(loop.sensors.read())
    control = ControlSide(robot, Conditions.ideal(), imu_in_base=loop.plant.imu_in_base())
    runner = WallClockRunner(control, link, RunnerConfig(duration=20.0), grid=link.grid)
    report = runner.run(stop=lambda: runner.counters["control_ticks"] >= 50)
    assert report.counters["control_ticks"] >= 50, report.counters
    assert np.median(report.wake_latency_ns) >= 300_000
    # a sample published at its tick's grid point (0.05 ms after the intended wake-up) waited
    # at least the 0.25 ms left of the late wake-up; one from a later grid point (the loop was
    # preempted past it: load) waited less, by as much as the preemption, and is left out
    t = report.timeline
    own = (t["written"] > 0) & (t["stamp"] - t["intended"] < 500_000)
    assert own.sum() >= 25, int(own.sum())
    assert (t["read"][own] - t["stamp"][own]).min() >= 240_000
    assert np.median(report.round_trip_ns) < 100_000, np.median(report.round_trip_ns)
    np.testing.assert_array_equal(report.read_age_ns,
                                  report.receive_wait_ns + report.link_sample_ns)
    np.testing.assert_array_equal(report.round_trip_ns,
                                  report.link_sample_ns + report.link_command_ns)


def test_standby_neither_controls_nor_writes_until_it_takes_over(robot):
    """A stand-by runner follows the grid without a command or a safe-mode request until its
    condition holds, then starts the controller on that tick's sample."""
    loop = ClosedLoop(robot, Conditions.ideal())
    loop.reset()
    link = _GridLink(loop.sensors.read())
    damps: list[int] = []
    link.damp = lambda: damps.append(link.newest())  # type: ignore[attr-defined]
    control = ControlSide(robot, Conditions.ideal(), imu_in_base=loop.plant.imu_in_base())
    runner = WallClockRunner(control, link, RunnerConfig(duration=10.0), grid=link.grid)
    report = runner.run(stop=lambda: runner.counters["control_ticks"] >= 30,
                        standby=lambda: runner.counters["standby_ticks"] >= 40)
    c = report.counters
    assert c["standby_ticks"] >= 40 and c["control_ticks"] == 30, c
    assert len(damps) == 1  # the hand-over at the end of the run, none in stand-by
    first_write = min(newest for _, newest in link.writes)
    assert first_write >= 40 and len(link.writes) >= 30, (first_write, c)
    assert c["controller_restarts"] == 0, c
    assert any(m == "taking over from stand-by" for _, m in report.events), report.events


def test_realtime_setup_never_raises():
    from hidyn.sim.robot_io import realtime_setup

    applied = realtime_setup(cpu=10_000, timer_slack_ns=None)
    assert str(applied["cpu"]).startswith("not pinned")
    assert realtime_setup() in ({"timer_slack_ns": 1000}, {})


def test_zenoh_endpoints_parse_and_refuse_bad_ones():
    from hidyn.sim.zenoh_link import parse_endpoint

    key, params = parse_endpoint("zenoh://lab/robot?connect=tcp/10.0.0.2:7447,tcp/10.0.0.3:7447")
    assert key == "lab/robot" and params["connect"] == ["tcp/10.0.0.2:7447", "tcp/10.0.0.3:7447"]
    assert parse_endpoint("zenoh/lab")[0] == "lab"
    with pytest.raises(ConfigurationError, match="unknown parameters"):
        parse_endpoint("zenoh://lab?peer=x")
    with pytest.raises(ConfigurationError, match="wildcards"):
        parse_endpoint("zenoh://lab/*")


def test_control_over_zenoh(robot):
    """The driver and the controller over Zenoh (TCP on the loopback, no scouting: the way
    two hosts are set up), short: the robot is driven and stands; a controller for another
    robot is refused with a clear error."""
    pytest.importorskip("zenoh")
    import socket

    from hidyn.sim.links import connect
    from hidyn.sim.zenoh_link import ZenohRobot

    with socket.socket() as sock:  # a free port
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    key = f"hidyn-test/{uuid.uuid4().hex[:8]}"
    srv = Server(f"zenoh://{key}?listen=tcp/127.0.0.1:{port}", "--watchdog-ms", "20")
    try:
        io = connect(f"zenoh://{key}?connect=tcp/127.0.0.1:{port}", robot.name, _frames(robot),
                     _layout(robot), timeout_s=60.0)
        assert isinstance(io, ZenohRobot) and io.grid is None
        try:
            control = ControlSide(robot, Conditions.real(), imu_in_base=io.imu_in_base)
            runner = WallClockRunner(control, io, RunnerConfig(duration=30.0), truth=TruthTap(io))
            # 150 control ticks, however long the machine's load makes them take
            report = runner.run(stop=lambda: runner.counters["control_ticks"] > 150)
        finally:
            io.close()
        c = report.counters
        assert c["control_ticks"] > 150, c
        assert report.driver["commands"] > 0, report.driver
        assert _stands(report)
        with pytest.raises(TransportError, match="runs 'sarcos-lower-body'"):
            ZenohRobot(f"zenoh://{key}?connect=tcp/127.0.0.1:{port}", "other-robot",
                       _frames(robot), _layout(robot), timeout_s=30.0)
        assert "sim-server stopped" in srv.stop()
    finally:
        srv.kill()


# ------------------------------------------------------------------- watching a run
def test_rerun_recording_of_a_closed_loop_reads_back(tmp_path):
    pytest.importorskip("rerun")
    from hidyn.experiments.recording import attach, read_back

    loop = ClosedLoop("sarcos-lower-body", Conditions.ideal())
    loop.reset()
    recorder = attach(loop, tmp_path / "run.rrd")
    loop.run(0.05)
    recorder.close()
    rows = read_back(tmp_path / "run.rrd")
    ticks = 49  # each tick records the one before
    for entity in ("/world/robot/links", "/world/com", "/world/com_target", "/world/cop/planned",
                   "/world/cop/measured", "/world/wrenches", "/momentum/lz", "/solver/level0",
                   "/tau/desired/left_knee", "/tau/measured/left_knee", "/wrench/left_foot/fz"):
        assert rows.get(entity) == ticks, (entity, rows.get(entity))


def test_viewer_without_a_display_is_a_clear_error(monkeypatch, endpoint, tmp_path):
    from hidyn.cli import main

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["sim-server", "--endpoint", endpoint, "--viewer", "--duration", "0.1"]) == 2
    assert main(["run", "push", "--viewer", "--duration", "0.01", "--no-plots",
                 "--out", str(tmp_path)]) == 2


def test_initial_configuration_from_one_sample(robot):
    """Joints from the encoders, base orientation from the IMU, height from the soles: at the
    reference posture it gives the reference configuration back (within sensor noise)."""
    from hidyn.experiments.realtime import initial_configuration

    loop = ClosedLoop(robot, Conditions.ideal())
    loop.reset()
    q = initial_configuration(robot, loop.sensors.read(), loop.plant.imu_in_base())
    np.testing.assert_allclose(q[7:], loop.q0[7:], atol=1e-3)
    np.testing.assert_allclose(np.abs(q[3:7] @ loop.q0[3:7]), 1.0, atol=1e-5)
    assert abs(q[2] - loop.q0[2]) < 1e-3
