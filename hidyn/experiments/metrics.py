"""Scores of an experiment from its log and the plant's true state (never the estimate)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from hidyn.experiments.loop import ClosedLoop, plant_side


@plant_side  # the true state and the log's base height and modes
def detect_fall(loop: ClosedLoop) -> str:
    """A non-empty reason when the robot has fallen (checked every tick, cheap).

    Only the soles collide in the plant, so a fall is read off the true state: the pelvis
    dropped below 70 % of its initial height, the pelvis tilted more than 45 degrees, or the
    controller has stayed in its fallback mode for 50 ticks.
    """
    log = loop.log
    n = log.n
    if not n:
        return ""
    height = log.array("base_height")
    if height[n - 1] < 0.7 * height[0]:
        return f"pelvis height {height[n - 1]:.3f} m < 70 % of {height[0]:.3f} m"
    if loop.tick % 10 == 0:
        quat = loop.plant.true_q()[3:7]
        up = pin.Quaternion(quat[3], quat[0], quat[1], quat[2]).toRotationMatrix()[2, 2]
        if up < _COS_45:
            return f"pelvis tilted by {np.degrees(np.arccos(np.clip(up, -1, 1))):.0f} degrees"
    if log.ends_with_mode("damping", 50):
        return "controller in damping fallback for 50 ticks"
    return ""


_COS_45 = float(np.cos(np.pi / 4))


def _stats(x: np.ndarray) -> dict:
    x = np.asarray(x, dtype=float)
    return {"median": float(np.median(x) * 1e3), "p99": float(np.percentile(x, 99) * 1e3),
            "max": float(x.max() * 1e3)} if x.size else {"median": 0.0, "p99": 0.0, "max": 0.0}


#: [m] how far outside the sole a CoP from the simulator's contact forces can read while the
#: foot tips on an edge: MuJoCo puts the contact points half a penetration depth off the sole
#: plane, where the friction forces add a moment (measured: 0.03-0.1 mm). Within it the margin is 0.
EDGE_TOLERANCE = 2e-4
#: [-] standard deviations of the F/T noise a measured CoP may read beyond the sole edge (5:
#: ~3e-7 of the ticks of a foot on its edge, so a run of thousands of ticks does not read
#: outside by noise alone)
NOISE_SIGMAS = 5.0
#: [-] a joint whose |desired torque| reaches this fraction of its limit sits on the limit
SATURATION_FRACTION = 0.999
#: [-] fraction of ticks over the deadline above which a run is not "ok"
DEADLINE_MISS_FRACTION = 0.01


def sole_margin(cop: np.ndarray, length: float, width: float) -> float:
    """Distance of a CoP (sole frame, [m]) to the nearest sole edge; negative outside.

    A CoP less than :data:`EDGE_TOLERANCE` outside reads 0 (the foot on an edge).
    """
    margin = float(min(length / 2 - abs(cop[0]), width / 2 - abs(cop[1])))
    return 0.0 if -EDGE_TOLERANCE < margin <= 0.0 else margin


def measured_sole_margins(cop: np.ndarray, fz: np.ndarray, length: float, width: float,
                          force_std: float, torque_std: float) -> np.ndarray:
    """Margins [m] of CoPs measured by a foot's F/T sensor, less what its noise explains.

    ``cop`` (T, 2) in the sole frame [m] from the reading (``-tau_y / f_z``, ``tau_x / f_z``),
    ``fz`` (T,) its normal force [N]; NaN rows are left out. A CoP read off a noisy wrench is
    off by ``sqrt(torque_std^2 + cop^2 force_std^2) / f_z`` (one standard deviation, first
    order in the noise): a few millimetres on a foot carrying tens of newtons, a fraction of
    one under the robot's weight. Each tick's margin (:func:`sole_margin`, without its edge
    tolerance) is granted :data:`NOISE_SIGMAS` of them along the axis that sets it; a negative
    value is a CoP beyond the sole by more than the noise explains, within
    :data:`EDGE_TOLERANCE` of the edge it reads 0.
    """
    ok = ~np.isnan(cop[:, 0]) & ~np.isnan(fz)
    cop, fz = cop[ok], fz[ok]
    half = np.array([length / 2, width / 2])
    margins = half[None, :] - np.abs(cop)  # (T, 2): to the toe/heel and to the side edges
    std = np.sqrt(torque_std ** 2 + (cop * force_std) ** 2) / np.abs(fz)[:, None]
    axis = np.argmin(margins, axis=1)
    rows = np.arange(cop.shape[0])
    granted = margins[rows, axis] + NOISE_SIGMAS * std[rows, axis]
    return np.where((granted > -EDGE_TOLERANCE) & (granted <= 0.0), 0.0, granted)


def _force_torque_noise(loop) -> tuple[float, float]:
    """(force [N], torque [N m]) noise standard deviations of the loop's foot F/T sensors:
    those of the sensor chain it reads, else of its conditions; (0, 0) when noise-free or
    unknown."""
    sensors, ft = getattr(loop, "sensors", None), None
    for _ in range(10):  # through the guard, monitors and fault wrappers to the sensors
        ft = getattr(getattr(sensors, "config", None), "force_torque", None)
        if ft is not None or not hasattr(sensors, "inner"):
            break
        sensors = sensors.inner
    if ft is None:
        ft = getattr(getattr(getattr(loop, "conditions", None), "sensors", None), "force_torque",
                     None)
    if ft is None or not ft.noisy:
        return 0.0, 0.0
    return float(ft.force_noise_std), float(ft.torque_noise_std)


def torque_saturation(tau: np.ndarray, t: np.ndarray, limits: np.ndarray,
                      names: tuple[str, ...]) -> dict:
    """Joints whose desired torque sits on its limit.

    Returns:
        ``{"fraction": share of ticks with any joint on its limit, "joints": {name: {"first_s",
        "fraction"}}}`` (joints never on their limit are left out).
    """
    if not t.size:
        return {"fraction": 0.0, "joints": {}}
    on = np.abs(tau) >= SATURATION_FRACTION * np.asarray(limits)[None, :]
    joints = {}
    for j in np.flatnonzero(on.any(axis=0)):
        ticks = np.flatnonzero(on[:, j])
        joints[names[j]] = {"first_s": float(t[ticks[0]]), "fraction": float(ticks.size / t.size)}
    return {"fraction": float(on.any(axis=1).mean()), "joints": joints}


def run_health(metrics: dict) -> list[str]:
    """What makes a run that stood not "ok": missed deadlines, torques on their limits,
    fallback modes, MuJoCo warnings (empty when none)."""
    issues = []
    ticks = max(sum(metrics.get("controller_modes", {}).values()), 1)
    misses = metrics.get("deadline_misses", 0)
    if misses / ticks > DEADLINE_MISS_FRACTION:
        issues.append(f"{100 * misses / ticks:.0f} % of ticks over the 1 ms deadline "
                      f"(max {metrics['solve_ms']['max']:.1f} ms)")
    saturated = metrics.get("torque_saturation", {}).get("joints", {})
    if saturated:
        first = min(v["first_s"] for v in saturated.values())
        issues.append(f"{len(saturated)} joint(s) on their torque limits from t = {first:.2f} s "
                      f"({', '.join(sorted(saturated)[:4])}{', ...' if len(saturated) > 4 else ''})")
    other = {m: n for m, n in metrics.get("controller_modes", {}).items() if m != "ok"}
    if other:
        issues.append("controller modes " + ", ".join(f"{m} x{n}" for m, n in sorted(other.items())))
    if metrics.get("mujoco_warnings"):
        issues.append(f"MuJoCo warnings {metrics['mujoco_warnings']}")
    return issues


def switch_torque_jump(tau_des: np.ndarray, t: np.ndarray, ts: float,
                       ticks: int = 5) -> float | None:
    """Torque continuity at a contact switch at ``ts`` [s]: the largest change over the joints
    of the mean command ``tau_des`` (T, na) [N m] over the ``ticks`` ticks from ``ts`` against
    the ``ticks`` before it (sensor noise moves single ticks by several N m); None when the
    log ``t`` [s] does not hold that many ticks on either side."""
    k = int(np.searchsorted(t, ts))
    if k < ticks or k + ticks > t.size:
        return None
    before = tau_des[k - ticks:k].mean(axis=0)
    after = tau_des[k:k + ticks].mean(axis=0)
    return float(np.abs(after - before).max())


def torque_jump_floor(tau_des: np.ndarray, t: np.ndarray, switches=(), every: float = 0.01,
                      away: float = 0.05) -> float | None:
    """What :func:`switch_torque_jump` gives where nothing switches: its median [N m] over
    times every ``every`` [s] of the log, more than ``away`` [s] from each of ``switches``
    (and from the log's first 0.1 s); the noise floor a switch's jump is read against. None
    for a log too short."""
    if t.size < 20:
        return None
    times = np.arange(t[0] + 0.1, t[-1], every)
    for ts in switches:
        times = times[np.abs(times - ts) > away]
    jumps = [j for j in (switch_torque_jump(tau_des, t, ts) for ts in times) if j is not None]
    return float(np.median(jumps)) if jumps else None


def compute_metrics(loop: ClosedLoop, fell: bool, fall_reason: str,
                    disturbance_end: float | None = None, switch_times: tuple[float, ...] = (),
                    tracking_window: tuple[float, float] | None = None,
                    settle_threshold: float = 0.01, disturbance_start: float | None = None) -> dict:
    """The metrics of metrics.json (see ``hidyn run --help``).

    Args:
        loop: the finished closed loop.
        fell, fall_reason: outcome.
        disturbance_end: time [s] the last disturbance ended (for the recovery time).
        disturbance_start: time [s] the disturbance began (default: the first push, else
            ``disturbance_end``); the CoM over the 0.3 s before it is the reference.
        switch_times: contact-switch times [s] (for the torque jump and, beside it, the same
            statistic where nothing switches: ``torque_jump_floor_nm``).
        tracking_window: (t0, t1) [s] over which ``com_rmse_m`` is computed (default: all).
        settle_threshold: [m] CoM error under which the robot counts as recovered.
    """
    a = loop.log.arrays()
    t = a["t"]
    err = np.linalg.norm(a["com"] - a["com_des"], axis=1) if t.size else np.zeros(0)
    # deviation from the pre-disturbance CoM (the controller's steady offset is not a deviation)
    if disturbance_end is not None and t.size:
        pushes = np.flatnonzero(np.linalg.norm(a["push_force"], axis=1) > 0)
        if disturbance_start is not None:
            t_start = disturbance_start
        else:
            t_start = t[pushes[0]] if pushes.size else disturbance_end
        window = (t < t_start) & (t > t_start - 0.3)
        ref = a["com"][window].mean(axis=0) if window.any() else a["com"][0]
        dev = np.linalg.norm(a["com"] - ref, axis=1)
        after = t >= t_start
        # a run that fell (or ended) before the disturbance: its deviation up to the end
        max_dev = float(dev[after].max()) if after.any() else float(dev.max())
        recovery = None
        if not fell:
            post = np.flatnonzero(t >= disturbance_end)
            outside = post[dev[post] > settle_threshold]
            recovery = 0.0 if outside.size == 0 else float(t[outside[-1]] - disturbance_end + loop.dt)
            if outside.size and outside[-1] == post[-1]:
                recovery = None  # never settled within the run
    else:
        max_dev = float(err.max()) if err.size else 0.0
        recovery = None
    # CoP margins: the true one (the simulator's contact forces, which cannot leave the
    # sole's geometry: 0 = the foot tips on an edge) and the one the controller's F/T readings
    # give, noise granted; the prediction error is the paper's (the controller's CoP against
    # the foot F/T sensors)
    margins, measured, pred_err = [], [], []
    noise = _force_torque_noise(loop)
    sole = {c.name: c for c in loop.robot.contacts}
    for name, c in sole.items():
        meas = a.get(f"cop_meas:{name}")
        pred = a.get(f"cop_pred:{name}")
        true = a.get(f"cop_true:{name}")
        fz = a.get(f"cop_meas_fz:{name}")
        if meas is None:
            continue
        ok = ~np.isnan(meas[:, 0])
        if true is not None:
            for p in true[~np.isnan(true[:, 0])]:
                margins.append(sole_margin(p, c.length, c.width))
        if fz is not None:
            measured.extend(measured_sole_margins(meas, fz, c.length, c.width, *noise).tolist())
        if pred is not None:
            both = ok & ~np.isnan(pred[:, 0])
            if both.any():
                pred_err.extend(np.linalg.norm(pred[both] - meas[both], axis=1).tolist())
    window = np.ones_like(t, dtype=bool)
    if tracking_window is not None:
        window = (t >= tracking_window[0]) & (t <= tracking_window[1])
    com_rmse = float(np.sqrt(np.mean(err[window] ** 2))) if window.any() else None
    # tick-to-tick change of the command, worst joint per tick [N m]
    jumps = np.abs(np.diff(a["tau_des"], axis=0)).max(axis=1) if t.size > 1 else np.zeros(0)
    # torque continuity at a contact switch: the change of the mean command over the 5 ticks
    # after against the 5 before (sensor noise moves single ticks by several N m); None when
    # the run ended (fell) before any switch it was to score
    switch_jump = None
    for ts in switch_times:
        jump = switch_torque_jump(a["tau_des"], t, ts)
        if jump is not None:
            switch_jump = max(switch_jump or 0.0, jump)
    step = a["step_time"]
    slip = loop.plant.foot_slip()
    modes = {m: loop.log.mode.count(m) for m in set(loop.log.mode)}
    sim_time = float(t[-1] + loop.dt) if t.size else 0.0
    saturation = torque_saturation(a["tau_des"], t, loop.robot.torque_limits,
                                   tuple(loop.robot.actuated_joint_names))
    metrics = {
        "fell": bool(fell),
        "fall_reason": fall_reason,
        "fall_time_s": sim_time if fell else None,
        "duration_s": sim_time,
        "max_com_deviation_m": max_dev,
        "recovery_time_s": recovery,
        "min_true_cop_margin_m": float(min(margins)) if margins else None,
        "min_measured_cop_margin_m": float(min(measured)) if measured else None,
        "max_foot_slip_m": float(max(slip.values())) if slip else 0.0,
        "cop_prediction_error_m": float(np.mean(pred_err)) if pred_err else None,
        "com_rmse_m": com_rmse,
        "max_torque_jump_nm": switch_jump,
        "torque_jump_floor_nm": (torque_jump_floor(a["tau_des"], t, switch_times)
                                 if switch_times else None),
        "max_torque_step_nm": float(jumps.max()) if jumps.size else 0.0,
        "torque_step_nm": {k: v / 1e3 for k, v in _stats(jumps).items()},
        "torque_saturation": saturation,
        "solve_ms": _stats(step),
        "deadline_misses": int(np.count_nonzero(step > 1e-3)),
        "realtime_factor": sim_time / loop.wall_time if loop.wall_time > 0 else None,
        "controller_modes": modes,
        "mean_qp_solves": float(np.mean(a["qp_solves"])) if t.size else 0.0,
        "mujoco_warnings": loop.plant.warnings(),
    }
    metrics["health"] = run_health(metrics)
    metrics["status"] = "fell" if fell else ("degraded" if metrics["health"] else "ok")
    return metrics
