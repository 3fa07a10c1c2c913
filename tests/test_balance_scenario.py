"""The ``balance`` option of the scenarios (the designed momentum feedback in ``hidyn run``),
and the single-support sweep with the LQR feedback."""

from __future__ import annotations

import pytest

from hidyn.controller.balance import DesignedMomentumTask
from hidyn.errors import ConfigurationError
from hidyn.experiments.scenarios import ScenarioOptions
from hidyn.experiments.scenarios.base import make_loop
from hidyn.experiments.scenarios.phases import scenario_loop
from hidyn.tasks import MomentumTask


def test_scenario_balance_option():
    assert ScenarioOptions().stack_options() is None  # the paper's PD by default
    loop = make_loop(ScenarioOptions(), "table2-balance")
    assert type(loop.stack.task("momentum")) is MomentumTask
    opts = ScenarioOptions(balance="lqr")
    for loop in (make_loop(opts, "table2-balance"),
                 scenario_loop(opts, "table4-single-support", robot="sarcos-lower-body")):
        task = loop.stack.task("momentum")
        assert isinstance(task, DesignedMomentumTask) and task.design.law == "lqr"
    with pytest.raises(ConfigurationError, match="balance must be one of"):
        ScenarioOptions(balance="mpc")


def test_single_support_sweep_takes_the_lqr_feedback():
    from hidyn.studies.sweep import Episode

    Episode(controller="hidyn-lqr-diamond", support="single")
    with pytest.raises(ConfigurationError, match="hidyn-lqr-diamond"):
        Episode(controller="hidyn-dcm", support="single")
