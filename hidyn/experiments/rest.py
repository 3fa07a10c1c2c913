"""Survival of a pushed robot: back at rest, and staying so, judged from the plant's true state.

Used by ``hidyn run push`` and by the envelope sweep (:mod:`hidyn.studies.envelope`, which
says why "not fallen when the episode ends" is not enough); :mod:`hidyn.studies.survival`
re-exports it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hidyn.errors import ConfigurationError

__all__ = ["RestCriteria", "RestMonitor"]


@dataclass(frozen=True)
class RestCriteria:
    """When a pushed robot counts as back at rest, and when it has certainly fallen.

    All quantities are the plant's true state (never the estimate).

    Attributes:
        com_speed: [m/s] CoM speed below which the robot is at rest.
        base_angular_speed: [rad/s] pelvis angular speed below which it is at rest.
        pelvis_tilt_deg: [deg] pelvis tilt from upright allowed at rest.
        sole_tilt_deg: [deg] tilt of every sole in ``soles`` allowed at rest (feet flat).
        sole_lift: [m] rise of every sole over its height at the start allowed at rest.
        hold: [s] the rest must last this long, uninterrupted, after the push has ended.
        fail_pelvis_tilt_deg, fail_sole_tilt_deg, fail_sole_lift: beyond any of these the
            robot has fallen for a balance without stepping (the episode stops there: a
            foot tipped over 15 degrees or a pelvis over 25 degrees never came back to rest
            in any run we watched, and the tumbling after it costs most of the run's time).
    """

    com_speed: float = 0.02
    base_angular_speed: float = 0.05
    pelvis_tilt_deg: float = 10.0
    sole_tilt_deg: float = 2.0
    sole_lift: float = 0.005
    hold: float = 2.0
    fail_pelvis_tilt_deg: float = 25.0
    fail_sole_tilt_deg: float = 15.0
    fail_sole_lift: float = 0.05

    def __post_init__(self) -> None:
        values = dataclasses.asdict(self)
        bad = {k: v for k, v in values.items() if not (np.isfinite(v) and v > 0)}
        if bad:
            raise ConfigurationError(f"rest criteria must be finite and > 0, got {bad}")


class RestMonitor:
    """Judges survival tick by tick from a loop's plant (a ``stop`` callback of ``loop.run``).

    Args:
        loop: a reset :class:`~hidyn.experiments.loop.ClosedLoop` (duck-typed: ``plant``,
            ``tick``, ``dt``).
        soles: sole frames that must stay flat and down (the supporting feet).
        after: [s] the end of the disturbance; the rest window cannot start before it.
        criteria: thresholds.
        stop_when_survived: end the run as soon as the rest has held for ``criteria.hold``.

    Attributes:
        survived: the rest held for ``hold`` seconds after ``after`` (final once True).
        failed: a reason once the robot has fallen (beyond the fail thresholds).
        rest_since: [s] start of the current rest window (None when not at rest).
        survived_at: [s] time the verdict "survived" was reached.
    """

    def __init__(self, loop, soles: Sequence[str], after: float,
                 criteria: RestCriteria = RestCriteria(), stop_when_survived: bool = True) -> None:
        if not soles:
            raise ConfigurationError("the rest monitor needs at least one sole frame")
        self.loop = loop
        self.soles = tuple(soles)
        self.after = float(after)
        self.criteria = criteria
        self.stop_when_survived = stop_when_survived
        self.sole_height0 = {f: float(loop.plant.sole_pose(f).translation[2]) for f in self.soles}
        self.rest_since: float | None = None
        self.survived = False
        self.survived_at: float | None = None
        self.failed = ""
        self.last_time = 0.0
        self._prepared: tuple[int, tuple[bool, str]] | None = None  # (plant tick, _sample())
        self._sites: tuple[object, np.ndarray | None] = (None, None)  # (plant, its sole sites)
        self._quantities = np.zeros(2 + 2 * len(self.soles))

    def prepare(self, loop=None) -> None:
        """Sample the true state of the tick just run ahead of the call that judges it (the
        same numbers: the parallel loop does it while the controller computes)."""
        if not (self.survived or self.failed):
            self._prepared = (self.loop.plant.tick, self._sample())

    def _read(self, plant) -> np.ndarray:
        """[pelvis R[2, 2], pelvis angular speed squared, then (R[2, 2], height) per sole]."""
        out = self._quantities
        # a MuJoCo plant gives them in one compiled pass; another plant (a test's scripted
        # one) through true_q, true_v and sole_pose
        if self._sites[0] is not plant:
            fast = hasattr(plant, "rest_quantities") and hasattr(plant, "sole_sites")
            self._sites = (plant, plant.sole_sites(self.soles) if fast else None)
        sites = self._sites[1]
        if sites is not None:
            return plant.rest_quantities(sites, out)
        q, v = plant.true_q(), plant.true_v()
        # the pelvis's R[2, 2] from its unit quaternion (x, y, z, w) = q[3:7], as Eigen's
        # toRotationMatrix computes it: 1 - (2x x + 2y y)
        x, y = float(q[3]), float(q[4])
        out[0] = 1.0 - ((x + x) * x + (y + y) * y)
        wx, wy, wz = float(v[3]), float(v[4]), float(v[5])
        out[1] = wx * wx + wy * wy + wz * wz
        for k, f in enumerate(self.soles):
            pose = plant.sole_pose(f)
            out[2 + 2 * k] = pose.rotation[2, 2]
            out[3 + 2 * k] = pose.translation[2]
        return out

    def _sample(self) -> tuple[bool, str]:
        """(at rest now, fall reason or "")."""
        c, plant = self.criteria, self.loop.plant
        r = self._read(plant)
        pelvis = math.degrees(math.acos(min(max(float(r[0]), -1.0), 1.0)))
        if pelvis > c.fail_pelvis_tilt_deg:
            return False, f"pelvis tilted by {pelvis:.0f} degrees (> {c.fail_pelvis_tilt_deg:g})"
        rest = pelvis <= c.pelvis_tilt_deg
        for k, f in enumerate(self.soles):
            # = np.degrees(np.arccos(np.clip(r22, -1, 1))) without np.clip's ~3 us on a scalar
            tilt = math.degrees(float(np.arccos(min(max(float(r[2 + 2 * k]), -1.0), 1.0))))
            lift = float(r[3 + 2 * k]) - self.sole_height0[f]
            if tilt > c.fail_sole_tilt_deg:
                return False, f"sole {f} tipped by {tilt:.0f} degrees (> {c.fail_sole_tilt_deg:g})"
            if lift > c.fail_sole_lift:
                return False, f"sole {f} lifted by {lift * 100:.0f} cm (> {c.fail_sole_lift * 100:g})"
            rest = rest and tilt <= c.sole_tilt_deg and lift <= c.sole_lift
        if rest:  # (speeds compared squared: no square roots)
            vc = plant.com_velocity()
            rest = (float(r[1]) <= c.base_angular_speed ** 2
                    and float(vc @ vc) <= c.com_speed ** 2)
        return rest, ""

    def __call__(self, loop=None) -> str:
        """Update with the tick just run; a non-empty string ends the run (fell or survived)."""
        t = self.loop.tick * self.loop.dt  # time at the end of the tick just run
        self.last_time = t
        if self.survived or self.failed:
            return "at rest" if self.survived and self.stop_when_survived else self.failed
        prepared, self._prepared = self._prepared, None
        rest, fail = (prepared[1] if prepared is not None and prepared[0] == self.loop.plant.tick
                      else self._sample())
        if fail:
            self.failed = fail
            return fail
        if not rest:
            self.rest_since = None
            return ""
        if self.rest_since is None:
            self.rest_since = t
        if t - max(self.rest_since, self.after) >= self.criteria.hold - 1e-9:
            self.survived, self.survived_at = True, t
            return "at rest" if self.stop_when_survived else ""
        return ""

    def verdict(self) -> dict:
        """The judgement as plain fields of a result row."""
        if self.survived:
            text = (f"at rest from {max(self.rest_since or 0.0, self.after):.2f} s for "
                    f"{self.criteria.hold:g} s")
        elif self.failed:
            text = f"fell: {self.failed}"
        else:
            text = (f"not at rest for {self.criteria.hold:g} s by {self.last_time:.2f} s"
                    + (f" (at rest since {self.rest_since:.2f} s)" if self.rest_since is not None
                       else ""))
        return {"survived": bool(self.survived and not self.failed), "judgement": text,
                "rest_since_s": self.rest_since if self.survived else None}
