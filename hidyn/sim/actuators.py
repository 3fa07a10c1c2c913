"""Actuator models: the torque a joint really applies given the torque the controller asked for.

All models run at the physics rate (one :meth:`Actuator.update` per MuJoCo step) and act on the
vector of actuated joints:

* :class:`IdealActuator` - applies the desired torque.
* :class:`FirstOrderLagActuator` - pure delay followed by a first-order lag.
* :class:`ElectricActuator` - an electric motor's torque: the drive's current loop as a
  first-order lag of its bandwidth after a pure delay, clipped at the joint's torque limit.
* :class:`HydraulicActuator` - the paper's low-level torque loop (Herzog et al. 2014, Eq. 15):
  ``v = PID(F_des, F) + K x_dot_piston + d`` driving a flow-control valve and a piston whose
  force builds up from the valve flow minus the flow taken by the piston motion. Its gains are
  tuned for Sarcos' joints: on the light joints of an electric robot (G1's wrists) the oil
  column's resonance is beyond the physics rate.

``ActuatorConfig(kind="robot")`` (the default of :meth:`hidyn.sim.Conditions.real`) stands for
the robot's own actuators (:attr:`hidyn.model.robot.Robot.actuator`: hydraulic on the
Sarcos models, electric on URDF robots unless their JSON says otherwise), resolved by
:meth:`ActuatorConfig.for_robot` when the plant is built from the robot.

:class:`TorqueLog` records desired vs actual torque (the paper's Fig. 2).
"""

from __future__ import annotations

import dataclasses
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import numpy as np

from hidyn.errors import ConfigurationError, InputShapeError
from hidyn.sim import kernels


@dataclass(frozen=True)
class LagConfig:
    """First-order lag with a pure delay.

    Attributes:
        time_constant: Lag time constant [s]; 0 for none.
        delay_steps: Pure delay [physics steps].
    """

    time_constant: float = 0.005
    delay_steps: int = 1

    def __post_init__(self) -> None:
        if self.time_constant < 0:
            raise ConfigurationError(f"time_constant must be >= 0, got {self.time_constant}")
        if self.delay_steps < 0:
            raise ConfigurationError(f"delay_steps must be >= 0, got {self.delay_steps}")


@dataclass(frozen=True)
class ElectricConfig:
    """An electric joint drive's torque: delay, then the current loop's first-order lag.

    A motor's torque is its current times the torque constant (times the gear ratio); the
    drive's current loop follows the command like a first-order lag of time constant
    ``1 / (2 pi bandwidth_hz)``. The torque is clipped at the joint's torque limit (the
    drive's current limit: the URDF's effort).

    Attributes:
        bandwidth_hz: Current-loop (torque) bandwidth [Hz], > 0 (FOC drives of legged robots:
            about 1 kHz).
        delay_steps: Pure delay [physics steps] (the drive's PWM / bus), >= 0.
    """

    bandwidth_hz: float = 1000.0
    delay_steps: int = 1

    def __post_init__(self) -> None:
        if not self.bandwidth_hz > 0:
            raise ConfigurationError(f"bandwidth_hz must be > 0, got {self.bandwidth_hz}")
        if self.delay_steps < 0:
            raise ConfigurationError(f"delay_steps must be >= 0, got {self.delay_steps}")

    @property
    def time_constant(self) -> float:
        """The current loop's time constant [s]."""
        return 1.0 / (2.0 * np.pi * self.bandwidth_hz)


@dataclass(frozen=True)
class HydraulicConfig:
    """Valve/piston model and the torque loop of Eq. (15), in joint-space units.

    The valve command ``u`` is a flow expressed as a joint velocity [rad/s]. The valve spool
    follows ``u`` with a first-order lag and saturates at ``max_flow``; the joint torque builds
    up as ``dF/dt = stiffness * (flow - qdot) - leakage * F`` and is bounded by the supply
    pressure (``max_torque_scale`` times the joint's torque limit).

    Attributes:
        stiffness: Hydraulic stiffness of the oil column [N m/rad].
        valve_time_constant: Spool time constant [s].
        max_flow: Valve saturation [rad/s].
        leakage: Internal leakage [1/s].
        valve_bias: Null bias of the real valve [rad/s] (the plant; ``d`` compensates it).
        kp: Proportional gain of the torque loop [rad/s / (N m)].
        ki: Integral gain [rad/s / (N m s)].
        kd: Derivative gain [rad/s / (N m/s)].
        velocity_gain: ``K`` of Eq. (15), piston velocity feedback [-] (1 = exact compensation).
        bias: ``d`` of Eq. (15) [rad/s].
        max_torque_scale: Supply pressure bound as a multiple of the torque limit [-].
        internal_steps: Integration sub-steps per physics step [-].
    """

    stiffness: float = 2.0e4
    valve_time_constant: float = 0.002
    max_flow: float = 10.0
    leakage: float = 0.0
    valve_bias: float = 0.0
    kp: float = 0.012
    ki: float = 0.02
    kd: float = 0.0
    velocity_gain: float = 1.0
    bias: float = 0.0
    max_torque_scale: float = 1.2
    internal_steps: int = 10

    def __post_init__(self) -> None:
        for name in ("stiffness", "valve_time_constant", "max_flow", "max_torque_scale"):
            if getattr(self, name) <= 0:
                raise ConfigurationError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.internal_steps < 1:
            raise ConfigurationError(f"internal_steps must be >= 1, got {self.internal_steps}")


@dataclass(frozen=True)
class ActuatorConfig:
    """Which actuator model the plant uses.

    Attributes:
        kind: ``"ideal"``, ``"lag"``, ``"electric"``, ``"hydraulic"``, or ``"robot"``: the
            robot's own (:meth:`for_robot`).
        lag: Parameters of the lag model.
        hydraulic: Parameters of the hydraulic model.
        electric: Parameters of the electric model.
    """

    kind: Literal["ideal", "lag", "electric", "hydraulic", "robot"] = "ideal"
    lag: LagConfig = field(default_factory=LagConfig)
    hydraulic: HydraulicConfig = field(default_factory=HydraulicConfig)
    electric: ElectricConfig = field(default_factory=ElectricConfig)

    def __post_init__(self) -> None:
        if self.kind not in ACTUATOR_KINDS:
            raise ConfigurationError(
                f"unknown actuator kind {self.kind!r}; use one of {list(ACTUATOR_KINDS)}"
            )

    def for_robot(self, robot: Any) -> ActuatorConfig:
        """Kind ``"robot"`` replaced by the robot's own actuators (``robot.actuator``, a
        :class:`hidyn.model.robot.ActuatorSpec`: ``kind`` and its parameters); any other kind
        is returned as it is. A hydraulic robot gets this config's :attr:`hydraulic`."""
        if self.kind != "robot":
            return self
        spec = getattr(robot, "actuator", None)
        if spec is None:
            raise ConfigurationError(
                f"actuator kind 'robot' needs a robot with an 'actuator' attribute, got "
                f"{type(robot).__name__}"
            )
        if spec.kind == "electric":
            return dataclasses.replace(self, kind="electric",
                                       electric=ElectricConfig(**dict(spec.parameters)))
        if spec.kind == "hydraulic":
            return dataclasses.replace(self, kind="hydraulic")
        return dataclasses.replace(self, kind=spec.kind)

    def describe(self) -> dict[str, Any]:
        """The model in use and its parameters (for metrics), e.g.
        ``{"kind": "electric", "bandwidth_hz": 1000.0, "delay_steps": 1}``."""
        params = {"lag": self.lag, "hydraulic": self.hydraulic, "electric": self.electric}
        chosen = params.get(self.kind)
        return {"kind": self.kind, **(dataclasses.asdict(chosen) if chosen is not None else {})}


#: the actuator kinds of :class:`ActuatorConfig`
ACTUATOR_KINDS = ("ideal", "lag", "electric", "hydraulic", "robot")


class Actuator(Protocol):
    """Interface of an actuator model over all actuated joints."""

    def reset(self, tau: np.ndarray) -> None:
        """Start at steady state applying ``tau`` [N m]."""

    def update(self, tau_desired: np.ndarray, joint_velocity: np.ndarray, dt: float) -> np.ndarray:
        """Advance by ``dt`` [s] and return the torque applied over that step [N m]."""


class IdealActuator:
    """Applies the desired torque, clipped to the torque limits."""

    def __init__(self, torque_limits: np.ndarray) -> None:
        self.torque_limits = np.asarray(torque_limits, dtype=float)

    def reset(self, tau: np.ndarray) -> None:
        """Nothing to reset."""

    def update(self, tau_desired: np.ndarray, joint_velocity: np.ndarray, dt: float) -> np.ndarray:
        """Return the clipped desired torque [N m]."""
        return np.clip(tau_desired, -self.torque_limits, self.torque_limits)


class FirstOrderLagActuator:
    """Pure delay of ``delay_steps`` physics steps, then ``tau_dot = (tau_in - tau) / T``.

    The lag is discretised exactly for a piecewise constant input
    (``tau += (1 - exp(-dt/T)) (tau_in - tau)``).
    """

    def __init__(self, config: LagConfig, torque_limits: np.ndarray) -> None:
        self.config = config
        self.torque_limits = np.asarray(torque_limits, dtype=float)
        self._gain = (float("nan"), 0.0)  # (dt, lag gain over dt)
        self.reset(np.zeros_like(self.torque_limits))

    def reset(self, tau: np.ndarray) -> None:
        """Fill the delay line and the lag state with ``tau`` [N m]."""
        tau = np.clip(np.asarray(tau, dtype=float), -self.torque_limits, self.torque_limits)
        self._tau = tau.copy()
        self._queue: deque[np.ndarray] = deque([tau.copy()] * self.config.delay_steps)

    def update(self, tau_desired: np.ndarray, joint_velocity: np.ndarray, dt: float) -> np.ndarray:
        """Advance the delay line and the lag by one step of ``dt`` [s]; torque [N m]."""
        tau_in = np.clip(
            np.asarray(tau_desired, dtype=float), -self.torque_limits, self.torque_limits
        )
        if self.config.delay_steps:
            self._queue.append(tau_in)
            tau_in = self._queue.popleft()
        if self.config.time_constant > 0:
            if self._gain[0] != dt:
                self._gain = (dt, 1.0 - np.exp(-dt / self.config.time_constant))
            self._tau += self._gain[1] * (tau_in - self._tau)
        else:
            self._tau = tau_in.copy()
        return self._tau.copy()


class ElectricActuator(FirstOrderLagActuator):
    """An electric drive (:class:`ElectricConfig`): the command clipped at the torque limit,
    delayed by ``delay_steps`` physics steps, through the current loop's first-order lag."""

    def __init__(self, config: ElectricConfig, torque_limits: np.ndarray) -> None:
        self.electric = config
        super().__init__(LagConfig(time_constant=config.time_constant,
                                   delay_steps=config.delay_steps), torque_limits)


class HydraulicActuator:
    """Flow-control valve + piston with the torque loop of Eq. (15).

    State per joint: spool flow ``s`` [rad/s], torque ``F`` [N m] (the load-cell reading),
    PID integral. Eq. (15): ``u = kp e + ki int(e) + kd de/dt + K qdot + d`` with
    ``e = F_des - F``.
    """

    def __init__(self, config: HydraulicConfig, torque_limits: np.ndarray) -> None:
        self.config = config
        self.torque_limits = np.asarray(torque_limits, dtype=float)
        # the kernel's scalar arguments for (config, dt): (dt, sub-steps, parameter array)
        self._args: tuple = (None, (float("nan"),))
        self._mean = np.zeros(len(self.torque_limits))  # update_to_ctrl's mean torque
        kernels.warm_up()
        self.reset(np.zeros_like(self.torque_limits))

    def reset(self, tau: np.ndarray) -> None:
        """Start at rest applying ``tau`` [N m] (the integral holds the leakage flow)."""
        c = self.config
        self._force = np.asarray(tau, dtype=float).copy()
        self._flow = c.leakage * self._force / c.stiffness
        self._integral = np.zeros_like(self._force)
        if c.ki > 0:
            self._integral = (self._flow - c.bias - c.valve_bias) / c.ki
        self._previous_error = np.zeros_like(self._force)

    @property
    def force(self) -> np.ndarray:
        """Current actuator torque (load-cell reading) [N m]."""
        return self._force.copy()

    def _kernel_args(self, dt: float) -> tuple:
        """(dt, sub-steps, parameter array) of the kernels for the current config and ``dt``."""
        key, args = self._args
        if key is not self.config or args[0] != dt:
            c = self.config
            h = dt / c.internal_steps
            spool_gain = 1.0 - np.exp(-h / c.valve_time_constant)
            params = [h, spool_gain, c.kp, c.ki, c.kd, c.velocity_gain, c.bias, c.valve_bias,
                      c.max_flow, c.stiffness, c.leakage, c.max_torque_scale]
            args = (dt, int(c.internal_steps), np.array(params, dtype=float))
            self._args = (c, args)
        return args

    def update_to_ctrl(self, tau_desired: np.ndarray, qvel: np.ndarray, dof_index: np.ndarray,
                       dt: float, limits: np.ndarray, ctrl: np.ndarray, ctrl_index: np.ndarray,
                       clipped: np.ndarray, total: np.ndarray) -> None:
        """:meth:`update` on the joint velocities ``qvel[dof_index]`` and the plant's step
        after it in one compiled pass (:func:`hidyn.sim.kernels.hydraulic_to_ctrl`): the mean
        torque clipped to ``limits`` into ``clipped``, written to ``ctrl[ctrl_index]`` and
        added to ``total``. ``tau_desired``: contiguous float64 of the joints' count."""
        args = self._kernel_args(dt)
        kernels.hydraulic_to_ctrl(
            tau_desired, qvel, dof_index, self.torque_limits, self._force, self._flow,
            self._integral, self._previous_error, self._mean, args[1], args[2], limits, ctrl,
            ctrl_index, clipped, total)

    def update(self, tau_desired: np.ndarray, joint_velocity: np.ndarray, dt: float) -> np.ndarray:
        """Integrate valve and piston over ``dt`` [s]; return the mean torque applied [N m].

        One compiled pass over joints and sub-steps (:func:`hidyn.sim.kernels.hydraulic_update`,
        the arithmetic of :meth:`update_reference` in the same order).
        """
        args = self._kernel_args(dt)
        tau_desired = np.ascontiguousarray(tau_desired, dtype=float)
        qdot = np.ascontiguousarray(joint_velocity, dtype=float)
        mean_force = np.empty_like(self._force)
        if tau_desired.shape != mean_force.shape or qdot.shape != mean_force.shape:
            raise InputShapeError(
                f"tau_desired {tau_desired.shape} and joint_velocity {qdot.shape} must both "
                f"have shape {mean_force.shape}"
            )
        kernels.hydraulic_update(
            tau_desired, qdot, self.torque_limits, self._force, self._flow, self._integral,
            self._previous_error, mean_force, *args[1:]
        )
        return mean_force

    def update_reference(
        self, tau_desired: np.ndarray, joint_velocity: np.ndarray, dt: float
    ) -> np.ndarray:
        """:meth:`update` written in numpy, one array operation at a time (tests compare)."""
        c = self.config
        tau_desired = np.clip(
            np.asarray(tau_desired, dtype=float), -self.torque_limits, self.torque_limits
        )
        qdot = np.asarray(joint_velocity, dtype=float)
        h = dt / c.internal_steps
        force_max = c.max_torque_scale * self.torque_limits
        spool_gain = 1.0 - np.exp(-h / c.valve_time_constant)
        mean_force = np.zeros_like(self._force)
        for _ in range(c.internal_steps):
            error = tau_desired - self._force
            self._integral += error * h
            derivative = (error - self._previous_error) / h
            self._previous_error = error
            command = c.kp * error + c.ki * self._integral + c.kd * derivative
            command += c.velocity_gain * qdot + c.bias  # Eq. (15)
            command = np.clip(command + c.valve_bias, -c.max_flow, c.max_flow)
            self._flow += spool_gain * (command - self._flow)
            force_rate = c.stiffness * (self._flow - qdot) - c.leakage * self._force
            self._force = np.clip(self._force + h * force_rate, -force_max, force_max)
            mean_force += self._force / c.internal_steps
        return mean_force


def make_actuator(config: ActuatorConfig, torque_limits: np.ndarray) -> Actuator:
    """Build the actuator model named by ``config.kind``."""
    if config.kind == "lag":
        return FirstOrderLagActuator(config.lag, torque_limits)
    if config.kind == "electric":
        return ElectricActuator(config.electric, torque_limits)
    if config.kind == "hydraulic":
        return HydraulicActuator(config.hydraulic, torque_limits)
    if config.kind == "robot":
        raise ConfigurationError(
            "actuator kind 'robot' stands for the robot's own actuators: resolve it with "
            "ActuatorConfig.for_robot(robot) (Plant.from_robot does) before building the plant"
        )
    return IdealActuator(torque_limits)


class TorqueLog:
    """Records desired and actual joint torques per control tick (paper Fig. 2).

    Rows are written into one preallocated array that doubles when full, so a tick appends
    without allocating.

    Args:
        joint_names: Names of the columns.
        capacity: Rows allocated up front.
    """

    def __init__(self, joint_names: tuple[str, ...], capacity: int = 4096) -> None:
        self.joint_names = joint_names
        self._rows = np.zeros((max(int(capacity), 1), 1 + 2 * len(joint_names)))
        self._n = 0

    def append(self, time: float, desired: np.ndarray, actual: np.ndarray) -> None:
        """Add one row: time [s], desired and actual torque [N m]."""
        if self._n == len(self._rows):
            self._rows = np.concatenate([self._rows, np.zeros_like(self._rows)])
        row = self._rows[self._n]
        n = len(self.joint_names)
        row[0] = time
        row[1 : 1 + n] = desired
        row[1 + n :] = actual
        self._n += 1

    def amend_desired(self, desired: np.ndarray) -> None:
        """Replace the desired torques of the last row [N m] (nothing without a row)."""
        if self._n:
            self._rows[self._n - 1, 1: 1 + len(desired)] = desired

    def __len__(self) -> int:
        return self._n

    @property
    def time(self) -> np.ndarray:
        """Times [s], shape (N,)."""
        return self._rows[: self._n, 0].copy()

    @property
    def desired(self) -> np.ndarray:
        """Desired torques [N m], shape (N, n_joints)."""
        return self._rows[: self._n, 1 : 1 + len(self.joint_names)].copy()

    @property
    def actual(self) -> np.ndarray:
        """Actual (applied, mean over the tick) torques [N m], shape (N, n_joints)."""
        return self._rows[: self._n, 1 + len(self.joint_names) :].copy()

    def rms_error(self) -> np.ndarray:
        """RMS of actual - desired per joint [N m]."""
        if not self._n:
            return np.zeros(len(self.joint_names))
        return np.sqrt(np.mean((self.actual - self.desired) ** 2, axis=0))


__all__ = [
    "ACTUATOR_KINDS",
    "Actuator",
    "ActuatorConfig",
    "ElectricActuator",
    "ElectricConfig",
    "FirstOrderLagActuator",
    "HydraulicActuator",
    "HydraulicConfig",
    "IdealActuator",
    "LagConfig",
    "TorqueLog",
    "make_actuator",
]
