"""Contact-force regularisation and unloading (Tables II-IV, "regularizer on GRFs").

For every active contact the wrench is rotated into the sole frame (``f_s = R^T f``,
``m_s = R^T m``, ``R = oMf.rotation``) and the rows ask ``w ⊙ ([f_s; m_s] - target) = 0``.
By default the target is zero and the normal force is left free (component weights
``(1, 1, 0, 1, 1, 1)``), i.e. tangential forces and moments are minimised (Sect. IV-C);
components of zero weight produce no row.

:meth:`ForceRegularizer.unload` switches one contact to the unloading mode of the single-support
experiment (Sect. IV-D): its full wrench is driven to zero (6 rows, unit weights), so that
removing the contact afterwards does not make the torques jump.

:class:`NormalForceBound` caps the normal force of chosen contacts with a hard inequality
(``f_{s,z} <= f_max``); placed with the contact constraints (CoPs, friction), a cap ramped to
zero before a contact is removed leaves that contact with no wrench at all at the switch
(the CoP and friction rows scale with the normal force), whatever the tasks below want.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hidyn.errors import ConfigurationError
from hidyn.tasks import fused_rows as fused
from hidyn.tasks import kernels
from hidyn.tasks.base import (
    CONSTANT_ROWS,
    Blocks,
    Task,
    active_contacts,
    check_gain,
    check_vector,
    contact_columns,
)

if TYPE_CHECKING:
    from hidyn.model.state import RobotState
    from hidyn.tasks.layout import VariableLayout

__all__ = ["ForceRegularizer", "InternalForceRegularizer", "NormalForceBound"]


class ForceRegularizer(Task):
    """Regularise (or unload) the contact wrenches, rows on ``lambda`` only.

    Args:
        contacts: contact names (None: every active contact).
        component_weights: weights of ``[f_x, f_y, f_z, m_x, m_y, m_z]`` in the sole frame,
            >= 0 (default ``(1, 1, 0, 1, 1, 1)``: normal force free).
        name: task name. weight: overall row weight.
    """

    def __init__(
        self,
        contacts: Sequence[str] | None = None,
        component_weights: ArrayLike = (1.0, 1.0, 0.0, 1.0, 1.0, 1.0),
        name: str = "force_regularizer",
        weight: float | ArrayLike = 1.0,
    ) -> None:
        super().__init__(name, weight)
        self._contacts = None if contacts is None else tuple(contacts)
        self.component_weights = component_weights  # type: ignore[assignment]
        self._targets: dict[str, NDArray[np.float64]] = {}
        self._unloading: set[str] = set()
        self._structure_changed("unloading", ())
        self._scales: dict[str, NDArray[np.float64]] = {}

    @property
    def component_weights(self) -> NDArray[np.float64]:
        """Weights of the sole-frame wrench components, ``(6,)``."""
        return self._w

    @component_weights.setter
    def component_weights(self, value: ArrayLike) -> None:
        self._w = check_gain(self.name, "component_weights", value, 6)
        self._keep = np.flatnonzero(self._w > 0)  # the components with rows, in order
        self._structure_changed()

    def set_target(self, contact: str, wrench_sole: ArrayLike | None) -> None:
        """Target wrench ``[f_s; m_s]`` [N, N·m] in the sole frame (None: back to zero)."""
        if wrench_sole is None:
            self._targets.pop(contact, None)
        else:
            self._targets[contact] = check_vector(
                self.name, f"target of {contact!r}", wrench_sole, 6
            )

    def set_scale(self, contact: str, factors: ArrayLike | None, checked: bool = False) -> None:
        """Multiply the component weights of ``contact``'s rows (and its target's) by
        ``factors`` (6,), > 0, from the next time its rows are written (a task earlier in the
        same level may set them within the tick), without re-planning the stack (None: back
        to 1). Not applied while the contact is unloaded, nor by an
        :class:`InternalForceRegularizer` that follows this one. ``checked``: ``factors`` is a
        float array of 6 finite values > 0 (a caller that computes them every tick)."""
        if factors is None:
            self._scales.pop(contact, None)
            return
        current = self._scales.get(contact)
        if checked:
            if current is None:
                self._scales[contact] = np.array(factors, dtype=float)
            else:
                np.copyto(current, factors)
            return
        values = [float(x) for x in np.ravel(factors)]
        if len(values) != 6 or not all(0.0 < x < math.inf for x in values):
            raise ConfigurationError(f"task {self.name!r}: scale of {contact!r} must be 6 "
                                     f"finite values > 0, got {factors!r}")
        if current is None:
            self._scales[contact] = np.array(values)
        else:
            current[:] = values

    def _scaled_weights(self, contact: str) -> NDArray[np.float64]:
        w = self._weights_of(contact)
        scale = None if contact in self._unloading else self._scales.get(contact)
        return w if scale is None else w * scale

    def unload(self, contact: str) -> None:
        """Drive the full wrench of ``contact`` to zero (unloading phase, Sect. IV-D)."""
        if self._contacts is not None and contact not in self._contacts:
            raise ConfigurationError(
                f"task {self.name!r}: cannot unload {contact!r}, it is not one of "
                f"{list(self._contacts)}"
            )
        if contact not in self._unloading:
            self._unloading.add(contact)
            self._structure_changed("unloading", tuple(sorted(self._unloading)))

    def release(self, contact: str) -> None:
        """Return ``contact`` from unloading to plain regularisation."""
        if contact in self._unloading:
            self._unloading.discard(contact)
            self._structure_changed("unloading", tuple(sorted(self._unloading)))

    @property
    def unloading(self) -> frozenset[str]:
        """Contacts being unloaded."""
        return frozenset(self._unloading)

    def compute_blocks(self, state: RobotState, layout: VariableLayout) -> Blocks:
        contacts = active_contacts(self._contacts, layout)
        per_contact: list[tuple[str, NDArray[np.float64], NDArray[np.float64]]] = []
        m = 0
        for c in contacts:
            if c in self._unloading:
                w = np.ones(6)
                target = np.zeros(6)
            else:
                w = self._scaled_weights(c)
                target = self._targets.get(c, np.zeros(6))
            keep = w > 0
            R = state.frame_placement(c).rotation
            rot = np.zeros((6, 6))  # [f_s; m_s] = rot @ lambda
            rot[:3, :3] = R.T
            rot[3:, 3:] = R.T
            rows = (w[:, None] * rot)[keep]
            per_contact.append((c, rows, -(w * target)[keep]))
            m += rows.shape[0]
        lam: dict[str, NDArray[np.float64]] = {}
        cvec = np.zeros(m)
        r = 0
        for c, rows, const in per_contact:
            block = np.zeros((m, 6))
            block[r : r + rows.shape[0]] = rows
            cvec[r : r + rows.shape[0]] = const
            lam[c] = block
            r += rows.shape[0]
        return Blocks("equality", c=cvec, lam=lam)

    def _weights_of(self, contact: str) -> NDArray[np.float64]:
        return np.ones(6) if contact in self._unloading else self._w

    def row_counts(self, state: RobotState, layout: VariableLayout) -> tuple[int, int]:
        contacts = active_contacts(self._contacts, layout)
        return int(sum(np.count_nonzero(self._weights_of(c)) for c in contacts)), 0

    def prepare_rows(self, state, layout, B, b, A, a):
        # per contact: the components kept, scaled by their weights, and the row range
        contacts = active_contacts(self._contacts, layout)
        select = np.zeros((len(contacts), 6, 6))
        counts = np.zeros(len(contacts), dtype=np.int64)
        ranges = []
        r = 0
        for k, c in enumerate(contacts):
            w = self._weights_of(c)
            rows = np.diag(w)[w > 0]
            select[k, : rows.shape[0]] = rows
            counts[k] = rows.shape[0]
            ranges.append((c, slice(r, r + rows.shape[0])))
            r += rows.shape[0]
        # then: whether b may hold a target's rows (b is zero from the plan's start), the
        # unscaled selection and whether it may hold scaled rows (set_scale)
        return (select, counts, *contact_columns(state, contacts, layout), ranges, [False],
                select.copy(), [False])

    def write_rows(self, state, layout, B, b, A, a, prepared=None) -> None:
        select, counts, frames, cols = prepared[:4]
        self._write_scaled(state, layout, B, b, A, a, prepared)
        kernels.selected_rotated_rows(select, counts, state.stacked[3], frames, cols, B)

    def fused_rows(self, state, layout, B, b, A, a, prepared):
        if type(self).write_rows is not ForceRegularizer.write_rows:
            return None
        select, counts, frames, cols = prepared[:4]
        return (fused.SELECTED_ROTATED, (select, counts, state.stacked[3], frames, cols, B), (),
                self._write_scaled)

    def _write_scaled(self, state, layout, B, b, A, a, prepared) -> None:
        """Before the rows: the per-contact scales in the selection (set_scale), then the
        target rows of b."""
        select, counts, ranges, base, scaled = prepared[0], prepared[1], prepared[4], \
            prepared[6], prepared[7]
        scales = self._scales
        if scales or scaled[0]:
            keep = self._keep
            for k, (c, _rows) in enumerate(ranges):
                scale = None if c in self._unloading else scales.get(c)
                n = int(counts[k])
                if scale is None:
                    select[k, :n] = base[k, :n]
                else:
                    kernels.scale_selection(base, k, n, scale, keep, select)
            scaled[0] = bool(scales)
        self._write_targets(state, layout, B, b, A, a, prepared)

    def _write_targets(self, state, layout, B, b, A, a, prepared) -> None:
        """The target rows of b: ``-w * target`` per contact with a target, else 0."""
        ranges, written = prepared[4], prepared[5]
        targets = self._targets
        if not targets and not written[0]:
            return  # no target now nor at the last tick: b is still zero
        for c, rows in ranges:
            target = None if (not targets or c in self._unloading) else targets.get(c)
            if target is None:
                b[rows] = 0.0
            else:
                w = self._scaled_weights(c)
                b[rows] = -(w * target)[self._keep]
        written[0] = bool(targets)


class InternalForceRegularizer(ForceRegularizer):
    """The GRF regulariser's choice of the internal forces, as rows that leave everything
    else free: ``U^T (R lambda - t) = 0``.

    With ``R lambda - t`` the rows of :class:`ForceRegularizer` (same component weights and
    targets), ``V`` an orthonormal basis of the internal forces (the wrenches of the active
    contacts with no net wrench about a common point: the kernel of the grasp map) and ``U``
    an orthonormal basis of the range of ``R V``, the rows are ``U^T (R lambda - t)``: the
    regulariser's optimality condition in the internal directions. For any net wrench they
    hold exactly for the internal force the regulariser would pick, so they cost nothing the
    other tasks of their level see; they only make the level's optimum unique in the internal
    forces. A level whose own rows see only ``qdd`` (a posture) but whose feasible set depends
    on the wrenches (torque limits by Eq. 14, CoP and friction rows carried from above)
    otherwise picks any vertex of the internal-force polytope for the least gain.

    ``6 (c - 1)`` rows for ``c`` active contacts (directions the regulariser does not see
    give zero rows); none with one contact.

    Args:
        contacts: as :class:`ForceRegularizer`.
        component_weights: as :class:`ForceRegularizer`.
        name: as :class:`ForceRegularizer`.
        weight: as :class:`ForceRegularizer`.
        follow: the stack's :class:`ForceRegularizer` whose choice these rows give: its
            contacts, component weights, targets and unloaded contacts are used (and
            ``set_target``/``unload``/``release`` here act on it), so the two cannot disagree;
            ``contacts`` and ``component_weights`` are then ignored. None: its own.
    """

    def __init__(
        self,
        contacts: Sequence[str] | None = None,
        component_weights: ArrayLike = (1.0, 1.0, 0.0, 1.0, 1.0, 1.0),
        name: str = "internal_force_regularizer",
        weight: float | ArrayLike = 1.0,
        follow: ForceRegularizer | None = None,
    ) -> None:
        if follow is not None and not isinstance(follow, ForceRegularizer):
            raise ConfigurationError(f"task {name!r}: follow must be a ForceRegularizer, got "
                                     f"{type(follow).__name__}")
        self._source = follow
        super().__init__(contacts, component_weights, name, weight)
        if follow is not None:  # the same target and unloading stores, read through
            self._contacts = follow._contacts
            self._targets = follow._targets
            self._unloading = follow._unloading

    def structure_key(self) -> tuple:
        """This task's key and the followed regulariser's (whose unloading it shares)."""
        own = super().structure_key()
        return own if self._source is None else (own, self._source.structure_key())

    @property
    def component_weights(self) -> NDArray[np.float64]:
        """Weights of the sole-frame wrench components (the followed regulariser's)."""
        return self._w if self._source is None else self._source.component_weights

    @component_weights.setter
    def component_weights(self, value: ArrayLike) -> None:
        ForceRegularizer.component_weights.fset(self, value)  # type: ignore[attr-defined]

    def _weights_of(self, contact: str) -> NDArray[np.float64]:
        return (ForceRegularizer._weights_of(self, contact) if self._source is None
                else self._source._weights_of(contact))

    def set_target(self, contact: str, wrench_sole: ArrayLike | None) -> None:
        owner = self if self._source is None else self._source
        ForceRegularizer.set_target(owner, contact, wrench_sole)

    def unload(self, contact: str) -> None:
        ForceRegularizer.unload(self if self._source is None else self._source, contact)

    def release(self, contact: str) -> None:
        ForceRegularizer.release(self if self._source is None else self._source, contact)

    def row_counts(self, state: RobotState, layout: VariableLayout) -> tuple[int, int]:
        return 6 * max(len(active_contacts(self._contacts, layout)) - 1, 0), 0

    def _rows(self, state: RobotState, contacts: Sequence[str]
              ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(U^T R, -U^T t)``: (6 (c - 1), 6 c) and (6 (c - 1),), the wrench columns of the
        contacts in order (:func:`hidyn.tasks.kernels.internal_force_rows`)."""
        k = len(contacts)
        weights, targets = self._per_contact(contacts)
        frames = np.array([state.contact_index(c) for c in contacts], dtype=np.int64)
        points = np.array([state.frame_translation(c) for c in contacts])
        rows, const = np.zeros((6 * (k - 1), 6 * k)), np.zeros(6 * (k - 1))
        kernels.internal_force_rows(weights, targets, state.stacked[3], frames, points,
                                    6 * np.arange(k, dtype=np.int64), rows, const)
        return rows, const

    def _per_contact(self, contacts: Sequence[str]
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Component weights and targets, ``(c, 6)`` each."""
        weights = np.array([self._weights_of(c) for c in contacts])
        targets = np.array([np.zeros(6) if c in self._unloading
                            else self._targets.get(c, np.zeros(6)) for c in contacts])
        return weights, targets

    def compute_blocks(self, state: RobotState, layout: VariableLayout) -> Blocks:
        contacts = active_contacts(self._contacts, layout)
        if len(contacts) < 2:
            return Blocks("equality", c=np.zeros(0), lam={c: np.zeros((0, 6)) for c in contacts})
        rows, const = self._rows(state, contacts)
        lam = {c: rows[:, 6 * j:6 * j + 6].copy() for j, c in enumerate(contacts)}
        return Blocks("equality", c=const, lam=lam)

    def prepare_rows(self, state, layout, B, b, A, a):
        contacts = active_contacts(self._contacts, layout)
        frames, cols = contact_columns(state, contacts, layout)
        # the weights change only with the structure (unload, release, component weights)
        weights, targets = self._per_contact(contacts)
        points = np.zeros((len(contacts), 3))
        views = tuple(state.frame_translation(c) for c in contacts)  # live, read-only
        return contacts, frames, cols, weights, targets, points, views, [bool(self._targets)]

    def write_rows(self, state, layout, B, b, A, a, prepared=None) -> None:
        contacts, frames, cols, weights, targets, points, views, _had_targets = prepared
        if len(contacts) < 2:
            return
        self._refresh_targets(state, layout, B, b, A, a, prepared)
        for j, view in enumerate(views):
            points[j] = view
        kernels.internal_force_rows(weights, targets, state.stacked[3], frames, points, cols,
                                    B, b)

    def fused_rows(self, state, layout, B, b, A, a, prepared):
        contacts, frames, cols, weights, targets, points, views, _had_targets = prepared
        if type(self).write_rows is not InternalForceRegularizer.write_rows:
            return None
        if len(contacts) < 2:
            return CONSTANT_ROWS
        if not all(fused.FusedRows.takes((view,)) for view in views):
            return None
        addresses = np.array([view.ctypes.data for view in views], dtype=np.int64)
        # the plan keeps `views` alive through `prepared`; the kernel reads the live points
        return (fused.INTERNAL_FORCE,
                (weights, targets, state.stacked[3], frames, addresses, points, cols, B, b), (),
                self._refresh_targets)

    def _refresh_targets(self, state, layout, B, b, A, a, prepared) -> None:
        """The per-contact targets, re-read while a target is set (and once after)."""
        contacts, _f, _c, _w, targets, _p, _v, had_targets = prepared
        if self._targets or had_targets[0]:  # targets may change between ticks
            targets[:] = self._per_contact(contacts)[1]
            had_targets[0] = bool(self._targets)


class NormalForceBound(Task):
    """Upper bounds on the normal force of chosen contacts: ``f_{s,z} - f_max <= 0``.

    One inequality per active contact that has a bound (``f_{s,z} = n^T f``, ``n`` the sole
    normal in the world). With the friction pyramid and the CoP rows at the same priority, a
    bound of 0 removes the whole wrench of that contact; ramping the bound down over an
    unloading phase makes the removal of the contact continuous (Sect. IV-D).

    Args:
        name: task name. weight: row weight.
    """

    def __init__(self, name: str = "normal_force_bound", weight: float | ArrayLike = 1.0) -> None:
        super().__init__(name, weight)
        self._bounds: dict[str, float] = {}
        self._structure_changed("bounded", ())

    @property
    def bounds(self) -> dict[str, float]:
        """``{contact: f_max [N]}`` of the bounded contacts."""
        return dict(self._bounds)

    def set_bound(self, contact: str, f_max: float | None) -> None:
        """Cap the normal force of ``contact`` at ``f_max`` [N] (>= 0); None removes the cap.

        Raises:
            ConfigurationError: a negative or non-finite bound.
        """
        if f_max is None:
            if contact in self._bounds:
                del self._bounds[contact]
                self._structure_changed("bounded", tuple(self._bounds))  # rows in this order
            return
        value = float(f_max)
        if not np.isfinite(value) or value < 0.0:
            raise ConfigurationError(
                f"task {self.name!r}: the normal-force bound of {contact!r} must be a finite "
                f"number >= 0 [N], got {f_max!r}")
        added = contact not in self._bounds
        self._bounds[contact] = value
        if added:
            self._structure_changed("bounded", tuple(self._bounds))

    def _active(self, layout: VariableLayout) -> list[str]:
        return [c for c in self._bounds if layout.is_active(c)]

    def compute_blocks(self, state: RobotState, layout: VariableLayout) -> Blocks:
        contacts = self._active(layout)
        lam: dict[str, NDArray[np.float64]] = {}
        for r, c in enumerate(contacts):
            block = np.zeros((len(contacts), 6))
            block[r, :3] = state.frame_placement(c).rotation[:, 2]
            lam[c] = block
        c_vec = -np.array([self._bounds[c] for c in contacts], dtype=float)
        return Blocks("inequality", c=c_vec, lam=lam)

    def row_counts(self, state: RobotState, layout: VariableLayout) -> tuple[int, int]:
        return 0, len(self._active(layout))

    def prepare_rows(self, state, layout, B, b, A, a):
        return [(c, layout.contact_slice(c).start) for c in self._active(layout)]

    def write_rows(self, state, layout, B, b, A, a, prepared=None) -> None:
        bounds = self._bounds
        for r, (c, col) in enumerate(prepared):
            A[r, col:col + 3] = state.frame_placement(c).rotation[:, 2]
            a[r] = -bounds.get(c, 0.0)
