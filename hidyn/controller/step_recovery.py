"""Push recovery by stepping (experimental): the controller decides when to lift a foot,
where to put it and when it has landed.

:class:`StepRecovery` runs before each controller tick. In double support it watches the
measured DCM (instantaneous capture point) ``xi = c + v / omega``; while ``xi`` stays deeper
than :attr:`StepOptions.trigger_margin` inside the support polygon nothing happens (a push the
feet can hold causes no step). Otherwise it picks the swing foot whose step QP
(:class:`~hidyn.controller.step_planner.StepPlanner`) is cheaper and goes through the phases
``unload`` -> ``swing`` -> ``land`` -> ``load`` -> ``stand``:

- unload: the GRF regulariser drives the foot's wrench to zero and a cap on its normal force
  goes from its planned value to 0; then the contact goes and a swing-foot task, in a level
  of its own above the balance task, comes, parked where the sole is;
- swing: each tick the step QP is re-solved from the measured DCM (location and timing), the
  sole follows quintics re-planned to the landing point; touch-down is the foot's F/T reading
  above :attr:`StepOptions.touch_force` on the way down (early or late: after the planned
  time the target goes on down at :attr:`StepOptions.probe_speed`);
- land: the swing task's errors are blended out; load: the contact is back, its normal-force
  cap ramped up to the weight; stand: if the DCM is still outside the support, the next step.

From the decision to the touch-down the CoM request (:attr:`StepRecovery.com_request`) is
what the feet can give: the CoM where it is, accelerated as the LIP with its CoP at the sole
point nearest the DCM. From the touch-down until the robot is at rest it is capture-point
feedback: the DCM driven to the middle of the new support by a CoP inside the support
polygon. The stance sole's yaw moment is bounded by what friction can hold
(:class:`~hidyn.tasks.YawFriction`, added to the stack), or the sole turns on its loaded corner.

Status (experimental): on sarcos-lower-body under real conditions the envelope with stepping
reaches 1.28 x the fixed-support bound 22.5 degrees either side of forward and 1.14 x forward,
but not monotonically (just above the bound a false second step fells the robot); on
talos-legs 1.95 x forward and 1.75-1.83 x at 22.5 degrees, monotonically. Backward and sideways it
adds nothing yet (the Balance and Experiments pages of the documentation say why, and what
the capture bounds allow in each direction).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from hidyn.controller import contact_phases
from hidyn.controller.step_planner import StepPlan, StepPlanner, StepWeights
from hidyn.errors import ConfigurationError
from hidyn.model.capturability import GRAVITY, StepLimits, robot_step_limits
from hidyn.tasks import FrameTask

__all__ = ["StepOptions", "StepRecord", "StepRecovery"]

PHASES = ("stand", "unload", "swing", "land", "load")
_ZERO3 = np.zeros(3)  # the angular rows of the swing sole's velocity and acceleration targets


@dataclass(frozen=True)
class StepOptions:
    """Timing, thresholds and weights of :class:`StepRecovery` (times [s], distances [m],
    forces [N], gains [1/s^2], [1/s]; weights relative to the task's own).

    Attributes:
        trigger_margin, next_margin: a (first, next) step is taken once the DCM is closer
            than this to the support polygon's edge (or outside it) ...
        trigger_ticks: ... for this many ticks in a row; max_steps: at most this many steps.
        unload_time: the swing foot's normal-force cap goes to 0 over this long.
        height, descent: the swing sole's apex above the stance sole; the last this share
            of a step is its way down, to ``landing_depth`` below the stance sole.
        touch_force: the F/T normal force that is touch-down (0: 5 % of the weight); after
            the planned time the target goes on down at ``probe_speed`` [m/s] for at most
            ``probe_timeout``.
        touch_blend, load_time: at touch-down the swing task's errors are blended out over
            ``touch_blend``, then the landed foot's cap goes up to the weight over
            ``load_time``.
        settle_time, capture_gain, capture_margin, rest_dcm, rest_speed: after a touch-down
            the DCM is driven to the middle of the new support at ``capture_gain * omega``
            by a CoP ``capture_margin`` inside the soles, for at most ``settle_time``, until
            it is ``rest_dcm`` near the middle and the CoM ``rest_speed`` [m/s] slow.
        replan_until: the landing point is not re-planned in the last this long of a step.
        swing_weight, swing_P, swing_D, swing_turn_P, swing_turn_D: the swing-foot task's row
            weight (a level of its own just above the balance task) and position and
            orientation gains.
        offset_back, offset_inward: the DCM is planned this far behind the landed sole's
            centre at touch-down and this share of its half-width inward (1: inner edge).
        transfer_share: the step is planned for the DCM at the end of the touch-down's blend
            plus this share of the loading (the CoP is under the stance foot until then).
        angular_weight, planar_weight: the momentum task's angular and horizontal linear
            rows while stepping; height_band: (below, above) the standing CoM height, the
            band in which the height target follows the CoM while stepping.
        trunk_weight, landed_trunk_weight, yaw_weight: the posture task's base roll and pitch
            rows until touch-down and from it until at rest, and its yaw row.
        moment_weight: the light foot's own wrench regulariser (0: none).
        stance_margin: the CoP constraint's margin while stepping (a sole on its edge tips).
        passthrough: a designed balance law (:mod:`hidyn.controller.balance`) passes the
            supervisor's targets through as the plain PD while stepping (its support box
            fits side-by-side feet, not a stepped support).
        weights: the step QP's weights.
    """

    trigger_margin: float = 0.01
    trigger_ticks: int = 3
    next_margin: float = 0.0
    unload_time: float = 0.03
    height: float = 0.04
    landing_depth: float = 0.005
    touch_force: float = 0.0  # 0: 5 % of the robot's weight
    probe_speed: float = 0.1
    probe_timeout: float = 0.2
    touch_blend: float = 0.005
    load_time: float = 0.02
    settle_time: float = 3.0
    capture_gain: float = 1.0
    capture_margin: float = 0.03
    rest_dcm: float = 0.01
    rest_speed: float = 0.05
    replan_until: float = 0.04
    swing_weight: float = 1.0
    swing_P: float = 400.0
    swing_D: float = 40.0
    swing_turn_P: float = 400.0
    swing_turn_D: float = 40.0
    max_steps: int = 4
    offset_back: float = 0.02
    offset_inward: float = 1.0
    angular_weight: float = 0.01
    planar_weight: float = 1.0
    moment_weight: float = 0.0
    stance_margin: float = 0.015
    descent: float = 0.4
    transfer_share: float = 0.5
    trunk_weight: float = 2.0
    landed_trunk_weight: float = 10.0
    yaw_weight: float = 10.0
    height_band: tuple[float, float] = (0.05, 0.03)
    passthrough: bool = True
    weights: StepWeights = field(default_factory=StepWeights)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.type not in ("float", float):
                continue
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ConfigurationError(f"StepOptions.{f.name} must be a finite number >= 0, "
                                         f"got {value!r}")
        band = self.height_band
        if not (isinstance(band, tuple) and len(band) == 2
                and all(isinstance(x, int | float) and math.isfinite(x) and x >= 0 for x in band)):
            raise ConfigurationError(f"StepOptions.height_band must be (below, above) >= 0 "
                                     f"[m], got {band!r}")
        for name in ("trigger_ticks", "max_steps"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ConfigurationError(f"StepOptions.{name} must be an integer >= 1, "
                                         f"got {value!r}")


@dataclass
class StepRecord:
    """One step: ``foot`` lifted at ``t_lift`` [s], landed at ``t_touch`` [s] (None while in
    the air) with its sole centre at ``position`` (3,) [m] (the controller's estimate)."""

    foot: str
    t_decide: float
    t_lift: float | None = None
    t_touch: float | None = None
    position: tuple[float, float, float] | None = None
    planned: tuple[float, float] | None = None

    def to_dict(self) -> dict:
        return {"foot": self.foot, "t_decide_s": self.t_decide, "t_lift_s": self.t_lift,
                "t_touch_s": self.t_touch,
                "position_m": None if self.position is None else list(self.position),
                "planned_m": None if self.planned is None else list(self.planned)}


def _min_jerk(t: float, t0: float, t1: float) -> tuple[float, float]:
    """Minimum-jerk blend 0 -> 1 over [t0, t1]: (s, ds/dt [1/s])."""
    if t <= t0:
        return 0.0, 0.0
    if t >= t1 or t1 <= t0:
        return 1.0, 0.0
    T = t1 - t0
    x = (t - t0) / T
    return min(x**3 * (10 - 15 * x + 6 * x**2), 1.0), 30 * x**2 * (1 - x) ** 2 / T


class _Quintic:
    """The quintic from (p, v, a) at ``t0`` to (``goal``, ``v_goal``, 0) at ``t0 + T`` [s];
    after that it goes on at ``v_goal``."""

    def __init__(self, t0: float, p: float, v: float, a: float, goal: float, T: float,
                 v_goal: float = 0.0) -> None:
        T = max(T, 1e-3)
        T2, T3 = T * T, T * T * T
        h = goal - p - v * T - 0.5 * a * T2
        hv = v_goal - v - a * T
        ha = -a
        self.t0, self.T, self.goal, self.v_goal = t0, T, goal, v_goal
        self.c = (p, v, 0.5 * a, (10 * h - 4 * hv * T + 0.5 * ha * T2) / T3,
                  (-15 * h + 7 * hv * T - ha * T2) / (T3 * T),
                  (6 * h - 3 * hv * T + 0.5 * ha * T2) / (T3 * T2))

    def __call__(self, t: float) -> tuple[float, float, float]:
        """(position, velocity, acceleration) at ``t`` [s]."""
        s = t - self.t0
        if s >= self.T:
            return self.goal + self.v_goal * (s - self.T), self.v_goal, 0.0
        s = max(s, 0.0)
        c0, c1, c2, c3, c4, c5 = self.c
        return (c0 + s * (c1 + s * (c2 + s * (c3 + s * (c4 + s * c5)))),
                c1 + s * (2 * c2 + s * (3 * c3 + s * (4 * c4 + s * 5 * c5))),
                2 * c2 + s * (6 * c3 + s * (12 * c4 + s * 20 * c5)))


class StepRecovery:
    """Steps when the measured DCM leaves the support (module docstring).

    Args:
        controller: the hidyn :class:`~hidyn.controller.controller.Controller` it drives (its
            stack needs a GRF regulariser and CoP constraints).
        dt: the control period [s].
        options: timing and thresholds.
        limits: the step region (default: the robot's, :func:`robot_step_limits`).
        feet: the two contacts that step (default: ``left_foot`` and ``right_foot``).

    Raises:
        ConfigurationError: a controller without a stack, a stack without a GRF regulariser
            or CoP constraints, feet that are not two of the robot's contacts.
    """

    def __init__(self, controller, dt: float, options: StepOptions | None = None,
                 limits: StepLimits | None = None,
                 feet: tuple[str, str] = ("left_foot", "right_foot")) -> None:
        stack = getattr(controller, "stack", None)
        if stack is None or not hasattr(stack, "priority_of"):
            raise ConfigurationError("step recovery needs hidyn's controller with a stack")
        missing = [t for t in ("force_regularizer", "cop_constraint") if t not in stack]
        if missing:
            raise ConfigurationError(f"step recovery needs the stack {stack.name!r} to have "
                                     f"{missing}")
        robot = controller.robot
        names = {c.name for c in robot.contacts}
        if len(feet) != 2 or not set(feet) <= names:
            raise ConfigurationError(f"step recovery: feet {feet!r} must be two of the robot's "
                                     f"contacts {sorted(names)}")
        if not (math.isfinite(dt) and dt > 0):
            raise ConfigurationError(f"step recovery: dt must be > 0 [s], got {dt!r}")
        self.controller = controller
        self.stack = stack
        self.robot = robot
        self.dt = float(dt)
        self.options = options or StepOptions()
        self.limits = robot_step_limits(robot) if limits is None else limits
        self.feet = tuple(feet)
        self.weight = robot.total_mass * GRAVITY
        self.touch_force = self.options.touch_force or 0.05 * self.weight
        self._frames = {c: robot.contact(c).frame for c in self.feet}
        self._sole = {c: (robot.contact(c).length, robot.contact(c).width) for c in self.feet}
        # the swing foot gets a level of its own just above the balance task (momentum or
        # CoM), whose level and those below move down by one
        from hidyn.tasks import CoMTask, MomentumTask

        balance = next((t for t in stack if isinstance(t, MomentumTask | CoMTask)), None)
        self._level = stack.priority_of(balance.name if balance is not None
                                        else "force_regularizer")
        if "swing_foot" in stack:
            stack.remove("swing_foot")
        for task in [t for t in stack if stack.priority_of(t.name) >= self._level]:
            stack.set_priority(task.name, stack.priority_of(task.name) + 1)
        from hidyn.tasks import MomentumTask

        self._momentum = next((t for t in stack if isinstance(t, MomentumTask)), None)
        self._momentum_weight = None if self._momentum is None else self._momentum.weight
        self._cop = stack.task("cop_constraint")
        if "yaw_friction" not in stack:
            # the stance sole must hold the swinging leg's yaw reaction by friction: without
            # the contact wrench cone's yaw rows the plan asks for moments the sole answers
            # by turning on its loaded corner
            from hidyn.tasks import YawFriction

            mu = getattr(stack.task("friction_pyramid"), "mu", 0.6) \
                if "friction_pyramid" in stack else 0.6
            stack.add(YawFriction(self._cop.sole_sizes, mu=mu),  # type: ignore[attr-defined]
                      stack.priority_of("cop_constraint"))
        self._cop_margin = float(self._cop.margin)  # type: ignore[attr-defined]
        self._posture = stack.task("posture") if "posture" in stack else None
        self._posture_weight = None if self._posture is None else self._posture.weight
        self._posture_dim = controller.robot.model.nv
        self._posture_ref = (None if self._posture is None
                             else np.array(self._posture.q_ref, dtype=float))
        self.planner: StepPlanner | None = None
        # the tasks a step adds, made once per foot and added again at every step: the
        # stack's plans made for them serve again
        self._swing_tasks: dict[str, FrameTask] = {}
        self._moment_tasks: dict[str, object] = {}
        self.reset()
        self._prepare_steps()

    def _prepare_steps(self) -> None:
        """Make the stack's plans of every phase of a step of either foot now, outside the
        control loop: each costs 1-2 ms (the rows of a new contact set or task set), which a
        step's first ticks would pay otherwise. Goes through the stack's and the contact
        set's changes of :meth:`_begin_step`, :meth:`_unload`, :meth:`_land` and
        :meth:`_load` in their order (not their timing), then back to standing: the stack,
        its tasks and the contact set end as they were, with the normal-force bound that
        the first step would add in place (and bounding nothing)."""
        stack, controller = self.stack, self.controller
        state = controller.state
        if not state.is_updated or tuple(controller.active_contacts) != self.feet:
            return  # made when a step first needs them
        stepping_margin = max(self.options.stance_margin, self._cop_margin)
        contact_phases.cap_normal_force(stack, self.feet[0], 0.0)  # the bound, from now on
        contact_phases.cap_normal_force(stack, self.feet[0], None)
        for swing in self.feet:
            stance = next(c for c in self.feet if c != swing)
            self._decision_changes(swing)
            self._cop.margin = stepping_margin  # type: ignore[attr-defined]
            stack.prepare(state, controller.layout)
            contact_phases.cap_normal_force(stack, swing, 0.0)  # the unloading
            stack.prepare(state, controller.layout)
            self._lift_off_changes(swing, stance)  # plans the single support
            self._touch_down_changes(swing)  # plans the landed double support
            self._loaded_changes(swing)
            stack.prepare(state, controller.layout)
        self._cop.margin = self._cop_margin  # type: ignore[attr-defined]
        stack.prepare(state, controller.layout)

    # the stack's and the contact set's changes of a step's phases, in one place for the
    # phases and for :meth:`_prepare_steps`
    def _decision_changes(self, swing: str) -> None:
        """The decision: the swing foot unloaded, with a moment regulariser of its own."""
        contact_phases.unload(self.stack, swing)
        contact_phases.release_moments(self.stack)
        contact_phases.regularize_moments(self.stack, swing, self.options.moment_weight,
                                          self._moment_tasks)

    def _lift_off_changes(self, swing: str, stance: str,
                          pose: pin.SE3 | None = None) -> FrameTask:
        """The lift-off: the cap and the unloading go, the swing task comes (parked at
        ``pose``), then the contact goes (the stack's changes before the contact set's: the
        stack's plan is made once, for the new tasks and contacts)."""
        contact_phases.cap_normal_force(self.stack, swing, None)
        contact_phases.release(self.stack, swing)
        contact_phases.release_moments(self.stack)
        task = self._swing_task(swing)
        if pose is not None:
            task.set_target(pose)
        self.stack.add(task, self._level, weight=self.options.swing_weight)
        self.controller.set_active_contacts((stance,))
        return task

    def _touch_down_changes(self, swing: str) -> None:
        """The end of the touch-down: the swing task goes, the landed foot comes back capped
        at 0 with its moment regulariser."""
        self.stack.remove("swing_foot")
        contact_phases.cap_normal_force(self.stack, swing, 0.0)
        contact_phases.regularize_moments(self.stack, swing, self.options.moment_weight,
                                          self._moment_tasks)
        self.controller.set_active_contacts(self.feet)

    def _loaded_changes(self, swing: str) -> None:
        """The end of the loading: the cap and the moment regulariser go."""
        contact_phases.cap_normal_force(self.stack, swing, None)
        contact_phases.release_moments(self.stack)

    def _swing_task(self, foot: str) -> FrameTask:
        """The swing-foot task of ``foot`` (made at its first step)."""
        task = self._swing_tasks.get(foot)
        if task is None:
            opts = self.options
            task = self._swing_tasks[foot] = FrameTask(
                self._frames[foot],
                P=np.r_[np.full(3, opts.swing_P), np.full(3, opts.swing_turn_P)],
                D=np.r_[np.full(3, opts.swing_D), np.full(3, opts.swing_turn_D)],
                name="swing_foot")
        return task

    # ---------------------------------------------------------------- state
    def reset(self) -> None:
        """Back to standing, no steps taken (the stack's step tasks removed)."""
        self.phase = "stand"
        self.steps: list[StepRecord] = []
        self.plan: StepPlan | None = None
        #: (position, velocity, acceleration) (3,) each of the CoM target, world [m, m/s,
        #: m/s^2], or None: the caller's own target
        self.com_request: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._swing: str | None = None
        self._stance: str | None = None
        self._t0 = 0.0
        self._fz0 = 0.0
        self._above = 0
        self._desired = np.zeros((3, 3))  # (p, v, a) x (x, y, z) of the swing sole
        self._path: list[_Quintic | None] = [None, None, None]
        self._lift_pose: pin.SE3 | None = None
        self._ground_z = 0.0
        self._landing: tuple[float, float] | None = None
        self._last_output = None
        self._touch_target: tuple | None = None  # (pose, velocity) at the touch-down
        self._edges: tuple | None = None  # (key, support edges): _support_edges
        self._capture_hull: tuple | None = None  # (key, hull): _inside
        self._settle_from = 0.0
        self._com_z = 0.0
        self._com_to: np.ndarray | None = None
        self._standing_offset: np.ndarray | None = None
        if "swing_foot" in self.stack:
            self.stack.remove("swing_foot")
        contact_phases.release_moments(self.stack)
        self._weigh_angular(False)
        if self._posture is not None:
            self._posture.q_ref = self._posture_ref

    def _hold_posture(self) -> None:
        """The posture task's joint reference becomes the joints as they are (the reference
        standing posture does not fit the feet where they landed); the base keeps its
        reference orientation."""
        if self._posture is None:
            return
        q_ref = np.array(self._posture_ref, dtype=float)
        q_ref[7:] = self.controller.state.q[7:]
        self._posture.q_ref = q_ref

    def _weigh_angular(self, stepping: bool, trunk: float | None = None) -> None:
        """The momentum task's row weights and the CoP margin while stepping or not."""
        margin = max(self.options.stance_margin, self._cop_margin) if stepping else \
            self._cop_margin
        if self._cop.margin != margin:  # type: ignore[attr-defined]
            self._cop.margin = margin  # type: ignore[attr-defined]
        if self._posture is not None:
            w = np.broadcast_to(np.asarray(self._posture_weight, dtype=float),
                                (self._posture_dim,)).copy()
            if stepping:
                w[3:5] *= self.options.trunk_weight if trunk is None else trunk
                w[5] *= self.options.yaw_weight
            self._posture.weight = w
        if self._momentum is None:
            return
        if hasattr(self._momentum, "passthrough"):
            self._momentum.passthrough = stepping and self.options.passthrough
        if not stepping:
            self._momentum.weight = self._momentum_weight
            return
        w = np.broadcast_to(np.asarray(self._momentum_weight, dtype=float), (6,)).copy()
        w[3:] *= self.options.angular_weight
        w[:2] *= self.options.planar_weight
        self._momentum.weight = w

    @property
    def stepping(self) -> bool:
        """Whether a step is under way (not standing)."""
        return self.phase != "stand"

    # ------------------------------------------------------------- geometry
    def _omega(self, state) -> float:
        ground = min(state.frame_translation(self._frames[c])[2] for c in self.feet)
        return math.sqrt(GRAVITY / max(state.com[2] - ground, 1e-3))

    def dcm(self) -> np.ndarray:
        """The measured DCM (2,) [m]: CoM + CoM velocity / omega (the controller's estimate)."""
        state = self.controller.state
        cx, cy, cz = state.com.tolist()
        vx, vy, _ = state.com_velocity.tolist()
        ground = min(float(state.frame_translation(self._frames[c])[2]) for c in self.feet)
        inv_omega = math.sqrt(max(cz - ground, 1e-3) / GRAVITY)
        return np.array([cx + vx * inv_omega, cy + vy * inv_omega])

    def _corners(self, contact: str, margin: float = 0.0) -> np.ndarray:
        oMf = self.controller.state.frame_placement(self._frames[contact])
        hx, hy = 0.5 * self._sole[contact][0] - margin, 0.5 * self._sole[contact][1] - margin
        local = np.array([[hx, hy, 0.0], [-hx, hy, 0.0], [-hx, -hy, 0.0], [hx, -hy, 0.0]])
        return (local @ oMf.rotation.T + oMf.translation)[:, :2]

    def support_distance(self, point) -> float:
        """How far ``point`` (2,) lies outside the support polygon of the active feet [m]
        (negative inside: minus the distance to the nearest edge).

        The polygon's edges are kept until a foot moves by 1 mm or the contacts change, and
        the test is a few float operations per edge (it runs every standing tick)."""
        edges = self._support_edges()
        if not edges:
            return math.inf
        x, y = float(point[0]), float(point[1])
        return max(nx * x + ny * y - c for nx, ny, c in edges)

    def _support_key(self) -> tuple:
        """The active feet and their positions to the millimetre: what the cached support
        polygons are computed for."""
        state = self.controller.state
        active = tuple(c for c in self.controller.active_contacts if c in self._frames)
        return (active, tuple(round(float(v) * 1e3) for c in active
                              for v in state.frame_translation(self._frames[c])[:2]))

    def _support_edges(self) -> list[tuple[float, float, float]]:
        """Outward unit normals and offsets ``(nx, ny, c)`` of the support polygon's edges
        (``n . p <= c`` inside), cached against the active feet's positions."""
        from hidyn.model.capturability import convex_hull

        key = self._support_key()
        active = key[0]
        if self._edges is not None and self._edges[0] == key:
            return self._edges[1]
        edges: list[tuple[float, float, float]] = []
        if active:
            hull = convex_hull(np.concatenate([self._corners(c) for c in active]))
            for a, b in zip(hull, np.roll(hull, -1, axis=0), strict=True):
                nx, ny = float(b[1] - a[1]), float(a[0] - b[0])  # outward (counter-clockwise)
                norm = math.hypot(nx, ny)
                nx, ny = nx / norm, ny / norm
                edges.append((nx, ny, nx * float(a[0]) + ny * float(a[1])))
        self._edges = (key, edges)
        return edges

    def _nearest_on_sole(self, contact: str, point: np.ndarray, margin: float) -> np.ndarray:
        """The point of the sole (``margin`` in) nearest ``point`` (2,), in the sole's plane
        projected on the ground [m]; plain floats (it runs twice a tick while stepping)."""
        state, frame = self.controller.state, self._frames[contact]
        R = state.frame_rotation(frame)
        tx, ty, _ = state.frame_translation(frame).tolist()
        r00, r01, r10, r11 = float(R[0, 0]), float(R[0, 1]), float(R[1, 0]), float(R[1, 1])
        dx, dy = float(point[0]) - tx, float(point[1]) - ty
        hx = max(0.5 * self._sole[contact][0] - margin, 0.0)
        hy = max(0.5 * self._sole[contact][1] - margin, 0.0)
        lx = min(max(r00 * dx + r10 * dy, -hx), hx)
        ly = min(max(r01 * dx + r11 * dy, -hy), hy)
        return np.array([tx + (r00 * lx + r01 * ly), ty + (r10 * lx + r11 * ly)])

    def _lip_request(self, support: tuple[str, ...]) -> None:
        """A CoM request the feet can give: the CoM where it is, moving as it does, and
        accelerated by the LIP with its CoP at the point of ``support`` nearest the DCM (a
        demand beyond what the soles can give is met by tipping the body)."""
        dcm = self.dcm()
        margin = float(getattr(self.stack.task("cop_constraint"), "margin", 0.0))
        points = [self._nearest_on_sole(c, dcm, margin) for c in support]
        self._request_with_cop(min(points, key=lambda p: float((p - dcm) @ (p - dcm))))

    def _request_with_cop(self, cop: np.ndarray) -> None:
        """The CoM request of the CoM where it is and moving as it does, accelerated as the
        LIP with its CoP at ``cop`` (2,) [m]; its height :meth:`_height`."""
        state = self.controller.state
        omega = self._omega(state)
        com = state.com.copy()
        com[2] = self._height(float(com[2]))
        velocity = state.com_velocity.copy()
        velocity[2] = 0.0
        acceleration = np.zeros(3)
        acceleration[:2] = omega * omega * (com[:2] - cop)
        self.com_request = (com, velocity, acceleration)

    def _height(self, z: float) -> float:
        """The CoM height target of a request [m]: the height where it is, within
        ``height_band`` of the standing one (no height error is fed back while stepping: a
        controller that pulls a CoM risen in the swing down unloads the soles it brakes
        with)."""
        below, above = self.options.height_band
        lo, hi = self._com_z - below, self._com_z + above
        return min(max(z, lo), hi)

    def _yaw(self, contact: str) -> float:
        R = self.controller.state.frame_placement(self._frames[contact]).rotation
        return math.atan2(R[1, 0], R[0, 0])

    def _side(self, stance: str, swing: str) -> float:
        """+1 if ``swing`` is on the left of ``stance`` in its heading, else -1."""
        state = self.controller.state
        R = state.frame_placement(self._frames[stance]).rotation
        d = state.frame_translation(self._frames[swing]) - state.frame_translation(
            self._frames[stance])
        return 1.0 if float(R[:, 1] @ d) > 0 else -1.0

    def _plan(self, stance: str, swing: str, elapsed: float, dcm: np.ndarray) -> StepPlan:
        state = self.controller.state
        if self.planner is None:
            self.planner = StepPlanner(self.limits, self._omega(state),
                                       weights=self.options.weights)
        margin = float(getattr(self.stack.task("cop_constraint"), "margin", 0.0))
        cop = self._nearest_on_sole(stance, dcm, margin)
        stance_p = state.frame_translation(self._frames[stance])
        side = self._side(stance, swing)
        # the DCM at touch-down on the inner edge of the landed sole, a little behind its
        # centre: inside the double support that follows, with the landed foot's front ahead
        half_width = 0.5 * self._sole[swing][1]
        offset = (-self.options.offset_back, -side * self.options.offset_inward * half_width)
        return self.planner.plan(dcm, stance_p[:2], self._yaw(stance), side, elapsed=elapsed,
                                 cop=cop, nominal_offset=offset,
                                 min_remaining=self.options.replan_until,
                                 transfer_time=self.options.touch_blend
                                 + self.options.transfer_share * self.options.load_time)

    # ----------------------------------------------------------------- tick
    def update(self, t: float, foot_normal_force: dict[str, float],
               com_target: np.ndarray, last_output=None) -> None:
        """Advance by one tick at time ``t`` [s], before the controller's step.

        Args:
            foot_normal_force: each foot's measured normal force [N] (its F/T sensor; a foot
                without a reading counts as unloaded).
            com_target: the caller's CoM target (world [m]); its height is held through a
                step.
            last_output: the controller's last command (its planned wrenches: the unloading
                cap starts at the swing foot's planned normal force).
        """
        state = self.controller.state
        if not state.is_updated:
            return
        self._last_output = last_output
        if self.phase == "stand" and self._com_to is None:
            self._com_z = float(com_target[2])  # held through a step (the soles may tip)
        if self._standing_offset is None:
            self._standing_offset = state.com[:2] - self._support_centre()
        phase = self.phase
        if phase == "stand":
            self._stand(t)
        elif phase == "unload":
            self._unload(t)
        elif phase == "swing":
            self._swing_tick(t, foot_normal_force)
        elif phase == "land":
            self._land(t)
        elif phase == "load":
            self._load(t)

    def _support_centre(self) -> np.ndarray:
        state = self.controller.state
        active = [c for c in self.controller.active_contacts if c in self._frames]
        return np.mean([state.frame_translation(self._frames[c])[:2] for c in active], axis=0)

    def _stand(self, t: float) -> None:
        active = [c for c in self.controller.active_contacts if c in self._frames]
        if len(active) != 2:
            return
        self._settle(t)
        dcm = self.dcm()
        # after a step the DCM may sit near the new support's edge, held there: only a DCM
        # that leaves the support calls for the next step
        margin = self.options.trigger_margin if not self.steps else self.options.next_margin
        if self.support_distance(dcm) > -margin:
            self._above += 1
        else:
            self._above = 0
        if self._above < self.options.trigger_ticks or len(self.steps) >= self.options.max_steps:
            return
        # the cheaper of the two steps (each foot as the swing foot)
        plans = {swing: self._plan(stance, swing, 0.0, dcm)
                 for stance, swing in (self.feet, self.feet[::-1])}
        swing = min(plans, key=lambda c: plans[c].cost)
        self._begin_step(t, swing, plans[swing])

    def _settle(self, t: float) -> None:
        """The CoM request after a touch-down, until the robot is at rest over the new
        support: capture-point feedback (the DCM driven to the support's middle at the rate
        ``capture_gain * omega``, by a CoP held inside the support polygon), the CoM where it
        is, accelerated as the LIP with that CoP; None once at rest (the caller keeps the CoM
        target where the request left it)."""
        if self._com_to is None:
            self.com_request = None
            return
        state = self.controller.state
        dcm = self.dcm()
        error = dcm - self._com_to
        speed = float(np.hypot(*state.com_velocity[:2]))
        if (float(np.hypot(*error)) < self.options.rest_dcm and speed < self.options.rest_speed) \
                or t - self._settle_from > self.options.settle_time:
            self._com_to = None
            self.com_request = None
            if self.phase == "stand":
                self._weigh_angular(False)
            return
        support = tuple(c for c in self.controller.active_contacts if c in self._frames)
        self._request_with_cop(self._inside(support, dcm + self.options.capture_gain * error,
                                            max(self.options.capture_margin, self._cop_margin)))

    def _inside(self, support: tuple[str, ...], point: np.ndarray, margin: float) -> np.ndarray:
        """The point of the support polygon (the soles' corners ``margin`` in) nearest
        ``point`` (2,) [m]."""
        from hidyn.model.capturability import convex_hull

        key = (self._support_key(), support, margin)  # kept while the feet stay (every tick)
        if self._capture_hull is None or self._capture_hull[0] != key:
            self._capture_hull = (key, convex_hull(np.concatenate(
                [self._corners(c, margin) for c in support])))
        hull = self._capture_hull[1]
        x = np.asarray(point, dtype=float)
        inside = True
        best, best_d = x, math.inf
        for a, b in zip(hull, np.roll(hull, -1, axis=0), strict=True):
            edge = b - a
            # counter-clockwise hull: the outward normal is (edge_y, -edge_x)
            if edge[1] * (x[0] - a[0]) - edge[0] * (x[1] - a[1]) > 0:
                inside = False
            s = min(max(float((x - a) @ edge) / max(float(edge @ edge), 1e-12), 0.0), 1.0)
            q = a + s * edge
            d = float((x - q) @ (x - q))
            if d < best_d:
                best, best_d = q, d
        return x if inside else best

    def _begin_step(self, t: float, swing: str, plan: StepPlan) -> None:
        self._swing = swing
        self._stance = next(c for c in self.feet if c != swing)
        self.plan = plan
        self.steps.append(StepRecord(foot=swing, t_decide=t))
        self._decision_changes(swing)
        self._weigh_angular(True)
        fz = contact_phases.planned_normal_force(self.controller.state, self._last_output, swing)
        # the unloading cap starts at the planned force
        self._fz0 = fz if fz is not None and math.isfinite(fz) and fz > 0.0 else 0.0
        self._t0 = t
        self._above = 0
        self._com_to = None
        self.phase = "unload"

    def _unload(self, t: float) -> None:
        opts = self.options
        self._lip_request((self._stance,))
        s, _ = _min_jerk(t, self._t0, self._t0 + opts.unload_time)
        contact_phases.cap_normal_force(self.stack, self._swing, max((1.0 - s) * self._fz0, 0.0))
        if s < 1.0:
            return
        # lift-off: the contact goes, the swing task comes parked where the sole is
        state = self.controller.state
        frame = self._frames[self._swing]
        pose = pin.SE3(state.frame_placement(frame))
        self._lift_pose = pose
        self._desired[:] = 0.0
        self._desired[0] = pose.translation
        self._desired[1] = state.frame_velocity(frame)[:3]
        self._ground_z = float(state.frame_translation(self._frames[self._stance])[2])
        self._lift_off_changes(self._swing, self._stance, pose)
        self.steps[-1].t_lift = t
        self._t0 = t
        self.phase = "swing"

    def _swing_tick(self, t: float, forces: dict[str, float]) -> None:
        opts = self.options
        self._lip_request((self._stance,))
        elapsed = t - self._t0
        plan = self.plan
        replan = plan is None or elapsed < plan.duration - opts.replan_until
        if replan:
            plan = self.plan = self._plan(self._stance, self._swing, elapsed, self.dcm())
            self._landing = (float(plan.location[0]), float(plan.location[1]))
        T = plan.duration
        t_land = self._t0 + T
        t_apex = self._t0 + (1.0 - opts.descent) * T
        d = self._desired
        # the sole's path: quintics from its desired state, re-planned while the landing point
        # and time may still move (not in the last replan_until: no squeezed quintic)
        if replan:
            for axis in (0, 1):
                self._path[axis] = _Quintic(t, *d[:, axis], self._landing[axis], t_land - t)
            if t < t_apex - opts.replan_until:
                self._path[2] = _Quintic(t, *d[:, 2], self._ground_z + opts.height, t_apex - t)
        if t >= t_apex and self._path[2].goal > self._ground_z:
            # on the way down: to the landing depth at the planned time, then on at the probe
            # speed until the F/T reads the ground (early or late)
            self._path[2] = _Quintic(t, *d[:, 2], self._ground_z - opts.landing_depth,
                                     max(t_land - t, opts.replan_until), -opts.probe_speed)
        t_next = t + self.dt
        for axis in range(3):
            d[:, axis] = self._path[axis](t_next)
        target = pin.SE3(self._lift_pose.rotation, d[0].copy())
        self.stack.task("swing_foot").set_target(  # type: ignore[attr-defined]
            target, np.concatenate((d[1], _ZERO3)), np.concatenate((d[2], _ZERO3)))
        touched = forces.get(self._swing, 0.0) > self.touch_force and t > t_apex
        if touched or t > t_land + opts.probe_timeout:
            self._t0 = t
            self._touch_target = (target, d[1].copy())
            self.phase = "land"

    def _land(self, t: float) -> None:
        opts = self.options
        self._lip_request((self._stance,))
        s, _ = _min_jerk(t, self._t0, self._t0 + opts.touch_blend)
        state = self.controller.state
        frame = self._frames[self._swing]
        now = state.frame_placement(frame)
        target0, vel0 = self._touch_target
        target = pin.SE3(now.rotation @ pin.exp3((1.0 - s) * pin.log3(
            now.rotation.T @ target0.rotation)),
            now.translation + (1.0 - s) * (target0.translation - now.translation))
        self.stack.task("swing_foot").set_target(  # type: ignore[attr-defined]
            target, np.concatenate(((1.0 - s) * vel0, _ZERO3)), np.zeros(6))
        if s < 1.0:
            return
        self._touch_down_changes(self._swing)
        self._hold_posture()
        self._weigh_angular(True, self.options.landed_trunk_weight)
        # the DCM is driven to the middle of the new support
        self._com_to = self._support_centre() + self._standing_offset
        self._settle_from = t
        record = self.steps[-1]
        record.t_touch = t
        record.position = tuple(float(x) for x in state.frame_translation(frame))
        if self._landing is not None:
            record.planned = self._landing
        self._t0 = t
        self.phase = "load"

    def _load(self, t: float) -> None:
        opts = self.options
        self._settle(t)
        s, _ = _min_jerk(t, self._t0, self._t0 + opts.load_time)
        if s < 1.0:
            contact_phases.cap_normal_force(self.stack, self._swing, s * self.weight)
            # the landed foot's own regulariser fades as it takes its load
            w = max(self.options.moment_weight * (1.0 - s), 1e-3)
            if contact_phases.SWING_MOMENTS in self.stack:
                self.stack.task(contact_phases.SWING_MOMENTS).weight = w
            return
        self._loaded_changes(self._swing)
        self._swing = self._stance = None
        self.plan = None
        self.phase = "stand"  # the stepping weights stay until the robot is at rest
