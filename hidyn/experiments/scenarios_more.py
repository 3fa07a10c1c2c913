"""More of the paper's experiments (Sect. IV-A, IV-B, IV-D): block, platform, board,
single support and stepping.

A scenario family listed in :data:`hidyn.experiments.registry.FAMILIES`, like
:mod:`hidyn.experiments.scenarios`. Every scenario runs with both controllers: for the
baseline (which has no force regulariser) unloading a foot is skipped and the swing-foot task
is added to its motion stage as a soft task.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import pinocchio as pin

from hidyn.errors import ConfigurationError
from hidyn.experiments.loop import ClosedLoop
from hidyn.experiments.metrics import compute_metrics
from hidyn.experiments.scenarios import (
    SCENARIOS,
    ScenarioOptions,
    ScenarioResult,
    make_loop,
    prepare_loop,
    push_body,
    run_phases,
    scenario,
)
from hidyn.model.robots import Robot, load_robot
from hidyn.sim import Conditions
from hidyn.sim.plant import Block, GroundConfig
from hidyn.tasks import FrameTask, MomentumTask

__all__ = ["block_posture", "min_jerk"]

#: peak force of the single-support pushes [N] (Sect. IV-D: "peak forces up to 150N")
PUSH_PEAK_FORCE = 150.0


# ------------------------------------------------------------------------ helpers
def min_jerk(t: float, t0: float, t1: float) -> tuple[float, float, float]:
    """Minimum-jerk blend from 0 to 1 over [t0, t1]: (s, ds/dt [1/s], d2s/dt2 [1/s^2])."""
    if t <= t0:
        return 0.0, 0.0, 0.0
    if t >= t1:
        return 1.0, 0.0, 0.0
    T = t1 - t0
    x = (t - t0) / T
    s = x**3 * (10 - 15 * x + 6 * x**2)
    ds = 30 * x**2 * (1 - x) ** 2 / T
    dds = 60 * x * (1 - x) * (1 - 2 * x) / T**2
    return s, ds, dds


def _conditions_with_ground(opts: ScenarioOptions, ground: GroundConfig) -> Conditions:
    cond = opts.make_conditions()
    return dataclasses.replace(cond, plant=dataclasses.replace(cond.plant, ground=ground))


def _loop(opts: ScenarioOptions, stack: str, ground: GroundConfig | None = None,
          robot: str | None = None, q0: np.ndarray | None = None) -> ClosedLoop:
    """The closed loop of a scenario (optionally with a ground feature), reset."""
    if ground is None and robot is None and q0 is None:
        return make_loop(opts, stack)
    cond = opts.make_conditions() if ground is None else _conditions_with_ground(opts, ground)
    loop = ClosedLoop(robot or opts.robot, cond, controller=opts.controller, stack=stack,
                      formulation=opts.formulation, q0=q0)
    if q0 is not None:
        _set_posture_reference(loop, q0)
    return prepare_loop(loop, opts)


def _set_posture_reference(loop: ClosedLoop, q_ref: np.ndarray) -> None:
    if loop.stack is not None:
        loop.stack.task("posture").q_ref = q_ref  # type: ignore[attr-defined]
    else:
        loop.controller.posture_reference = q_ref  # type: ignore[attr-defined]


def _half_sine_push(loop: ClosedLoop, body: str, impulse: float, direction_deg: float,
                    start: float, peak: float = PUSH_PEAK_FORCE,
                    segments: int = 12) -> tuple[float, float]:
    """A stick push: a half-sine force of ``peak`` [N] carrying ``impulse`` [N s].

    Its width is ``pi impulse / (2 peak)`` (5.8 N s at 150 N: 61 ms). Returns (start, end) [s].
    """
    width = np.pi * impulse / (2.0 * peak)
    dt = loop.plant.config.physics_dt
    n = max(1, min(segments, round(width / dt)))
    edges = start + width * np.arange(n + 1) / n
    u = np.array([np.cos(np.radians(direction_deg)), np.sin(np.radians(direction_deg)), 0.0])
    # each segment carries the impulse of its slice of the half sine
    cum = impulse * (1 - np.cos(np.pi * (edges - start) / width)) / 2
    for k in range(n):
        seg_dt = round((edges[k + 1] - edges[k]) / dt) * dt
        if seg_dt <= 0:
            continue
        force = (cum[k + 1] - cum[k]) / seg_dt * u
        loop.plant.apply_push(body, force, start=edges[k], duration=seg_dt)
    return float(start), float(edges[-1])


def _sole_position(loop: ClosedLoop, contact: str) -> np.ndarray:
    state = loop.controller.state
    return state.frame_placement(state.contact_frame(contact)).translation.copy()


def _switch_contacts(loop: ClosedLoop, contacts: tuple[str, ...]) -> None:
    """Change the contact set keeping the world CoM target where it is."""
    target = loop.support_center() + loop.com_offset
    loop.controller.set_active_contacts(contacts)
    loop.com_offset = target - loop.support_center()


def _com_over(loop: ClosedLoop, stance: str, offset: np.ndarray,
              velocity: np.ndarray | None = None,
              acceleration: np.ndarray | None = None) -> None:
    """Desired CoM = the stance sole + ``offset`` [m] (the controller's kinematics).

    While a foot is being unloaded it is still an active contact but carries no load and may
    leave the ground slightly; a target relative to the centre of the active contacts would
    follow it, so single-support targets are kept relative to the stance sole.
    """
    target = _sole_position(loop, stance) + offset
    loop.set_com_target(target - loop.support_center(), velocity, acceleration)


def _unload(loop: ClosedLoop, contact: str) -> bool:
    """Unload a contact with the GRF regulariser (hidyn only); False if there is none."""
    if loop.stack is None or "force_regularizer" not in loop.stack:
        return False
    loop.stack.task("force_regularizer").unload(contact)  # type: ignore[attr-defined]
    return True


def _release(loop: ClosedLoop, contact: str) -> None:
    if loop.stack is not None and "force_regularizer" in loop.stack:
        loop.stack.task("force_regularizer").release(contact)  # type: ignore[attr-defined]


def _add_swing_task(loop: ClosedLoop, contact: str, priority: int = 3,
                    weight: float = 1.0) -> FrameTask:
    """The swing-foot task on a contact's sole, parked where the sole is now.

    Added to the hidyn stack at ``priority``; for the baseline, to its motion stage (soft, with
    the CoM and posture).
    """
    from hidyn.controller.stacks import StackGains

    gains = StackGains()
    frame = loop.robot.contact(contact).frame
    stack = loop.stack if loop.stack is not None else loop.controller.stack
    if "swing_foot" in stack:
        task = stack.task("swing_foot")
    else:
        task = FrameTask(frame, P=gains.swing_P, D=gains.swing_D, name="swing_foot")
        stack.add(task, priority if loop.stack is not None else 2, weight=weight)
    state = loop.controller.state
    task.set_target(pin.SE3(state.frame_placement(frame)))  # type: ignore[attr-defined]
    return task  # type: ignore[return-value]


def _remove_swing_task(loop: ClosedLoop) -> None:
    stack = loop.stack if loop.stack is not None else loop.controller.stack
    if "swing_foot" in stack:
        stack.remove("swing_foot")


def _phase_stats(loop: ClosedLoop, single: list[tuple[float, float]]) -> dict:
    """Controller time [ms] (median, p99, max) in double and single support."""
    a = loop.log.arrays()
    t, step = a["t"], a["step_time"]
    in_single = np.zeros_like(t, dtype=bool)
    for t0, t1 in single:
        in_single |= (t >= t0) & (t < t1)

    def stats(x):
        if not x.size:
            return None
        return {"median": float(np.median(x) * 1e3), "p99": float(np.percentile(x, 99) * 1e3),
                "max": float(x.max() * 1e3)}

    return {"solve_ms_double_support": stats(step[~in_single]),
            "solve_ms_single_support": stats(step[in_single])}


# ------------------------------------------------------------------ block posture
def block_posture(robot: Robot, height: float, iterations: int = 60) -> np.ndarray:
    """Standing configuration with the left sole ``height`` [m] up (on a block), the right
    on the floor, both soles flat, the base upright, the CoM over the same point as in the
    reference posture (damped Gauss-Newton on the configuration manifold).

    Raises:
        ConfigurationError: the solve does not converge to 1e-6.
    """
    model = robot.model
    data = model.createData()
    q_ref = np.array(robot.reference_q)
    pin.framesForwardKinematics(model, data, q_ref)
    left = robot.contact("left_foot").frame
    right = robot.contact("right_foot").frame
    fl, fr = model.getFrameId(left), model.getFrameId(right)
    target_l = pin.SE3(data.oMf[fl])
    target_l.translation = target_l.translation + np.array([0.0, 0.0, height])
    target_r = pin.SE3(data.oMf[fr])
    com_xy = pin.centerOfMass(model, data, q_ref)[:2].copy()
    base_rotation = pin.Quaternion(q_ref[6], q_ref[3], q_ref[4], q_ref[5]).toRotationMatrix()
    q = q_ref.copy()
    q[2] += height / 2
    err_norm = np.inf
    for _ in range(iterations):
        pin.computeJointJacobians(model, data, q)
        pin.framesForwardKinematics(model, data, q)
        rows, errs = [], []
        for fid, target in ((fl, target_l), (fr, target_r)):
            oMf = data.oMf[fid]
            rows.append(pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED))
            errs.append(np.r_[target.translation - oMf.translation,
                              pin.log3(target.rotation @ oMf.rotation.T)])
        rows.append(pin.jacobianCenterOfMass(model, data, q)[:2])
        errs.append(com_xy - data.com[0][:2])
        R = pin.Quaternion(q[6], q[3], q[4], q[5]).toRotationMatrix()
        J_base = np.zeros((3, model.nv))
        J_base[:, 3:6] = np.eye(3)
        rows.append(J_base)
        errs.append(pin.log3(R.T @ base_rotation))
        J, e = np.vstack(rows), np.concatenate(errs)
        err_norm = float(np.linalg.norm(e))
        if err_norm < 1e-9:
            break
        # Gauss-Newton step, the pull towards the reference joints kept in its null space
        posture = pin.difference(model, q, q_ref)
        posture[:6] = 0.0
        J_pinv = np.linalg.pinv(J, rcond=1e-6)
        dq = J_pinv @ e + 0.5 * (posture - J_pinv @ (J @ posture))
        q = pin.integrate(model, q, dq)
    if err_norm > 1e-6:
        raise ConfigurationError(f"block posture did not converge (residual {err_norm:.2e}) "
                                 f"for a {height} m block on {robot.name}")
    return q


# ---------------------------------------------------------------------- scenarios
@scenario("block", "double support with the left foot on a block, push mid-run (Sect. IV-B); "
          "--variant HEIGHT [m], default 0.05", 4.0, "table2-balance")
def block(opts: ScenarioOptions) -> ScenarioResult:
    """Feet not co-planar: the left sole on a block, the right on the floor, a push mid-run."""
    height = 0.05 if opts.variant is None else float(opts.variant)
    if not 0 < height <= 0.15:
        raise ConfigurationError(f"block height must be in (0, 0.15] m, got {height}")
    robot = load_robot(opts.robot)
    q0 = block_posture(robot, height)
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q0)
    left = data.oMf[robot.model.getFrameId(robot.contact("left_foot").frame)].translation
    ground = GroundConfig(blocks=(Block(center=(float(left[0]), float(left[1])), size=(0.3, 0.2),
                                        height=height),))
    loop = _loop(opts, SCENARIOS["block"].stack, ground=ground, robot=robot, q0=q0)
    duration = opts.duration or SCENARIOS["block"].default_duration
    impulse = 8.0 if opts.impulse is None else opts.impulse
    direction = 0.0 if opts.direction is None else opts.direction
    body = push_body(loop, opts.point or "pelvis")
    t_push, width = duration / 2 - 0.5, 0.1
    u = np.array([np.cos(np.radians(direction)), np.sin(np.radians(direction)), 0.0])
    loop.plant.apply_push(body, impulse / width * u, start=t_push, duration=width)
    fell, reason = run_phases(loop, duration)
    metrics = compute_metrics(loop, fell, reason, disturbance_end=t_push + width)
    metrics.update(block_height_m=height, impulse_ns=impulse, direction_deg=direction,
                   push_body=body,
                   feet_in_contact_end={c.name: loop.plant.in_contact(c.frame)
                                        for c in loop.robot.contacts})
    return ScenarioResult("block", opts, metrics, loop, {"push": (t_push, t_push + width)})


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


@scenario("platform", "double support on a platform moved by +-3 cm in x and y and turned by "
          "+-5 deg about z at 1 Hz with fast direction changes (Sect. IV-B)", 10.0,
          "table2-balance")
def platform(opts: ScenarioOptions) -> ScenarioResult:
    """The rolling platform: translations and yaw with direction switches, then rest."""
    loop = _loop(opts, SCENARIOS["platform"].stack, ground=GroundConfig(platform=True))
    duration = opts.duration or SCENARIOS["platform"].default_duration
    soles0 = {c.name: loop.plant.sole_pose(c.frame) for c in loop.robot.contacts}
    drift = {name: 0.0 for name in soles0}

    def move(lp: ClosedLoop, t: float) -> None:
        pos, rpy = platform_pose(t)
        lp.plant.set_ground_pose(pos, rpy)
        # where each sole is on the platform, against where it started on it
        oMp = pin.SE3(pin.rpy.rpyToMatrix(rpy), pos)
        for c in lp.robot.contacts:
            on_platform = oMp.actInv(lp.plant.sole_pose(c.frame)).translation
            drift[c.name] = max(drift[c.name], float(np.linalg.norm(
                on_platform[:2] - soles0[c.name].translation[:2])))

    loop.on_tick.append(move)
    fell, reason = run_phases(loop, duration)
    end = min(duration, 9.0)
    metrics = compute_metrics(loop, fell, reason, disturbance_end=end)
    metrics.update(platform_amplitude_m=0.03, platform_yaw_deg=5.0, platform_frequency_hz=1.0,
                   max_foot_drift_on_platform_m=max(drift.values()))
    return ScenarioResult("platform", opts, metrics, loop,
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
    loop = _loop(opts, SCENARIOS["board"].stack, ground=GroundConfig(platform=True))
    motion_end = board_duration(amplitude, rate)
    duration = opts.duration or max(SCENARIOS["board"].default_duration, motion_end + 1.5)
    soles = [loop.plant.sole_pose(c.frame).translation for c in loop.robot.contacts]
    pivot = np.mean(soles, axis=0)  # the line under the ankles passes here
    axis = 1 if plane == "sagittal" else 0  # pitch about y, roll about x
    tilt = {"max_deg": 0.0}

    def move(lp: ClosedLoop, t: float) -> None:
        angle, _ = board_angle(t, amplitude, rate)
        rpy = np.zeros(3)
        rpy[axis] = angle
        R = pin.rpy.rpyToMatrix(rpy)
        lp.plant.set_ground_pose(pivot - R @ pivot, rpy)
        # the soles' tilt away from the board (feet flat on it?)
        for c in lp.robot.contacts:
            n = lp.plant.sole_pose(c.frame).rotation[:, 2]
            tilt["max_deg"] = max(tilt["max_deg"], float(np.degrees(np.arccos(
                np.clip(n @ R[:, 2], -1.0, 1.0)))))

    loop.on_tick.append(move)
    fell, reason = run_phases(loop, duration)
    metrics = compute_metrics(loop, fell, reason, disturbance_end=motion_end)
    metrics.update(plane=plane, amplitude_deg=amplitude, rate_deg_s=rate,
                   max_sole_tilt_from_board_deg=tilt["max_deg"])
    return ScenarioResult("board", opts, metrics, loop, {"board_moving": (1.0, motion_end)})


@scenario("single-support", "CoM over the left foot, unload and lift the right foot 10 cm, "
          "push in single support (Sect. IV-D, Table IV, Fig. 7)", 7.0, "table4-single-support")
def single_support(opts: ScenarioOptions) -> ScenarioResult:
    """Double -> single support and a push on one foot (Sect. IV-D).

    0-2 s CoM over the left sole (1 cm inwards); 2-3 s unload the right foot (the swing-foot
    task is added then, parked, to hold the unloaded foot) and centre the CoM on the sole; 3 s
    remove the right contact; 3.2-4.2 s lift the foot 10 cm; 5 s a half-sine push of ``--impulse``
    (default 5.0 N s, peak 150 N) at ``--direction`` (default 180: from the front).
    """
    loop = _loop(opts, SCENARIOS["single-support"].stack)
    duration = opts.duration or SCENARIOS["single-support"].default_duration
    stance, swing = "left_foot", "right_foot"
    t_shift, t_unload, t_switch, t_lift0, t_lift1 = 2.0, 2.0, 3.0, 3.2, 4.2
    t_push = 5.0
    # CoM over the stance sole, first 1 cm towards the other foot (the unloaded foot keeps a
    # little load until the regulariser takes it off), centred during the unloading
    offset0 = loop.controller.state.com - _sole_position(loop, stance)
    inward = np.sign(_sole_position(loop, swing)[1] - _sole_position(loop, stance)[1]) * 0.01
    over = np.array([offset0[0], inward, offset0[2]])
    centred = np.array([offset0[0], 0.0, offset0[2]])
    impulse = 5.0 if opts.impulse is None else opts.impulse
    direction = 180.0 if opts.direction is None else opts.direction
    body = push_body(loop, opts.point or "pelvis")
    push = _half_sine_push(loop, body, impulse, direction, t_push) if impulse > 0 else None
    state: dict = {"unloaded": False, "switched": False, "swing": None, "sole0": None}

    def script(lp: ClosedLoop, t: float) -> None:
        if t <= t_shift:
            s, ds, dds = min_jerk(t, 0.0, t_shift)
            d = over - offset0
        else:
            s, ds, dds = min_jerk(t, t_unload, t_switch)
            d = centred - over
        start = offset0 if t <= t_shift else over
        _com_over(lp, stance, start + s * d, ds * d, dds * d)
        if t >= t_unload and not state["unloaded"]:
            state["unloaded"] = True
            _unload(lp, swing)
            # the swing-foot task holds the unloaded foot where it is: with no load, nothing
            # else feeds its position back (the contact rows ask zero acceleration only)
            task = _add_swing_task(lp, swing)
            state["swing"] = task
            state["sole0"] = pin.SE3(task.target)
        if t >= t_switch and not state["switched"]:
            state["switched"] = True
            _switch_contacts(lp, (stance,))
        if state["swing"] is not None:
            s, ds, dds = min_jerk(t, t_lift0, t_lift1)
            up = np.array([0.0, 0.0, 0.10])
            target = pin.SE3(state["sole0"])
            target.translation = state["sole0"].translation + s * up
            state["swing"].set_target(target, np.r_[ds * up, np.zeros(3)],
                                      np.r_[dds * up, np.zeros(3)])

    loop.on_tick.append(script)
    fell, reason = run_phases(loop, duration)
    end = push[1] if push is not None and duration > push[1] else None
    metrics = compute_metrics(loop, fell, reason, disturbance_end=end, switch_times=(t_switch,))
    swing_height = loop.plant.sole_pose(loop.robot.contact(swing).frame).translation[2]
    metrics.update(impulse_ns=impulse, push_peak_n=PUSH_PEAK_FORCE if push else 0.0,
                   direction_deg=direction, push_body=body,
                   unloading=loop.stack is not None,
                   swing_foot_height_m=float(swing_height),
                   swing_foot_in_contact_end=loop.plant.in_contact(loop.robot.contact(swing).frame))
    events = {"single_support": (t_switch, duration), "switch": t_switch}
    if push is not None:
        events["push"] = push
    return ScenarioResult("single-support", opts, metrics, loop, events)


#: the stepping motion's unloading: the right contact is removed once its planned normal force
#: is below this fraction of the robot's weight, at the earliest STEP_MIN_UNLOAD after the
#: unloading started, at the latest STEP_MAX_UNLOAD after it (an unloaded foot that is still a
#: contact gets no position feedback: under model error it starts to lift, so do not wait)
STEP_UNLOADED_FRACTION = 0.02
STEP_MIN_UNLOAD = 0.1  # [s]
STEP_MAX_UNLOAD = 0.5  # [s]
#: after the nominal landing time the swing target keeps descending at this speed [m/s] until
#: the foot's F/T sensor reads a load (at most STEP_PROBE_TIMEOUT [s])
STEP_PROBE_SPEED = 0.05
STEP_PROBE_TIMEOUT = 0.5
#: row weight of the swing foot's moment regulariser (relative to the GRF regulariser's 1)
STEP_SWING_MOMENT_WEIGHT = 20.0


def _add_swing_moment_regularizer(loop: ClosedLoop, contact: str,
                                  weight: float = STEP_SWING_MOMENT_WEIGHT) -> bool:
    """Penalise the tangential forces and moments of a lightly loaded foot, hidyn only.

    The GRF regulariser weighs the moments of both feet alike, so the foot that carries a few
    newtons gets as large a moment as the loaded one and its CoP runs to the sole edge (the foot
    then tips and slides). Weighted at the regulariser's level, this puts the moments on the
    loaded foot. Used before unloading a foot and while loading it again after touch-down.
    """
    if loop.stack is None or "force_regularizer" not in loop.stack:
        return False
    from hidyn.tasks import ForceRegularizer

    if "swing_moments" in loop.stack:
        loop.stack.task("swing_moments").weight = weight
        return True
    loop.stack.add(ForceRegularizer((contact,), name="swing_moments"),
                   loop.stack.priority_of("force_regularizer"), weight=weight)
    return True


def _remove_swing_moment_regularizer(loop: ClosedLoop) -> None:
    if loop.stack is not None and "swing_moments" in loop.stack:
        loop.stack.remove("swing_moments")


def _planned_normal_force(loop: ClosedLoop, contact: str) -> float | None:
    """The last tick's planned normal force on ``contact`` [N] (None before the first tick)."""
    out = loop.last_output
    if out is None or contact not in out.wrenches:
        return None
    R = loop.controller.state.frame_placement(loop.robot.contact(contact).frame).rotation
    return float((R.T @ out.wrenches[contact][:3])[2])


#: [1/s] damping of the centroidal angular momentum added to Table I for the stepping motion
STEP_ANGULAR_MOMENTUM_D = 8.0


def stepping_script(loop: ClosedLoop) -> tuple[Callable[[ClosedLoop, float], None], dict]:
    """The stepping motion's tick script for a loop on a Table I stack, and its state.

    See :func:`stepping` for the timeline. ``state`` records ``t_lift`` and ``t_touch`` [s]
    (None until they happen) and ``fz_switch`` [N], the planned normal force at lift-off.
    """
    stance, swing = "left_foot", "right_foot"
    t_shift, centre_time, swing_time, back_time = 1.5, 0.5, 1.2, 1.5
    offset0 = loop.controller.state.com - _sole_position(loop, stance)
    mid0 = loop.com_offset.copy()  # the CoM over the middle of the feet
    inward = np.sign(_sole_position(loop, swing)[1] - _sole_position(loop, stance)[1]) * 0.01
    over = np.array([offset0[0], inward, offset0[2]])
    centred = np.array([offset0[0], 0.0, offset0[2]])
    step = np.array([0.10, 0.0, 0.0])
    lift = 0.05
    unloaded_force = STEP_UNLOADED_FRACTION * loop.controller.state.mass * 9.81
    _add_swing_moment_regularizer(loop, swing)
    if loop.stack is not None and "angular_momentum" not in loop.stack:
        # Table I regulates no angular momentum; with arms and torso under real conditions the
        # sensor noise then reaches the CoPs through the full-rank posture level. Damping the
        # centroidal angular momentum at the CoM's priority keeps the landed foot loaded.
        loop.stack.add(MomentumTask(P=0.0, D=STEP_ANGULAR_MOMENTUM_D, components="angular",
                                    name="angular_momentum"), 3)
    state: dict = {"phase": "double", "swing": None, "sole0": None, "t_lift": None,
                   "t_touch": None, "back_from": None, "fz_switch": None,
                   "stance0": None}

    def script(lp: ClosedLoop, t: float) -> None:
        phase = state["phase"]
        if phase in ("double", "unload"):
            s, ds, dds = min_jerk(t, 0.0, t_shift)
            d = over - offset0
            _com_over(lp, stance, offset0 + s * d, ds * d, dds * d)
        if phase == "double" and t >= t_shift:
            _unload(lp, swing)
            state["phase"] = "unload"
        elif phase == "unload":
            fz = _planned_normal_force(lp, swing)
            unloaded = fz is not None and fz < unloaded_force
            if (t >= t_shift + STEP_MIN_UNLOAD and (unloaded or lp.stack is None)) \
                    or t >= t_shift + STEP_MAX_UNLOAD:
                state["fz_switch"] = fz
                _switch_contacts(lp, (stance,))
                _remove_swing_moment_regularizer(lp)
                # parked where the foot is now, so the task starts where the contact left it
                state["swing"] = _add_swing_task(lp, swing, priority=3)
                state["sole0"] = pin.SE3(state["swing"].target)
                state["stance0"] = pin.SE3(lp.controller.state.frame_placement(
                    lp.robot.contact(stance).frame))
                state["t_lift"] = t
                state["phase"] = "swing"
        if state["phase"] == "swing":
            t0 = state["t_lift"]
            s, ds, dds = min_jerk(t, t0, t0 + centre_time)
            d = centred - over
            _com_over(lp, stance, over + s * d, ds * d, dds * d)
            s, ds, dds = min_jerk(t, t0, t0 + swing_time)
            # forward: minimum jerk; height: 16 s^2 (1 - s)^2 bump, landing 2 mm deep
            h = 16 * s**2 * (1 - s) ** 2
            dh = 32 * s * (1 - s) * (1 - 2 * s)
            ddh = 32 * (1 - 6 * s + 6 * s**2)
            z, dz = lift * h - 0.002 * s, lift * dh * ds - 0.002 * ds
            ddz = lift * (ddh * ds**2 + dh * dds) - 0.002 * dds
            t_land = t0 + swing_time
            if t > t_land:
                # not loaded yet (the swing PD sags under model error): keep going down slowly
                z, dz = z - STEP_PROBE_SPEED * (t - t_land), -STEP_PROBE_SPEED
            target = pin.SE3(state["sole0"])
            target.translation = state["sole0"].translation + s * step + np.array([0, 0, z])
            vel = np.r_[ds * step + np.array([0, 0, dz]), np.zeros(3)]
            acc = np.r_[dds * step + np.array([0, 0, ddz]), np.zeros(3)]
            # relative to the stance sole in the controller's kinematics, like the CoM target:
            # the estimated base drifts (IMU integration), the stance foot does not move
            oMs = lp.controller.state.frame_placement(lp.robot.contact(stance).frame)
            to_world = oMs * state["stance0"].inverse()
            rot = np.kron(np.eye(2), to_world.rotation)
            state["swing"].set_target(to_world * target, rot @ vel, rot @ acc)
            loaded = swing in (lp.log.cop_meas[-1] if lp.log.cop_meas else {})
            if (t >= t_land and loaded) or t >= t_land + STEP_PROBE_TIMEOUT:
                _remove_swing_task(lp)
                _switch_contacts(lp, (stance, swing))
                _release(lp, swing)
                _add_swing_moment_regularizer(lp, swing)
                state["t_touch"] = t
                state["back_from"] = lp.com_offset.copy()
                state["phase"] = "back"
        if state["phase"] == "back":
            t0 = state["t_touch"] + 0.2
            s, ds, dds = min_jerk(t, t0, t0 + back_time)
            d = mid0 - state["back_from"]
            lp.set_com_target(state["back_from"] + s * d, ds * d, dds * d)
            # the landed foot takes its share of the moments as it takes its share of the load
            if s >= 1.0:
                _remove_swing_moment_regularizer(lp)
            elif lp.stack is not None and "swing_moments" in lp.stack:
                lp.stack.task("swing_moments").weight = 1.0 + (STEP_SWING_MOMENT_WEIGHT - 1.0) * (1.0 - s)

    return script, state


@scenario("stepping", "the Table I stepping motion on sarcos-full: double -> single -> double "
          "support, right foot 10 cm forward (Sect. IV-A, Fig. 3)", 6.0, "table1-stepping")
def stepping(opts: ScenarioOptions) -> ScenarioResult:
    """One step of the right foot (Sect. IV-A), for the solve-time series of Fig. 3.

    0-1.5 s CoM over the left sole (1 cm inwards), the right foot's moments kept small by a
    regulariser of their own; from 1.5 s unload the right foot (the GRF regulariser drives its
    whole wrench to zero) and, once its planned normal force is below 2 % of the weight (within
    0.1-0.5 s), remove the right contact and add the swing-foot task parked at the foot's pose
    of that moment; centre the CoM on the sole over 0.5 s and swing the foot 5 cm up and 10 cm
    forward and down over 1.2 s (aiming 2 mm into the floor, then lower at 5 cm/s); re-add the
    contact when its F/T sensor reads a load (release the unloading, drop the swing task, keep
    the moments of the landed foot small at first); then CoM back to the middle of the feet
    over 1.5 s. The swing target is kept relative to the stance sole (the estimated base
    drifts).
    """
    robot = "sarcos-full" if opts.robot == "sarcos-lower-body" else opts.robot
    opts = dataclasses.replace(opts, robot=robot)
    loop = _loop(opts, SCENARIOS["stepping"].stack, robot=robot)
    duration = opts.duration or SCENARIOS["stepping"].default_duration
    swing = "right_foot"
    script, state = stepping_script(loop)
    loop.on_tick.append(script)
    fell, reason = run_phases(loop, duration)
    t_lift, t_touch = state["t_lift"], state["t_touch"]
    switches = tuple(t for t in (t_lift, t_touch) if t is not None)
    metrics = compute_metrics(loop, fell, reason, switch_times=switches)
    sole = loop.plant.sole_pose(loop.robot.contact(swing).frame).translation
    start = loop.log.t[0] if loop.log.t else 0.0
    single = (t_lift, t_touch if t_touch is not None else duration) if t_lift is not None else None
    metrics.update(_phase_stats(loop, [single] if single is not None else []))
    metrics.update(liftoff_s=t_lift, touchdown_s=t_touch, step_length_m=float(sole[0]),
                   swing_normal_force_at_liftoff_n=state["fz_switch"],
                   swing_foot_in_contact_end=loop.plant.in_contact(loop.robot.contact(swing).frame),
                   solve_time_series_s="log.npz: step_time", log_start_s=start)
    events: dict = {}
    if single is not None:
        events.update(single_support=single, switch=t_lift)
    if t_touch is not None:
        events["touchdown"] = t_touch
    return ScenarioResult("stepping", opts, metrics, loop, events)
