"""Tests of hidyn.studies: the capture-point bound, bisection, sweeps, back-ends, resume, report."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hidyn.errors import ConfigurationError
from hidyn.studies.envelope import (
    Bisection,
    EnvelopeConfig,
    LIPBound,
    RestCriteria,
    RestMonitor,
    capture_point_bound,
    convex_hull,
    envelope_document,
    exit_distance,
    model_bound,
    run_envelope,
)
from hidyn.studies.sweep import (
    Backend,
    Episode,
    LocalBackend,
    ResultStore,
    compare_rows,
    grid,
    run_episode,
    run_episodes,
)

pytest.importorskip("pyarrow", reason="the result store needs pyarrow (hidyn[studies])")

SQUARE = [(0.1, 0.1), (-0.1, 0.1), (-0.1, -0.1), (0.1, -0.1)]


# ------------------------------------------------------------------- bound
def test_bound_square_polygon_com_at_centre():
    # omega = 4 1/s: z = g / 16; d = 0.1 m along the axes, 0.1 sqrt(2) m along the diagonals
    z = 9.81 / 16.0
    assert capture_point_bound(10.0, z, (0.0, 0.0), SQUARE, 0.0) == pytest.approx(4.0)
    assert capture_point_bound(10.0, z, (0.0, 0.0), SQUARE, 90.0) == pytest.approx(4.0)
    assert capture_point_bound(10.0, z, (0.0, 0.0), SQUARE, 45.0) == pytest.approx(4.0 * np.sqrt(2))
    assert capture_point_bound(10.0, z, (0.0, 0.0), SQUARE, 180.0) == pytest.approx(4.0)


def test_bound_off_centre_and_outside():
    poly = convex_hull(SQUARE + [(0.0, 0.0), (0.05, -0.02)])  # interior points are dropped
    assert poly.shape == (4, 2)
    assert exit_distance((0.05, 0.0), 0.0, poly) == pytest.approx(0.05)
    assert exit_distance((0.05, 0.0), 180.0, poly) == pytest.approx(0.15)
    assert exit_distance((0.2, 0.0), 0.0, poly) == 0.0


def test_bound_rejects_bad_input():
    with pytest.raises(ConfigurationError, match="degenerate"):
        convex_hull([(0, 0), (1, 0), (2, 0)])
    with pytest.raises(ConfigurationError, match="mass, CoM height"):
        LIPBound(0.0, 0.5, (0.0, 0.0), tuple(SQUARE))


def test_model_bound_of_the_sarcos_lower_body():
    from hidyn.model.robots import load_robot

    robot = load_robot("sarcos-lower-body")
    double, single = model_bound(robot, "double"), model_bound(robot, "single")
    assert double.mass == pytest.approx(robot.total_mass)
    assert double.omega == pytest.approx(np.sqrt(9.81 / double.com_height))
    # both soles give a wider polygon sideways than one sole
    assert double.impulse(90.0) > single.impulse(90.0) > 0
    assert double.impulse(90.0) == pytest.approx(double.impulse(270.0), rel=1e-6)


# --------------------------------------------------------------- bisection
def test_bisection_trials():
    b = Bisection(0.0, 40.0, 3)
    assert b.trials([]) == ([20.0], 0.0, 40.0)
    assert b.trials([True]) == ([20.0, 30.0], 20.0, 40.0)
    tested, lo, hi = b.trials([True, False, True])
    assert tested == [20.0, 30.0, 25.0] and (lo, hi) == (25.0, 30.0)


class ThresholdBackend(Backend):
    """Synthetic episodes: the robot falls above ``threshold(direction)``; counts runs."""

    name = "threshold"

    def __init__(self, threshold) -> None:
        self.threshold = threshold
        self.ran: list[dict] = []

    def imap(self, params):
        for p in params:
            self.ran.append(p)
            e = Episode(**p)
            fell = bool(self.threshold(e) < p["impulse_ns"]) if not callable(
                getattr(self, "falls", None)) else self.falls(e)
            yield {"episode_id": e.id, **p, "fell": fell, "survived": not fell,
                   "judgement": "synthetic", "error": "", "max_com_deviation_m": 0.01, "solve_ms_median": 0.1,
                   "solve_ms_p99": 0.2, "solve_ms_max": 0.3, "controller_label": p["controller"],
                   "git_commit": "test", "version_hidyn": "0", "version_pin": "0",
                   "version_mujoco": "0"}


def test_envelope_bisection_finds_threshold_and_resumes(tmp_path):
    cfg = EnvelopeConfig(controllers=("hidyn-paper", "baseline"), n_directions=4,
                         bisection=Bisection(0.0, 40.0, 6), duration=1.0, monotone_check=())
    thresholds = {"hidyn-paper": 17.0, "baseline": 9.0}
    backend = ThresholdBackend(lambda e: thresholds[e.controller] + e.direction_deg / 90.0)
    store = ResultStore(tmp_path / "results.parquet")
    entries = run_envelope(cfg, store, backend, progress=False)
    assert len(backend.ran) == 2 * 4 * 6
    for e in entries:
        true = thresholds[e["controller"]] + e["direction_deg"] / 90.0
        lo, hi = e["bracket_ns"]
        assert lo <= true <= hi and hi - lo == pytest.approx(40.0 / 2**6)
        assert e["max_impulse_ns"] == lo and e["bound_ns"] > 0
    # resume: nothing left to run; two more steps run only the new episodes
    again = ThresholdBackend(backend.threshold)
    assert run_envelope(cfg, store, again, progress=False) == entries
    assert again.ran == [] and all(e["monotone"] is None for e in entries)  # unchecked
    finer = EnvelopeConfig(controllers=cfg.controllers, n_directions=4,
                           bisection=Bisection(0.0, 40.0, 8), duration=1.0, monotone_check=())
    run_envelope(finer, store, again, progress=False)
    assert len(again.ran) == 2 * 4 * 2
    doc = envelope_document(entries, cfg)
    keys = {"direction_deg", "max_impulse_ns", "bound_ns", "step_bound_ns", "steps_bound_ns"}
    assert all(keys <= set(d) for d in doc["directions"]) and len(doc["directions"]) == 8
    assert doc["bisection_by_support"]["double"]["steps"] == 6
    # the report turns it into one page with the table and the polar plot; a study of the last
    # release ("hidyn" was the paper's PD) is reported under the current names
    for d in doc["directions"]:
        if d["controller"] == "hidyn-paper":
            d.update(controller="hidyn", controller_label="hidyn")
    (tmp_path / "envelope.json").write_text(json.dumps(doc))
    from hidyn.studies.report import write_report

    text = write_report(tmp_path).read_text()
    assert ("| direction [deg] | B0 [N s] | B1 [N s] | B∞ [N s] |" in text
            and "envelope_double.png" in text)
    assert "| hidyn-paper (hidyn, the paper's momentum PD, Eq. 17) [N s]" in text
    assert (tmp_path / "envelope_double.png").stat().st_size > 0


def test_envelope_reports_where_survival_is_not_monotone(tmp_path):
    cfg = EnvelopeConfig(controllers=("hidyn-paper",), n_directions=2,
                         bisection=Bisection(0.0, 40.0, 4),
                         duration=1.0, monotone_check=(0.5, 0.8))
    backend = ThresholdBackend(lambda e: 30.0)
    # direction 180: a window of falls at 14-16 N s below the survived 20 and 30 N s
    backend.falls = lambda e: e.impulse_ns > 30.0 or (e.direction_deg == 180.0
                                                      and 14.0 <= e.impulse_ns <= 16.0)
    entries = run_envelope(cfg, ResultStore(tmp_path / "r.parquet"), backend, progress=False)
    by_dir = {e["direction_deg"]: e for e in entries}
    assert by_dir[0.0]["monotone"] and by_dir[0.0]["not_monotone_at"] == []
    assert by_dir[0.0]["max_impulse_ns"] == 30.0 and by_dir[0.0]["resolution_ns"] == 2.5
    assert by_dir[180.0]["monotone"] is False
    assert by_dir[180.0]["not_monotone_at"] == [15.0]  # 0.5 x 30; 0.8 x 30 = 24 survives
    assert len(backend.ran) == 2 * (4 + 2)
    with pytest.raises(ConfigurationError, match="monotone_check"):
        EnvelopeConfig(monotone_check=(1.5,))


# ------------------------------------------------------------------ survival
class _Pose:
    def __init__(self, tilt_deg: float = 0.0, z: float = 0.0) -> None:
        a = np.radians(tilt_deg)
        self.rotation = np.array([[1.0, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
        self.translation = np.array([0.0, 0.0, z])


class _FakePlant:
    """Scripted true state: CoM speed, base angular speed, sole tilt and height."""

    def __init__(self) -> None:
        self.speed, self.omega, self.sole_tilt, self.sole_z = 0.0, 0.0, 0.0, 0.0

    def true_q(self):
        return np.r_[0.0, 0.0, 0.8, 0.0, 0.0, 0.0, 1.0]

    def true_v(self):
        return np.r_[0.0, 0.0, 0.0, self.omega, 0.0, 0.0]

    def com_velocity(self):
        return np.array([self.speed, 0.0, 0.0])

    def sole_pose(self, frame):
        return _Pose(self.sole_tilt, self.sole_z)


class _FakeLoop:
    def __init__(self) -> None:
        self.plant, self.tick, self.dt = _FakePlant(), 0, 0.01


def _run(monitor, loop, seconds, **state):
    reason = ""
    for _ in range(round(seconds / loop.dt)):
        for k, v in state.items():
            setattr(loop.plant, k, v)
        loop.tick += 1
        reason = monitor() or reason
        if reason:
            break
    return reason


def test_rest_monitor_needs_the_whole_hold_after_the_push():
    loop = _FakeLoop()
    monitor = RestMonitor(loop, ["sole"], after=1.0, criteria=RestCriteria(hold=2.0))
    # at rest before the push ends does not count: the window starts at the push end
    assert _run(monitor, loop, 1.5) == ""
    # moving again at 1.5 s resets the window (slow tipping: 0.05 m/s is not rest)
    assert _run(monitor, loop, 0.5, speed=0.05) == ""
    assert not monitor.survived and monitor.rest_since is None
    assert _run(monitor, loop, 1.9, speed=0.0) == ""
    assert not monitor.survived
    assert "not at rest for 2 s by 3.90 s (at rest since 2.01 s)" in monitor.verdict()["judgement"]
    assert _run(monitor, loop, 0.2) == "at rest"
    assert monitor.survived and monitor.survived_at == pytest.approx(4.01)  # rest from 2.01 s
    assert monitor.verdict()["survived"] is True


def test_rest_monitor_feet_flat_and_falls():
    loop = _FakeLoop()
    monitor = RestMonitor(loop, ["sole"], after=0.0, criteria=RestCriteria(hold=0.5))
    # a sole tipped by 5 degrees is not rest, a spinning pelvis is not rest
    assert _run(monitor, loop, 1.0, sole_tilt=5.0) == ""
    assert _run(monitor, loop, 1.0, sole_tilt=0.0, omega=0.2) == ""
    assert not monitor.survived
    assert "tipped by 20 degrees" in _run(monitor, loop, 0.1, omega=0.0, sole_tilt=20.0)
    v = monitor.verdict()
    assert v["survived"] is False and v["judgement"].startswith("fell: sole sole tipped")
    lifted = RestMonitor(_FakeLoop(), ["sole"], after=0.0)
    assert "lifted by 6 cm" in _run(lifted, lifted.loop, 0.1, sole_z=0.06)
    with pytest.raises(ConfigurationError, match="rest criteria"):
        RestCriteria(hold=0.0)
    with pytest.raises(ConfigurationError, match="at least one sole"):
        RestMonitor(_FakeLoop(), [], after=0.0)


def test_envelope_episode_stops_once_at_rest():
    # no push: back at rest right after the (empty) push window, verdict after 0.3 s of rest
    row = run_episode(Episode(sweep="envelope", controller="baseline", impulse_ns=0.0,
                              duration=3.0, rest_hold=0.3).to_dict())
    assert row["error"] == "" and row["survived"] is True and row["fell"] is False
    assert row["duration_s"] == pytest.approx(1.4, abs=0.01)
    assert row["judgement"] == "at rest from 1.10 s for 0.3 s"


# ------------------------------------------------------------------ sweeps
TINY = [Episode(sweep="test", controller="hidyn-paper", impulse_ns=5.0, duration=0.15, seed=1),
        Episode(sweep="test", controller="weighted", direction_deg=90.0, impulse_ns=5.0,
                duration=0.15, seed=2)]


def test_episode_validation_messages():
    with pytest.raises(ConfigurationError, match="unknown controller 'tsid'"):
        Episode(controller="tsid")
    with pytest.raises(ConfigurationError, match="double-support"):
        Episode(controller="weighted", support="single")
    with pytest.raises(ConfigurationError, match="unknown sweep axes"):
        grid(speed=[1.0])
    assert len(grid(direction_deg=[0, 90], seed=[0, 1, 2])) == 6
    assert Episode(seed=1).id != Episode(seed=2).id == Episode(seed=2).id


def test_stepping_controllers_are_the_standing_ones_with_step_recovery():
    """A ``-step`` key is the same controller with the step-recovery supervisor; it runs the
    double-support push only, and ``--recovery step`` maps the envelope's controllers to their
    stepping variants (and refuses those that cannot step) before anything runs."""
    from hidyn.studies.cli import _stepping
    from hidyn.studies.sweep import STEPPING, controller_label, make_loop

    assert STEPPING["hidyn-lqr-octagon-step"] == "hidyn-lqr-octagon"
    assert "stepping" in controller_label("hidyn-dcm-box-step")
    with pytest.raises(ConfigurationError, match="double-support push only"):
        Episode(controller="hidyn-lqr-octagon-step", support="single")
    stepping = make_loop(Episode(controller="hidyn-lqr-octagon-step"))
    standing = make_loop(Episode(controller="hidyn-lqr-octagon"))
    assert stepping.recovery is not None and standing.recovery is None
    # the supervisor adds the stance sole's yaw friction and the swing foot's normal-force cap
    assert {t.name for t in standing.stack} == {t.name for t in stepping.stack} - {
        "yaw_friction", "normal_force_bound"}
    assert _stepping(("hidyn-lqr-octagon", "hidyn-dcm-box-step"), "double") == (
        "hidyn-lqr-octagon-step", "hidyn-dcm-box-step")
    with pytest.raises(ConfigurationError, match="baseline cannot step"):
        _stepping(("baseline",), "double")
    with pytest.raises(ConfigurationError, match="double-support push only"):
        _stepping(("hidyn-lqr-octagon",), "single")


def test_a_stepping_episode_is_the_push_scenario_with_recovery():
    """1.3 x B0 at 337.5 deg (real conditions, seed 0): the envelope's stepping episode takes
    the step the push scenario takes, judged the same; the standing controller falls."""
    from hidyn.experiments.registry import run_scenario
    from hidyn.experiments.scenarios.base import ScenarioOptions, make_loop
    from hidyn.experiments.scenarios.phases import capture_bound

    direction = 337.5
    impulse = round(1.3 * capture_bound(make_loop(ScenarioOptions(), "table2-balance"),
                                        direction), 6)
    row = run_episode(Episode(sweep="envelope", controller="hidyn-lqr-octagon-step",
                              direction_deg=direction, impulse_ns=impulse,
                              duration=6.0).to_dict())
    scenario = run_scenario("push", recovery="step", impulse=impulse,
                            direction=direction).metrics
    assert row["error"] == "" and row["survived"] is True, row["judgement"]
    assert row["judgement"] == scenario["judgement"]
    assert row["step_count"] == scenario["step_count"] == 1
    assert row["max_torque_jump_nm"] == pytest.approx(scenario["max_torque_jump_nm"], rel=1e-9)
    standing = run_episode(Episode(sweep="envelope", controller="hidyn-lqr-octagon",
                                   direction_deg=direction, impulse_ns=impulse,
                                   duration=6.0).to_dict())
    assert standing["survived"] is False and standing["step_count"] is None


def test_a_column_newer_than_the_stored_rows_is_kept(tmp_path):
    """Rows appended with a column the stored ones lack keep it (None in the older rows),
    and the stored rows keep theirs; read back from the file as written."""
    store = ResultStore(tmp_path / "results.parquet")
    store.append([{"episode_id": "a", "survived": True}])
    store.append([{"episode_id": "b", "survived": False, "step_count": 2}])
    rows = ResultStore(tmp_path / "results.parquet").rows()
    assert rows == [{"episode_id": "a", "survived": True, "step_count": None},
                    {"episode_id": "b", "survived": False, "step_count": 2}]


@pytest.fixture(scope="module")
def local_rows(tmp_path_factory):
    store = ResultStore(tmp_path_factory.mktemp("local") / "results.parquet")
    with LocalBackend(workers=2) as backend:
        rows = run_episodes(TINY, store, backend, progress=False)
    return store, rows


def test_local_pool_is_deterministic_and_resumes(local_rows):
    store, rows = local_rows
    assert [r["episode_id"] for r in rows] == [e.id for e in TINY]
    assert all(r["error"] == "" and r["fell"] is False for r in rows)
    # standing for 0.15 s is not surviving a push: the rest must hold 2 s after it
    assert all(r["survived"] is False and "not at rest" in r["judgement"] for r in rows)
    assert rows[0]["git_commit"] and rows[0]["version_pin"] and rows[0]["seed"] == 1
    assert rows[1]["controller_label"].startswith("weighted (")
    # the same episode in this process gives the same row
    assert compare_rows([run_episode(TINY[0].to_dict())], rows[:1]) == []
    # resuming runs nothing
    counting = ThresholdBackend(lambda e: 0.0)
    again = run_episodes(TINY, store, counting, progress=False)
    assert counting.ran == [] and compare_rows(again, rows) == []
    assert len(store.rows()) == 2


def test_ray_backend_gives_identical_results(local_rows, tmp_path):
    pytest.importorskip("ray", reason="Ray is not installed (pip install 'hidyn[ray]')")
    from hidyn.studies.sweep import RayBackend

    _, rows = local_rows
    store = ResultStore(tmp_path / "results.parquet")
    with RayBackend(workers=2) as backend:
        ray_rows = run_episodes(TINY, store, backend, progress=False)
    assert compare_rows(ray_rows, rows) == []


def test_missing_ray_names_the_extra(monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_ray(name, *args, **kwargs):
        if name == "ray":
            raise ImportError("no ray")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    from hidyn.studies.sweep import MissingExtraError, make_backend

    with pytest.raises(MissingExtraError, match=r"hidyn\[ray\]"):
        make_backend("ray")


def test_weighted_stack_is_two_weighted_levels():
    from hidyn.model.robots import load_robot
    from hidyn.studies.tsid_peer import tsid_like_stack, weighted_controller

    robot = load_robot("sarcos-lower-body")
    with pytest.warns(FutureWarning, match="tsid_like_stack is deprecated.*weighted_stack"):
        assert tsid_like_stack(robot).name == "weighted"
    ctrl = weighted_controller(robot)
    groups = ctrl.stack.priorities()
    assert len(groups) == 2
    assert {t.name for t in groups[1]} == {"com", "posture", "force_regularizer"}
    out = ctrl.step(robot.reference_q, np.zeros(robot.model.nv))
    assert out.mode == "ok" and np.isfinite(out.tau).all()
    fz = sum(w[2] for w in out.wrenches.values())
    assert fz == pytest.approx(robot.total_mass * 9.81, rel=0.05)


def test_cli_parses_the_contract(tmp_path, capsys):
    import argparse

    from hidyn.studies.cli import add_parser

    parser = argparse.ArgumentParser(prog="hidyn")
    add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["sweep", "envelope", "--controller", "hidyn-lqr-octagon",
                              "--controller", "hidyn-paper", "--support", "single",
                              "--directions", "8", "--backend", "ray", "--quick", "--out",
                              str(tmp_path)])
    assert (args.sweep_kind, args.controller, args.support, args.directions, args.backend,
            args.quick) == ("envelope", ["hidyn-lqr-octagon", "hidyn-paper"], "single", 8, "ray",
                            True)
    assert capsys.readouterr().err == ""
    # the names of the last release: mapped, with a message on stderr
    args = parser.parse_args(["sweep", "envelope", "--controller", "hidyn-lqr-diamond",
                              "--controller", "tsid-like", "--out", str(tmp_path)])
    assert args.controller == ["hidyn-lqr-octagon", "weighted"]
    err = capsys.readouterr().err
    assert "--controller hidyn-lqr-diamond is deprecated" in err
    assert "use --controller weighted" in err
    args = parser.parse_args(["sweep", "grid", "--controllers", "hidyn,baseline", "--out",
                              str(tmp_path)])
    assert args.controllers == ["hidyn-paper", "baseline"]
    assert "--controllers hidyn is deprecated" in capsys.readouterr().err
    assert parser.parse_args(["sweep", "grid", "--out", "x"]).controllers == ["hidyn-lqr-octagon"]
    with pytest.raises(SystemExit):
        parser.parse_args(["sweep", "grid", "--controllers", "hidyn-mpc", "--out", "x"])
    assert "unknown controller(s) hidyn-mpc" in capsys.readouterr().err
    args = parser.parse_args(["report", str(tmp_path)])
    assert args.studies_command == "report"
    from hidyn.studies.cli import run_command

    with pytest.raises(ConfigurationError, match="holds no envelope.json"):
        run_command(args)


def test_fig3_times_both_formulations_on_the_same_ticks(tmp_path):
    from hidyn.studies.fig3 import plot_fig3, run_fig3

    result = run_fig3(duration=0.05, repeats=2)
    n = result.t.size
    assert n == 50 and result.reduced_cpu.shape == result.full_cpu.shape == (n,)
    # the repeats ran: the second solve of a tick (warm caches) is faster than its first
    # somewhere in the 50 ticks, so the fastest differs from the first
    assert result.reduced_cpu_best is not None and result.full_cpu_best is not None
    assert result.reduced_cpu_best.shape == result.full_cpu_best.shape == (n,)
    assert (result.reduced_cpu_best < result.reduced_cpu).any()
    assert (result.full_cpu_best < result.full_cpu).any()
    assert (result.reduced_cpu > 0).all() and (result.full_cpu > 0).all()
    assert result.reduced_ok.all() and result.full_ok.all()
    # Eq. 12 keeps 25 more variables (the torques) on the 25-DoF Sarcos, as in Table I
    sizes = result.variables["2 contacts"]
    assert sizes["full"] - sizes["reduced"] == 25
    summary = result.summary()
    assert summary["single_support_s"] == [] and summary["cpu_ratio_full_over_reduced_max"] > 0
    assert summary["repeats"] == 2 and summary["best_cpu_ratio_full_over_reduced_max"] > 0
    assert plot_fig3(result, tmp_path / "fig3.png").stat().st_size > 0


def test_judge_log_needs_the_hold_after_the_push():
    from types import SimpleNamespace

    from hidyn.studies.sweep import judge_log

    t = np.arange(0.0, 8.0, 0.01)
    speed = np.where((t > 5.0) & (t < 5.6), 0.3, 0.001)
    log = SimpleNamespace(t=list(t), com_vel=[np.array([s, 0.0, 0.0]) for s in speed])
    loop = SimpleNamespace(log=log, dt=0.01)
    ok = judge_log(loop, after=5.1, hold=2.0)
    assert ok["survived"] and ok["rest_since_s"] == pytest.approx(5.6)
    assert not judge_log(loop, after=5.1, hold=2.5)["survived"]  # 2.4 s of rest only
    assert not judge_log(loop, after=6.5, hold=2.0)["survived"]  # the push ended too late
