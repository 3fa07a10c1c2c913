"""The paper's push experiment (Sect. IV-B, Fig. 4) through the library instead of the CLI.

The robot stands in double support for 1 s, is pushed at the pelvis for 0.1 s (8 N s
forward by default) and must come back to rest: CoM and pelvis still, pelvis upright, soles
flat and down, for an uninterrupted 2 s within the run. The run is in MuJoCo under real-robot
conditions (sensor noise and delays, the robot's actuator model, the state estimated from the
sensors) unless ``--conditions ideal``. This is what ``hidyn run push`` does, without the
files and figures it writes.

    python examples/push_experiment.py                  # 5 s, as hidyn run push
    python examples/push_experiment.py --duration 4     # the shortest run that can be judged
    python examples/push_experiment.py --impulse 12 --direction 90   # harder, to the left
"""

from __future__ import annotations

import argparse

from hidyn.experiments.registry import run_scenario
from hidyn.experiments.scenarios import ScenarioOptions


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--robot", default="sarcos-lower-body",
                        help="robot name or robot JSON file (see examples/robots)")
    parser.add_argument("--duration", type=float, default=None,
                        help="simulated time [s] (default: the scenario's 5 s; survival needs "
                        "2 s at rest after the push ends at 1.1 s)")
    parser.add_argument("--impulse", type=float, default=None, help="push impulse [N s]")
    parser.add_argument("--direction", type=float, default=None,
                        help="push direction [deg], 0 = forward, 90 = to the robot's left")
    parser.add_argument("--conditions", choices=("real", "ideal"), default="real")
    parser.add_argument("--seed", type=int, default=0, help="sensor-noise seed")
    args = parser.parse_args(argv)

    # every option of `hidyn run` is a field of ScenarioOptions; None means the default
    options = ScenarioOptions(robot=args.robot, duration=args.duration, impulse=args.impulse,
                              direction=args.direction, conditions=args.conditions,
                              seed=args.seed)
    result = run_scenario("push", options)
    m = result.metrics  # what `hidyn run push` writes to metrics.json

    print(f"{m['robot']}: push of {m['impulse_ns']:.1f} N s at {m['direction_deg']:.0f} deg "
          f"on {m['push_body']}, {m['conditions']} conditions, {m['duration_s']:.2f} s simulated")
    print(f"survived: {m['survived']} ({m['judgement']})")
    print(f"max CoM deviation: {1000 * m['max_com_deviation_m']:.1f} mm")
    recovery = m["recovery_time_s"]
    print("recovery (CoM back within 1 cm): "
          + ("not within the run" if recovery is None else f"{recovery:.3f} s after the push"))
    if m["min_true_cop_margin_m"] is not None:
        print(f"min CoP margin in the soles: {1000 * m['min_true_cop_margin_m']:.1f} mm")
    modes = {str(getattr(k, "value", k)): n for k, n in m["controller_modes"].items()}
    print(f"controller modes (ticks): {modes}")
    if m["health"]:
        print("notes:", "; ".join(m["health"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
