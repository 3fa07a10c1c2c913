"""The closed loop of an experiment: plant -> sensors -> estimator -> controller -> actuators.

The controller only ever sees sensor readings through the estimator (and its own model of the
robot, which differs from the plant under real conditions); the plant's true state is read only
to log and to score (:mod:`hidyn.experiments.metrics`).

The balance tasks' CoM targets are kept relative to the support (the centre of the feet in
contact, from the controller's own kinematics), as on a real robot whose IMU-integrated base
position drifts (Sect. III-C): what the controller regulates is where the CoM is with respect to
its feet, not a world position it cannot observe.
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from hidyn.controller import Controller, build_stack
from hidyn.controller.controller import ControlOutput
from hidyn.errors import ConfigurationError, HidynError, SimulationError
from hidyn.model.robots import Robot, load_robot
from hidyn.sim import Conditions, Plant, PlantConfig, Sensors, make_estimator
from hidyn.sim.sensor_guard import GuardedSensors
from hidyn.tasks import CoMTask, MomentumTask

#: ticks between moves of the tracked objects (the log) out of the garbage collector's reach
_GC_FREEZE_TICKS = 1000

#: controllers selectable by name
CONTROLLERS = ("hidyn", "baseline")


@dataclass
class TickLog:
    """Per-tick records, as lists while running and arrays after :meth:`finish`."""

    t: list = field(default_factory=list)
    com: list = field(default_factory=list)            # true CoM [m]
    com_des: list = field(default_factory=list)        # desired CoM in the world [m]
    com_est: list = field(default_factory=list)        # the controller's CoM [m]
    com_vel: list = field(default_factory=list)        # true CoM velocity [m/s]
    momentum: list = field(default_factory=list)       # true centroidal momentum [N s, N m s]
    base_height: list = field(default_factory=list)
    tau_des: list = field(default_factory=list)
    tau_applied: list = field(default_factory=list)
    cop_pred: list = field(default_factory=list)       # {contact: (2,)} sole frame [m]
    cop_meas: list = field(default_factory=list)       # from the foot F/T sensors
    cop_true: list = field(default_factory=list)       # from the simulator's contact forces
    active: list = field(default_factory=list)         # active contacts
    push_force: list = field(default_factory=list)     # [N] world
    step_time: list = field(default_factory=list)      # controller wall time [s]
    step_cpu_time: list = field(default_factory=list)  # controller thread CPU time [s]
    mode: list = field(default_factory=list)
    qp_solves: list = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        """The numeric series as arrays (CoPs per foot as (T, 2) with NaN where absent)."""
        out = {}
        for key in ("t", "com", "com_des", "com_est", "com_vel", "momentum", "base_height",
                    "tau_des", "tau_applied", "push_force", "step_time", "step_cpu_time", "qp_solves"):
            out[key] = np.asarray(getattr(self, key), dtype=float)
        feet = sorted({k for d in self.cop_meas for k in d} | {k for d in self.cop_pred for k in d})
        for foot in feet:
            out[f"cop_true:{foot}"] = np.array([d.get(foot, (np.nan, np.nan)) for d in self.cop_true], float)
            out[f"cop_pred:{foot}"] = np.array([d.get(foot, (np.nan, np.nan)) for d in self.cop_pred], float)
            out[f"cop_meas:{foot}"] = np.array([d.get(foot, (np.nan, np.nan)) for d in self.cop_meas], float)
        return out


class ClosedLoop:
    """One robot in MuJoCo under given conditions, driven by one controller.

    Args:
        robot: robot name (or a Robot) for the controller's model.
        conditions: plant, sensor and estimator conditions.
        controller: "hidyn" or "baseline".
        stack: stack name for the hidyn controller.
        plant_config: overrides the conditions' plant config (e.g. to add a platform or block).
        formulation: "reduced" or "full".
        q0: initial configuration (default: the robot's reference posture).

    Raises:
        ConfigurationError: unknown controller.
    """

    def __init__(
        self,
        robot: str | Robot = "sarcos-lower-body",
        conditions: Conditions | None = None,
        controller: str = "hidyn",
        stack: str = "table2-balance",
        plant_config: PlantConfig | None = None,
        formulation: str = "reduced",
        q0: np.ndarray | None = None,
        stack_options: dict | None = None,
    ) -> None:
        if controller not in CONTROLLERS:
            raise ConfigurationError(f"unknown controller {controller!r}; use one of {CONTROLLERS}")
        self.robot = load_robot(robot) if isinstance(robot, str) else robot
        self.conditions = conditions or Conditions.real()
        self.plant = Plant.from_robot(self.robot, plant_config or self.conditions.plant)
        # a real robot's drivers sanity-check their readings: invalid values are bridged with
        # the last valid ones for a few ticks (hidyn.sim.sensor_guard.GuardedSensors)
        self.sensors = GuardedSensors(Sensors(self.plant, self.conditions.sensors))
        self.estimator = make_estimator(self.conditions.estimator, self.robot.model,
                                        [c.frame for c in self.robot.contacts], self.plant.imu_in_base())
        self.controller_kind = controller
        if controller == "hidyn":
            self.stack = build_stack(stack, self.robot, **(stack_options or {}))
            self.controller = Controller(self.robot, self.stack, formulation=formulation)  # type: ignore[arg-type]
        else:
            from hidyn.controller.baseline import BaselineController

            self.stack = None
            self.controller = BaselineController(self.robot, formulation=formulation)  # type: ignore[arg-type]
        self.q0 = np.array(self.robot.reference_q if q0 is None else q0, dtype=float)
        self.log = TickLog()
        self.dt = self.plant.config.control_dt
        self.tick = 0
        self.com_offset: np.ndarray | None = None  # desired CoM - support centre [m]
        self.com_velocity_des = np.zeros(3)
        self.com_acceleration_des = np.zeros(3)
        self.last_output: ControlOutput | None = None
        self._pin_data = self.robot.model.createData()
        self.on_tick: list[Callable[[ClosedLoop, float], None]] = []
        self.wall_time = 0.0
        self.faults = None  # the injected FaultConfig, if any (hidyn.sim.faults)
        self.estimator_faults = 0
        self.last_estimator_problem = ""
        self._last_estimate = (self.q0.copy(), np.zeros(self.robot.model.nv))
        self._target_bias: np.ndarray | None = None

    # ------------------------------------------------------------------ set-up
    def reset(self) -> None:
        """Put the robot at q0, start the actuators at the controller's standing torques."""
        self.plant.reset(self.q0)
        self.sensors.reset()
        self.estimator.reset(self.q0)
        v0 = np.zeros(self.robot.model.nv)
        out = self.controller.step(self.q0, v0, 0.0)
        self.com_offset = self.controller.state.com - self.support_center()
        self.plant.reset(self.q0, tau=out.tau)
        self.sensors.reset()
        self.estimator.reset(self.q0)
        self.tick = 0

    def support_center(self) -> np.ndarray:
        """Centre of the active contact frames in the controller's (estimated) kinematics [m]."""
        state = self.controller.state
        points = [state.frame_placement(state.contact_frame(c)).translation
                  for c in self.controller.active_contacts]
        return np.mean(points, axis=0) if points else state.com.copy()

    def support_velocity(self) -> np.ndarray:
        """Linear velocity of the support centre in the controller's estimate [m/s].

        The feet in contact do not move, so whatever velocity the estimate gives them is the
        estimator's error; adding it to the desired CoM velocity makes the damping act on the CoM
        velocity relative to the feet (a uniform base-velocity error cancels, and it changes no
        angular momentum about the CoM).
        """
        state = self.controller.state
        vels = [state.frame_velocity(state.contact_frame(c))[:3] for c in self.controller.active_contacts]
        return np.mean(vels, axis=0) if vels else np.zeros(3)

    def balance_task(self):
        """The task that carries the CoM target (momentum or CoM task), or None."""
        if self.stack is None:
            return None
        for task in self.stack:
            if isinstance(task, (MomentumTask, CoMTask)):
                return task
        return None

    def set_com_target(self, offset: np.ndarray, velocity: np.ndarray | None = None,
                       acceleration: np.ndarray | None = None) -> None:
        """Desired CoM relative to the support centre [m] (and its derivatives, world axes)."""
        self.com_offset = np.asarray(offset, dtype=float).copy()
        self.com_velocity_des = np.zeros(3) if velocity is None else np.asarray(velocity, float)
        self.com_acceleration_des = np.zeros(3) if acceleration is None else np.asarray(acceleration, float)

    def _apply_com_target(self) -> np.ndarray:
        com_des = self.support_center() + self.com_offset
        vcom_des = self.support_velocity() + self.com_velocity_des
        task = self.balance_task()
        if isinstance(task, MomentumTask):
            task.com_des = com_des
            h_des = np.zeros(6)
            h_des[:3] = self.controller.state.mass * vcom_des
            task.h_des = h_des
            hdot = np.zeros(6)
            hdot[:3] = self.controller.state.mass * self.com_acceleration_des
            task.hdot_des = hdot
        elif isinstance(task, CoMTask):
            task.com_des = com_des
            task.vcom_des = vcom_des
            task.acom_des = self.com_acceleration_des
        elif self.stack is None and hasattr(self.controller, "com_des"):
            self.controller.com_des = com_des
        return com_des

    # -------------------------------------------------------------------- loop
    def step(self) -> ControlOutput:
        """One control tick."""
        t = self.tick * self.dt
        for hook in self.on_tick:
            hook(self, t)
        readings = self.sensors.read()
        q, v = self._estimate(readings)
        com_des = self._apply_com_target()
        t0, c0 = time.perf_counter(), time.thread_time()
        out = self.controller.step(q, v, t)
        # wall time, and thread CPU time (which preemption by other processes does not inflate)
        times = (time.perf_counter() - t0, time.thread_time() - c0)
        applied = self.plant.step(out.tau)
        self.last_output = out
        self._record(t, out, readings, com_des, times, applied)
        self.tick += 1
        return out

    def _estimate(self, readings) -> tuple[np.ndarray, np.ndarray]:
        """The estimator's (q, v); a failed or non-finite update keeps the last estimate and
        restarts the estimator from it, so one bad reading cannot poison it for good."""
        try:
            q, v = self.estimator.update(readings)
            if np.isfinite(q).all() and np.isfinite(v).all():
                self._last_estimate = (q, v)
                return q, v
            problem = "non-finite estimate"
        except HidynError as e:
            problem = f"{type(e).__name__}: {e}"
        self.estimator_faults += 1
        self.last_estimator_problem = problem
        q, v = self._last_estimate
        self.estimator.reset(q, v)
        return q.copy(), v.copy()

    def run(self, duration: float, stop: Callable[[ClosedLoop], str] | None = None) -> str:
        """Run for ``duration`` [s]; returns a non-empty reason if ``stop`` ended it early."""
        start = time.perf_counter()
        ticks = round(duration / self.dt)
        reason = ""
        try:
            for k in range(ticks):
                if k % _GC_FREEZE_TICKS == 0:
                    # the log grows by a few tracked objects per tick; full collections over
                    # it stalled a tick for ~30 ms of CPU time after a minute of logging
                    gc.freeze()
                self.step()
                if stop is not None:
                    reason = stop(self)
                    if reason:
                        break
        except SimulationError as e:
            reason = f"simulation error: {e}"
        finally:
            gc.unfreeze()  # back to the collector: nothing outlives the run uncollected
        self.wall_time += time.perf_counter() - start
        return reason

    def _record(self, t, out, readings, com_des, times, applied) -> None:
        log = self.log
        q_true, v_true = self.plant.true_q(), self.plant.true_v()
        pin.computeCentroidalMomentum(self.robot.model, self._pin_data, q_true, v_true)
        log.t.append(t)
        log.com.append(self.plant.com().copy())
        log.com_vel.append(self.plant.com_velocity().copy())
        log.momentum.append(np.array(self._pin_data.hg.vector))
        # the target as the plant sees it: the true support centre plus the commanded offset
        # Expressed from the true feet, and anchored at the true CoM of the first tick: the
        # controller's model misses mass (model error), so its idea of where the CoM sits over
        # the feet is off by a constant; the desired *motion* is what is scored.
        soles = [self.plant.sole_pose(self.robot.contact(c).frame).translation
                 for c in self.controller.active_contacts]
        target = (np.mean(soles, axis=0) + self.com_offset) if soles else com_des.copy()
        if self._target_bias is None:
            self._target_bias = self.plant.com() - target
        log.com_des.append(target + self._target_bias)
        log.com_est.append(self.controller.state.com.copy())
        log.base_height.append(q_true[2])
        log.tau_des.append(out.tau.copy())
        log.tau_applied.append(np.asarray(applied).copy())
        log.cop_pred.append({c: p.copy() for c, p in out.cop.items()})
        meas = {}
        # a CoP is measured only on a foot carrying load (5 % of the weight): on an unloading
        # foot the F/T noise divided by a few newtons is no centre of pressure
        loaded = max(self.plant.config.contact_threshold, 0.05 * self.robot.total_mass * 9.81)
        for contact in self.robot.contacts:
            w = readings.foot_wrench.get(contact.frame)
            if w is not None and w[2] > loaded:
                meas[contact.name] = np.array([-w[4] / w[2], w[3] / w[2]])
        log.cop_meas.append(meas)
        true = {}
        for contact in self.robot.contacts:
            w = self.plant.foot_wrench(contact.frame, local=True)  # sole frame, about its origin
            if w[2] > loaded:
                true[contact.name] = np.array([-w[4] / w[2], w[3] / w[2]])
        log.cop_true.append(true)
        log.active.append(tuple(self.controller.active_contacts))
        log.push_force.append(self.plant.push_force())
        log.step_time.append(times[0])
        log.step_cpu_time.append(times[1])
        log.mode.append(out.mode)
        log.qp_solves.append(out.solution.qp_solves if out.solution is not None else 0)
