"""The baseline controller and the TSID-like peer take the hierarchical stacks' default gains,
scaled to the robot (:meth:`StackGains.for_robot`): all controllers compared at equal gains on
every robot, and ``StackGains()`` itself on sarcos-lower-body (issue 14)."""

from __future__ import annotations

import numpy as np

from hidyn.controller.baseline import BaselineController
from hidyn.controller.paper_stacks import StackGains
from hidyn.model.robots import load_robot
from hidyn.studies.tsid_peer import weighted_stack


def test_the_baseline_and_the_peer_scale_their_gains_to_the_robot() -> None:
    sarcos, talos = load_robot("sarcos-lower-body"), load_robot("talos-legs")
    assert BaselineController(sarcos).gains == StackGains()
    scaled = StackGains.for_robot(talos)
    baseline = BaselineController(talos)
    assert baseline.gains == scaled and scaled != StackGains()
    peer = weighted_stack(talos)
    for stack in (baseline.stack, peer):
        np.testing.assert_allclose(np.broadcast_to(stack.task("com").P, 3),
                                   np.broadcast_to(scaled.com_P, 3))
        np.testing.assert_allclose(stack.task("posture").P[-talos.na:],
                                   np.broadcast_to(scaled.posture_P, talos.na))
    # explicit gains are kept
    assert BaselineController(talos, gains=StackGains()).gains == StackGains()
