"""Mapping between MuJoCo and Pinocchio state conventions for a floating-base robot.

Conventions:

* MuJoCo free joint: ``qpos[0:3]`` base position (world), ``qpos[3:7]`` quaternion (w, x, y, z);
  ``qvel[0:3]`` base origin linear velocity in the WORLD frame, ``qvel[3:6]`` angular velocity
  in the LOCAL base frame.
* Pinocchio free flyer: ``q[0:3]`` position, ``q[3:7]`` quaternion (x, y, z, w);
  ``v[0:3]`` linear and ``v[3:6]`` angular velocity, both in the LOCAL base frame.
* Joints are matched by name; the orders of the two models may differ.
* MuJoCo joints that are not the robot's (not in the free joint's body tree, e.g. a driven
  platform) are skipped: the robot's ``qpos``/``qvel`` entries are picked out by index, and
  converting back leaves the other entries at zero (or as they are, given ``out``).

With ``T(q)`` the velocity map (``qvel = T v``), the dynamics map as ``M_pin = T' M_mj T`` and
``h_pin = T' (h_mj + M_mj dT/dt v)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import mujoco
import numpy as np
import pinocchio as pin

from hidyn.errors import ConfigurationError, InputShapeError
from hidyn.sim import kernels


def _check(name: str, x: np.ndarray, size: int) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.shape != (size,):
        raise InputShapeError(f"{name} has shape {x.shape}, expected ({size},)")
    return x


def quat_wxyz_to_xyzw(quat: np.ndarray) -> np.ndarray:
    """Reorder a quaternion from MuJoCo (w, x, y, z) to Pinocchio (x, y, z, w)."""
    return np.array([quat[1], quat[2], quat[3], quat[0]])


def quat_xyzw_to_wxyz(quat: np.ndarray) -> np.ndarray:
    """Reorder a quaternion from Pinocchio (x, y, z, w) to MuJoCo (w, x, y, z)."""
    return np.array([quat[3], quat[0], quat[1], quat[2]])


def _base_rotation_from_wxyz(quat_wxyz: np.ndarray) -> np.ndarray:
    rotation = np.zeros(9)
    mujoco.mju_quat2Mat(rotation, np.asarray(quat_wxyz, dtype=float) / np.linalg.norm(quat_wxyz))
    return rotation.reshape(3, 3)


class StateMapping:
    """Index maps between a MuJoCo model and a Pinocchio model of the same robot.

    Args:
        mj_model: MuJoCo model whose first joint is the robot's free joint.
        pin_model: Pinocchio model with a free-flyer root joint.
        actuated_joint_names: Order of the Pinocchio torque vector ``tau`` [N m]; defaults to the
            Pinocchio joint order. Every name must have a MuJoCo actuator of the same name or
            one acting on the joint of that name.

    Raises:
        ConfigurationError: The models do not describe the same joints.
    """

    def __init__(
        self,
        mj_model: mujoco.MjModel,
        pin_model: pin.Model,
        actuated_joint_names: Sequence[str] | None = None,
    ) -> None:
        if mj_model.njnt == 0 or mj_model.jnt_type[0] != mujoco.mjtJoint.mjJNT_FREE:
            raise ConfigurationError("the MuJoCo model's first joint must be the free joint")
        if pin_model.joints[1].shortname() != "JointModelFreeFlyer":
            raise ConfigurationError("the Pinocchio model's root joint must be a free flyer")
        self.nq = pin_model.nq
        self.nv = pin_model.nv
        self.mj_nq = mj_model.nq
        self.mj_nv = mj_model.nv
        self.mj_nu = mj_model.nu
        q_index = np.zeros(self.nq, dtype=int)
        v_index = np.zeros(self.nv, dtype=int)
        q_index[:7] = np.arange(7)
        v_index[:6] = np.arange(6)
        mj_joint_names = {mj_model.joint(i).name for i in range(mj_model.njnt)}
        for joint_id in range(2, pin_model.njoints):
            name = pin_model.names[joint_id]
            joint = pin_model.joints[joint_id]
            if joint.nq != 1 or joint.nv != 1:
                raise ConfigurationError(
                    f"joint {name!r} ({joint.shortname()}) is not a 1-dof joint; unsupported"
                )
            if name not in mj_joint_names:
                raise ConfigurationError(
                    f"Pinocchio joint {name!r} is not in the MuJoCo model "
                    f"(MuJoCo joints: {sorted(mj_joint_names)})"
                )
            mj_joint = mj_model.joint(name)
            q_index[joint.idx_q] = mj_model.jnt_qposadr[mj_joint.id]
            v_index[joint.idx_v] = mj_model.jnt_dofadr[mj_joint.id]
        root = mj_model.jnt_bodyid[0]
        robot_joints = [j for j in range(mj_model.njnt)
                        if mj_model.body_rootid[mj_model.jnt_bodyid[j]] == mj_model.body_rootid[root]]
        robot_nq = sum(7 if mj_model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE else
                       4 if mj_model.jnt_type[j] == mujoco.mjtJoint.mjJNT_BALL else 1
                       for j in robot_joints)
        robot_nv = sum(6 if mj_model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE else
                       3 if mj_model.jnt_type[j] == mujoco.mjtJoint.mjJNT_BALL else 1
                       for j in robot_joints)
        if robot_nv != self.nv or robot_nq != self.nq:
            raise ConfigurationError(
                f"the MuJoCo robot has nq={robot_nq}, nv={robot_nv}; Pinocchio has nq={self.nq}, "
                f"nv={self.nv}")
        #: MuJoCo joints that are not the robot's (skipped), by name
        self.other_joints = tuple(mj_model.joint(j).name for j in range(mj_model.njnt)
                                  if j not in robot_joints)
        #: Pinocchio q index -> MuJoCo qpos index.
        self.q_index = q_index
        #: Pinocchio v index -> MuJoCo qvel index.
        self.v_index = v_index
        if actuated_joint_names is None:
            actuated_joint_names = list(pin_model.names[2:])
        self.actuated_joint_names = tuple(actuated_joint_names)
        #: Pinocchio v index of each entry of tau.
        self.tau_v_index = np.array(
            [pin_model.joints[pin_model.getJointId(n)].idx_v for n in self.actuated_joint_names],
            dtype=int,
        )
        actuator_of_joint = {}
        for a in range(mj_model.nu):
            if mj_model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT:
                actuator_of_joint[mj_model.joint(mj_model.actuator_trnid[a, 0]).name] = a
        ctrl_index = []
        for name in self.actuated_joint_names:
            if not pin_model.existJointName(name):
                raise ConfigurationError(f"actuated joint {name!r} is not in the Pinocchio model")
            if name not in actuator_of_joint:
                raise ConfigurationError(f"actuated joint {name!r} has no MuJoCo joint actuator")
            ctrl_index.append(actuator_of_joint[name])
        #: tau index -> MuJoCo ctrl index.
        self.ctrl_index = np.array(ctrl_index, dtype=int)
        #: tau index -> MuJoCo qvel index of the joint.
        self.tau_dof_index = v_index[self.tau_v_index]
        self._q_index = np.ascontiguousarray(q_index, dtype=np.int64)
        self._rotation = np.zeros(9)  # mj_to_pin_v's base rotation and velocity buffers
        self._linear = np.zeros(3)

    # -- configuration -------------------------------------------------------------------------
    def mj_to_pin_q(self, qpos: np.ndarray) -> np.ndarray:
        """MuJoCo ``qpos`` -> Pinocchio ``q`` (quaternion reordered and normalised)."""
        if (type(qpos) is not np.ndarray or qpos.dtype != np.float64 or qpos.shape != (self.mj_nq,)
                or not qpos.flags.c_contiguous):
            qpos = np.ascontiguousarray(_check("qpos", qpos, self.mj_nq))
        q = np.empty(self.nq)
        # qpos[q_index], the quaternion reordered and divided by np.linalg.norm (to round-off)
        kernels.mj_to_pin_q(qpos, self._q_index, q)
        return q

    def pin_to_mj_q(self, q: np.ndarray) -> np.ndarray:
        """Pinocchio ``q`` -> MuJoCo ``qpos``."""
        q = _check("q", q, self.nq)
        qpos = np.zeros(self.mj_nq)
        qpos[self.q_index] = q
        quat = quat_xyzw_to_wxyz(q[3:7])
        qpos[3:7] = quat / np.linalg.norm(quat)
        return qpos

    # -- velocity ------------------------------------------------------------------------------
    def velocity_transform(self, q: np.ndarray) -> np.ndarray:
        """The matrix ``T`` with ``qvel = T v`` at Pinocchio configuration ``q`` [mj_nv x nv]
        (rows of joints that are not the robot's are zero)."""
        q = _check("q", q, self.nq)
        T = np.zeros((self.mj_nv, self.nv))
        T[0:3, 0:3] = pin.Quaternion(q[3:7] / np.linalg.norm(q[3:7])).toRotationMatrix()
        T[3:6, 3:6] = np.eye(3)
        T[self.v_index[6:], np.arange(6, self.nv)] = 1.0
        return T

    def mj_to_pin_v(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """MuJoCo ``qvel`` at ``qpos`` -> Pinocchio ``v`` (base linear velocity to local)."""
        if type(qpos) is not np.ndarray or qpos.dtype != np.float64 or qpos.shape != (self.mj_nq,):
            qpos = _check("qpos", qpos, self.mj_nq)
        if type(qvel) is not np.ndarray or qvel.dtype != np.float64 or qvel.shape != (self.mj_nv,):
            qvel = _check("qvel", qvel, self.mj_nv)
        v = qvel[self.v_index]  # a new array
        quat = qpos[3:7]
        rotation = self._rotation
        mujoco.mju_quat2Mat(rotation, quat / math.sqrt(quat.dot(quat)))  # = _base_rotation_from_wxyz
        # = rotation.reshape(3, 3).T @ qvel[0:3] (to round-off), without numpy's ~5 us per product
        kernels.transpose_times(rotation.reshape(3, 3), qvel[0:3], self._linear)
        v[0:3] = self._linear
        return v

    def pin_to_mj_v(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Pinocchio ``v`` at ``q`` -> MuJoCo ``qvel`` (base linear velocity to world)."""
        q = _check("q", q, self.nq)
        v = _check("v", v, self.nv)
        qvel = np.zeros(self.mj_nv)
        qvel[self.v_index] = v
        rotation = pin.Quaternion(q[3:7] / np.linalg.norm(q[3:7])).toRotationMatrix()
        qvel[0:3] = rotation @ v[0:3]
        return qvel

    # -- torques -------------------------------------------------------------------------------
    def tau_to_ctrl(self, tau: np.ndarray) -> np.ndarray:
        """Joint torques in actuated-joint order [N m] -> MuJoCo ``ctrl`` vector."""
        tau = _check("tau", tau, len(self.actuated_joint_names))
        ctrl = np.zeros(self.mj_nu)
        ctrl[self.ctrl_index] = tau
        return ctrl

    def ctrl_to_tau(self, ctrl: np.ndarray) -> np.ndarray:
        """MuJoCo ``ctrl`` vector -> joint torques in actuated-joint order [N m]."""
        ctrl = _check("ctrl", ctrl, self.mj_nu)
        return ctrl[self.ctrl_index].copy()

    def actuated_velocity(self, qvel: np.ndarray) -> np.ndarray:
        """Velocities of the actuated joints from MuJoCo ``qvel`` [rad/s], actuated order."""
        return np.asarray(qvel)[self.tau_dof_index].copy()

    def actuated_position(self, qpos: np.ndarray) -> np.ndarray:
        """Positions of the actuated joints from MuJoCo ``qpos`` [rad], actuated order."""
        return np.asarray(qpos)[self.q_index[self.tau_v_index + 1]].copy()


__all__ = ["StateMapping", "quat_wxyz_to_xyzw", "quat_xyzw_to_wxyz"]
