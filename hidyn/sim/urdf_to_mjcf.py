"""Convert a URDF robot into a MuJoCo plant model (an :class:`mujoco.MjSpec`).

The plant is the robot as MuJoCo simulates it for hidyn's experiments:

* the URDF's rigid bodies with their inertias unchanged (identical to Pinocchio's, no mesh is
  loaded: visual and collision elements are dropped),
* locked joints (``{name: value}``) welded at their value, like
  :func:`pinocchio.buildReducedModel`,
* a free joint at the root link (the floating base),
* one ``<motor>`` per actuated joint, named like the joint, with ``ctrlrange`` = effort limit,
* one box geom per sole contact surface (the only geoms that collide), a site at each sole
  frame, named like the Pinocchio frame,
* an ``imu`` site at the root body origin,
* a floor plane with friction.

Link inertias that MuJoCo's compiler rejects (not positive definite, ``A + B < C``, massless
moving links) stop :func:`urdf_to_spec` with a message naming the links and the robot JSON's
``"inertia_fix"`` key (see :mod:`hidyn.model.urdf_inertia`), instead of MuJoCo's own.

URDF joint friction and damping are dropped: the plant's passive joint friction is a model error
switched on by :class:`hidyn.sim.conditions.Conditions`, not a silent default.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence

import mujoco
import numpy as np
import pinocchio as pin

from hidyn.errors import ConfigurationError, ModelError, SimulationError
from hidyn.model.contact_surface import ContactSurface
from hidyn.model.urdf_inertia import INERTIA_FIX_MODES, inertia_error_message, inertia_problems

#: Name of the floor geom added to every plant.
FLOOR_GEOM = "floor"
#: Name of the IMU site added at the root body origin.
IMU_SITE = "imu"
#: Suffix of the sole box geoms: ``<frame>_box``.
SOLE_GEOM_SUFFIX = "_box"
#: Lower bounds MuJoCo puts on body masses [kg] and inertias [kg m^2] with ``inertia_fix="mujoco"``.
MUJOCO_BOUND_MASS = 1e-3
MUJOCO_BOUND_INERTIA = 1e-8


def _rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    return pin.exp3(np.asarray(axis, dtype=float) / np.linalg.norm(axis) * angle)


def _parse_origin(joint: ET.Element) -> tuple[np.ndarray, np.ndarray]:
    origin = joint.find("origin")
    xyz = np.zeros(3)
    rpy = np.zeros(3)
    if origin is not None:
        xyz = np.array([float(x) for x in origin.get("xyz", "0 0 0").split()])
        rpy = np.array([float(x) for x in origin.get("rpy", "0 0 0").split()])
    return xyz, pin.rpy.rpyToMatrix(rpy)


def clean_urdf(
    urdf_xml: str,
    locked_joints: Mapping[str, float] | None = None,
    balance_inertia: bool = False,
) -> str:
    """Strip geometry and joint dynamics from a URDF and weld its locked joints.

    Args:
        urdf_xml: The URDF text.
        locked_joints: Joint name -> value [rad or m] for the joints to weld; their value is folded
            into the joint origin so the welded child sits where Pinocchio's reduced model puts it.
        balance_inertia: Let MuJoCo balance the inertias that violate ``A + B >= C`` and bound
            masses and inertias from below (:data:`MUJOCO_BOUND_MASS`, ...).

    Returns:
        The URDF text with a ``<mujoco><compiler .../></mujoco>`` extension for MuJoCo.

    Raises:
        ConfigurationError: A locked joint that the URDF does not have or cannot lock.
    """
    locked = dict(locked_joints or {})
    try:
        root = ET.fromstring(urdf_xml)
    except ET.ParseError as e:
        raise ConfigurationError(f"URDF is not valid XML: {e}") from e
    for link in root.findall("link"):
        for tag in ("visual", "collision"):
            for element in link.findall(tag):
                link.remove(element)
    for old in root.findall("mujoco"):
        root.remove(old)
    names = set()
    for joint in root.findall("joint"):
        name = joint.get("name", "")
        names.add(name)
        for element in joint.findall("dynamics") + joint.findall("mimic"):
            joint.remove(element)
        if name not in locked:
            continue
        kind = joint.get("type")
        axis_el = joint.find("axis")
        axis = np.array(
            [float(x) for x in (axis_el.get("xyz") if axis_el is not None else "1 0 0").split()]
        )
        xyz, rotation = _parse_origin(joint)
        value = float(locked[name])
        if kind in ("revolute", "continuous"):
            rotation = rotation @ _rotation_about(axis, value)
        elif kind == "prismatic":
            xyz = xyz + rotation @ (axis / np.linalg.norm(axis) * value)
        elif kind != "fixed":
            raise ConfigurationError(f"cannot lock joint {name!r} of type {kind!r}")
        origin = joint.find("origin")
        if origin is None:
            origin = ET.SubElement(joint, "origin")
        origin.set("xyz", " ".join(repr(float(x)) for x in xyz))
        origin.set("rpy", " ".join(repr(float(x)) for x in pin.rpy.matrixToRpy(rotation)))
        joint.set("type", "fixed")
        for tag in ("limit", "safety_controller", "calibration"):
            for element in joint.findall(tag):
                joint.remove(element)
    unknown = sorted(set(locked) - names)
    if unknown:
        raise ConfigurationError(f"locked joints {unknown} are not in the URDF")
    extension = ET.SubElement(root, "mujoco")
    compiler = {
        "discardvisual": "true",
        "fusestatic": "false",
        "balanceinertia": "true" if balance_inertia else "false",
        "strippath": "false",
        "angle": "radian",
    }
    if balance_inertia:
        compiler["boundmass"] = repr(MUJOCO_BOUND_MASS)
        compiler["boundinertia"] = repr(MUJOCO_BOUND_INERTIA)
    ET.SubElement(extension, "compiler", compiler)
    return ET.tostring(root, encoding="unicode")


def _frame_in_body(spec: mujoco.MjSpec, model: pin.Model, frame_name: str) -> tuple[str, pin.SE3]:
    """The MuJoCo body holding a Pinocchio frame and the frame placement in that body."""
    if not model.existFrame(frame_name):
        valid = [f.name for f in model.frames]
        raise ConfigurationError(f"frame {frame_name!r} is not in the model; frames are {valid}")
    frame_id = model.getFrameId(frame_name)
    placement = pin.SE3.Identity()
    while True:
        frame = model.frames[frame_id]
        if spec.body(frame.name) is not None and frame.type in (pin.BODY, pin.FIXED_JOINT):
            # A FIXED_JOINT frame and its child BODY frame share their placement.
            return frame.name, placement
        parent = model.frames[frame.parentFrame]
        if frame.parentFrame == frame_id or frame.parentJoint != parent.parentJoint:
            break
        placement = parent.placement.inverse() * frame.placement * placement
        frame_id = frame.parentFrame
    raise SimulationError(f"frame {frame_name!r} has no matching MuJoCo body")


def _wxyz(rotation: np.ndarray) -> np.ndarray:
    x, y, z, w = pin.Quaternion(rotation).coeffs()
    return np.array([w, x, y, z])


def add_plant_elements(
    spec: mujoco.MjSpec,
    model: pin.Model,
    soles: Sequence[ContactSurface],
    actuated_joints: Sequence[str],
    torque_limits: Sequence[float],
    friction: float = 1.0,
    add_freejoint: bool = True,
    imu_frame: str | None = None,
) -> mujoco.MjSpec:
    """Add free joint, motors, sole boxes and sites, IMU site and floor to a robot spec.

    Every geom already in the spec is made non-colliding; only the sole boxes and the floor
    collide.

    Args:
        spec: Robot spec (bodies, joints, inertias), modified in place.
        model: Pinocchio model of the same robot (for the sole frame placements).
        soles: The contact surfaces; each gets a box (length x width, thickness above the
            sole plane, inside the foot) whose bottom face is the sole.
        actuated_joints: Joint names that get a motor (actuator named like the joint).
        torque_limits: Effort limit per actuated joint [N m]; the motor ``ctrlrange``.
        friction: Sliding friction coefficient of soles and floor [-].
        add_freejoint: Add a free joint to the root body.
        imu_frame: Pinocchio frame of the IMU (on the root body); the root origin by default.

    Returns:
        The same spec.

    Raises:
        ConfigurationError: Unknown joint or frame, or limits of the wrong length.
    """
    if len(actuated_joints) != len(torque_limits):
        raise ConfigurationError(
            f"{len(actuated_joints)} actuated joints but {len(torque_limits)} torque limits"
        )
    for geom in spec.geoms:
        geom.contype = 0
        geom.conaffinity = 0
    root = spec.worldbody.first_body()
    if root is None:
        raise SimulationError("the robot spec has no body")
    if add_freejoint:
        root.add_freejoint(name="root")
    if imu_frame is None:
        root.add_site(name=IMU_SITE, pos=[0.0, 0.0, 0.0], size=[0.01, 0.01, 0.01])
    else:
        body_name, placement = _frame_in_body(spec, model, imu_frame)
        spec.body(body_name).add_site(
            name=IMU_SITE,
            pos=placement.translation,
            quat=_wxyz(placement.rotation),
            size=[0.01] * 3,
        )
    for name, limit in zip(actuated_joints, torque_limits, strict=True):
        if spec.joint(name) is None:
            raise ConfigurationError(f"actuated joint {name!r} is not in the MuJoCo model")
        actuator = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        actuator.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        actuator.ctrlrange = [-float(limit), float(limit)]
        actuator.gainprm[0] = 1.0
    for sole in soles:
        body_name, placement = _frame_in_body(spec, model, sole.frame)
        body = spec.body(body_name)
        quat = _wxyz(placement.rotation)
        body.add_site(name=sole.frame, pos=placement.translation, quat=quat, size=[0.01] * 3)
        centre = placement.translation + placement.rotation @ np.array(
            [0.0, 0.0, sole.thickness / 2]
        )
        body.add_geom(
            name=sole.frame + SOLE_GEOM_SUFFIX,
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[sole.length / 2, sole.width / 2, sole.thickness / 2],
            pos=centre,
            quat=quat,
            contype=1,
            conaffinity=0,
            condim=6,
            friction=[friction, 0.005, 0.0001],
            mass=0.0,
            group=1,
            rgba=[0.8, 0.3, 0.2, 1.0],
        )
    spec.worldbody.add_geom(
        name=FLOOR_GEOM,
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[0.0, 0.0, 0.05],
        contype=0,
        conaffinity=1,
        condim=6,
        friction=[friction, 0.005, 0.0001],
        rgba=[0.6, 0.6, 0.6, 1.0],
    )
    return spec


def urdf_to_spec(
    urdf_xml: str,
    model: pin.Model,
    soles: Sequence[ContactSurface],
    actuated_joints: Sequence[str],
    torque_limits: Sequence[float],
    locked_joints: Mapping[str, float] | None = None,
    friction: float = 1.0,
    imu_frame: str | None = None,
    inertia_fix: str = "none",
    robot_name: str = "robot",
) -> mujoco.MjSpec:
    """Build the plant spec of a URDF robot.

    Args:
        urdf_xml: URDF text.
        model: Pinocchio model of the robot with free flyer and locked joints removed.
        soles: The contact surfaces (sole boxes, see :func:`add_plant_elements`).
        actuated_joints: Names of the joints that get a motor.
        torque_limits: Effort limit per actuated joint [N m].
        locked_joints: Joint name -> value of the joints welded in place.
        friction: Sole/floor friction coefficient [-].
        imu_frame: Pinocchio frame of the IMU; the root origin by default.
        inertia_fix: The robot JSON's ``"inertia_fix"``: ``"none"`` (invalid inertias raise),
            ``"mujoco"`` (MuJoCo balances them) or ``"hidyn"`` (``urdf_xml`` is already repaired).
        robot_name: For the messages.

    Returns:
        The spec (not compiled).

    Raises:
        ModelError: Link inertias MuJoCo rejects (the message names the links and the fix).
        SimulationError: MuJoCo cannot parse the cleaned URDF.
    """
    if inertia_fix not in INERTIA_FIX_MODES:
        raise ConfigurationError(
            f"inertia_fix must be one of {list(INERTIA_FIX_MODES)}, got {inertia_fix!r}"
        )
    cleaned = clean_urdf(urdf_xml, locked_joints, balance_inertia=inertia_fix == "mujoco")
    problems = inertia_problems(cleaned)
    if inertia_fix == "mujoco":  # balanceinertia repairs A + B < C and the bounds the massless
        problems = [p for p in problems if p.kind == "not positive definite"]
    if problems:
        message = inertia_error_message(robot_name, problems)
        if inertia_fix == "mujoco":
            message += "; MuJoCo's balanceinertia cannot repair a tensor that is not positive definite"
        raise ModelError(message)
    try:
        spec = mujoco.MjSpec.from_string(cleaned)
    except Exception as e:  # mujoco raises ValueError with the parser message
        raise SimulationError(f"MuJoCo could not parse the URDF: {e}") from e
    return add_plant_elements(
        spec, model, soles, actuated_joints, torque_limits, friction, imu_frame=imu_frame
    )


def urdf_to_mjcf(*args: object, **kwargs: object) -> str:
    """Same as :func:`urdf_to_spec` but return the MJCF text (``spec.to_xml()``)."""
    spec = urdf_to_spec(*args, **kwargs)  # type: ignore[arg-type]
    spec.compile()
    return spec.to_xml()


__all__ = [
    "FLOOR_GEOM",
    "IMU_SITE",
    "SOLE_GEOM_SUFFIX",
    "add_plant_elements",
    "clean_urdf",
    "urdf_to_mjcf",
    "urdf_to_spec",
]
