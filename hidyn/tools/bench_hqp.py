"""Benchmark of the cascade on a Table III-shaped hierarchy against the straightforward version.

Run: ``hidyn bench hqp [--ticks N] [--backend daqp]`` (or ``python benchmarks/bench_hqp.py``).
Prints median, p99 and max per solve for both, measured in the same run, and their ratio.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from hidyn.hqp import HierarchicalSolver
from hidyn.testing.naive_cascade import solve_hierarchy_naive
from hidyn.tools.machine import format_machine_header, machine_header
from hidyn.tools.synthetic import Table3LikeProblem
from hidyn.tools.timing import HEADER, TimingStats, time_calls


def run(ticks: int = 3000, backend: str = "daqp", seed: int = 0, active_joints: int = 3) -> dict:
    """Time both cascades on the same drifting sequence; returns the figures as a dict."""
    problem = Table3LikeProblem(seed=seed, active_joints=active_joints)
    sequence = [problem.levels() for _ in range(ticks)]
    solver = HierarchicalSolver(problem.n, backend=backend, start_from_previous=True)
    fast = TimingStats.from_samples(f"hidyn cascade ({backend}, from last tick)",
                                    time_calls(solver.solve, sequence))
    cold_solver = HierarchicalSolver(problem.n, backend=backend)
    cold = TimingStats.from_samples(f"hidyn cascade ({backend}, from y = 0)",
                                    time_calls(cold_solver.solve, sequence))
    naive_n = min(ticks, 1000)
    naive = TimingStats.from_samples(
        "straightforward cascade (np SVD + DAQP)",
        time_calls(lambda levels: solve_hierarchy_naive(levels, problem.n), sequence[:naive_n]),
    )
    # agreement on a sample of ticks
    err = 0.0
    qps = []
    for levels in sequence[:: max(1, ticks // 50)]:
        sol = cold_solver.solve(levels)
        qps.append(sol.qp_solves)
        err = max(err, float(np.abs(sol.y - solve_hierarchy_naive(levels, problem.n)).max()))
    inequalities = sum(lv.num_inequalities for lv in sequence[0])
    return {
        "problem": {"n": problem.n, "levels": len(sequence[0]), "inequalities": inequalities,
                    "equalities": [lv.num_equalities for lv in sequence[0]]},
        "hidyn": fast.as_dict(),
        "straightforward": naive.as_dict(),
        "ratio_median": naive.median / fast.median,
        "ratio_p99": naive.p99 / fast.p99,
        "max_abs_difference_y": err,
        "mean_qp_solves_per_tick": float(np.mean(qps)),
        "hidyn_from_zero": cold.as_dict(),
        "machine": machine_header(),
        "_rows": [fast.row(), cold.row(), naive.row()],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="hidyn bench hqp", description=__doc__)
    parser.add_argument("--ticks", type=int, default=3000)
    parser.add_argument("--backend", default="daqp")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--active-joints", type=int, default=3)
    parser.add_argument("--json", help="also write the figures to this file")
    args = parser.parse_args(argv)
    out = run(args.ticks, args.backend, args.seed, args.active_joints)
    p = out["problem"]
    print(format_machine_header(out["machine"]))
    print(f"Table III-shaped hierarchy: n = {p['n']}, {p['levels']} levels, equalities {p['equalities']}, "
          f"{p['inequalities']} inequality rows")
    print(HEADER)
    for row in out.pop("_rows"):
        print(row)
    print(f"speed-up (straightforward / hidyn): median {out['ratio_median']:.1f}x, p99 {out['ratio_p99']:.1f}x")
    print(f"QPs per tick (mean) {out['mean_qp_solves_per_tick']:.2f}; max |y - y_straightforward| "
          f"{out['max_abs_difference_y']:.2e}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
