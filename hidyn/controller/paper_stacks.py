"""The paper's hierarchies (Tables I-IV of Herzog et al. 2014) as named stacks for any robot.

Every stack puts the actuated rows of the equations of motion (Eq. 12) on top as well; they
give rows only in the full formulation and none in the reduced one, which is exactly the
difference the paper measures (Table I, "not required for simplified problem").
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import pinocchio as pin

from hidyn.controller.balance import (
    BALANCE_LAWS,
    DEPRECATED_BALANCE,
    BalanceDesign,
    DesignedMomentumTask,
    balance_law,
)
from hidyn.controller.stack import Stack
from hidyn.errors import StackError
from hidyn.model.robots import Robot
from hidyn.tasks import (
    CoMTask,
    ContactConstraint,
    CoPConstraint,
    ForceRegularizer,
    FrameTask,
    FrictionPyramid,
    FullDynamics,
    InternalForceRegularizer,
    JointAccelerationLimits,
    MinimumNormalForce,
    MomentumTask,
    NewtonEuler,
    PostureTask,
    TorqueLimits,
    YawFriction,
)

#: the robot the defaults of :class:`StackGains` were tuned on, and what :func:`robot_scale`
#: measures of it (a test checks these against the model)
REFERENCE_ROBOT = "sarcos-lower-body"
#: [m] CoM height above the soles of ``sarcos-lower-body`` in its reference posture
REFERENCE_COM_HEIGHT = 0.53154554
#: [1/s^2] the smallest joint authority (effort limit / own inertia) of ``sarcos-lower-body``
REFERENCE_JOINT_AUTHORITY = 61.59895
#: [m] the smallest sole extent (length or width) of ``sarcos-lower-body``
REFERENCE_SOLE_EXTENT = 0.09
#: [m] the sole length of ``sarcos-lower-body``
REFERENCE_SOLE_LENGTH = 0.25
#: [m] the CoP margin of the defaults (``StackGains.cop_margin``) on ``sarcos-lower-body``
REFERENCE_COP_MARGIN = 0.005
GRAVITY = 9.81
#: the fraction of each torque limit the stacks' torque-limit rows keep inside it
#: (:class:`~hidyn.tasks.TorqueLimits` ``back_off``): a torque at an active limit stays within
#: the limit the controller's command is clipped to, rather than beyond it by the cascade's
#: round-off (a clip that would report a feasible command as degraded)
TORQUE_LIMIT_BACK_OFF = 1e-6


@dataclass(frozen=True)
class RobotScale:
    """What :meth:`StackGains.for_robot` scales the gains by, measured on the robot's model in
    its reference posture.

    Attributes:
        robot: the robot's name.
        mass: [kg] total mass.
        com_height: [m] CoM height above the mean height of the soles.
        natural_frequency: [1/s] of the linear inverted pendulum, ``sqrt(g / com_height)``.
        time_scale: ``natural_frequency`` over the reference robot's (the same closed-loop
            response, and the same CoP excursion per CoM error, in units of the pendulum's
            time constant).
        sole_scale: the soles' usable half-length (half the shortest sole length less the
            scaled CoP margin) over the reference robot's, at most 1: the room the CoP has to
            act in.
        balance_scale: ``time_scale * sole_scale`` = ``k``; the balance gains are scaled as
            ``P * k^2``, ``D * k``, ``I * k^3`` (the damping ratios kept): the reference's loop
            in units of the pendulum's time constant, slowed by ``sole_scale`` on shorter soles.
        joint_authority: [1/s^2] per actuated joint, its effort limit over its own inertia
            (the diagonal of the joint-space mass matrix): the acceleration the joint can give
            itself.
        sole_extent: [m] the smallest length or width of the robot's soles.
    """

    robot: str
    mass: float
    com_height: float
    natural_frequency: float
    time_scale: float
    sole_scale: float
    balance_scale: float
    joint_authority: tuple[float, ...]
    sole_extent: float


def robot_scale(robot: Robot) -> RobotScale:
    """The robot's CoM height, pendulum frequency, joint authority and sole size
    (:class:`RobotScale`), from its model at the reference posture.

    Raises:
        StackError: a robot whose CoM is not above its soles, or without contacts.
    """
    if not robot.contacts:
        raise StackError(f"robot {robot.name!r} has no contact surfaces to scale the gains by")
    model = robot.model
    data = model.createData()
    q = np.asarray(robot.reference_q, dtype=float)
    com = pin.centerOfMass(model, data, q)
    pin.framesForwardKinematics(model, data, q)
    sole_z = np.mean([data.oMf[robot.frame_id(c.frame)].translation[2] for c in robot.contacts])
    height = float(com[2] - sole_z)
    if not height > 0.05:
        raise StackError(f"robot {robot.name!r}: the CoM is {height:.3f} m above the soles in "
                         "the reference posture; cannot scale the gains (is the posture upright?)")
    mass_matrix = pin.crba(model, data, q)
    inertia = np.diag(mass_matrix)[6:]
    limits = np.asarray(robot.torque_limits, dtype=float)
    authority = limits / np.maximum(inertia, 1e-9)
    omega = math.sqrt(GRAVITY / height)
    extent = float(min(min(c.length, c.width) for c in robot.contacts))
    margin = REFERENCE_COP_MARGIN * extent / REFERENCE_SOLE_EXTENT
    half_length = 0.5 * min(c.length for c in robot.contacts) - margin
    # to 1e-6: the reference robot gets its gains exactly
    time_scale = round(omega / math.sqrt(GRAVITY / REFERENCE_COM_HEIGHT), 6)
    sole_scale = round(min(1.0, half_length / (0.5 * REFERENCE_SOLE_LENGTH - REFERENCE_COP_MARGIN)), 6)
    return RobotScale(robot=robot.name, mass=float(robot.total_mass), com_height=height,
                      natural_frequency=omega, time_scale=time_scale, sole_scale=sole_scale,
                      balance_scale=time_scale * sole_scale,
                      joint_authority=tuple(float(a) for a in authority), sole_extent=extent)


@dataclass(frozen=True)
class StackGains:
    """Gains and limits of the paper's stacks, tuned on ``sarcos-lower-body`` (docs/design.md);
    :meth:`for_robot` scales them to any robot, as the stacks do by default.

    Attributes:
        momentum_P, momentum_D_linear, momentum_D_angular: [1/s^2] on ``m (x_des - x_G)``,
            [1/s] on the momentum error (Eq. 17).
        com_P, com_D, com_I, momentum_I: CoM PD [1/s^2], [1/s] (Table III, Eq. 19); integral
            gains [1/s^3] of the CoM and momentum tasks (0: the paper's PD; unmodelled mass).
        tracking_com_P, tracking_com_D, tracking_com_I: the CoM task's gains in Table III
            (tracking), stiffer than com_P/D/I, which the stepping motion needs softer.
        posture_P, posture_D: joint posture PD [1/s^2], [1/s]: one value for every joint or
            one per actuated joint (:meth:`for_robot` lowers them on weak joints).
        base_orientation_P, base_orientation_D: base orientation PD in the posture task.
        posture_weight, base_orientation_weight: row weights of the posture task where it
            shares a level with the momentum task (Tables II, IV): its joint and base-position
            rows; its three base-orientation rows (as heavy as the angular-momentum rows, so
            that those do not veto the slow pelvis rotation the posture asks for).
        swing_P, swing_D: swing-foot Cartesian PD [1/s^2], [1/s].
        mu, cop_margin, yaw_friction: friction coefficient of the pyramids; [m] kept from
            every sole edge; whether the soles' yaw moments are bounded (``YawFriction``).
        joint_limit_horizon, max_joint_acceleration: [s] horizon of the acceleration limits
            from the joint range; [rad/s^2] their absolute bound.
        contact_damping: [1/s] Baumgarte damping of the contact constraint (0 = Eq. 2 as is).
        torque_limit_scale: fraction of the model's effort limits used as torque limits.
        force_regularizer_weight, contact_weight: row weights of the GRF regulariser and of
            the contact constraint where they share a level (Table IV for the latter).
        internal_force_weight: row weight of the internal-force regulariser
            (:class:`~hidyn.tasks.InternalForceRegularizer`) in Table III's posture level (0:
            none, as printed): it keeps the level's optimum unique and continuous in the data
            where the torque, CoP and friction rows carried from above hold the posture back.
        stepping_contact_damping: [1/s] the contact constraint's Baumgarte damping in the
            Table I stepping stack when ``contact_damping`` is 0 (a sliding foot comes to rest).
        designed_contact_damping, designed_cop_margin: [1/s], [m] the contact constraint's
            damping (when ``contact_damping`` is 0) and the level-1 CoP margin instead of
            ``cop_margin`` in the Table II stack with a designed feedback ("dcm", "lqr") that
            does not split the load (:class:`~hidyn.controller.balance.BalanceDesign`).
        balance: the balance stacks' momentum feedback (Tables II, IV): "paper" (Eq. 17, the
            gains above; "pd" before), "dcm" or "lqr" (:mod:`hidyn.controller.balance`).
        balance_design: the "dcm" and "lqr" laws' scales and gains (``balance`` sets its law).
    """

    momentum_P: float = 40.0
    momentum_D_linear: float = 12.0
    momentum_D_angular: float = 8.0
    com_P: float = 60.0
    com_D: float = 15.0
    com_I: float = 150.0
    momentum_I: float = 100.0
    posture_P: float | tuple[float, ...] = 40.0
    posture_D: float | tuple[float, ...] = 10.0
    base_orientation_P: float = 40.0
    base_orientation_D: float = 10.0
    swing_P: float = 200.0
    swing_D: float = 30.0
    mu: float = 0.6
    cop_margin: float = 0.005
    yaw_friction: bool = False
    joint_limit_horizon: float = 0.1
    max_joint_acceleration: float = 200.0
    contact_damping: float = 0.0
    torque_limit_scale: float = 1.0
    force_regularizer_weight: float = 0.05
    internal_force_weight: float = 0.05
    contact_weight: float = 10.0
    posture_weight: float = 0.1
    base_orientation_weight: float = 1.0
    stepping_contact_damping: float = 20.0
    designed_contact_damping: float = 10.0
    designed_cop_margin: float = 0.003
    tracking_com_P: float = 150.0
    tracking_com_D: float = 25.0
    tracking_com_I: float = 200.0
    balance: str = "paper"
    balance_design: BalanceDesign = field(default_factory=BalanceDesign)

    def __post_init__(self) -> None:
        if self.balance in DEPRECATED_BALANCE:
            object.__setattr__(self, "balance", balance_law(self.balance, stacklevel=4))
        if self.balance not in BALANCE_LAWS:
            raise StackError(f"unknown balance law {self.balance!r}; use one of {BALANCE_LAWS}")

    @classmethod
    def for_robot(cls, robot: Robot, **overrides) -> StackGains:
        """The defaults scaled from ``sarcos-lower-body`` (where they were tuned) to ``robot``.

        * Balance (momentum, CoM and tracking CoM gains): ``P * k^2``, ``D * k`` (the damping
          ratios kept), ``I * k^3`` with ``k`` = the pendulum frequency ``sqrt(g/h)`` over the
          reference's times the usable sole half-length over the reference's (at most 1),
          :attr:`RobotScale.balance_scale`. ``P / omega^2``, the CoP excursion a metre of CoM
          error asks for, is then the reference's times ``sole_scale^2``: on shorter soles a
          CoM error, or velocity noise, asks for a smaller share of the sole (with the
          pendulum scaling alone, robots on short soles fell where they now stand).
        * Posture: each joint's P lowered by its authority (effort limit / own inertia)
          relative to the weakest joint of the reference robot, never raised; D from the
          reference damping ratio (``D = 2 zeta sqrt(P)``). A weak joint (a 22 N m shoulder
          carrying a 1.3 kg m^2 arm) is not asked for what it cannot give.
        * CoP margin: the same fraction of the smallest sole extent.

        On ``sarcos-lower-body`` this gives the defaults exactly. Keyword ``overrides``
        replace fields afterwards.

        Raises:
            StackError: see :func:`robot_scale`; an unknown field in ``overrides``.
        """
        base = cls()
        scale = robot_scale(robot)
        s = scale.balance_scale
        authority = np.asarray(scale.joint_authority)
        ratio = np.minimum(1.0, authority / REFERENCE_JOINT_AUTHORITY)
        P0, D0 = float(base.posture_P), float(base.posture_D)  # type: ignore[arg-type]
        zeta = D0 / (2.0 * math.sqrt(P0))
        posture_P = P0 * ratio
        posture_D = 2.0 * zeta * np.sqrt(posture_P)
        scaled = {
            "momentum_P": base.momentum_P * s**2,
            "momentum_D_linear": base.momentum_D_linear * s,
            "momentum_D_angular": base.momentum_D_angular * s,
            "momentum_I": base.momentum_I * s**3,
            "com_P": base.com_P * s**2, "com_D": base.com_D * s, "com_I": base.com_I * s**3,
            "tracking_com_P": base.tracking_com_P * s**2,
            "tracking_com_D": base.tracking_com_D * s,
            "tracking_com_I": base.tracking_com_I * s**3,
            "posture_P": P0 if np.all(ratio == 1.0) else tuple(float(p) for p in posture_P),
            "posture_D": D0 if np.all(ratio == 1.0) else tuple(float(d) for d in posture_D),
            "cop_margin": base.cop_margin * scale.sole_extent / REFERENCE_SOLE_EXTENT,
            "designed_cop_margin": (base.designed_cop_margin * scale.sole_extent
                                    / REFERENCE_SOLE_EXTENT),
        }
        unknown = set(overrides) - set(cls.__dataclass_fields__)
        if unknown:
            raise StackError(f"unknown StackGains fields {sorted(unknown)}")
        return replace(base, **{**scaled, **overrides})


def _gains(robot: Robot, gains: StackGains | None) -> StackGains:
    """``gains``, or the defaults scaled to ``robot`` (:meth:`StackGains.for_robot`)."""
    return StackGains.for_robot(robot) if gains is None else gains


def _physics(stack: Stack, robot: Robot, gains: StackGains, priority: int = 1) -> None:
    stack.add(FullDynamics(), priority)
    stack.add(NewtonEuler(), priority)
    stack.add(TorqueLimits(tau_max=gains.torque_limit_scale * np.asarray(robot.torque_limits),
                           back_off=TORQUE_LIMIT_BACK_OFF), priority)


def _contact_tasks(stack: Stack, robot: Robot, gains: StackGains, priority: int, *,
                   kinematic: bool = True) -> None:
    if kinematic:
        stack.add(ContactConstraint(damping=gains.contact_damping), priority)
    stack.add(CoPConstraint({c.name: (c.length, c.width) for c in robot.contacts},
                            margin=gains.cop_margin), priority)
    stack.add(FrictionPyramid(mu=gains.mu), priority)
    if gains.yaw_friction:
        stack.add(YawFriction({c.name: (c.length, c.width) for c in robot.contacts},
                              mu=gains.mu), priority)


def _joint_limits(stack: Stack, robot: Robot, gains: StackGains, priority: int) -> None:
    stack.add(JointAccelerationLimits(horizon=gains.joint_limit_horizon,
                                      max_acceleration=gains.max_joint_acceleration), priority)


def _posture(robot: Robot, gains: StackGains, include_base: bool = True) -> PostureTask:
    return PostureTask(np.asarray(robot.reference_q), P=np.asarray(gains.posture_P),
                       D=np.asarray(gains.posture_D),
                       base_P=np.r_[0.0, 0.0, 0.0, np.full(3, gains.base_orientation_P)],
                       base_D=np.r_[0.0, 0.0, 0.0, np.full(3, gains.base_orientation_D)],
                       include_base=include_base)


def _posture_weight(robot: Robot, gains: StackGains) -> np.ndarray:
    """Row weights of a posture task (base included) sharing a level with the momentum task."""
    weight = np.full(robot.model.nv, gains.posture_weight)
    weight[3:6] = gains.base_orientation_weight
    return weight


def _momentum(gains: StackGains, mode: str = "kinematic", robot: Robot | None = None) -> MomentumTask:
    D = np.r_[np.full(3, gains.momentum_D_linear), np.full(3, gains.momentum_D_angular)]
    if gains.balance == "paper" or robot is None:
        return MomentumTask(P=gains.momentum_P, D=D, mode=mode, I=gains.momentum_I)  # type: ignore[arg-type]
    design = replace(gains.balance_design, law=gains.balance)
    return DesignedMomentumTask({c.name: (c.length, c.width) for c in robot.contacts}, design,
                                P=gains.momentum_P, D=D, mode=mode, I=gains.momentum_I)


def table2_balance(robot: Robot, gains: StackGains | None = None) -> Stack:
    """Table II: double-support momentum-based balance, two priorities.

    1: Newton-Euler (Eq. 13), torque limits, kinematic contacts (Eq. 2), CoPs, friction
    pyramids, joint acceleration limits; 2: momentum PD (Eq. 17 in the kinematic form Eq. 18),
    posture and GRF regulariser (weighted within the level).

    With a designed momentum feedback (``gains.balance`` not "paper") that does not split the
    load, the contact constraint is damped (``gains.designed_contact_damping`` unless
    ``gains.contact_damping`` is set) and the soles' CoPs keep ``gains.designed_cop_margin``
    from their edges instead of ``gains.cop_margin``.
    """
    gains = _gains(robot, gains)
    stack = Stack("table2-balance", "double-support momentum balance (Table II)")
    _physics(stack, robot, gains)
    if gains.balance != "paper" and not gains.balance_design.distribute:
        gains = replace(gains, cop_margin=gains.designed_cop_margin)
        if gains.contact_damping == 0.0:
            gains = replace(gains, contact_damping=gains.designed_contact_damping)
    _contact_tasks(stack, robot, gains, 1)
    _joint_limits(stack, robot, gains, 1)
    momentum = _momentum(gains, "kinematic", robot)
    stack.add(momentum, 2)
    stack.add(_posture(robot, gains), 2, weight=_posture_weight(robot, gains))
    if isinstance(momentum, DesignedMomentumTask) and momentum.design.distribute:
        # the designed demand shares the wrench between the soles: the regulariser tracks
        # its targets, normal forces included (DesignedMomentumTask.distribution)
        regularizer = ForceRegularizer(component_weights=np.ones(6))
    else:
        regularizer = ForceRegularizer()
    if isinstance(momentum, DesignedMomentumTask):
        # the design scales the regulariser's rows by the soles' loads (centre_cops) and
        # keeps the light sole loaded in double support (min_normal_force)
        momentum.regularizer = regularizer
        if momentum.design.min_normal_force > 0.0 and not momentum.design.distribute:
            stack.add(MinimumNormalForce(momentum.design.min_normal_force, min_contacts=2), 1)
    stack.add(regularizer, 2, weight=gains.force_regularizer_weight)
    return stack


def table3_tracking(robot: Robot, gains: StackGains | None = None) -> Stack:
    """Table III: CoM tracking with five priorities.

    1: Newton-Euler, torque limits; 2: kinematic contacts, CoPs, friction, joint acceleration
    limits; 3: CoM PD as a force task (Eq. 19); 4: posture (joints + base) and the
    internal-force regulariser (``gains.internal_force_weight``: the GRF regulariser's choice
    of the internal forces, which keeps the level's optimum unique in them, see
    :class:`StackGains`); 5: GRF regulariser.
    """
    gains = _gains(robot, gains)
    stack = Stack("table3-tracking", "CoM tracking (Table III)")
    _physics(stack, robot, gains)
    _contact_tasks(stack, robot, gains, 2)
    _joint_limits(stack, robot, gains, 2)
    stack.add(CoMTask(P=gains.tracking_com_P, D=gains.tracking_com_D, mode="force",
                      I=gains.tracking_com_I), 3)
    stack.add(_posture(robot, gains), 4)
    regulariser = ForceRegularizer()
    if gains.internal_force_weight > 0.0:  # the level-5 regulariser's choice, its targets
        stack.add(InternalForceRegularizer(follow=regulariser), 4,
                  weight=gains.internal_force_weight)
    stack.add(regulariser, 5)
    return stack


def table4_single_support(robot: Robot, gains: StackGains | None = None,
                          swing: str | None = None) -> Stack:
    """Table IV: balancing on one foot, four priorities.

    1: Newton-Euler, torque limits; 2: CoPs, friction, joint acceleration limits;
    3: linear and angular momentum PD, kinematic contacts, swing-foot motion (added once the
    foot is released), joint posture and base orientation (the paper: joints only); 4: GRF
    regulariser (also used to unload a foot).

    Args:
        swing: name of the contact that will swing (its FrameTask is created, parked on the
            contact frame, and is added by the experiment when the contact is removed).
    """
    gains = _gains(robot, gains)
    stack = Stack("table4-single-support", "single-support balance (Table IV)")
    _physics(stack, robot, gains)
    _contact_tasks(stack, robot, gains, 2, kinematic=False)
    _joint_limits(stack, robot, gains, 2)
    stack.add(_momentum(gains, "kinematic", robot), 3)
    # weighted above the momentum task within the level, so the loaded foot does not roll
    stack.add(ContactConstraint(damping=gains.contact_damping), 3, weight=gains.contact_weight)
    # the paper's joint posture plus the base orientation (see base_orientation_weight): with
    # the joint rows alone the unmodelled pelvis load tipped the pelvis 45 degrees in 10 s
    stack.add(_posture(robot, gains), 3, weight=_posture_weight(robot, gains))
    stack.add(ForceRegularizer(), 4)
    if swing is not None:
        stack.add(FrameTask(robot.contact(swing).frame, P=gains.swing_P, D=gains.swing_D,
                            name="swing_foot"), 3)
    return stack


def table1_stepping(robot: Robot, gains: StackGains | None = None,
                    swing: str | None = None) -> Stack:
    """Table I: the full-humanoid stepping task used for the speed comparison.

    1: Eq. 12 (full formulation only), Newton-Euler, torque limits, contacts, CoPs, friction;
    2: joint acceleration limits; 3: CoM PD and swing foot PD; 4: posture; 5: GRF regulariser.

    The contact constraint is damped (``gains.stepping_contact_damping`` unless
    ``gains.contact_damping`` is set): the foot about to be unloaded carries little normal
    force and, with Eq. 2 as is, keeps any velocity it picks up.
    """
    gains = _gains(robot, gains)
    stack = Stack("table1-stepping", "full-humanoid stepping, speed comparison (Table I)")
    _physics(stack, robot, gains)
    if gains.contact_damping == 0.0:
        gains = replace(gains, contact_damping=gains.stepping_contact_damping)
    _contact_tasks(stack, robot, gains, 1)
    _joint_limits(stack, robot, gains, 2)
    stack.add(CoMTask(P=gains.com_P, D=gains.com_D, mode="kinematic", I=gains.com_I), 3)
    if swing is not None:
        stack.add(FrameTask(robot.contact(swing).frame, P=gains.swing_P, D=gains.swing_D,
                            name="swing_foot"), 3)
    stack.add(_posture(robot, gains), 4)
    stack.add(ForceRegularizer(), 5)
    return stack


STACKS: dict[str, Callable[..., Stack]] = {
    "table1-stepping": table1_stepping,
    "table2-balance": table2_balance,
    "table3-tracking": table3_tracking,
    "table4-single-support": table4_single_support,
}
#: the stacks whose momentum feedback :attr:`StackGains.balance` chooses (Tables II, IV)
BALANCE_STACKS = ("table2-balance", "table4-single-support")


def build_stack(name: str, robot: Robot, gains: StackGains | None = None, **options) -> Stack:
    """Build the named stack for ``robot``, with ``gains`` (default: the defaults scaled to
    the robot, :meth:`StackGains.for_robot`).

    Raises:
        StackError: unknown stack name (the message lists the known ones).
    """
    try:
        builder = STACKS[name]
    except KeyError:
        raise StackError(f"unknown stack {name!r}; known stacks: {', '.join(STACKS)}") from None
    return builder(robot, gains, **options)
