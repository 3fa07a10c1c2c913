"""Tasks and constraints as affine rows over the QP variable (paper Sect. II-A, II-C).

* :mod:`hidyn.tasks.layout`   the decision vector ``y`` (full or reduced formulation, Eq. 14)
* :mod:`hidyn.tasks.base`     :class:`Rows`, :class:`Blocks`, :class:`Task`, :func:`stack_rows`
* :mod:`hidyn.tasks.dynamics` Newton-Euler (Eq. 13), Eq. 12, torque and acceleration limits
* :mod:`hidyn.tasks.contacts` rigid contact (Eq. 2), CoP, friction pyramid, yaw friction,
                              normal force
* :mod:`hidyn.tasks.motion`   momentum (Eqs. 17-19), CoM, posture, Cartesian frame
* :mod:`hidyn.tasks.forces`   contact-force regularisation and unloading
"""

from hidyn.tasks.base import Blocks, Rows, Task, stack_rows
from hidyn.tasks.contacts import (
    ContactConstraint,
    CoPConstraint,
    FrictionPyramid,
    MinimumNormalForce,
    YawFriction,
)
from hidyn.tasks.dynamics import FullDynamics, JointAccelerationLimits, NewtonEuler, TorqueLimits
from hidyn.tasks.forces import ForceRegularizer, InternalForceRegularizer, NormalForceBound
from hidyn.tasks.layout import Formulation, VariableLayout
from hidyn.tasks.motion import CoMTask, FrameTask, MomentumTask, PostureTask

__all__ = [
    "Blocks",
    "CoMTask",
    "CoPConstraint",
    "ContactConstraint",
    "ForceRegularizer",
    "Formulation",
    "FrameTask",
    "FrictionPyramid",
    "FullDynamics",
    "InternalForceRegularizer",
    "JointAccelerationLimits",
    "MinimumNormalForce",
    "MomentumTask",
    "NewtonEuler",
    "NormalForceBound",
    "PostureTask",
    "Rows",
    "Task",
    "TorqueLimits",
    "VariableLayout",
    "YawFriction",
    "stack_rows",
]
