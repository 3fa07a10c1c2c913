"""Where and when to land the swing foot: a small QP on the step location and timing.

The linear inverted pendulum's divergent component of motion (DCM, instantaneous capture
point) ``xi = x + v / omega`` moves away from the CoP ``u0`` of the stance foot as
``xi(t) = u0 + (xi(t0) - u0) exp(omega (t - t0))``. With ``t`` the time since the stance
began (the swing foot's lift-off) and ``T`` the step's duration, the DCM at touch-down is
``xi_T = u0 + d tau`` with ``tau = exp(omega T)`` and ``d = (xi(t) - u0) exp(-omega t)``,
linear in ``tau``. Khadiv, Herzog, Righetti et al., "Walking control based on step timing
adaptation" (IEEE T-RO 2020, Eqs. 14-19) choose the landing point ``u_T`` and ``tau`` each
tick, from the measured DCM, by a QP that keeps the DCM offset ``b = xi_T - u_T`` near a
nominal one; here it is, in the stance sole's heading::

    min  w_b |o + d tau - u - b_nom|^2 + w_u |u - u_nom|^2 + w_tau (tau / tau_nom - 1)^2
    s.t. u in the step region of the stance foot (:class:`~hidyn.model.capturability.StepLimits`)
         tau in [exp(omega T_min), exp(omega T_max)]

(``u`` relative to the stance sole centre ``u0``). Only bounds constrain it, so it is always
feasible: when the DCM runs out of the step region the step lands at the region's edge and
the DCM offset grows (the supervisor then plans another step). Solved by DAQP.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import daqp
import numpy as np
from numpy.typing import ArrayLike, NDArray

from hidyn.errors import ConfigurationError
from hidyn.model.capturability import StepLimits

__all__ = ["StepPlan", "StepPlanner", "StepWeights"]


@dataclass(frozen=True)
class StepWeights:
    """Weights of the step QP (dimensionless: distances are divided by the leg's reach).

    Attributes:
        offset: on the DCM offset at touch-down from its nominal value (``w_b``).
        location: on the landing point from its nominal value (``w_u``).
        timing: on the step duration's ``tau`` from its nominal value (``w_tau``).
    """

    offset: float = 100.0
    location: float = 1.0
    timing: float = 1.0

    def __post_init__(self) -> None:
        for name in ("offset", "location", "timing"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ConfigurationError(f"StepWeights.{name} must be a finite number > 0, "
                                         f"got {value!r}")


@dataclass(frozen=True)
class StepPlan:
    """A planned step.

    Attributes:
        location: (2,) landing point of the swing sole's centre in the world [m].
        duration: step duration from lift-off to touch-down [s].
        dcm_at_touchdown: (2,) predicted DCM at touch-down [m].
        offset: (2,) predicted DCM offset from the landing point at touch-down [m].
        cost: the QP's optimal cost (minus its constant): lower is a better step.
    """

    location: NDArray[np.float64]
    duration: float
    dcm_at_touchdown: NDArray[np.float64]
    offset: NDArray[np.float64]
    cost: float


class StepPlanner:
    """The step QP (module docstring) of one robot.

    Args:
        limits: the robot's step region and minimum step time.
        omega: the LIP's natural frequency ``sqrt(g / z)`` [1/s].
        nominal_duration: [s] the step duration the QP prefers (default: 1.2 x the minimum).
        max_duration: [s] the longest step (default: 2.5 x the minimum).
        weights: the QP's weights.

    Raises:
        ConfigurationError: a non-positive omega or durations out of order.
    """

    def __init__(self, limits: StepLimits, omega: float, nominal_duration: float | None = None,
                 max_duration: float | None = None, weights: StepWeights | None = None) -> None:
        if not (math.isfinite(omega) and omega > 0):
            raise ConfigurationError(f"StepPlanner: omega must be > 0 [1/s], got {omega!r}")
        self.limits = limits
        self.omega = float(omega)
        self.min_duration = float(limits.min_step_time)
        self.nominal_duration = float(1.2 * self.min_duration if nominal_duration is None
                                      else nominal_duration)
        self.max_duration = float(2.5 * self.min_duration if max_duration is None
                                  else max_duration)
        if not self.min_duration <= self.nominal_duration <= self.max_duration:
            raise ConfigurationError(
                f"StepPlanner: durations must satisfy min <= nominal <= max, got "
                f"{self.min_duration}, {self.nominal_duration}, {self.max_duration} s")
        self.weights = weights or StepWeights()
        self.scale = max(limits.forward, limits.lateral)  # [m] distances are divided by it
        self._H = np.zeros((3, 3))
        self._f = np.zeros(3)
        self._A = np.eye(3)
        self._upper = np.zeros(3)
        self._lower = np.zeros(3)
        self._sense = np.zeros(3, dtype=np.int32)

    def plan(self, dcm: ArrayLike, stance: ArrayLike, stance_yaw: float, side: float,
             elapsed: float = 0.0, nominal_location: ArrayLike | None = None,
             nominal_offset: ArrayLike | None = None, min_remaining: float = 0.0,
             cop: ArrayLike | None = None, transfer_time: float = 0.0) -> StepPlan:
        """The best step from the measured DCM.

        Args:
            dcm: (2,) measured DCM in the world [m].
            stance: (2,) stance sole centre in the world (the CoP ``u0``) [m].
            stance_yaw: the stance sole's heading [rad].
            side: +1 if the swing foot is on the stance foot's left, -1 on its right.
            elapsed: [s] time since the swing foot's lift-off (0 before it).
            nominal_location: (2,) preferred landing point relative to the stance sole centre in
                its heading [m] (default: straight beside it at the step region's inner width).
            nominal_offset: (2,) preferred DCM offset at touch-down in the stance heading [m]
                (default: none, the DCM on the landing point).
            min_remaining: [s] the shortest time left to touch-down.
            cop: (2,) the stance foot's CoP the DCM diverges from [m] (default: the stance
                sole centre); a controller that holds the CoP at the sole's edge nearest the
                DCM slows it, and predicting with that point lands the foot shorter.
            transfer_time: [s] after touch-down the CoP stays at ``cop`` this long (the landed
                foot takes its load by a ramp): the DCM offset is planned for its end, and
                ``dcm_at_touchdown`` is the DCM then.
        """
        # plain floats: the QP has three variables, numpy's per-call cost would dominate
        c, s = math.cos(stance_yaw), math.sin(stance_yaw)
        u0x, u0y = float(stance[0]), float(stance[1])
        px, py = (u0x, u0y) if cop is None else (float(cop[0]), float(cop[1]))
        L, w, omega, lim = self.scale, self.weights, self.omega, self.limits
        # the DCM relative to the CoP, in the stance heading, scaled, back at lift-off
        g = math.exp(omega * (max(transfer_time, 0.0) - elapsed)) / L
        ex, ey = float(dcm[0]) - px, float(dcm[1]) - py
        dx, dy = (c * ex + s * ey) * g, (-s * ex + c * ey) * g
        # the CoP relative to the stance sole centre, local, scaled
        ox, oy = (c * (px - u0x) + s * (py - u0y)) / L, (-s * (px - u0x) + c * (py - u0y)) / L
        if nominal_location is None:
            unx, uny = 0.0, side * lim.min_width / L
        else:
            unx, uny = float(nominal_location[0]) / L, float(nominal_location[1]) / L
        bnx, bny = ((0.0, 0.0) if nominal_offset is None else
                    (float(nominal_offset[0]) / L, float(nominal_offset[1]) / L))
        t_min = max(self.min_duration, elapsed + max(min_remaining, 0.0))
        t_max = max(self.max_duration, t_min)
        tau_n = math.exp(omega * min(max(self.nominal_duration, t_min), t_max))
        # the variable is tau / tau_n (the timing weight is on its deviation from 1); the DCM
        # at touch-down relative to the stance sole centre is o + d tau
        dnx, dny = dx * tau_n, dy * tau_n
        rx, ry = bnx - ox, bny - oy  # |o + dn tau' - u - bn|^2 = |dn tau' - u - r|^2
        H, f = self._H, self._f
        H[0, 0] = H[1, 1] = w.offset + w.location
        H[0, 2] = H[2, 0] = -w.offset * dnx
        H[1, 2] = H[2, 1] = -w.offset * dny
        H[2, 2] = w.offset * (dnx * dnx + dny * dny) + w.timing
        f[0] = w.offset * rx - w.location * unx
        f[1] = w.offset * ry - w.location * uny
        f[2] = -w.offset * (dnx * rx + dny * ry) - w.timing
        y0, y1 = (lim.min_width, lim.lateral) if side > 0 else (-lim.lateral, -lim.min_width)
        lo, up = self._lower, self._upper
        lo[0], lo[1], lo[2] = -lim.backward / L, y0 / L, math.exp(omega * t_min) / tau_n
        up[0], up[1], up[2] = lim.forward / L, y1 / L, math.exp(omega * t_max) / tau_n
        x, fval, flag, _info = daqp.solve(H, f, self._A, up, lo, self._sense)
        if flag < 0:  # cannot happen with bounds only and H > 0; the safest answer then
            x = np.clip(np.array([dnx + ox, dny + oy, 1.0]), lo, up)
            fval = float(0.5 * x @ H @ x + f @ x)
        ux, uy, tau = float(x[0]) * L, float(x[1]) * L, float(x[2]) * tau_n
        xix, xiy = (ox + dx * tau) * L, (oy + dy * tau) * L
        location = np.array([u0x + c * ux - s * uy, u0y + s * ux + c * uy])
        xi_T = np.array([u0x + c * xix - s * xiy, u0y + s * xix + c * xiy])
        return StepPlan(location=location, duration=math.log(tau) / omega,
                        dcm_at_touchdown=xi_T, offset=xi_T - location, cost=float(fval))
