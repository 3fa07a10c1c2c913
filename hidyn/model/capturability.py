"""Capture bounds on an impulsive push: standing (B0), one step (B1) and N steps (B-infinity).

The linear inverted pendulum (LIP) with the CoM at height ``z`` over the ground and
``omega = sqrt(g / z)`` has the instantaneous capture point (ICP) ``xi = x + v / omega``, which
diverges from the centre of pressure (CoP) ``r``: ``d xi / dt = omega (xi - r)``. An impulse
``J`` [N s] along the unit direction ``u`` on a robot at rest with mass ``m`` gives the CoM the
velocity ``J / m`` and puts the ICP at ``x0 + s u``, ``s = J / (m omega)``, on the ray from the
CoM's ground projection ``x0`` along ``u``. Every bound here is ``J = m omega s_max(u)`` with
``s_max`` the distance along that ray up to which the ICP stays in a capturable set, i.e. the
*exit distance* of the ray from that set (a corner of the set beyond the ray does not count):

B0 (no step)
    the ICP must lie in the support polygon (the convex hull of the supporting soles).

B_N (at most N steps; Koolen et al., "Capturability-based analysis and control of legged
locomotion, Part 1", IJRR 2012, Sect. 6)
    the swing foot lifts at the push and may land after the minimum step time ``dt_s``
    anywhere in the step region ``R`` of the stance foot (new sole centre minus stance sole
    centre: ``x`` in ``[-backward, forward]``, lateral ``[min_width, lateral]`` to the swing
    foot's side, no leg crossing), then the other foot steps, and so on. During a stance on
    the sole polygon ``P`` (about its centre) the ICP moves to ``r + (xi - r) exp(omega dt_s)``
    for a CoP ``r`` in ``P``, so the set of ICPs (relative to the stance sole centre) that are
    capturable in exactly ``N`` steps is, with ``e = exp(-omega dt_s)`` and Minkowski sums::

        C_0 = P,    C_N = (1 - e) P  +  e (R + C_(N-1))  =  P + sum_{k=1..N} e^k R_k

    (``R_k`` the step region of the k-th step's stance foot, left and right alternating; the
    sole polygons combine since ``a P + b P = (a + b) P`` for a convex ``P``). For a round
    sole of radius ``r_max`` and a round step region of radius ``l_max`` this is the paper's
    recursion ``d_N = (d_(N-1) - r_max + l_max) e + r_max``, ``d_0 = r_max``, i.e.
    ``d_N = r_max + l_max (e + ... + e^N)`` and ``d_inf = r_max + l_max e / (1 - e)``
    (Eqs. 29-31 of the paper). B_N is the exit distance of the ray from the union of the
    support polygon and every ``C_k`` (``k <= N``, either foot as the stance foot, placed
    where it stands now); B1 = B_1 and B-infinity the limit ``N -> inf``. By construction
    ``B0 <= B1 <= B-infinity``, and all grow with the step region.

Everything is geometry (numpy): the robot's model gives the CoM, the soles and the step limits
(:class:`StepLimits`, :func:`default_step_limits`, overridable per robot).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from hidyn.errors import ConfigurationError, ModelError

if TYPE_CHECKING:
    from hidyn.model.robot import Robot

__all__ = ["GRAVITY", "CaptureBounds", "Sole", "StepLimits", "capture_bounds", "convex_hull",
           "default_step_limits", "exit_distance", "robot_step_limits", "support_polygon"]

GRAVITY = 9.81  # [m/s^2]


# ----------------------------------------------------------------- geometry
def convex_hull(points: ArrayLike) -> NDArray[np.float64]:
    """Convex hull of 2-D points, counter-clockwise, no repeated end point (monotone chain).

    Raises:
        ConfigurationError: fewer than 3 points not all on one line.
    """
    # a few soles' corners, every tick of a step: Python floats, not numpy, for them
    pts = sorted({(x, y) for x, y in np.asarray(points, dtype=float)[:, :2].tolist()})

    def cross(o, a, b) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list = []
    for p in pts[::-1]:
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    hull = np.array(lower[:-1] + upper[:-1], dtype=float).reshape(-1, 2)
    if hull.shape[0] < 3:
        raise ConfigurationError(f"support polygon is degenerate: {[list(p) for p in pts]}")
    return hull


def _unit(direction_deg: float) -> NDArray[np.float64]:
    t = math.radians(direction_deg)
    return np.array([math.cos(t), math.sin(t)])


def ray_interval(point: ArrayLike, direction_deg: float,
                 polygon: ArrayLike) -> tuple[float, float] | None:
    """The interval ``[a, b]`` of ``s`` for which ``point + s u`` lies in a convex polygon
    (``u`` the unit vector of ``direction_deg``), or None when the line misses it."""
    p = np.asarray(point, dtype=float)[:2]
    u = _unit(direction_deg)
    poly = np.asarray(polygon, dtype=float)
    lo, hi = -np.inf, np.inf
    for k in range(poly.shape[0]):
        a, b = poly[k], poly[(k + 1) % poly.shape[0]]
        normal = np.array([b[1] - a[1], a[0] - b[0]])  # outward for a counter-clockwise polygon
        inside = float(normal @ (a - p))  # >= 0 when p is on the inner side
        rate = float(normal @ u)
        scale = 1e-12 * float(np.linalg.norm(normal))
        if abs(rate) <= scale:
            if inside < -scale:
                return None
        elif rate > 0:
            hi = min(hi, inside / rate)
        else:
            lo = max(lo, inside / rate)
    if lo > hi:
        return None
    return float(lo), float(hi)


def exit_distance(point: ArrayLike, direction_deg: float, polygon: ArrayLike) -> float:
    """Distance [m] from ``point`` along ``direction_deg`` to the edge of a convex polygon.

    Args:
        point: (2,) a point inside the polygon [m].
        direction_deg: ray direction [deg], 0 = +x, 90 = +y.
        polygon: (k, 2) vertices, counter-clockwise.

    Returns:
        The distance; 0 if the point is outside or on the edge.
    """
    span = ray_interval(point, direction_deg, polygon)
    if span is None or span[0] > 0.0 or span[1] < 0.0:
        return 0.0
    return span[1]


def covered_distance(point: ArrayLike, direction_deg: float,
                     polygons: Sequence[ArrayLike]) -> float:
    """The largest ``s`` [m] such that the whole segment from ``point`` to ``point + s u`` lies
    in the union of convex ``polygons`` (0 when ``point`` is in none of them)."""
    spans = sorted(s for p in polygons if (s := ray_interval(point, direction_deg, p)) is not None)
    reach = 0.0
    started = False
    for lo, hi in spans:
        if lo > reach + 1e-12:
            if not started:
                continue
            break
        if hi >= 0.0:
            started = True
            reach = max(reach, hi)
    return reach if started else 0.0


def minkowski_sum(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """Convex hull of the Minkowski sum of two convex polygons (k, 2), counter-clockwise."""
    pa, pb = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return convex_hull((pa[:, None, :] + pb[None, :, :]).reshape(-1, 2))


def _box(x0: float, x1: float, y0: float, y1: float) -> NDArray[np.float64]:
    return np.array([[x1, y1], [x0, y1], [x0, y0], [x1, y0]])


# -------------------------------------------------------------- step limits
@dataclass(frozen=True)
class StepLimits:
    """Where and how fast the robot can step (Koolen et al. 2012: ``l_max``, ``dt_s``).

    The step region: the new sole centre relative to the stance sole centre, in the stance
    sole's heading (world axes for soles that point forward).

    Attributes:
        forward: [m] largest step forward.
        backward: [m] largest step backward.
        lateral: [m] largest sideways distance between the sole centres (to the swing foot's
            own side).
        min_width: [m] smallest sideways distance between the sole centres (no leg crossing).
        min_step_time: [s] shortest time from lifting a foot to landing it (``dt_s``).

    Raises:
        ConfigurationError: a value that is not a finite number, a non-positive forward
            reach or step time, a negative backward reach or width, ``lateral <= min_width``.
    """

    forward: float
    backward: float
    lateral: float
    min_width: float
    min_step_time: float

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if (isinstance(value, bool) or not isinstance(value, int | float)
                    or not math.isfinite(value)):
                raise ConfigurationError(f"step limit {f.name!r} must be a finite number, "
                                         f"got {value!r}")
        if self.forward <= 0 or self.min_step_time <= 0:
            raise ConfigurationError(f"step limits: forward and min_step_time must be > 0, got "
                                     f"{self.forward} m, {self.min_step_time} s")
        if self.backward < 0 or self.min_width < 0:
            raise ConfigurationError(f"step limits: backward and min_width must be >= 0, got "
                                     f"{self.backward} m, {self.min_width} m")
        if self.lateral <= self.min_width:
            raise ConfigurationError(f"step limits: lateral ({self.lateral} m) must exceed "
                                     f"min_width ({self.min_width} m)")

    def region(self, side: float) -> NDArray[np.float64]:
        """The step region (4, 2) [m] of the swing foot on the ``side`` (+1 left, -1 right)
        of the stance foot, counter-clockwise."""
        y0, y1 = (self.min_width, self.lateral) if side > 0 else (-self.lateral, -self.min_width)
        return _box(-self.backward, self.forward, y0, y1)

    def to_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any], base: StepLimits | None,
                     context: str = "") -> StepLimits:
        """``base`` with the entries of ``values`` replaced (``base`` None: ``values`` must
        give them all).

        Raises:
            ConfigurationError: an unknown key or an invalid value (``context`` in front).
        """
        where = f"{context}: " if context else ""
        if not isinstance(values, Mapping):
            raise ConfigurationError(f"{where}step limits must be an object with keys "
                                     f"{[f.name for f in dataclasses.fields(cls)]}, "
                                     f"got {values!r}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known - {k for k in values if k.endswith("_note")})
        if unknown:
            raise ConfigurationError(f"{where}unknown step limits {unknown}; known: "
                                     f"{sorted(known)}")
        given = {k: v for k, v in values.items() if k in known}
        if base is None and set(given) != known:
            raise ConfigurationError(f"{where}step limits {sorted(known - set(given))} are "
                                     "missing and cannot be derived from the legs")
        try:
            return cls(**given) if base is None else dataclasses.replace(base, **given)
        except ConfigurationError as e:
            raise ConfigurationError(f"{where}{e}") from e


#: the default step region as fractions of the leg length (hip to knee to ankle): forward,
#: backward and the sideways reach beyond the standing width
STEP_REACH_FRACTIONS = {"forward": 0.5, "backward": 0.3, "lateral": 0.3}
#: [m] the gap kept between the soles' inner edges at the smallest width
SOLE_GAP = 0.02


def robot_step_limits(robot: Robot) -> StepLimits:
    """The step limits of ``robot``: those it was given (``robot.step_limit_values``, e.g. its
    JSON's ``"step_limits"``), the others :func:`default_step_limits`.

    Raises:
        ConfigurationError: an unknown or invalid step limit (with the robot's name), or
            missing ones on a robot whose legs give no defaults (no hip-knee-ankle chain).
    """
    values = robot.step_limit_values
    context = f"Robot {robot.name!r}"
    names = {f.name for f in dataclasses.fields(StepLimits)}
    if isinstance(values, Mapping) and names <= set(values):
        return StepLimits.from_mapping(values, None, context)
    try:
        base = default_step_limits(robot)
    except ModelError as e:
        raise ConfigurationError(f"{context}: no step limits given and none from its legs "
                                 f"({e})") from e
    return StepLimits.from_mapping(values, base, context)


def default_step_limits(robot: Robot) -> StepLimits:
    """Step limits from the leg geometry of ``robot`` in its reference posture.

    With ``L`` the shorter leg's length (thigh plus shank, hip to knee to ankle joint) and
    ``w`` the standing width (sole centre to sole centre): forward ``0.5 L``, backward
    ``0.3 L``, lateral ``w + 0.3 L``, min_width the larger of ``w / 2`` and a sole's width
    plus 2 cm, and the step time ``sqrt(L / g)`` (swing times scale as ``sqrt(L / g)``
    between legs of different length: 0.29 s for a 0.8 m leg).
    """
    model = robot.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, robot.reference_q)
    lengths, centres, widths = [], [], []
    for side in ("left", "right"):
        chain, knee, _ = robot._leg_chain(side)
        hip, mid, ankle = (data.oMi[chain[i]].translation for i in (0, knee, min(knee + 1,
                                                                                 len(chain) - 1)))
        lengths.append(float(np.linalg.norm(mid - hip) + np.linalg.norm(ankle - mid)))
        sole = robot.contact(f"{side}_foot")
        centres.append(data.oMf[model.getFrameId(sole.frame)].translation[:2].copy())
        widths.append(sole.width)
    leg = min(lengths)
    width = float(np.linalg.norm(centres[0] - centres[1]))
    f = STEP_REACH_FRACTIONS
    return StepLimits(forward=f["forward"] * leg, backward=f["backward"] * leg,
                      lateral=width + f["lateral"] * leg,
                      min_width=max(0.5 * width, max(widths) + SOLE_GAP),
                      min_step_time=float(np.sqrt(leg / GRAVITY)))


# ------------------------------------------------------------------- bounds
@dataclass(frozen=True)
class Sole:
    """A sole that can be the stance foot of a step.

    Attributes:
        name: contact name.
        centre: (2,) sole centre on the ground [m].
        polygon: (k, 2) sole polygon about its centre, counter-clockwise [m].
        side: +1 on the robot's left (the other foot steps to its right), -1 on its right.
        other: (k, 2) the other (swing) foot's sole polygon about its centre [m].
    """

    name: str
    centre: tuple[float, float]
    polygon: tuple[tuple[float, float], ...]
    side: float
    other: tuple[tuple[float, float], ...]


@dataclass(frozen=True)
class CaptureBounds:
    """The capture bounds of a robot at rest (see the module doc).

    Attributes:
        mass: [kg] total mass.
        com_height: [m] CoM height over the soles.
        com_xy: (2,) CoM ground projection [m].
        polygon: (k, 2) support polygon, counter-clockwise [m].
        gravity: [m/s^2].
        soles: the feet that may be the stance foot of the first step (for B1, B-infinity).
        step_limits: the step region and time (None: no stepping bounds).
    """

    mass: float
    com_height: float
    com_xy: tuple[float, float]
    polygon: tuple[tuple[float, float], ...]
    gravity: float = GRAVITY
    soles: tuple[Sole, ...] = ()
    step_limits: StepLimits | None = None

    def __post_init__(self) -> None:
        if self.mass <= 0 or self.com_height <= 0 or self.gravity <= 0:
            raise ConfigurationError(f"LIP bound needs mass, CoM height and gravity > 0, got "
                                     f"{self.mass}, {self.com_height}, {self.gravity}")

    @property
    def omega(self) -> float:
        """LIP natural frequency sqrt(g / z) [1/s]."""
        return float(np.sqrt(self.gravity / self.com_height))

    def distance(self, direction_deg: float) -> float:
        """d(u) [m]: CoM projection to the support polygon's edge along the direction."""
        return exit_distance(self.com_xy, direction_deg, self.polygon)

    def impulse(self, direction_deg: float) -> float:
        """B0 = m omega d(u) [N s]."""
        return self.mass * self.omega * self.distance(direction_deg)

    def _regions(self, n_steps: int | None) -> list[NDArray[np.float64]]:
        """The world-frame sets ``C_k`` (k = 1..N) of every stance foot; N = None: until the
        next step adds less than a micrometre."""
        limits = self.step_limits
        if limits is None or not self.soles:
            raise ConfigurationError("the stepping bounds need the soles and the step limits")
        e = math.exp(-self.omega * limits.min_step_time)
        reach = max(limits.forward, limits.backward, limits.lateral)
        out = []
        for sole in self.soles:
            polys = (np.asarray(sole.polygon), np.asarray(sole.other))
            soles_so_far = np.zeros((1, 2))  # sum_{j<k} e^j (1 - e) P_j (every stance sole)
            steps_so_far = np.zeros((1, 2))  # sum_{j<=k} e^j R_j
            k = 0
            while n_steps is None or k < n_steps:
                k += 1
                stance_side = sole.side if k % 2 == 1 else -sole.side  # of step k's stance
                soles_so_far = minkowski_sum(soles_so_far,
                                             e ** (k - 1) * (1.0 - e) * polys[(k - 1) % 2])
                steps_so_far = minkowski_sum(steps_so_far, e ** k * limits.region(-stance_side))
                last = e ** k * polys[k % 2]  # the sole the robot stops on
                region = minkowski_sum(minkowski_sum(soles_so_far, last), steps_so_far)
                out.append(region + np.asarray(sole.centre))
                if n_steps is None and e ** k * reach < 1e-6:
                    break
                if k > 10_000:  # e close to 1: the region does not converge
                    raise ConfigurationError(f"the N-step capture region does not converge "
                                             f"(exp(-omega dt_s) = {e:.6f})")
        return out

    def step_distance(self, direction_deg: float, n_steps: int | None = 1) -> float:
        """s_max(u) [m] with at most ``n_steps`` steps (None: any number)."""
        return covered_distance(self.com_xy, direction_deg,
                                [np.asarray(self.polygon), *self._regions(n_steps)])

    def step_impulse(self, direction_deg: float, n_steps: int | None = 1) -> float:
        """B_N = m omega s_max(u) [N s]: B1 for ``n_steps=1``, B-infinity for None."""
        return self.mass * self.omega * self.step_distance(direction_deg, n_steps)

    def bounds(self, direction_deg: float) -> tuple[float, float, float]:
        """(B0, B1, B-infinity) [N s] in ``direction_deg``."""
        return (self.impulse(direction_deg), self.step_impulse(direction_deg, 1),
                self.step_impulse(direction_deg, None))


def sole_polygon(robot: Robot, data: pin.Data, contact: str,
                 margin: float = 0.0) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(sole centre (3,), corners (4, 3)) of ``contact`` in the world [m], the sole less
    ``margin`` [m] on each side, after ``pin.framesForwardKinematics`` filled ``data``."""
    c = robot.contact(contact)
    oMf = data.oMf[robot.model.getFrameId(c.frame)]
    hx, hy = 0.5 * c.length - margin, 0.5 * c.width - margin
    if hx <= 0 or hy <= 0:
        raise ConfigurationError(f"a CoP margin of {margin} m leaves nothing of the sole "
                                 f"{contact!r} ({c.length} x {c.width} m)")
    corners = np.array([[hx, hy, 0.0], [-hx, hy, 0.0], [-hx, -hy, 0.0], [hx, -hy, 0.0]])
    return oMf.translation.copy(), corners @ oMf.rotation.T + oMf.translation


def support_polygon(robot: Robot, q: ArrayLike, contacts: Sequence[str],
                    margin: float = 0.0) -> NDArray[np.float64]:
    """Convex hull (k, 2) of the sole corners of ``contacts`` at configuration ``q`` [m], each
    sole less ``margin`` [m] on each side."""
    model = robot.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, np.asarray(q, dtype=float))
    corners = [sole_polygon(robot, data, name, margin)[1] for name in contacts]
    return convex_hull(np.concatenate(corners))


def capture_bounds(robot: Robot, q: ArrayLike | None = None,
                   contacts: Sequence[str] | None = None, *, com_xy: ArrayLike | None = None,
                   margin: float = 0.0, step_limits: StepLimits | None = None,
                   gravity: float = GRAVITY) -> CaptureBounds:
    """The capture bounds of ``robot`` standing at ``q`` on ``contacts``.

    Args:
        robot: the model (mass, CoM and soles from it).
        q: configuration (default: the reference posture).
        contacts: supporting contacts (default: all of the robot's); the stance foot of the
            first step is one of them, the other foot of the robot steps.
        com_xy: (2,) CoM ground projection to use instead of the model's at ``q`` [m].
        margin: [m] taken off each side of every sole (a CoP margin).
        step_limits: default: the robot's (:func:`robot_step_limits`; None, without the
            stepping bounds, for a robot whose legs give none and that was given none).
        gravity: [m/s^2].

    Raises:
        ConfigurationError: unknown contacts, a margin that leaves no sole, a degenerate
            support polygon, a CoM not above the soles.
    """
    model = robot.model
    q = np.asarray(robot.reference_q if q is None else q, dtype=float)
    names = robot.check_contact_names([c.name for c in robot.contacts] if contacts is None
                                      else list(contacts))
    if not names:
        raise ConfigurationError("capture bounds need at least one supporting contact")
    data = model.createData()
    com = pin.centerOfMass(model, data, q)
    pin.framesForwardKinematics(model, data, q)
    soles = {name: sole_polygon(robot, data, name, margin) for name in ("left_foot", "right_foot")
             if name in [c.name for c in robot.contacts]}
    for name in names:
        if name not in soles:
            soles[name] = sole_polygon(robot, data, name, margin)
    ground = float(np.mean([soles[n][0][2] for n in names]))
    polygon = convex_hull(np.concatenate([soles[n][1] for n in names]))
    xy = com[:2].copy() if com_xy is None else np.asarray(com_xy, dtype=float)[:2]
    def local(name: str) -> tuple[tuple[float, float], ...]:
        centre, corners = soles[name]
        return tuple(map(tuple, convex_hull(corners[:, :2] - centre[:2])))

    stance = []
    if "left_foot" in soles and "right_foot" in soles:
        for name, other, side in (("left_foot", "right_foot", 1.0),
                                  ("right_foot", "left_foot", -1.0)):
            if name in names:
                centre = soles[name][0]
                stance.append(Sole(name, (float(centre[0]), float(centre[1])), local(name), side,
                                   local(other)))
    limits = step_limits
    if limits is None:
        try:
            limits = robot_step_limits(robot)
        except ConfigurationError:
            if robot.step_limit_values:
                raise
            limits = None
    return CaptureBounds(float(robot.total_mass), float(com[2] - ground),
                         (float(xy[0]), float(xy[1])), tuple(map(tuple, polygon)), gravity,
                         tuple(stance), limits)
