"""The ``weighted`` peer: TSID's documented biped balance set-up as a weighted two-level hidyn
stack (hard constraints, then one weighted least squares), "tsid-like" in earlier releases.

TSID itself (PyPI ``tsid``) could not be run next to hidyn's ``pin==4.1.0`` (see the study
report: the 1.10 wheel crashes with Pinocchio 4, older releases need ``pin<4``). This module
reproduces TSID's formulation with hidyn's own tasks; its controller key is ``weighted``
(:data:`KEY`) and it is labelled :data:`LABEL` wherever its results appear.

TSID's ``InverseDynamicsFormulationAccForce`` for the biped balance demo has two levels:

* level 0 (hard): the floating-base rows of the dynamics (Eq. 13 here), the two rigid 6D
  contacts (``addRigidContact``: zero sole acceleration, friction cone, CoP inside the sole,
  minimum normal force ``fMin``), actuation bounds;
* level 1 (one weighted least squares): ``addMotionTask(comTask, w_com, 1)``,
  ``addMotionTask(postureTask, w_posture, 1)`` (joints only) and the contacts' force
  regularisation with ``w_forceRef``.

TSID's weights multiply squared residuals; hidyn's multiply rows, so the row weights are the
square roots of the documented ``w_com = 1``, ``w_posture = 1e-3``, ``w_forceRef = 1e-5``. The
PD gains are hidyn's (:meth:`~hidyn.controller.paper_stacks.StackGains.for_robot`, the
hierarchical stacks' default) so that all controllers are compared at equal gains; like TSID, the CoM task has no integral action.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from hidyn.controller import Controller
from hidyn.controller.paper_stacks import StackGains
from hidyn.controller.stack import Stack
from hidyn.model.robots import Robot
from hidyn.tasks import (
    CoMTask,
    ContactConstraint,
    CoPConstraint,
    ForceRegularizer,
    FrictionPyramid,
    MinimumNormalForce,
    NewtonEuler,
    PostureTask,
    TorqueLimits,
)

#: how the peer is named in tables, plots and result files
LABEL = "weighted (TSID's biped set-up: hidyn tasks in two weighted levels)"
#: its controller key in sweeps ("tsid-like" before, accepted for one release)
KEY = "weighted"


@dataclass(frozen=True)
class TsidWeights:
    """TSID's documented biped-balance weights (squared-residual weights, as in TSID).

    Attributes:
        com: ``w_com``.
        posture: ``w_posture``.
        force_ref: ``w_forceRef``.
        f_min: [N] minimum normal force of a contact (``fMin``).
    """

    com: float = 1.0
    posture: float = 1e-3
    force_ref: float = 1e-5
    f_min: float = 5.0


_WEIGHTS = TsidWeights()


def weighted_stack(robot: Robot, gains: StackGains | None = None,
                   weights: TsidWeights = _WEIGHTS) -> Stack:
    """The two-level weighted stack of TSID's biped balance set-up (see the module doc);
    ``gains`` default to :meth:`StackGains.for_robot`."""
    gains = StackGains.for_robot(robot) if gains is None else gains
    stack = Stack(KEY, LABEL)
    stack.add(NewtonEuler(), 1)
    stack.add(TorqueLimits(tau_max=gains.torque_limit_scale * np.asarray(robot.torque_limits)), 1)
    stack.add(ContactConstraint(damping=gains.contact_damping), 1)
    stack.add(CoPConstraint({c.name: (c.length, c.width) for c in robot.contacts},
                            margin=gains.cop_margin), 1)
    stack.add(FrictionPyramid(mu=gains.mu), 1)
    stack.add(MinimumNormalForce(f_min=weights.f_min), 1)
    stack.add(CoMTask(P=gains.com_P, D=gains.com_D, mode="kinematic"), 2,
              weight=np.sqrt(weights.com))
    stack.add(PostureTask(np.asarray(robot.reference_q), P=gains.posture_P, D=gains.posture_D,
                          include_base=False), 2, weight=np.sqrt(weights.posture))
    stack.add(ForceRegularizer(component_weights=np.ones(6)), 2,
              weight=np.sqrt(weights.force_ref))
    return stack


def weighted_controller(robot: Robot, gains: StackGains | None = None,
                        weights: TsidWeights = _WEIGHTS) -> Controller:
    """A :class:`~hidyn.controller.Controller` on :func:`weighted_stack` (reduced form,
    which is also what TSID solves: dynamics through the floating-base rows only)."""
    return Controller(robot, weighted_stack(robot, gains, weights), formulation="reduced")


def _renamed(new):
    def old(*args, **kwargs):
        warnings.warn(f"{old.__name__} is deprecated and will be removed in the next release; "
                      f"use {new.__name__}", FutureWarning, stacklevel=2)
        return new(*args, **kwargs)

    return old


#: the names of earlier releases, for one release (with a :class:`FutureWarning`)
tsid_like_stack = _renamed(weighted_stack)
tsid_like_stack.__name__ = "tsid_like_stack"
tsid_like_controller = _renamed(weighted_controller)
tsid_like_controller.__name__ = "tsid_like_controller"
