"""Every scenario for several controllers side by side: ``hidyn compare [--quick] [--out F]``.

Runs each scenario of :data:`hidyn.experiments.registry.SCENARIOS` under the same conditions
and seed for each controller and prints one Markdown table of the headline metrics (and
writes the full metrics as JSON with ``--out``). A long run: minutes, not part of the tests.
"""

from __future__ import annotations

import argparse
import json

from hidyn.errors import HidynError
from hidyn.experiments.argtypes import nonnegative_int
from hidyn.experiments.registry import SCENARIOS, run_scenario

COLUMNS = (
    ("fell", "fell", "{}"),
    ("max_com_deviation_m", "max CoM dev [mm]", "{:.1f}", 1e3),
    ("recovery_time_s", "recovery [s]", "{:.2f}"),
    ("min_cop_margin_m", "min CoP margin [mm]", "{:.1f}", 1e3),
    ("max_foot_slip_m", "slip [mm]", "{:.1f}", 1e3),
    ("cop_prediction_error_m", "CoP pred. err [mm]", "{:.1f}", 1e3),
    ("com_rmse_m", "CoM RMSE [mm]", "{:.1f}", 1e3),
    ("max_torque_jump_nm", "torque jump [N m]", "{:.2f}"),
    ("solve_ms", "cycle median/p99 [ms]", None),
    ("realtime_factor", "RT factor", "{:.2f}"),
)


def _cell(metrics: dict, column) -> str:
    key, _label, fmt, *scale = column
    value = metrics.get(key)
    if value is None:
        return "-"
    if key == "solve_ms":
        return f"{value['median']:.2f} / {value['p99']:.2f}"
    if isinstance(value, bool):
        return "yes" if value else "no"
    return fmt.format(value * (scale[0] if scale else 1.0))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="hidyn compare", description=__doc__)
    parser.add_argument("--controllers", default="hidyn,baseline")
    parser.add_argument("--scenarios", default=",".join(SCENARIOS))
    parser.add_argument("--conditions", default="real", choices=["real", "ideal"])
    parser.add_argument("--seed", type=nonnegative_int, default=0)
    parser.add_argument("--quick", action="store_true", help="2 s per scenario")
    parser.add_argument("--out", help="write all metrics to this JSON file")
    args = parser.parse_args(argv)
    rows, everything = [], {}
    for name in args.scenarios.split(","):
        for controller in args.controllers.split(","):
            try:
                m = run_scenario(name, controller=controller, conditions=args.conditions,
                                 seed=args.seed, duration=2.0 if args.quick else None).metrics
            except HidynError as e:
                m = {"error": str(e)}
            everything[f"{name}/{controller}"] = m
            rows.append((name, controller, m))
    header = "| scenario | controller | " + " | ".join(c[1] for c in COLUMNS) + " |"
    print(header)
    print("|" + "---|" * (len(COLUMNS) + 2))
    for name, controller, m in rows:
        if "error" in m:
            print(f"| {name} | {controller} | error: {m['error']} |")
            continue
        print(f"| {name} | {controller} | " + " | ".join(_cell(m, c) for c in COLUMNS) + " |")
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(everything, fh, indent=2, default=str)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
