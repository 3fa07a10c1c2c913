"""Checking and repairing the link inertias of a URDF before a simulator compiles it.

Published URDFs often hold inertias that Pinocchio accepts but MuJoCo's compiler rejects:

* a tensor that is not positive definite (a typo in an off-diagonal term),
* principal moments that violate the triangle inequality ``A + B >= C`` (no rigid body has
  them),
* a moving link (its parent joint moves, or it is the floating root) that has, together with the
  links welded to it by fixed joints, no mass or no rotational inertia.

:func:`inertia_problems` lists them (the same rules as MuJoCo's compiler, each naming its link),
:func:`repair_inertias` returns the URDF with each one replaced by the nearest valid inertia, and
what it changed. A robot JSON chooses with ``"inertia_fix"`` (:data:`INERTIA_FIX_MODES`):

* ``"none"`` (default): an invalid inertia stops the plant with a message naming the links;
* ``"mujoco"``: MuJoCo's ``balanceinertia`` (all three moments set to their mean) and a lower
  bound on masses, in the plant only: the plant then differs from the controller's model;
* ``"hidyn"``: hidyn repairs the URDF text, so the controller's model and the plant agree, and
  reports each change (``robot.source["inertia_repairs"]``).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from hidyn.errors import ModelError

#: Values of the robot JSON key ``"inertia_fix"``.
INERTIA_FIX_MODES = ("none", "mujoco", "hidyn")
#: Mass given to a massless moving link by the repair [kg].
REPAIR_MASS = 1e-3
#: Smallest principal moment the repair leaves, relative to the largest one [-].
_MIN_MOMENT_RATIO = 1e-3
#: Smallest principal moment the repair leaves [kg m^2].
_MIN_MOMENT = 1e-9
#: Below this a mass or moment counts as zero (MuJoCo's mjMINVAL is 1e-15) [kg, kg m^2].
_ZERO = 1e-12
_TRIANGLE_MARGIN = 1e-6  # relative slack the repair leaves on A + B >= C (text round-trip)
_KEYS = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")


@dataclass(frozen=True)
class InertiaProblem:
    """A link inertia that MuJoCo would reject.

    Attributes:
        link: URDF link name.
        kind: ``"not positive definite"``, ``"triangle inequality"`` or ``"massless moving link"``.
        detail: The numbers behind it.
    """

    link: str
    kind: str
    detail: str

    def __str__(self) -> str:
        return f"link {self.link!r}: {self.kind} ({self.detail})"


@dataclass(frozen=True)
class InertiaRepair:
    """What :func:`repair_inertias` changed on one link.

    Attributes:
        link: URDF link name.
        kind: The problem repaired (see :class:`InertiaProblem`).
        mass_before: Mass before [kg].
        mass_after: Mass after [kg].
        moments_before: Principal moments before [kg m^2], ascending.
        moments_after: Principal moments after [kg m^2], ascending (same principal axes).
    """

    link: str
    kind: str
    mass_before: float
    mass_after: float
    moments_before: tuple[float, float, float]
    moments_after: tuple[float, float, float]

    def describe(self) -> str:
        """One line for a report."""
        def fmt(moments: tuple[float, float, float]) -> str:
            return "(" + ", ".join(f"{x:.3g}" for x in moments) + ")"

        mass = (
            f", mass {self.mass_before:.3g} -> {self.mass_after:.3g} kg"
            if self.mass_after != self.mass_before
            else ""
        )
        return (
            f"{self.link}: {self.kind}; principal moments {fmt(self.moments_before)} -> "
            f"{fmt(self.moments_after)} kg m^2{mass}"
        )

    def to_dict(self) -> dict:
        """JSON-ready form."""
        return {
            "link": self.link,
            "kind": self.kind,
            "mass_before_kg": self.mass_before,
            "mass_after_kg": self.mass_after,
            "moments_before_kgm2": list(self.moments_before),
            "moments_after_kgm2": list(self.moments_after),
        }


# --------------------------------------------------------------------------- URDF parsing


def _floats(text: str | None, default: str) -> np.ndarray:
    return np.array([float(x) for x in (text or default).split()])


def _origin(element: ET.Element | None) -> pin.SE3:
    origin = None if element is None else element.find("origin")
    if origin is None:
        return pin.SE3.Identity()
    rpy = _floats(origin.get("rpy"), "0 0 0")
    return pin.SE3(pin.rpy.rpyToMatrix(rpy), _floats(origin.get("xyz"), "0 0 0"))


def _tensor(inertia: ET.Element | None) -> np.ndarray:
    if inertia is None:
        return np.zeros((3, 3))
    v = {k: float(inertia.get(k, "0")) for k in _KEYS}
    return np.array(
        [
            [v["ixx"], v["ixy"], v["ixz"]],
            [v["ixy"], v["iyy"], v["iyz"]],
            [v["ixz"], v["iyz"], v["izz"]],
        ]
    )


def _link_inertia(link: ET.Element) -> tuple[float, np.ndarray, pin.SE3]:
    """(mass [kg], tensor about the link's CoM in the inertial frame, inertial origin)."""
    inertial = link.find("inertial")
    if inertial is None:
        return 0.0, np.zeros((3, 3)), pin.SE3.Identity()
    mass_el = inertial.find("mass")
    mass = float(mass_el.get("value", "0")) if mass_el is not None else 0.0
    return mass, _tensor(inertial.find("inertia")), _origin(inertial)


def _parse(urdf_xml: str) -> ET.Element:
    try:
        return ET.fromstring(urdf_xml)
    except ET.ParseError as e:
        raise ModelError(f"URDF is not valid XML: {e}") from e


def _tree(root: ET.Element) -> tuple[dict[str, ET.Element], dict[str, list[tuple[str, str, pin.SE3]]], list[str]]:
    """Links by name, children per link as (child, joint type, joint origin), and the roots."""
    links = {link.get("name", ""): link for link in root.findall("link")}
    children: dict[str, list[tuple[str, str, pin.SE3]]] = {name: [] for name in links}
    has_parent = set()
    for joint in root.findall("joint"):
        parent, child = joint.find("parent"), joint.find("child")
        if parent is None or child is None:
            continue
        p, c = parent.get("link", ""), child.get("link", "")
        if p in children:
            children[p].append((c, joint.get("type", "fixed"), _origin(joint)))
            has_parent.add(c)
    roots = [name for name in links if name not in has_parent]
    return links, children, roots


def _moving_groups(root: ET.Element) -> list[tuple[str, list[tuple[str, pin.SE3]]]]:
    """Each moving link (a root, or the child of a non-fixed joint) with the links welded to it
    by fixed joints and their placements in it."""
    _, children, roots = _tree(root)
    groups = []
    stack = list(roots)
    while stack:
        head = stack.pop()
        members: list[tuple[str, pin.SE3]] = []
        frontier = [(head, pin.SE3.Identity())]
        while frontier:
            name, placement = frontier.pop()
            members.append((name, placement))
            for child, kind, origin in children.get(name, []):
                if kind == "fixed":
                    frontier.append((child, placement * origin))
                else:
                    stack.append(child)
        groups.append((head, members))
    return groups


def _composite(
    links: dict[str, ET.Element], members: list[tuple[str, pin.SE3]]
) -> tuple[float, np.ndarray]:
    """Mass [kg] and rotational inertia about the common CoM [kg m^2] of welded links (plain
    numpy: the tensors may be invalid, which pin.Inertia refuses)."""
    parts = []
    for name, placement in members:
        mass, tensor, origin = _link_inertia(links[name])
        frame = placement * origin
        parts.append((max(mass, 0.0), frame.translation, frame.rotation @ tensor @ frame.rotation.T))
    total = sum(m for m, _, _ in parts)
    if total <= _ZERO:
        return 0.0, np.zeros((3, 3))
    com = sum(m * c for m, c, _ in parts) / total
    inertia = np.zeros((3, 3))
    for m, c, tensor in parts:
        r = c - com
        inertia += tensor + m * (float(r @ r) * np.eye(3) - np.outer(r, r))
    return float(total), inertia


# --------------------------------------------------------------------------- checks


def _tensor_problem(tensor: np.ndarray) -> tuple[str, str] | None:
    if not np.any(tensor):
        return None
    moments = np.linalg.eigvalsh(tensor)
    if moments[0] <= _ZERO:
        return "not positive definite", f"principal moments {_fmt(moments)} kg m^2"
    a, b, c = moments
    if a + b < c:
        return (
            "triangle inequality",
            f"principal moments {_fmt(moments)} kg m^2: {a:.4g} + {b:.4g} < {c:.4g}",
        )
    return None


def _fmt(x: np.ndarray) -> str:
    return "(" + ", ".join(f"{v:.4g}" for v in x) + ")"


def inertia_problems(urdf_xml: str) -> list[InertiaProblem]:
    """The link inertias of a URDF that MuJoCo's compiler rejects.

    Args:
        urdf_xml: URDF text (joints to weld already turned into fixed joints).

    Returns:
        One entry per offending link, in URDF order; empty when MuJoCo accepts them all.

    Raises:
        ModelError: The text is not XML.
    """
    root = _parse(urdf_xml)
    links = {link.get("name", ""): link for link in root.findall("link")}
    problems = []
    for name, link in links.items():
        mass, tensor, _ = _link_inertia(link)
        found = _tensor_problem(tensor)
        if found is not None:
            problems.append(InertiaProblem(name, *found))
    for head, members in _moving_groups(root):
        mass, inertia = _composite(links, members)
        moments = np.linalg.eigvalsh(inertia)
        if mass <= _ZERO or moments[0] <= _ZERO:
            if any(p.link == m for p in problems for m, _ in members):
                continue  # already reported for its tensor
            welded = [m for m, _ in members[1:]]
            problems.append(
                InertiaProblem(
                    head,
                    "massless moving link",
                    f"mass {mass:.3g} kg, principal moments {_fmt(moments)} kg m^2"
                    + (f" with the links welded to it {welded}" if welded else ""),
                )
            )
    return problems


def inertia_error_message(robot: str, problems: list[InertiaProblem]) -> str:
    """The message of a plant that cannot be built from these inertias (names links and fix)."""
    lines = "; ".join(str(p) for p in problems)
    return (
        f"Robot {robot!r}: MuJoCo rejects the inertia of {len(problems)} URDF link(s): {lines}. "
        "Fix the URDF, or set in the robot JSON \"inertia_fix\": \"hidyn\" (hidyn replaces each "
        "one by the nearest valid inertia in both the controller's model and the plant, and "
        "reports the change) or \"inertia_fix\": \"mujoco\" (MuJoCo's balanceinertia and a mass "
        "lower bound, in the plant only)"
    )


# --------------------------------------------------------------------------- repair


def _repaired_moments(moments: np.ndarray) -> np.ndarray:
    """The nearest principal moments (Euclidean) that are positive and satisfy A + B >= C."""
    d = np.sort(np.asarray(moments, dtype=float))
    floor = max(_MIN_MOMENT, _MIN_MOMENT_RATIO * max(d[-1], 0.0))
    d = np.maximum(d, floor)
    a, b, c = d
    if a + b < c * (1.0 + _TRIANGLE_MARGIN):
        # projection onto the half-space A + B - (1 + margin) C >= 0
        normal = np.array([1.0, 1.0, -(1.0 + _TRIANGLE_MARGIN)])
        d = d - (normal @ d) / (normal @ normal) * normal
    return d


def _write_tensor(link: ET.Element, mass: float, tensor: np.ndarray) -> None:
    inertial = link.find("inertial")
    if inertial is None:
        inertial = ET.SubElement(link, "inertial")
    mass_el = inertial.find("mass")
    if mass_el is None:
        mass_el = ET.SubElement(inertial, "mass")
    mass_el.set("value", repr(float(mass)))
    inertia_el = inertial.find("inertia")
    if inertia_el is None:
        inertia_el = ET.SubElement(inertial, "inertia")
    index = {"ixx": (0, 0), "ixy": (0, 1), "ixz": (0, 2), "iyy": (1, 1), "iyz": (1, 2), "izz": (2, 2)}
    for key, (i, j) in index.items():
        inertia_el.set(key, repr(float(tensor[i, j])))


def repair_inertias(urdf_xml: str) -> tuple[str, list[InertiaRepair]]:
    """Replace each inertia MuJoCo rejects by the nearest valid one.

    A tensor keeps its principal axes; its principal moments are raised to a small floor
    (1e-3 of the largest) and, if ``A + B < C``, projected onto ``A + B = C`` (the smallest
    change). A massless moving link gets :data:`REPAIR_MASS` and the inertia of a 1 cm sphere.

    Args:
        urdf_xml: URDF text.

    Returns:
        (the repaired URDF text, one :class:`InertiaRepair` per changed link). The text is
        unchanged when nothing needs repair.
    """
    problems = inertia_problems(urdf_xml)
    if not problems:
        return urdf_xml, []
    root = _parse(urdf_xml)
    links = {link.get("name", ""): link for link in root.findall("link")}
    repairs = []
    for problem in problems:
        link = links[problem.link]
        mass, tensor, _ = _link_inertia(link)
        before = np.linalg.eigvalsh(tensor)
        new_mass = mass
        if problem.kind == "massless moving link":
            new_mass = max(mass, REPAIR_MASS)
            sphere = 0.4 * new_mass * 0.01**2
            new_tensor = tensor + sphere * np.eye(3)
        else:
            moments, axes = np.linalg.eigh(tensor)
            new_tensor = axes @ np.diag(_repaired_moments(moments)) @ axes.T
            new_tensor = 0.5 * (new_tensor + new_tensor.T)
        _write_tensor(link, new_mass, new_tensor)
        repairs.append(
            InertiaRepair(
                problem.link,
                problem.kind,
                float(mass),
                float(new_mass),
                tuple(float(x) for x in before),  # type: ignore[arg-type]
                tuple(float(x) for x in np.linalg.eigvalsh(new_tensor)),  # type: ignore[arg-type]
            )
        )
    text = ET.tostring(root, encoding="unicode")
    left = inertia_problems(text)
    if left:  # e.g. a massless link whose repair exposed another one
        raise ModelError(f"hidyn could not repair the URDF inertias: {[str(p) for p in left]}")
    return text, repairs


__all__ = [
    "INERTIA_FIX_MODES",
    "REPAIR_MASS",
    "InertiaProblem",
    "InertiaRepair",
    "inertia_error_message",
    "inertia_problems",
    "repair_inertias",
]
