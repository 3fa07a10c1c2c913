"""The decision vector ``y`` of the QP cascade and the conversion of task blocks into rows over it.

Two formulations (paper Sect. II-A and II-C):

* ``"full"``: ``y = [qdd (nv); lambda (6 per active contact); tau (na)]`` (Eqs. 3-4), the
  equations of motion must then be imposed as a task (Eq. 12 and Eq. 13);
* ``"reduced"``: ``y = [qdd (nv); lambda (6 per active contact)]``; every occurrence of
  ``tau`` is replaced by Eq. 14, ``tau = M_u qdd + h_u - J_{c,u}^T lambda``, so only the
  Newton-Euler rows (Eq. 13) remain as a dynamics constraint.

A contact wrench ``lambda_c = [f; m]`` [N, N·m] is applied at the origin of the contact frame
with world-aligned axes (Pinocchio's LOCAL_WORLD_ALIGNED), and enters Eq. 1 as
``M qdd + h = S^T tau + sum_c J_c^T lambda_c`` with ``J_c`` the LWA frame Jacobian.

Tasks are written once, as blocks ``C_qdd qdd + sum_c C_lam[c] lambda_c + C_tau tau + c``
(:class:`~hidyn.tasks.base.Blocks`); :meth:`VariableLayout.to_matrix` turns them into
``(C, c)`` over ``y`` for either formulation.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np
from numpy.typing import NDArray

from hidyn.errors import ConfigurationError, InputShapeError
from hidyn.tasks import kernels

if TYPE_CHECKING:
    from hidyn.model.state import RobotState

__all__ = ["Blocks", "Formulation", "RowKind", "VariableLayout"]

Formulation = Literal["reduced", "full"]
RowKind = Literal["equality", "inequality"]


@dataclass(slots=True)
class Blocks:
    """Rows written on the physical variables: ``C_qdd qdd + sum_c C_lam[c] lambda_c + C_tau tau + c``.

    Attributes:
        kind: ``"equality"`` (``... = 0``) or ``"inequality"`` (``... <= 0``).
        c: constant term, ``(m,)``.
        qdd: coefficient of ``qdd``, ``(m, nv)`` or None.
        lam: coefficients of the wrenches, ``{contact name: (m, 6)}`` or None.
        tau: coefficient of ``tau``, ``(m, na)`` or None.
    """

    kind: RowKind
    c: NDArray[np.float64]
    qdd: NDArray[np.float64] | None = None
    lam: dict[str, NDArray[np.float64]] | None = None
    tau: NDArray[np.float64] | None = None

    @property
    def m(self) -> int:
        """Number of rows."""
        return int(self.c.shape[0])

    @classmethod
    def empty(cls, kind: RowKind = "equality") -> Blocks:
        """No rows."""
        return cls(kind=kind, c=np.zeros(0))


class VariableLayout:
    """Where ``qdd``, each contact wrench and (full formulation) ``tau`` sit in ``y``.

    Args:
        nv: dimension of the generalised velocity (``6 + na``).
        active_contacts: names of the contacts whose wrench is a variable, in the order they
            appear in ``lambda``. May be empty (flight phase).
        formulation: ``"reduced"`` (default, Sect. II-C) or ``"full"``.

    Raises:
        ConfigurationError: unknown formulation, ``nv < 6`` or duplicate contact names.
    """

    def __init__(
        self,
        nv: int,
        active_contacts: Sequence[str],
        formulation: Formulation = "reduced",
    ) -> None:
        if formulation not in ("reduced", "full"):
            raise ConfigurationError(
                f"VariableLayout: formulation must be 'reduced' or 'full', got {formulation!r}"
            )
        if int(nv) < 6:
            raise ConfigurationError(f"VariableLayout: nv must be >= 6 (floating base), got {nv}")
        contacts = tuple(str(c) for c in active_contacts)
        if len(set(contacts)) != len(contacts):
            raise ConfigurationError(f"VariableLayout: duplicate contact names in {contacts}")
        self.formulation: Formulation = formulation
        self.nv: int = int(nv)
        self.na: int = self.nv - 6
        self.active_contacts: tuple[str, ...] = contacts
        self.n_contacts: int = len(contacts)
        self.n_lambda: int = 6 * self.n_contacts
        self.qdd: slice = slice(0, self.nv)
        self.lam: slice = slice(self.nv, self.nv + self.n_lambda)
        self._contact_slices = {
            c: slice(self.nv + 6 * i, self.nv + 6 * (i + 1)) for i, c in enumerate(contacts)
        }
        #: ``((contact, slice of its wrench in y), ...)`` in the order of ``active_contacts``
        self.contact_slices: tuple[tuple[str, slice], ...] = tuple(self._contact_slices.items())
        self._torque_index: tuple | None = None  # (state, frames, cols) for the Eq. 14 and CoP kernels
        if formulation == "full":
            self.tau: slice | None = slice(self.nv + self.n_lambda, 2 * self.nv - 6 + self.n_lambda)
            self.n: int = 2 * self.nv - 6 + self.n_lambda
        else:
            self.tau = None
            self.n = self.nv + self.n_lambda

    @classmethod
    def for_state(
        cls,
        state: RobotState,
        active_contacts: Sequence[str] | None = None,
        formulation: Formulation = "reduced",
    ) -> VariableLayout:
        """Layout for a :class:`RobotState`; ``active_contacts=None`` takes all its contacts."""
        contacts = state.contact_names if active_contacts is None else tuple(active_contacts)
        for c in contacts:
            state.contact_frame(c)  # raises FrameNotFoundError for unknown contacts
        return cls(state.nv, contacts, formulation)

    @property
    def is_full(self) -> bool:
        """True for the full formulation (``tau`` in ``y``)."""
        return self.formulation == "full"

    def is_active(self, contact: str) -> bool:
        """True if ``contact`` has a wrench variable in this layout."""
        return contact in self._contact_slices

    def contact_slice(self, contact: str) -> slice:
        """Slice of ``y`` holding the 6D wrench ``[f; m]`` of ``contact``.

        Raises:
            ConfigurationError: the contact is not active in this layout.
        """
        try:
            return self._contact_slices[contact]
        except KeyError as e:
            raise ConfigurationError(
                f"VariableLayout: contact {contact!r} is not active; active contacts: "
                f"{list(self.active_contacts)}"
            ) from e

    # ------------------------------------------------------------------- splitting y
    def _check_y(self, y: NDArray[np.float64]) -> NDArray[np.float64]:
        y = np.asarray(y, dtype=float)
        if y.shape != (self.n,):
            raise InputShapeError(f"VariableLayout: y must have shape ({self.n},), got {y.shape}")
        return y

    def accelerations(self, y: NDArray[np.float64]) -> NDArray[np.float64]:
        """``qdd`` part of ``y``, ``(nv,)``."""
        return self._check_y(y)[self.qdd]

    def wrench(self, y: NDArray[np.float64], contact: str) -> NDArray[np.float64]:
        """Wrench ``[f; m]`` (LWA, at the contact frame origin) of one contact, ``(6,)``."""
        return self._check_y(y)[self.contact_slice(contact)]

    def wrenches(self, y: NDArray[np.float64]) -> dict[str, NDArray[np.float64]]:
        """All contact wrenches, keyed by contact name."""
        y = self._check_y(y)
        return {c: y[s] for c, s in self._contact_slices.items()}

    def torques(self, y: NDArray[np.float64], state: RobotState) -> NDArray[np.float64]:
        """Joint torques [N·m] for a solution ``y``, ``(na,)``.

        Full formulation: read from ``y``. Reduced formulation: Eq. 14,
        ``tau = M_u qdd + h_u - J_{c,u}^T lambda``.
        """
        y = self._check_y(y)
        if self.tau is not None:
            return y[self.tau].copy()
        index = self._contact_index(state)
        tau = np.empty(self.na)
        kernels.eq14_torques(state.M, state.h, state.stacked[0], index[1], index[2],
                             np.ascontiguousarray(y), tau)
        return tau


    def cops(self, y: NDArray[np.float64], state: RobotState) -> dict[str, NDArray[np.float64]]:
        """Centre of pressure [m] in each active contact's sole frame, ``{contact: (2,)}``
        (NaN for an unloaded contact), from the wrenches of a solution ``y``."""
        y = self._check_y(y)
        _state, frames, cols = self._contact_index(state)
        out = np.empty((frames.shape[0], 2))
        kernels.sole_cops(state.stacked[3], frames, cols, np.ascontiguousarray(y), out)
        return {c: out[k] for k, c in enumerate(self.active_contacts)}

    def reduced_outputs(self, y: NDArray[np.float64], state: RobotState,
                        bound: NDArray[np.float64], checked: bool = False
                        ) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                   NDArray[np.float64], int]:
        """The controller's per-tick outputs of a reduced-layout ``y`` in one compiled pass:
        ``(tau (na,) by Eq. 14, qdd (nv,) (a copy), CoPs (contacts, 2) as in :meth:`cops`,
        beyond)`` where ``beyond`` is -1 if a torque is not finite, else the number of
        torques with ``|tau| > bound``. ``checked``: the caller knows ``y`` is a C-contiguous
        ``(n,)`` float array and the layout the reduced one (no checks then).

        Raises:
            ConfigurationError: the full formulation (its torques are in ``y``).
        """
        if not checked:  # the controller passes its cascade's own (n,) float array
            if self.tau is not None:
                raise ConfigurationError(
                    "VariableLayout.reduced_outputs: the layout is the full one")
            y = np.ascontiguousarray(self._check_y(y))
        _state, frames, cols = self._contact_index(state)
        tau, qdd = np.empty(self.na), np.empty(self.nv)
        cops = np.empty((frames.shape[0], 2))
        J, _drift, _vel, W = state.stacked
        beyond = kernels.reduced_outputs(state.M, state.h, J, W, frames, cols, y, bound, tau,
                                         qdd, cops)
        return tau, qdd, cops, int(beyond)

    def _contact_index(self, state: RobotState) -> tuple:
        """(state, the contacts' indices in the state's stacked arrays, their wrench columns
        in y), kept while the state is the same object."""
        index = self._torque_index
        if index is None or index[0] is not state:
            frames = np.array([state.contact_index(c) for c in self.active_contacts], dtype=np.int64)
            cols = np.array([s.start for _c, s in self.contact_slices], dtype=np.int64)
            index = self._torque_index = (state, frames, cols)
        return index
    def compose(
        self,
        qdd: NDArray[np.float64],
        wrenches: dict[str, NDArray[np.float64]] | NDArray[np.float64] | None = None,
        tau: NDArray[np.float64] | None = None,
    ) -> NDArray[np.float64]:
        """Assemble ``y`` from its parts (``tau`` is required, and only allowed, in full)."""
        y = np.zeros(self.n)
        y[self.qdd] = qdd
        if isinstance(wrenches, dict):
            for c, w in wrenches.items():
                y[self.contact_slice(c)] = w
        elif wrenches is not None:
            y[self.lam] = wrenches
        if self.tau is not None:
            if tau is None:
                raise ConfigurationError("VariableLayout.compose: the full formulation needs tau")
            y[self.tau] = tau
        elif tau is not None:
            raise ConfigurationError("VariableLayout.compose: the reduced formulation has no tau")
        return y

    # ------------------------------------------------------------- blocks -> matrices
    def to_matrix(
        self, blocks: Blocks, state: RobotState
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Turn ``C_qdd qdd + sum_c C_lam[c] lambda_c + C_tau tau + c`` into ``(C, c)`` over y.

        In the reduced formulation the torque block is substituted by Eq. 14:
        ``C_qdd += C_tau M_u``, ``C_lam[c] -= C_tau J_{c,u}^T``, ``c += C_tau h_u``.

        Raises:
            ConfigurationError: a block names a contact that is not active.
        """
        m = blocks.c.shape[0]
        C = np.zeros((m, self.n))
        c = np.zeros(m)
        self.write_rows(blocks, state, C, c)
        return C, c

    def write_rows(
        self, blocks: Blocks, state: RobotState, C: NDArray[np.float64], c: NDArray[np.float64]
    ) -> None:
        """:meth:`to_matrix` into preallocated, zeroed views ``C`` (m, n) and ``c`` (m,)."""
        if blocks.c.shape[0] == 0:
            return
        c[:] = blocks.c
        if blocks.qdd is not None:
            C[:, self.qdd] = blocks.qdd
        if blocks.lam is not None:
            for contact, block in blocks.lam.items():
                C[:, self.contact_slice(contact)] += block
        if blocks.tau is not None:
            if self.tau is not None:
                C[:, self.tau] = blocks.tau
            else:  # Eq. 14
                C_tau = blocks.tau
                C[:, self.qdd] += C_tau @ state.M[6:, :]
                c += C_tau @ state.h[6:]
                for contact, s in self._contact_slices.items():
                    C[:, s] -= C_tau @ state.frame_jacobian(contact)[:, 6:].T

    def __repr__(self) -> str:
        return (
            f"VariableLayout(formulation={self.formulation!r}, nv={self.nv}, "
            f"active_contacts={list(self.active_contacts)}, n={self.n})"
        )
