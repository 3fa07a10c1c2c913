"""Building blocks of the contact-phase scenarios: a loop on moving ground, minimum-jerk
shifts of the CoM, unloading and releasing a contact, the swing-foot task, single-support
pushes and per-phase statistics.

Every scenario runs with both controllers: for the baseline (which has no force regulariser)
unloading a foot is skipped and the swing-foot task is added to its motion stage as a soft task.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin

from hidyn.controller import contact_phases
from hidyn.experiments.loop import ClosedLoop
from hidyn.experiments.metrics import switch_torque_jump, torque_jump_floor
from hidyn.experiments.scenarios.base import (
    ScenarioOptions,
    make_loop,
    prepare_loop,
)
from hidyn.model.capturability import CaptureBounds, capture_bounds
from hidyn.sim import Conditions
from hidyn.sim.plant import GroundConfig
from hidyn.tasks import FrameTask

#: peak force of the single-support pushes [N] (Sect. IV-D: "peak forces up to 150N")
PUSH_PEAK_FORCE = 150.0
#: [N] the constant push of ``constant-push`` (40 N on sarcos-lower-body) ...
CONSTANT_PUSH_FORCE = 40.0
#: ... capped at this share of the robot's static push capacity (:func:`static_push_capacity`;
#: sarcos-lower-body's is 72 N forward at the pelvis, so it keeps its 40 N)
CONSTANT_PUSH_SHARE = 0.56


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


def conditions_with_ground(opts: ScenarioOptions, ground: GroundConfig) -> Conditions:
    cond = opts.make_conditions()
    return dataclasses.replace(cond, plant=dataclasses.replace(cond.plant, ground=ground))


def scenario_loop(opts: ScenarioOptions, stack: str, ground: GroundConfig | None = None,
          robot: str | None = None, q0: np.ndarray | None = None) -> ClosedLoop:
    """The closed loop of a scenario (optionally with a ground feature), reset."""
    if ground is None and robot is None and q0 is None:
        return make_loop(opts, stack)
    cond = opts.make_conditions() if ground is None else conditions_with_ground(opts, ground)
    loop = ClosedLoop(robot or opts.robot, cond, controller=opts.controller, stack=stack,
                      formulation=opts.formulation, q0=q0, stack_options=opts.stack_options(robot))
    if q0 is not None:
        set_posture_reference(loop, q0)
    return prepare_loop(loop, opts)


def set_posture_reference(loop: ClosedLoop, q_ref: np.ndarray) -> None:
    if loop.stack is not None:
        loop.stack.task("posture").q_ref = q_ref  # type: ignore[attr-defined]
    else:
        loop.controller.posture_reference = q_ref  # type: ignore[attr-defined]


def half_sine_push(loop: ClosedLoop, body: str, impulse: float, direction_deg: float,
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


#: [N s] the push of ``push`` (8 N s on sarcos-lower-body, Sect. IV-B) ...
PUSH_IMPULSE = 8.0
#: ... capped at this share of the robot's capture-point bound (:func:`capture_bound`;
#: sarcos-lower-body's is 22.0 N s forward, so it keeps its 8 N s)
PUSH_SHARE = 0.37


def support_bounds(loop: ClosedLoop) -> CaptureBounds:
    """The capture bounds (:func:`hidyn.model.capturability.capture_bounds`) of the robot
    standing as the controller estimates it now, on its active contacts, each sole less the
    CoP constraint's margin."""
    stack = loop.stack
    margin = (float(stack.task("cop_constraint").margin)  # type: ignore[attr-defined]
              if stack is not None and "cop_constraint" in stack else 0.0)
    return capture_bounds(loop.robot, loop.controller.state.q,
                          list(loop.controller.active_contacts), margin=margin)


def capture_bound(loop: ClosedLoop, direction_deg: float) -> float:
    """The linear inverted pendulum's bound on an impulsive push [N s] in ``direction_deg``
    without a step (B0 of :mod:`hidyn.model.capturability`): the largest CoM velocity whose
    capture point ``x + v / omega`` stays in the support polygon (:func:`support_bounds`),
    times the mass; ``omega = sqrt(g / h)`` at the CoM height now."""
    return float(support_bounds(loop).impulse(direction_deg))


def push_impulse(loop: ClosedLoop, direction_deg: float) -> float:
    """The default impulse of ``push`` [N s]: :data:`PUSH_IMPULSE`, at most :data:`PUSH_SHARE`
    of the robot's :func:`capture_bound` (8 N s is 36 % of sarcos-lower-body's bound and 71 %
    of g1's, which falls under it even under ideal conditions)."""
    return float(min(PUSH_IMPULSE, PUSH_SHARE * capture_bound(loop, direction_deg)))


def static_push_capacity(loop: ClosedLoop, body: str, direction_deg: float) -> float:
    """The largest steady horizontal force [N] at ``body`` in ``direction_deg`` that the robot
    standing at its CoM now can carry without leaning: its weight times the distance from the
    CoM to the edge of the support polygon (the soles less the CoP margin) along the push,
    over the height of the push point above the soles (the controller's model and estimate).
    """
    state = loop.controller.state
    bounds = support_bounds(loop)
    data = loop.robot.model.createData()
    com_z = pin.centerOfMass(loop.robot.model, data, state.q)[2]
    pin.framesForwardKinematics(loop.robot.model, data, state.q)
    height = data.oMf[loop.robot.model.getFrameId(body)].translation[2] - (com_z
                                                                           - bounds.com_height)
    return bounds.distance(direction_deg) * bounds.mass * bounds.gravity / max(height, 1e-3)


def constant_push_force(loop: ClosedLoop, body: str, direction_deg: float) -> float:
    """The default force of ``constant-push`` [N]: :data:`CONSTANT_PUSH_FORCE`, at most
    :data:`CONSTANT_PUSH_SHARE` of the robot's :func:`static_push_capacity` (a 40 N push at the
    pelvis of a 33-49 kg robot on 17-18 cm soles asks for its whole capacity: no controller
    holds it without leaning or stepping)."""
    return float(min(CONSTANT_PUSH_FORCE,
                     CONSTANT_PUSH_SHARE * static_push_capacity(loop, body, direction_deg)))


def sole_position(loop: ClosedLoop, contact: str) -> np.ndarray:
    state = loop.controller.state
    return state.frame_placement(state.contact_frame(contact)).translation.copy()


def switch_contacts(loop: ClosedLoop, contacts: tuple[str, ...]) -> None:
    """Change the contact set keeping the world CoM target (and its velocity) where it is."""
    target = loop.support_center() + loop.com_offset
    velocity = loop.support_velocity() + loop.com_velocity_des  # and its velocity
    loop.controller.set_active_contacts(contacts)
    loop.com_offset = target - loop.support_center()
    loop.com_velocity_des = velocity - loop.support_velocity()


def com_over(loop: ClosedLoop, stance: str, offset: np.ndarray,
              velocity: np.ndarray | None = None,
              acceleration: np.ndarray | None = None) -> None:
    """Desired CoM = the stance sole + ``offset`` [m] (the controller's kinematics).

    While a foot is being unloaded it is still an active contact but carries no load and may
    leave the ground slightly; a target relative to the centre of the active contacts would
    follow it, so single-support targets are kept relative to the stance sole.
    """
    target = sole_position(loop, stance) + offset
    # the velocity likewise relative to the stance sole: the support velocity the loop adds
    # would carry half the unloaded foot's velocity (which jumps out of it at the switch)
    state = loop.controller.state
    stance_velocity = state.frame_velocity(state.contact_frame(stance))[:3]
    relative = stance_velocity - loop.support_velocity()
    if velocity is not None:
        relative = relative + velocity
    loop.set_com_target(target - loop.support_center(), relative, acceleration)


def unload(loop: ClosedLoop, contact: str) -> bool:
    """Unload a contact with the GRF regulariser (hidyn only); False if there is none
    (:func:`hidyn.controller.contact_phases.unload`)."""
    return loop.stack is not None and contact_phases.unload(loop.stack, contact)


def bound_normal_force(loop: ClosedLoop, contact: str, f_max: float | None) -> bool:
    """Cap a contact's planned normal force at ``f_max`` [N] (None: no cap;
    :func:`hidyn.controller.contact_phases.cap_normal_force`; hidyn only). Ramped to 0 before
    a contact is removed, it leaves that contact no wrench at the switch. False without a
    stack."""
    return loop.stack is not None and contact_phases.cap_normal_force(loop.stack, contact, f_max)


def fade_contact(loop: ClosedLoop, contact: str, scale: float, base_weight: float) -> None:
    """Scale the contact constraint's rows of one contact to ``scale`` (> 0) of
    ``base_weight`` (the others keep it), so that the swing-foot task takes over that foot
    before the contact is removed (hidyn only; ``scale`` 1 restores a scalar weight)."""
    if loop.stack is None or "contact_constraint" not in loop.stack:
        return
    task = loop.stack.task("contact_constraint")
    if scale >= 1.0:
        task.weight = base_weight
        return
    contacts = loop.controller.active_contacts
    weight = np.full(6 * len(contacts), float(base_weight))
    j = contacts.index(contact)
    weight[6 * j:6 * j + 6] = max(scale, 1e-4) * base_weight
    task.weight = weight


def planned_normal_force(loop: ClosedLoop, contact: str) -> float | None:
    """The last command's planned normal force on a contact [N] (None if none)."""
    return contact_phases.planned_normal_force(loop.controller.state, loop.last_output, contact)


def release(loop: ClosedLoop, contact: str) -> None:
    """Return a contact from unloading to plain regularisation
    (:func:`hidyn.controller.contact_phases.release`)."""
    if loop.stack is not None:
        contact_phases.release(loop.stack, contact)


def add_swing_task(loop: ClosedLoop, contact: str, priority: int = 3,
                    weight: float = 1.0) -> FrameTask:
    """The swing-foot task on a contact's sole, parked where the sole is now.

    Added to the hidyn stack at ``priority``; for the baseline, to its motion stage (soft, with
    the CoM and posture).
    """
    from hidyn.controller.paper_stacks import StackGains

    frame = loop.robot.contact(contact).frame
    stack = loop.stack if loop.stack is not None else loop.controller.stack
    if "swing_foot" in stack:
        task = stack.task("swing_foot")
    else:
        gains = StackGains.for_robot(loop.robot)  # the gains the paper's stacks use
        task = FrameTask(frame, P=gains.swing_P, D=gains.swing_D, name="swing_foot")
        stack.add(task, priority if loop.stack is not None else 2, weight=weight)
    state = loop.controller.state
    task.set_target(pin.SE3(state.frame_placement(frame)))  # type: ignore[attr-defined]
    return task  # type: ignore[return-value]


def remove_swing_task(loop: ClosedLoop) -> None:
    stack = loop.stack if loop.stack is not None else loop.controller.stack
    if "swing_foot" in stack:
        stack.remove("swing_foot")


def recovery_metrics(loop: ClosedLoop) -> dict:
    """The steps a loop's step recovery took and how smooth each contact change was.

    ``steps``: per step the foot, the decision, lift-off and touch-down times [s], the landing
    position [m], and from the log and the true state:

    - ``torque_jump_liftoff_nm``, ``torque_jump_touchdown_nm``: the change of the mean command
      over the 5 ticks after the lift-off (touch-down) against the 5 before
      (:func:`~hidyn.experiments.metrics.switch_torque_jump`; None where the log is short);
    - ``stance_slip_m``: how far the stance sole's centre moved horizontally from the decision
      to the end of the landed foot's loading (touch-down + blend + load time; the log's end
      if it ends first).

    Also ``step_count``, ``recovery_phase`` (the supervisor's phase at the end: "stand" once
    back in double support), ``max_torque_jump_nm`` (the largest of the steps' jumps; None
    without a step), ``torque_jump_floor_nm`` (the same statistic away from the steps: the
    sensor noise's floor) and ``max_stance_slip_m``.
    """
    recovery = loop.recovery
    steps = [s.to_dict() for s in recovery.steps]
    out = {"steps": steps, "step_count": len(steps), "recovery_phase": recovery.phase}
    a = loop.log.arrays()
    t = a["t"]
    if not steps or not t.size:
        return out
    opts = recovery.options
    frames = list(loop.plant.sole_frames)
    jumps, slips = [], []
    for step in steps:
        for key, ts in (("torque_jump_liftoff_nm", step["t_lift_s"]),
                        ("torque_jump_touchdown_nm", step["t_touch_s"])):
            step[key] = None if ts is None else switch_torque_jump(a["tau_des"], t, ts)
            if step[key] is not None:
                jumps.append(step[key])
        stance = [c for c in recovery.feet if c != step["foot"]]
        t_end = (t[-1] if step["t_touch_s"] is None
                 else step["t_touch_s"] + opts.touch_blend + opts.load_time)
        k0 = min(int(np.searchsorted(t, step["t_decide_s"])), t.size - 1)
        k1 = min(int(np.searchsorted(t, t_end)), t.size - 1)
        soles = loop.plant.sole_positions_at(loop.log.array("plant_qpos")[[k0, k1]])
        moved = [float(np.linalg.norm(soles[1, j, :2] - soles[0, j, :2]))
                 for j in (frames.index(loop.robot.contact(c).frame) for c in stance)]
        step["stance_slip_m"] = max(moved) if moved else None
        if step["stance_slip_m"] is not None:
            slips.append(step["stance_slip_m"])
    out["max_torque_jump_nm"] = max(jumps) if jumps else None
    switches = [ts for step in steps for ts in (step["t_lift_s"], step["t_touch_s"])
                if ts is not None]
    out["torque_jump_floor_nm"] = torque_jump_floor(a["tau_des"], t, switches)
    out["max_stance_slip_m"] = max(slips) if slips else None
    return out


def phase_stats(loop: ClosedLoop, single: list[tuple[float, float]]) -> dict:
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
