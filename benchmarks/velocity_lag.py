"""Noise and lag of the joint and base angular velocities the controller sees, per estimator.

Runs the single-support scenario (its 10 cm swing-foot lift moves the swing leg's joints)
under real conditions, once with the raw readings (the paper's: finite differences and a
50 Hz low-pass, the gyro as it is) and once with the filters of
:meth:`hidyn.sim.estimation.EstimatorConfig.filtered`, and compares the estimator's joint
velocities with the plant's true ones over the lift (3.2-4.2 s):

* noise: std of (estimate - true) in quiet standing (1-2 s) [rad/s];
* lag: the delay [ms] that best aligns the estimate with the true velocity over the lift
  (cross-correlation, whole ticks), and the rms error there [rad/s];
* the knee's desired-torque noise (tick-to-tick std / sqrt 2) in quiet standing [N m].

    PYTHONPATH=. python benchmarks/velocity_lag.py
"""

from __future__ import annotations

import dataclasses

import numpy as np

from hidyn.experiments import loop as loop_module
from hidyn.experiments.registry import SCENARIOS
from hidyn.experiments.scenarios.base import ScenarioOptions
from hidyn.sim import Conditions
from hidyn.sim.estimation import EstimatorConfig


def run(estimator: EstimatorConfig) -> dict:
    records: list[tuple[float, np.ndarray, np.ndarray]] = []
    original = loop_module.ClosedLoop.step

    def step(self):
        out = original(self)
        v_est = self._last_estimate[1][6:].copy()
        records.append((self.tick * self.dt, v_est, self.plant.true_v()[6:].copy()))
        return out

    conditions = dataclasses.replace(Conditions.real(), estimator=estimator)
    original_make = ScenarioOptions.make_conditions
    loop_module.ClosedLoop.step = step
    ScenarioOptions.make_conditions = lambda self: conditions  # type: ignore[method-assign]
    try:
        result = SCENARIOS["single-support"].run(ScenarioOptions(duration=4.3, impulse=0.0))
    finally:
        loop_module.ClosedLoop.step = original
        ScenarioOptions.make_conditions = original_make  # type: ignore[method-assign]
    t = np.array([r[0] for r in records])
    est = np.array([r[1] for r in records])
    true = np.array([r[2] for r in records])
    quiet = (t > 1.0) & (t < 2.0)
    lift = (t > 3.2) & (t < 4.2)
    moving = np.argsort(np.abs(true[lift]).max(axis=0))[-3:]  # the three fastest joints
    lags = []
    for j in moving:
        e, v = est[lift, j], true[lift, j]
        scores = [np.dot(e[k:], v[: len(v) - k]) for k in range(0, 40)]
        lags.append(int(np.argmax(scores)))
    tau = np.asarray(result.loop.log.tau_des)
    names = result.loop.robot.actuated_joint_names
    knee = [i for i, n in enumerate(names) if "knee" in n]
    tau_q = tau[quiet[: len(tau)]]
    return {
        "noise_rad_s": float((est[quiet] - true[quiet]).std()),
        "lift_lag_ms": float(np.median(lags)) * 1e3 * result.loop.dt,
        "lift_rms_rad_s": float(np.sqrt(np.mean((est[lift][:, moving] - true[lift][:, moving]) ** 2))),
        "knee_tau_noise_nm": float(np.max(np.diff(tau_q[:, knee], axis=0).std(axis=0) / np.sqrt(2))),
        "torque_jump_nm": result.metrics["max_torque_jump_nm"],
    }


def main() -> None:
    for name, config in (("raw (paper)", EstimatorConfig()),
                         ("filtered", EstimatorConfig.filtered())):
        r = run(config)
        print(f"{name:12s} joint-velocity noise {r['noise_rad_s']:.4f} rad/s, lift lag "
              f"{r['lift_lag_ms']:.0f} ms (rms {r['lift_rms_rad_s']:.4f} rad/s), knee torque noise "
              f"{r['knee_tau_noise_nm']:.2f} N m, switch torque jump {r['torque_jump_nm']:.2f} N m")


if __name__ == "__main__":
    main()
