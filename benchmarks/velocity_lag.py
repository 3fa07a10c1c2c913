"""Noise and lag of the joint and base angular velocities the controller sees, per estimator.

Runs the single-support scenario (its 10 cm swing-foot lift moves the swing leg's joints)
under real conditions, once with the raw readings (the paper's: finite differences and a
50 Hz low-pass, the gyro as it is) and once with the filters of
:meth:`hidyn.sim.estimation.EstimatorConfig.filtered`, and compares the estimator's joint
velocities with the plant's true ones over the lift (3.2-4.2 s):

* noise: std of (estimate - true) in quiet standing (1-2 s) [rad/s];
* the rms error over the lift [rad/s], and that error expressed as a lag: the delay [ms] by
  which the true velocity itself must be shifted to be off by as much;
* the knee's desired-torque noise (tick-to-tick std / sqrt 2) in quiet standing [N m].

    PYTHONPATH=. python benchmarks/velocity_lag.py [raw filtered imu-filters kinematic]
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
        v_est = self._last_estimate[1].copy()
        records.append((self.tick * self.dt, v_est, self.plant.true_v().copy()))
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
    est_all = np.array([r[1] for r in records])
    true_all = np.array([r[2] for r in records])
    est, true = est_all[:, 6:], true_all[:, 6:]
    gyro_err = est_all[:, 3:6] - true_all[:, 3:6]
    quiet = (t > 1.0) & (t < 2.0)
    lift = (t > 3.2) & (t < 4.2)
    moving = np.argsort(np.abs(true[lift]).max(axis=0))[-3:]  # the three fastest joints
    # the rms error over the lift expressed as a lag: the delay d [ms] at which the true
    # velocity itself, delayed by d, is off by as much
    v_lift = true[:, moving]
    idx = np.flatnonzero(lift)
    rms = float(np.sqrt(np.mean((est[lift][:, moving] - true[lift][:, moving]) ** 2)))
    delayed = [float(np.sqrt(np.mean((v_lift[idx - d] - v_lift[idx]) ** 2))) for d in range(60)]
    equivalent = int(np.searchsorted(np.maximum.accumulate(delayed), rms))
    tau = np.asarray(result.loop.log.tau_des)
    names = result.loop.robot.actuated_joint_names
    knee = [i for i, n in enumerate(names) if "knee" in n]
    tau_q = tau[quiet[: len(tau)]]
    return {
        "noise_rad_s": float((est[quiet] - true[quiet]).std()),
        "base_angular_rms_rad_s": float(np.sqrt(np.mean(gyro_err[quiet] ** 2))),
        "base_angular_lift_rms_rad_s": float(np.sqrt(np.mean(gyro_err[lift] ** 2))),
        "lift_rms_rad_s": rms,
        "equivalent_lag_ms": equivalent * 1e3 * result.loop.dt,
        "knee_tau_noise_nm": float(np.max(np.diff(tau_q[:, knee], axis=0).std(axis=0) / np.sqrt(2))),
        "torque_jump_nm": result.metrics["max_torque_jump_nm"],
    }


CONFIGS = {
    "raw": EstimatorConfig(),
    "filtered": EstimatorConfig.filtered(),
    "imu-filters": EstimatorConfig.filtered(joint_velocity="sensor"),
    "kinematic": EstimatorConfig.filtered(use_planned_acceleration=False,
                                          observer_acceleration_std=30.0),
    "observer-3": EstimatorConfig.filtered(observer_acceleration_std=3.0),
    "observer-10": EstimatorConfig.filtered(observer_acceleration_std=10.0),
}


def main(names: list[str]) -> None:
    for name in names or list(CONFIGS):
        r = run(CONFIGS[name])
        print(f"{name:12s} joint velocity: quiet error std {r['noise_rad_s']:.4f} rad/s, lift rms "
              f"{r['lift_rms_rad_s']:.4f} rad/s (as a delay: {r['equivalent_lag_ms']:.0f} ms); base angular "
              f"velocity rms {r['base_angular_rms_rad_s']:.4f} (lift {r['base_angular_lift_rms_rad_s']:.4f})"
              f" rad/s; knee torque noise {r['knee_tau_noise_nm']:.2f} N m; switch jump "
              f"{r['torque_jump_nm']:.2f} N m", flush=True)


if __name__ == "__main__":
    import sys

    main(sys.argv[1:])
