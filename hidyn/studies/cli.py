"""``hidyn sweep`` and ``hidyn report``.

  hidyn sweep envelope [--controller C] [--support double|single] [--recovery none|step]
                       [--directions N] [--backend local|ray] [--quick] --out DIR
      DIR/results.parquet (every episode) and DIR/envelope.json (per controller and direction:
      direction_deg, max_impulse_ns, bound_ns, ...).
  hidyn sweep grid --directions 0,90 --impulses 5,10 [--points ...] [--model-errors ...]
                   [--seeds ...] [--controllers ...] --out DIR
      every combination as an independent episode, DIR/results.parquet.
  hidyn sweep fig3 --out DIR
      DIR/fig3.json, fig3.npz, fig3.png (reduced vs full solve time, Table I stepping).
  hidyn report DIR
      DIR/report.md with the tables and plots of whatever DIR holds.

Re-running a sweep into the same DIR skips the episodes already in results.parquet.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from hidyn.errors import ConfigurationError, HidynError
from hidyn.experiments.argtypes import nonnegative_int, positive_float, positive_int, renamed
from hidyn.studies.envelope import EnvelopeConfig
from hidyn.studies.sweep import CONTROLLERS, DEFAULT_CONTROLLER, DEPRECATED_CONTROLLERS

#: the envelope's controllers when none is given
DEFAULT_ENVELOPE = EnvelopeConfig().controllers
CONTROLLER_HELP = ("hidyn-BALANCE-REGION[-split|-step] (BALANCE lqr|dcm, REGION octagon|box, "
                   "as 'hidyn run --balance --cop-region'; -split: the demanded CoP also shares "
                   "the load between the soles; -step: it steps when the feet cannot hold the "
                   "push, as 'hidyn run push --recovery step'), hidyn-paper (the paper's PD, "
                   "'hidyn run --balance paper'), baseline or weighted (TSID's set-up as two "
                   "weighted levels)")


def _floats(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def _ints(text: str) -> list[int]:
    return [int(x) for x in _floats(text)]


def _names(text: str) -> list[str]:
    return [x.strip() for x in text.split(",") if x.strip()]


def _controllers(text: str) -> list[str]:
    convert = renamed("--controllers", DEPRECATED_CONTROLLERS)
    names = [convert(x) for x in _names(text)]
    unknown = [x for x in names if x not in CONTROLLERS]
    if unknown:
        raise argparse.ArgumentTypeError(f"unknown controller(s) {', '.join(unknown)}; use "
                                         f"{', '.join(CONTROLLERS)}")
    return names


def _backend_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--backend", default="local", choices=["local", "ray"],
                   help="local process pool (default) or a Ray cluster")
    p.add_argument("--address", help="Ray cluster address (default: start a local one)")
    p.add_argument("--workers", type=positive_int, help="local processes / Ray CPUs (default: all cores)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--out", required=True, help="output directory")


def add_parser(subparsers) -> None:
    """Register ``hidyn sweep`` and ``hidyn report`` on an argparse subparsers object."""
    sweep = subparsers.add_parser("sweep", help="envelope, parameter grids and Fig. 3 timing",
                                  description=__doc__,
                                  formatter_class=argparse.RawDescriptionHelpFormatter)
    sweep.set_defaults(studies_command="sweep")
    kinds = sweep.add_subparsers(dest="sweep_kind", required=True)
    env = kinds.add_parser("envelope", help="largest survived impulse per direction (bisection)")
    env.add_argument("--controller", action="append", choices=list(CONTROLLERS),
                     type=renamed("--controller", DEPRECATED_CONTROLLERS), metavar="C",
                     help=f"controller, repeat for several: {CONTROLLER_HELP} (default: "
                          f"{', '.join(DEFAULT_ENVELOPE)}; on one foot without weighted)")
    env.add_argument("--support", default="double", choices=["double", "single"],
                     help="double (the push scenario, default) or single (single-support)")
    env.add_argument("--recovery", default="none", choices=["none", "step"],
                     help="step: each controller's stepping variant (-step; default "
                          f"{DEFAULT_CONTROLLER}-step), as 'hidyn run push --recovery step'; "
                          "run it into the directory of a standing envelope to see both side "
                          "by side (default none)")
    env.add_argument("--directions", type=positive_int, help="number of directions (default 8, quick 4)")
    env.add_argument("--steps", type=positive_int, help="bisection steps (default 6, quick 3)")
    env.add_argument("--max-impulse", type=positive_float, default=60.0,
                     help="bisection upper end [N s] (default 60)")
    env.add_argument("--min-impulse", type=float, default=0.0,
                     help="bisection lower end [N s] (default 0; an impulse taken as survived: "
                          "the report gives it if every step falls)")
    env.add_argument("--duration", type=positive_float,
                     help="longest simulated time per episode [s] (default 6 double, 9.5 single)")
    env.add_argument("--rest-hold", type=positive_float, default=2.0,
                     help="rest after the push that survival needs [s] (default 2)")
    env.add_argument("--monotone-check", type=_floats,
                     help="fractions of the largest survived impulse re-run to check "
                          "monotonicity (default 0.5,0.8; quick: none; '' for none)")
    env.add_argument("--point", default="pelvis", help="push point (default pelvis; as "
                                                       "'hidyn run --point')")
    env.add_argument("--seed", type=nonnegative_int, default=0, help="sensor-noise seed (default 0)")
    env.add_argument("--robot", default="sarcos-lower-body",
                     help="robot name (default sarcos-lower-body)")
    env.add_argument("--quick", action="store_true", help="4 directions, 3 steps, short runs")
    _backend_options(env)
    grid = kinds.add_parser("grid", help="every combination of scenario parameters")
    grid.add_argument("--controllers", type=_controllers, default=[DEFAULT_CONTROLLER],
                      metavar="C1,C2", help=f"comma-separated controllers: {CONTROLLER_HELP} "
                                            f"(default {DEFAULT_CONTROLLER})")
    grid.add_argument("--support", default="double", choices=["double", "single"],
                      help="double (the push scenario, default) or single (single-support)")
    grid.add_argument("--directions", type=_floats, default=[0.0],
                      help="comma-separated push directions [deg] (default 0)")
    grid.add_argument("--impulses", type=_floats, default=[8.0],
                      help="comma-separated push impulses [N s] (default 8)")
    grid.add_argument("--points", type=_names, default=["pelvis"],
                      help="comma-separated push points (default pelvis)")
    grid.add_argument("--model-errors", type=_floats, default=[0.0],
                      help="relative plant mass errors, e.g. 0,0.1 (default 0)")
    grid.add_argument("--seeds", type=_ints, default=[0], help="comma-separated seeds (default 0)")
    grid.add_argument("--duration", type=positive_float, default=3.0,
                      help="simulated time per episode [s] (default 3)")
    grid.add_argument("--robot", default="sarcos-lower-body",
                      help="robot name (default sarcos-lower-body)")
    _backend_options(grid)
    fig3 = kinds.add_parser("fig3", help="Fig. 3: reduced vs full solve time, Table I stepping")
    fig3.add_argument("--duration", type=positive_float, default=6.0,
                      help="simulated time [s] (default 6)")
    fig3.add_argument("--conditions", default="real", choices=["real", "ideal"],
                      help="real (default) or ideal")
    fig3.add_argument("--seed", type=nonnegative_int, default=0, help="sensor-noise seed (default 0)")
    fig3.add_argument("--repeats", type=positive_int, default=3,
                      help="solves per tick and formulation; the *_best series keep the "
                           "fastest (default 3; 1: one solve, as a controller does)")
    fig3.add_argument("--out", required=True, help="output directory")
    report = subparsers.add_parser("report", help="one Markdown page from a study directory")
    report.set_defaults(studies_command="report")
    report.add_argument("dir", help="directory written by 'hidyn sweep'")


def _monotone(entry: dict) -> str:
    if entry["monotone"] is None:
        return "unchecked"
    return "yes" if entry["monotone"] else f"no, falls at {entry['not_monotone_at']}"


def _stepping(controllers: tuple[str, ...], support: str) -> tuple[str, ...]:
    """The stepping variants of ``controllers`` (``--recovery step``)."""
    from hidyn.studies.sweep import STEPPING

    if support != "double":
        raise ConfigurationError("--recovery step runs the double-support push only "
                                 "(--support double)")
    cannot = [c for c in controllers if c not in STEPPING and f"{c}-step" not in STEPPING]
    if cannot:
        raise ConfigurationError(f"controller(s) {', '.join(cannot)} cannot step; the stepping "
                                 f"ones are {', '.join(STEPPING.values())}")
    return tuple(c if c in STEPPING else f"{c}-step" for c in controllers)


def _envelope(args) -> int:
    from hidyn.studies.envelope import Bisection, EnvelopeConfig, envelope_document, run_envelope
    from hidyn.studies.sweep import ResultStore, make_backend

    controllers = tuple(args.controller or DEFAULT_ENVELOPE)
    if args.recovery == "step":
        controllers = _stepping(tuple(args.controller or (DEFAULT_CONTROLLER,)), args.support)
    if args.support == "single" and "weighted" in controllers:
        if args.controller:
            raise ConfigurationError("the weighted peer is a double-support set-up")
        controllers = tuple(c for c in controllers if c != "weighted")
    base = EnvelopeConfig.quick(support=args.support) if args.quick else EnvelopeConfig(
        support=args.support)
    steps = args.steps or base.bisection.steps
    if not 0.0 <= args.min_impulse < args.max_impulse:
        raise ConfigurationError(f"need 0 <= --min-impulse < --max-impulse, got "
                                 f"{args.min_impulse}, {args.max_impulse}")
    cfg = EnvelopeConfig(controllers=controllers, support=args.support,
                         n_directions=args.directions or base.n_directions,
                         bisection=Bisection(args.min_impulse, args.max_impulse, steps),
                         duration=args.duration or base.duration, point=args.point,
                         seed=args.seed, robot=args.robot, rest_hold=args.rest_hold,
                         monotone_check=tuple(base.monotone_check if args.monotone_check is None
                                              else args.monotone_check))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    store = ResultStore(out / "results.parquet")
    with make_backend(args.backend, args.workers, args.address) as backend:
        entries = run_envelope(cfg, store, backend, progress=not args.no_progress)
    path = out / "envelope.json"
    previous = json.loads(path.read_text()) if path.exists() else None
    path.write_text(json.dumps(envelope_document(entries, cfg, previous), indent=1))
    print(f"{'controller':<36}{'dir [deg]':>10}{'max [N s]':>11}{'B0 [N s]':>10}{'B1 [N s]':>10}"
          f"{'Binf [N s]':>11}{'ratio':>7}  monotone")

    def ns(x) -> str:
        return "-" if x is None else f"{x:.2f}"

    for e in entries:
        print(f"{e['controller_label']:<36}{e['direction_deg']:>10.1f}{e['max_impulse_ns']:>11.2f}"
              f"{e['bound_ns']:>10.2f}{ns(e.get('step_bound_ns')):>10}"
              f"{ns(e.get('steps_bound_ns')):>11}{(e['ratio_to_bound'] or 0):>7.2f}  "
              f"{_monotone(e)}")
    print(f"wrote {path} and {store.path}")
    return 0


def _grid(args) -> int:
    from hidyn.studies.sweep import ResultStore, grid, make_backend, run_episodes

    episodes = grid("grid", controller=args.controllers, support=[args.support],
                    direction_deg=args.directions, impulse_ns=args.impulses, point=args.points,
                    model_error=args.model_errors, seed=args.seeds, duration=[args.duration],
                    robot=[args.robot])
    store = ResultStore(Path(args.out) / "results.parquet")
    with make_backend(args.backend, args.workers, args.address) as backend:
        rows = run_episodes(episodes, store, backend, progress=not args.no_progress, desc="grid")
    fell = sum(bool(r["fell"]) for r in rows)
    print(f"{len(rows)} episodes ({fell} fell); wrote {store.path}")
    return 0


def _fig3(args) -> int:
    import numpy as np

    from hidyn.studies.fig3 import plot_fig3, run_fig3

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result = run_fig3(args.duration, args.conditions, args.seed, repeats=args.repeats)
    summary = result.summary()
    (out / "fig3.json").write_text(json.dumps(summary, indent=1))
    best = ({} if result.reduced_cpu_best is None else
            {"reduced_cpu_best": result.reduced_cpu_best, "full_cpu_best": result.full_cpu_best})
    np.savez_compressed(out / "fig3.npz", t=result.t, reduced_solve=result.reduced_solve,
                        full_solve=result.full_solve, reduced_ok=result.reduced_ok,
                        full_ok=result.full_ok, reduced_cpu=result.reduced_cpu,
                        full_cpu=result.full_cpu, **best)
    plot_fig3(result, out / "fig3.png")
    print(f"full / reduced, cascade solve CPU time: median "
          f"{summary['cpu_ratio_full_over_reduced_median']:.2f}, max "
          f"{summary['cpu_ratio_full_over_reduced_max']:.2f} "
          f"({summary['cpu_reduction_of_max_percent']:.0f} % less worst case with the reduction)"
          f"; reduced worst tick {summary['reduced_cpu_ms']['max']:.3f} ms")
    if "reduced_cpu_best_ms" in summary:
        print(f"fastest of {result.repeats} solves per tick: median "
              f"{summary['best_cpu_ratio_full_over_reduced_median']:.2f}, max "
              f"{summary['best_cpu_ratio_full_over_reduced_max']:.2f}; reduced worst tick "
              f"{summary['reduced_cpu_best_ms']['max']:.3f} ms, full "
              f"{summary['full_cpu_best_ms']['max']:.3f} ms")
    print(f"wrote fig3.json, fig3.npz, fig3.png to {out}/")
    return 0


def run_command(args) -> int:
    """Execute ``hidyn sweep ...`` or ``hidyn report ...`` from parsed arguments."""
    if args.studies_command == "report":
        from hidyn.studies.report import write_report

        print(f"wrote {write_report(args.dir)}")
        return 0
    return {"envelope": _envelope, "grid": _grid, "fig3": _fig3}[args.sweep_kind](args)


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry point (``python -m hidyn.studies.cli sweep ...``)."""
    parser = argparse.ArgumentParser(prog="hidyn", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    try:
        return run_command(args)
    except HidynError as e:
        print(f"hidyn: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
