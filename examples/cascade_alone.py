"""The strict-priority cascade on its own: three levels over three variables, no robot.

Each level holds inequalities ``A y + a <= 0`` and equalities ``B y + b = 0`` (Eqs. 3-4 of
Herzog et al. 2014). The cascade solves the levels in priority order: each minimises its own
slacks (Eq. 5) while keeping every level above at its optimum. Here

1. "limits" (hard): ``y0 + y1 + y2 = 1`` and ``0 <= y_i <= 0.6``;
2. "task": ``y0 = 0.9``, which the limits do not allow: the best it can get is ``y0 = 0.6``,
   a slack of 0.3;
3. "regulariser": ``y = (0, 0.35, 0.35)``, weighted 100 on ``y0``. It cannot move ``y0``
   (that would cost level 2), however large its weight; it only shares what is left,
   ``y1 + y2 = 0.4``, evenly: ``y1 = y2 = 0.2``.

The script prints each level's slacks (those of weighted rows weighted: 100 x 0.6 = 60) and,
for contrast, the answer of one weighted least-squares problem with the same rows and no
priorities: there the regulariser pulls ``y0`` to 0, away from the task, and the sum of the
limits is broken.

    python examples/cascade_alone.py
"""

from __future__ import annotations

import argparse

import numpy as np

from hidyn.hqp import Level, solve_hierarchy


def levels() -> list[Level]:
    """The three levels, highest priority first."""
    limits = Level(
        A=np.vstack([np.eye(3), -np.eye(3)]),  # y - 0.6 <= 0 and -y <= 0
        a=np.concatenate([np.full(3, -0.6), np.zeros(3)]),
        B=np.ones((1, 3)), b=np.array([-1.0]),  # y0 + y1 + y2 - 1 = 0
        name="limits",
    )
    task = Level(B=np.array([[1.0, 0.0, 0.0]]), b=np.array([-0.9]), name="task")  # y0 = 0.9
    regulariser = Level(B=np.eye(3), b=-np.array([0.0, 0.35, 0.35]),
                        W=np.array([100.0, 1.0, 1.0]),  # row weights (Eq. 5)
                        name="regulariser")
    return [limits, task, regulariser]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--backend", default="daqp", help="QP back-end (daqp, proxqp, quadprog)")
    args = parser.parse_args(argv)

    hierarchy = levels()
    solution = solve_hierarchy(hierarchy, n=3, backend=args.backend)
    print(solution.summary())
    print(f"\ny = {np.array2string(solution.y, precision=6)}")
    for k, level in enumerate(solution.levels, start=1):
        # v: inequality slacks max(0, A y + a) (Eq. 6); w: equality residuals B y + b (Eq. 7)
        print(f"level {k} {level.name:<12} max slack {level.max_residual:.3e}  "
              f"v = {np.array2string(level.v, precision=6)}  "
              f"w = {np.array2string(level.w, precision=6)}")

    # the same rows in one weighted least-squares problem (the inequalities left out, as they
    # hold there anyway): no level is protected from the others
    rows = np.vstack([lv.B for lv in hierarchy])
    rhs = -np.concatenate([lv.b for lv in hierarchy])
    flat = np.linalg.lstsq(rows, rhs, rcond=None)[0]
    print(f"\nwithout priorities: y = {np.array2string(flat, precision=6)}")
    for k, level in enumerate(hierarchy, start=1):
        slack = max(np.abs(level.B @ flat + level.b).max(initial=0.0),
                    (level.A @ flat + level.a).max(initial=0.0))
        print(f"level {k} {level.name:<12} max slack {slack:.3e}")
    return 0 if solution.ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
