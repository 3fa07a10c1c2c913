"""The contact surface type: a rectangular sole of a robot (:attr:`Robot.contacts`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ContactSurface:
    """A rectangular sole.

    Attributes:
        name: Contact name, ``"left_foot"`` or ``"right_foot"``.
        frame: Pinocchio operational frame at the sole centre, on the sole plane, z = sole normal.
        length: Sole extent along the frame's x [m].
        width: Sole extent along the frame's y [m].
        toe_joint_from_tip: Distance of a passive toe joint from the front tip [m] (0.10 for
            the Sarcos), or None.
    """

    name: str
    frame: str
    length: float
    width: float
    toe_joint_from_tip: float | None = None

    def corners(self) -> np.ndarray:
        """The four sole corners in the sole frame [m], shape (4, 3), counter-clockwise."""
        hx, hy = 0.5 * self.length, 0.5 * self.width
        return np.array([[hx, hy, 0.0], [-hx, hy, 0.0], [-hx, -hy, 0.0], [hx, -hy, 0.0]])


__all__ = ["ContactSurface"]
