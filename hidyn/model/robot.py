"""The :class:`Robot` type: a Pinocchio model ready for control, with its contact surfaces, a
standing reference posture, torque limits and (for generated robots) its MuJoCo plant.

Robots are made by :func:`hidyn.model.loading.load_robot`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin

from hidyn.errors import ConfigurationError, FrameNotFoundError, ModelError
from hidyn.model.contact_surface import ContactSurface
from hidyn.model.description import RobotDescription
from hidyn.model.export_mjcf import to_mjcf
from hidyn.model.urdf_cache import parse_urdf_file

#: The options of :meth:`Robot.mjcf` (and of the generated robots' loader).
MJCF_OPTIONS = ("timestep", "friction", "toe_joint", "integrator")


#: the parameters each actuator kind of :class:`ActuatorSpec` takes (those of
#: :class:`hidyn.sim.actuators.ElectricConfig`; the hydraulic model keeps its Sarcos tuning)
ACTUATOR_PARAMETERS: dict[str, tuple[str, ...]] = {
    "electric": ("bandwidth_hz", "delay_steps"),
    "hydraulic": (),
}


@dataclass(frozen=True)
class ActuatorSpec:
    """The robot's own actuators, as the plant models them under real conditions
    (:meth:`hidyn.sim.actuators.ActuatorConfig.for_robot`); the torque limits are the model's.

    Attributes:
        kind: ``"electric"`` (a motor's current loop: a first-order lag of ``bandwidth_hz``
            after ``delay_steps`` physics steps) or ``"hydraulic"`` (the paper's valve and
            piston with the torque loop of Eq. 15, tuned for Sarcos).
        parameters: The kind's parameters (:data:`ACTUATOR_PARAMETERS`) that differ from
            the defaults, e.g. ``{"bandwidth_hz": 500.0}``.

    Raises:
        ConfigurationError: an unknown kind or parameter, a parameter that is not a
            positive number.
    """

    kind: str
    parameters: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.kind not in ACTUATOR_PARAMETERS:
            raise ConfigurationError(
                f"actuator kind {self.kind!r} is unknown; use one of {list(ACTUATOR_PARAMETERS)}"
            )
        allowed = ACTUATOR_PARAMETERS[self.kind]
        unknown = sorted(set(self.parameters) - set(allowed))
        if unknown:
            raise ConfigurationError(
                f"{self.kind} actuators have no parameters {unknown}; they take {list(allowed)}"
            )
        for key, value in self.parameters.items():
            ok = isinstance(value, int | float) and not isinstance(value, bool) and value >= 0
            if not ok or (key == "bandwidth_hz" and value <= 0):
                raise ConfigurationError(
                    f"{self.kind} actuator parameter {key!r} must be a positive number, "
                    f"got {value!r}"
                )
            if key == "delay_steps" and int(value) != value:
                raise ConfigurationError(f"delay_steps must be a whole number, got {value!r}")

    @classmethod
    def default_for(cls, source_kind: str) -> ActuatorSpec:
        """Hydraulic for the generated Sarcos models, electric for URDF robots."""
        return cls("hydraulic" if source_kind == "generated" else "electric")

    def to_dict(self) -> dict[str, Any]:
        """``{"kind": ..., **parameters}``."""
        return {"kind": self.kind, **self.parameters}


class Robot:
    """A robot model ready for control: Pinocchio model, contacts, reference posture, limits.

    Attributes:
        name: Robot name.
        model: Pinocchio model with a free-flyer root (nq = 7 + na, nv = 6 + na).
        contacts: The sole contact surfaces (at least ``left_foot`` and ``right_foot``).
        reference_q: Standing configuration (nq,), quaternion (x, y, z, w), soles flat on z = 0.
        actuated_joint_names: Actuated joints in Pinocchio order (``model.names[2:]``).
        torque_limits: Torque limit per actuated joint (na,) [N m], > 0.
        source: How to rebuild ``model``: ``kind`` ("generated" | "urdf"), ``model_path``
            (URDF file, or the generated robot's name), ``package_dirs``, ``locked_joints``
            ({name: value [rad]}), ``added_frames`` and, for generated robots, ``parameters``.
        urdf_xml: The URDF text the model was built from.
        mjcf_xml: The MuJoCo plant (generated robots only, else None).
        description: The parametric description (generated robots only, else None).
        imu_frame: The frame of the pelvis IMU, or None.
        actuator: The robot's own actuators (:class:`ActuatorSpec`; by default hydraulic for
            the generated Sarcos models, electric for URDF robots).
        step_limit_values: The step limits given for it (a robot JSON's ``"step_limits"``,
            {name: value}); :func:`hidyn.model.capturability.robot_step_limits` completes
            them from its leg geometry.
    """

    def __init__(
        self,
        *,
        name: str,
        model: pin.Model,
        contacts: tuple[ContactSurface, ...],
        reference_q: np.ndarray,
        source: dict[str, Any],
        urdf_xml: str,
        mjcf_xml: str | None = None,
        description: RobotDescription | None = None,
        imu_frame: str | None = None,
        actuator: ActuatorSpec | None = None,
        step_limits: dict[str, float] | None = None,
    ) -> None:
        self.name = name
        self.model = model
        self.contacts = contacts
        self.reference_q = np.asarray(reference_q, dtype=float).copy()
        self.reference_q.setflags(write=False)
        self.actuated_joint_names: tuple[str, ...] = tuple(model.names[2:])
        self.torque_limits = np.asarray(model.effortLimit[6:], dtype=float).copy()
        self.torque_limits.setflags(write=False)
        self.source = source
        self.urdf_xml = urdf_xml
        self.mjcf_xml = mjcf_xml
        self.description = description
        self.imu_frame = imu_frame
        self.actuator = actuator or ActuatorSpec.default_for(str(source.get("kind", "urdf")))
        if not (
            model.nq == 7 + model.nv - 6 and model.joints[1].shortname() == "JointModelFreeFlyer"
        ):
            raise ModelError(f"Robot {name!r}: the model root must be a free flyer")
        if np.any(self.torque_limits <= 0.0):
            bad = [n for n, t in zip(self.actuated_joint_names, self.torque_limits) if t <= 0.0]
            raise ModelError(f"Robot {name!r}: joints {bad} have no positive effort limit")
        for c in contacts:
            self.frame_id(c.frame)
        self.step_limit_values: dict[str, float] = {} if step_limits is None else step_limits

    def __repr__(self) -> str:
        return (
            f"Robot(name={self.name!r}, na={self.na}, mass={self.total_mass:.3f} kg, "
            f"contacts={[c.name for c in self.contacts]})"
        )

    @property
    def na(self) -> int:
        """Number of actuated joints."""
        return self.model.nv - 6

    @property
    def total_mass(self) -> float:
        """Total mass [kg]."""
        return float(pin.computeTotalMass(self.model))

    def frame_id(self, name: str) -> int:
        """Index of the Pinocchio frame ``name``.

        Raises:
            FrameNotFoundError: If there is no such frame (the message lists the valid ones).
        """
        if not self.model.existFrame(name):
            raise FrameNotFoundError(
                missing_frame_message(self.model, name, f"robot {self.name!r}")
            )
        return int(self.model.getFrameId(name))

    def contact(self, name: str) -> ContactSurface:
        """The contact surface called ``name`` (e.g. ``"left_foot"``)."""
        for c in self.contacts:
            if c.name == name:
                return c
        raise FrameNotFoundError(
            f"Robot {self.name!r} has no contact {name!r}; contacts: "
            f"{[c.name for c in self.contacts]}"
        )

    def check_contact_names(self, names) -> tuple[str, ...]:  # type: ignore[no-untyped-def]
        """``names`` as a tuple, each one of the robot's contacts.

        Raises:
            ConfigurationError: a name that is not one of the robot's contacts.
        """
        names = tuple(names)
        known = [c.name for c in self.contacts]
        unknown = [n for n in names if n not in known]
        if unknown:
            raise ConfigurationError(f"unknown contacts {unknown}; the robot's contacts: {known}")
        return names

    def reference_joint_positions(self) -> dict[str, float]:
        """The reference posture as {actuated joint name: angle [rad]}."""
        return dict(zip(self.actuated_joint_names, map(float, self.reference_q[7:])))

    def mjcf(self, **options: Any) -> str:
        """The plant MJCF with other options (generated robots only).

        Args:
            **options: ``timestep`` [s], ``friction``, ``toe_joint`` (bool), ``integrator``.

        Raises:
            ModelError: For a URDF robot (convert its URDF with the simulation layer instead).
        """
        if self.description is None:
            raise ModelError(f"Robot {self.name!r} comes from a URDF; it has no generated MJCF")
        return plant_mjcf(self.description, self.reference_q, **options)

    def push_points(self) -> dict[str, str]:
        """The links of the named push points, found by their role in the kinematic tree.

        ``pelvis`` is the root link; for each leg (the joint chain from the root to the
        ``left_foot`` / ``right_foot`` sole), the knee is the chain joint farthest from both the
        hip (the chain's first joint) and the sole in the reference posture, ``<side>_knee`` the
        link below it (the shank) and ``<side>_hip`` the link below the last hip joint (the
        thigh). Names do not matter (``LEFT_THIGH``, ``leg_left_3_link``, ``left_thigh``).

        Returns:
            {"pelvis", "left_hip", "right_hip", "left_knee", "right_knee": URDF link name}.

        Raises:
            ModelError: A leg with fewer than 3 joints between the root and the sole.
        """
        model = self.model
        points = {"pelvis": _child_link(model, 1)}
        for side in ("left", "right"):
            chain, knee, _ = self._leg_chain(side)
            points[f"{side}_hip"] = _child_link(model, chain[knee - 1])
            points[f"{side}_knee"] = _child_link(model, chain[knee])
        return points

    def leg_joints(self, side: str = "left") -> dict[str, str]:
        """The hip, knee and ankle joints of one leg by role (see :meth:`push_points`).

        ``hip_pitch`` / ``ankle_pitch`` are the hip / ankle joints (before / after the knee)
        whose axis is closest to the lateral axis in the reference posture, ``ankle_roll`` the
        ankle joint closest to the forward axis.

        Returns:
            {"hip_pitch", "knee", "ankle_pitch", "ankle_roll": joint name} (a role the leg has
            no joint for is left out).
        """
        chain, knee, axes = self._leg_chain(side)
        names = self.model.names

        def closest(joints: list[int], axis: int) -> str | None:
            if not joints:
                return None
            return str(names[max(joints, key=lambda j: abs(axes[j][axis]))])

        hips, ankles = chain[:knee], chain[knee + 1:]
        roles = {"hip_pitch": closest(hips, 1), "knee": str(names[chain[knee]]),
                 "ankle_pitch": closest(ankles, 1)}
        roll = closest([j for j in ankles if str(names[j]) != roles["ankle_pitch"]], 0)
        roles["ankle_roll"] = roll
        return {k: v for k, v in roles.items() if v is not None}

    def leg_extension_headroom(self) -> float:
        """How far [m] the hips can rise over the soles from the reference posture: per leg,
        the thigh plus the shank (hip to knee to ankle joint, :meth:`push_points`' roles) less
        the hip-to-ankle distance now, the smaller of both legs (a bound: the knee's range may
        stop it short of straight). 0.126 m on the Sarcos models, 0.064 m on Talos, 0.037 m
        on G1."""
        model = self.model
        data = model.createData()
        pin.framesForwardKinematics(model, data, self.reference_q)
        room = []
        for side in ("left", "right"):
            chain, knee, _ = self._leg_chain(side)
            if knee + 1 >= len(chain):
                raise ModelError(f"Robot {self.name!r}: the {side} leg has no joint below its "
                                 f"knee {model.names[chain[knee]]!r}")
            hip, mid, ankle = (data.oMi[chain[i]].translation for i in (0, knee, knee + 1))
            room.append(float(np.linalg.norm(mid - hip) + np.linalg.norm(ankle - mid)
                              - np.linalg.norm(ankle - hip)))
        return min(room)

    def _leg_chain(self, side: str) -> tuple[list[int], int, dict[int, np.ndarray]]:
        """(joint ids from the root to the sole of ``side``, index of the knee in it, world
        axis of each 1-DoF joint in the reference posture)."""
        model = self.model
        data = model.createData()
        pin.framesForwardKinematics(model, data, self.reference_q)
        frame = self.frame_id(self.contact(f"{side}_foot").frame)
        chain = []
        joint = model.frames[frame].parentJoint
        while joint > 1:
            chain.insert(0, joint)
            joint = model.parents[joint]
        if len(chain) < 3:
            raise ModelError(
                f"Robot {self.name!r}: the {side} leg has {len(chain)} joints between the "
                f"root and the sole ({[model.names[j] for j in chain]}); a hip and a knee "
                "need at least 3"
            )
        hip = data.oMi[chain[0]].translation
        sole = data.oMf[frame].translation
        spread = [
            min(np.linalg.norm(data.oMi[j].translation - hip),
                np.linalg.norm(data.oMi[j].translation - sole))
            for j in chain
        ]
        knee = 1 + int(np.argmax(spread[1:]))  # a knee below at least one hip joint
        axes = {}
        for j in chain:
            motion = model.joints[j].shortname()
            local = {"X": np.array([1.0, 0, 0]), "Y": np.array([0, 1.0, 0]),
                     "Z": np.array([0, 0, 1.0])}.get(motion[-1], None)
            if motion.startswith("JointModelRevoluteUnaligned"):
                local = np.asarray(model.joints[j].extract().axis, dtype=float)
            elif local is None or not motion.startswith("JointModelR"):
                local = np.zeros(3)
            axes[j] = data.oMi[j].rotation @ local
        return chain, knee, axes

    @functools.cached_property
    def collision_model(self) -> pin.GeometryModel:
        """Collision geometry (loaded on first access)."""
        return _geometry_model(self, pin.GeometryType.COLLISION)

    @functools.cached_property
    def visual_model(self) -> pin.GeometryModel:
        """Visual geometry (loaded on first access; meshes resolve through ``package_dirs``)."""
        return _geometry_model(self, pin.GeometryType.VISUAL)


# --------------------------------------------------------------------------- helpers


def plant_mjcf(description: RobotDescription, q_ref: np.ndarray, **options: Any) -> str:
    """The MuJoCo plant of a generated robot, with its ``reference`` keyframe at ``q_ref``.

    Raises:
        ConfigurationError: An option not in :data:`MJCF_OPTIONS`.
    """
    unknown = set(options) - set(MJCF_OPTIONS)
    if unknown:
        raise ConfigurationError(
            f"Unknown MJCF options {sorted(unknown)}; valid: {list(MJCF_OPTIONS)}"
        )
    names = [j.name for j in description.actuated_joints]
    x, y, z, w = q_ref[3:7]
    key = {
        "base_pos": tuple(q_ref[:3]),
        "base_quat_wxyz": (w, x, y, z),
        "joints": dict(zip(names, map(float, q_ref[7:]))),
    }
    return to_mjcf(description, root_pos=tuple(q_ref[:3]), keyframes={"reference": key}, **options)


def _child_link(model: pin.Model, joint: int) -> str:
    """The URDF link a joint moves (its first BODY frame)."""
    for frame in model.frames:
        if frame.parentJoint == joint and frame.type == pin.FrameType.BODY:
            return str(frame.name)
    raise ModelError(f"joint {model.names[joint]!r} moves no link")


def missing_frame_message(model: pin.Model, name: str, owner: str) -> str:
    """The message of a :class:`~hidyn.errors.FrameNotFoundError`, listing the valid frames."""
    return f"No frame {name!r} in {owner}; frames: {[f.name for f in model.frames]}"


def _geometry_model(robot: Robot, kind: pin.GeometryType) -> pin.GeometryModel:
    src = robot.source
    try:
        if src["kind"] == "generated":
            return pin.buildGeomFromUrdfString(robot.model, robot.urdf_xml, kind)
        full_model, _, _ = parse_urdf_file(src["model_path"])
        full_model = full_model.copy()
        geom = pin.buildGeomFromUrdf(
            full_model, src["model_path"], kind, package_dirs=src["package_dirs"]
        )
    except Exception as e:
        raise ModelError(f"Cannot load the {kind} geometry of {robot.name!r}: {e}") from e
    if src["locked_joints"]:
        q = pin.neutral(full_model)
        for j, v in src["locked_joints"].items():
            q[full_model.idx_qs[full_model.getJointId(j)]] = v
        ids = [full_model.getJointId(j) for j in src["locked_joints"]]
        _, geom = pin.buildReducedModel(full_model, geom, ids, q)
    return geom


__all__ = [
    "ACTUATOR_PARAMETERS",
    "MJCF_OPTIONS",
    "ActuatorSpec",
    "ContactSurface",
    "Robot",
    "missing_frame_message",
    "plant_mjcf",
]
