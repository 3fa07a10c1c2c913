"""Strict-priority hierarchical QP cascade (Herzog et al. 2014, Sect. II-B).

Pure linear algebra: numpy arrays in, a typed solution out; nothing robotic is imported here.

Example:
    >>> import numpy as np
    >>> from hidyn.hqp import Level, solve_hierarchy
    >>> top = Level(A=np.array([[1.0, 0.0]]), a=np.array([-1.0]))  # y0 <= 1
    >>> low = Level(B=np.eye(2), b=np.array([-3.0, -2.0]))          # y = (3, 2) if possible
    >>> solve_hierarchy([top, low], n=2).y.round(6)
    array([1., 2.])
"""

from hidyn.hqp.backends import BACKENDS, available_backends, make_backend
from hidyn.hqp.cascade import HierarchicalSolver, solve_hierarchy
from hidyn.hqp.level import Level
from hidyn.hqp.solution import HierarchySolution, LevelResult, LevelStatus

__all__ = [
    "BACKENDS",
    "HierarchicalSolver",
    "HierarchySolution",
    "Level",
    "LevelResult",
    "LevelStatus",
    "available_backends",
    "make_backend",
    "solve_hierarchy",
]
