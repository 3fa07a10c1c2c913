"""Contact constraints: rigid contact (Eq. 2), CoP in the sole, friction pyramid, yaw friction,
normal force.

Wrench convention (see :mod:`hidyn.tasks.layout`): ``lambda_c = [f; m]`` at the origin of the
contact frame, world-aligned axes (LOCAL_WORLD_ALIGNED). The sole frame has its z axis along
the contact normal (pointing from the ground into the foot) and the rectangular sole of
``length`` (along local x) by ``width`` (along local y) centred on its origin. Constraints on
the sole rotate the wrench into the sole frame with ``R = oMf.rotation`` (``f_s = R^T f``,
``m_s = R^T m``), so they hold for tilted soles (balance board) too.

Contact tasks take ``contacts`` (names, None meaning every active contact of the layout);
contacts that are not active in the current layout produce no rows, so the same task objects
work across contact switches.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from hidyn.errors import ConfigurationError, InputShapeError
from hidyn.tasks import fused_rows as fused
from hidyn.tasks import kernels
from hidyn.tasks.base import Blocks, Task, active_contacts, check_gain, contact_columns

if TYPE_CHECKING:
    from hidyn.model.state import RobotState
    from hidyn.tasks.layout import VariableLayout

__all__ = ["CoPConstraint", "ContactConstraint", "FrictionPyramid", "MinimumNormalForce",
           "YawFriction"]


def _contacts_arg(owner: str, contacts: Sequence[str] | None) -> tuple[str, ...] | None:
    if contacts is None:
        return None
    if isinstance(contacts, str):
        return (contacts,)
    out = tuple(str(c) for c in contacts)
    if len(set(out)) != len(out):
        raise ConfigurationError(f"task {owner!r}: duplicate contacts in {out}")
    return out


def _positive(owner: str, param: str, value: float, *, strict: bool = False) -> float:
    x = float(value)
    if not np.isfinite(x) or x < 0 or (strict and x == 0):
        rel = "> 0" if strict else ">= 0"
        raise ConfigurationError(f"task {owner!r}: {param} must be finite and {rel}, got {value}")
    return x


def _sole_sizes(owner: str, sole_sizes: Mapping[str, tuple[float, float]]
                ) -> dict[str, tuple[float, float]]:
    """``{contact: (length, width)}`` [m] checked: pairs of finite positive numbers, not empty.

    Raises:
        InputShapeError: a size that is not a pair. ConfigurationError: a bad or no size.
    """
    sizes: dict[str, tuple[float, float]] = {}
    for contact, size in sole_sizes.items():
        arr = np.array(size, dtype=float)
        if arr.shape != (2,):
            raise InputShapeError(
                f"task {owner!r}: sole size of {contact!r} must be (length, width), got {size!r}"
            )
        if not np.isfinite(arr).all() or (arr <= 0).any():
            raise ConfigurationError(
                f"task {owner!r}: sole size of {contact!r} must be finite and > 0 [m], got {size!r}"
            )
        sizes[str(contact)] = (float(arr[0]), float(arr[1]))
    if not sizes:
        raise ConfigurationError(f"task {owner!r}: sole_sizes is empty")
    return sizes


class ContactConstraint(Task):
    """Rigid contact, Eq. 2: ``J_c qdd + J̇_c v = a_c`` (6 equalities per active contact).

    With the default zero gains ``a_c = 0`` (the contact frame does not accelerate). Optional
    Baumgarte-style stabilisation: ``a_c = -D V_c + K e_c``, with ``V_c`` the LWA frame
    velocity and ``e_c = [p_anchor - p; log3(R_anchor R^T)]`` the drift from the anchor
    placement (captured when the contact is first seen active, or set by :meth:`set_anchor`).

    Args:
        contacts: contact names (None: every active contact).
        damping: ``D`` [1/s], scalar or 6-vector, >= 0.
        stiffness: ``K`` [1/s²], scalar or 6-vector, >= 0.
        name: task name. weight: row weight.
    """

    def __init__(
        self,
        contacts: Sequence[str] | None = None,
        damping: float | ArrayLike = 0.0,
        stiffness: float | ArrayLike = 0.0,
        name: str = "contact_constraint",
        weight: float | ArrayLike = 1.0,
    ) -> None:
        super().__init__(name, weight)
        self._contacts = _contacts_arg(name, contacts)
        self.damping = damping  # type: ignore[assignment]
        self.stiffness = stiffness  # type: ignore[assignment]
        self._anchors: dict[str, pin.SE3] = {}

    @property
    def damping(self) -> NDArray[np.float64]:
        """Velocity gain ``D`` [1/s], ``(6,)``."""
        return self._D

    @damping.setter
    def damping(self, value: float | ArrayLike) -> None:
        self._D = check_gain(self.name, "damping", value, 6)
        self._structure_changed()  # a stack's compiled plan holds the array

    @property
    def stiffness(self) -> NDArray[np.float64]:
        """Position gain ``K`` [1/s²], ``(6,)``."""
        return self._K

    @stiffness.setter
    def stiffness(self, value: float | ArrayLike) -> None:
        K = check_gain(self.name, "stiffness", value, 6).copy()
        K.flags.writeable = False  # set through this property only: the tick reads _anchored
        self._K = K
        self._anchored = bool(K.any())
        self._structure_changed()  # anchored rows are written in Python, the others compiled

    def set_anchor(self, contact: str, oMf: pin.SE3) -> None:
        """Placement the contact frame is pulled back to by the stiffness term."""
        self._anchors[contact] = pin.SE3(oMf)

    def clear_anchor(self, contact: str | None = None) -> None:
        """Forget one (or every) anchor; it is captured again at the next compute."""
        if contact is None:
            self._anchors.clear()
        else:
            self._anchors.pop(contact, None)

    def compute_blocks(self, state: RobotState, layout: VariableLayout) -> Blocks:
        contacts = active_contacts(self._contacts, layout)
        m = 6 * len(contacts)
        C = np.empty((m, state.nv))
        c = np.empty(m)
        use_k = bool(self._K.any())
        for i, name in enumerate(contacts):
            rows = slice(6 * i, 6 * i + 6)
            C[rows] = state.frame_jacobian(name)
            c[rows] = state.frame_drift(name) + self._D * state.frame_velocity(name)
            if use_k:
                oMf = state.frame_placement(name)
                anchor = self._anchors.setdefault(name, pin.SE3(oMf))
                err = np.concatenate(
                    [
                        anchor.translation - oMf.translation,
                        pin.log3(anchor.rotation @ oMf.rotation.T),
                    ]
                )
                c[rows] -= self._K * err
        return Blocks("equality", c=c, qdd=C)

    def row_counts(self, state: RobotState, layout: VariableLayout) -> tuple[int, int]:
        return 6 * len(active_contacts(self._contacts, layout)), 0

    def prepare_rows(self, state, layout, B, b, A, a):
        return contact_columns(state, active_contacts(self._contacts, layout), layout)[0]

    def write_rows(self, state, layout, B, b, A, a, prepared=None) -> None:
        if self._anchored:  # the anchored variant: rare, through the blocks
            Task.write_rows(self, state, layout, B, b, A, a)
            return
        J, drift, vel, _W = state.stacked
        kernels.contact_rows(J, drift, vel, prepared, self._D, B, b)

    def fused_rows(self, state, layout, B, b, A, a, prepared):
        if self._anchored or type(self).write_rows is not ContactConstraint.write_rows:
            return None
        J, drift, vel, _W = state.stacked
        return fused.CONTACT, (J, drift, vel, prepared, self._D, B, b), ()


class _LocalWrenchRows(Task):
    """``ROWS`` inequalities per contact of :meth:`row_contacts`, linear in its sole-frame
    wrench (:meth:`sole_rows` at ``R = I``, constants zero), rotated to the LWA wrench by the
    compiled kernel each tick."""

    ROWS = 0

    def row_contacts(self, layout: VariableLayout) -> Sequence[str]:
        """The active contacts that get rows, in the layout's order."""
        raise NotImplementedError

    def sole_rows(self, contact: str, R: NDArray[np.float64]) -> NDArray[np.float64]:
        """The ``(ROWS, 6)`` rows on the LWA wrench of ``contact`` for a sole rotation ``R``."""
        raise NotImplementedError

    def compute_blocks(self, state: RobotState, layout: VariableLayout) -> Blocks:
        contacts = self.row_contacts(layout)
        lam = {c: self.sole_rows(c, state.frame_placement(c).rotation) for c in contacts}
        return Blocks("inequality", c=np.zeros(self.ROWS * len(contacts)),
                      lam=_stack_per_contact(lam))

    def row_counts(self, state: RobotState, layout: VariableLayout) -> tuple[int, int]:
        return 0, self.ROWS * len(self.row_contacts(layout))

    def prepare_rows(self, state, layout, B, b, A, a):
        # per contact its rows on the sole-frame wrench, rotated by blockdiag(R^T, R^T) per tick
        contacts = self.row_contacts(layout)
        local = np.array([self.sole_rows(c, np.eye(3)) for c in contacts])
        return (local.reshape(-1, self.ROWS, 6), *contact_columns(state, contacts, layout))

    def write_rows(self, state, layout, B, b, A, a, prepared=None) -> None:
        local, frames, cols = prepared
        kernels.sole_rows(local, state.stacked[3], frames, cols, A)

    def fused_rows(self, state, layout, B, b, A, a, prepared):
        return _fused_sole_rows(self, _LocalWrenchRows, state, A, prepared)


class _SoleRows(_LocalWrenchRows):
    """Rows for each active contact of ``sole_sizes`` (``{contact: (length, width)}`` [m])."""

    def __init__(self, name: str, weight: float | ArrayLike,
                 sole_sizes: Mapping[str, tuple[float, float]]) -> None:
        super().__init__(name, weight)
        self._sizes = _sole_sizes(name, sole_sizes)

    @property
    def sole_sizes(self) -> dict[str, tuple[float, float]]:
        """``{contact: (length, width)}`` [m]."""
        return dict(self._sizes)

    def row_contacts(self, layout: VariableLayout) -> Sequence[str]:
        return [c for c in layout.active_contacts if c in self._sizes]


class CoPConstraint(_SoleRows):
    """Centre of pressure inside the rectangular sole (4 inequalities per active contact).

    With the sole-frame wrench ``f_s = R^T f``, ``m_s = R^T m`` the CoP on the sole plane is
    ``p_x = -m_{s,y} / f_{s,z}``, ``p_y = m_{s,x} / f_{s,z}``; with ``X = length/2 - margin``
    and ``Y = width/2 - margin`` the rows (linear in the wrench, valid for ``f_{s,z} >= 0``)::

        -m_y - X f_z <= 0,   m_y - X f_z <= 0,   m_x - Y f_z <= 0,   -m_x - Y f_z <= 0

    Args:
        sole_sizes: ``{contact: (length, width)}`` [m]; active contacts not listed get no row.
        margin: safety margin [m] from every edge, ``0 <= margin < min(length, width) / 2``.
        name: task name. weight: row weight.
    """

    ROWS = 4

    def __init__(
        self,
        sole_sizes: Mapping[str, tuple[float, float]],
        margin: float = 0.0,
        name: str = "cop_constraint",
        weight: float | ArrayLike = 1.0,
    ) -> None:
        super().__init__(name, weight, sole_sizes)
        self.margin = margin

    @property
    def margin(self) -> float:
        """Safety margin from the sole edges [m]."""
        return self._margin

    @margin.setter
    def margin(self, value: float) -> None:
        margin = _positive(self.name, "margin", value)
        smallest = min(min(s) for s in self._sizes.values())
        if margin >= smallest / 2:
            raise ConfigurationError(
                f"task {self.name!r}: margin {margin} [m] must be < half the smallest sole "
                f"dimension ({smallest / 2} m)"
            )
        self._margin = margin
        self._structure_changed("margin", margin)

    def sole_rows(self, contact: str, R: NDArray[np.float64]) -> NDArray[np.float64]:
        """The ``(4, 6)`` rows on the LWA wrench of ``contact`` for a sole rotation ``R``."""
        length, width = self._sizes[contact]
        X = length / 2 - self._margin
        Y = width / 2 - self._margin
        # rows on the sole-frame wrench [f_s; m_s], then rotated: f_s = R^T f, m_s = R^T m
        local = np.array([[0.0, 0.0, -X, 0.0, -1.0, 0.0],
                          [0.0, 0.0, -X, 0.0, 1.0, 0.0],
                          [0.0, 0.0, -Y, 1.0, 0.0, 0.0],
                          [0.0, 0.0, -Y, -1.0, 0.0, 0.0]])
        Rt = R.T
        return np.hstack((local[:, :3] @ Rt, local[:, 3:] @ Rt))



def _fused_sole_rows(task, owner, state, A, prepared):
    """The sole-row kernel's fused form, unless a subclass of ``owner`` has its own writer."""
    if type(task).write_rows is not owner.write_rows:
        return None
    local, frames, cols = prepared
    return fused.SOLE, (local, state.stacked[3], frames, cols, A), ()


def _stack_per_contact(blocks: dict[str, NDArray[np.float64]]) -> dict[str, NDArray[np.float64]]:
    """Place each contact's rows in its own row range (block-diagonal over contacts)."""
    m = sum(b.shape[0] for b in blocks.values())
    out: dict[str, NDArray[np.float64]] = {}
    r = 0
    for c, b in blocks.items():
        full = np.zeros((m, 6))
        full[r : r + b.shape[0]] = b
        out[c] = full
        r += b.shape[0]
    return out


class FrictionPyramid(_LocalWrenchRows):
    """Ground reaction force inside the linearised friction cone (4 inequalities per contact).

    With ``f_s = R^T f`` in the sole frame: ``±f_{s,x} - mu f_{s,z} <= 0`` and
    ``±f_{s,y} - mu f_{s,z} <= 0``. This pyramid circumscribes the cone of coefficient ``mu``;
    pass ``mu / sqrt(2)`` for an inscribed one.

    Args:
        mu: friction coefficient (> 0).
        contacts: contact names (None: every active contact).
        name: task name. weight: row weight.
    """

    ROWS = 4

    def __init__(
        self,
        mu: float = 0.6,
        contacts: Sequence[str] | None = None,
        name: str = "friction_pyramid",
        weight: float | ArrayLike = 1.0,
    ) -> None:
        super().__init__(name, weight)
        self._contacts = _contacts_arg(name, contacts)
        self.mu = mu

    @property
    def mu(self) -> float:
        """Friction coefficient."""
        return self._mu

    @mu.setter
    def mu(self, value: float) -> None:
        self._mu = _positive(self.name, "mu", value, strict=True)
        self._structure_changed()

    def pyramid_rows(self, R: NDArray[np.float64]) -> NDArray[np.float64]:
        """The ``(4, 6)`` rows on an LWA wrench for a sole rotation ``R``."""
        mu = self._mu
        local = np.array([[1.0, 0.0, -mu], [-1.0, 0.0, -mu], [0.0, 1.0, -mu], [0.0, -1.0, -mu]])
        rows = np.zeros((4, 6))
        rows[:, :3] = local @ R.T  # on f, with f_s = R^T f
        return rows

    def row_contacts(self, layout: VariableLayout) -> Sequence[str]:
        return active_contacts(self._contacts, layout)

    def sole_rows(self, contact: str, R: NDArray[np.float64]) -> NDArray[np.float64]:
        return self.pyramid_rows(R)


class YawFriction(_SoleRows):
    """Yaw moment a rectangular sole can hold by friction (8 inequalities per active contact).

    The yaw rows of the contact wrench cone of a rectangular sole with friction at its
    corners (Caron, Pham and Nakamura, "Stability of surface contacts for humanoid robots",
    ICRA 2015, Eq. 22): with the sole-frame wrench ``[f_s; m_s]``, ``X = length/2``,
    ``Y = width/2`` and ``mu`` the corners' friction coefficient,
    ``m_z`` lies within::

        -mu (X + Y) f_z + |Y f_x - mu m_x| + |X f_y - mu m_y|
        <= m_z <=
         mu (X + Y) f_z - |Y f_x + mu m_x| - |X f_y + mu m_y|

    each bound written as four rows (the signs of the two absolute values). A sole whose
    pressure sits on an edge or a corner, or which carries a large tangential force, holds
    little yaw moment: without these rows the plan asks for moments the foot answers by
    turning on its loaded corner.

    Args:
        sole_sizes: ``{contact: (length, width)}`` [m]; active contacts not listed get no row.
        mu: friction coefficient of the corners (> 0).
        name: task name. weight: row weight.
    """

    ROWS = 8

    def __init__(
        self,
        sole_sizes: Mapping[str, tuple[float, float]],
        mu: float = 0.6,
        name: str = "yaw_friction",
        weight: float | ArrayLike = 1.0,
    ) -> None:
        super().__init__(name, weight, sole_sizes)
        self.mu = mu

    @property
    def mu(self) -> float:
        """Friction coefficient of the sole's corners."""
        return self._mu

    @mu.setter
    def mu(self, value: float) -> None:
        self._mu = _positive(self.name, "mu", value, strict=True)
        self._structure_changed()

    def sole_rows(self, contact: str, R: NDArray[np.float64]) -> NDArray[np.float64]:
        """The ``(8, 6)`` rows on the LWA wrench of ``contact`` for a sole rotation ``R``."""
        length, width = self._sizes[contact]
        X, Y, mu = length / 2, width / 2, self._mu
        local = np.zeros((8, 6))
        k = 0
        for upper in (1.0, -1.0):  # m_z <= max, then -m_z <= -min
            for s1 in (1.0, -1.0):
                for s2 in (1.0, -1.0):
                    # upper * m_z + s1 (Y f_x + upper mu m_x) + s2 (X f_y + upper mu m_y)
                    #   - mu (X + Y) f_z <= 0
                    local[k] = (s1 * Y, s2 * X, -mu * (X + Y),
                                upper * s1 * mu, upper * s2 * mu, upper)
                    k += 1
        Rt = R.T
        return np.hstack((local[:, :3] @ Rt, local[:, 3:] @ Rt))



class MinimumNormalForce(Task):
    """Normal force at least ``f_min``: ``f_min - f_{s,z} <= 0`` (1 inequality per contact).

    Note: a positive ``f_min`` conflicts with unloading a contact to zero force
    (:meth:`hidyn.tasks.forces.ForceRegularizer.unload`) or capping it
    (:class:`hidyn.tasks.forces.NormalForceBound`) if placed at the same or a higher priority: :meth:`exempt`
    the contact for that time (its row becomes ``-f_{s,z} <= 0``; the row count stays).

    Args:
        f_min: minimum normal force [N], >= 0.
        contacts: contact names (None: every active contact).
        name: task name. weight: row weight.
        min_contacts: the minimum applies only while at least this many of the contacts are
            active (2: in double support only; with fewer every row is ``-f_{s,z} <= 0``).
    """

    def __init__(
        self,
        f_min: float = 0.0,
        contacts: Sequence[str] | None = None,
        name: str = "minimum_normal_force",
        weight: float | ArrayLike = 1.0,
        min_contacts: int = 1,
    ) -> None:
        super().__init__(name, weight)
        self._contacts = _contacts_arg(name, contacts)
        self.f_min = f_min
        if isinstance(min_contacts, bool) or not isinstance(min_contacts, int) \
                or min_contacts < 1:
            raise ConfigurationError(f"task {name!r}: min_contacts must be an int >= 1, got "
                                     f"{min_contacts!r}")
        self.min_contacts = min_contacts
        self._exempt: set[str] = set()

    def exempt(self, contact: str, exempt: bool = True) -> None:
        """Take ``contact`` out of the minimum (True) or put it back (False)."""
        if exempt:
            self._exempt.add(contact)
        else:
            self._exempt.discard(contact)

    @property
    def exempted(self) -> frozenset[str]:
        """Contacts the minimum does not apply to now."""
        return frozenset(self._exempt)

    @property
    def f_min(self) -> float:
        """Minimum normal force [N]."""
        return self._f_min

    @f_min.setter
    def f_min(self, value: float) -> None:
        self._f_min = _positive(self.name, "f_min", value)

    def compute_blocks(self, state: RobotState, layout: VariableLayout) -> Blocks:
        contacts = active_contacts(self._contacts, layout)
        lam = {}
        for c in contacts:
            row = np.zeros((1, 6))
            row[0, :3] = -state.frame_placement(c).rotation[:, 2]
            lam[c] = row
        return Blocks("inequality", c=self._constants(contacts), lam=_stack_per_contact(lam))

    def _constants(self, contacts: Sequence[str]) -> NDArray[np.float64]:
        """The rows' constants: ``f_min`` per contact, 0 where exempt or too few contacts."""
        f_min = self._f_min if len(contacts) >= self.min_contacts else 0.0
        return np.array([0.0 if name in self._exempt else f_min for name in contacts])

    def row_counts(self, state: RobotState, layout: VariableLayout) -> tuple[int, int]:
        return 0, len(active_contacts(self._contacts, layout))

    def prepare_rows(self, state, layout, B, b, A, a):
        contacts = active_contacts(self._contacts, layout)
        local = np.zeros((len(contacts), 1, 6))
        local[:, 0, 2] = -1.0  # -f_{s,z}, rotated to the LWA wrench by the kernel
        return (local, *contact_columns(state, contacts, layout), contacts)

    def write_rows(self, state, layout, B, b, A, a, prepared=None) -> None:
        local, frames, cols, _contacts = prepared
        kernels.sole_rows(local, state.stacked[3], frames, cols, A)
        self._write_constants(state, layout, B, b, A, a, prepared)

    def fused_rows(self, state, layout, B, b, A, a, prepared):
        if type(self).write_rows is not MinimumNormalForce.write_rows:
            return None
        local, frames, cols, _contacts = prepared
        return fused.SOLE, (local, state.stacked[3], frames, cols, A), (), self._write_constants

    def _write_constants(self, state, layout, B, b, A, a, prepared) -> None:
        """``f_min`` (or 0) per row: it changes with exemptions and ``f_min`` between ticks."""
        a[:] = self._constants(prepared[3])
