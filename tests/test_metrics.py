"""Tests of hidyn.experiments.metrics (fall, margins, smoothness, health), the push points by
role (hidyn.model.robots.Robot.push_points, hidyn.experiments.scenarios.push_body), the fall and
push marks of the figures and the ``hidyn run`` summary."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from hidyn.cli import main
from hidyn.errors import ConfigurationError
from hidyn.experiments import plots
from hidyn.experiments.loop import TickLog
from hidyn.experiments.metrics import (
    EDGE_TOLERANCE,
    compute_metrics,
    detect_fall,
    run_health,
    sole_margin,
    switch_torque_jump,
    torque_jump_floor,
    torque_saturation,
)
from hidyn.experiments.plots import RunData
from hidyn.experiments.scenarios import PUSH_POINTS, push_body
from hidyn.model import load_robot
from hidyn.model.contact_surface import ContactSurface
from hidyn.sim import GroundConfig, Plant, PlantConfig

ALEXANDER_JSON = Path(__file__).resolve().parents[1] / "examples" / "robots" / "alexander.json"
DT = 0.001


def _fake_loop(n: int, com: np.ndarray, tau: np.ndarray, limits: np.ndarray,
               step_time: float = 4e-4, modes: list[str] | None = None) -> SimpleNamespace:
    """A finished loop as compute_metrics reads it (log, robot, plant), without simulating."""
    log = TickLog(("left_foot",), len(limits), capacity=n)
    for k in range(n):
        row = log.next_row()
        values = {"t": k * DT, "com": com[k], "com_des": com[0], "com_est": com[k],
                  "com_vel": np.zeros(3), "momentum": np.zeros(6), "base_height": 0.9,
                  "tau_des": tau[k], "tau_applied": tau[k], "push_force": np.zeros(3),
                  "step_time": step_time, "step_cpu_time": step_time, "qp_solves": 1}
        for key, value in values.items():
            log.array(key)[row] = value
        log.array("cop_pred")[row, 0] = 0.0
        log.array("cop_meas")[row, 0] = 0.0
        log.array("cop_true")[row, 0] = (0.125 + 3e-5, 0.0)  # on the toe edge
        log.mark_cop(0)
        log.array("active")[row, 0] = True
        log.array("mode")[row] = log.mode_code((modes or ["ok"] * n)[k])
    robot = SimpleNamespace(
        contacts=(SimpleNamespace(name="left_foot", length=0.25, width=0.09),),
        torque_limits=limits, actuated_joint_names=tuple(f"j{i}" for i in range(len(limits))))
    plant = SimpleNamespace(foot_slip=lambda: {"left_sole": 0.0}, warnings=list)
    return SimpleNamespace(log=log, robot=robot, plant=plant, dt=DT, wall_time=1.0)


class _FallProbe:
    """The parts of a closed loop :func:`detect_fall` reads: the logged pelvis heights, the
    true pelvis orientation, the tick count and the controller's modes."""

    def __init__(self, heights, tilt_deg: float = 0.0, damping_ticks: int = 0) -> None:
        self._heights = np.asarray(heights, dtype=float)
        half = np.radians(tilt_deg) / 2  # about x: quaternion (x, y, z, w) = (sin, 0, 0, cos)
        q = np.zeros(7)
        q[3:7] = [np.sin(half), 0.0, 0.0, np.cos(half)]
        self.plant = SimpleNamespace(true_q=lambda: q)
        self.tick = 10 * len(self._heights)  # the tilt is checked every 10th tick
        self._damping = damping_ticks
        self.log = SimpleNamespace(n=len(self._heights), array=lambda name: self._heights,
                                   ends_with_mode=self._ends_with_mode)

    def _ends_with_mode(self, mode: str, ticks: int) -> bool:
        return mode == "damping" and self._damping >= ticks


def test_fall_detection_reads_the_pelvis_height_tilt_and_fallback() -> None:
    """The documented rule, case by case: below 70 % of the initial pelvis height, a tilt over
    45 degrees, 50 ticks in the damping fallback."""
    assert detect_fall(_FallProbe([0.9, 0.9])) == ""
    assert detect_fall(_FallProbe([0.9, 0.64])) == ""  # 71 %
    assert "pelvis height" in detect_fall(_FallProbe([0.9, 0.62]))  # 69 %
    assert detect_fall(_FallProbe([0.9, 0.9], tilt_deg=40.0)) == ""
    assert "tilted by 50 degrees" in detect_fall(_FallProbe([0.9, 0.9], tilt_deg=50.0))
    assert detect_fall(_FallProbe([0.9, 0.9], damping_ticks=49)) == ""
    assert "damping" in detect_fall(_FallProbe([0.9, 0.9], damping_ticks=50))


def test_a_fall_before_the_push_reports_its_deviation_time_and_no_switch_jump() -> None:
    n = 500  # fell at 0.5 s, the push was planned at 1.0-1.1 s and the switch at 1.2 s
    com = np.zeros((n, 3))
    com[:, 0] = np.linspace(0.0, 0.05, n)
    loop = _fake_loop(n, com, np.zeros((n, 2)), np.array([10.0, 10.0]))
    m = compute_metrics(loop, True, "pelvis tilted", disturbance_end=1.1, switch_times=(1.2,))
    assert m["fell"] and m["status"] == "fell"
    assert m["fall_time_s"] == pytest.approx(0.5)
    assert m["max_com_deviation_m"] == pytest.approx(0.05)  # not 0.0
    assert m["max_torque_jump_nm"] is None  # the switch was never reached: not measured
    assert m["min_true_cop_margin_m"] == 0.0  # 0.03 mm outside the sole is the foot on its edge
    assert m["min_measured_cop_margin_m"] is None  # no F/T normal force logged here


def test_torque_steps_saturation_and_deadlines_make_a_standing_run_degraded() -> None:
    n = 200
    tau = np.zeros((n, 2))
    tau[1::2, 0] = 3.0  # chatter: 3 N m every tick on joint 0
    tau[100:, 1] = 10.0  # joint 1 on its limit from t = 0.1 s
    loop = _fake_loop(n, np.zeros((n, 3)), tau, np.array([10.0, 10.0]), step_time=2e-3)
    m = compute_metrics(loop, False, "")
    assert m["torque_step_nm"]["median"] == pytest.approx(3.0)
    assert m["torque_step_nm"]["max"] == pytest.approx(10.0)
    assert m["torque_saturation"]["joints"] == {"j1": {"first_s": pytest.approx(0.1),
                                                       "fraction": pytest.approx(0.5)}}
    assert m["status"] == "degraded"
    assert any("100 % of ticks over the 1 ms deadline" in h for h in m["health"])
    assert any("1 joint(s) on their torque limits from t = 0.10 s (j1)" in h for h in m["health"])


def test_a_clean_run_is_ok() -> None:
    n = 100
    loop = _fake_loop(n, np.zeros((n, 3)), np.ones((n, 2)), np.array([10.0, 10.0]))
    m = compute_metrics(loop, False, "")
    assert m["health"] == [] and m["status"] == "ok"
    assert run_health({**m, "controller_modes": {"ok": 90, "damping": 10}}) == [
        "controller modes damping x10"]


def test_measured_cop_margin_grants_the_ft_noise_and_no_more() -> None:
    """A CoP read 10 mm beyond the toe edge: within the noise of a foot carrying 30 N, a real
    exit under 400 N; 1 mm beyond under 400 N is noise too. The loop's log and the sensors'
    noise get there (compute_metrics)."""
    from hidyn.experiments.metrics import NOISE_SIGMAS, measured_sole_margins
    from hidyn.sim import SensorConfig

    force_std, torque_std = 2.0, 0.1
    cop = np.array([[0.135, 0.0], [0.135, 0.0], [0.126, 0.0], [np.nan, np.nan], [0.0, 0.0]])
    fz = np.array([30.0, 400.0, 400.0, np.nan, 400.0])
    got = measured_sole_margins(cop, fz, 0.25, 0.09, force_std, torque_std)
    std = np.sqrt(torque_std**2 + (cop[:3, 0] * force_std) ** 2) / fz[:3]
    np.testing.assert_allclose(got[:3], [-0.01, -0.01, -0.001] + NOISE_SIGMAS * std, rtol=1e-12)
    assert got[0] > 0.0 > got[1] and got[2] > 0.0 and got.shape == (4,)
    assert got[3] == pytest.approx(0.045 + NOISE_SIGMAS * torque_std / 400.0)  # the side edge
    # noise-free readings: the plain margin, 0 within the edge tolerance
    assert measured_sole_margins(cop[:1] - [0.01 - 0.5 * EDGE_TOLERANCE, 0.0], fz[:1], 0.25,
                                 0.09, 0.0, 0.0).tolist() == [0.0]

    n = 100
    loop = _fake_loop(n, np.zeros((n, 3)), np.ones((n, 2)), np.array([10.0, 10.0]))
    loop.sensors = SimpleNamespace(inner=SimpleNamespace(config=SensorConfig()))
    loop.log.array("cop_meas")[:n, 0] = (0.135, 0.0)
    loop.log.array("cop_meas_fz")[:n, 0] = 30.0
    assert compute_metrics(loop, False, "")["min_measured_cop_margin_m"] == pytest.approx(got[0])
    loop.log.array("cop_meas_fz")[:n, 0] = 400.0
    assert compute_metrics(loop, False, "")["min_measured_cop_margin_m"] == pytest.approx(got[1])


def test_sole_margin_edge_tolerance() -> None:
    assert sole_margin(np.array([0.0, 0.0]), 0.2, 0.1) == pytest.approx(0.05)
    assert sole_margin(np.array([0.1 + 0.5 * EDGE_TOLERANCE, 0.0]), 0.2, 0.1) == 0.0
    assert sole_margin(np.array([0.1 + 2 * EDGE_TOLERANCE, 0.0]), 0.2, 0.1) < 0.0
    assert str(sole_margin(np.array([0.1 + 1e-5, 0.0]), 0.2, 0.1)) == "0.0"  # never "-0.0"


def test_torque_saturation_of_no_ticks() -> None:
    assert torque_saturation(np.zeros((0, 2)), np.zeros(0), np.ones(2), ("a", "b")) == {
        "fraction": 0.0, "joints": {}}


# --------------------------------------------------------------------------- push points


EXPECTED_POINTS = {
    "sarcos-lower-body": {"pelvis": "pelvis", "left_hip": "left_thigh", "left_knee": "left_shank",
                          "right_hip": "right_thigh", "right_knee": "right_shank"},
    "talos-legs": {"pelvis": "base_link", "left_hip": "leg_left_3_link",
                   "left_knee": "leg_left_4_link", "right_hip": "leg_right_3_link",
                   "right_knee": "leg_right_4_link"},
    "g1": {"pelvis": "pelvis", "left_hip": "left_hip_yaw_link", "left_knee": "left_knee_link",
           "right_hip": "right_hip_yaw_link", "right_knee": "right_knee_link"},
    str(ALEXANDER_JSON): {"pelvis": "PELVIS_LINK", "left_hip": "LEFT_THIGH",
                          "left_knee": "LEFT_SHIN", "right_hip": "RIGHT_THIGH",
                          "right_knee": "RIGHT_SHIN"},
}


@pytest.mark.parametrize("name", sorted(EXPECTED_POINTS))
def test_push_points_by_role_whatever_the_naming(name: str) -> None:
    robot = load_robot(name)
    assert robot.push_points() == EXPECTED_POINTS[name]
    loop = SimpleNamespace(robot=robot, plant=Plant.from_robot(robot))
    for point in PUSH_POINTS:
        assert push_body(loop, point) == EXPECTED_POINTS[name][point]


def test_push_point_rejects_world_scene_bodies_and_unknown_names() -> None:
    robot = load_robot("sarcos-lower-body")
    plant = Plant.from_robot(robot, PlantConfig(ground=GroundConfig(platform=True)))
    loop = SimpleNamespace(robot=robot, plant=plant)
    assert push_body(loop, "left_foot") == "left_foot"  # any body of the robot
    for bad in ("world", "platform", "left_elbow"):
        with pytest.raises(ConfigurationError, match=rf"unknown push point '{bad}' on "
                           r"sarcos-lower-body \(not a body of the robot\); use pelvis, "
                           r"left_hip, .*'left_shank'"):
            push_body(loop, bad)


def test_bad_point_writes_nothing(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "run"
    code = main(["run", "push", "--point", "world", "--duration", "0.05", "--out", str(out)])
    assert code != 0
    assert "unknown push point 'world'" in capsys.readouterr().err
    assert not out.exists()


def test_run_summary_names_the_robot_and_reports_smoothness(tmp_path: Path,
                                                            capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "run"
    code = main(["run", "push", "--robot", str(ALEXANDER_JSON), "--duration", "0.3",
                 "--balance", "paper", "--no-plots", "--out", str(out)])
    assert code == 0
    text = capsys.readouterr().out
    assert text.startswith("push on alexander with hidyn (--balance paper: the paper's momentum "
                           "PD, Eq. 17) under real conditions: stood")
    assert "torque_step_nm           median" in text
    m = json.loads((out / "metrics.json").read_text())
    assert m["robot"] == "alexander" and m["robot_source"] == str(ALEXANDER_JSON)
    assert set(m["torque_step_nm"]) == {"median", "p99", "max"}
    assert m["status"] in ("ok", "degraded") and isinstance(m["health"], list)
    if m["status"] == "degraded":  # e.g. deadline misses on a loaded machine: said, not hidden
        assert "degraded: " in text.splitlines()[0]


# --------------------------------------------------------------------------- figures


def _run_data(push: bool, fell: bool) -> RunData:
    t = np.arange(0.0, 2.0, DT)
    n = len(t)
    force = np.zeros((n, 3))
    if push:
        force[(t >= 1.0) & (t < 1.1), 0] = 50.0  # 5 N s
    arrays = {"t": t, "com": np.zeros((n, 3)), "com_des": np.zeros((n, 3)),
              "push_force": force, "step_time": np.full(n, 4e-4)}
    metrics = {"impulse_ns": 8.0, "fell": fell, "fall_reason": "pelvis tilted by 50 degrees",
               "fall_time_s": 2.0 if fell else None}
    return RunData("single-support", arrays, {"push": (1.0, 1.1)}, (),
                   (ContactSurface("left_foot", "", 0.2, 0.1),), metrics)


def test_fig7_only_with_an_applied_push_titled_with_its_impulse() -> None:
    assert not plots.is_push(_run_data(push=False, fell=True))  # planned, never applied
    run = _run_data(push=True, fell=True)
    assert plots.is_push(run)
    assert plots.applied_impulse(run) == pytest.approx(5.0)
    title = plots.fig7_push_force_com(run).texts[0].get_text()
    assert "applied impulse 5.0 N s of the planned 8.0 N s, fell at 2.00 s" in title


def test_figures_mark_the_fall() -> None:
    fig = plots.solve_time(_run_data(push=False, fell=True))
    labels = [line.get_label() for line in fig.axes[0].lines]
    assert "fell at 2.00 s (pelvis tilted by 50 degrees)" in labels
    fig = plots.solve_time(_run_data(push=False, fell=False))
    assert not any(str(line.get_label()).startswith("fell") for line in fig.axes[0].lines)


def test_events_after_the_fall_are_not_drawn() -> None:
    run = _run_data(push=False, fell=True)
    run.metrics["fall_time_s"] = 0.5
    run.arrays = {k: v[:500] for k, v in run.arrays.items()}  # fell at 0.5 s, push at 1.0 s
    labels = [str(h.get_label()) for h in plots.solve_time(run).axes[0].get_children()]
    assert not any(label == "push" for label in labels)
    assert any(label.startswith("fell at 0.50 s") for label in labels)


@pytest.mark.parametrize(("name", "expected"), [
    ("talos-legs", ("leg_left_3_joint", "leg_left_4_joint", "leg_left_5_joint", "leg_left_6_joint")),
    ("g1", ("left_hip_pitch_joint", "left_knee_joint", "left_ankle_pitch_joint",
            "left_ankle_roll_joint")),
    (str(ALEXANDER_JSON), ("LEFT_HIP_Y", "LEFT_KNEE_Y", "LEFT_ANKLE_Y", "LEFT_ANKLE_X")),
])
def test_leg_joints_by_role(name: str, expected: tuple[str, ...]) -> None:
    roles = load_robot(name).leg_joints("left")
    assert tuple(roles[r] for r in ("hip_pitch", "knee", "ankle_pitch", "ankle_roll")) == expected


def test_the_switch_torque_jump_is_the_change_of_the_five_tick_means() -> None:
    """A command that steps by 3 N m on one joint at the switch and drifts on another: the
    jump is the largest change of the means over the 5 ticks either side (noise of single
    ticks averaged out); too short a log on either side gives None."""
    t = np.arange(20) * 1e-3
    tau = np.zeros((20, 2))
    tau[10:, 0] = 3.0
    tau[:, 1] = 0.1 * np.arange(20)  # 0.5 N m between the two windows' means
    assert switch_torque_jump(tau, t, 0.010) == pytest.approx(3.0)
    tau[9, 0] = 5.0  # one tick before the switch moves its window's mean by 1 N m
    assert switch_torque_jump(tau, t, 0.010) == pytest.approx(2.0)
    assert switch_torque_jump(tau, t, 0.003) is None
    assert switch_torque_jump(tau, t, 0.017) is None


def test_the_torque_jump_floor_leaves_the_switches_out() -> None:
    """Noise of 1 N m on every tick of three joints and a 50 N m step at a switch: the floor
    is the noise's (the largest of three differences of 5-tick means, about 0.9 N m), not
    the step's; too short a log has none."""
    rng = np.random.default_rng(3)
    t = np.arange(2000) * 1e-3
    tau = rng.normal(0.0, 1.0, (2000, 3))
    tau[1000:, 1] += 50.0
    floor = torque_jump_floor(tau, t, (1.0,))
    assert 0.4 < floor < 1.2
    assert switch_torque_jump(tau, t, 1.0) > 45.0
    assert torque_jump_floor(tau[:10], t[:10]) is None
