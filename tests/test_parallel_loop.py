"""Tests of hidyn.experiments.parallel: the two-process loop gives the serial loop's results bit
for bit, leaves the loop in the serial loop's state, falls back with a reason where it cannot
be exact, and never hangs on a dead or stuck plant process."""

from __future__ import annotations

import dataclasses
import os
import re
import time

import numpy as np
import pytest

from hidyn.errors import ConfigurationError, SimulationError
from hidyn.experiments import parallel
from hidyn.experiments.loop import ClosedLoop, plant_side
from hidyn.experiments.registry import run_scenario
from hidyn.experiments.scenarios import ScenarioOptions
from hidyn.sim import Conditions

_TIMING = ("step_time", "step_cpu_time")


def _state(loop: ClosedLoop) -> dict[str, object]:
    """What a run leaves behind that metrics, figures, the CLI or a next run read."""
    plant, log = loop.plant, loop.log
    state: dict[str, object] = {f"log/{k}": v for k, v in log.arrays().items() if k not in _TIMING}
    guard = loop.sensors
    inner = guard.inner
    # the guard runs in the controller's process: its last valid reading and time must be
    # the serial loop's (read before the reading below moves them on)
    state.update({f"guard/{k}": v.copy() for k, v in guard._valid.items()})
    state.update({f"guard/{k}": v.copy() for k, v in guard._valid_wrench.items()})
    state["guard/time"] = guard._time
    state.update({
        "log.n": log.n, "modes": list(log.mode), "tick": loop.tick,
        "qpos": plant.data.qpos.copy(), "qvel": plant.data.qvel.copy(),
        "act": plant.data.act.copy(), "time": plant.data.time,
        "warmstart": plant.data.qacc_warmstart.copy(), "slip": plant.foot_slip(),
        "steps": plant.tick, "commands": np.array(list(plant._commands)),
        "torque_desired": plant.torque_log.desired, "torque_actual": plant.torque_log.actual,
        "applied": loop.io.applied.copy(), "readings": _flat(loop.sensors.read()),
        "rng": str(inner.rng.bit_generator.state), "tau": loop.last_output.tau.copy(),
        "estimator_faults": loop.estimator_faults, "target_bias": loop.target_bias.copy(),
    })
    return state


def _flat(readings) -> np.ndarray:
    wrenches = [readings.foot_wrench[k] for k in sorted(readings.foot_wrench)]
    return np.concatenate([[readings.time], readings.joint_position, readings.joint_velocity,
                           readings.joint_torque, readings.imu_angular_velocity,
                           readings.imu_linear_acceleration, readings.imu_orientation, *wrenches])


def _assert_same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    differing = [k for k in a if not (np.array_equal(a[k], b[k], equal_nan=True)
                                      if isinstance(a[k], np.ndarray) else a[k] == b[k])]
    assert not differing, f"differ: {differing}"


def test_push_in_two_processes_is_the_serial_run_bit_for_bit() -> None:
    # 1.3 s: standing, the push (1.0-1.1 s) and the start of the recovery
    results = [run_scenario("push", ScenarioOptions(duration=1.3, processes=p)) for p in (1, 2)]
    serial, two = results
    assert (serial.loop.processes_used, two.loop.processes_used) == (1, 2)
    assert two.loop.parallel_fallback == ""
    assert two.loop.log.n == 1300
    timing = {"realtime_factor", "deadline_misses", "wall_s", "setup_s", "health", "status"}
    m1, m2 = ({k: v for k, v in r.metrics.items() if k not in timing and "time" not in k
               and "_ms" not in k} for r in results)
    assert m1 == m2
    # the controller's own timings are in the log (not the pipeline's)
    step = np.asarray(two.loop.log.step_time)
    assert step.shape == (1300,) and (step > 0).all() and float(np.median(step)) < 0.05
    # a one-tick shift of either side (say u_k applied at k instead of k + 1) changes these
    _assert_same(_state(serial.loop), _state(two.loop))


def test_tracking_with_its_controller_side_hook_in_two_processes_is_the_serial_run() -> None:
    # the CoM reference hook runs with the controller; 1.6 s: the sine has started at 1 s
    results = [run_scenario("track", ScenarioOptions(duration=1.6, processes=p)) for p in (1, 2)]
    assert [r.loop.processes_used for r in results] == [1, 2]
    _assert_same(_state(results[0].loop), _state(results[1].loop))


def test_a_stop_mid_run_and_a_second_run_match_the_serial_loop() -> None:
    @plant_side
    def stop(lp) -> str:
        return "enough" if lp.tick == 137 else ""

    loops = []
    for processes in (1, 2):
        loop = ClosedLoop("sarcos-lower-body", Conditions.real())
        loop.reset()
        loop.plant.apply_push("pelvis", [80.0, 0.0, 0.0], start=0.05, duration=0.05)
        assert loop.run(0.3, stop=stop, processes=processes) == "enough"
        assert loop.tick == 137 and loop.log.n == 137
        # the sensors read ahead in the plant's process is undone: the next run goes on alike
        assert loop.run(0.05, processes=processes) == ""
        loops.append(loop)
    assert loops[1].processes_used == 2
    _assert_same(_state(loops[0]), _state(loops[1]))
    loop = loops[1]

    def marks() -> tuple:
        return (loop.tick, loop.log.n, loop.plant.data.time,
                str(loop.sensors.inner.rng.bit_generator.state))

    before = marks()
    assert loop.run(0.0, processes=2) == "" and marks() == before  # no tick: nothing read


@pytest.mark.parametrize("late", [False, True])
def test_a_failed_plant_step_ends_both_runs_alike(monkeypatch, late: bool) -> None:
    # late: the controller starts the failed tick only after the plant side has ended (as on
    # a loaded machine); it still computes that tick, as the serial loop does, but records no
    # row for it
    parent, releases = os.getpid(), [-1]  # the controller's ticks started (-1: not counted)
    release = parallel.FifoScheduling.release

    def late_release(self) -> None:
        if os.getpid() == parent and releases[0] >= 0:  # each controller tick starts here
            releases[0] += 1
            if releases[0] == 61:  # tick 60: its sample published, the plant's step to fail
                time.sleep(0.3)
        release(self)

    monkeypatch.setattr(parallel.FifoScheduling, "release", late_release)
    loops, reasons = [], []
    for processes in (1, 2):
        loop = ClosedLoop("sarcos-lower-body", Conditions.real())
        loop.reset()
        step = loop.plant.step

        def failing(tau, step=step, plant=loop.plant):  # type: ignore[no-untyped-def]
            if plant.tick == 60:
                raise SimulationError("simulation diverged (test)")
            return step(tau)

        loop.plant.step = failing
        releases[0] = 0 if late and processes == 2 else -1
        reasons.append(loop.run(0.2, processes=processes))
        del loop.plant.step  # (the instance attribute; the state comparison reads the sensors)
        loops.append(loop)
    assert releases[0] == (62 if late else -1)  # tick 61 started, found the plant side ended
    assert reasons[0] == reasons[1] == "simulation error: simulation diverged (test)"
    assert loops[1].processes_used == 2 and loops[1].log.n == 60 and loops[1].tick == 60
    _assert_same(_state(loops[0]), _state(loops[1]))


@pytest.mark.parametrize(("setup", "reason"), [
    ("ideal", "control_delay_ticks = 0"),
    ("hook", "on_tick hooks"),
    ("stop", "not declared"),
    ("object", "cannot send back the state of a lock"),
])
def test_what_cannot_be_exact_runs_serially_with_the_reason(setup: str, reason: str) -> None:
    conditions = Conditions.ideal() if setup == "ideal" else Conditions.real()
    loop = ClosedLoop("sarcos-lower-body", conditions)
    loop.reset()
    if setup == "hook":
        loop.on_tick.append(lambda lp, t: None)
    if setup == "object":
        import threading

        loop.plant.lock = threading.Lock()  # nothing a forked process can send back
    stop = (lambda lp: "") if setup == "stop" else None
    assert loop.run(0.01, stop=stop, processes=2) == ""
    assert loop.processes_used == 1 and reason in loop.parallel_fallback
    assert loop.log.n == 10
    with pytest.raises(ConfigurationError, match="processes must be 1 or 2, got 3"):
        loop.run(0.01, processes=3)


def test_metrics_json_says_how_many_processes_ran(tmp_path) -> None:
    import json

    from hidyn.cli import main

    assert main(["run", "push", "--duration", "0.05", "--processes", "2", "--no-plots",
                 "--out", str(tmp_path / "two")]) == 0
    assert main(["run", "push", "--duration", "0.05", "--processes", "2", "--conditions",
                 "ideal", "--no-plots", "--out", str(tmp_path / "ideal")]) == 0
    two = json.loads((tmp_path / "two" / "metrics.json").read_text())
    ideal = json.loads((tmp_path / "ideal" / "metrics.json").read_text())
    assert two["processes"] == 2 and two["parallel_fallback"] == ""
    assert ideal["processes"] == 1 and "control_delay_ticks = 0" in ideal["parallel_fallback"]
    # --rt-priority auto with two processes asked for: FIFO 10 (or why not), in each process,
    # and in the serial loop it fell back to
    assert two["scheduler"].keys() == {"controller", "plant"}
    assert ideal["scheduler"].keys() == {"loop"}
    for applied in [*two["scheduler"].values(), ideal["scheduler"]["loop"]]:
        assert applied == "SCHED_FIFO 10" or applied.startswith("normal scheduler: ")


def test_the_run_flags_set_the_two_processes_options(tmp_path, capsys) -> None:
    import json

    from hidyn.cli import main

    assert main(["run", "push", "--duration", "0.05", "--processes", "2", "--spin-us", "0",
                 "--pin", "off", "--prefault", "off", "--no-plots", "--out", str(tmp_path)]) == 0
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["processes"] == 2
    assert metrics["parallel_options"] == {**dataclasses.asdict(parallel.ParallelOptions()),
                                           "spin_us": 0.0, "pin": False, "prefault": False}
    with pytest.raises(SystemExit):
        main(["run", "push", "--spin-us", "-5"])
    assert "argument --spin-us: '-5' is not >= 0" in capsys.readouterr().err


@pytest.mark.parametrize(("options", "message"), [
    ({"spin_us": -1.0}, "spin_us must be a finite number >= 0 [us], got -1.0"),
    ({"spin_us": float("nan")}, "spin_us must be a finite number >= 0"),
    ({"spin_us": "200"}, "spin_us must be a finite number >= 0 [us], got '200'"),
    ({"timeout_s": 0.0}, "timeout_s must be a finite number > 0 [s], got 0.0"),
    ({"pin": "yes"}, "pin must be True or False, got 'yes'"),
    ({"prefault": 0}, "prefault must be True or False, got 0"),
])
def test_bad_parallel_options_are_refused_at_set_up(options: dict, message: str) -> None:
    with pytest.raises(ConfigurationError, match=re.escape(f"ParallelOptions.{message}")):
        parallel.ParallelOptions(**options)


def test_parallel_options_of_the_wrong_kind_are_refused() -> None:
    with pytest.raises(ConfigurationError, match="parallel_options must be a .*ParallelOptions, "
                                                 "got dict"):
        ClosedLoop("sarcos-lower-body", Conditions.real(), parallel_options={"pin": False})
    with pytest.raises(ConfigurationError, match="ScenarioOptions.parallel must be"):
        ScenarioOptions(parallel={"pin": False})
    loop = ClosedLoop("sarcos-lower-body", Conditions.real())
    loop.reset()
    loop.parallel_options = "pin=0"
    with pytest.raises(ConfigurationError, match="ClosedLoop.parallel_options must be .*got str"):
        loop.run(0.01, processes=2)
    assert loop.tick == 0


def test_the_two_processes_options_leave_the_results_alone() -> None:
    # every option off its default: no spin, no pinning, no prefault, the sample read after
    # the stop condition, the split in CPU time; a stop mid-run undoes nothing then
    @plant_side
    def stop(lp) -> str:
        return "enough" if lp.tick == 137 else ""

    options = parallel.ParallelOptions(spin_us=0.0, pin=False, prefault=False,
                                       speculative_read=False, cpu_clock=True)
    loops = []
    for processes in (1, 2):
        loop = ClosedLoop("sarcos-lower-body", Conditions.real(), parallel_options=options)
        loop.reset()
        loop.plant.apply_push("pelvis", [80.0, 0.0, 0.0], start=0.05, duration=0.05)
        assert loop.run(0.3, stop=stop, processes=processes) == "enough"
        assert loop.run(0.05, processes=processes) == ""
        loops.append(loop)
    assert loops[1].processes_used == 2
    _assert_same(_state(loops[0]), _state(loops[1]))
    prefault = loops[1].parallel_seconds["prefault"]
    assert prefault["controller"]["reason"] == prefault["plant"]["reason"] == "off"


def test_a_dead_plant_process_raises_instead_of_hanging() -> None:
    @plant_side
    def die(lp) -> str:
        if lp.tick == 20:
            os._exit(3)  # in the plant's process
        return ""

    loop = ClosedLoop("sarcos-lower-body", Conditions.real())
    loop.reset()
    start = time.monotonic()
    with pytest.raises(SimulationError, match="the plant process ended"):
        loop.run(0.1, stop=die, processes=2)
    assert time.monotonic() - start < 10.0


def test_a_hung_plant_process_times_out() -> None:
    @plant_side
    def hang(lp) -> str:
        if lp.tick == 20:
            time.sleep(60.0)
        return ""

    loop = ClosedLoop("sarcos-lower-body", Conditions.real(),
                      parallel_options=parallel.ParallelOptions(timeout_s=1.0))
    loop.reset()
    start = time.monotonic()
    with pytest.raises(SimulationError, match="no answer from the other process in 1 s"):
        loop.run(0.1, stop=hang, processes=2)
    assert time.monotonic() - start < 10.0


def test_an_exception_in_the_plant_process_is_reported() -> None:
    @plant_side
    def broken(lp) -> str:
        if lp.tick == 5:
            raise ValueError("a bug in a stop condition")
        return ""

    loop = ClosedLoop("sarcos-lower-body", Conditions.real())
    loop.reset()
    with pytest.raises(SimulationError, match="(?s)plant process failed.*a bug in a stop"):
        loop.run(0.05, stop=broken, processes=2)


def test_auto_picks_two_processes_only_on_idle_cpus(monkeypatch, tmp_path) -> None:
    import json

    from hidyn.cli import main

    idle = parallel.idle_cpus(0.05)
    assert idle is None or 0.0 <= idle <= len(os.sched_getaffinity(0)) + 1e-9
    monkeypatch.setattr(parallel, "idle_cpus", lambda sample_s=0.1: 1.9)
    assert parallel.auto_processes()[0] == (2 if hasattr(os, "eventfd") else 1)
    monkeypatch.setattr(parallel, "idle_cpus", lambda sample_s=0.1: 0.8)
    n, reason = parallel.auto_processes()
    assert n == 1 and "0.8" in reason
    assert main(["run", "push", "--duration", "0.05", "--no-plots", "--out", str(tmp_path)]) == 0
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["processes"] == 1 and metrics["processes_choice"].startswith("auto: 0.8")
    assert metrics["scheduler"] == {"loop": "normal scheduler"}  # auto: no FIFO on busy CPUs
