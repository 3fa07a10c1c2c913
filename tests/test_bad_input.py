"""The bad-input catalogue cases not covered elsewhere (see test_hqp_errors, test_controller,
test_model_robots, test_tasks for the others): set-up raises a specific HidynError with
context; inside the loop the command is safe and reported, never an exception."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from hidyn.controller import Controller, build_stack
from hidyn.errors import ConfigurationError, SimulationError
from hidyn.experiments.monitors import CommandGuard, ContactMonitor
from hidyn.experiments.scenarios import ScenarioOptions, make_loop
from hidyn.model.robots import load_robot
from hidyn.sim import Plant
from hidyn.tasks.contacts import MinimumNormalForce


@pytest.fixture(scope="module")
def sarcos():
    return load_robot("sarcos-lower-body")


def test_malformed_mjcf_is_a_simulation_error(sarcos):
    robot = copy.copy(sarcos)
    robot.mjcf_xml = "<mujoco><worldbody><body name='pelvis'>"
    with pytest.raises(SimulationError, match="MuJoCo could not parse the robot's MJCF"):
        Plant.from_robot(robot)


def test_mjcf_without_the_sole_site_names_it(sarcos):
    robot = copy.copy(sarcos)
    frame = sarcos.contacts[0].frame
    robot.mjcf_xml = sarcos.mjcf_xml.replace(f'name="{frame}"', 'name="renamed_sole"')
    with pytest.raises(SimulationError, match=f"does not compile: .*unrecognized name '{frame}'"):
        Plant.from_robot(robot)


def test_robot_without_any_model_source(sarcos):
    robot = copy.copy(sarcos)
    robot.mjcf_xml, robot.urdf_xml, robot.source = None, None, {}
    with pytest.raises(ConfigurationError, match="neither mjcf_xml nor a URDF source"):
        Plant.from_robot(robot)


def test_joints_beyond_their_limits_never_raise_and_the_guard_keeps_torques_bounded(sarcos):
    q = np.array(sarcos.reference_q)
    q[7:] = sarcos.model.upperPositionLimit[7:] + 0.3
    v = np.zeros(sarcos.model.nv)
    guarded = CommandGuard(Controller(sarcos, build_stack("table2-balance", sarcos)))
    out = guarded.step(q, v)
    assert np.isfinite(out.tau).all()
    assert (np.abs(out.tau) <= sarcos.torque_limits).all()
    # the raw controller answers "ok" with torques beyond the limits here (level 1 slackened):
    # the guard reports it and falls back to the safe command
    assert out.mode in ("hold", "damping") and "level 1" in out.message and "infeasible" in out.message


def test_infeasible_first_level_is_reported_and_gives_the_safe_command(sarcos):
    stack = build_stack("table2-balance", sarcos)
    # 3000 N on each foot of a 51 kg robot contradicts Newton-Euler at the same level
    stack.add(MinimumNormalForce(f_min=3000.0, name="impossible_load"), priority=1)
    guarded = CommandGuard(Controller(sarcos, stack))
    good = guarded.step(np.asarray(sarcos.reference_q), np.zeros(sarcos.model.nv))
    assert good.mode in ("hold", "damping")
    assert "level 1" in good.message and "infeasible" in good.message
    assert (np.abs(good.tau) <= sarcos.torque_limits).all() and guarded.trips == 1


def test_contact_lost_without_being_removed_is_flagged_and_torques_stay_bounded():
    loop = make_loop(ScenarioOptions(balance="paper"), "table2-balance")
    monitor = ContactMonitor(loop.sensors, loop)
    loop.sensors = monitor
    # the raw controller then commands torques beyond the limits (its level 1 is infeasible
    # with a foot that does not stay put): the command guard replaces them by the safe command
    loop.controller = CommandGuard(loop.controller)
    loop.reset()
    foot = loop.robot.contacts[0]
    body = loop.plant.model.body(loop.plant.model.site_bodyid[loop.plant._site(foot.frame)]).name
    # lift the foot by an upward pull while the controller still has it active
    loop.plant.apply_push(body, [0.0, 0.0, 600.0], start=0.2, duration=0.15)
    loop.run(0.4)
    assert foot.name in loop.controller.active_contacts
    event = monitor.events[0]  # the lifted foot first (the other may follow as the robot tips)
    assert event.contact == foot.name
    assert 0.2 < event.time < 0.3 and event.planned_normal_force > 50 and event.measured_normal_force < 5
    tau = loop.log.arrays()["tau_des"]
    assert np.isfinite(tau).all() and (np.abs(tau) <= loop.robot.torque_limits + 1e-9).all()


@pytest.mark.parametrize("argv, option, problem", [
    (["run", "push", "--impulse", "nan"], "--impulse", "'nan' is not a finite number"),
    (["run", "push", "--direction", "inf"], "--direction", "'inf' is not a finite number"),
    (["run", "push", "--duration", "-1"], "--duration", "'-1' is not > 0"),
    (["run", "push", "--seed", "-2"], "--seed", "'-2' is not >= 0"),
    (["fuzz", "--rel-tol", "nan"], "--rel-tol", "'nan' is not a finite number"),
    (["fuzz", "--cases", "ten"], "--cases", "'ten' is not an integer"),
    (["compare", "--seed", "-1"], "--seed", "'-1' is not >= 0"),
    (["sweep", "envelope", "--max-impulse", "nan", "--out", "x"], "--max-impulse", "'nan' is not a finite"),
])
def test_numeric_cli_options_are_refused_naming_the_option(argv, option, problem, capsys):
    """A bad number is refused where the option is read (``hidyn run push --impulse nan`` used
    to answer "force_world holds non-finite values")."""
    from hidyn.cli import main

    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2
    assert f"argument {option}: {problem}" in capsys.readouterr().err


@pytest.mark.parametrize("field, value, message", [
    ("impulse", float("nan"), "ScenarioOptions.impulse must be a finite number, got nan"),
    ("direction", float("inf"), "ScenarioOptions.direction must be a finite number"),
    ("duration", 0.0, r"ScenarioOptions.duration must be > 0 \[s\], got 0.0"),
    ("seed", -1, "ScenarioOptions.seed must be an integer >= 0, got -1"),
])
def test_scenario_options_name_the_bad_option(field, value, message):
    with pytest.raises(ConfigurationError, match=message):
        ScenarioOptions(**{field: value})
