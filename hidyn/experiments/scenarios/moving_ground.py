"""Double support on moving ground (Sect. IV-B, Fig. 5): a platform moved in x, y and yaw,
and a balance board tilting in one plane.

Both are the plant's platform body on driven joints (:meth:`hidyn.sim.plant.Plant.set_ground_pose`
with the pose's rates), so friction carries the feet; ``max_foot_drift_on_platform_m`` /
``max_foot_drift_on_board_m`` are how far a sole moved on the moving surface, and
``max_foot_slip_m`` is the distance the soles slid relative to it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin

from hidyn.controller.balance import DEFAULT_BALANCE
from hidyn.errors import ConfigurationError
from hidyn.experiments.loop import ClosedLoop
from hidyn.experiments.metrics import compute_metrics
from hidyn.experiments.scenarios.base import (
    SCENARIOS,
    ScenarioOptions,
    ScenarioResult,
    prepare_loop,
    run_phases,
    scenario,
)
from hidyn.experiments.scenarios.phases import (
    conditions_with_ground,
    min_jerk,
    scenario_loop,
)
from hidyn.sim.estimation import EstimatorConfig
from hidyn.sim.plant import GroundConfig


def platform_pose(t: float, amplitude: float = 0.03, yaw_deg: float = 5.0,
                  frequency: float = 1.0, start: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Platform trajectory: 2 s of x, 2 s of y, 2 s of yaw, 2 s of all three, each a sine of
    ``frequency`` [Hz] faded in and out over 0.25 s; (position [m], rpy [rad])."""
    pos, rpy = np.zeros(3), np.zeros(3)
    s = t - start
    if s <= 0 or s >= 8.0:
        return pos, rpy
    phase, local = int(s // 2.0), s % 2.0
    fade = min(min_jerk(local, 0.0, 0.25)[0], 1.0 - min_jerk(local, 1.75, 2.0)[0])
    wave = fade * np.sin(2 * np.pi * frequency * local)
    if phase in (0, 3):
        pos[0] = amplitude * wave
    if phase in (1, 3):
        pos[1] = amplitude * (wave if phase == 1 else fade * np.cos(2 * np.pi * frequency * local))
    if phase in (2, 3):
        rpy[2] = np.radians(yaw_deg) * wave
    return pos, rpy


#: the moving ground of both scenarios: the platform body, with hard friction (elliptic cones,
#: impratio 50): MuJoCo's soft pyramidal friction lets feet creep down a 15 degree board at
#: 3.4 cm/s, which the no-slip iterations do not remove
MOVING_GROUND = GroundConfig(platform=True, friction_cone="elliptic", impratio=50.0)


def drive_ground(loop: ClosedLoop, pose, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Set the platform at ``pose(t)`` -> (position [m], rpy [rad]) moving at its mean rate
    over the coming tick and accelerating as the pose does (finite differences over the next
    two ticks), so that the physics carries it, and the feet with it, along the trajectory.
    Returns the pose at ``t``."""
    dt = loop.dt
    (pos, rpy), (pos1, rpy1), (pos2, rpy2) = pose(t), pose(t + dt), pose(t + 2 * dt)
    v, w = (pos1 - pos) / dt, (rpy1 - rpy) / dt
    loop.plant.set_ground_pose(pos, rpy, v, w, ((pos2 - pos1) / dt - v) / dt,
                               ((rpy2 - rpy1) / dt - w) / dt)
    return pos, rpy


def _support_yaw(loop: ClosedLoop) -> float:
    """Mean yaw of the soles in the controller's kinematics [rad]."""
    state = loop.controller.state
    yaws = [np.arctan2(*state.frame_placement(c.name).rotation[[1, 0], 0])
            for c in loop.robot.contacts]
    return float(np.arctan2(np.mean(np.sin(yaws)), np.mean(np.cos(yaws))))


def follow_support_yaw(loop: ClosedLoop):
    """A tick hook turning the posture's base-orientation reference with the feet about the
    vertical (hidyn stacks only): held to a world yaw, the pelvis would fight a platform
    that turns the feet, and the feet would twist on it."""
    stack = loop.stack
    if stack is None or "posture" not in stack:
        return lambda lp, t: None
    task = stack.task("posture")
    q_ref0 = np.array(task.q_ref, dtype=float)  # type: ignore[attr-defined]
    R0 = pin.Quaternion(q_ref0[6], q_ref0[3], q_ref0[4], q_ref0[5]).toRotationMatrix()
    yaw0 = _support_yaw(loop)

    def hook(lp: ClosedLoop, t: float) -> None:
        q_ref = q_ref0.copy()
        R = pin.rpy.rpyToMatrix(0.0, 0.0, _support_yaw(lp) - yaw0) @ R0
        q_ref[3:7] = pin.Quaternion(R).coeffs()
        task.q_ref = q_ref  # type: ignore[attr-defined]

    return hook


#: the platform's variants: ``told`` (default) the robot is told the platform's motion and holds
#: its CoM still in the world; ``blind`` nothing told (the paper's setting) with the designed
#: momentum feedback :data:`BLIND_BALANCE`; ``blind-pd`` the paper's setting as printed, nothing
#: told and the Table II PD; ``compliant`` blind with soft horizontal PD gains
#: (:data:`COMPLIANT_GAINS`)
PLATFORM_VARIANTS = ("told", "blind", "blind-pd", "compliant")
#: the momentum feedback of the ``blind`` variant when ``balance`` is the default
#: (:data:`~hidyn.controller.balance.DEFAULT_BALANCE`, :mod:`hidyn.controller.balance`). Blind,
#: holding the CoM on the feet at 1 Hz asks for a CoP farther from the CoM than the soles
#: reach; the Table II PD asks for it anyway (its CoPs on the sole edges, a lightly loaded sole
#: sliding), while the designed law keeps its demand inside the support less its margins and
#: both soles loaded (the documentation's Experiments page
#: gives the measured slips).
BLIND_BALANCE = "dcm"
#: the momentum feedback of the ``told`` variant when ``balance`` is the default: the designed
#: DCM feedback too; the designed LQR, the default elsewhere, lets the soles slide 5.6 mm over
#: the run where this one keeps them within 3.7 mm (seeds 0-3; the paper's PD: 3.8 mm)
TOLD_BALANCE = "dcm"
#: [N] the least normal force of each sole in double support in the ``blind`` variant (the
#: designed stack's :class:`~hidyn.tasks.MinimumNormalForce`, 35 N by default): the platform
#: pushes on both soles, and a sole left with 35 N still slid in the last phase (friction use
#: above 1)
BLIND_MIN_NORMAL_FORCE = 60.0
#: (P [1/s^2], D [1/s]) of the horizontal momentum rows in the ``compliant`` variant: the CoM's
#: response to the feet's motion has its corner at ~0.5 Hz, so the 1 Hz platform moves the feet
#: under a CoM that mostly stays. Measured slip (seeds 0/1/2): 4.65/4.71/4.56 mm; narrow:
#: (7, 5) 16 mm, (15, 8) 9.8 mm
COMPLIANT_GAINS = (10.0, 6.0)


def _platform_variant(opts: ScenarioOptions) -> str:
    variant = opts.variant or "told"
    if variant not in PLATFORM_VARIANTS:
        raise ConfigurationError(f"unknown platform variant {variant!r}; use one of "
                                 f"{PLATFORM_VARIANTS}")
    return variant


def _platform_balance(opts: ScenarioOptions) -> ScenarioOptions:
    """``opts`` with the momentum feedback the variant runs: :data:`BLIND_BALANCE` for
    ``blind`` and :data:`TOLD_BALANCE` for ``told`` under the default ``balance`` (another law
    given with ``balance`` is kept; ``blind`` with "paper" is ``blind-pd``), the paper's PD for
    ``blind-pd`` and ``compliant`` (the variants are defined by it)."""
    if opts.controller != "hidyn":
        return opts
    variant = _platform_variant(opts)
    if variant == "blind" and opts.balance == DEFAULT_BALANCE:
        return dataclasses.replace(opts, balance=BLIND_BALANCE)
    if variant == "told" and opts.balance == DEFAULT_BALANCE:
        return dataclasses.replace(opts, balance=TOLD_BALANCE)
    if variant in ("blind-pd", "compliant") and opts.balance != "paper":
        return dataclasses.replace(opts, balance="paper")
    return opts


def _platform_loop(opts: ScenarioOptions) -> ClosedLoop:
    """The platform's loop; blind, under real conditions, with the estimator's raw readings.

    The filters of :meth:`~hidyn.sim.estimation.EstimatorConfig.filtered` predict the joints
    with the planned accelerations. Blind, the plan knows nothing of the platform accelerating
    the feet (up to ~3 m/s^2 here): with the filters the robot fell in the last phase, with the
    raw readings it stands. Told, the plan moves the
    CoM relative to the feet as it really moves, and the filters are kept.
    """
    variant = _platform_variant(opts)
    opts = _platform_balance(opts)
    cond = conditions_with_ground(opts, MOVING_GROUND)
    if opts.conditions == "real" and variant != "told":
        cond = dataclasses.replace(cond, estimator=EstimatorConfig(
            kind=cond.estimator.kind, load_calibration_time=cond.estimator.load_calibration_time))
    loop = ClosedLoop(opts.robot, cond, controller=opts.controller,
                      stack=SCENARIOS["platform"].stack, formulation=opts.formulation,
                      stack_options=opts.stack_options())
    if variant == "blind" and loop.stack is not None and "minimum_normal_force" in loop.stack:
        minimum = loop.stack.task("minimum_normal_force")
        minimum.f_min = BLIND_MIN_NORMAL_FORCE  # type: ignore[attr-defined]
    if variant == "compliant" and loop.stack is not None:
        task = loop.stack.task("momentum")
        P, D = COMPLIANT_GAINS
        task.P = np.r_[P, P, np.broadcast_to(task.P, 3)[2]]  # type: ignore[attr-defined]
        gains = np.array(np.broadcast_to(task.D, 6), dtype=float)  # type: ignore[attr-defined]
        gains[:2] = D
        task.D = gains  # type: ignore[attr-defined]
    return prepare_loop(loop, opts)


@scenario("platform", "double support on a platform moved by +-3 cm in x and y and turned by "
          "+-5 deg about z at 1 Hz with fast direction changes (Sect. IV-B); "
          "--variant told|blind|blind-pd|compliant", 10.0, "table2-balance")
def platform(opts: ScenarioOptions) -> ScenarioResult:
    """The rolling platform: translations and yaw with direction switches, then rest.

    Variants (:data:`PLATFORM_VARIANTS`): ``told`` (default), the robot is told the platform's
    motion, as a robot on a vehicle reads the vehicle's odometry: the CoM target is held still
    in the world (relative to the feet, which the estimate holds still, it moves back by what
    the platform carried the support centre, and the CoM acceleration fed forward is the
    world's, 0), so the feet move under a CoM that needs no horizontal force; ``blind``, the
    paper's setting (nothing told): the CoM target is fixed relative to the feet, with the
    designed momentum feedback :data:`BLIND_BALANCE` (under the default ``balance``), whose
    demand keeps the CoPs off the sole edges and both soles loaded; ``blind-pd``, the same
    with the paper's Table II PD (whatever ``balance`` says), whose demand of following the
    feet at 1 Hz takes CoPs on
    the sole edges (the feed-forward of the platform's acceleration into the momentum rate,
    with that target, asks for it at once); ``compliant``, blind with soft
    horizontal gains of the paper's PD (:data:`COMPLIANT_GAINS`; the PD whatever ``balance``
    says). ``told`` runs the ``balance`` given.
    """
    loop = _platform_loop(opts)
    duration = opts.duration or SCENARIOS["platform"].default_duration
    soles0 = {c.name: loop.plant.sole_pose(c.frame) for c in loop.robot.contacts}
    drift = {name: 0.0 for name in soles0}
    told = _platform_variant(opts) == "told"
    centre0 = np.mean([s.translation for s in soles0.values()], axis=0)
    offset0 = loop.com_offset.copy()

    def carried(t: float) -> np.ndarray:
        """How far the platform has carried the support centre at ``t`` [m]."""
        pos, rpy = platform_pose(t)
        return pos + pin.rpy.rpyToMatrix(rpy) @ centre0 - centre0

    def move(lp: ClosedLoop, t: float) -> None:
        pos, rpy = drive_ground(lp, platform_pose, t)
        if told:
            # the CoM target held still in the world while the platform carries the feet:
            # relative to the feet (the estimate's frame) it moves back by what the platform
            # moved them, and the world CoM acceleration asked for is 0 (no horizontal force)
            d, d1 = carried(t), carried(t + lp.dt)
            shift = np.array([1.0, 1.0, 0.0])
            lp.set_com_target(offset0 - shift * d, -shift * (d1 - d) / lp.dt, np.zeros(3))
        # where each sole is on the platform, against where it started on it
        oMp = pin.SE3(pin.rpy.rpyToMatrix(rpy), pos)
        for c in lp.robot.contacts:
            on_platform = oMp.actInv(lp.plant.sole_pose(c.frame)).translation
            drift[c.name] = max(drift[c.name], float(np.linalg.norm(
                on_platform[:2] - soles0[c.name].translation[:2])))

    loop.on_tick.append(move)
    loop.on_tick.append(follow_support_yaw(loop))
    fell, reason = run_phases(loop, duration)
    end = min(duration, 9.0)
    metrics = compute_metrics(loop, fell, reason, disturbance_end=end)
    metrics.update(platform_variant=_platform_variant(opts),
                   platform_balance=_platform_balance(opts).balance, platform_amplitude_m=0.03,
                   platform_yaw_deg=5.0, platform_frequency_hz=1.0,
                   max_foot_drift_on_platform_m=max(drift.values()))
    return ScenarioResult("platform", _platform_balance(opts), metrics, loop,
                          {"platform_x": (1.0, 3.0), "platform_y": (3.0, 5.0),
                           "platform_yaw": (5.0, 7.0), "platform_all": (7.0, 9.0)})


def board_angle(t: float, amplitude_deg: float, rate_deg_s: float, start: float = 1.0,
                hold: float = 1.0) -> tuple[float, float]:
    """Board tilt: 0 -> +A, hold, -> -A, hold, -> 0, each move minimum-jerk with average rate
    ``rate_deg_s``; (angle [rad], rate [rad/s])."""
    A = np.radians(amplitude_deg)
    rate = np.radians(rate_deg_s)
    waypoints = [(0.0, A), (A, -A), (-A, 0.0)]
    t0 = start
    for a0, a1 in waypoints:
        t1 = t0 + abs(a1 - a0) / rate
        if t < t1:
            s, ds, _ = min_jerk(t, t0, t1)
            return a0 + (a1 - a0) * s, (a1 - a0) * ds
        t0 = t1 + hold
        if t < t0:
            return a1, 0.0
    return 0.0, 0.0


def board_duration(amplitude_deg: float, rate_deg_s: float, start: float = 1.0,
                   hold: float = 1.0) -> float:
    """End time [s] of :func:`board_angle`'s motion."""
    return start + 4 * amplitude_deg / rate_deg_s + 3 * hold


BOARD_VARIANTS = ("sagittal", "lateral")


@scenario("board", "balance board tilting over [-9.5, 9.5] deg at 10 deg/s (Sect. IV-B, Fig. 5); "
          "--variant sagittal|lateral[:AMPLITUDE_DEG[:RATE_DEG_S]]", 10.0, "table2-balance")
def board(opts: ScenarioOptions) -> ScenarioResult:
    """The balance board: the ground tilts about the line under the ankles (pitch when
    sagittal, roll when lateral), up, hold, down to the opposite slope, hold, back to level."""
    parts = (opts.variant or "sagittal").split(":")
    plane = parts[0]
    if plane not in BOARD_VARIANTS:
        raise ConfigurationError(f"unknown board variant {plane!r}; use {BOARD_VARIANTS} "
                                 "optionally followed by :AMPLITUDE_DEG[:RATE_DEG_S]")
    amplitude = float(parts[1]) if len(parts) > 1 else 9.5
    rate = float(parts[2]) if len(parts) > 2 else 10.0
    if not (0 < amplitude <= 30 and rate > 0):
        raise ConfigurationError(f"board amplitude must be in (0, 30] deg and rate > 0, got "
                                 f"{amplitude}, {rate}")
    loop = scenario_loop(opts, SCENARIOS["board"].stack, ground=MOVING_GROUND)
    motion_end = board_duration(amplitude, rate)
    duration = opts.duration or max(SCENARIOS["board"].default_duration, motion_end + 1.5)
    soles = [loop.plant.sole_pose(c.frame).translation for c in loop.robot.contacts]
    pivot = np.mean(soles, axis=0)  # the line under the ankles passes here
    axis = 1 if plane == "sagittal" else 0  # pitch about y, roll about x
    tilt = {"max_deg": 0.0}

    def pose(t: float) -> tuple[np.ndarray, np.ndarray]:
        rpy = np.zeros(3)
        rpy[axis] = board_angle(t, amplitude, rate)[0]
        return pivot - pin.rpy.rpyToMatrix(rpy) @ pivot, rpy

    soles0 = {c.name: loop.plant.sole_pose(c.frame) for c in loop.robot.contacts}
    drift = {name: 0.0 for name in soles0}

    def move(lp: ClosedLoop, t: float) -> None:
        pos, rpy = drive_ground(lp, pose, t)
        R = pin.rpy.rpyToMatrix(rpy)
        oMb = pin.SE3(R, pos)
        for c in lp.robot.contacts:  # where each sole is on the board, against the start
            on_board = oMb.actInv(lp.plant.sole_pose(c.frame)).translation
            drift[c.name] = max(drift[c.name], float(np.linalg.norm(
                on_board[:2] - soles0[c.name].translation[:2])))
        # the soles' tilt away from the board (feet flat on it?)
        for c in lp.robot.contacts:
            n = lp.plant.sole_pose(c.frame).rotation[:, 2]
            tilt["max_deg"] = max(tilt["max_deg"], float(np.degrees(np.arccos(
                np.clip(n @ R[:, 2], -1.0, 1.0)))))

    loop.on_tick.append(move)
    fell, reason = run_phases(loop, duration)
    metrics = compute_metrics(loop, fell, reason, disturbance_end=motion_end)
    metrics.update(plane=plane, amplitude_deg=amplitude, rate_deg_s=rate,
                   max_sole_tilt_from_board_deg=tilt["max_deg"],
                   max_foot_drift_on_board_m=max(drift.values()))
    return ScenarioResult("board", opts, metrics, loop, {"board_moving": (1.0, motion_end)})


