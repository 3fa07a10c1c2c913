"""The ``balance`` option of the scenarios (the designed momentum feedback in ``hidyn run``):
in closed loop, pushes the designed feedbacks survive and the paper's PD does not; the
single-support sweep with the LQR feedback."""

from __future__ import annotations

import pytest

from hidyn.controller.balance import DesignedMomentumTask
from hidyn.errors import ConfigurationError
from hidyn.experiments.registry import run_scenario
from hidyn.experiments.scenarios import ScenarioOptions
from hidyn.experiments.scenarios.base import make_loop
from hidyn.experiments.scenarios.phases import scenario_loop
from hidyn.tasks import MomentumTask


def test_scenario_balance_option():
    assert ScenarioOptions(balance="paper").stack_options() is None  # the stacks' defaults
    loop = make_loop(ScenarioOptions(balance="paper"), "table2-balance")
    assert type(loop.stack.task("momentum")) is MomentumTask
    # the default: the designed LQR with the octagon region, as hidyn run's and the sweeps'
    assert (ScenarioOptions().balance, ScenarioOptions().cop_region) == ("lqr", "octagon")
    for opts in (ScenarioOptions(), ScenarioOptions(balance="dcm", cop_region="box")):
        for loop in (make_loop(opts, "table2-balance"),
                     scenario_loop(opts, "table4-single-support", robot="sarcos-lower-body")):
            task = loop.stack.task("momentum")
            assert isinstance(task, DesignedMomentumTask)
            assert (task.design.law, task.design.cop_region) == (opts.balance, opts.cop_region)
    with pytest.raises(ConfigurationError, match="unknown balance law 'mpc'"):
        ScenarioOptions(balance="mpc")
    with pytest.raises(ConfigurationError, match="unknown CoP region 'disc'"):
        ScenarioOptions(cop_region="disc")


def test_the_names_of_the_last_release_are_mapped_with_a_warning():
    """"pd" and "diamond" (the names before) still run the paper's PD and the octagon, for one
    release, with a FutureWarning naming the new name."""
    from hidyn.controller.balance import BalanceDesign
    from hidyn.controller.paper_stacks import StackGains

    with pytest.warns(FutureWarning, match="'pd' is deprecated.*use 'paper'"):
        assert ScenarioOptions(balance="pd").balance == "paper"
    with pytest.warns(FutureWarning, match="'diamond' is deprecated.*use 'octagon'"):
        assert ScenarioOptions(cop_region="diamond").cop_region == "octagon"
    with pytest.warns(FutureWarning, match="'pd' is deprecated"):
        assert StackGains(balance="pd").balance == "paper"
    with pytest.warns(FutureWarning, match="'diamond' is deprecated"):
        assert BalanceDesign(cop_region="diamond").cop_region == "octagon"


def test_the_minimum_normal_force_follows_unloading_and_caps():
    """A designed stack's minimum leaves out a contact while it is unloaded or capped, and
    takes it back once neither holds (whatever the order of the calls)."""
    from hidyn.experiments.scenarios.phases import bound_normal_force, release, unload

    loop = make_loop(ScenarioOptions(balance="lqr"), "table2-balance")
    minimum = loop.stack.task("minimum_normal_force")
    assert unload(loop, "right_foot") and minimum.exempted == {"right_foot"}
    assert bound_normal_force(loop, "right_foot", 50.0)
    assert bound_normal_force(loop, "right_foot", None)
    assert minimum.exempted == {"right_foot"}  # still unloaded
    release(loop, "right_foot")
    assert minimum.exempted == frozenset()
    bound_normal_force(loop, "left_foot", 80.0)
    release(loop, "left_foot")  # not unloaded, but capped
    assert minimum.exempted == {"left_foot"}
    bound_normal_force(loop, "left_foot", None)
    assert minimum.exempted == frozenset()


def test_single_support_sweep_takes_the_designed_feedbacks_without_the_load_split():
    from hidyn.studies.sweep import Episode

    Episode(controller="hidyn-lqr-octagon", support="single")
    Episode(controller="hidyn-dcm-box", support="single")
    with pytest.raises(ConfigurationError, match="hidyn-lqr-octagon-split"):
        Episode(controller="hidyn-lqr-octagon-split", support="single")


#: (direction [deg], impulse [N s]) of pushes above the paper PD's envelope that both designed
#: feedbacks take, forward and back-left (0.82 and 0.62 of the capture-point bound, 23.1 and
#: 41.8 N s, ``studies.envelope.model_bound``; the PD's envelope is 15-16.5 and 18 N s, README).
#: Chosen on seeds 0-3 (``hidyn run push``): the PD fell 0.19-0.55 s after the push ended (a
#: pelvis past 25 deg, a sole tipped past 15 deg or lifted 5 cm), the LQR and the DCM were at
#: rest from 2.06-2.23 s on. Seed 0 around them: the PD falls at 17 N s forward and 22 N s
#: back-left; back-left the LQR and the DCM stand at 30 N s, forward the DCM falls at 22.5
#: (the LQR is not at rest by 5 s there). Sideways (90 deg, 22 N s) was not robust: the LQR
#: fell at seed 3 (a sole tipped), though it stands at 25 N s at seed 0.
DESIGNED_PUSHES = [(0.0, 19.0), (135.0, 26.0)]


@pytest.mark.parametrize("balance", ["paper", "lqr", "dcm"])
@pytest.mark.parametrize("direction, impulse", DESIGNED_PUSHES)
def test_designed_feedbacks_survive_a_push_the_paper_pd_does_not(direction, impulse, balance):
    """``hidyn run push --balance lqr|dcm`` in MuJoCo under real conditions (seed 4, not one
    the impulses were chosen on): forward and on a back diagonal, the designed feedbacks come
    back to rest for the push scenario's 2 s from a push the paper's PD (``--balance paper``) falls
    from within 1 s. The run ends 0.27 s after the latest 2 s of rest of the seeds it was
    chosen on (4.5 s; a fall stops it)."""
    m = run_scenario("push", balance=balance, impulse=impulse, direction=direction,
                     duration=4.5, seed=4).metrics
    assert m["mujoco_warnings"] == []
    if balance == "paper":
        assert m["fell"] and not m["survived"], m["judgement"]
        assert m["fall_time_s"] < 1.1 + 1.0, m["fall_time_s"]
    else:
        assert not m["fell"], m["fall_reason"]
        assert m["survived"], m["judgement"]


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_lqr_split_envelope_reaches_the_bound_where_claimed(seed):
    """The envelope claim of the LQR with the load split (README, issue 11), episode by
    episode: forward, backward and to both sides it comes back to rest from a push of 0.9 of
    the capture-point bound (rounded up to the sweep's 0.5 N s), and the baseline falls at
    1 / 1.5 of that impulse (hidyn >= 1.5x the baseline). ~2 min."""
    import math

    from hidyn.model.robots import load_robot
    from hidyn.studies.envelope import model_bound
    from hidyn.studies.sweep import Episode, run_episode

    bound = model_bound(load_robot("sarcos-lower-body"), "double")
    for direction in (0.0, 90.0, 180.0, 270.0):
        impulse = math.ceil(2 * 0.9 * bound.impulse(direction)) / 2
        rows = {c: run_episode(Episode(sweep="envelope", controller=c, direction_deg=direction,
                                       impulse_ns=j, seed=seed, duration=6.0).to_dict())
                for c, j in (("hidyn-lqr-octagon-split", impulse), ("baseline", impulse / 1.5))}
        assert rows["hidyn-lqr-octagon-split"]["survived"], (direction,
                                                             rows["hidyn-lqr-octagon-split"])
        assert not rows["baseline"]["survived"], (direction, rows["baseline"])


@pytest.mark.slow
def test_lqr_single_support_envelope_reaches_the_bound_in_every_direction():
    """The single-support claim of the LQR (README, issue 11; its own design on one sole,
    ``BalanceDesign.single_support``), episode by episode: in all 8 directions it comes back to
    rest from a half-sine push of 0.9 of the single-support capture-point bound (rounded up to
    0.5 N s), seed 0; the double-support design reached 7 N s of the 9 needed at 90 deg. 2-4 min."""
    import math

    from hidyn.model.robots import load_robot
    from hidyn.studies.envelope import model_bound
    from hidyn.studies.sweep import Episode, run_episode

    bound = model_bound(load_robot("sarcos-lower-body"), "single")
    for direction in range(0, 360, 45):
        impulse = math.ceil(2 * 0.9 * bound.impulse(direction)) / 2
        row = run_episode(Episode(sweep="envelope", controller="hidyn-lqr-octagon",
                                  support="single", direction_deg=float(direction),
                                  impulse_ns=impulse, seed=0, duration=9.5).to_dict())
        assert row["survived"], (direction, impulse, row["judgement"])


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_lqr_octagon_envelope_claims_in_eight_directions(seed):
    """The double-support envelope of the LQR octagon (README, issue 11; the soles' shares by
    their loads, ``BalanceDesign.centre_cops``, and the side margin), episode by episode: it
    comes back to rest from 0.9 of the capture-point bound (rounded up to 0.01 N s) in each of
    the eight directions, and falls 2 N s above the measured envelope sideways and on the back
    diagonals; the baseline falls at 1 / 1.5 of each impulse. ~3 min."""
    import math

    from hidyn.model.robots import load_robot
    from hidyn.studies.envelope import model_bound
    from hidyn.studies.sweep import Episode, run_episode

    bound = model_bound(load_robot("sarcos-lower-body"), "double")

    def survived(controller, direction, impulse):
        return run_episode(Episode(sweep="envelope", controller=controller,
                                   direction_deg=direction, impulse_ns=impulse, seed=seed,
                                   duration=6.0).to_dict())["survived"]

    for direction in (0.0, 45.0, 90.0, 135.0, 180.0, 225.0, 270.0, 315.0):
        impulse = math.ceil(100 * 0.9 * bound.impulse(direction)) / 100
        assert survived("hidyn-lqr-octagon", direction, impulse), (direction, impulse)
        assert not survived("baseline", direction, impulse / 1.5), (direction, impulse)
    for direction, measured in ((90.0, 27.4), (135.0, 37.9), (225.0, 37.9)):
        assert not survived("hidyn-lqr-octagon", direction, measured + 2.0), direction


def test_hidyn_run_says_which_feedback_it_runs(tmp_path, capsys):
    """``hidyn run``: the designed LQR with the octagon by default, the paper's PD by name
    (``--balance paper``), each said in the output and in metrics.json; the names before
    ("pd", "diamond") run what they ran, with a deprecation message on stderr; a scenario
    whose stack has no balance law (track) claims none."""
    import json

    from hidyn.cli import main

    def run(*flags, scenario="push"):
        out = tmp_path / "_".join((scenario, *flags)).replace("-", "")
        assert main(["run", scenario, *flags, "--duration", "0.05", "--no-plots",
                     "--processes", "1", "--out", str(out)]) == 0
        text = capsys.readouterr()
        return text.out, text.err, json.loads((out / "metrics.json").read_text())

    out, err, m = run()
    assert "--balance lqr --cop-region octagon: the default" in out and err == ""
    assert (m["balance"], m["cop_region"]) == ("lqr", "octagon")
    out, err, m = run("--balance", "paper")
    assert "--balance paper: the paper's momentum PD" in out and err == ""
    assert (m["balance"], m["cop_region"]) == ("paper", None)
    out, err, m = run("--balance", "pd", "--cop-region", "diamond")
    assert "--balance pd is deprecated" in err and "use --balance paper" in err
    assert "--cop-region diamond is deprecated" in err and "use --cop-region octagon" in err
    assert m["balance"] == "paper"
    out, err, m = run("--balance", "dcm", "--cop-region", "box")
    assert "--balance dcm --cop-region box)" in out and (m["balance"], m["cop_region"]) == (
        "dcm", "box")
    out, err, m = run(scenario="track")
    assert "--balance" not in out and m["balance"] is None


def test_hidyn_run_push_is_an_envelope_episode():
    """``hidyn run push --balance lqr`` runs the design, estimator and push of the envelope's
    double-support episode ``hidyn-lqr-octagon`` (the same code twice: equal metrics)."""
    from hidyn.studies.sweep import Episode, run_episode

    row = run_episode(Episode(sweep="grid", controller="hidyn-lqr-octagon", direction_deg=90.0,
                              impulse_ns=20.0, seed=1, duration=1.4).to_dict())
    m = run_scenario("push", balance="lqr", cop_region="octagon", direction=90.0, impulse=20.0,
                     seed=1, duration=1.4).metrics
    assert row["error"] == ""
    for key in ("max_com_deviation_m", "min_true_cop_margin_m", "min_measured_cop_margin_m",
                "max_foot_slip_m", "max_torque_step_nm", "cop_prediction_error_m"):
        assert row[key] == m[key], key
