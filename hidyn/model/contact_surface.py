"""The contact surface type: a rectangular sole, the only geometry that touches the floor.

One type serves everywhere a sole is meant: :attr:`hidyn.model.robot.Robot.contacts`, the
parametric description's soles (:attr:`hidyn.model.description.RobotDescription.soles`), the
sole boxes the simulation adds to a URDF plant (:func:`hidyn.sim.urdf_to_mjcf.urdf_to_spec`) and
the sole outlines of the figures (:class:`hidyn.experiments.plots.RunData`).
"""

from __future__ import annotations

from dataclasses import KW_ONLY, dataclass

import numpy as np


@dataclass(frozen=True)
class ContactSurface:
    """A rectangular sole.

    The sole frame sits at the sole centre, on the sole plane, with z = outward sole normal (up
    when standing) and x forward.

    Attributes:
        name: Contact name, e.g. ``"left_foot"``.
        frame: Pinocchio operational frame (and, in a generated robot, the fixed sole link and
            MuJoCo site) at the sole centre; ``""`` where it is not known (a sole read back from
            a saved log).
        length: Sole extent along the frame's x [m].
        width: Sole extent along the frame's y [m].
        thickness: Height of the plant's contact box above the sole plane (inside the foot) [m].
        toe_joint_from_tip: Distance of a passive toe joint from the front tip [m] (0.10 for
            the Sarcos), or None.
        toe_stiffness: Toe hinge stiffness [N m/rad] (generated MJCF only, with
            ``toe_joint=True``).
        toe_damping: Toe hinge damping [N m s/rad] (generated MJCF only).
        toe_mass: Mass [kg] moved from the foot into the toe body when the toe is articulated.
    """

    name: str
    frame: str
    length: float
    width: float
    _: KW_ONLY
    thickness: float = 0.01
    toe_joint_from_tip: float | None = None
    toe_stiffness: float = 2000.0
    toe_damping: float = 5.0
    toe_mass: float = 0.05

    def corners(self) -> np.ndarray:
        """The four sole corners in the sole frame [m], shape (4, 3), counter-clockwise."""
        hx, hy = 0.5 * self.length, 0.5 * self.width
        return np.array([[hx, hy, 0.0], [-hx, hy, 0.0], [-hx, -hy, 0.0], [hx, -hy, 0.0]])


__all__ = ["ContactSurface"]
