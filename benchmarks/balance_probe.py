"""Probe the balance envelope of a designed momentum feedback in chosen directions.

A bisection on the push impulse per direction, one episode at a time (the envelope sweep's
episodes, :func:`hidyn.studies.sweep.run_episode`, judged the same way), with fields of the
LQR's :class:`~hidyn.controller.balance.BalanceDesign` replaced: for quick, targeted runs
before a full ``hidyn sweep envelope``. It prints every episode and one ``RESULT`` line per
direction (the largest survived impulse and the smallest fallen one)::

    python benchmarks/balance_probe.py --controller hidyn-lqr-split --directions 45,135 \\
        --min-impulse 20 --max-impulse 34 --resolution 1.8 --design corner_cut=2.0

``--design`` replaces fields of the design the controller key gives (the double-support one;
on one sole :attr:`BalanceDesign.single_support` still applies on top). Nothing is stored.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import time


def _overrides(text: str) -> dict:
    out = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        key, _, value = item.partition("=")
        try:
            out[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            out[key] = value
    return out


def _patch_design(overrides: dict) -> None:
    """Make the stacks build the designed momentum task with ``overrides``."""
    import hidyn.controller.paper_stacks as stacks

    build = stacks._momentum

    def momentum(gains, mode="kinematic", robot=None):
        if gains.balance != "pd":
            gains = dataclasses.replace(gains, balance_design=dataclasses.replace(
                gains.balance_design, **overrides))
        return build(gains, mode, robot)

    stacks._momentum = momentum


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--controller", default="hidyn-lqr-diamond")
    p.add_argument("--support", default="double", choices=["double", "single"])
    p.add_argument("--directions", default="45", help="comma-separated [deg]")
    p.add_argument("--min-impulse", type=float, default=0.0, help="taken as survived [N s]")
    p.add_argument("--max-impulse", type=float, default=32.0, help="taken as fallen [N s]")
    p.add_argument("--resolution", type=float, default=1.0, help="stop below this [N s]")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float, help="[s] (default 6 double, 9.5 single)")
    p.add_argument("--design", default="", help="BalanceDesign fields, e.g. corner_cut=2.0")
    args = p.parse_args()
    overrides = _overrides(args.design)
    if overrides:
        from hidyn.controller.balance import BalanceDesign

        BalanceDesign(**overrides)  # fails here on a bad field or value
        _patch_design(overrides)
        print(f"design overrides {overrides}", flush=True)
    from hidyn.studies.sweep import Episode, run_episode

    duration = args.duration or (9.5 if args.support == "single" else 6.0)
    for direction in (float(d) for d in args.directions.split(",")):
        lo, hi, start = args.min_impulse, args.max_impulse, time.perf_counter()
        while hi - lo > args.resolution + 1e-9:
            impulse = 0.5 * (lo + hi)
            row = run_episode(Episode(sweep="envelope", controller=args.controller,
                                      support=args.support, direction_deg=direction,
                                      impulse_ns=impulse, seed=args.seed,
                                      duration=duration).to_dict())
            survived = bool(row["survived"])
            print(f"  {direction:g} deg {impulse:.2f} N s: "
                  f"{'survived' if survived else 'fell'} ({row['judgement']}) {row['error']}",
                  flush=True)
            lo, hi = (impulse, hi) if survived else (lo, impulse)
        print(f"RESULT {args.controller} {args.support} {direction:g} deg: survived {lo:.2f} "
              f"N s, fell {hi:.2f} N s [{time.perf_counter() - start:.0f} s]", flush=True)


if __name__ == "__main__":
    main()
