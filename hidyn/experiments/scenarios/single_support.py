"""Contact switching to one foot (Sect. IV-D): CoM over the left foot, unload and lift the
right foot, pushes in single support."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from hidyn.experiments.loop import ClosedLoop
from hidyn.experiments.metrics import compute_metrics
from hidyn.experiments.scenarios.base import (
    SCENARIOS,
    ScenarioOptions,
    ScenarioResult,
    push_body,
    run_phases,
    scenario,
)
from hidyn.experiments.scenarios.phases import (
    PUSH_PEAK_FORCE,
    add_swing_task,
    bound_normal_force,
    com_over,
    fade_contact,
    half_sine_push,
    min_jerk,
    planned_normal_force,
    scenario_loop,
    sole_position,
    switch_contacts,
    unload,
)

#: [s] the unloading foot's normal-force cap reaches 0 this long before the contact is removed
UNLOAD_LEAD = 0.2


@scenario("single-support", "CoM over the left foot, unload and lift the right foot 10 cm, "
          "push in single support (Sect. IV-D, Table IV, Fig. 7)", 7.0, "table4-single-support")
def single_support(opts: ScenarioOptions) -> ScenarioResult:
    """Double -> single support and a push on one foot (Sect. IV-D).

    0-2 s CoM over the left sole (1 cm inwards); 2-3 s unload the right foot (the swing-foot
    task is added then, parked, to hold the unloaded foot) and centre the CoM on the sole; 3 s
    remove the right contact; 3.2-4.2 s lift the foot 10 cm; 5 s a half-sine push of ``--impulse``
    (default 5.0 N s, peak 150 N) at ``--direction`` (default 180: from the front).
    """
    loop = scenario_loop(opts, SCENARIOS["single-support"].stack)
    duration = opts.duration or SCENARIOS["single-support"].default_duration
    stance, swing = "left_foot", "right_foot"
    t_shift, t_unload, t_switch, t_lift0, t_lift1 = 2.0, 2.0, 3.0, 3.2, 4.2
    t_push = 5.0
    # CoM over the stance sole, first 1 cm towards the other foot (the unloaded foot keeps a
    # little load until the regulariser takes it off), centred during the unloading
    offset0 = loop.controller.state.com - sole_position(loop, stance)
    inward = np.sign(sole_position(loop, swing)[1] - sole_position(loop, stance)[1]) * 0.01
    over = np.array([offset0[0], inward, offset0[2]])
    centred = np.array([offset0[0], 0.0, offset0[2]])
    impulse = 5.0 if opts.impulse is None else opts.impulse
    direction = 180.0 if opts.direction is None else opts.direction
    body = push_body(loop, opts.point or "pelvis")
    push = half_sine_push(loop, body, impulse, direction, t_push) if impulse > 0 else None
    state: dict = {"unloaded": False, "switched": False, "swing": None, "sole0": None,
                   "fz0": None, "w_contact": None, "reparked": False}

    def script(lp: ClosedLoop, t: float) -> None:
        if t <= t_shift:
            s, ds, dds = min_jerk(t, 0.0, t_shift)
            d = over - offset0
        else:
            s, ds, dds = min_jerk(t, t_unload, t_switch)
            d = centred - over
        start = offset0 if t <= t_shift else over
        com_over(lp, stance, start + s * d, ds * d, dds * d)
        if t >= t_unload and not state["unloaded"]:
            state["unloaded"] = True
            unload(lp, swing)
            # the swing-foot task holds the unloaded foot where it is: with no load, nothing
            # else feeds its position back (the contact rows ask zero acceleration only)
            task = add_swing_task(lp, swing)
            state["swing"] = task
            state["sole0"] = pin.SE3(task.target)
            # the normal force is capped from its planned value down to 0 (UNLOAD_LEAD s
            # before the switch): the contact carries no wrench when it is removed
            state["fz0"] = max(planned_normal_force(lp, swing) or 0.0, 0.0)
        if state["fz0"] is not None and not state["switched"]:
            s_cap = min_jerk(t, t_unload, t_switch - UNLOAD_LEAD)[0]
            bound_normal_force(lp, swing, (1.0 - s_cap) * state["fz0"])
            if state["w_contact"] is None and lp.stack is not None:
                state["w_contact"] = float(np.max(lp.stack.task("contact_constraint").weight))
            if state["w_contact"] is not None:
                # then the swing-foot task takes the unloaded foot over from its contact rows
                s_fade = min_jerk(t, t_switch - UNLOAD_LEAD, t_switch - 0.02)[0]
                if s_fade > 0.0 and not state["reparked"]:
                    # the unloaded foot hovers where the contact rows held it: park the
                    # swing task there (its lift starts from it)
                    state["reparked"] = True
                    state["sole0"] = pin.SE3(lp.controller.state.frame_placement(
                        lp.robot.contact(swing).frame))
                if s_fade > 0.0:
                    fade_contact(lp, swing, 1.0 - s_fade, state["w_contact"])
        if t >= t_switch and not state["switched"]:
            state["switched"] = True
            switch_contacts(lp, (stance,))
            bound_normal_force(lp, swing, None)
            if state["w_contact"] is not None:
                fade_contact(lp, swing, 1.0, state["w_contact"])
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
