"""A parametric, simulator-neutral description of a humanoid as a tree of rigid links.

One :class:`RobotDescription` is exported to both URDF (for Pinocchio, the controller model)
and MJCF (for MuJoCo, the plant) by :mod:`hidyn.model.export_urdf` and
:mod:`hidyn.model.export_mjcf`, so both describe the same robot with the same names:
joint names, body names = link names, site names = fixed-frame names.

Conventions: lengths in [m], angles in [rad], masses in [kg], inertias in [kg m^2] about the
link's centre of mass and expressed in the link frame; ``rpy`` is URDF roll-pitch-yaw
(fixed axes X, then Y, then Z).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from hidyn.errors import ConfigurationError, ModelError
from hidyn.model.contact_surface import ContactSurface

Vector3 = tuple[float, float, float]
GeometryKind = Literal["box", "capsule", "cylinder", "sphere"]


@dataclass(frozen=True)
class Inertial:
    """Mass properties of one link.

    Attributes:
        mass: Mass [kg], > 0.
        com: Centre of mass in the link frame [m].
        inertia: Rotational inertia about the CoM in the link frame, as
            ``(ixx, iyy, izz, ixy, ixz, iyz)`` [kg m^2].
    """

    mass: float
    com: Vector3 = (0.0, 0.0, 0.0)
    inertia: tuple[float, float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if not self.mass > 0.0:
            raise ConfigurationError(f"Inertial mass must be > 0 kg, got {self.mass}")
        ixx, iyy, izz = self.inertia[:3]
        if min(ixx, iyy, izz) <= 0.0:
            raise ConfigurationError(f"Inertial principal moments must be > 0, got {self.inertia}")

    def inertia_matrix(self) -> np.ndarray:
        """The 3x3 inertia tensor about the CoM [kg m^2]."""
        ixx, iyy, izz, ixy, ixz, iyz = self.inertia
        return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])

    def scaled(self, factor: float) -> Inertial:
        """The same body with mass and inertia multiplied by ``factor`` (> 0)."""
        return Inertial(self.mass * factor, self.com, tuple(i * factor for i in self.inertia))  # type: ignore[arg-type]

    @staticmethod
    def box(mass: float, size: Vector3, com: Vector3 = (0.0, 0.0, 0.0)) -> Inertial:
        """Solid box of full extents ``size`` = (x, y, z) [m]."""
        x, y, z = size
        return Inertial(
            mass,
            com,
            (
                mass * (y * y + z * z) / 12.0,
                mass * (x * x + z * z) / 12.0,
                mass * (x * x + y * y) / 12.0,
                0.0,
                0.0,
                0.0,
            ),
        )

    @staticmethod
    def cylinder(
        mass: float,
        radius: float,
        length: float,
        axis: Literal["x", "y", "z"] = "z",
        com: Vector3 = (0.0, 0.0, 0.0),
    ) -> Inertial:
        """Solid cylinder of ``radius`` and ``length`` [m] along the link's ``axis``."""
        axial = 0.5 * mass * radius * radius
        transverse = mass * (3.0 * radius * radius + length * length) / 12.0
        moments = {
            "x": (axial, transverse, transverse),
            "y": (transverse, axial, transverse),
            "z": (transverse, transverse, axial),
        }[axis]
        return Inertial(mass, com, (*moments, 0.0, 0.0, 0.0))


@dataclass(frozen=True)
class Geometry:
    """A primitive shape attached to a link (visual only unless it is a sole box).

    Attributes:
        kind: ``"box"``, ``"capsule"``, ``"cylinder"`` or ``"sphere"``.
        size: Box: full extents (x, y, z); capsule/cylinder: (radius, length) along the
            local z axis (length without the caps); sphere: (radius,) [m].
        xyz: Position of the shape centre in the link frame [m].
        rpy: Orientation of the shape in the link frame [rad].
        rgba: Colour.
    """

    kind: GeometryKind
    size: tuple[float, ...]
    xyz: Vector3 = (0.0, 0.0, 0.0)
    rpy: Vector3 = (0.0, 0.0, 0.0)
    rgba: tuple[float, float, float, float] = (0.6, 0.6, 0.65, 1.0)

    def __post_init__(self) -> None:
        expected = {"box": 3, "capsule": 2, "cylinder": 2, "sphere": 1}
        if self.kind not in expected:
            raise ConfigurationError(
                f"Unknown geometry kind {self.kind!r}; use one of {sorted(expected)}"
            )
        if len(self.size) != expected[self.kind] or min(self.size) <= 0.0:
            raise ConfigurationError(
                f"{self.kind} geometry needs {expected[self.kind]} positive sizes, got {self.size}"
            )


@dataclass(frozen=True)
class Link:
    """A rigid body.

    Attributes:
        name: Link name (= MuJoCo body name).
        inertial: Mass properties, or None for a massless link (allowed only for links fixed
            to their parent, e.g. the sole and IMU frames).
        visuals: Primitive shapes drawn for this link (they never collide).
    """

    name: str
    inertial: Inertial | None
    visuals: tuple[Geometry, ...] = ()


@dataclass(frozen=True)
class Joint:
    """A joint between two links; ``revolute`` joints are actuated by a torque motor.

    The joint frame is the child link frame; it sits at ``xyz``/``rpy`` in the parent frame.

    Attributes:
        name: Joint name (identical in URDF, Pinocchio and MuJoCo).
        parent: Parent link name.
        child: Child link name.
        xyz: Origin of the child frame in the parent frame [m].
        rpy: Orientation of the child frame in the parent frame [rad].
        axis: Rotation axis in the child frame (unit vector); ignored for fixed joints.
        lower: Lower position limit [rad].
        upper: Upper position limit [rad].
        velocity: Velocity limit [rad/s].
        effort: Torque limit [N m] (also the motor's ``ctrlrange``).
        damping: Viscous damping [N m s/rad] (MuJoCo passive force; URDF ``<dynamics>``).
        armature: Reflected rotor inertia [kg m^2] (MuJoCo ``armature``; not part of URDF,
            hidyn sets ``model.armature`` in Pinocchio from it).
        kind: ``"revolute"`` or ``"fixed"``.
    """

    name: str
    parent: str
    child: str
    xyz: Vector3 = (0.0, 0.0, 0.0)
    rpy: Vector3 = (0.0, 0.0, 0.0)
    axis: Vector3 = (0.0, 0.0, 1.0)
    lower: float = -np.pi
    upper: float = np.pi
    velocity: float = 10.0
    effort: float = 100.0
    damping: float = 0.0
    armature: float = 0.0
    kind: Literal["revolute", "fixed"] = "revolute"

    def __post_init__(self) -> None:
        if self.kind == "revolute":
            if not self.lower < self.upper:
                raise ConfigurationError(
                    f"Joint {self.name!r}: lower limit {self.lower} must be < upper {self.upper} rad"
                )
            if self.effort <= 0.0 or self.velocity <= 0.0:
                raise ConfigurationError(
                    f"Joint {self.name!r}: effort and velocity limits must be > 0"
                )
            if abs(np.linalg.norm(self.axis) - 1.0) > 1e-9:
                raise ConfigurationError(
                    f"Joint {self.name!r}: axis {self.axis} is not a unit vector"
                )


@dataclass(frozen=True)
class RobotDescription:
    """A whole robot: a tree of links rooted at ``root`` (which gets the floating base).

    Attributes:
        name: Robot name.
        root: Name of the root link (the pelvis).
        links: All links, including massless fixed frames.
        joints: All joints (revolute and fixed).
        soles: The contact soles.
        imu_frame: Fixed link on the root carrying the IMU, or None.
        notes: Free text note of design choices (documentation only).
    """

    name: str
    root: str
    links: tuple[Link, ...]
    joints: tuple[Joint, ...]
    soles: tuple[ContactSurface, ...] = ()
    imu_frame: str | None = None
    notes: str = ""
    _by_name: dict[str, Link] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        names = [link.name for link in self.links]
        if len(set(names)) != len(names):
            raise ModelError(f"Robot {self.name!r}: duplicate link names in {names}")
        object.__setattr__(self, "_by_name", {link.name: link for link in self.links})
        if self.root not in self._by_name:
            raise ModelError(f"Robot {self.name!r}: root link {self.root!r} is not among {names}")
        joint_names = [j.name for j in self.joints]
        if len(set(joint_names)) != len(joint_names):
            raise ModelError(f"Robot {self.name!r}: duplicate joint names")
        children = set()
        for j in self.joints:
            for end in (j.parent, j.child):
                if end not in self._by_name:
                    raise ModelError(
                        f"Joint {j.name!r} refers to unknown link {end!r}; links: {names}"
                    )
            if j.child in children or j.child == self.root:
                raise ModelError(f"Link {j.child!r} has more than one parent (not a tree)")
            children.add(j.child)
            if j.kind == "revolute" and self._by_name[j.child].inertial is None:
                raise ModelError(f"Link {j.child!r} moves with joint {j.name!r} but has no mass")
        orphans = set(names) - children - {self.root}
        if orphans:
            raise ModelError(f"Robot {self.name!r}: links {sorted(orphans)} are not connected")
        for sole in self.soles:
            if sole.frame not in self._by_name:
                raise ModelError(f"Sole {sole.name!r}: frame link {sole.frame!r} not among {names}")

    def link(self, name: str) -> Link:
        """The link called ``name`` (raises ModelError if absent)."""
        try:
            return self._by_name[name]
        except KeyError:
            raise ModelError(f"No link {name!r}; links: {sorted(self._by_name)}") from None

    def child_joints(self, link: str) -> list[Joint]:
        """Joints whose parent is ``link``, sorted by name (the order Pinocchio's URDF parser
        visits them, so both exporters produce the same joint order)."""
        return sorted((j for j in self.joints if j.parent == link), key=lambda j: j.name)

    def sole_on(self, link: str) -> ContactSurface | None:
        """The sole whose frame is ``link``, if any."""
        return next((s for s in self.soles if s.frame == link), None)

    @property
    def actuated_joints(self) -> tuple[Joint, ...]:
        """Revolute joints in depth-first, name-sorted order (= Pinocchio's order)."""
        ordered: list[Joint] = []

        def visit(link: str) -> None:
            for j in self.child_joints(link):
                if j.kind == "revolute":
                    ordered.append(j)
                visit(j.child)

        visit(self.root)
        return tuple(ordered)

    @property
    def total_mass(self) -> float:
        """Sum of link masses [kg]."""
        return float(sum(link.inertial.mass for link in self.links if link.inertial is not None))


def rpy_to_matrix(rpy: Vector3) -> np.ndarray:
    """URDF roll-pitch-yaw [rad] to a rotation matrix R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def rpy_to_quat_wxyz(rpy: Vector3) -> tuple[float, float, float, float]:
    """URDF roll-pitch-yaw [rad] to a unit quaternion (w, x, y, z) (MuJoCo order)."""
    r, p, y = (0.5 * a for a in rpy)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return (
        float(cr * cp * cy + sr * sp * sy),
        float(sr * cp * cy - cr * sp * sy),
        float(cr * sp * cy + sr * cp * sy),
        float(cr * cp * sy - sr * sp * cy),
    )


__all__ = [
    "Geometry",
    "Inertial",
    "Joint",
    "Link",
    "RobotDescription",
    "rpy_to_matrix",
    "rpy_to_quat_wxyz",
]
