"""Every log array and the metrics of a few closed-loop runs, saved and compared bit for bit.

A change meant to leave the simulation's physics alone must leave these unchanged: run
``dump`` on the tree before and after (``PYTHONPATH`` picks the tree) and ``compare`` the two
files. The cases: ``push`` (real conditions, 2 s), ``push`` ideal (1.5 s), ``push`` with the
paper's estimator (1.5 s), ``push`` with random faults (2 s), ``track`` (1 s), ``stepping``
(2 s), ``push`` with the baseline controller (1 s); with ``--cases designed`` the designed
feedbacks' runs instead (:data:`DESIGNED_CASES`). The metrics compared leave out timing
(``realtime_factor``, ``deadline_misses``, ``solve_ms_*``, ...) and what is derived from it
(``health``, ``status``); the logs leave out the controller's step times.

    PYTHONPATH=/path/to/old python benchmarks/sim_logs.py dump old.npz
    PYTHONPATH=$PWD python benchmarks/sim_logs.py dump new.npz
    python benchmarks/sim_logs.py compare old.npz new.npz
    PYTHONPATH=$PWD python benchmarks/sim_logs.py dump --processes 2 two.npz
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np

from hidyn.controller.balance import BALANCE_LAWS

#: the paper's PD, by the name the tree on the path knows ("pd" before it was "paper")
PAPER = "paper" if "paper" in BALANCE_LAWS else "pd"
#: the cases (the hidyn pushes with the paper's PD, as ``hidyn run --balance paper``)
CASES = [("push", {"duration": 2.0, "balance": PAPER}),
         ("push", {"duration": 1.5, "conditions": "ideal", "balance": PAPER}),
         ("push", {"duration": 1.5, "estimator": "imu_integration", "balance": PAPER}),
         ("push", {"duration": 2.0, "faults": "random", "balance": PAPER}),
         ("track", {"duration": 1.0}), ("stepping", {"duration": 2.0}),
         ("push", {"duration": 1.0, "controller": "baseline"})]
#: ``--cases designed``: the designed momentum feedbacks (``--balance lqr|dcm``), a push near
#: the back-diagonal envelope, the board and the switch to one foot
DESIGNED_CASES = [("push", {"duration": 3.0, "balance": "lqr"}),
                  ("push", {"duration": 3.0, "balance": "lqr", "impulse": 36.0,
                            "direction": 135.0}),
                  ("push", {"duration": 2.0, "balance": "dcm"}),
                  ("board", {"duration": 2.0, "balance": "lqr"}),
                  ("single-support", {"duration": 7.0, "balance": "lqr"})]
_TIMING = {"realtime_factor", "deadline_misses", "wall_s", "finished_at", "setup_s", "health",
           "status"}


def _timing(key: str) -> bool:
    return key in _TIMING or "time" in key or "_ms" in key


def dump(path: str, processes: int = 1, cases: str = "default") -> None:
    from hidyn.experiments.registry import run_scenario
    from hidyn.experiments.scenarios import ScenarioOptions

    arrays, metrics = {}, {}
    for name, options in (DESIGNED_CASES if cases == "designed" else CASES):
        tag = name + "-" + "-".join(f"{k}={v}" for k, v in options.items())
        result = run_scenario(name, ScenarioOptions(**options, processes=processes))
        metrics[tag] = {k: v for k, v in result.metrics.items() if not _timing(k)}
        for key, value in result.loop.log.arrays().items():
            if key not in ("step_time", "step_cpu_time"):
                arrays[f"{tag}/{key}"] = np.asarray(value)
        print(tag, "ticks", result.loop.log.n, "processes", result.loop.processes_used,
              result.loop.parallel_fallback, flush=True)
    np.savez(path, **arrays)
    with open(path + ".json", "w", encoding="utf-8") as f:
        json.dump(metrics, f, default=str, indent=1, sort_keys=True)


def _dump_files(path: str) -> tuple[str, str]:
    """The ``.npz`` and ``.json`` of a dump given with or without the ``.npz`` suffix."""
    npz = path if path.endswith(".npz") else path + ".npz"
    for meta in (path + ".json", npz[:-4] + ".json"):
        if os.path.exists(meta):
            return npz, meta
    return npz, path + ".json"


def compare(old: str, new: str) -> int:
    (old_npz, old_json), (new_npz, new_json) = _dump_files(old), _dump_files(new)
    a, b = np.load(old_npz), np.load(new_npz)
    with open(old_json, encoding="utf-8") as f:
        metrics_a = json.load(f)
    with open(new_json, encoding="utf-8") as f:
        metrics_b = json.load(f)
    differing, worst = 0, 0.0
    for key in sorted(set(a.files) | set(b.files)):
        if key not in a.files or key not in b.files or a[key].shape != b[key].shape:
            print(f"missing or reshaped: {key}")
            differing += 1
        elif not np.array_equal(a[key], b[key], equal_nan=True):
            diff = float(np.nanmax(np.abs(a[key].astype(float) - b[key].astype(float))))
            print(f"differs: {key} (max abs {diff:.3g})")
            differing, worst = differing + 1, max(worst, diff)
    for tag in sorted(set(metrics_a) | set(metrics_b)):
        x, y = metrics_a.get(tag, {}), metrics_b.get(tag, {})
        for key in sorted(set(x) | set(y)):
            if x.get(key) != y.get(key):
                print(f"metric differs: {tag} {key}: {x.get(key)} vs {y.get(key)}")
                differing += 1
    print(f"{len(a.files)} log arrays and the metrics of {len(metrics_a)} runs: {differing} "
          f"differ (largest log difference {worst:.3g})")
    return 1 if differing else 0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    dumper = sub.add_parser("dump")
    dumper.add_argument("path")
    dumper.add_argument("--processes", type=int, choices=(1, 2), default=1,
                        help="2: the two-process loop where it applies (the others fall back)")
    dumper.add_argument("--cases", choices=("default", "designed"), default="default",
                        help="designed: the designed feedbacks' runs (DESIGNED_CASES)")
    cmp = sub.add_parser("compare")
    cmp.add_argument("old")
    cmp.add_argument("new")
    args = parser.parse_args()
    if args.command == "dump":
        dump(args.path, args.processes, args.cases)
    else:
        raise SystemExit(compare(args.old, args.new))


if __name__ == "__main__":
    main()
