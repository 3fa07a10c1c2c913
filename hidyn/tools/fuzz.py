"""Fuzz run of the cascade: many random hierarchies checked against independent solvers.

Run: ``hidyn fuzz [--cases 10000] [--seed 0] [--reference-every 10] [--json]``
(or ``python -m hidyn.tools.fuzz``).

Every case is a random hierarchy of the kinds the property tests draw (equalities, inequalities,
mixed, empty, contradictory inequality pairs, rank-deficient equalities; weighted or not; real or
small-integer data, the latter for exact ties and dependent rows). Each case is solved by
:class:`hidyn.hqp.HierarchicalSolver` and checked:

* **failure**: an exception, a level not solved, or a non-finite y;
* **invariants**: every level's slacks ``(w, v)`` are the ones at the final y (Eqs. 6-7) and
  ``v >= 0``;
* **naive** (every case): the per-level ``(w, v)`` equal those of the straightforward cascade
  :func:`hidyn.testing.naive_cascade.solve_hierarchy_naive` (SVD + one DAQP QP per level);
* **reference** (every k-th case): the per-level ``(w, v)`` equal those of the full-space
  CVXPY/Clarabel reference of :mod:`hidyn.testing.hqp_reference` (needs cvxpy: the
  ``reference`` extra).

A mismatch is a max-abs difference above ``rel * (1 + ||all weighted data||_F)`` (default
``rel = 1e-5``, the tolerance of ``tests/test_hqp_properties.py``). Cases where the naive
cascade or the reference itself fails are counted, not judged.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from hidyn.errors import HidynError
from hidyn.experiments.argtypes import nonnegative_int, positive_float, positive_int
from hidyn.hqp import HierarchicalSolver, Level

KINDS = ("eq", "ineq", "mixed", "empty", "infeasible_pairs", "rank_deficient_eq")


def random_hierarchy(rng: np.random.Generator, max_levels: int = 6, max_n: int = 8
                     ) -> tuple[int, list[Level], list[dict]]:
    """A random hierarchy with the structure of the property tests' ``hierarchies()``.

    Returns:
        (n, levels, specs): the number of variables, the levels, and each level's structure.
    """
    n = int(rng.integers(1, max_n + 1))
    count = int(rng.integers(1, max_levels + 1))
    integer = bool(rng.integers(0, 2))

    def mat(rows: int, cols: int) -> np.ndarray:
        if integer:
            return rng.integers(-2, 3, (rows, cols)).astype(float)
        return rng.standard_normal((rows, cols))

    levels, specs = [], []
    for k in range(count):
        kind = KINDS[int(rng.integers(0, len(KINDS)))]
        p = m = pairs = 0
        rank: int | None = None
        if kind == "eq":
            p = int(rng.integers(1, n + 3))
        elif kind == "rank_deficient_eq":
            p = int(rng.integers(1, n + 4))
            rank = int(rng.integers(0, max(0, min(p, n) - 1) + 1))
        elif kind == "ineq":
            m = int(rng.integers(1, 2 * n + 3))
        elif kind == "mixed":
            p = int(rng.integers(1, n + 2))
            m = int(rng.integers(1, 2 * n + 2))
            if rng.integers(0, 2):
                rank = int(rng.integers(0, max(0, min(p, n) - 1) + 1))
        elif kind == "infeasible_pairs":
            pairs = int(rng.integers(1, n + 1))
            m = int(rng.integers(0, n + 1))
            if rng.integers(0, 2):
                p = int(rng.integers(1, n + 1))
        weighted = bool(rng.integers(0, 2))
        spec = {"kind": kind, "p": p, "m": m, "rank": rank, "pairs": pairs, "weighted": weighted}
        specs.append(spec)
        name = f"L{k}:{kind}"
        if kind == "empty":
            levels.append(Level(name=name))
            continue
        kw: dict = {}
        if p:
            if rank is not None:
                B = mat(p, rank) @ mat(rank, n) if rank else np.zeros((p, n))
            else:
                B = mat(p, n)
            kw.update(B=B, b=2.0 * mat(p, 1)[:, 0])
            if weighted:
                kw["W"] = rng.uniform(0.3, 3.0, p)
        rows_A, rows_a = [], []
        if m:
            rows_A.append(mat(m, n))
            rows_a.append(-np.abs(mat(m, 1)[:, 0]) + 0.5 * mat(m, 1)[:, 0])
        if pairs:
            idx = rng.integers(0, n, pairs)
            E = np.eye(n)[idx]
            c = mat(pairs, 1)[:, 0]
            d = np.abs(mat(pairs, 1)[:, 0]) + 0.5
            rows_A += [E, -E]  # y_i <= c and y_i >= c + d: contradictory
            rows_a += [-c, c + d]
        if rows_A:
            A = np.vstack(rows_A)
            kw.update(A=A, a=np.concatenate(rows_a))
            if weighted:
                kw["V"] = rng.uniform(0.3, 3.0, A.shape[0])
        levels.append(Level(name=name, **kw))
    return n, levels, specs


def data_norm(levels: list[Level]) -> float:
    """Frobenius norm of all weighted data of the hierarchy."""
    total = 0.0
    for lv in levels:
        for x in (lv.A, lv.a, lv.B, lv.b):
            total += float(np.sum(np.asarray(x) ** 2))
    return float(np.sqrt(total))


def slacks_at(levels: list[Level], y: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per level ``(w, v) = (B̄ y + b̄, max(0, Ā y + ā))`` at y (Eqs. 6-7)."""
    out = []
    for lv in levels:
        w = lv.B @ y + lv.b if lv.num_equalities else np.zeros(0)
        v = np.maximum(lv.A @ y + lv.a, 0.0) if lv.num_inequalities else np.zeros(0)
        out.append((w, v))
    return out


def slack_error(got: list[tuple[np.ndarray, np.ndarray]],
                want: list[tuple[np.ndarray, np.ndarray]]) -> float:
    """Largest max-abs difference of (w, v) over the levels."""
    err = 0.0
    for (wg, vg), (ww, vw) in zip(got, want):
        if wg.size:
            err = max(err, float(np.abs(wg - ww).max()))
        if vg.size:
            err = max(err, float(np.abs(vg - vw).max()))
    return err


def _load_reference():
    """``reference_hierarchy`` and its error of :mod:`hidyn.testing.hqp_reference`, or
    (None, None) without CVXPY (``pip install hidyn[reference]``)."""
    try:
        from hidyn.testing.hqp_reference import ReferenceError as RefError
        from hidyn.testing.hqp_reference import reference_hierarchy
    except ImportError:  # cvxpy missing
        return None, None
    return reference_hierarchy, RefError


@dataclass
class FuzzReport:
    """Figures of a fuzz run (all error figures are max-abs on the slacks (w, v))."""

    cases: int = 0
    seed: int = 0
    backend: str = "daqp"
    rel_tol: float = 1e-5
    failures: int = 0
    invariant_violations: int = 0
    naive_checked: int = 0
    naive_mismatches: int = 0
    naive_unavailable: int = 0
    naive_wrong: int = 0  # naive disagreed, the CVXPY reference sided with the cascade
    reference_checked: int = 0
    reference_mismatches: int = 0
    reference_unavailable: int = 0
    max_error_naive: float = 0.0  # over the cases where the naive cascade was not shown wrong
    max_error_reference: float = 0.0
    max_relative_error: float = 0.0  # error / (1 + ||data||_F), over both comparisons
    time_s: float = 0.0
    examples: list[dict] = field(default_factory=list)  # first few bad cases, to reproduce

    @property
    def mismatches(self) -> int:
        return self.naive_mismatches + self.reference_mismatches + self.invariant_violations


def run(cases: int = 10_000, seed: int = 0, reference_every: int = 10, backend: str = "daqp",
        rel_tol: float = 1e-5, max_levels: int = 6, max_n: int = 8) -> FuzzReport:
    """Fuzz the cascade; see the module doc for what is checked.

    Args:
        cases: number of random hierarchies.
        seed: seed of the generator (case k is reproducible from (seed, k)).
        reference_every: also compare with the CVXPY reference on every k-th case (0: never).
        backend: QP back-end of the cascade.
        rel_tol: comparison tolerance relative to ``1 + ||data||_F``.
        max_levels, max_n: size of the hierarchies.
    """
    reference, ref_error = _load_reference() if reference_every else (None, None)
    from hidyn.testing.naive_cascade import solve_hierarchy_naive

    report = FuzzReport(seed=seed, backend=backend, rel_tol=rel_tol)
    start = time.perf_counter()
    solvers: dict[int, HierarchicalSolver] = {}
    for k in range(cases):
        rng = np.random.default_rng([seed, k])
        n, levels, specs = random_hierarchy(rng, max_levels, max_n)
        scale = 1.0 + data_norm(levels)
        tol = rel_tol * scale
        report.cases += 1
        bad = ""
        if n not in solvers:
            solvers[n] = HierarchicalSolver(n, backend=backend)
        try:
            sol = solvers[n].solve(levels)
        except HidynError as e:
            sol, bad = None, f"exception {type(e).__name__}: {e}"
        if sol is not None and not (sol.ok and np.isfinite(sol.y).all()):
            bad = "not solved: " + sol.summary()
        if bad:
            report.failures += 1
            _example(report, k, n, specs, bad)
            continue
        got = [(lv.w, lv.v) for lv in sol.levels]
        # invariants: the reported slacks are the ones at the final y
        inv = slack_error(got, slacks_at(levels, sol.y))
        if inv > tol or any((lv.v < 0).any() for lv in sol.levels):
            report.invariant_violations += 1
            _example(report, k, n, specs, f"slacks differ from those at y by {inv:.3e}")
        try:
            y_naive = solve_hierarchy_naive(levels, n)
        except HidynError:
            report.naive_unavailable += 1
        else:
            err = slack_error(got, slacks_at(levels, y_naive))
            report.naive_checked += 1
            verdict = "agree"
            if err > tol:
                # arbitrate with the full-space reference: the naive cascade's plain DAQP calls
                # are the least robust solver here (degenerate, unregularised slack QPs)
                verdict = _arbitrate(reference, ref_error, levels, n, got, tol)
                if verdict == "cascade right":
                    report.naive_wrong += 1
                else:
                    report.naive_mismatches += 1
                    _example(report, k, n, specs, f"naive cascade differs by {err:.3e} (tol {tol:.3e});"
                             f" reference: {verdict}")
            if verdict != "cascade right":  # errors of the cascade, not of the naive solver
                report.max_error_naive = max(report.max_error_naive, err)
                report.max_relative_error = max(report.max_relative_error, err / scale)
        if reference is not None and k % reference_every == 0:
            try:
                ref = reference(levels, n)
            except ref_error:
                report.reference_unavailable += 1
            else:
                want = [(r.w, r.v) for r in ref.levels]
                err = slack_error(got, want)
                report.reference_checked += 1
                report.max_error_reference = max(report.max_error_reference, err)
                report.max_relative_error = max(report.max_relative_error, err / scale)
                if err > tol:
                    report.reference_mismatches += 1
                    _example(report, k, n, specs, f"CVXPY reference differs by {err:.3e} (tol {tol:.3e})")
        elif reference is None and reference_every and k % reference_every == 0:
            report.reference_unavailable += 1
    report.time_s = time.perf_counter() - start
    return report


def _arbitrate(reference, ref_error, levels, n, got, tol) -> str:
    if reference is None:
        return "unavailable"
    try:
        ref = reference(levels, n)
    except ref_error:
        return "failed"
    err = slack_error(got, [(r.w, r.v) for r in ref.levels])
    return "cascade right" if err <= tol else f"cascade differs by {err:.3e}"


def _example(report: FuzzReport, k: int, n: int, specs: list[dict], what: str) -> None:
    if len(report.examples) < 10:
        report.examples.append({"case": k, "n": n, "specs": specs, "problem": what})


def format_report(report: FuzzReport) -> str:
    """The human-readable summary printed by ``hidyn fuzz``."""
    r = report
    lines = [
        f"fuzz: {r.cases} random hierarchies (seed {r.seed}, backend {r.backend}) in {r.time_s:.1f} s",
        f"  tolerance        {r.rel_tol:g} * (1 + ||data||_F), max-abs on (w, v) per level",
        f"  failures         {r.failures}  (exception, level not solved or non-finite y)",
        f"  invariants       {r.invariant_violations} violations",
        (f"  vs naive cascade {r.naive_mismatches} mismatches / {r.naive_checked} checked"
        f" ({r.naive_unavailable} where the naive cascade failed, {r.naive_wrong} where it was wrong"
        f" by the CVXPY reference); max error {r.max_error_naive:.3e}"),
        (f"  vs CVXPY ref.    {r.reference_mismatches} mismatches / {r.reference_checked} checked"
        f" ({r.reference_unavailable} unavailable); max error {r.max_error_reference:.3e}"),
        f"  max error / (1 + ||data||)  {r.max_relative_error:.3e}",
        f"  mismatches total {r.mismatches}",
    ]
    for ex in r.examples:
        lines.append(f"  case {ex['case']} (n={ex['n']}): {ex['problem'][:200]}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """``hidyn fuzz``: returns 0 when there was no failure and no mismatch, else 1."""
    parser = argparse.ArgumentParser(prog="hidyn fuzz", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cases", type=nonnegative_int, default=10_000, help="random hierarchies (default 10000)")
    parser.add_argument("--seed", type=nonnegative_int, default=0)
    parser.add_argument("--reference-every", type=nonnegative_int, default=10,
                        help="compare with the CVXPY reference every k-th case (0: never; default 10)")
    parser.add_argument("--backend", default="daqp")
    parser.add_argument("--rel-tol", type=positive_float, default=1e-5)
    parser.add_argument("--max-levels", type=positive_int, default=6)
    parser.add_argument("--max-n", type=positive_int, default=8)
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = parser.parse_args(argv)
    if args.cases < 0 or args.reference_every < 0 or args.max_n < 1 or args.max_levels < 1:
        parser.error("--cases and --reference-every must be >= 0, --max-n and --max-levels >= 1")
    report = run(args.cases, args.seed, args.reference_every, args.backend, args.rel_tol,
                 args.max_levels, args.max_n)
    if args.json:
        print(json.dumps({**asdict(report), "mismatches": report.mismatches}, indent=2))
    else:
        print(format_report(report))
    return 0 if report.failures == 0 and report.mismatches == 0 else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
