"""Designed momentum feedback: capture-point (DCM) and LQR laws on the linearised centroidal
dynamics, with the support's CoP limits and angular momentum as a resource.

The paper's momentum task (Eq. 17) is a hand-tuned PD, ``ḣ_ref = [m P (x_des - x); 0] +
D (h_des - h)``, whose demand does not know the support: under a large push it asks for more
horizontal force than the CoPs can give. The laws here design the horizontal rows from the
linearised centroidal dynamics of the current support, so that the demand is feasible by
construction, and use angular momentum when the CoPs saturate.

Model, per horizontal axis (``x`` with the pitch momentum ``l = L_y``, ``y`` with ``l = -L_x``)::

    e' = v,   v' = a,   l' = tau,   p - x = -(z a + tau / m) / g              (centroidal, Eq. 19)

with ``e = x - x_des`` [m], ``v`` the CoM velocity error [m/s], ``a`` the CoM acceleration
[m/s^2], ``tau`` the rate of the angular momentum [N m], ``z`` the CoM height over the soles
and ``p`` the (net) CoP. With ``tau = 0`` this is the linear inverted pendulum,
``a = omega^2 (x - p)``, ``omega = sqrt(g / z)``.

Laws (:class:`BalanceDesign`, ``law``):
    ``"dcm"``: capture-point feedback (Englsberger et al. 2015): the divergent component
        ``xi = x + v / omega`` converges at rate ``k``: the CMP is ``r = xi + (k / omega)
        (xi - xi_des)``, so ``a = omega^2 (x - r) = -k omega e - (omega + k) v``; ``tau =
        -D_l l``.
    ``"lqr"``: infinite-horizon LQR on the model above (Herzog et al., Auton. Robots 2016)
        with Bryson weights: the CoP excursion from the support centre is penalised at the
        support's half-extent along the axis (the gains are recomputed when the support
        changes, softer where it is narrow); ``tau`` and ``l`` at ``max_angular_rate`` and
        ``max_angular_momentum`` (the law couples ``tau`` to the CoM error).

Limits (both laws, each tick): the CoP that ``(a, tau)`` implies is kept inside the support
box (the active soles' corners, less ``cop_margin``): when it would leave it, the CoP is put on
the edge and ``tau`` takes the rest of the demand (angular momentum as a resource, bounded by
``max_angular_rate``); what ``tau`` cannot take is removed from ``a``. Vertical row: the PD.

Sharing (double support, :attr:`BalanceDesign.centre_cops`): the GRF regulariser's rows of each
sole are scaled by the inverse of the load the demand gives it
(:meth:`DesignedMomentumTask.expected_loads`), its moment rows by the sole's half-extents, so
each sole's CoP offset (as a fraction of the sole) and friction use weigh alike whatever its
load; ``min_normal_force`` keeps the light sole on the ground.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from hidyn.controller import balance_kernels as _kernels
from hidyn.errors import ConfigurationError
from hidyn.tasks import ForceRegularizer, MomentumTask

if TYPE_CHECKING:
    from hidyn.model.state import RobotState
    from hidyn.tasks.base import Blocks
    from hidyn.tasks.layout import VariableLayout

__all__ = ["BALANCE_LAWS", "COP_REGIONS", "DEFAULT_BALANCE", "DEFAULT_COP_REGION",
           "BalanceDesign", "DesignedMomentumTask", "balance_law", "cop_region",
           "lqr_axis_gains"]

#: the momentum feedback laws by name: "paper" is the paper's PD (Eq. 17,
#: :class:`MomentumTask`), "dcm" and "lqr" the designed laws of this module
BALANCE_LAWS = ("paper", "dcm", "lqr")
#: the regions the designed laws keep their demanded CoP in (:attr:`BalanceDesign.cop_region`):
#: "box" the support box less the margins, "octagon" the box with its corners cut
COP_REGIONS = ("box", "octagon")
#: the momentum feedback and CoP region of ``hidyn run`` and the sweeps by default: the designed
#: LQR with the octagon, the best measured (README, "Balance envelope": 0.90-1.00 of the
#: capture-point bound in double support against 0.43-0.66 for the paper's PD). The stacks'
#: own default (:class:`~hidyn.controller.paper_stacks.StackGains`) stays the paper's.
DEFAULT_BALANCE = "lqr"
DEFAULT_COP_REGION = "octagon"
#: names of earlier releases, accepted for one release with a :class:`FutureWarning`
DEPRECATED_BALANCE = {"pd": "paper"}
DEPRECATED_COP_REGION = {"diamond": "octagon"}


def _canonical(kind: str, name: object, names: tuple[str, ...], old: dict[str, str],
               stacklevel: int) -> str:
    if isinstance(name, str) and name in old:
        warnings.warn(f"{kind} {name!r} is deprecated and will be refused in the next release; "
                      f"use {old[name]!r}", FutureWarning, stacklevel=stacklevel)
        return old[name]
    if not (isinstance(name, str) and name in names):
        raise ConfigurationError(f"unknown {kind} {name!r}; use one of {names}")
    return name


def balance_law(name: object, stacklevel: int = 2) -> str:
    """The current name of the momentum feedback ``name`` (one of :data:`BALANCE_LAWS`; a
    deprecated name, :data:`DEPRECATED_BALANCE`, is mapped with a :class:`FutureWarning`).

    Raises:
        ConfigurationError: an unknown name."""
    return _canonical("balance law", name, BALANCE_LAWS, DEPRECATED_BALANCE, stacklevel + 1)


def cop_region(name: object, stacklevel: int = 2) -> str:
    """The current name of the CoP region ``name`` (one of :data:`COP_REGIONS`; a deprecated
    name, :data:`DEPRECATED_COP_REGION`, is mapped with a :class:`FutureWarning`).

    Raises:
        ConfigurationError: an unknown name."""
    return _canonical("CoP region", name, COP_REGIONS, DEPRECATED_COP_REGION, stacklevel + 1)


@dataclass(frozen=True)
class BalanceDesign:
    """How the horizontal momentum feedback is designed (the module doc: model, laws, limits,
    sharing). The defaults were chosen from measured balance envelopes (docs/design.md).

    Attributes:
        law: "dcm" or "lqr".
        dcm_gain: ``k`` [1/s], convergence rate of the capture point ("dcm").
        angular_damping: ``D_l`` [1/s] on the angular momentum ("dcm"; the z row for both).
        max_com_error, max_com_velocity: Bryson scales ("lqr") of the CoM error [m] and of
            its velocity error [m/s].
        max_angular_momentum: [N m s] Bryson scale of ``l`` ("lqr") and the hip strategy's
            bound: once ``|l|`` reaches it, a saturated CoP gets no more ``tau`` of that sign.
        max_angular_rate: [N m] bound on ``tau`` when the CoP saturates; its Bryson scale.
        max_acceleration: [m/s^2] Bryson scale of the CoM acceleration ("lqr"; a regulariser).
        cop_margin: [m] kept from the support box's edges by the demand (the level-1 CoP
            constraint keeps a smaller one: the realised CoP overshoots the planned one).
        toe_margin, side_margin: [m] the demand's margin at the box's +x (toe) edge and at its
            +-y edges instead of ``cop_margin`` (``side_margin`` None: ``cop_margin``).
        cop_margin_fraction: each margin is at most this fraction of the support's
            half-extent along its axis (one sole's 4.5 cm half-width keeps 9 mm, not 2 cm).
        cop_region, corner_cut: "box" (the support box less the margins) or "octagon" (its
            corners cut to ``|dx| / X + |dy| / Y <= corner_cut``; "diamond" before).
        hip_strategy: give what the saturated CoP cannot take to ``tau`` (False: cut ``a``).
        saturated_angular_damping: [1/s] with the hip strategy off, ``tau = -k l`` (bounded by
            ``max_angular_rate``) while the CoP saturates, instead of 0.
        distribute: the demanded CoP also sets how the wrench is shared between the soles, as
            targets of the GRF regulariser (:meth:`DesignedMomentumTask.distribution`).
        min_load_share: the least share of the vertical force ``distribute`` gives each sole.
        distribution_margin: [m] the distribution's sole CoPs keep this from the sole edges.
        centre_cops: in double support, scale each sole's GRF-regulariser rows by ``(m g / 2)
            / f_i`` (``f_i`` its expected load, at least ``min_normal_force``), its ``m_x`` /
            ``m_z`` rows also by ``L / W`` / ``(L / 2) / hypot(L / 2, W / 2)`` (module doc,
            "Sharing"); no effect with ``distribute`` or on one sole.
        min_normal_force: [N] the least normal force of each sole in double support (a hard
            :class:`~hidyn.tasks.MinimumNormalForce` at level 1, added by the stack builder).
        single_support: ``((field, value), ...)`` that replace this design's while one sole
            carries the robot (:meth:`for_support`; default: the hip strategy on, with larger
            angular bounds, and that support's margins). Empty: one design for every support.
        gain_ramp: [s] when the active contacts change, the gains go linearly from the ones in
            use to the new support's over this time (0: at once).
    """

    law: str = "lqr"
    dcm_gain: float = 9.0
    angular_damping: float = 8.0
    max_com_error: float = 0.04
    max_com_velocity: float = 0.1
    max_angular_momentum: float = 1.0
    max_angular_rate: float = 10.0
    max_acceleration: float = 20.0
    cop_margin: float = 0.02
    cop_margin_fraction: float = 0.2
    toe_margin: float = 0.01
    hip_strategy: bool = False
    cop_region: str = "octagon"
    corner_cut: float = 1.88
    distribute: bool = False
    min_load_share: float = 0.1
    distribution_margin: float = 0.01
    saturated_angular_damping: float = 0.0
    gain_ramp: float = 0.3
    centre_cops: bool = True
    min_normal_force: float = 35.0
    side_margin: float | None = 0.017
    single_support: tuple[tuple[str, object], ...] = (
        ("hip_strategy", True), ("max_angular_momentum", 4.0), ("max_angular_rate", 30.0),
        ("toe_margin", 0.02), ("side_margin", None), ("corner_cut", 1.9))

    def __post_init__(self) -> None:
        object.__setattr__(self, "cop_region", cop_region(self.cop_region, stacklevel=4))
        pairs = tuple(self.single_support)
        if not all(isinstance(p, tuple) and len(p) == 2 for p in pairs):
            raise ConfigurationError(f"single_support must be (field, value) pairs, got "
                                     f"{self.single_support!r}")
        unknown = sorted({k for k, _ in pairs} - (set(self.__dataclass_fields__)
                                                  - {"law", "single_support"}))
        if unknown:
            raise ConfigurationError(f"single_support names unknown or fixed design fields "
                                     f"{unknown}")
        if pairs:
            self.for_support(1)  # validates the single-support design
        if self.law not in ("dcm", "lqr"):
            raise ConfigurationError(f"balance law must be 'dcm' or 'lqr', got {self.law!r}")
        positive = {k: getattr(self, k) for k in (
            "dcm_gain", "angular_damping", "max_com_error", "max_com_velocity",
            "max_angular_momentum", "max_angular_rate", "max_acceleration")}
        bad = {k: v for k, v in positive.items() if not (np.isfinite(v) and v > 0)}
        if bad:
            raise ConfigurationError(f"balance design values must be finite and > 0, got {bad}")
        if not (np.isfinite(self.corner_cut) and 1.0 <= self.corner_cut <= 2.0):
            raise ConfigurationError(f"corner_cut must be in [1, 2], got {self.corner_cut}")
        if not (np.isfinite(self.cop_margin_fraction) and 0 <= self.cop_margin_fraction < 1):
            raise ConfigurationError(f"cop_margin_fraction must be in [0, 1), got "
                                     f"{self.cop_margin_fraction}")
        if not (np.isfinite(self.cop_margin) and self.cop_margin >= 0):
            raise ConfigurationError(f"cop_margin must be >= 0 [m], got {self.cop_margin}")
        if not (np.isfinite(self.toe_margin) and self.toe_margin >= 0):
            raise ConfigurationError(f"toe_margin must be >= 0 [m], got {self.toe_margin}")
        if self.side_margin is not None and not (np.isfinite(self.side_margin)
                                                 and self.side_margin >= 0):
            raise ConfigurationError(f"side_margin must be >= 0 [m] or None, got "
                                     f"{self.side_margin}")
        if not (np.isfinite(self.min_normal_force) and self.min_normal_force >= 0):
            raise ConfigurationError(f"min_normal_force must be >= 0 [N], got "
                                     f"{self.min_normal_force}")
        if not (np.isfinite(self.min_load_share) and 0 <= self.min_load_share < 0.5):
            raise ConfigurationError(f"min_load_share must be in [0, 0.5), got "
                                     f"{self.min_load_share}")
        if not (np.isfinite(self.saturated_angular_damping)
                and self.saturated_angular_damping >= 0):
            raise ConfigurationError(f"saturated_angular_damping must be >= 0 [1/s], got "
                                     f"{self.saturated_angular_damping}")
        if not (np.isfinite(self.gain_ramp) and self.gain_ramp >= 0):
            raise ConfigurationError(f"gain_ramp must be >= 0 [s], got {self.gain_ramp}")
        if not (np.isfinite(self.distribution_margin) and self.distribution_margin >= 0):
            raise ConfigurationError(f"distribution_margin must be >= 0 [m], got "
                                     f"{self.distribution_margin}")


    def for_support(self, soles: int) -> BalanceDesign:
        """The design used while ``soles`` soles are active: this one, or for one sole with
        :attr:`single_support` applied."""
        if soles != 1 or not self.single_support:
            return self
        return replace(self, **dict(self.single_support), single_support=())


def lqr_axis_gains(mass: float, com_height: float, half_extent: float, design: BalanceDesign,
                   gravity: float = 9.81) -> NDArray[np.float64]:
    """LQR gain ``K`` (2, 3) of one horizontal axis: ``[a, tau] = -K [e, v, l]``.

    Args:
        mass: [kg]. com_height: ``z`` [m]. half_extent: [m] CoP excursion scale (the
            support's half-extent along the axis). design: the Bryson scales.

    Raises:
        ConfigurationError: non-positive mass, height or extent.
    """
    if not (mass > 0 and com_height > 0 and half_extent > 0):
        raise ConfigurationError(f"LQR design needs mass, CoM height and support extent > 0, "
                                 f"got {mass}, {com_height}, {half_extent}")
    # CoP excursion from the support centre: dp = e - (z / g) a - tau / (m g), weighed by
    # W = half_extent^-2: Q += W C'C, R += W D'D, N = W C'D with C = [1, 0, 0], D = [d0, d1]
    W = half_extent ** -2
    d0, d1 = -com_height / gravity, -1.0 / (mass * gravity)
    Q = np.array([[design.max_com_error ** -2 + W, 0.0, 0.0],
                  [0.0, design.max_com_velocity ** -2, 0.0],
                  [0.0, 0.0, design.max_angular_momentum ** -2]])
    R = np.array([[design.max_acceleration ** -2 + W * d0 * d0, W * d0 * d1],
                  [W * d1 * d0, design.max_angular_rate ** -2 + W * d1 * d1]])
    N = np.array([[W * d0, W * d1], [0.0, 0.0], [0.0, 0.0]])
    return _kernels.axis_lqr_gain(Q, R, N)


class DesignedMomentumTask(MomentumTask):
    """The momentum task with designed horizontal rows (:class:`BalanceDesign`).

    Same rows, targets and modes as :class:`~hidyn.tasks.MomentumTask` (``com_des``, ``h_des``,
    ``hdot_des`` are set the same way); only ``ḣ_ref`` differs: the horizontal linear rows and
    the two horizontal angular rows come from the law, the vertical rows keep the PD (and the
    integral, which removes the sag of unmodelled mass, acts on all three axes as before).

    Args:
        sole_sizes: ``{contact: (length, width)}`` [m] of the soles, centred on the contact
            frames (the support box is built from the active ones).
        design: the law and its scales.
        **kwargs: ``P``, ``D``, ``I``, ``mode``, ``name``, ``weight`` as
            :class:`~hidyn.tasks.MomentumTask` (P and D act on the vertical rows and, for D, on
            the angular z row).
    """

    def __init__(self, sole_sizes: Mapping[str, tuple[float, float]],
                 design: BalanceDesign = BalanceDesign(), **kwargs) -> None:
        super().__init__(**kwargs)
        if not sole_sizes:
            raise ConfigurationError(f"task {self.name!r}: needs the sole sizes of the contacts")
        self.sole_sizes = {c: (float(s[0]), float(s[1])) for c, s in sole_sizes.items()}
        self.design = design
        self._active: tuple[str, ...] = ()
        #: per count of active soles: (design, margins, params, law code) (_design_for)
        self._designs: dict[int, tuple] = {}
        self._gain_key: tuple | None = None
        self._K: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        #: (gains at the start of the ramp, tick it started) after a contact change, or None
        self._ramp: tuple[tuple, int] | None = None
        self.gain_updates = 0  # how many times the gains were recomputed
        self.last_cop: NDArray[np.float64] | None = None  # (2,) net CoP the demand implies
        self.last_saturated = False
        #: the GRF regulariser that takes :meth:`distribution` as its targets, or its row
        #: scales (``centre_cops``) (None: none)
        self.regularizer: ForceRegularizer | None = None
        self._scaled: tuple[str, ...] = ()  # contacts whose regulariser rows are scaled
        # the compiled steps' inputs and outputs (_soles, _box, reference)
        self._views: tuple | None = None
        self._active_key: tuple[str, ...] | None = None
        self._active_idx = np.zeros(2, dtype=np.int64)
        self._active_count = 0
        self._box_out = np.zeros(5)
        self._cop_out = np.zeros(2)
        self._scales_out = np.ones((2, 6))
        self._no_scales = np.ones((0, 6))
        self._no_gains = np.zeros((2, 2, 3))
        self._K_stack = self._no_gains
        _kernels.warm_up(len(self.sole_sizes))  # loaded (or compiled) here, not in the loop
        #: when True, ``ḣ_ref`` is the plain PD of Eq. 17 on the targets (a supervisor that
        #: plans the momentum itself, e.g. while stepping, sets the targets and this)
        self.passthrough = False

    def compute_blocks(self, state: RobotState, layout: VariableLayout) -> Blocks:
        self._active = tuple(layout.active_contacts)
        return super().compute_blocks(state, layout)

    def write_rows(self, state, layout, B, b, A, a, prepared=None) -> None:
        # the stack's fast path (no blocks): the support is the layout's contacts all the same
        self._active = tuple(layout.active_contacts)
        super().write_rows(state, layout, B, b, A, a, prepared)

    # --------------------------------------------------------------- support
    @property
    def active_design(self) -> BalanceDesign:
        """The design of the current support (:meth:`BalanceDesign.for_support`)."""
        return self._design_for(sum(c in self.sole_sizes for c in self._active))[0]

    def _design_for(self, soles: int) -> tuple:
        """(design, margins (4,), params (:data:`~hidyn.controller.balance_kernels.PARAMS`),
        law code) while ``soles`` soles are active, made once per count."""
        entry = self._designs.get(soles)
        if entry is None:
            d = self.design.for_support(soles)
            margins, params, law = _kernels.design_params(d)
            entry = self._designs[soles] = (d, margins, params, law)
        return entry

    def _soles(self, state: RobotState) -> tuple:
        """(rotations, positions, sizes (n, 2), gravity [m/s^2], active indices, count) of the
        soles: views of ``state`` made once per state, the active ones once per support."""
        views = self._views
        if views is None or views[0] is not state:
            names = tuple(self.sole_sizes)
            views = self._views = (
                state, tuple(state.frame_rotation(c) for c in names),
                tuple(state.frame_translation(c) for c in names),
                np.array([self.sole_sizes[c] for c in names], dtype=float).reshape(-1, 2),
                float(np.linalg.norm(state.gravity)), {c: i for i, c in enumerate(names)})
            self._active_key = None
        if self._active_key != self._active:
            index = views[5]
            active = [index[c] for c in self._active if c in index]
            self._active_idx = np.array(active + [0] * (2 - len(active)), dtype=np.int64)
            self._active_count = len(active)
            self._active_key = self._active
        return views[1], views[2], views[3], views[4], self._active_idx, self._active_count

    def _box(self, state: RobotState, soles: tuple, margins) -> NDArray[np.float64]:
        """The support box (:meth:`support_box`) as ``(lo_x, lo_y, hi_x, hi_y, height)``."""
        rotations, positions, sizes, _g, active, count = soles
        box = self._box_out
        if count == 0:
            x = state.com
            box[0] = box[2] = x[0]
            box[1] = box[3] = x[1]
            box[4] = float(x[2]) - 0.5
        else:
            _kernels.support_box(rotations, positions, sizes, active, count, margins, box)
        return box

    def support_box(self, state: RobotState) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                                      float]:
        """(lower (2,), upper (2,), sole height) of the active soles' corners [m], world axes,
        less the margins (the heel edge ``cop_margin``, the +x edge ``toe_margin``, the +-y
        edges ``side_margin``, each at most ``cop_margin_fraction`` of the half-extent); raises
        nothing: an empty support gives the CoM's point."""
        soles = self._soles(state)
        box = self._box(state, soles, self._design_for(soles[5])[1])
        return box[:2].copy(), box[2:4].copy(), float(box[4])

    def _gains(self, mass: float, z: float, box, tick: int = 0) -> NDArray[np.float64]:
        """Per-axis LQR gains ``(2, 2, 3)``, recomputed only when the support changes (its
        contacts, or its extent or the CoM height by 1 cm or more from the values the gains
        were computed for: a hysteresis, so that noise about a value recomputes nothing),
        never per tick; after a change of the contacts ramped from the gains in use over
        ``gain_ramp`` (``tick``: the state's tick count). ``box``: :meth:`_box`'s."""
        half = (max(0.5 * (float(box[2]) - float(box[0])), 0.01),
                max(0.5 * (float(box[3]) - float(box[1])), 0.01))
        used = self._gain_key
        if (used is None or used[0] != self._active or abs(z - used[1]) >= 0.01
                or abs(half[0] - used[2]) >= 0.01 or abs(half[1] - used[3]) >= 0.01):
            design = self.active_design
            if (self._K is not None and used is not None
                    and used[0] != self._active and design.gain_ramp > 0):
                self._ramp = (self._ramped(tick), tick)
            self._K = tuple(lqr_axis_gains(mass, z, float(h), design) for h in half)
            self._K_stack = np.array(self._K)
            self._gain_key = (self._active, float(z), half[0], half[1])
            self.gain_updates += 1
        return self._ramped(tick)

    def _ramped(self, tick: int) -> NDArray[np.float64]:
        """The gains ``(2, 2, 3)`` in use at ``tick``: the support's, or on the way to them."""
        if self._ramp is None:
            return self._K_stack
        start_K, start = self._ramp
        s = (tick - start) * self.integral.dt / self.active_design.gain_ramp
        if s >= 1.0:
            self._ramp = None
            return self._K_stack
        s = max(s, 0.0)
        return (1.0 - s) * start_K + s * self._K_stack

    # ------------------------------------------------------------ reference
    def reference(self, state: RobotState) -> NDArray[np.float64]:
        """``ḣ_ref`` [N, N·m], ``(6,)``: the PD of Eq. 17 with designed horizontal rows
        (:func:`~hidyn.controller.balance_kernels.designed_demand`)."""
        hdot = super().reference(state)  # PD + integral + feed-forward (z rows kept from it)
        if self.passthrough:
            self.last_cop, self.last_saturated = None, False
            self._clear_scales()
            return hdot
        soles = self._soles(state)
        _rot, positions, sizes, g, active, count = soles
        d, margins, params, law = self._design_for(count)
        m = state.mass
        box = self._box(state, soles, margins)
        x = state.com
        z = max(float(x[2]) - float(box[4]), 0.05)
        K = self._gains(m, z, box, state.ticks) if law == _kernels.LAW_LQR else self._no_gains
        reg = self.regularizer
        scaled = reg is not None and d.centre_cops and not d.distribute and count == 2
        scales = self._scales_out if scaled else self._no_scales
        cop = self._cop_out
        saturated = _kernels.designed_demand(
            box, z, x, state.centroidal_momentum, self.com_des, self.h_des, self.hdot_des,
            self.integral.value, K, law, params, m, g, hdot, cop, positions, sizes, active,
            count, scales)
        self.last_cop, self.last_saturated = cop.copy(), bool(saturated)
        if reg is None:
            return hdot
        if d.distribute:
            force = hdot[:3].copy()
            force[2] += m * g
            for c, wrench in self.distribution(state, self.last_cop, force).items():
                reg.set_target(c, wrench)
        elif scaled:
            first, second = [c for c in self._active if c in self.sole_sizes]
            reg.set_scale(first, scales[0], checked=True)  # > 0 and finite by construction
            reg.set_scale(second, scales[1], checked=True)
            self._scaled = (first, second)
        else:
            self._clear_scales()
        return hdot

    def _clear_scales(self) -> None:
        """The regulariser's row scales of ``centre_cops`` back to 1."""
        for c in self._scaled:
            self.regularizer.set_scale(c, None)  # type: ignore[union-attr]
        self._scaled = ()

    def expected_loads(self, state: RobotState, cop: NDArray[np.float64],
                       normal_force: float) -> dict[str, float]:
        """``{sole: f_z}`` [N]: ``normal_force`` shared by where ``cop`` (2,) lies along the
        segment between the two active soles' centres (its projection; each keeps at least
        ``min_load_share``); one sole takes all of it. What ``centre_cops`` scales by."""
        soles = [c for c in self._active if c in self.sole_sizes]
        if len(soles) != 2:
            return {soles[0]: normal_force} if len(soles) == 1 else {}
        share = self._load_share(state, cop, soles[0], soles[1])
        return {soles[0]: share * normal_force, soles[1]: (1.0 - share) * normal_force}

    def _load_share(self, state: RobotState, cop: NDArray[np.float64], first: str,
                    second: str) -> float:
        """The first sole's share of the load (:meth:`expected_loads`), in plain floats: it
        runs every tick."""
        d = self.active_design
        p0 = state.frame_placement(first).translation
        p1 = state.frame_placement(second).translation
        sx, sy = float(p0[0] - p1[0]), float(p0[1] - p1[1])
        share = (((float(cop[0]) - float(p1[0])) * sx + (float(cop[1]) - float(p1[1])) * sy)
                 / max(sx * sx + sy * sy, 1e-12))
        return min(max(share, d.min_load_share), 1.0 - d.min_load_share)

    def distribution(self, state: RobotState, cop: NDArray[np.float64],
                     force: NDArray[np.float64]) -> dict[str, NDArray[np.float64]]:
        """Sole wrenches ``{contact: [f_s; m_s]}`` (sole frames, about their origins) that
        realise the net ``force`` [N] (world) with its CoP at ``cop`` (2,) [m].

        The vertical force is shared by where the CoP lies along the segment between the two
        soles (its projection; each sole keeps at least ``min_load_share``), the tangential
        force in the same shares, and each sole's CoP is its centre plus its share of the CoP's
        offset from that segment (in proportion to its load), kept ``distribution_margin``
        inside the sole. One sole takes all of it.
        """
        d = self.active_design
        active = [c for c in self._active if c in self.sole_sizes]
        if not active or len(active) > 2:
            return {}
        placements = [state.frame_placement(c) for c in active]
        centres = [P.translation[:2] for P in placements]
        if len(active) == 2:
            span = centres[0] - centres[1]
            s = float((cop - centres[1]) @ span / max(float(span @ span), 1e-12))
            s = min(max(s, d.min_load_share), 1.0 - d.min_load_share)
            shares = (s, 1.0 - s)
            offset = cop - (s * centres[0] + (1.0 - s) * centres[1])
        else:
            shares = (1.0,)
            offset = cop - centres[0]
        out = {}
        spread = sum(share * share for share in shares)
        for c, P, share in zip(active, placements, shares):
            R = P.rotation
            length, width = self.sole_sizes[c]
            # the CoP's offset from the segment, taken by the soles in proportion to their
            # loads (sum share_i offset_i = offset): a lightly loaded sole keeps its CoP near
            # its centre, where it does not tip
            local = (share / spread) * (R.T @ np.array([offset[0], offset[1], 0.0]))
            hx = max(0.5 * length - d.distribution_margin, 0.0)
            hy = max(0.5 * width - d.distribution_margin, 0.0)
            px, py = min(max(local[0], -hx), hx), min(max(local[1], -hy), hy)
            f = R.T @ (share * force)
            out[c] = np.array([f[0], f[1], f[2], f[2] * py, -f[2] * px, 0.0])
        return out
