"""Short versions of the paper's experiments under real conditions: the physical outcome.

Each test runs a scenario of :mod:`hidyn.experiments.scenarios` (one module per family,
listed in :mod:`hidyn.experiments.registry`) for
a few simulated seconds and asserts what the paper reports: the robot stands, the CoPs
the controller's foot F/T readings give stay inside the soles (beyond them by no more than the
sensors' noise explains) and so do the true ones (the simulator's contact forces), the feet do
not slip, MuJoCo does not warn; plus the scenario's own number (tracking RMSE, torque jump at a contact switch, the
baseline falling where the hierarchy stands). ``-m slow`` adds the push claim over seeds and
directions.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from hidyn.experiments.registry import get_scenario, run_scenario
from hidyn.experiments.scenarios import ScenarioOptions


def assert_stood(m: dict, slip: float = 0.01) -> None:
    assert not m["fell"], m["fall_reason"]
    assert m["mujoco_warnings"] == []
    # the CoPs of the F/T readings the controller gets: inside the soles but for noise (each
    # tick granted 5 standard deviations of the reading's CoP noise; metrics.NOISE_SIGMAS)
    measured = m["min_measured_cop_margin_m"]
    assert measured is not None and measured >= 0.0, measured
    # the true CoP (simulator contact forces) cannot leave the sole: 0 means on an edge, and
    # MuJoCo puts edge contact points up to ~0.5 mm outside the box; below -1 mm is a bug
    true = m["min_true_cop_margin_m"]
    assert true is not None and true > -1e-3, true
    assert m["max_foot_slip_m"] < slip, m["max_foot_slip_m"]


def test_push_stands_and_estimator_velocity_error_is_bounded():
    errors = []

    def watch(loop, t):
        if loop.tick == 0:
            return
        q_est, v_est = loop.controller.state.q, loop.controller.state.v
        q, v = loop.plant.true_q(), loop.plant.true_v()
        R_est = pin.Quaternion(q_est[6], q_est[3], q_est[4], q_est[5]).toRotationMatrix()
        R = pin.Quaternion(q[6], q[3], q[4], q[5]).toRotationMatrix()
        errors.append(np.linalg.norm(R_est @ v_est[:3] - R @ v[:3]))

    from hidyn.experiments.scenarios import push as sc  # the module whose make_loop runs

    opts = ScenarioOptions(duration=2.5, balance="paper")
    real_make_loop = sc.make_loop

    def make_loop(o, stack, **kw):
        loop = real_make_loop(o, stack, **kw)
        loop.on_tick.append(watch)
        return loop

    sc.make_loop = make_loop
    try:
        m = run_scenario("push", opts).metrics
    finally:
        sc.make_loop = real_make_loop
    assert_stood(m)
    assert m["recovery_time_s"] is not None
    # IMU integration drifts; over 2.5 s with an 8 N s push it stays within 0.1 m/s
    assert max(errors) < 0.1, max(errors)


def test_push_is_judged_by_the_rest_rule():
    """``hidyn run push`` survives only if the robot comes back to rest for 2 s after the push
    (the envelope's rule), not if it has merely not fallen when the run ends."""
    m = run_scenario("push", balance="paper").metrics  # 8 N s forward, the default 6 s
    assert_stood(m)
    assert m["survived"], m["judgement"]
    assert 1.1 <= m["rest_since_s"] <= 3.0
    # no 2 s of rest after 1.1 s fit in
    short = run_scenario("push", duration=2.0, balance="paper").metrics
    assert not short["fell"] and not short["survived"] and short["status"] == "not at rest"


@pytest.mark.parametrize("seed", [0, 1])
def test_baseline_falls_where_hidyn_stands(seed):
    """12 N s forward at the pelvis (Sect. IV-B: the baseline [8] fell, the hierarchy did not),
    for more than one noise seed; other directions: the slow test below."""
    hidyn = run_scenario("push", impulse=12.0, direction=0.0, duration=2.5, seed=seed,
                         balance="paper").metrics
    baseline = run_scenario("push", controller="baseline", impulse=12.0, direction=0.0,
                            duration=2.5, seed=seed).metrics
    assert_stood(hidyn)
    assert baseline["fell"], baseline


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("direction", [-30.0, 0.0, 30.0])
def test_12ns_push_by_direction_and_seed(seed, direction):
    """The README's claim in full: at 12 N s hidyn stands (does not fall, CoP in the soles) at 0
    and +-30 deg for every seed; the baseline falls forward for every seed (at +-30 deg it is at
    its threshold: it fell for seed 2 only, which is not asserted). At +-30 deg a foot of hidyn's
    slides by 2.1-2.2 cm (measured), so the 1 cm slip bound of the other tests is not asserted."""
    hidyn = run_scenario("push", impulse=12.0, direction=direction, duration=2.5, seed=seed,
                         balance="paper").metrics
    assert_stood(hidyn, slip=float("inf"))
    if direction == 0.0:
        baseline = run_scenario("push", controller="baseline", impulse=12.0, direction=direction,
                                duration=2.5, seed=seed).metrics
        assert baseline["fell"], baseline


def test_constant_push():
    m = run_scenario("constant-push", duration=3.5, balance="paper").metrics
    assert_stood(m)


@pytest.mark.parametrize("variant, rmse_paper", [("0.3hz", 0.0058), ("0.25hz", 0.0094)])
def test_track_meets_paper_rmse(variant, rmse_paper):
    # one period after the 1 s ramp: 1 s standing + 1 s ramp + 1/f
    freq = {"0.3hz": 0.3, "0.25hz": 0.25}[variant]
    m = run_scenario("track", variant=variant, duration=2.0 + 1.0 / freq).metrics
    assert_stood(m)
    assert m["com_rmse_m"] <= rmse_paper, m["com_rmse_m"]


def test_block():
    m = run_scenario("block", duration=3.0, balance="paper").metrics
    assert_stood(m)
    assert all(m["feet_in_contact_end"].values())


def test_platform():
    """Through the x and y phases (the y phase unloaded a foot): told the platform's motion, the
    robot holds its CoM still in the world and the feet stay put on the platform. Measured
    (5 s) 1.9 mm; the full 10 s run: the slow test below."""
    m = run_scenario("platform", duration=5.0, balance="paper").metrics
    assert_stood(m)
    assert m["platform_variant"] == "told"
    assert m["max_foot_slip_m"] < 0.005, m["max_foot_slip_m"]


def test_platform_blind_variants_pick_their_feedback():
    """``blind`` and ``told`` run their designed feedback under the default ``balance``,
    another law given is kept, ``blind-pd`` and ``compliant`` are the paper's PD."""
    from hidyn.experiments.scenarios.moving_ground import (
        BLIND_BALANCE,
        TOLD_BALANCE,
        _platform_balance,
    )

    assert BLIND_BALANCE != "paper"
    assert _platform_balance(ScenarioOptions(variant="blind")).balance == BLIND_BALANCE
    assert _platform_balance(ScenarioOptions(variant="blind", balance="paper")).balance == "paper"
    for variant in ("blind-pd", "compliant"):
        for balance in ("paper", "lqr", "dcm"):
            opts = ScenarioOptions(variant=variant, balance=balance)
            assert _platform_balance(opts).balance == "paper", (variant, balance)
    assert _platform_balance(ScenarioOptions()).balance == TOLD_BALANCE
    assert _platform_balance(ScenarioOptions(balance="paper")).balance == "paper"
    assert _platform_balance(ScenarioOptions(balance="dcm")).balance == "dcm"


def test_platform_full_run_slip_blind():
    """Blind (nothing told, the designed feedback), the whole run, one seed: slip < 5 mm; the
    paper's PD (``blind-pd``) slid 63.9 mm (seed 0), 53 mm of it in the last phase."""
    m = run_scenario("platform", variant="blind").metrics
    assert_stood(m)
    assert m["platform_balance"] == "dcm"
    assert m["max_foot_slip_m"] < 0.005, m["max_foot_slip_m"]


@pytest.mark.slow
@pytest.mark.parametrize("variant,seed", [(v, s) for v in ("told", "blind", "compliant")
                                          for s in (0, 1, 2)])
def test_platform_full_run_slip(variant, seed):
    """The whole platform run (x, y, yaw, all three) as ``hidyn run platform --variant V``
    runs it: slip < 5 mm in every variant and seed. Measured (seeds 0/1/2) told 3.66/3.68/3.66
    mm, compliant 4.65/4.66/4.62 mm, blind 1.47/1.50/1.47 mm; blind-pd (the paper's PD)
    63.9/61.4 mm and fell at 9.46 s (seed 2)."""
    m = run_scenario("platform", variant=variant, seed=seed).metrics
    assert_stood(m)
    assert m["max_foot_slip_m"] < 0.005, m["max_foot_slip_m"]


def test_board_sagittal():
    m = run_scenario("board", variant="sagittal", duration=4.0, balance="paper").metrics
    assert_stood(m)
    assert m["max_sole_tilt_from_board_deg"] < 2.0


def test_single_support_switch_and_push():
    m = run_scenario("single-support", balance="paper").metrics
    assert not m["fell"], m["fall_reason"]
    assert m["mujoco_warnings"] == []
    assert m["recovery_time_s"] is not None
    # the paper's point (Sect. IV-D): unloading the foot before the contact is removed keeps the
    # torques continuous at the switch; the baseline cannot unload it and jumps. The normal
    # force is capped down to 0, the contact rows fade into the swing task and the CoM target's
    # velocity is the stance sole's, and the estimator's filters take the sensor noise off the
    # command: measured (real conditions, seeds 0/1/2) 0.28/0.52/0.85 N m, was 8.6/7.8/4.8.
    assert m["max_torque_jump_nm"] < 1.0, m["max_torque_jump_nm"]
    baseline = run_scenario("single-support", controller="baseline").metrics
    assert m["max_torque_jump_nm"] < 0.5 * baseline["max_torque_jump_nm"], (
        m["max_torque_jump_nm"], baseline["max_torque_jump_nm"])


def test_stepping():
    """Table I motion under real conditions: double -> single -> double support, 10 cm step."""
    m = run_scenario("stepping").metrics
    assert not m["fell"], m["fall_reason"]
    assert m["touchdown_s"] is not None
    assert m["swing_foot_in_contact_end"]
    assert m["mujoco_warnings"] == []
    assert abs(m["step_length_m"] - 0.10) < 0.02, m["step_length_m"]
    assert m["max_foot_slip_m"] < 0.01, m["max_foot_slip_m"]
    # both switches ramped (normal-force cap down before lift-off, swing errors blended out
    # and the cap let up after touch-down): measured seeds 0/1/2, lift-off 1.17/1.45/2.28,
    # touch-down 0.68/0.66/0.88 N m, was 1.29 and 7.53 (seed 0). The 5-tick means move by
    # 0.9-1.9 N m (median) at times without a switch under real conditions: lift-off is at
    # that floor, touch-down is held to 1.5 N m, the max of both to 3
    assert m["torque_jump_touchdown_nm"] < 1.5, m["torque_jump_touchdown_nm"]
    assert m["max_torque_jump_nm"] < 3.0, m["max_torque_jump_nm"]


@pytest.mark.parametrize("formulation", ["reduced", "full"])
def test_stepping_ideal_conditions(formulation):
    m = run_scenario("stepping", conditions="ideal", formulation=formulation).metrics
    assert not m["fell"], m["fall_reason"]
    assert m["mujoco_warnings"] == []
    assert m["swing_normal_force_at_liftoff_n"] < 15.0
    assert m["touchdown_s"] is not None and m["swing_foot_in_contact_end"]
    # without sensor noise both switches are continuous: measured (reduced) lift-off 0.33,
    # touch-down 0.45 N m, was 0.59 and 8.63 (the contact rows replaced a swing PD that still
    # pulled the foot down, and the landed foot took its share of the load in one tick)
    assert m["max_torque_jump_nm"] < 1.0, m["max_torque_jump_nm"]
    assert abs(m["step_length_m"] - 0.10) < 0.02, m["step_length_m"]
    assert m["max_foot_slip_m"] < 0.01, m["max_foot_slip_m"]


@pytest.mark.parametrize("name, duration, stance", [
    ("block", 2.0, None),  # the push comes at 0.5 s
    ("platform", 2.0, None),  # the platform moves from 1 s
    ("board", 2.0, None),  # the board tilts from 1 s
    ("single-support", 3.5, ("left_foot",)),  # the right contact is removed at 3 s
    ("stepping", 2.5, ("left_foot",)),  # the right foot lifts at ~1.6 s
])
def test_baseline_runs_every_scenario_and_stands(name, duration, stance):
    """The baseline through each scenario's disturbance or contact switch: it stands, its CoP
    stays in the soles, its commands are finite and it followed the scenario's contact plan."""
    result = run_scenario(name, controller="baseline", duration=duration)
    m = result.metrics
    assert get_scenario(name).name == name
    assert m["duration_s"] == pytest.approx(duration, abs=2e-3)
    # in single support the baseline's stance foot creeps (17-19 mm measured, README table):
    # 3 cm tells creeping from a foot that slides away
    assert_stood(m, slip=0.03)
    tau = result.loop.log.arrays()["tau_des"]
    assert np.isfinite(tau).all()
    assert set(result.loop.log.mode) <= {"ok", "degraded"}, set(result.loop.log.mode)
    if stance is not None:
        assert result.loop.controller.active_contacts == stance


def test_faults_option_injects_and_reports_them():
    m = run_scenario("push", faults="dropout-nan,imu-bias,ft-spike", duration=2.5,
                     balance="paper").metrics
    assert not m["fell"], m["fall_reason"]
    assert len(m["faults"]) == 3 and any("nan" in f for f in m["faults"])


def test_unknown_fault_is_a_clear_error():
    from hidyn.errors import ConfigurationError

    with pytest.raises(ConfigurationError, match="unknown faults .*'wobble'.*dropout"):
        run_scenario("push", faults="wobble", duration=0.1)


@pytest.mark.parametrize("name", ["push", "block", "platform", "board", "single-support", "stepping"])
def test_video_option_records_every_scenario(name):
    """``--video`` (record_video) films every scenario, also those whose loop has its own ground,
    robot or posture (block, platform, board, stepping ignored it)."""
    from hidyn.experiments.video import recorder_of

    result = run_scenario(name, record_video=True, duration=0.2)
    recorder = recorder_of(result.loop)
    assert recorder is not None, f"{name} ran without a video recorder"
    assert len(recorder) == pytest.approx(0.2 * recorder.fps, abs=2)


def test_metrics_report_the_formulation_the_controller_solved():
    """metrics.json says which formulation ran; the baseline refuses one it cannot solve
    (it used to run, and the metrics said "full")."""
    from hidyn.errors import ConfigurationError

    with pytest.raises(ConfigurationError, match="formulation must be 'reduced', got 'full'"):
        run_scenario("push", controller="baseline", formulation="full", duration=0.05)
    full = run_scenario("push", formulation="full", duration=0.05)
    assert full.metrics["formulation"] == full.loop.controller.formulation == "full"
    baseline = run_scenario("push", controller="baseline", duration=0.05)
    assert baseline.metrics["formulation"] == "reduced"


def test_task_integrals_use_the_loop_control_period():
    """The CoM/momentum integral advances by the loop's control period, not a 1 ms default."""
    from hidyn.experiments.scenarios import make_loop
    from hidyn.sim import PlantConfig

    loop = make_loop(ScenarioOptions(conditions="ideal", balance="paper"), "table2-balance",
                     plant_config=PlantConfig(control_dt=0.0005))
    integrals = [t.integral for t in loop.stack if getattr(t, "integral", None) is not None]
    assert integrals and all(i.dt == loop.dt == 0.0005 for i in integrals)
