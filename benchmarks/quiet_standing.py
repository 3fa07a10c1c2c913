"""Quiet standing under real conditions: drift of the world CoM estimate, and the start.

For each estimator named on the command line (``imu_integration``: the paper's, ``leg_imu``:
leg kinematics + IMU; both with the real conditions' filters and load calibration, or
``raw:<kind>`` without them), stands ``--duration`` seconds (default 60) and prints:

* drift: how far the controller's world CoM estimate moved against the true CoM between
  t = 0.5 s and the end (the constant offset the model error gives is not drift) [mm];
* start: the true CoM relative to the true soles (their sinking into MuJoCo's soft contact
  is not a sag of the robot): its largest change from t = 0 [mm], and the time after which
  it stays within 1 mm of its value at the end [s]; also the world CoM's sag [mm].

    PYTHONPATH=. python benchmarks/quiet_standing.py imu_integration leg_imu --duration 60
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from hidyn.experiments.loop import ClosedLoop
from hidyn.experiments.scenarios.base import use_control_period
from hidyn.sim import Conditions
from hidyn.sim.estimation import EstimatorConfig


def stand(name: str, duration: float) -> dict:
    raw = name.startswith("raw:")
    kind = name.split(":")[-1]
    conditions = Conditions.real(estimator=kind)  # type: ignore[arg-type]
    if raw:
        conditions = dataclasses.replace(conditions, estimator=EstimatorConfig(kind=kind))  # type: ignore[arg-type]
    loop = ClosedLoop("sarcos-lower-body", conditions)
    soles: list[np.ndarray] = []
    loop.on_tick.append(lambda lp, t: soles.append(np.mean(
        [lp.plant.sole_pose(c.frame).translation for c in lp.robot.contacts], axis=0)))
    use_control_period(loop)
    loop.reset()
    loop.run(duration)
    a = loop.log.arrays()
    t, com, est = a["t"], a["com"], a["com_est"]
    error = est - com
    k0 = int(np.searchsorted(t, 0.5))
    drift = np.linalg.norm(error - error[k0], axis=1)[k0:]
    # the hook runs before the tick: soles[k] is the state the tick k+1 starts from
    relative = com[:, 2] - np.array(soles)[:, 2] if len(soles) == len(t) else com[:, 2]
    change = np.abs(relative - relative[0])
    outside = np.flatnonzero(np.abs(relative - relative[-1]) > 1e-3)
    return {
        "drift_end_mm": float(drift[-1] * 1e3), "drift_max_mm": float(drift.max() * 1e3),
        "relative_sag_mm": float(change.max() * 1e3),
        "settled_after_s": float(t[outside[-1]] + loop.dt) if outside.size else 0.0,
        "world_sag_mm": float((com[0, 2] - com[:, 2].min()) * 1e3),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("estimators", nargs="*", default=["imu_integration", "leg_imu"])
    parser.add_argument("--duration", type=float, default=60.0)
    args = parser.parse_args()
    for name in args.estimators:
        r = stand(name, args.duration)
        print(f"{name:22s} {args.duration:g} s: world CoM estimate drift {r['drift_end_mm']:.2f} mm "
              f"at the end (max {r['drift_max_mm']:.2f}); start: CoM over the soles moved "
              f"{r['relative_sag_mm']:.2f} mm at most, within 1 mm of its final value from "
              f"{r['settled_after_s']:.3f} s; world CoM sag {r['world_sag_mm']:.2f} mm", flush=True)


if __name__ == "__main__":
    main()
