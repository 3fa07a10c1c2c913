"""What every scenario shares: the options of ``hidyn run``, the result, the
``@scenario`` declaration, and building, preparing and running a scenario's closed loop
(faults, recordings, viewer, video, push points).
"""

from __future__ import annotations

import numbers
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from hidyn.controller.balance import DEFAULT_BALANCE, DEFAULT_COP_REGION
from hidyn.errors import ConfigurationError, HidynError
from hidyn.experiments.loop import ClosedLoop
from hidyn.experiments.metrics import detect_fall
from hidyn.experiments.parallel import ParallelOptions
from hidyn.experiments.video import VideoRecorder
from hidyn.experiments.wiring import apply_faults
from hidyn.sim import Conditions
from hidyn.sim.faults import (
    FaultConfig,
    ForceSpike,
    ImuBiasStep,
    SensorDropout,
    TorqueSaturation,
    random_faults,
    saturable_joints,
)

#: the push recoveries of :attr:`ScenarioOptions.recovery`
RECOVERIES = ("none", "step")


@dataclass(frozen=True)
class ScenarioOptions:
    """Options shared by every scenario (the flags of ``hidyn run``).

    Attributes:
        robot: robot name.
        controller: "hidyn" or "baseline".
        conditions: "real" or "ideal".
        estimator: under real conditions, "leg_imu" (leg kinematics + IMU, the default) or
            "imu_integration" (the paper's).
        seed: sensor-noise seed.
        duration: simulated time [s] (None: the scenario's default).
        impulse: push impulse [N s] (None: the scenario's default).
        direction: push direction [deg], 0 = forward (+x), 90 = to the robot's left (+y).
        point: push point: "pelvis", "left_hip", "right_hip", "left_knee", "right_knee".
        formulation: "reduced" or "full".
        variant: scenario-specific variant (e.g. the tracking sine, the board plane).
        record_video: keep the plant states at 30 fps for :func:`hidyn.experiments.video.render_video`.
        rerun: write a rerun recording to this .rrd file (:mod:`hidyn.experiments.recording`).
        viewer: show the run in MuJoCo's interactive viewer (needs a display).
        faults: comma-separated faults injected from t = 1 s (:data:`FAULTS`), e.g.
            ``"dropout-nan,imu-bias"``; ``"random"`` draws them as the soak run does.
        processes: 2 runs the plant and the controller of each tick in two processes at once
            where that gives the serial loop's results exactly, else serially (the reason in
            ``loop.parallel_fallback``); 1: serially (:meth:`ClosedLoop.run`).
        balance: the hidyn controller's momentum feedback (:mod:`hidyn.controller.balance`):
            "lqr" (the designed LQR, the default,
            :data:`~hidyn.controller.balance.DEFAULT_BALANCE`), "dcm" (capture-point feedback)
            or "paper" (the paper's PD, Eq. 17; "pd", its name before, is accepted for one
            release with a :class:`FutureWarning`). With ``cop_region`` it is the sweeps'
            ``hidyn-<balance>-<cop_region>`` (:data:`hidyn.studies.sweep.DESIGNED`).
        cop_region: the CoP region of the designed laws, "octagon" (the default) or "box"
            (:attr:`~hidyn.controller.balance.BalanceDesign.cop_region`; "diamond", the
            octagon's name before, is accepted for one release); not used by "paper".
        recovery: "none" (the feet stay) or "step" (hidyn steps when they cannot hold a push,
            :class:`hidyn.controller.step_recovery.StepRecovery`; experimental).
        rt_priority: run the loop's process(es) under ``SCHED_FIFO`` at this priority (1-99;
            :mod:`hidyn.experiments.scheduling`; where the process may not, the normal
            scheduler, the reason in ``loop.scheduler_used``); None: the normal scheduler.
        parallel: how two processes run (spin, pinning, prefault; ``loop.parallel_options``,
            :class:`~hidyn.experiments.parallel.ParallelOptions`); no option changes a result.
    """

    robot: str = "sarcos-lower-body"
    controller: str = "hidyn"
    conditions: str = "real"
    estimator: str = "leg_imu"
    seed: int = 0
    duration: float | None = None
    impulse: float | None = None
    direction: float | None = None
    point: str | None = None
    formulation: str = "reduced"
    variant: str | None = None
    record_video: bool = False
    rerun: str | None = None
    viewer: bool = False
    faults: str = ""
    processes: int = 1
    balance: str = DEFAULT_BALANCE
    cop_region: str = DEFAULT_COP_REGION
    rt_priority: int | None = None
    parallel: ParallelOptions = field(default_factory=ParallelOptions)
    recovery: str = "none"

    def __post_init__(self) -> None:
        from hidyn.controller.balance import balance_law, cop_region

        if self.processes not in (1, 2):
            raise ConfigurationError(
                f"ScenarioOptions.processes must be 1 or 2, got {self.processes!r}")
        if self.rt_priority is not None and not (
                isinstance(self.rt_priority, numbers.Integral)
                and not isinstance(self.rt_priority, bool) and 1 <= self.rt_priority <= 99):
            raise ConfigurationError(
                f"ScenarioOptions.rt_priority must be an integer in 1-99 or None, got "
                f"{self.rt_priority!r}")
        if not isinstance(self.parallel, ParallelOptions):
            raise ConfigurationError(
                f"ScenarioOptions.parallel must be a hidyn.experiments.parallel.ParallelOptions, "
                f"got {type(self.parallel).__name__} {self.parallel!r}")
        if self.recovery not in RECOVERIES:
            raise ConfigurationError(f"ScenarioOptions.recovery must be one of {RECOVERIES}, "
                                     f"got {self.recovery!r}")
        if self.recovery == "step" and self.controller != "hidyn":
            raise ConfigurationError("recovery 'step' needs the hidyn controller, got "
                                     f"{self.controller!r}")
        object.__setattr__(self, "balance", balance_law(self.balance, stacklevel=4))
        object.__setattr__(self, "cop_region", cop_region(self.cop_region, stacklevel=4))
        for name in ("duration", "impulse", "direction"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, numbers.Real) and np.isfinite(value)):
                raise ConfigurationError(
                    f"ScenarioOptions.{name} must be a finite number, got {value!r}")
        if self.duration is not None and self.duration <= 0:
            raise ConfigurationError(
                f"ScenarioOptions.duration must be > 0 [s], got {self.duration!r}")
        if not (isinstance(self.seed, numbers.Integral) and self.seed >= 0):
            raise ConfigurationError(
                f"ScenarioOptions.seed must be an integer >= 0, got {self.seed!r}")

    def stack_options(self, robot=None) -> dict | None:
        """The hidyn stack's options for :attr:`balance` (None: the stack's defaults) on
        ``robot`` (a :class:`~hidyn.model.robots.Robot` or a name; default :attr:`robot`)."""
        if self.balance == "paper":
            return None
        from hidyn.controller.balance import BalanceDesign
        from hidyn.controller.paper_stacks import StackGains
        from hidyn.model.robots import load_robot

        robot = self.robot if robot is None else robot
        robot = load_robot(robot) if isinstance(robot, str) else robot
        return {"gains": StackGains.for_robot(robot, balance=self.balance, balance_design=(
            BalanceDesign(cop_region=self.cop_region)))}

    def make_conditions(self) -> Conditions:
        if self.conditions == "ideal":
            return Conditions.ideal()
        if self.conditions == "real":
            return Conditions.real(estimator=self.estimator, seed=self.seed)  # type: ignore[arg-type]
        raise ConfigurationError(f"unknown conditions {self.conditions!r}; use 'real' or 'ideal'")


@dataclass
class ScenarioResult:
    """What a scenario returns: metrics, the loop (with its log), and its timeline."""

    name: str
    options: ScenarioOptions
    metrics: dict
    loop: ClosedLoop
    events: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Scenario:
    """A named experiment."""

    name: str
    description: str
    run: Callable[[ScenarioOptions], ScenarioResult]
    default_duration: float
    stack: str


#: the scenarios declared so far by their family modules (``@scenario``); the table of every
#: scenario, with the families listed, is :data:`hidyn.experiments.registry.SCENARIOS`
SCENARIOS: dict[str, Scenario] = {}


def scenario(name: str, description: str, default_duration: float, stack: str):
    """Declare a scenario function under ``name`` (its family module must be listed in
    :data:`hidyn.experiments.registry.FAMILIES` to be run by name)."""

    def register(fn: Callable[[ScenarioOptions], ScenarioResult]):
        SCENARIOS[name] = Scenario(name, description, fn, default_duration, stack)
        return fn

    return register


# ------------------------------------------------------------------------ helpers
#: the named push points (:meth:`hidyn.model.robots.Robot.push_points`)
PUSH_POINTS = ("pelvis", "left_hip", "right_hip", "left_knee", "right_knee")


def robot_bodies(loop: ClosedLoop) -> list[str]:
    """The MuJoCo bodies of the robot (not the world, the platform or other scene bodies)."""
    model = loop.plant.model
    root = loop.plant.root_body
    return [model.body(i).name for i in range(model.nbody) if model.body_rootid[i] == root]


def push_body(loop: ClosedLoop, point: str) -> str:
    """MuJoCo body for a push point: a named one (:data:`PUSH_POINTS`, found by its role in the
    kinematic tree whatever the robot's link names; ``base`` = ``pelvis``) or a body of the
    robot.

    Raises:
        ConfigurationError: unknown point, ``world`` or a body that is not on the robot (the
            message lists the valid points).
    """
    bodies = robot_bodies(loop)
    if point == "base":
        point = "pelvis"
    if point in PUSH_POINTS:
        try:
            body = loop.robot.push_points()[point]
        except HidynError as e:
            raise ConfigurationError(f"push point {point!r} on {loop.robot.name}: {e}") from e
        if body in bodies:
            return body
        raise ConfigurationError(
            f"push point {point!r} of {loop.robot.name} is link {body!r}, which the plant does "
            f"not have; bodies: {bodies}")
    if point in bodies:
        return point
    raise ConfigurationError(
        f"unknown push point {point!r} on {loop.robot.name} (not a body of the robot); use "
        f"{', '.join(PUSH_POINTS)} or a body name: {bodies}")


#: the faults ``--faults`` can name (hidyn.sim.faults), each starting at t = 1 s
FAULTS = ("dropout", "dropout-nan", "ft-spike", "imu-bias", "saturation", "delay", "mass+10",
          "mass-10", "random")


def fault_config(opts: ScenarioOptions, loop: ClosedLoop):
    """The :class:`~hidyn.sim.faults.FaultConfig` named by ``opts.faults`` (None if none).

    Raises:
        ConfigurationError: an unknown fault name (the message lists them).
    """
    names = [n.strip() for n in opts.faults.split(",") if n.strip()]
    if not names:
        return None
    unknown = [n for n in names if n not in FAULTS]
    if unknown:
        raise ConfigurationError(f"unknown faults {unknown}; faults: {', '.join(FAULTS)}")
    if "random" in names:
        rng = np.random.default_rng(opts.seed)
        duration = opts.duration or 10.0
        robot = loop.robot
        return random_faults(rng, duration, [c.frame for c in robot.contacts],
                             saturable=saturable_joints(robot.actuated_joint_names,
                                                        robot.torque_limits))
    joints = loop.robot.actuated_joint_names
    weak = next((j for j in joints if "ankle" in j), joints[0])
    kwargs: dict = {}
    if "dropout" in names or "dropout-nan" in names:
        kwargs["dropouts"] = tuple(
            SensorDropout(start=1.0, ticks=10, mode=m)
            for m, n in (("freeze", "dropout"), ("nan", "dropout-nan")) if n in names)
    if "ft-spike" in names:
        kwargs["force_spikes"] = (ForceSpike(start=1.0),)
    if "imu-bias" in names:
        kwargs["imu_bias_steps"] = (ImuBiasStep(start=1.0),)
    if "saturation" in names:
        kwargs["saturations"] = (TorqueSaturation(joint=weak, limit=10.0, start=1.0),)
    if "delay" in names:
        kwargs["extra_delay_ticks"] = 2
    if "mass+10" in names or "mass-10" in names:
        kwargs["mass_scale"] = 1.1 if "mass+10" in names else 0.9
    return FaultConfig(**kwargs)


def install_faults(loop: ClosedLoop, opts: ScenarioOptions) -> None:
    """Inject ``opts.faults`` into a freshly reset loop (before any push is scheduled)."""
    config = fault_config(opts, loop)
    if config is not None:
        apply_faults(loop, config)
        loop.faults = config


def use_control_period(loop: ClosedLoop) -> None:
    """Give every task with an error integral (CoM, momentum) the loop's control period.

    The tasks integrate with the ``dt`` they were built with (a default of 1 ms); the loop's
    period is the plant's ``control_dt``, which may be shorter.
    """
    stack = getattr(loop.controller, "stack", None)
    for task in () if stack is None else stack:
        integral = getattr(task, "integral", None)
        if integral is not None and hasattr(integral, "dt"):
            integral.dt = float(loop.dt)


def prepare_loop(loop: ClosedLoop, opts: ScenarioOptions) -> ClosedLoop:
    """Reset a scenario's loop and install what ``opts`` asks for: its faults, a rerun
    recording (``opts.rerun``), MuJoCo's viewer (``opts.viewer``) and a video recorder
    (``opts.record_video``); the tasks' integrals get the loop's control period.
    Every scenario's loop goes through here."""
    use_control_period(loop)
    if opts.recovery == "step":
        from hidyn.controller.step_recovery import StepRecovery

        loop.recovery = StepRecovery(loop.controller, loop.dt)
    loop.processes = opts.processes
    loop.rt_priority = opts.rt_priority
    loop.parallel_options = opts.parallel
    loop.reset()
    install_faults(loop, opts)
    if opts.rerun:
        from hidyn.experiments.recording import attach

        loop.recorder = attach(loop, opts.rerun)
    if opts.viewer:
        from hidyn.experiments.robot_cli import attach_viewer

        attach_viewer(loop)
    if opts.record_video:
        VideoRecorder.attach(loop).capture()
    return loop


def make_loop(opts: ScenarioOptions, stack: str, conditions: Conditions | None = None,
              **kwargs) -> ClosedLoop:
    """The closed loop of a scenario, reset and ready to run (with its faults, if any), under
    ``conditions`` (default :meth:`ScenarioOptions.make_conditions`)."""
    conditions = opts.make_conditions() if conditions is None else conditions
    loop = ClosedLoop(opts.robot, conditions, controller=opts.controller, stack=stack,
                      formulation=opts.formulation, stack_options=opts.stack_options(), **kwargs)
    return prepare_loop(loop, opts)


def run_phases(loop: ClosedLoop, duration: float) -> tuple[bool, str]:
    """Run with fall detection; returns (fell, reason)."""
    reason = loop.run(duration, stop=detect_fall)
    return bool(reason), reason


