"""Write a :class:`~hidyn.model.description.RobotDescription` as a URDF string.

The URDF is the controller's model (Pinocchio adds the free-flyer root itself). Fixed frames
(soles, IMU) become massless links on fixed joints, so Pinocchio has them as frames with the
same names. Capsules are written as cylinders (URDF 1.0 has no capsule); only the sole boxes
are collision geometry, everything else is visual.
"""

from __future__ import annotations

from xml.sax.saxutils import quoteattr

from hidyn.model.description import Geometry, Joint, Link, RobotDescription


def _f(x: float) -> str:
    return repr(float(x))


def _vec(values: tuple[float, ...]) -> str:
    return " ".join(_f(v) for v in values)


def _geometry(g: Geometry) -> str:
    if g.kind == "box":
        return f'<box size="{_vec(g.size)}"/>'
    if g.kind == "sphere":
        return f'<sphere radius="{_f(g.size[0])}"/>'
    return f'<cylinder radius="{_f(g.size[0])}" length="{_f(g.size[1])}"/>'  # capsule -> cylinder


def _link(link: Link, description: RobotDescription) -> list[str]:
    out = [f"  <link name={quoteattr(link.name)}>"]
    if link.inertial is not None:
        i = link.inertial
        ixx, iyy, izz, ixy, ixz, iyz = i.inertia
        out += [
            "    <inertial>",
            f'      <origin xyz="{_vec(i.com)}" rpy="0 0 0"/>',
            f'      <mass value="{_f(i.mass)}"/>',
            (
                f'      <inertia ixx="{_f(ixx)}" ixy="{_f(ixy)}" ixz="{_f(ixz)}" iyy="{_f(iyy)}" '
                f'iyz="{_f(iyz)}" izz="{_f(izz)}"/>'
            ),
            "    </inertial>",
        ]
    for g in link.visuals:
        out += [
            "    <visual>",
            f'      <origin xyz="{_vec(g.xyz)}" rpy="{_vec(g.rpy)}"/>',
            f"      <geometry>{_geometry(g)}</geometry>",
            "    </visual>",
        ]
    sole = description.sole_on(link.name)
    if sole is not None:
        box = Geometry(
            "box", (sole.length, sole.width, sole.thickness), (0.0, 0.0, 0.5 * sole.thickness)
        )
        out += [
            "    <collision>",
            f'      <origin xyz="{_vec(box.xyz)}" rpy="0 0 0"/>',
            f"      <geometry>{_geometry(box)}</geometry>",
            "    </collision>",
        ]
    out.append("  </link>")
    return out


def _joint(j: Joint) -> list[str]:
    out = [
        f'  <joint name={quoteattr(j.name)} type="{j.kind}">',
        f"    <parent link={quoteattr(j.parent)}/>",
        f"    <child link={quoteattr(j.child)}/>",
        f'    <origin xyz="{_vec(j.xyz)}" rpy="{_vec(j.rpy)}"/>',
    ]
    if j.kind == "revolute":
        out += [
            f'    <axis xyz="{_vec(j.axis)}"/>',
            (
                f'    <limit lower="{_f(j.lower)}" upper="{_f(j.upper)}" effort="{_f(j.effort)}" '
                f'velocity="{_f(j.velocity)}"/>'
            ),
            f'    <dynamics damping="{_f(j.damping)}" friction="0.0"/>',
        ]
    out.append("  </joint>")
    return out


def to_urdf(description: RobotDescription) -> str:
    """The URDF text of ``description`` (links in tree order, joints name-sorted per parent).

    Args:
        description: The robot.

    Returns:
        A complete URDF document as a string.
    """
    lines = ['<?xml version="1.0"?>', f"<robot name={quoteattr(description.name)}>"]
    if description.notes:
        lines.append(f"  <!-- {description.notes.replace('--', '-')} -->")

    def visit(link_name: str) -> None:
        lines.extend(_link(description.link(link_name), description))
        for j in description.child_joints(link_name):
            lines.extend(_joint(j))
            visit(j.child)

    visit(description.root)
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


__all__ = ["to_urdf"]
