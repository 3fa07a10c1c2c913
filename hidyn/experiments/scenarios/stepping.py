"""The Table I stepping motion on sarcos-full (Sect. IV-A, Fig. 3): double -> single ->
double support."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import pinocchio as pin

from hidyn.controller import contact_phases
from hidyn.experiments.loop import ClosedLoop
from hidyn.experiments.metrics import compute_metrics
from hidyn.experiments.scenarios.base import (
    SCENARIOS,
    ScenarioOptions,
    ScenarioResult,
    run_phases,
    scenario,
)
from hidyn.experiments.scenarios.phases import (
    add_swing_task,
    bound_normal_force,
    com_over,
    min_jerk,
    phase_stats,
    planned_normal_force,
    release,
    remove_swing_task,
    scenario_loop,
    sole_position,
    switch_contacts,
    unload,
)
from hidyn.tasks import MomentumTask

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
    """The light foot's moment regulariser (:func:`hidyn.controller.contact_phases.
    regularize_moments`), hidyn only."""
    return loop.stack is not None and contact_phases.regularize_moments(loop.stack, contact,
                                                                        weight)


def _remove_swing_moment_regularizer(loop: ClosedLoop) -> None:
    if loop.stack is not None:
        contact_phases.release_moments(loop.stack)


#: [s] the swing foot's normal-force cap (:func:`~hidyn.experiments.scenarios.phases.
#: bound_normal_force`) goes from its planned force to 0 over this long from the start of the
#: unloading (the contact is removed when it is at 0, STEP_MIN_UNLOAD at the earliest) ...
STEP_UNLOAD_RAMP = 0.25
#: ... and, after touch-down, from 0 up to the robot's weight over this long (the regulariser's
#: share is reached about half-way; the cap is then dropped): the landed contact takes its load
#: continuously instead of in one tick
STEP_LOAD_RAMP = 0.4
#: [s] between the touch-down's detection (the F/T reads a load) and the contact's addition,
#: the swing task's position and velocity errors are blended out: at the detection it still
#: pulls the foot down (its PD sags 1 cm under model error: ~2 m/s^2), and the contact rows that
#: replace it ask for the opposite (their damping): 7 N m on the torso in one tick
STEP_TOUCH_BLEND = 0.05

#: [1/s] damping of the centroidal angular momentum added to Table I for the stepping motion
STEP_ANGULAR_MOMENTUM_D = 8.0


def stepping_script(loop: ClosedLoop) -> tuple[Callable[[ClosedLoop, float], None], dict]:
    """The stepping motion's tick script for a loop on a Table I stack, and its state.

    See :func:`stepping` for the timeline. ``state`` records ``t_lift`` and ``t_touch`` [s]
    (None until they happen) and ``fz_switch`` [N], the planned normal force at lift-off.
    """
    stance, swing = "left_foot", "right_foot"
    t_shift, centre_time, swing_time, back_time = 1.5, 0.5, 1.2, 1.5
    offset0 = loop.controller.state.com - sole_position(loop, stance)
    mid0 = loop.com_offset.copy()  # the CoM over the middle of the feet
    inward = np.sign(sole_position(loop, swing)[1] - sole_position(loop, stance)[1]) * 0.01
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
                   "stance0": None, "fz0": None, "t_detect": None, "touch_target": None}
    weight = loop.controller.state.mass * 9.81

    def script(lp: ClosedLoop, t: float) -> None:
        phase = state["phase"]
        if phase in ("double", "unload"):
            s, ds, dds = min_jerk(t, 0.0, t_shift)
            d = over - offset0
            com_over(lp, stance, offset0 + s * d, ds * d, dds * d)
        if phase == "double" and t >= t_shift:
            unload(lp, swing)
            fz = planned_normal_force(lp, swing)
            state["fz0"] = max(fz or 0.0, 0.0)
            state["phase"] = "unload"
        elif phase == "unload":
            # the cap takes the swing foot's normal force down to 0 continuously (hidyn only)
            s_cap = min_jerk(t, t_shift, t_shift + STEP_UNLOAD_RAMP)[0]
            capped = bound_normal_force(lp, swing, (1.0 - s_cap) * state["fz0"])
            fz = planned_normal_force(lp, swing)
            unloaded = fz is not None and fz < unloaded_force and (not capped or s_cap >= 1.0)
            if (t >= t_shift + STEP_MIN_UNLOAD and (unloaded or lp.stack is None)) \
                    or t >= t_shift + STEP_MAX_UNLOAD:
                state["fz_switch"] = fz
                switch_contacts(lp, (stance,))
                bound_normal_force(lp, swing, None)
                _remove_swing_moment_regularizer(lp)
                # parked where the foot is now, so the task starts where the contact left it
                state["swing"] = add_swing_task(lp, swing, priority=3)
                state["sole0"] = pin.SE3(state["swing"].target)
                state["stance0"] = pin.SE3(lp.controller.state.frame_placement(
                    lp.robot.contact(stance).frame))
                state["t_lift"] = t
                state["phase"] = "swing"
        if state["phase"] == "swing":
            t0 = state["t_lift"]
            s, ds, dds = min_jerk(t, t0, t0 + centre_time)
            d = centred - over
            com_over(lp, stance, over + s * d, ds * d, dds * d)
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
                # touched: the swing task's demand is let down to a plain velocity damping
                # (like the contact rows' Baumgarte term) before the contact replaces it
                state["t_detect"] = t
                state["touch_target"] = (to_world * target, rot @ vel)
                state["phase"] = "touch"
        if state["phase"] == "touch":
            t0 = state["t_detect"]
            s, _, _ = min_jerk(t, t0, t0 + STEP_TOUCH_BLEND)
            target0, vel0 = state["touch_target"]
            now = lp.controller.state.frame_placement(lp.robot.contact(swing).frame)
            # (the ground flattens the foot: the orientation error is blended out as well)
            target = pin.SE3(now.rotation @ pin.exp3((1.0 - s) * pin.log3(
                now.rotation.T @ target0.rotation)),
                now.translation + (1.0 - s) * (target0.translation - now.translation))
            state["swing"].set_target(target, (1.0 - s) * vel0, np.zeros(6))
            if t >= t0 + STEP_TOUCH_BLEND or lp.stack is None:
                remove_swing_task(lp)
                switch_contacts(lp, (stance, swing))
                # the landed foot's normal force starts at 0 (what it was planned as in the
                # air) and is let up over STEP_LOAD_RAMP
                bound_normal_force(lp, swing, 0.0)
                release(lp, swing)
                _add_swing_moment_regularizer(lp, swing)
                state["t_touch"] = t
                state["back_from"] = lp.com_offset.copy()
                state["phase"] = "back"
        if state["phase"] == "back":
            s_load = min_jerk(t, state["t_touch"], state["t_touch"] + STEP_LOAD_RAMP)[0]
            bound_normal_force(lp, swing, None if s_load >= 1.0 else s_load * weight)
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
    whole wrench to zero, and a cap on its normal force goes from its planned value to 0 over
    0.25 s) and, once its planned normal force is below 2 % of the weight and the cap at 0
    (within 0.1-0.5 s), remove the right contact and add the swing-foot task parked at the
    foot's pose of that moment; centre the CoM on the sole over 0.5 s and swing the foot 5 cm
    up and 10 cm forward and down over 1.2 s (aiming 2 mm into the floor, then lower at
    5 cm/s); when its F/T sensor reads a load, blend the swing task's errors out over 50 ms,
    then re-add the contact with its normal force capped from 0 up to the weight over 0.4 s
    (release the unloading, drop the swing task, keep the moments of the landed foot small at
    first); then CoM back to the middle of the feet over 1.5 s. The swing target is kept
    relative to the stance sole (the estimated base drifts). hidyn only: the baseline switches
    at once (it has no force cap).
    """
    robot = "sarcos-full" if opts.robot == "sarcos-lower-body" else opts.robot
    opts = dataclasses.replace(opts, robot=robot)
    loop = scenario_loop(opts, SCENARIOS["stepping"].stack, robot=robot)
    duration = opts.duration or SCENARIOS["stepping"].default_duration
    swing = "right_foot"
    script, state = stepping_script(loop)
    loop.on_tick.append(script)
    fell, reason = run_phases(loop, duration)
    t_lift, t_touch = state["t_lift"], state["t_touch"]
    switches = tuple(t for t in (t_lift, t_touch) if t is not None)
    metrics = compute_metrics(loop, fell, reason, switch_times=switches)
    # each switch's torque jump on its own (the max of both is max_torque_jump_nm)
    for key, ts in (("torque_jump_liftoff_nm", t_lift), ("torque_jump_touchdown_nm", t_touch)):
        metrics[key] = (compute_metrics(loop, fell, reason, switch_times=(ts,))
                        ["max_torque_jump_nm"] if ts is not None else None)
    sole = loop.plant.sole_pose(loop.robot.contact(swing).frame).translation
    start = loop.log.t[0] if loop.log.t else 0.0
    single = (t_lift, t_touch if t_touch is not None else duration) if t_lift is not None else None
    metrics.update(phase_stats(loop, [single] if single is not None else []))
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
