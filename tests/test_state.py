"""Tests of hidyn.model.state.RobotState: every quantity against Pinocchio and finite differences.

Derivatives are checked along a trajectory on the configuration manifold,
``q(t) = q ⊕ (v t + qdd t²/2)``, ``v(t) = v + qdd t`` (exact to O(t³)), with central differences.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from hidyn.errors import (
    ConfigurationError,
    FrameNotFoundError,
    InputShapeError,
    NonFiniteInputError,
)
from hidyn.model.state import RobotState

TALOS_URDF = (
    Path(pin.__file__).parents[4]
    / "share/example-robot-data/robots/talos_data/robots/talos_reduced.urdf"
)


def talos_legs() -> tuple[pin.Model, dict[str, str], list[str]]:
    if not TALOS_URDF.exists():  # pragma: no cover - depends on the environment
        pytest.skip(f"Talos URDF not found at {TALOS_URDF}")
    full = pin.buildModelFromUrdf(str(TALOS_URDF), pin.JointModelFreeFlyer())
    lock = [full.getJointId(n) for n in full.names[2:] if "leg" not in n]
    model = pin.buildReducedModel(full, lock, pin.neutral(full))
    return model, {"left": "left_sole_link", "right": "right_sole_link"}, []


def sample_humanoid() -> tuple[pin.Model, dict[str, str], list[str]]:
    model = pin.buildSampleModelHumanoid()
    return (
        model,
        {"left": "lleg_effector_body", "right": "rleg_effector_body"},
        ["rarm_effector_body"],
    )


MODELS = {"sample": sample_humanoid, "talos_legs": talos_legs}


def random_state(model: pin.Model, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    lo = np.maximum(model.lowerPositionLimit, -1.0)
    hi = np.minimum(model.upperPositionLimit, 1.0)
    q = pin.randomConfiguration(model, lo, hi)
    v = rng.normal(size=model.nv)
    a = rng.normal(size=model.nv)
    return q, v, a


def along(model: pin.Model, q, v, a, t: float):
    return pin.integrate(model, q, v * t + 0.5 * a * t * t), v + a * t


@pytest.fixture(params=list(MODELS))
def robot(request):
    model, contacts, frames = MODELS[request.param]()
    return model, contacts, frames


def test_dynamics_terms_match_pinocchio(robot):
    model, contacts, frames = robot
    state = RobotState(model, contacts, frames)
    q, v, _ = random_state(model, 0)
    state.update(q, v)
    data = model.createData()
    M = pin.crba(model, data, q)
    M = np.triu(M) + np.triu(M, 1).T
    np.testing.assert_allclose(state.M, M, atol=1e-10)
    np.testing.assert_allclose(state.M, state.M.T, atol=0)
    np.testing.assert_allclose(state.h, pin.rnea(model, data, q, v, np.zeros(model.nv)), atol=1e-9)
    assert state.mass == pytest.approx(sum(i.mass for i in model.inertias))
    np.testing.assert_allclose(state.gravity, [0, 0, -9.81])
    assert state.na == model.nv - 6 and state.is_updated and state.ticks == 1


def test_centroidal_terms_match_pinocchio(robot):
    """H_G, J_com, x_G, h_G and Ḣ_G v, which the state derives from CRBA's base rows and h,
    equal Pinocchio's own centroidal algorithms on several random states of one RobotState."""
    model, contacts, frames = robot
    state = RobotState(model, contacts, frames)
    for seed in range(4):
        q, v, _ = random_state(model, 20 + seed)
        q[:3] = np.random.default_rng(seed).normal(size=3)  # the base away from the origin
        state.update(q, v)
        data = model.createData()
        pin.computeAllTerms(model, data, q, v)
        scale = 1.0 + np.abs(data.Ag).max()
        np.testing.assert_allclose(state.centroidal_momentum_matrix, data.Ag, atol=1e-12 * scale)
        np.testing.assert_allclose(state.com_jacobian, data.Jcom, atol=1e-12 * scale)
        np.testing.assert_allclose(state.com, data.com[0], atol=1e-13)
        np.testing.assert_allclose(state.centroidal_momentum, data.hg.vector, atol=1e-11 * scale)
        pin.computeCentroidalMomentumTimeVariation(model, data, q, v, np.zeros(model.nv))
        drift = data.dhg.vector
        np.testing.assert_allclose(state.centroidal_drift, drift,
                                   atol=1e-11 * (1.0 + np.abs(drift).max()))
        np.testing.assert_allclose(state.com_drift, drift[:3] / state.mass,
                                   atol=1e-11 * (1.0 + np.abs(drift).max()))


def test_frame_terms_match_pinocchio_frame_algorithms(robot):
    """The compiled frame pass gives what getFrameJacobian / getFrameClassicalAcceleration /
    oMf give (LOCAL_WORLD_ALIGNED), on several random states of one RobotState, and the
    placements are snapshots that a later update does not change."""
    model, contacts, frames = robot
    state = RobotState(model, contacts, frames)
    lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    kept = None
    for seed in range(4):
        q, v, _ = random_state(model, 10 + seed)
        state.update(q, v)
        data = model.createData()
        pin.forwardKinematics(model, data, q, v, np.zeros(model.nv))
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        for frame in state.frame_names:
            fid = model.getFrameId(frame)
            J = pin.getFrameJacobian(model, data, fid, lwa)
            np.testing.assert_allclose(state.frame_jacobian(frame), J, atol=1e-12)
            np.testing.assert_allclose(state.frame_velocity(frame), J @ v, atol=1e-12)
            acc = pin.getFrameClassicalAcceleration(model, data, fid, lwa).vector
            np.testing.assert_allclose(state.frame_drift(frame), acc, atol=1e-11)
            np.testing.assert_allclose(state.frame_placement(frame).homogeneous,
                                       data.oMf[fid].homogeneous, atol=1e-14)
            np.testing.assert_array_equal(state.frame_translation(frame),
                                          state.frame_placement(frame).translation)
        for name, frame in contacts.items():
            R = data.oMf[model.getFrameId(frame)].rotation
            W = np.zeros((6, 6))
            W[:3, :3] = W[3:, 3:] = R.T
            np.testing.assert_allclose(state.wrench_to_sole(name), W, atol=1e-14)
        if kept is None:
            kept = (state.frame_placement(state.frame_names[0]),
                    state.frame_placement(state.frame_names[0]).homogeneous.copy())
    np.testing.assert_array_equal(kept[0].homogeneous, kept[1])


def test_frame_jacobian_and_drift_by_finite_differences(robot):
    model, contacts, frames = robot
    state = RobotState(model, contacts, frames)
    probe = RobotState(model, contacts, frames)
    q, v, a = random_state(model, 1)
    state.update(q, v)
    dt = 1e-6
    for frame in state.frame_names:
        # Jacobian: velocity of the origin and angular velocity, world axes (LWA).
        probe.update(*along(model, q, v, 0 * a, dt))
        Mp = probe.frame_placement(frame)
        probe.update(*along(model, q, v, 0 * a, -dt))
        Mm = probe.frame_placement(frame)
        lin = (Mp.translation - Mm.translation) / (2 * dt)
        ang = pin.log3(Mp.rotation @ Mm.rotation.T) / (2 * dt)
        np.testing.assert_allclose(state.frame_velocity(frame), np.r_[lin, ang], atol=1e-6)
        # Drift: d/dt (J v) along q(t), v(t) equals J a + J̇ v (Eq. 2).
        probe.update(*along(model, q, v, a, dt))
        Vp = probe.frame_velocity(frame).copy()
        probe.update(*along(model, q, v, a, -dt))
        Vm = probe.frame_velocity(frame).copy()
        fd = (Vp - Vm) / (2 * dt)
        predicted = state.frame_jacobian(frame) @ a + state.frame_drift(frame)
        np.testing.assert_allclose(predicted, fd, atol=1e-5 * (1 + np.abs(fd).max()))


def test_contact_names_resolve_to_frames(robot):
    model, contacts, frames = robot
    state = RobotState(model, contacts, frames)
    q, v, _ = random_state(model, 2)
    state.update(q, v)
    for name, frame in contacts.items():
        assert state.contact_frame(name) == frame
        assert state.frame_jacobian(name) is state.frame_jacobian(frame)
        data = model.createData()
        pin.framesForwardKinematics(model, data, q)
        fid = model.getFrameId(frame)
        np.testing.assert_allclose(
            state.frame_placement(name).homogeneous, data.oMf[fid].homogeneous, atol=1e-12
        )


def test_com_jacobian_and_drift_by_finite_differences(robot):
    model, contacts, frames = robot
    state = RobotState(model, contacts, frames)
    probe = RobotState(model, contacts, frames)
    q, v, a = random_state(model, 3)
    state.update(q, v)
    dt = 1e-6
    probe.update(*along(model, q, v, a, dt))
    cp, vp = probe.com.copy(), probe.com_velocity.copy()
    probe.update(*along(model, q, v, a, -dt))
    cm, vm = probe.com.copy(), probe.com_velocity.copy()
    np.testing.assert_allclose(state.com_jacobian @ v, (cp - cm) / (2 * dt), atol=1e-6)
    np.testing.assert_allclose(state.com_velocity, state.com_jacobian @ v, atol=1e-10)
    fd = (vp - vm) / (2 * dt)
    np.testing.assert_allclose(state.com_jacobian @ a + state.com_drift, fd, atol=1e-5)


def test_centroidal_momentum_by_finite_differences(robot):
    model, contacts, frames = robot
    state = RobotState(model, contacts, frames)
    probe = RobotState(model, contacts, frames)
    q, v, a = random_state(model, 4)
    state.update(q, v)
    # Eq. 16: h_G = H_G v, and its linear part is m ẋ_G.
    np.testing.assert_allclose(state.centroidal_momentum, state.centroidal_momentum_matrix @ v)
    np.testing.assert_allclose(state.centroidal_momentum[:3], state.mass * state.com_velocity)
    # Eq. 18: ḣ_G = H_G qdd + Ḣ_G v.
    dt = 1e-6
    probe.update(*along(model, q, v, a, dt))
    hp = probe.centroidal_momentum.copy()
    probe.update(*along(model, q, v, a, -dt))
    hm = probe.centroidal_momentum.copy()
    fd = (hp - hm) / (2 * dt)
    predicted = state.centroidal_momentum_matrix @ a + state.centroidal_drift
    np.testing.assert_allclose(predicted, fd, atol=1e-5 * (1 + np.abs(fd).max()))


def test_limits_are_exposed_with_inf_for_unbounded():
    model, contacts, frames = talos_legs()
    state = RobotState(model, contacts, frames)
    assert state.torque_limits.shape == (12,)
    np.testing.assert_allclose(state.torque_limits, model.effortLimit[6:])
    np.testing.assert_allclose(state.joint_position_lower, model.lowerPositionLimit[7:])
    sample = pin.buildSampleModelHumanoid()
    sample.upperPositionLimit[7] = 1.7e308
    s = RobotState(sample, ["lleg_effector_body"])
    assert np.isinf(s.joint_position_upper[0])


def test_update_validates_inputs():
    model, contacts, frames = sample_humanoid()
    state = RobotState(model, contacts, frames)
    q, v, _ = random_state(model, 5)
    with pytest.raises(InputShapeError, match=r"q must have shape \(35,\), got \(34,\)"):
        state.update(q[:-1], v)
    with pytest.raises(InputShapeError, match=r"v must have shape \(34,\)"):
        state.update(q, np.zeros(35))
    v_bad = v.copy()
    v_bad[3] = np.nan
    with pytest.raises(NonFiniteInputError, match=r"v \(size 34\) holds NaN or inf"):
        state.update(q, v_bad)
    q_bad = q.copy()
    q_bad[0] = np.inf
    with pytest.raises(NonFiniteInputError, match=r"q \(size 35\)"):
        state.update(q_bad, v)


def test_construction_errors():
    model, _, _ = sample_humanoid()
    with pytest.raises(FrameNotFoundError, match=r"'no_such_frame' is not in the model; valid"):
        RobotState(model, ["no_such_frame"])
    with pytest.raises(ConfigurationError, match="at least one contact"):
        RobotState(model, [])
    fixed = pin.buildSampleModelManipulator()
    with pytest.raises(ConfigurationError, match="free flyer"):
        RobotState(fixed, ["effector_body"])
    state = RobotState(model, ["lleg_effector_body"])
    with pytest.raises(FrameNotFoundError, match="was not registered"):
        state.frame_jacobian("rarm_effector_body")
    with pytest.raises(FrameNotFoundError, match="unknown contact 'nope'"):
        state.contact_frame("nope")


def test_a_massless_model_is_refused_with_a_clear_error():
    model = pin.buildSampleModelHumanoid()
    for inertia in model.inertias:
        inertia.mass = 0.0
    with pytest.raises(ConfigurationError, match="total mass"):
        RobotState(model, {"left": "lleg_effector_body"})


def test_configuration_error_is_pinocchio_difference():
    model, contacts, frames = sample_humanoid()
    state = RobotState(model, contacts, frames)
    q, v, _ = random_state(model, 6)
    state.update(q, v)
    q_ref, _, _ = random_state(model, 7)
    e = state.configuration_error(q_ref)
    # q_ref and -q_ref (quaternion sign) are the same configuration: compare on the manifold
    np.testing.assert_allclose(pin.difference(model, pin.integrate(model, q, e), q_ref), 0,
                               atol=1e-10)
