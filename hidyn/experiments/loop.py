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

import math
import time
from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from hidyn.controller import Controller, build_stack
from hidyn.controller.controller import ControlOutput
from hidyn.errors import ConfigurationError, HidynError, SimulationError
from hidyn.experiments.log_rows import record_com_target, record_plant_row
from hidyn.experiments.parallel import ParallelOptions
from hidyn.experiments.scheduling import FifoScheduling
from hidyn.model.robots import Robot, load_robot
from hidyn.sim import Conditions, Plant, PlantConfig, Sensors, make_estimator
from hidyn.sim.estimation import LoadCalibration
from hidyn.sim.robot_io import InProcessRobot
from hidyn.sim.sensor_guard import GuardedSensors
from hidyn.tasks import CoMTask, MomentumTask

#: controllers selectable by name
CONTROLLERS = ("hidyn", "baseline")


def plant_side(stop: Callable) -> Callable:
    """Declare that a stop condition of :meth:`ClosedLoop.run` reads only the plant, the log,
    ``loop.tick`` and ``loop.dt`` (no controller state), so the two-process loop may evaluate
    it with the plant (:mod:`hidyn.experiments.parallel`). An optional ``stop.prepare(loop)``,
    called there right after the plant's step, may compute ahead what the call will read."""
    stop.hidyn_plant_side = True  # type: ignore[attr-defined]
    return stop


def controller_side(hook: Callable) -> Callable:
    """Declare that an ``on_tick`` hook touches only the controller side (e.g. a CoM target
    through :meth:`ControlSide.set_com_target`), so the two-process loop may run it with the
    controller, before the tick's control step (:mod:`hidyn.experiments.parallel`)."""
    hook.hidyn_side = "controller"  # type: ignore[attr-defined]
    return hook


class _Column(Sequence):
    """Read-only view of the filled rows of one preallocated log array (indexable like the
    lists the log used to hold; ``np.asarray`` gives the rows without a copy)."""

    __slots__ = ("_data", "_n")

    def __init__(self, data: np.ndarray, n: int) -> None:
        self._data, self._n = data, n

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, index):
        return self._data[: self._n][index]

    def __array__(self, dtype=None, copy=None):
        return np.asarray(self._data[: self._n], dtype=dtype)


class _Modes(Sequence):
    """The controller modes per tick, stored as small integer codes."""

    __slots__ = ("_codes", "_n", "_names")

    def __init__(self, codes: np.ndarray, names: list[str], n: int) -> None:
        self._codes, self._names, self._n = codes, names, n

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, index):
        codes = self._codes[: self._n][index]
        if isinstance(index, slice):
            return [self._names[c] for c in codes]
        return self._names[codes]

    def count(self, value) -> int:
        if value not in self._names:
            return 0
        return int(np.count_nonzero(self._codes[: self._n] == self._names.index(value)))


class _PerContact(Sequence):
    """Per-tick {contact: value} views of a (T, contacts, ...) array (NaN rows are absent)."""

    __slots__ = ("_data", "_n", "_names")

    def __init__(self, data: np.ndarray, names: tuple[str, ...], n: int) -> None:
        self._data, self._names, self._n = data, names, n

    def __len__(self) -> int:
        return self._n

    def _row(self, k: int):
        row = self._data[k]
        if row.dtype == bool:
            return tuple(name for name, on in zip(self._names, row) if on)
        return {name: row[j].copy() for j, name in enumerate(self._names) if not np.isnan(row[j, 0])}

    def __getitem__(self, index):
        if isinstance(index, slice):
            return [self._row(k) for k in range(self._n)[index]]
        return self._row(range(self._n)[index])


#: the numeric series of the log and their width (None: a scalar per tick; "na": one per joint)
_SERIES: dict[str, int | str | None] = {
    "t": None, "com": 3, "com_des": 3, "com_est": 3, "com_vel": 3, "momentum": 6,
    "base_height": None, "tau_des": "na", "tau_applied": "na", "push_force": 3,
    "step_time": None, "step_cpu_time": None, "qp_solves": None,
}


class LogMarker(NamedTuple):
    """Where a :class:`TickLog` stood: its rows, which contacts had a CoP, how many modes
    had a code."""

    rows: int
    cop_seen: np.ndarray
    modes: int


class TickLog:
    """Per-tick records in arrays preallocated for the run (nothing grows inside the loop).

    :meth:`ClosedLoop.run` reserves the rows of its ticks before the first one, so no array
    is allocated and no object the garbage collector tracks is created by the log while the
    loop runs; a tick recorded beyond the reserve (``ClosedLoop.step`` called on its own)
    doubles the capacity. The series read like the lists they replace (``log.t[-1]``,
    ``len(log.mode)``, ``log.mode.count("ok")``, ``np.asarray(log.tau_des)``); CoPs per
    contact in the sole frame [m] (NaN where absent) and the measured normal force of each
    measured CoP (``cop_meas_fz`` [N], the F/T reading's), the true CoM [m] and momentum
    [N s, N m s], the desired CoM in the world [m], the controller's CoM [m], the controller's
    wall and thread CPU times [s].

    Args:
        contacts: the robot's contact names (the columns of the CoPs and the active flags).
        na: number of actuated joints.
        capacity: rows allocated up front.
    """

    def __init__(self, contacts: Sequence[str], na: int, capacity: int = 0) -> None:
        self.contacts = tuple(contacts)
        self.na = int(na)
        self.n = 0
        self._capacity = 0
        self._data: dict[str, np.ndarray] = {}
        self._mode_names: list[str] = []
        self._cop_seen = np.zeros(len(self.contacts), dtype=bool)  # in a prediction or a measurement
        self._inputs: dict[str, int] = {}  # raw series that deferred ones are computed from
        self._deferred: dict[str, tuple[tuple[str, ...], Callable[..., np.ndarray]]] = {}
        self._computed: dict[str, int] = {}  # deferred series: rows computed so far
        self._allocate(max(int(capacity), 1))

    def defer(self, key: str, inputs: dict[str, int],
              compute: Callable[..., np.ndarray]) -> None:
        """Compute series ``key`` from raw per-tick series only when it is read.

        The loop then writes the raw series ``inputs`` (name: width; e.g. the plant's qpos and
        qvel) and no longer ``key``; reading ``key`` (as an attribute, :meth:`array` or
        :meth:`arrays`) first fills its rows not computed yet with ``compute(*raw rows)``, the
        same function of the same numbers as in the tick, so the values are those the tick
        would have written. Call before the first tick.
        """
        if self.n:
            raise ConfigurationError(f"defer {key!r} before the first tick (the log has {self.n})")
        if key not in _SERIES:
            raise ConfigurationError(f"unknown series {key!r}; series are {list(_SERIES)}")
        self._inputs.update({name: int(width) for name, width in inputs.items()})
        self._deferred[key] = (tuple(inputs), compute)
        self._computed[key] = 0
        self._allocate(self._capacity)

    def _compute(self, key: str) -> None:
        names, compute = self._deferred[key]
        out, inputs = self._data[key], [self._data[name] for name in names]
        for k in range(self._computed[key], self.n):
            out[k] = compute(*(x[k] for x in inputs))
        self._computed[key] = self.n

    def _allocate(self, capacity: int) -> None:
        nc = len(self.contacts)
        shapes: dict[str, tuple[tuple[int, ...], object, object]] = {}
        for key, width in _SERIES.items():
            cols = () if width is None else ((self.na if width == "na" else width),)
            shapes[key] = ((capacity, *cols), float, 0.0)
        for key, width in self._inputs.items():
            shapes[key] = ((capacity, width), float, 0.0)
        for key in ("cop_pred", "cop_meas", "cop_true"):
            shapes[key] = ((capacity, nc, 2), float, np.nan)
        shapes["cop_meas_fz"] = ((capacity, nc), float, np.nan)
        shapes["active"] = ((capacity, nc), bool, False)
        shapes["mode"] = ((capacity,), np.int16, 0)
        for key, (shape, dtype, fill) in shapes.items():
            new = np.full(shape, fill, dtype=dtype)
            if key in self._data:
                new[: self.n] = self._data[key][: self.n]
            self._data[key] = new
        self._capacity = capacity

    def reserve(self, rows: int) -> None:
        """Make room for ``rows`` more ticks (call before a loop, not inside it)."""
        if self.n + rows > self._capacity:
            self._allocate(self.n + rows)

    def share_memory(self) -> None:
        """Move every array into one anonymous shared mapping, which a process forked
        afterwards writes into too (:mod:`hidyn.experiments.parallel`: each side its columns).
        The next growth of the log moves it back to private memory."""
        import mmap

        sizes = {key: a.nbytes for key, a in self._data.items()}
        buffer = mmap.mmap(-1, max(sum(-(-n // 64) * 64 for n in sizes.values()), 1))
        offset = 0
        for key, a in self._data.items():
            shared = np.frombuffer(buffer, a.dtype, a.size, offset).reshape(a.shape)
            shared[...] = a
            self._data[key] = shared
            offset += -(-sizes[key] // 64) * 64

    def next_row(self) -> int:
        """The index of the row to fill for a new tick (doubling the capacity when full)."""
        if self.n == self._capacity:
            self._allocate(2 * self._capacity)
        self.n += 1
        return self.n - 1

    def columns(self) -> dict[str, np.ndarray]:
        """Every series' full preallocated array by name, to write a tick's row into: valid
        until the next :meth:`next_row` that grows the log; a deferred series' rows are not
        computed here (read those with :meth:`array`)."""
        return self._data

    def array(self, key: str) -> np.ndarray:
        """The full preallocated array of one series (rows beyond :attr:`n` are unused)."""
        if key in self._deferred and self._computed[key] < self.n:
            self._compute(key)
        return self._data[key]

    def ends_with_mode(self, mode: str, ticks: int) -> bool:
        """Whether the last ``ticks`` ticks (at least that many logged) all had ``mode``."""
        n = self.n
        if n < ticks or mode not in self._mode_names:
            return False
        codes = self._data["mode"]
        code = self._mode_names.index(mode)
        if codes[n - 1] != code:  # the common case, in one comparison
            return False
        return bool((codes[n - ticks: n] == code).all())

    def mode_code(self, mode: str) -> int:
        """The integer code of a controller mode (a new mode gets the next code)."""
        try:
            return self._mode_names.index(mode)
        except ValueError:
            self._mode_names.append(mode)
            return len(self._mode_names) - 1

    def mark_cop(self, contact_index: int) -> None:
        self._cop_seen[contact_index] = True

    @property
    def mode_count(self) -> int:
        """How many controller modes have a code (:meth:`mode_code`)."""
        return len(self._mode_names)

    def mode_name(self, code: int) -> str:
        """The controller mode of integer ``code``."""
        return self._mode_names[code]

    def marker(self) -> LogMarker:
        """Where the log stands, for :meth:`undo`."""
        return LogMarker(self.n, self._cop_seen.copy(), len(self._mode_names))

    def undo(self, marker: LogMarker) -> None:
        """Take back every row recorded since :meth:`marker` gave ``marker`` (their cells
        back to the fill values, the CoPs seen and the modes named as they were then)."""
        row, cop_seen, modes = marker
        for key, array in self._data.items():
            array[row:self.n] = np.nan if key.startswith("cop_") else 0
        self.n = row
        self._cop_seen[:] = cop_seen
        del self._mode_names[modes:]

    def __getattr__(self, key: str):
        data = self.__dict__.get("_data")
        if data is None or key not in data:
            raise AttributeError(key)
        if key == "mode":
            return _Modes(data["mode"], self._mode_names, self.n)
        if key in self._deferred and self._computed[key] < self.n:
            self._compute(key)
        if key in ("cop_pred", "cop_meas", "cop_true", "active"):
            return _PerContact(data[key], self.contacts, self.n)
        return _Column(data[key], self.n)

    def arrays(self) -> dict[str, np.ndarray]:
        """The numeric series as arrays (CoPs per foot as (T, 2) with NaN where absent, the
        measured CoPs' normal forces per foot as (T,))."""
        n = self.n
        out = {}
        for key in self._deferred:
            self.array(key)
        for key in _SERIES:
            out[key] = self._data[key][:n].copy() if n else np.zeros(0)
        for j in np.argsort(self.contacts):
            if not self._cop_seen[j]:
                continue
            foot = self.contacts[j]
            for key in ("cop_true", "cop_pred", "cop_meas", "cop_meas_fz"):
                out[f"{key}:{foot}"] = self._data[key][:n, j].copy()
        return out


class ControlSide:
    """What runs on the controller's computer: the estimator, the controller and the CoM
    target kept relative to the support; it sees sensor readings only.

    Used by :class:`ClosedLoop` (plant in the same process) and by
    :class:`hidyn.experiments.realtime.WallClockRunner` (a robot driver behind
    :class:`hidyn.sim.robot_io.RobotInterface`).

    Args:
        robot: robot name (or a Robot) for the controller's model.
        conditions: the estimator's conditions (``conditions.estimator``).
        controller: "hidyn" or "baseline".
        stack: stack name for the hidyn controller.
        formulation: "reduced" or "full".
        q0: initial configuration (default: the robot's reference posture).
        imu_in_base: placement of the IMU in the base frame (the robot's description).

    Raises:
        ConfigurationError: unknown controller.
    """

    def __init__(
        self,
        robot: str | Robot = "sarcos-lower-body",
        conditions: Conditions | None = None,
        controller: str = "hidyn",
        stack: str = "table2-balance",
        formulation: str = "reduced",
        q0: np.ndarray | None = None,
        stack_options: dict | None = None,
        imu_in_base: pin.SE3 | None = None,
    ) -> None:
        if controller not in CONTROLLERS:
            raise ConfigurationError(f"unknown controller {controller!r}; use one of {CONTROLLERS}")
        self.robot = load_robot(robot) if isinstance(robot, str) else robot
        self.conditions = conditions or Conditions.real()
        self.estimator = make_estimator(self.conditions.estimator, self.robot.model,
                                        [c.frame for c in self.robot.contacts],
                                        pin.SE3.Identity() if imu_in_base is None else imu_in_base)
        self.controller_kind = controller
        if controller == "hidyn":
            self.stack = build_stack(stack, self.robot, **(stack_options or {}))
            self.controller = Controller(self.robot, self.stack, formulation=formulation)  # type: ignore[arg-type]
        else:
            from hidyn.controller.baseline import BaselineController

            self.stack = None
            self.controller = BaselineController(self.robot, formulation=formulation)  # type: ignore[arg-type]
        self.q0 = np.array(self.robot.reference_q if q0 is None else q0, dtype=float)
        self.com_offset: np.ndarray | None = None  # desired CoM - support centre [m]
        self.com_velocity_des = np.zeros(3)
        self.com_acceleration_des = np.zeros(3)
        self.last_output: ControlOutput | None = None
        self.estimator_faults = 0
        self.last_estimator_problem = ""
        self._last_estimate = (self.q0.copy(), np.zeros(self.robot.model.nv))
        self._contact_index = {c.name: j for j, c in enumerate(self.robot.contacts)}
        # an unmodelled weight, estimated at the start and fed forward (hidyn.sim.estimation)
        self.load = LoadCalibration(self.robot.total_mass,
                                    self.conditions.estimator.load_calibration_time)
        #: the plant's contact threshold [N] (a floor for the loaded-foot threshold)
        self.contact_threshold = 0.0
        self._five_percent_weight = 0.05 * self.robot.total_mass * 9.81  # [N]
        self._carries_com: dict[type, bool] = {}
        #: a step-recovery supervisor run before each controller tick
        #: (:class:`hidyn.controller.step_recovery.StepRecovery`), or None
        self.recovery = None
        self._balance: tuple[int, object] | None = None  # (stack revision, balance task)
        # (state, contacts, their live position and linear-velocity views): see _support_views
        self._support: tuple | None = None
        self._rotations: tuple | None = None  # (state, contacts, sole rotations): _sole_rotations

    def start(self, q0: np.ndarray, dt: float | None = None) -> ControlOutput:
        """The standing command at ``q0`` (one controller step at rest); sets the CoM target
        relative to the support from it and restarts the estimator at ``q0``; with the loop's
        period ``dt`` [s] (default: this loop's ``dt``, if it has one) the estimator computes
        what depends on the period now, not in the first tick."""
        self.estimator.reset(q0)
        out = self.controller.step(q0, np.zeros(self.robot.model.nv), 0.0)
        self.com_offset = self.controller.state.com - self.support_center()
        self.estimator.reset(q0)
        dt = getattr(self, "dt", None) if dt is None else dt
        prepare = getattr(self.estimator, "prepare", None)  # the period's constants, not in tick 1
        if prepare is not None and dt is not None:
            prepare(dt)
        self._last_estimate = (np.array(q0, dtype=float), np.zeros(self.robot.model.nv))
        self.load.reset()
        if self.recovery is not None:
            self.recovery.reset()
        return out

    def control(self, readings, t: float) -> tuple[ControlOutput, np.ndarray, tuple[float, float]]:
        """One controller tick from sensor readings: (output, desired CoM [m], (wall, CPU) [s])."""
        q, v = self._estimate(readings)
        if not self.load.finished(readings.time) and self.controller.state.is_updated:
            self.load.update(readings, self._sole_rotations())
        if self.recovery is not None:
            self._recovery_tick(readings, t)
        com_des = self._apply_com_target()
        t0, c0 = time.perf_counter(), time.thread_time()
        out = self.controller.step(q, v, t)
        # wall time, and thread CPU time (which preemption by other processes does not inflate)
        times = (time.perf_counter() - t0, time.thread_time() - c0)
        self.last_output = out
        # the planned accelerations drive the estimator's joint observer, if it has one
        self.estimator.set_planned_acceleration(out.qdd)
        return out, com_des, times

    def _recovery_tick(self, readings, t: float) -> None:
        """Run the step-recovery supervisor; a contact change keeps the world CoM target (and
        its velocity) where it was, and the supervisor's CoM request replaces it."""
        recovery = self.recovery
        before = self.controller.active_contacts
        target = self.support_center() + self.com_offset
        velocity = self.support_velocity() + self.com_velocity_des
        forces = {}
        for c in self.robot.contacts:
            w = readings.foot_wrench.get(c.frame)
            if w is not None:
                forces[c.name] = float(w[2])
        recovery.update(t, forces, target, self.last_output)
        if self.controller.active_contacts != before:
            self.com_offset = target - self.support_center()
            self.com_velocity_des = velocity - self.support_velocity()
        request = recovery.com_request
        if request is not None:
            self.com_offset = request[0] - self.support_center()
            self.com_velocity_des = request[1] - self.support_velocity()
            self.com_acceleration_des = np.array(request[2], dtype=float)

    def support_center(self) -> np.ndarray:
        """Centre of the active contact frames in the controller's (estimated) kinematics [m]."""
        state = self.controller.state
        contacts = self.controller.active_contacts
        if not contacts:
            return state.com.copy()
        total = np.zeros(3)
        for c in contacts:  # a plain sum: np.mean of a few small arrays costs ~10 us a call
            total += state.frame_translation(c)
        return total / len(contacts)

    def support_velocity(self) -> np.ndarray:
        """Linear velocity of the support centre in the controller's estimate [m/s].

        The feet in contact do not move, so whatever velocity the estimate gives them is the
        estimator's error; adding it to the desired CoM velocity makes the damping act on the CoM
        velocity relative to the feet (a uniform base-velocity error cancels, and it changes no
        angular momentum about the CoM).
        """
        state = self.controller.state
        contacts = self.controller.active_contacts
        total = np.zeros(3)
        for c in contacts:
            total += state.frame_velocity(state.contact_frame(c))[:3]
        return total / len(contacts) if contacts else total

    def balance_task(self):
        """The task that carries the CoM target (momentum or CoM task), or None."""
        if self.stack is None:
            return None
        cached = self._balance
        if cached is not None and cached[0] == self.stack.revision:
            return cached[1]
        carries = self._carries_com  # task type -> whether it carries the CoM target
        found = None
        for task in self.stack:
            kind = carries.get(type(task))
            if kind is None:
                kind = carries[type(task)] = isinstance(task, (MomentumTask, CoMTask))
            if kind:
                found = task
                break
        self._balance = (self.stack.revision, found)  # until the stack is edited
        return found

    def set_com_target(self, offset: np.ndarray, velocity: np.ndarray | None = None,
                       acceleration: np.ndarray | None = None) -> None:
        """Desired CoM relative to the support centre [m] (and its derivatives, world axes)."""
        self.com_offset = np.asarray(offset, dtype=float).copy()
        self.com_velocity_des = np.zeros(3) if velocity is None else np.asarray(velocity, float)
        self.com_acceleration_des = np.zeros(3) if acceleration is None else np.asarray(acceleration, float)

    def _support_views(self) -> tuple:
        """``(state, contacts, positions, velocities)``: the active contacts' world positions
        [m] and linear velocities [m/s] in the controller's state as live views (updated in
        place by each state update), made again when the contact set or the state changes."""
        state = self.controller.state
        contacts = self.controller.active_contacts
        cached = self._support
        if cached is None or cached[0] is not state or cached[1] is not contacts:
            cached = self._support = (
                state, contacts, tuple(state.frame_translation(c) for c in contacts),
                tuple(state.frame_velocity(state.contact_frame(c))[:3] for c in contacts))
        return cached

    def _sole_rotations(self) -> dict[str, np.ndarray]:
        """F/T frame -> world rotation of the active contacts' soles in the controller's state,
        in the robot's contact order, as live read-only views (updated in place by each state
        update), made again when the contact set or the state changes."""
        state = self.controller.state
        contacts = self.controller.active_contacts
        cached = self._rotations
        if cached is None or cached[0] is not state or cached[1] is not contacts:
            cached = self._rotations = (state, contacts, {
                c.frame: state.frame_rotation(c.name) for c in self.robot.contacts
                if c.name in contacts})
        return cached[2]

    def _apply_com_target(self) -> np.ndarray:
        """Set the balance task's CoM target from the support and the offset; returns the
        desired CoM [m] (a new array).

        The numbers of :meth:`support_center` + ``com_offset`` and :meth:`support_velocity` +
        ``com_velocity_des`` (summed in the same order, in Python floats: the same IEEE
        operations as numpy's on the arrays, without a numpy call per operation, ~1 us each
        on small arrays), written into the task's own target arrays (the ones its setters copy
        into and the stack's compiled plan reads); anything else (another controller, an
        offset that is not a 3-vector, a non-finite target) takes the validated setters.
        """
        task = self.balance_task()
        offset, velocity = self.com_offset, self.com_velocity_des
        acceleration = self.com_acceleration_des
        if (task is None or type(offset) is not np.ndarray or offset.shape != (3,)
                or type(velocity) is not np.ndarray or velocity.shape != (3,)
                or type(acceleration) is not np.ndarray or acceleration.shape != (3,)):
            return self._apply_com_target_general(task)
        com = task.com_des
        if com is None:  # not set or captured yet: the setter makes the array
            return self._apply_com_target_general(task)
        state, _, positions, velocities = self._support_views()
        if positions:
            x = y = z = vx = vy = vz = 0.0
            for p, w in zip(positions, velocities):
                px, py, pz = p.tolist()
                wx, wy, wz = w.tolist()
                x += px
                y += py
                z += pz
                vx += wx
                vy += wy
                vz += wz
            n = len(positions)
            x, y, z, vx, vy, vz = x / n, y / n, z / n, vx / n, vy / n, vz / n
        else:
            x, y, z = state.com.tolist()
            vx = vy = vz = 0.0
        ox, oy, oz = offset.tolist()
        dx, dy, dz = velocity.tolist()
        ax, ay, az = acceleration.tolist()
        x, y, z, vx, vy, vz = x + ox, y + oy, z + oz, vx + dx, vy + dy, vz + dz
        force = self.load.force
        # finite exactly when every term is (or overflowed: the setters look closer)
        if not math.isfinite(x + y + z + vx + vy + vz + ax + ay + az + force):
            return self._apply_com_target_general(task)
        com[0], com[1], com[2] = x, y, z
        if isinstance(task, MomentumTask):
            m = state.mass
            h = task.h_des
            h[0], h[1], h[2], h[3], h[4], h[5] = m * vx, m * vy, m * vz, 0.0, 0.0, 0.0
            hdot = task.hdot_des
            # + the unmodelled weight (0 unless calibrated)
            hdot[0], hdot[1], hdot[2] = m * ax, m * ay, m * az + force
            hdot[3], hdot[4], hdot[5] = 0.0, 0.0, 0.0
        else:
            vcom, acom = task.vcom_des, task.acom_des
            vcom[0], vcom[1], vcom[2] = vx, vy, vz
            acom[0], acom[1], acom[2] = ax, ay, az
        return com.copy()

    def _apply_com_target_general(self, task) -> np.ndarray:
        """:meth:`_apply_com_target` for any controller and any offset (fresh arrays)."""
        com_des = self.support_center() + self.com_offset
        vcom_des = self.support_velocity() + self.com_velocity_des
        if isinstance(task, MomentumTask):
            task.com_des = com_des
            h_des = np.zeros(6)
            h_des[:3] = self.controller.state.mass * vcom_des
            task.h_des = h_des
            hdot = np.zeros(6)
            hdot[:3] = self.controller.state.mass * self.com_acceleration_des
            hdot[2] += self.load.force  # the unmodelled weight (0 unless calibrated)
            task.hdot_des = hdot
        elif isinstance(task, CoMTask):
            task.com_des = com_des
            task.vcom_des = vcom_des
            task.acom_des = self.com_acceleration_des
        elif self.stack is None and hasattr(self.controller, "com_des"):
            self.controller.com_des = com_des
        return com_des

    def _estimate(self, readings) -> tuple[np.ndarray, np.ndarray]:
        """The estimator's (q, v); a failed or non-finite update keeps the last estimate and
        restarts the estimator from it, so one bad reading cannot poison it for good."""
        try:
            q, v = self.estimator.update(readings)
            # x . x + y . y is finite exactly when every entry is (or overflowed: look closer)
            if math.isfinite(q.dot(q) + v.dot(v)) or (np.isfinite(q).all() and np.isfinite(v).all()):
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

    def loaded_threshold(self) -> float:
        """Normal force [N] above which a foot's CoP counts as measured (5 % of the weight).

        On an unloading foot the F/T noise divided by a few newtons is no centre of pressure.
        """
        return max(self.contact_threshold, self._five_percent_weight)

    def record_control(self, log: TickLog, t: float, out: ControlOutput, readings,
                       times: tuple[float, float], loaded: float | None = None) -> int:
        """Fill the controller's side of a new log row (no allocation); returns the row.

        ``loaded``: :meth:`loaded_threshold`, if the caller has it already.
        """
        k = log.next_row()
        a = log.columns()
        a["t"][k] = t
        a["com_est"][k] = self.controller.state.com
        a["tau_des"][k] = out.tau
        index = self._contact_index
        cop_pred = a["cop_pred"][k]
        for c, p in out.cop.items():
            j = index[c]
            cop_pred[j] = p
            log.mark_cop(j)
        cop_meas, cop_fz = a["cop_meas"][k], a["cop_meas_fz"][k]
        if loaded is None:
            loaded = self.loaded_threshold()
        for j, contact in enumerate(self.robot.contacts):
            w = readings.foot_wrench.get(contact.frame)
            if w is not None and w[2] > loaded:
                cop_meas[j, 0] = -w[4] / w[2]
                cop_meas[j, 1] = w[3] / w[2]
                cop_fz[j] = w[2]
                log.mark_cop(j)
        active = a["active"][k]
        for c in self.controller.active_contacts:
            active[index[c]] = True
        a["step_time"][k] = times[0]
        a["step_cpu_time"][k] = times[1]
        a["mode"][k] = log.mode_code(out.mode)
        a["qp_solves"][k] = out.solution.qp_solves if out.solution is not None else 0
        return k


def _check_parallel_options(options, name: str = "parallel_options") -> None:
    if options is not None and not isinstance(options, ParallelOptions):
        raise ConfigurationError(f"{name} must be a hidyn.experiments.parallel.ParallelOptions, "
                                 f"got {type(options).__name__} {options!r}")


class ClosedLoop(ControlSide):
    """One robot in MuJoCo under given conditions, driven by one controller.

    The plant is reached through :class:`hidyn.sim.robot_io.InProcessRobot` (``self.io``), the
    robot interface a driver in another process implements too; ``plant`` and ``sensors`` are
    its plant and sensor chain (fault injectors replace them).

    Args:
        robot: robot name (or a Robot) for the controller's model.
        conditions: plant, sensor and estimator conditions.
        controller: "hidyn" or "baseline".
        stack: stack name for the hidyn controller.
        plant_config: overrides the conditions' plant config (e.g. to add a platform or block).
        formulation: "reduced" or "full".
        q0: initial configuration (default: the robot's reference posture).
        parallel_options: how a two-process run runs (:attr:`parallel_options`; None: the
            defaults).

    Raises:
        ConfigurationError: unknown controller; ``parallel_options`` not a
            :class:`~hidyn.experiments.parallel.ParallelOptions`.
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
        parallel_options: ParallelOptions | None = None,
    ) -> None:
        _check_parallel_options(parallel_options)
        self.io = InProcessRobot()
        robot = load_robot(robot) if isinstance(robot, str) else robot
        conditions = (conditions or Conditions.real()).for_robot(robot)  # the robot's actuators
        self.plant = Plant.from_robot(robot, plant_config or conditions.plant)
        # a real robot's drivers sanity-check their readings: invalid values are bridged with
        # the last valid ones for a few ticks (hidyn.sim.sensor_guard.GuardedSensors)
        self.sensors = GuardedSensors(Sensors(self.plant, conditions.sensors))
        super().__init__(robot, conditions, controller, stack, formulation, q0, stack_options,
                         self.plant.imu_in_base())
        self.contact_threshold = self.plant.config.contact_threshold
        self.log = TickLog([c.name for c in self.robot.contacts], self.robot.na)
        # the true centroidal momentum (plots only) is computed from the logged plant state
        # when the log is read, not in the tick (:meth:`TickLog.defer`)
        self.log.defer("momentum", {"plant_qpos": self.plant.model.nq,
                                    "plant_qvel": self.plant.model.nv}, self._true_momentum)
        self._sole_rows: tuple[object, dict[str, int] | None] | None = None  # (plant, contact -> row)
        self.dt = self.plant.config.control_dt
        self.tick = 0
        self._pin_data = self.robot.model.createData()
        self.on_tick: list[Callable[[ClosedLoop, float], None]] = []
        self.wall_time = 0.0
        self.faults = None  # the injected FaultConfig, if any (hidyn.sim.faults)
        self.recorder = None  # a rerun recorder (hidyn.experiments.recording), if any
        #: [m] the true CoM minus the scored CoM target at the first tick, or None before it
        #: (:func:`hidyn.experiments.log_rows.record_com_target`)
        self.target_bias: np.ndarray | None = None
        #: processes ``run`` uses by default (1 or 2, see :meth:`run`)
        self.processes = 1
        #: processes the last ``run`` used, and why not 2 when 2 were asked for ("" if they were)
        self.processes_used = 1
        self.parallel_fallback = ""
        #: ``SCHED_FIFO`` priority ``run`` puts the loop's process(es) under (1-99; None: the
        #: normal scheduler; :mod:`hidyn.experiments.scheduling`)
        self.rt_priority: int | None = None
        #: how ``run`` runs two processes (spin, pinning, prefault, ...;
        #: :class:`~hidyn.experiments.parallel.ParallelOptions`): none changes a result
        self.parallel_options = parallel_options or ParallelOptions()
        #: the scheduler the last ``run`` used, per process ("SCHED_FIFO P" or why not)
        self.scheduler_used: dict[str, str] = {}

    @property
    def plant(self) -> Plant:
        """The MuJoCo plant (the truth: read for logging and scoring only)."""
        return self.io.plant

    @plant.setter
    def plant(self, plant: Plant) -> None:
        self.io.plant = plant

    @property
    def sensors(self):
        """The sensor chain the controller reads (``read() -> SensorReadings``)."""
        return self.io.sensors

    @sensors.setter
    def sensors(self, sensors) -> None:
        self.io.sensors = sensors

    # ------------------------------------------------------------------ set-up
    def reset(self) -> None:
        """Put the robot at q0, start the actuators at the controller's standing torques."""
        self.plant.reset(self.q0)
        self.sensors.reset()
        out = self.start(self.q0)
        self.plant.reset(self.q0, tau=out.tau)
        self.sensors.reset()
        self.estimator.reset(self.q0)
        self.tick = 0

    # -------------------------------------------------------------------- loop
    def step(self) -> ControlOutput:
        """One control tick."""
        t = self.tick * self.dt
        for hook in self.on_tick:
            hook(self, t)
        sample = self.io.read()
        out, com_des, times = self.control(sample.readings, t)
        self.io.write(out.tau, sample.seq)
        self._record(t, out, sample.readings, com_des, times, self.io.applied)
        self.tick += 1
        return out

    def run(self, duration: float, stop: Callable[[ClosedLoop], str] | None = None,
            processes: int | None = None) -> str:
        """Run for ``duration`` [s]; returns a non-empty reason if ``stop`` ended it early.

        The log's rows for the run are allocated before the first tick: the loop itself
        allocates no log storage and leaves no growing set of objects to the garbage collector.

        Args:
            processes: 2 runs the plant side and the controller side of each tick in two
                processes at once (:mod:`hidyn.experiments.parallel`; the same results bit
                for bit), or serially with the reason in :attr:`parallel_fallback` where that
                cannot be exact; 1: serially. None: :attr:`processes`.
                Under :attr:`rt_priority` each process runs under ``SCHED_FIFO``
                (:class:`~hidyn.experiments.scheduling.FifoScheduling`; what it got in
                :attr:`scheduler_used`); the two processes as :attr:`parallel_options` says.

        Raises:
            ConfigurationError: ``processes`` is not 1 or 2; :attr:`parallel_options` is not
                a :class:`~hidyn.experiments.parallel.ParallelOptions`.
            SimulationError: in two processes, the plant's process died or hung.
        """
        start = time.perf_counter()
        processes = self.processes if processes is None else processes
        if processes not in (1, 2):
            raise ConfigurationError(f"processes must be 1 or 2, got {processes!r}")
        _check_parallel_options(self.parallel_options, "ClosedLoop.parallel_options")
        ticks = round(duration / self.dt)
        self.log.reserve(ticks)
        reason = ""
        if processes == 2:
            from hidyn.experiments import parallel

            self.parallel_fallback = parallel.fallback_reason(self, stop)
            if not self.parallel_fallback and ticks > 0:
                self.processes_used = 2
                try:
                    return parallel.run_parallel(self, ticks, stop, self.parallel_options)
                except parallel.CannotSplit as e:
                    self.parallel_fallback = str(e)
                finally:
                    self.wall_time += time.perf_counter() - start
                start = time.perf_counter()
        else:
            self.parallel_fallback = ""
        self.processes_used = 1
        with FifoScheduling(self.rt_priority) as fifo:
            try:
                for _ in range(ticks):
                    self.step()
                    if stop is not None:
                        reason = stop(self)
                        if reason:
                            break
                    fifo.release()
            except SimulationError as e:
                reason = f"simulation error: {e}"
        self.scheduler_used = {"loop": fifo.applied}
        self.wall_time += time.perf_counter() - start
        return reason

    def _true_momentum(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """The plant's centroidal momentum [N s, N m s] at MuJoCo state (qpos, qvel)."""
        mapping = self.plant.mapping
        pin.computeCentroidalMomentum(self.robot.model, self._pin_data, mapping.mj_to_pin_q(qpos),
                                      mapping.mj_to_pin_v(qpos, qvel))
        return self._pin_data.hg.vector

    def contact_rows(self, plant) -> dict[str, int] | None:
        """Robot contact name -> row of ``plant.sole_positions()`` (None: the plant has none)."""
        if self._sole_rows is None or self._sole_rows[0] is not plant:
            rows = None
            if hasattr(plant, "sole_positions") and hasattr(plant, "sole_wrench_array"):
                frames = list(plant.sole_frames)
                rows = {c.name: frames.index(c.frame) for c in self.robot.contacts
                        if c.frame in frames}
            self._sole_rows = (plant, rows)
        return self._sole_rows[1]

    def _record(self, t, out, readings, com_des, times, applied) -> None:
        log = self.log
        loaded = self.loaded_threshold()
        k = self.record_control(log, t, out, readings, times, loaded)
        a = log.columns()
        plant = self.plant
        rows = self.contact_rows(plant)
        record_plant_row(plant, a, k, rows, self.robot.contacts, loaded, applied)
        record_com_target(self, plant, a, k, rows, self.controller.active_contacts,
                          self.com_offset, com_des)

