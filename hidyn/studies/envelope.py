"""The balance envelope: largest survived push impulse per direction, next to the LIP bound.

Capture-point bound (linear inverted pendulum, Pratt et al. 2006): with the CoM at height
``z`` over the ground and ``omega = sqrt(g / z)``, the instantaneous capture point is
``xi = x + v / omega``. An impulse ``J`` [N s] on the resting robot of mass ``m`` changes the
CoM velocity by ``J / m``, so the robot can stop without stepping only while ``xi`` stays in
the support polygon::

    J_max(u) = m omega d(u)

with ``d(u)`` the distance from the CoM ground projection to the polygon edge along the unit
direction ``u`` (the exit distance of that ray, not the farthest corner's projection). The
polygon is the convex hull of the sole corners of the active contacts. Next to this bound B0
the envelope gives the stepping bounds B1 (one step) and B-infinity (any number of steps,
Koolen et al. 2012) from the robot's step limits; all three come from
:mod:`hidyn.model.capturability`, the one definition the scenarios use as well.

Flywheel bound (Pratt et al. 2006, Sect. IV): a body that can be spun against the rest (here
the robot's root body, the pelvis with its mass above the hips, turned by the hip joints) moves
the centroidal moment pivot ``tau / (m g)`` beyond the CoP while it turns. Spun bang-bang with
``+tau_max`` for ``T1`` and ``-tau_max`` for ``T1`` (it ends at rest, turned by its angle
limit ``theta_max = tau_max T1^2 / I``), it moves the capture limit out by::

    Delta(u) = tau_max / (m g) (1 - exp(-omega T1))^2,    T1 = sqrt(I(u) theta_max / tau_max)

with ``I(u)`` its inertia about the horizontal axis normal to ``u`` through its pivot;
``J_fw(u) = m omega (d(u) + Delta(u))``. As ``tau_max`` grows, ``Delta -> I theta_max / (m z)``:
the angle limit, not the torque, bounds what a flywheel adds.

The measured envelope is a bisection on the impulse per direction; each bisection step is one
independent episode (see :mod:`hidyn.studies.sweep`), so rounds of steps run in parallel over
directions and controllers, and finished episodes are found again in the result store.

Survival (:class:`~hidyn.studies.survival.RestCriteria`, ``RestMonitor``): an episode survives
only if, after the push has ended, the robot comes back to rest (CoM speed, base angular speed,
pelvis tilt, soles flat and down, all read from the plant's true state) and stays at rest for
``hold`` seconds without interruption; not having fallen when the episode ends is not enough.
Episodes stop as soon as the verdict is certain (rest held, or fallen), so the duration is only
an upper bound.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from hidyn.errors import ConfigurationError
from hidyn.model.capturability import (
    GRAVITY,
    CaptureBounds,
    capture_bounds,
    convex_hull,
    exit_distance,
    support_polygon,
)
from hidyn.model.robots import Robot
from hidyn.studies.survival import RestCriteria, RestMonitor
from hidyn.studies.sweep import DEFAULT_CONTROLLER

__all__ = ["Bisection", "EnvelopeConfig", "Flywheel", "LIPBound", "RestCriteria", "RestMonitor",
           "capture_point_bound", "convex_hull", "directions", "envelope_document",
           "exit_distance", "model_bound", "root_flywheel", "run_envelope", "support_polygon",
           "survived"]

# -------------------------------------------------------------------- bound
@dataclass(frozen=True)
class Flywheel:
    """A body spun against the rest of the robot to change its angular momentum.

    Attributes:
        inertia: (3, 3) rotational inertia [kg m^2] about its pivot, world axes.
        torque: [N m] largest torque that spins it.
        angle: [rad] largest angle it may turn.
    """

    inertia: tuple[tuple[float, float, float], ...]
    torque: float
    angle: float

    def __post_init__(self) -> None:
        inertia = np.asarray(self.inertia, dtype=float)
        if inertia.shape != (3, 3) or not np.all(np.isfinite(inertia)):
            raise ConfigurationError(f"flywheel inertia must be a finite (3, 3) matrix, got "
                                     f"{self.inertia}")
        if not (self.torque > 0 and self.angle > 0):
            raise ConfigurationError(f"flywheel torque and angle must be > 0, got "
                                     f"{self.torque}, {self.angle}")

    def axis_inertia(self, direction_deg: float) -> float:
        """``I(u)`` [kg m^2] about the horizontal axis normal to the push direction ``u``."""
        t = np.radians(direction_deg)
        axis = np.array([-np.sin(t), np.cos(t), 0.0])  # z x u
        return float(axis @ np.asarray(self.inertia, dtype=float) @ axis)


@dataclass(frozen=True)
class LIPBound(CaptureBounds):
    """Capture bounds of a resting robot (:class:`~hidyn.model.capturability.CaptureBounds`:
    B0 :meth:`impulse`, B1 and B-infinity :meth:`step_impulse`) and its flywheel bound.

    Attributes:
        mass: [kg] total mass of the model.
        com_height: [m] CoM height over the support.
        com_xy: (2,) CoM ground projection [m].
        polygon: (k, 2) support polygon, counter-clockwise [m].
        gravity: [m/s^2].
        soles, step_limits: for the stepping bounds (see ``CaptureBounds``).
        flywheel: the body that can be spun for :meth:`flywheel_impulse` (None: none).
    """

    flywheel: Flywheel | None = None

    def flywheel_extension(self, direction_deg: float) -> float:
        """Delta(u) [m], how far the flywheel moves the capture limit (0 without one)."""
        fw = self.flywheel
        if fw is None:
            return 0.0
        inertia = fw.axis_inertia(direction_deg)
        if inertia <= 0:
            return 0.0
        t1 = float(np.sqrt(inertia * fw.angle / fw.torque))
        return fw.torque / (self.mass * self.gravity) * (1.0 - np.exp(-self.omega * t1)) ** 2

    def flywheel_impulse(self, direction_deg: float) -> float | None:
        """J_fw = m omega (d(u) + Delta(u)) [N s]; None without a flywheel."""
        if self.flywheel is None:
            return None
        d = self.distance(direction_deg)
        if d <= 0:
            return 0.0
        return self.mass * self.omega * (d + self.flywheel_extension(direction_deg))


def capture_point_bound(mass: float, com_height: float, com_xy: ArrayLike,
                        polygon: ArrayLike, direction_deg: float,
                        gravity: float = GRAVITY) -> float:
    """J_max [N s] = m sqrt(g / z) d(direction) for a CoM at rest (see the module doc)."""
    poly = tuple(map(tuple, convex_hull(polygon)))
    xy = np.asarray(com_xy, dtype=float)
    return LIPBound(float(mass), float(com_height), (float(xy[0]), float(xy[1])), poly,
                    gravity).impulse(direction_deg)


#: the flywheel's angle limit [deg] of :func:`model_bound`: the root body may turn this far
#: while it is spun (the rest judgement wants it back within 10 degrees, a fall is 25)
FLYWHEEL_ANGLE_DEG = 20.0


def root_flywheel(robot: Robot, q: ArrayLike | None = None,
                  angle_deg: float = FLYWHEEL_ANGLE_DEG) -> Flywheel | None:
    """The robot's root body as a flywheel: its inertia about the midpoint of the joints that
    carry it (the hips), world axes; torque the sum of those joints' limits.

    Returns:
        None when the root body has no mass or no actuated joint attached to it.
    """
    model = robot.model
    q = np.asarray(robot.reference_q if q is None else q, dtype=float)
    data = model.createData()
    pin.forwardKinematics(model, data, q)
    children = [j for j in range(2, model.njoints) if model.parents[j] == 1]
    body = model.inertias[1]
    if not children or body.mass <= 0:
        return None
    oMroot = data.oMi[1]
    pivot = np.mean([data.oMi[j].translation for j in children], axis=0)
    com = oMroot.act(body.lever)
    rot = oMroot.rotation
    r = com - pivot
    inertia = rot @ body.inertia @ rot.T + body.mass * (float(r @ r) * np.eye(3) - np.outer(r, r))
    limits = np.asarray(robot.torque_limits, dtype=float)
    torque = float(sum(limits[model.idx_vs[j] - 6] for j in children))
    return Flywheel(tuple(map(tuple, inertia)), torque, float(np.radians(angle_deg)))


def model_bound(robot: Robot, support: str = "double", q: ArrayLike | None = None,
                stance: str = "left_foot") -> LIPBound:
    """The LIP bound of the robot model in its reference posture.

    Args:
        robot: the controller's model (mass from it, not from the plant).
        support: "double" (both soles; CoM where the reference posture puts it) or "single"
            (the ``stance`` sole; CoM over the sole centre laterally, as the single-support
            scenario places it, at the reference fore-aft offset).
        q: configuration (default: the robot's reference posture).

    The bound carries the root body as its flywheel (:func:`root_flywheel`) for
    :meth:`LIPBound.flywheel_impulse`.

    Raises:
        ConfigurationError: unknown support.
    """
    q = np.asarray(robot.reference_q if q is None else q, dtype=float)
    if support == "double":
        contacts = [c.name for c in robot.contacts]
    elif support == "single":
        contacts = [stance]
    else:
        raise ConfigurationError(f"support must be 'double' or 'single', got {support!r}")
    com_xy = None
    if support == "single":
        data = robot.model.createData()
        com_xy = pin.centerOfMass(robot.model, data, q)[:2].copy()
        pin.framesForwardKinematics(robot.model, data, q)
        com_xy[1] = data.oMf[robot.frame_id(robot.contact(stance).frame)].translation[1]
    b = capture_bounds(robot, q, contacts, com_xy=com_xy)
    return LIPBound(**{f.name: getattr(b, f.name) for f in dataclasses.fields(b)},
                    flywheel=root_flywheel(robot, q))


def directions(n: int) -> list[float]:
    """``n`` directions [deg] evenly spaced from 0 (forward), counter-clockwise."""
    if n < 1:
        raise ConfigurationError(f"need at least one direction, got {n}")
    return [float(360.0 * k / n) for k in range(n)]


# ---------------------------------------------------------------- bisection
@dataclass(frozen=True)
class Bisection:
    """Bisection of the largest survived impulse on [lo, hi] [N s] in ``steps`` steps."""

    lo: float = 0.0
    hi: float = 40.0
    steps: int = 6

    def trials(self, outcomes: Sequence[bool]) -> tuple[list[float], float, float]:
        """Impulses tested given the survival ``outcomes`` so far, and the bracket.

        Returns:
            (impulses tested or to test next, lo, hi): the list has one more entry than
            ``outcomes`` while steps remain; ``lo`` is the largest impulse known survived.
        """
        lo, hi = self.lo, self.hi
        tested = []
        for k in range(self.steps):
            mid = 0.5 * (lo + hi)
            tested.append(round(mid, 6))
            if k >= len(outcomes):
                break
            if outcomes[k]:
                lo = mid
            else:
                hi = mid
        return tested, lo, hi


# ----------------------------------------------------------------- envelope
@dataclass(frozen=True)
class EnvelopeConfig:
    """What an envelope run measures.

    Attributes:
        controllers: controller keys (see :data:`hidyn.studies.sweep.CONTROLLERS`; default the
            designed LQR with the octagon region, the baseline and the weighted peer).
        support: "double" or "single".
        n_directions: directions evenly spaced from 0 (forward).
        bisection: impulse bracket and steps.
        duration: longest simulated time of an episode [s] (None: 6 s double, 9.5 s single);
            episodes stop once judged, and one not back at rest for ``rest_hold`` seconds
            by then is not survived.
        point: push point.
        seed: sensor-noise seed.
        robot: robot name.
        rest_hold: [s] uninterrupted rest after the push that survival needs.
        monotone_check: after the bisection, impulses ``f * largest survived`` are run for
            each ``f`` here; a fall there means survival is not monotone in the impulse in
            that direction and the entry says so (``monotone`` False, ``not_monotone_at``).
    """

    controllers: tuple[str, ...] = (DEFAULT_CONTROLLER, "baseline", "weighted")
    support: str = "double"
    n_directions: int = 8
    bisection: Bisection = Bisection(0.0, 60.0, 6)
    duration: float | None = None
    point: str = "pelvis"
    seed: int = 0
    robot: str = "sarcos-lower-body"
    rest_hold: float = 2.0
    monotone_check: tuple[float, ...] = (0.5, 0.8)

    def __post_init__(self) -> None:
        if any(not 0.0 < f < 1.0 for f in self.monotone_check):
            raise ConfigurationError(f"monotone_check fractions must lie in (0, 1), got "
                                     f"{self.monotone_check}")

    @classmethod
    def quick(cls, **overrides) -> EnvelopeConfig:
        """4 directions, 3 bisection steps, no monotonicity check."""
        base = cls(n_directions=4, bisection=Bisection(0.0, 60.0, 3), monotone_check=())
        return dataclasses.replace(base, **overrides)

    @property
    def episode_duration(self) -> float:
        if self.duration is not None:
            return self.duration
        return 6.0 if self.support == "double" else 9.5

    @property
    def resolution(self) -> float:
        """Width [N s] of the final bisection bracket."""
        return (self.bisection.hi - self.bisection.lo) / 2 ** self.bisection.steps


def _episode(cfg: EnvelopeConfig, controller: str, direction: float, impulse: float):
    from hidyn.studies.sweep import Episode

    return Episode(sweep="envelope", controller=controller, support=cfg.support,
                   direction_deg=direction, impulse_ns=impulse, point=cfg.point, seed=cfg.seed,
                   duration=cfg.episode_duration, robot=cfg.robot, rest_hold=cfg.rest_hold)


def survived(row: dict) -> bool:
    """The verdict of a result row (rows from before the rest judgement have none: False)."""
    return bool(row.get("survived")) and not row.get("error")


def _chain(cfg: EnvelopeConfig, controller: str, direction: float, done: dict):
    """Replay one bisection chain from stored results: (outcomes, next episode or None)."""
    outcomes: list[bool] = []
    while True:
        tested, _, _ = cfg.bisection.trials(outcomes)
        if len(tested) == len(outcomes):
            return outcomes, None
        episode = _episode(cfg, controller, direction, tested[len(outcomes)])
        row = done.get(episode.id)
        if row is None:
            return outcomes, episode
        outcomes.append(survived(row))


def _checks(cfg: EnvelopeConfig, controller: str, direction: float, lo: float) -> list:
    """The monotonicity-check episodes below the largest survived impulse ``lo``."""
    if lo <= 0:
        return []
    return [_episode(cfg, controller, direction, round(f * lo, 6)) for f in cfg.monotone_check]


def run_envelope(cfg: EnvelopeConfig, store, backend, progress: bool = True) -> list[dict]:
    """Bisect the envelope of every controller, rounds of one episode per chain, then run
    the monotonicity checks of every chain in one more round.

    Args:
        cfg: what to measure.
        store: :class:`hidyn.studies.sweep.ResultStore` (finished episodes are reused).
        backend: :class:`hidyn.studies.sweep.Backend`.

    Returns:
        One entry per (controller, direction): controller, support, direction_deg,
        max_impulse_ns (largest survived), bracket_ns, bound_ns (B0), step_bound_ns (B1),
        steps_bound_ns (B-infinity), ratio_to_bound (to B0), tested
        (impulse, survived, judgement), monotone (None when unchecked), not_monotone_at.
    """
    from hidyn.model.robots import load_robot
    from hidyn.studies.sweep import controller_label, run_episodes

    dirs = directions(cfg.n_directions)
    chains = [(c, d) for c in cfg.controllers for d in dirs]
    for rnd in range(cfg.bisection.steps):
        done = store.by_id()
        todo = [e for c, d in chains if (e := _chain(cfg, c, d, done)[1]) is not None]
        if not todo:
            break
        run_episodes(todo, store, backend, progress=progress,
                     desc=f"envelope batch {rnd + 1} (at most {cfg.bisection.steps})")
    done = store.by_id()
    checks = [e for c, d in chains
              for e in _checks(cfg, c, d, cfg.bisection.trials(_chain(cfg, c, d, done)[0])[1])]
    if checks:
        run_episodes(checks, store, backend, progress=progress, desc="envelope monotonicity")
    bound = model_bound(load_robot(cfg.robot), cfg.support)
    done = store.by_id()
    out = []
    for c, d in chains:
        outcomes, _ = _chain(cfg, c, d, done)
        tested, lo, hi = cfg.bisection.trials(outcomes)
        rows = [done[_episode(cfg, c, d, j).id] for j in tested[:len(outcomes)]]
        check_rows = [done[e.id] for e in _checks(cfg, c, d, lo) if e.id in done]
        j_bound, j_step, j_steps = (bound.bounds(d) if bound.step_limits is not None
                                    else (bound.impulse(d), None, None))
        out.append({"controller": c, "controller_label": controller_label(c),
                    "support": cfg.support, "direction_deg": d, "max_impulse_ns": lo,
                    "bracket_ns": [lo, hi], "resolution_ns": cfg.resolution,
                    "bound_ns": j_bound,
                    "ratio_to_bound": lo / j_bound if j_bound > 0 else None,
                    "flywheel_bound_ns": bound.flywheel_impulse(d),
                    "step_bound_ns": j_step, "steps_bound_ns": j_steps,
                    "tested": [{"impulse_ns": r["impulse_ns"], "survived": survived(r),
                                "judgement": r.get("judgement")} for r in rows + check_rows],
                    "monotone": all(survived(r) for r in check_rows) if check_rows else None,
                    "not_monotone_at": [r["impulse_ns"] for r in check_rows if not survived(r)]})
    return out


def envelope_document(entries: list[dict], cfg: EnvelopeConfig,
                      previous: dict | None = None) -> dict:
    """envelope.json: the entries (merged over earlier runs by controller, support and
    direction) and the bound's model quantities."""
    from hidyn.model.robots import load_robot

    merged = {(e["controller"], e["support"], e["direction_deg"]): e
              for e in (previous or {}).get("directions", [])}
    merged.update({(e["controller"], e["support"], e["direction_deg"]): e for e in entries})
    bounds = dict((previous or {}).get("bounds", {}))
    b = model_bound(load_robot(cfg.robot), cfg.support)
    bounds[cfg.support] = {"mass_kg": b.mass, "com_height_m": b.com_height, "omega_1_s": b.omega,
                           "com_xy_m": list(b.com_xy), "polygon_m": [list(p) for p in b.polygon],
                           "formula": "J_max = m sqrt(g / z_com) d(direction)"}
    if b.step_limits is not None:
        bounds[cfg.support]["step_limits"] = b.step_limits.to_dict()
        bounds[cfg.support]["step_formula"] = (
            "C_0 = P, C_N = (1 - e) P + e (R + C_(N-1)), e = exp(-omega dt_s) (Koolen et al. "
            "2012); B_N = m omega (exit distance of the ray from the union of the support "
            "polygon and C_1..C_N)")
    if b.flywheel is not None:
        fw = b.flywheel
        bounds[cfg.support]["flywheel"] = {
            "body": "root", "inertia_kg_m2": [list(r) for r in fw.inertia],
            "torque_nm": fw.torque, "angle_rad": fw.angle,
            "formula": "J_fw = m omega (d + tau / (m g) (1 - exp(-omega T1))^2), "
                       "T1 = sqrt(I theta / tau)"}
    bisections = dict((previous or {}).get("bisection_by_support", {}))
    bisections[cfg.support] = {"lo_ns": cfg.bisection.lo, "hi_ns": cfg.bisection.hi,
                               "steps": cfg.bisection.steps, "resolution_ns": cfg.resolution,
                               "episode_duration_s": cfg.episode_duration,
                               "rest_hold_s": cfg.rest_hold,
                               "survival": "back at rest (true state: CoM speed, base angular "
                                           "speed, pelvis tilt, soles flat and down) for "
                                           f"{cfg.rest_hold:g} s after the push",
                               "monotone_check": list(cfg.monotone_check)}
    return {"robot": cfg.robot, "point": cfg.point, "seed": cfg.seed,
            "bisection_by_support": bisections,
            "bounds": bounds,
            "directions": sorted(merged.values(), key=lambda e: (e["support"], e["controller"],
                                                                 e["direction_deg"]))}
