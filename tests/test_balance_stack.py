"""The designed momentum feedback inside the double-support stack: its contact damping, and the
``balance`` option of the scenarios."""

from __future__ import annotations

import numpy as np
import pytest

from hidyn.controller.balance import BalanceDesign
from hidyn.controller.paper_stacks import StackGains, build_stack
from hidyn.errors import ConfigurationError
from hidyn.model.robots import load_robot


@pytest.fixture(scope="module")
def sarcos():
    return load_robot("sarcos-lower-body")


def test_designed_stack_damps_the_contact_constraint(sarcos):
    stack = build_stack("table2-balance", sarcos, StackGains(
        balance="lqr", balance_design=BalanceDesign(contact_damping=20.0)))
    assert np.all(stack.task("contact_constraint").damping == 20.0)
    # an explicit StackGains.contact_damping wins; the paper's PD keeps Eq. 2 as is
    stack = build_stack("table2-balance", sarcos, StackGains(
        balance="lqr", contact_damping=5.0, balance_design=BalanceDesign(contact_damping=20.0)))
    assert np.all(stack.task("contact_constraint").damping == 5.0)
    stack = build_stack("table2-balance", sarcos, StackGains(
        balance_design=BalanceDesign(contact_damping=20.0)))
    assert np.all(stack.task("contact_constraint").damping == 0.0)
    with pytest.raises(ConfigurationError, match="contact_damping"):
        BalanceDesign(contact_damping=-1.0)


def test_scenario_balance_option():
    from hidyn.controller.balance import DesignedMomentumTask
    from hidyn.experiments.scenarios import ScenarioOptions
    from hidyn.experiments.scenarios.base import make_loop

    assert ScenarioOptions().stack_options() is None  # the paper's PD by default
    opts = ScenarioOptions(balance="lqr")
    loop = make_loop(opts, "table2-balance")
    assert isinstance(loop.stack.task("momentum"), DesignedMomentumTask)
    with pytest.raises(ConfigurationError, match="balance must be one of"):
        ScenarioOptions(balance="mpc")
