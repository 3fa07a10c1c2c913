"""The compiled rotation and rigid-motion maps agree with Pinocchio's."""

import numpy as np
import pinocchio as pin
import pytest

from hidyn.model import load_robot
from hidyn.model.lie import free_flyer_difference, log3, quaternion_log3


@pytest.mark.parametrize("scale", [1e-9, 1e-4, 0.3, 1.5, 3.1])
def test_free_flyer_difference_is_pinocchios(scale):
    robot = load_robot("sarcos-lower-body")
    model = robot.model
    rng = np.random.default_rng(int(scale * 1e3) % 97)
    q_ref = np.asarray(robot.reference_q, dtype=float)
    out = np.empty(model.nv)
    for _ in range(20):
        q0 = pin.integrate(model, q_ref, scale * rng.normal(size=model.nv))
        q1 = pin.integrate(model, q_ref, scale * rng.normal(size=model.nv))
        if rng.random() < 0.5:  # the same rotation as the other sign of the quaternion
            q1[3:7] *= -1.0
        free_flyer_difference(q0, q1, out)
        np.testing.assert_allclose(out, pin.difference(model, q0, q1), rtol=0, atol=1e-12)
    free_flyer_difference(q0, q0, out)
    np.testing.assert_allclose(out, 0.0, atol=1e-15)


@pytest.mark.parametrize("angle", [0.0, 1e-8, 1e-3, 1.0, np.pi - 1e-6, np.pi])
def test_quaternion_and_matrix_log3_are_pinocchios(angle):
    rng = np.random.default_rng(1)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    R = pin.exp3(angle * axis)
    quat = pin.Quaternion(R)
    w = np.empty(3)
    theta = quaternion_log3(quat.x, quat.y, quat.z, quat.w, w)
    np.testing.assert_allclose(w, pin.log3(quat), rtol=0, atol=1e-12)
    assert theta == pytest.approx(np.linalg.norm(pin.log3(quat)), abs=1e-12)
    log3(R, w)
    np.testing.assert_allclose(w, pin.log3(R), rtol=0, atol=1e-12)
