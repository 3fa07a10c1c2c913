"""The ``hidyn`` console command.

Subcommands:
  hidyn run SCENARIO ...        a paper experiment in MuJoCo (``hidyn run --list``)
  hidyn stack show|solve ...    a stack in the paper's table form / one control tick as JSON
  hidyn bench hqp|controller|transport  timing benchmarks (median, p99, max)
  hidyn fuzz | soak             long reliability runs (not part of the test suite)
  hidyn sweep | report          studies: balance envelope, grids, one-page report
  hidyn robots                  the robots that ship or come from example-robot-data
  hidyn sim-server | control    a simulated robot driver; the controller against it at 1 kHz
"""

from __future__ import annotations

import argparse
import sys

from hidyn.errors import HidynError


def _robots(_args) -> int:
    from hidyn.model.robots import available_robots, load_robot

    for name in available_robots():
        robot = load_robot(name)
        print(f"{name:<20} na={robot.na:<3d} mass={robot.total_mass:6.2f} kg  contacts="
              f"{', '.join(f'{c.name}({c.frame}, {c.length:.3f}x{c.width:.3f} m)' for c in robot.contacts)}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``hidyn`` command; returns the process exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(prog="hidyn", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command")
    bench = sub.add_parser("bench", help="timing benchmarks")
    bench.add_argument("what", choices=["hqp", "controller", "transport"])
    bench.add_argument("rest", nargs=argparse.REMAINDER)
    sub.add_parser("robots", help="list the available robots")
    try:
        from hidyn.tools.stack_cli import add_stack_parser
    except ImportError:  # pragma: no cover - during development
        add_stack_parser = None
    if add_stack_parser is not None:
        add_stack_parser(sub)
    try:
        from hidyn.experiments.cli import add_run_parser
    except ImportError:  # pragma: no cover - during development
        add_run_parser = None
    if add_run_parser is not None:
        add_run_parser(sub)
    from hidyn.experiments.robot_cli import add_robot_parsers  # "sim-server" and "control"

    add_robot_parsers(sub)
    from hidyn.studies.cli import add_parser as add_studies_parser  # "sweep" and "report"

    add_studies_parser(sub)
    # these commands forward their own options to their parsers
    forwarded = {"fuzz": "hidyn.tools.fuzz", "soak": "hidyn.tools.soak",
                 "compare": "hidyn.tools.compare"}
    if argv[:1] and argv[0] in forwarded:
        import importlib

        return importlib.import_module(forwarded[argv[0]]).main(argv[1:])
    sub.add_parser("fuzz", help="fuzz the cascade against the reference (hidyn fuzz --help)")
    sub.add_parser("soak", help="long closed-loop run with pushes and faults (hidyn soak --help)")
    sub.add_parser("compare", help="every scenario for hidyn and the baseline, one table")
    # "bench" forwards its own options to the benchmark's parser
    if argv[:1] == ["bench"] and len(argv) >= 2:
        what, rest = argv[1], argv[2:]
        if what == "hqp":
            from hidyn.tools.bench_hqp import main as bench_main
        elif what == "controller":
            from hidyn.tools.bench_controller import main as bench_main
        elif what == "transport":
            from hidyn.tools.bench_transport import main as bench_main
        else:
            parser.error(f"unknown benchmark {what!r} (hqp, controller, transport)")
        return bench_main(rest)
    args = parser.parse_args(argv)
    try:
        if args.command == "robots":
            return _robots(args)
        if args.command == "stack":
            from hidyn.tools.stack_cli import run_stack_command

            return run_stack_command(args)
        if args.command == "run":
            from hidyn.experiments.cli import run_command

            return run_command(args)
        if args.command in ("sim-server", "control"):
            from hidyn.experiments import robot_cli

            return (robot_cli.sim_server_command if args.command == "sim-server"
                    else robot_cli.control_command)(args)
        if args.command in ("sweep", "report"):
            from hidyn.studies.cli import run_command as studies_command

            return studies_command(args)
    except HidynError as e:
        print(f"hidyn: error: {e}", file=sys.stderr)
        return 2
    parser.print_help()
    return 1


if __name__ == "__main__":
    raise SystemExit(main())
