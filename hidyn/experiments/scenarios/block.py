"""Double support with the left foot on a block, push mid-run (Sect. IV-B)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from hidyn.errors import ConfigurationError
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
    push_impulse,
    scenario_loop,
)
from hidyn.model.robots import Robot, load_robot
from hidyn.sim.plant import Block, GroundConfig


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
    loop = scenario_loop(opts, SCENARIOS["block"].stack, ground=ground, robot=robot, q0=q0)
    duration = opts.duration or SCENARIOS["block"].default_duration
    direction = 0.0 if opts.direction is None else opts.direction
    # 8 N s as in ``push``, less on a robot whose capture-point bound is small
    impulse = push_impulse(loop, direction) if opts.impulse is None else opts.impulse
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


