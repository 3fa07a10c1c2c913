"""The paper's robot: the Sarcos hydraulic humanoid, built from parameters (Herzog et al. 2014, Sect. III-A).

Two descriptions share the same legs:

* ``sarcos-lower-body`` (the robot of the experiments): a pelvis with the frozen 3-DoF torso
  merged into it and two 7-DoF legs, 14 actuated joints, total mass 51 kg, legs 0.82 m high
  (hip axes to sole), soles 0.25 m long (x) and 0.09 m wide (y).
* ``sarcos-full`` (Table I's 25-DoF humanoid): the 14 leg joints + 3 torso joints + two 4-joint
  arms. The pelvis loses the torso mass (15 -> 12 kg) and torso and arms are added: 67 kg.

Design choices (the paper gives only totals):

* Leg joints, Sarcos/SL-like, in chain order: hip flexion/extension ``hip_fe`` (y), hip
  abduction/adduction ``hip_aa`` (x), hip rotation ``hip_rot`` (z), knee ``knee`` (y), ankle
  rotation ``ankle_rot`` (z, about the shank axis), ankle flexion/extension ``ankle_fe`` (y),
  ankle abduction/adduction ``ankle_aa`` (x). The 7th actuated joint is the ankle rotation of
  the Sarcos leg (SL's L_AR/R_AR). The three hip axes intersect at the hip point, the three
  ankle axes at the ankle point.
* Signs: a negative ``hip_fe`` swings the thigh forward, a positive ``knee`` bends the knee
  (foot backwards), so hip + knee + ankle = 0 keeps the sole parallel to the pelvis.
* The passive, stiff toe joint 0.10 m behind the tip of the foot is rigid for the controller:
  it is not in the URDF; it is recorded as the sole's
  :attr:`~hidyn.model.contact_surface.ContactSurface.toe_joint_from_tip` and articulated in the
  MJCF only on request.
* Inertias come from box/cylinder formulas of each link's nominal shape.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from hidyn.errors import ConfigurationError
from hidyn.model.contact_surface import ContactSurface
from hidyn.model.description import Geometry, Inertial, Joint, Link, RobotDescription

LEG_JOINTS = ("hip_fe", "hip_aa", "hip_rot", "knee", "ankle_rot", "ankle_fe", "ankle_aa")
TORSO_JOINTS = ("torso_rot", "torso_aa", "torso_fe")
ARM_JOINTS = ("shoulder_fe", "shoulder_aa", "shoulder_rot", "elbow")

_METAL = (0.55, 0.57, 0.62, 1.0)
_DARK = (0.25, 0.27, 0.30, 1.0)


@dataclass(frozen=True)
class SarcosParameters:
    """Dimensions [m], masses [kg], limits [rad], [rad/s], [N m] of the Sarcos model.

    The defaults reproduce the paper: legs 0.82 m, soles 0.25 x 0.09 m, lower body 51 kg.
    ``mass_scale`` multiplies every mass and inertia (for plant/model mismatch experiments).
    """

    thigh_length: float = 0.36
    shank_length: float = 0.36
    leg_height: float = 0.82
    hip_half_width: float = 0.09
    sole_length: float = 0.25
    sole_width: float = 0.09
    sole_thickness: float = 0.02
    sole_center_ahead_of_ankle: float = 0.03
    toe_joint_from_tip: float = 0.10
    toe_stiffness: float = 2000.0
    toe_damping: float = 5.0
    pelvis_size: tuple[float, float, float] = (0.20, 0.30, 0.15)
    pelvis_mass_lower_body: float = 15.0
    pelvis_mass_full: float = 12.0
    hip_fe_mass: float = 1.0
    hip_aa_mass: float = 1.0
    thigh_mass: float = 7.0
    shank_mass: float = 5.0
    ankle_rot_mass: float = 0.5
    ankle_fe_mass: float = 0.5
    foot_mass: float = 3.0
    torso_joint_link_mass: float = 1.0
    chest_mass: float = 8.0
    chest_size: tuple[float, float, float] = (0.18, 0.32, 0.35)
    shoulder_link_mass: float = 0.6
    upper_arm_mass: float = 1.8
    forearm_mass: float = 1.5
    upper_arm_length: float = 0.28
    forearm_length: float = 0.26
    shoulder_half_width: float = 0.20
    mass_scale: float = 1.0
    hip_torque: float = 180.0
    hip_rot_torque: float = 120.0
    knee_torque: float = 200.0
    ankle_rot_torque: float = 60.0
    ankle_torque: float = 100.0
    torso_torque: float = 150.0
    shoulder_torque: float = 80.0
    elbow_torque: float = 60.0
    leg_velocity_limit: float = 6.0
    arm_velocity_limit: float = 8.0
    joint_damping: float = 0.0
    joint_armature: float = 0.0
    reference_hip_fe: float = -0.6
    reference_knee: float = 1.2
    reference_ankle_fe: float = -0.6

    def __post_init__(self) -> None:
        if self.ankle_height <= 2.0 * self.sole_thickness:
            raise ConfigurationError(
                f"leg_height {self.leg_height} m leaves no room for the ankle below thigh "
                f"{self.thigh_length} m + shank {self.shank_length} m"
            )
        if self.mass_scale <= 0.0:
            raise ConfigurationError(f"mass_scale must be > 0, got {self.mass_scale}")
        if not 0.0 < self.toe_joint_from_tip < self.sole_length:
            raise ConfigurationError("toe_joint_from_tip must lie within the sole length")

    @property
    def ankle_height(self) -> float:
        """Ankle axes above the sole plane [m]."""
        return self.leg_height - self.thigh_length - self.shank_length

    def with_overrides(self, **overrides: float) -> SarcosParameters:
        """A copy with some fields replaced (raises ConfigurationError for unknown fields)."""
        unknown = set(overrides) - set(self.__dataclass_fields__)
        if unknown:
            raise ConfigurationError(
                f"Unknown Sarcos parameters {sorted(unknown)}; valid: {sorted(self.__dataclass_fields__)}"
            )
        return replace(self, **overrides)


def _links_scaled(links: list[Link], scale: float) -> list[Link]:
    if scale == 1.0:
        return links
    return [replace(lk, inertial=lk.inertial.scaled(scale)) if lk.inertial else lk for lk in links]


def _leg(side: str, p: SarcosParameters) -> tuple[list[Link], list[Joint], ContactSurface]:
    s = 1.0 if side == "left" else -1.0
    n = {j: f"{side}_{j}" for j in LEG_JOINTS}
    h_a, L1, L2 = p.ankle_height, p.thigh_length, p.shank_length
    xc = p.sole_center_ahead_of_ankle
    foot_h = 3.0 * p.sole_thickness
    links = [
        Link(
            f"{n['hip_fe']}_link",
            Inertial.cylinder(p.hip_fe_mass, 0.05, 0.08, "y"),
            (Geometry("cylinder", (0.05, 0.08), rpy=(1.5708, 0, 0), rgba=_DARK),),
        ),
        Link(
            f"{n['hip_aa']}_link",
            Inertial.cylinder(p.hip_aa_mass, 0.05, 0.08, "x"),
            (Geometry("cylinder", (0.05, 0.08), rpy=(0, 1.5708, 0), rgba=_DARK),),
        ),
        Link(
            f"{side}_thigh",
            Inertial.cylinder(p.thigh_mass, 0.06, L1, "z", (0.0, 0.0, -0.4 * L1)),
            (Geometry("capsule", (0.05, L1 - 0.1), (0.0, 0.0, -0.5 * L1), rgba=_METAL),),
        ),
        Link(
            f"{side}_shank",
            Inertial.cylinder(p.shank_mass, 0.045, L2, "z", (0.0, 0.0, -0.4 * L2)),
            (Geometry("capsule", (0.04, L2 - 0.1), (0.0, 0.0, -0.5 * L2), rgba=_METAL),),
        ),
        Link(
            f"{n['ankle_rot']}_link",
            Inertial.cylinder(p.ankle_rot_mass, 0.04, 0.05, "z"),
            (Geometry("cylinder", (0.04, 0.05), rgba=_DARK),),
        ),
        Link(
            f"{n['ankle_fe']}_link",
            Inertial.cylinder(p.ankle_fe_mass, 0.035, 0.07, "y"),
            (Geometry("cylinder", (0.035, 0.07), rpy=(1.5708, 0, 0), rgba=_DARK),),
        ),
        Link(
            f"{side}_foot",
            Inertial.box(
                p.foot_mass, (p.sole_length, p.sole_width, foot_h), (xc, 0.0, -h_a + 0.5 * foot_h)
            ),
            (
                Geometry(
                    "box",
                    (p.sole_length, p.sole_width, 2.0 * p.sole_thickness),
                    (xc, 0.0, -h_a + 2.0 * p.sole_thickness),
                    rgba=_METAL,
                ),
                Geometry(
                    "cylinder",
                    (0.03, h_a - 2.0 * p.sole_thickness),
                    (0.0, 0.0, -0.5 * (h_a - 2.0 * p.sole_thickness)),
                    rgba=_METAL,
                ),
            ),
        ),
        Link(f"{side}_sole", None),
    ]
    hip = {
        "velocity": p.leg_velocity_limit,
        "damping": p.joint_damping,
        "armature": p.joint_armature,
    }
    aa_lo, aa_hi = (-0.5, 0.8) if s > 0 else (-0.8, 0.5)
    joints = [
        Joint(
            n["hip_fe"],
            "pelvis",
            f"{n['hip_fe']}_link",
            (0.0, s * p.hip_half_width, 0.0),
            axis=(0, 1, 0),
            lower=-2.0,
            upper=0.6,
            effort=p.hip_torque,
            **hip,
        ),
        Joint(
            n["hip_aa"],
            f"{n['hip_fe']}_link",
            f"{n['hip_aa']}_link",
            axis=(1, 0, 0),
            lower=aa_lo,
            upper=aa_hi,
            effort=p.hip_torque,
            **hip,
        ),
        Joint(
            n["hip_rot"],
            f"{n['hip_aa']}_link",
            f"{side}_thigh",
            axis=(0, 0, 1),
            lower=-0.7,
            upper=0.7,
            effort=p.hip_rot_torque,
            **hip,
        ),
        Joint(
            n["knee"],
            f"{side}_thigh",
            f"{side}_shank",
            (0.0, 0.0, -L1),
            axis=(0, 1, 0),
            lower=0.0,
            upper=2.4,
            effort=p.knee_torque,
            **hip,
        ),
        Joint(
            n["ankle_rot"],
            f"{side}_shank",
            f"{n['ankle_rot']}_link",
            (0.0, 0.0, -L2),
            axis=(0, 0, 1),
            lower=-0.5,
            upper=0.5,
            effort=p.ankle_rot_torque,
            **hip,
        ),
        Joint(
            n["ankle_fe"],
            f"{n['ankle_rot']}_link",
            f"{n['ankle_fe']}_link",
            axis=(0, 1, 0),
            lower=-0.9,
            upper=0.7,
            effort=p.ankle_torque,
            **hip,
        ),
        Joint(
            n["ankle_aa"],
            f"{n['ankle_fe']}_link",
            f"{side}_foot",
            axis=(1, 0, 0),
            lower=-0.5,
            upper=0.5,
            effort=p.ankle_torque,
            **hip,
        ),
        Joint(f"{side}_sole_joint", f"{side}_foot", f"{side}_sole", (xc, 0.0, -h_a), kind="fixed"),
    ]
    sole = ContactSurface(
        f"{side}_foot",
        f"{side}_sole",
        p.sole_length,
        p.sole_width,
        thickness=p.sole_thickness,
        toe_joint_from_tip=p.toe_joint_from_tip,
        toe_stiffness=p.toe_stiffness,
        toe_damping=p.toe_damping,
    )
    return links, joints, sole


def _arm(side: str, p: SarcosParameters) -> tuple[list[Link], list[Joint]]:
    s = 1.0 if side == "left" else -1.0
    n = {j: f"{side}_{j}" for j in ARM_JOINTS}
    La, Lf = p.upper_arm_length, p.forearm_length
    links = [
        Link(
            f"{n['shoulder_fe']}_link",
            Inertial.cylinder(p.shoulder_link_mass, 0.04, 0.07, "y"),
            (Geometry("cylinder", (0.04, 0.07), rpy=(1.5708, 0, 0), rgba=_DARK),),
        ),
        Link(
            f"{n['shoulder_aa']}_link",
            Inertial.cylinder(p.shoulder_link_mass, 0.04, 0.07, "x"),
            (Geometry("cylinder", (0.04, 0.07), rpy=(0, 1.5708, 0), rgba=_DARK),),
        ),
        Link(
            f"{side}_upper_arm",
            Inertial.cylinder(p.upper_arm_mass, 0.04, La, "z", (0.0, 0.0, -0.45 * La)),
            (Geometry("capsule", (0.035, La - 0.07), (0.0, 0.0, -0.5 * La), rgba=_METAL),),
        ),
        Link(
            f"{side}_forearm",
            Inertial.cylinder(p.forearm_mass, 0.035, Lf, "z", (0.0, 0.0, -0.45 * Lf)),
            (Geometry("capsule", (0.03, Lf - 0.06), (0.0, 0.0, -0.5 * Lf), rgba=_METAL),),
        ),
        Link(f"{side}_hand", None),
    ]
    arm = {
        "velocity": p.arm_velocity_limit,
        "damping": p.joint_damping,
        "armature": p.joint_armature,
    }
    aa_lo, aa_hi = (-0.3, 2.5) if s > 0 else (-2.5, 0.3)
    top = 0.5 * p.chest_size[2] + 0.1
    joints = [
        Joint(
            n["shoulder_fe"],
            "chest",
            f"{n['shoulder_fe']}_link",
            (0.0, s * p.shoulder_half_width, top),
            axis=(0, 1, 0),
            lower=-3.0,
            upper=1.0,
            effort=p.shoulder_torque,
            **arm,
        ),
        Joint(
            n["shoulder_aa"],
            f"{n['shoulder_fe']}_link",
            f"{n['shoulder_aa']}_link",
            axis=(1, 0, 0),
            lower=aa_lo,
            upper=aa_hi,
            effort=p.shoulder_torque,
            **arm,
        ),
        Joint(
            n["shoulder_rot"],
            f"{n['shoulder_aa']}_link",
            f"{side}_upper_arm",
            axis=(0, 0, 1),
            lower=-1.5,
            upper=1.5,
            effort=p.shoulder_torque,
            **arm,
        ),
        Joint(
            n["elbow"],
            f"{side}_upper_arm",
            f"{side}_forearm",
            (0.0, 0.0, -La),
            axis=(0, 1, 0),
            lower=-2.4,
            upper=0.0,
            effort=p.elbow_torque,
            **arm,
        ),
        Joint(
            f"{side}_hand_joint", f"{side}_forearm", f"{side}_hand", (0.0, 0.0, -Lf), kind="fixed"
        ),
    ]
    return links, joints


def _pelvis(p: SarcosParameters, full: bool) -> tuple[list[Link], list[Joint]]:
    size = p.pelvis_size
    centre = (0.0, 0.0, 0.5 * size[2] - 0.02)
    visuals = [Geometry("box", size, centre, rgba=_METAL)]
    if full:
        inertial = Inertial.box(p.pelvis_mass_full, size, centre)
    else:  # the frozen torso is part of the pelvis: taller mass distribution, CoM higher
        torso = (0.16, 0.26, 0.25)
        visuals.append(
            Geometry("box", torso, (0.0, 0.0, size[2] + 0.5 * torso[2] - 0.02), rgba=_DARK)
        )
        height = size[2] + torso[2]
        inertial = Inertial.box(
            p.pelvis_mass_lower_body, (size[0], size[1], height), (0.0, 0.0, 0.5 * height - 0.02)
        )
    links = [Link("pelvis", inertial, tuple(visuals)), Link("imu", None)]
    joints = [Joint("imu_joint", "pelvis", "imu", (0.0, 0.0, 0.5 * size[2]), kind="fixed")]
    return links, joints


def _torso(p: SarcosParameters) -> tuple[list[Link], list[Joint]]:
    base = {
        "velocity": p.leg_velocity_limit,
        "effort": p.torso_torque,
        "damping": p.joint_damping,
        "armature": p.joint_armature,
    }
    m = p.torso_joint_link_mass
    c = p.chest_size
    links = [
        Link(
            "torso_rot_link",
            Inertial.cylinder(m, 0.05, 0.06, "z"),
            (Geometry("cylinder", (0.05, 0.06), rgba=_DARK),),
        ),
        Link(
            "torso_aa_link",
            Inertial.cylinder(m, 0.05, 0.06, "x"),
            (Geometry("cylinder", (0.05, 0.06), rpy=(0, 1.5708, 0), rgba=_DARK),),
        ),
        Link(
            "chest",
            Inertial.box(p.chest_mass, c, (0.0, 0.0, 0.5 * c[2] + 0.03)),
            (Geometry("box", c, (0.0, 0.0, 0.5 * c[2] + 0.03), rgba=_METAL),),
        ),
    ]
    joints = [
        Joint(
            "torso_rot",
            "pelvis",
            "torso_rot_link",
            (0.0, 0.0, p.pelvis_size[2]),
            axis=(0, 0, 1),
            lower=-0.8,
            upper=0.8,
            **base,
        ),
        Joint(
            "torso_aa",
            "torso_rot_link",
            "torso_aa_link",
            axis=(1, 0, 0),
            lower=-0.4,
            upper=0.4,
            **base,
        ),
        Joint("torso_fe", "torso_aa_link", "chest", axis=(0, 1, 0), lower=-0.3, upper=0.9, **base),
    ]
    return links, joints


def sarcos_description(
    parameters: SarcosParameters | None = None, *, full: bool = False
) -> RobotDescription:
    """The Sarcos humanoid as a :class:`RobotDescription`.

    Args:
        parameters: Dimensions and masses; the paper's values by default.
        full: False for ``sarcos-lower-body`` (14 DoF, 51 kg), True for ``sarcos-full``
            (25 DoF, 67 kg).

    Returns:
        The description (root link ``pelvis``, sole frames ``left_sole``/``right_sole``,
        IMU frame ``imu``).
    """
    p = parameters if parameters is not None else SarcosParameters()
    links, joints = _pelvis(p, full)
    soles = []
    for side in ("left", "right"):
        leg_links, leg_joints, sole = _leg(side, p)
        links += leg_links
        joints += leg_joints
        soles.append(sole)
    if full:
        torso_links, torso_joints = _torso(p)
        links += torso_links
        joints += torso_joints
        for side in ("left", "right"):
            arm_links, arm_joints = _arm(side, p)
            links += arm_links
            joints += arm_joints
    name = "sarcos-full" if full else "sarcos-lower-body"
    notes = (
        "Sarcos humanoid after Herzog et al. 2014; 7-DoF legs: hip fe/aa/rot, knee, ankle rot/fe/aa; "
        "passive toe 0.10 m behind the tip is rigid here"
    )
    return RobotDescription(
        name,
        "pelvis",
        tuple(_links_scaled(links, p.mass_scale)),
        tuple(joints),
        tuple(soles),
        imu_frame="imu",
        notes=notes,
    )


def reference_joint_positions(
    parameters: SarcosParameters | None = None, *, full: bool = False
) -> dict[str, float]:
    """The standing posture [rad]: knees bent by 1.2 rad (room for the paper's 6 cm vertical CoM
    tracking, Sect. IV-C), soles parallel to the pelvis.

    Joints not listed are 0.
    """
    p = parameters if parameters is not None else SarcosParameters()
    q: dict[str, float] = {}
    for side in ("left", "right"):
        q[f"{side}_hip_fe"] = p.reference_hip_fe
        q[f"{side}_knee"] = p.reference_knee
        q[f"{side}_ankle_fe"] = -(p.reference_hip_fe + p.reference_knee)
    if full:
        q["left_shoulder_aa"], q["right_shoulder_aa"] = 0.15, -0.15
        q["left_elbow"] = q["right_elbow"] = -0.3
    return q


__all__ = [
    "ARM_JOINTS",
    "LEG_JOINTS",
    "TORSO_JOINTS",
    "SarcosParameters",
    "reference_joint_positions",
    "sarcos_description",
]
