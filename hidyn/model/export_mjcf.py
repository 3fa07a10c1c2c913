"""Write a :class:`~hidyn.model.description.RobotDescription` as an MJCF (MuJoCo) string.

The MJCF is the plant: the same links, inertials and joints as the URDF written by
:mod:`hidyn.model.export_urdf` (so Pinocchio and MuJoCo mass matrices agree), plus what the
simulation needs:

* a ``<freejoint name="root_joint">`` on the root body;
* hinge joints with ``range`` and ``limited="true"``, one torque ``<motor>`` per joint with
  ``ctrlrange`` = +/- the effort limit [N m];
* a floor plane; only the sole boxes collide, and only with the floor
  (soles: contype=1 conaffinity=0, floor: contype=0 conaffinity=1, visuals: 0/0;
  the same convention as :mod:`hidyn.sim.urdf_to_mjcf`, so added ground geoms work for both);
* every fixed (massless) link becomes a welded body of the same name holding a site of the
  same name; 6-axis ``<force>``/``<torque>`` sensors sit at the sole sites (MuJoCo reports
  the force the parent body exerts on the sole body, in the sole site frame) and an IMU
  (``<gyro>``, ``<accelerometer>``, ``<framequat>``) at the IMU site;
* optionally (``toe_joint=True``) a stiff passive toe hinge splitting each sole box into a
  heel part and a toe part of ``toe_joint_from_tip`` length; ``toe_mass`` is moved from the
  foot into the toe, so the total mass is unchanged. Off by default so plant and controller
  model are identical.
"""

from __future__ import annotations

from collections.abc import Mapping
from xml.sax.saxutils import quoteattr

from hidyn.errors import ConfigurationError
from hidyn.model.description import (
    Geometry,
    Inertial,
    Joint,
    Link,
    RobotDescription,
    rpy_to_quat_wxyz,
)

ROOT_JOINT = "root_joint"


def _f(x: float) -> str:
    return repr(float(x))


def _vec(values: tuple[float, ...]) -> str:
    return " ".join(_f(v) for v in values)


def _geom(g: Geometry, cls: str, name: str | None = None) -> str:
    attrs = [f'class="{cls}"'] + ([f"name={quoteattr(name)}"] if name else [])
    if g.kind == "box":
        attrs += ['type="box"', f'size="{_vec(tuple(0.5 * s for s in g.size))}"']
    elif g.kind == "sphere":
        attrs += ['type="sphere"', f'size="{_f(g.size[0])}"']
    else:
        attrs += [f'type="{g.kind}"', f'size="{_f(g.size[0])} {_f(0.5 * g.size[1])}"']
    attrs += [
        f'pos="{_vec(g.xyz)}"',
        f'quat="{_vec(rpy_to_quat_wxyz(g.rpy))}"',
        f'rgba="{_vec(g.rgba)}"',
    ]
    return f"<geom {' '.join(attrs)}/>"


def _inertial(i: Inertial) -> str:
    ixx, iyy, izz, ixy, ixz, iyz = i.inertia
    return (
        f'<inertial pos="{_vec(i.com)}" mass="{_f(i.mass)}" '
        f'fullinertia="{_vec((ixx, iyy, izz, ixy, ixz, iyz))}"/>'
    )


class _Writer:
    def __init__(self, description: RobotDescription, toe_joint: bool) -> None:
        self.d = description
        self.toe_joint = toe_joint
        self.lines: list[str] = []
        self.hinges: list[str] = []  # hinge joint names in qpos order
        self.toe_links = {s.frame for s in description.soles if s.toe_joint_from_tip is not None}

    def emit(self, depth: int, text: str) -> None:
        self.lines.append("  " * depth + text)

    def body(
        self, link: Link, joint: Joint | None, depth: int, root_pos: tuple[float, float, float]
    ) -> None:
        if joint is None:
            self.emit(depth, f'<body name={quoteattr(link.name)} pos="{_vec(root_pos)}">')
            self.emit(depth + 1, f'<freejoint name="{ROOT_JOINT}"/>')
        else:
            self.emit(
                depth,
                f'<body name={quoteattr(link.name)} pos="{_vec(joint.xyz)}" '
                f'quat="{_vec(rpy_to_quat_wxyz(joint.rpy))}">',
            )
            if joint.kind == "revolute":
                self.hinges.append(joint.name)
                self.emit(
                    depth + 1,
                    f'<joint name={quoteattr(joint.name)} type="hinge" axis="{_vec(joint.axis)}" '
                    f'range="{_f(joint.lower)} {_f(joint.upper)}" limited="true" '
                    f'damping="{_f(joint.damping)}" armature="{_f(joint.armature)}"/>',
                )
        inertial = link.inertial
        if inertial is not None and self.toe_joint:
            moved = sum(
                s.toe_mass
                for s in self.d.soles
                if s.toe_joint_from_tip is not None
                and any(j.child == s.frame and j.parent == link.name for j in self.d.joints)
            )
            if moved:
                if moved >= inertial.mass:
                    raise ConfigurationError(f"toe_mass exceeds the mass of link {link.name!r}")
                inertial = inertial.scaled((inertial.mass - moved) / inertial.mass)
        if inertial is not None:
            self.emit(depth + 1, _inertial(inertial))
        for g in link.visuals:
            self.emit(depth + 1, _geom(g, "visual"))
        if joint is None or joint.kind == "fixed":
            self.emit(
                depth + 1, f'<site name={quoteattr(link.name)} size="0.01" rgba="1 0.2 0.2 0.5"/>'
            )
        sole = self.d.sole_on(link.name)
        if sole is not None:
            self.sole(sole, depth + 1)
        for child in self.d.child_joints(link.name):
            self.body(self.d.link(child.child), child, depth + 1, root_pos)
        self.emit(depth, "</body>")

    def sole(self, sole, depth: int) -> None:  # type: ignore[no-untyped-def]
        t = sole.thickness
        if not (self.toe_joint and sole.toe_joint_from_tip is not None):
            box = Geometry(
                "box", (sole.length, sole.width, t), (0.0, 0.0, 0.5 * t), rgba=(0.2, 0.2, 0.2, 1)
            )
            self.emit(depth, _geom(box, "sole", f"{sole.frame}_box"))
            return
        toe = sole.toe_joint_from_tip
        if not 0.0 < toe < sole.length:
            raise ConfigurationError(
                f"toe_joint_from_tip={toe} m must lie inside the sole length {sole.length} m"
            )
        hinge_x = 0.5 * sole.length - toe
        heel = Geometry(
            "box",
            (sole.length - toe, sole.width, t),
            (0.5 * (-0.5 * sole.length + hinge_x), 0.0, 0.5 * t),
            rgba=(0.2, 0.2, 0.2, 1),
        )
        self.emit(depth, _geom(heel, "sole", f"{sole.frame}_box"))
        name = f"{sole.frame}_toe"
        self.hinges.append(f"{name}_joint")
        self.emit(depth, f'<body name={quoteattr(name)} pos="{_f(hinge_x)} 0 0">')
        self.emit(
            depth + 1,
            f'<joint name={quoteattr(name + "_joint")} type="hinge" axis="0 1 0" '
            f'range="-0.5 0.5" limited="true" stiffness="{_f(sole.toe_stiffness)}" '
            f'damping="{_f(sole.toe_damping)}"/>',
        )
        self.emit(
            depth + 1,
            _inertial(Inertial.box(sole.toe_mass, (toe, sole.width, t), (0.5 * toe, 0.0, 0.5 * t))),
        )
        box = Geometry(
            "box", (toe, sole.width, t), (0.5 * toe, 0.0, 0.5 * t), rgba=(0.3, 0.3, 0.3, 1)
        )
        self.emit(depth + 1, _geom(box, "sole", f"{name}_box"))
        self.emit(depth, "</body>")


def to_mjcf(
    description: RobotDescription,
    *,
    timestep: float = 0.001,
    friction: float = 1.0,
    toe_joint: bool = False,
    root_pos: tuple[float, float, float] = (0.0, 0.0, 1.0),
    keyframes: Mapping[str, Mapping[str, object]] | None = None,
    integrator: str = "implicitfast",
) -> str:
    """The MJCF text of ``description`` on a floor.

    Args:
        description: The robot.
        timestep: Simulation time step [s].
        friction: Sliding friction coefficient between soles and floor [-].
        toe_joint: Articulate the passive toe of soles that declare ``toe_joint_from_tip``.
        root_pos: Initial position of the root body [m] (MuJoCo's ``qpos0``).
        keyframes: Named keyframes, each a mapping with optional ``"base_pos"`` (3,) [m],
            ``"base_quat_wxyz"`` (4,) and ``"joints"`` ({joint name: angle [rad]});
            unspecified joints (e.g. toe hinges) are 0.
        integrator: MuJoCo integrator name.

    Returns:
        A complete MJCF document as a string.

    Raises:
        ConfigurationError: For a non-positive timestep or friction, or a keyframe naming an
            unknown joint.
    """
    if timestep <= 0.0 or friction <= 0.0:
        raise ConfigurationError(f"timestep ({timestep} s) and friction ({friction}) must be > 0")
    w = _Writer(description, toe_joint)
    w.body(description.link(description.root), None, 2, root_pos)
    body = w.lines
    sole_friction = f"{_f(friction)} 0.005 0.0001"
    out = [
        f"<mujoco model={quoteattr(description.name)}>",
        '  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>',
        f'  <option timestep="{_f(timestep)}" gravity="0 0 -9.81" integrator="{integrator}"/>',
        "  <default>",
        '    <default class="visual"><geom contype="0" conaffinity="0" group="1"/></default>',
        (
            f'    <default class="sole"><geom contype="1" conaffinity="0" condim="3" group="3" '
            f'friction="{sole_friction}"/></default>'
        ),
        "  </default>",
        "  <worldbody>",
        '    <light name="sun" pos="0 0 3" dir="0 0 -1" directional="true"/>',
        (
            f'    <geom name="floor" type="plane" size="0 0 0.05" contype="0" conaffinity="1" '
            f'friction="{sole_friction}" rgba="0.8 0.8 0.8 1"/>'
        ),
        *body,
        "  </worldbody>",
        "  <actuator>",
    ]
    for j in description.actuated_joints:
        out.append(
            f'    <motor name={quoteattr(j.name)} joint={quoteattr(j.name)} gear="1" '
            f'ctrllimited="true" ctrlrange="{_f(-j.effort)} {_f(j.effort)}"/>'
        )
    out += ["  </actuator>", "  <sensor>"]
    for s in description.soles:
        out.append(f'    <force name="{s.frame}_force" site={quoteattr(s.frame)}/>')
        out.append(f'    <torque name="{s.frame}_torque" site={quoteattr(s.frame)}/>')
    if description.imu_frame is not None:
        imu = quoteattr(description.imu_frame)
        out += [
            f'    <gyro name="{description.imu_frame}_gyro" site={imu}/>',
            f'    <accelerometer name="{description.imu_frame}_accelerometer" site={imu}/>',
            f'    <framequat name="{description.imu_frame}_quat" objtype="site" objname={imu}/>',
        ]
    out.append("  </sensor>")
    if keyframes:
        out.append("  <keyframe>")
        for key, spec in keyframes.items():
            joints = dict(spec.get("joints", {}))  # type: ignore[call-overload]
            unknown = set(joints) - set(w.hinges)
            if unknown:
                raise ConfigurationError(f"Keyframe {key!r} names unknown joints {sorted(unknown)}")
            base = tuple(spec.get("base_pos", root_pos))  # type: ignore[call-overload]
            quat = tuple(spec.get("base_quat_wxyz", (1.0, 0.0, 0.0, 0.0)))  # type: ignore[call-overload]
            qpos = [*base, *quat, *(float(joints.get(n, 0.0)) for n in w.hinges)]
            out.append(f"    <key name={quoteattr(key)} qpos={quoteattr(_vec(tuple(qpos)))}/>")
        out.append("  </keyframe>")
    out.append("</mujoco>")
    return "\n".join(out) + "\n"


__all__ = ["ROOT_JOINT", "to_mjcf"]
