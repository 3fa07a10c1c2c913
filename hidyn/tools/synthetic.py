"""Synthetic hierarchies shaped like the paper's stacks, for benchmarks and fuzzing.

:func:`table3_like_sequence` mimics Table III of Herzog et al. (2014) on the 14-DoF robot:
n = 14 + 6 + 12 = 32 variables (joint and base accelerations, two 6-D contact wrenches), five
levels, 6 + 12 equalities on top, ~100 inequality rows of which a few become active, and a slow
drift from tick to tick as in a control loop.
"""

from __future__ import annotations

import numpy as np

from hidyn.hqp import Level


def _two_sided(C: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows of ``lower <= C y <= upper`` in the form ``A y + a <= 0``."""
    return np.vstack((C, -C)), np.concatenate((-upper, lower))


class Table3LikeProblem:
    """A drifting 5-level hierarchy with the dimensions of Table III.

    Args:
        seed: random seed.
        active_joints: how many posture targets lie beyond the joint-acceleration limits (each
            makes one inequality of level 2 active when level 4 is solved).
    """

    n = 32

    def __init__(self, seed: int = 0, active_joints: int = 3) -> None:
        rng = np.random.default_rng(seed)
        self.rng = rng
        nj, nb, nl = 14, 6, 12
        self.nj = nj
        # level 1: Newton-Euler (6 eq) + torque limits (2 x 14) as affine rows in y
        self.B1 = rng.standard_normal((6, self.n))
        self.b1 = rng.standard_normal(6)
        self.Ct = rng.standard_normal((nj, self.n))
        self.ct = rng.standard_normal(nj)
        # level 2: contact (12 eq), CoP (8), friction (8), joint acceleration limits (2 x 14)
        self.B2 = np.hstack((rng.standard_normal((12, nj + nb)), np.zeros((12, nl))))
        self.b2 = 0.1 * rng.standard_normal(12)
        self.Cf = np.hstack((np.zeros((16, nj + nb)), rng.standard_normal((16, nl))))
        self.cf = -np.abs(rng.standard_normal(16)) - 2.0
        self.qdd_max = 10.0
        # level 3: CoM (3 eq); level 4: posture (14 + 6 eq); level 5: force regulariser (12 eq)
        self.B3 = rng.standard_normal((3, self.n))
        self.B4 = np.hstack((np.eye(nj + nb), np.zeros((nj + nb, nl))))
        self.B5 = np.hstack((np.zeros((nl, nj + nb)), np.eye(nl)))
        self.posture_target = rng.uniform(-3.0, 3.0, nj + nb)
        self.posture_target[:active_joints] = 1.5 * self.qdd_max * np.sign(rng.standard_normal(active_joints))
        self.t = 0

    def levels(self) -> list[Level]:
        """The hierarchy of the current tick, then advance the drift by one tick."""
        phase = 0.002 * self.t
        self.t += 1
        drift = 0.05 * np.sin(phase + np.arange(6))
        A1, a1 = _two_sided(self.Ct, np.full(self.nj, -150.0) - self.ct, np.full(self.nj, 150.0) - self.ct)
        E = np.hstack((np.eye(self.nj), np.zeros((self.nj, self.n - self.nj))))
        A2j, a2j = _two_sided(E, np.full(self.nj, -self.qdd_max), np.full(self.nj, self.qdd_max))
        A2 = np.vstack((self.Cf, A2j))
        a2 = np.concatenate((self.cf, a2j))
        target = self.posture_target + 0.2 * np.sin(phase + np.arange(self.posture_target.size))
        return [
            Level(A=A1, a=a1, B=self.B1, b=self.b1 + drift, name="physics"),
            Level(A=A2, a=a2, B=self.B2, b=self.b2, name="contacts"),
            Level(B=self.B3, b=np.array([0.3, -0.2, 0.1]) + drift[:3], name="com"),
            Level(B=self.B4, b=-target, name="posture"),
            Level(B=self.B5, b=np.zeros(12), name="forces"),
        ]
