"""Every scenario for several controllers (or robots) side by side:
``hidyn compare [--robot R[,R2...]] [--balance paper|lqr|dcm] [--quick | --duration S] [--out F]``.

Runs each scenario of :data:`hidyn.experiments.registry.SCENARIOS` under the same conditions
and seed for each robot and controller and prints one Markdown table of the headline metrics
(and writes the full metrics as JSON with ``--out``). ``--robot`` gives the table of one robot
(or several, one block of rows each); without it, the default robot. A long run: minutes, not
part of the tests (the robot x scenario matrix test runs short versions).
"""

from __future__ import annotations

import argparse
import json

from hidyn.controller.balance import (
    BALANCE_LAWS,
    COP_REGIONS,
    DEFAULT_BALANCE,
    DEFAULT_COP_REGION,
    DEPRECATED_BALANCE,
    DEPRECATED_COP_REGION,
)
from hidyn.errors import HidynError
from hidyn.experiments.argtypes import nonnegative_int, positive_float, renamed
from hidyn.experiments.registry import SCENARIOS, run_scenario
from hidyn.experiments.scenarios import ScenarioOptions

COLUMNS = (
    ("fell", "stood", None),
    ("max_com_deviation_m", "max CoM dev [mm]", "{:.1f}", 1e3),
    ("recovery_time_s", "recovery [s]", "{:.2f}"),
    ("min_true_cop_margin_m", "min true CoP margin [mm]", "{:.1f}", 1e3),
    ("min_measured_cop_margin_m", "min measured CoP margin [mm]", "{:.1f}", 1e3),
    ("max_foot_slip_m", "slip [mm]", "{:.1f}", 1e3),
    ("cop_prediction_error_m", "CoP pred. err [mm]", "{:.1f}", 1e3),
    ("com_rmse_m", "CoM RMSE [mm]", "{:.1f}", 1e3),
    ("torque_step_nm", "torque step median/max [N m]", None),
    ("torque_saturation", "saturated joints", None),
    ("solve_ms", "cycle median/p99 [ms]", None),
    ("deadline_misses", "ticks > 1 ms", None),
    ("realtime_factor", "RT factor", "{:.2f}"),
)


def _cell(metrics: dict, column) -> str:
    key, _label, fmt, *scale = column
    value = metrics.get(key)
    if key == "fell":
        if not value:
            return "yes"
        t = metrics.get("fall_time_s")
        return f"**fell** at {t:.2f} s" if t is not None else "**fell**"
    if value is None:
        return "-"
    if key == "solve_ms":
        return f"{value['median']:.2f} / {value['p99']:.2f}"
    if key == "torque_step_nm":
        return f"{value['median']:.1f} / {value['max']:.0f}"
    if key == "torque_saturation":
        joints = value.get("joints") or {}
        return str(len(joints)) if joints else "0"
    if key == "deadline_misses":
        ticks = round(1e3 * metrics.get("duration_s", 0.0)) or 1
        return f"{100.0 * value / ticks:.0f} %"
    if isinstance(value, bool):
        return "yes" if value else "no"
    return fmt.format(value * (scale[0] if scale else 1.0))


def table(rows: list[tuple[str, str, str, dict]]) -> list[str]:
    """Markdown lines of (robot, scenario, controller, metrics) rows."""
    lines = ["| robot | scenario | controller | " + " | ".join(c[1] for c in COLUMNS) + " |",
             "|" + "---|" * (len(COLUMNS) + 3)]
    for robot, name, controller, m in rows:
        if "error" in m:
            lines.append(f"| {robot} | {name} | {controller} | error: {m['error']} |")
            continue
        lines.append(f"| {robot} | {name} | {controller} | "
                     + " | ".join(_cell(m, c) for c in COLUMNS) + " |")
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="hidyn compare", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--robot", default=ScenarioOptions.robot,
                        help="robot name or JSON file; several separated by commas")
    parser.add_argument("--controllers", default="hidyn,baseline",
                        help="comma-separated: hidyn, baseline (default hidyn,baseline)")
    parser.add_argument("--balance", default=DEFAULT_BALANCE, choices=list(BALANCE_LAWS),
                        type=renamed("--balance", DEPRECATED_BALANCE),
                        help="hidyn's momentum feedback, as 'hidyn run --balance': lqr "
                             "(default), dcm or paper (the paper's PD)")
    parser.add_argument("--cop-region", default=DEFAULT_COP_REGION, choices=list(COP_REGIONS),
                        type=renamed("--cop-region", DEPRECATED_COP_REGION),
                        help="as 'hidyn run --cop-region': octagon (default) or box")
    parser.add_argument("--scenarios", default=",".join(SCENARIOS))
    parser.add_argument("--conditions", default="real", choices=["real", "ideal"])
    parser.add_argument("--seed", type=nonnegative_int, default=0)
    length = parser.add_mutually_exclusive_group()
    length.add_argument("--quick", action="store_true", help="2 s per scenario")
    length.add_argument("--duration", type=positive_float,
                        help="simulated time per scenario [s] (default: each scenario's own)")
    parser.add_argument("--out", help="write all metrics to this JSON file")
    args = parser.parse_args(argv)
    duration = 2.0 if args.quick else args.duration
    rows, everything = [], {}
    for robot in args.robot.split(","):
        for name in args.scenarios.split(","):
            for controller in args.controllers.split(","):
                try:
                    m = run_scenario(name, robot=robot, controller=controller,
                                     conditions=args.conditions, seed=args.seed,
                                     duration=duration, balance=args.balance,
                                     cop_region=args.cop_region).metrics
                except HidynError as e:
                    m = {"error": str(e)}
                label = m.get("robot", robot)
                everything[f"{label}/{name}/{controller}"] = m
                rows.append((label, name, controller, m))
                if args.out:  # progress while a long table runs
                    print(table([rows[-1]])[-1], flush=True)
    if args.out:
        print()
    print("\n".join(table(rows)))
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(everything, fh, indent=2, default=str)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
