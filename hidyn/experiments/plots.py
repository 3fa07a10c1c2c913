"""The paper's figures (Sect. IV, Figs. 2-7) from a run, as PNG files.

:func:`plot_result` draws from a :class:`~hidyn.experiments.scenarios.ScenarioResult`;
:func:`plot_log` redraws the same figures from a saved ``log.npz`` and ``metrics.json``
(``hidyn run`` saves ``log.npz`` from ``loop.log.arrays()`` plus :func:`extra_arrays`).

Figures, each drawn where it applies to the scenario:

* ``fig2_torque_tracking.png`` -- desired vs actuator torques of four left-leg joints (Fig. 2).
* ``fig4_momentum_cop.png`` -- CoG, linear and angular momentum, and the CoP in each sole
  (Figs. 4 and 5).
* ``fig6_tracking.png`` -- CoM position and velocity tracking with the RMSE (Fig. 6), "track".
* ``fig7_push_force_com.png`` -- CoM and push-force magnitude (Fig. 7), runs where a push was
  applied (titled with the impulse applied, and the planned one when the run ended first).

* ``solve_time.png`` -- controller time per tick against the 1 ms deadline (as Fig. 3).
* ``footprints.png`` -- the ground plane of a step recovery: soles at the start and where
  they landed, CoP paths, CoM and capture point (runs with ``recovery="step"``).

A run that fell is marked in every time plot (a vertical line at the fall, with the reason).

Colours follow Figs. 6 and 7: actual in solid lines, desired dashed.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only, never a display

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from hidyn.errors import ConfigurationError, HidynError
from hidyn.model.contact_surface import ContactSurface

#: the roles of the four joints of Fig. 2 (:meth:`hidyn.model.robots.Robot.leg_joints`), titled
FIG2_ROLES = (
    ("hip_pitch", "hip flexion/extension"),
    ("knee", "knee"),
    ("ankle_pitch", "ankle flexion/extension"),
    ("ankle_roll", "ankle abduction/adduction"),
)
#: the four joints of Fig. 2 as name substrings (any one matches), with a subplot title each,
#: for runs saved without the roles
FIG2_JOINTS = (
    ("hip flexion/extension", ("hip_fe", "hip_pitch", "leg_left_3")),
    ("knee", ("knee", "leg_left_4")),
    ("ankle flexion/extension", ("ankle_fe", "ankle_pitch", "leg_left_5")),
    ("ankle abduction/adduction", ("ankle_aa", "ankle_roll", "leg_left_6")),
)

#: how each kind of event is drawn: (face colour, legend label)
EVENT_STYLE = {
    "push": ("tab:red", "push"),
    "board_motion": ("0.6", "board moving"),
    "single_support": ("0.8", "single support"),
    "tracking": (None, "tracking"),  # a window, not shaded: it spans most of the run
}

AXES = ("x (forward)", "y (left)", "z (up)")
AXIS_COLORS = ("tab:blue", "tab:orange", "tab:green")
ACTUAL = {"color": "tab:blue", "lw": 1.2}
DESIRED = {"color": "tab:green", "lw": 1.2, "ls": "--"}
DPI = 110


@dataclass
class RunData:
    """What the figures need from a run, however it was obtained."""

    scenario: str
    arrays: dict[str, np.ndarray]
    events: dict[str, Any] = field(default_factory=dict)
    joint_names: tuple[str, ...] = ()
    soles: tuple[ContactSurface, ...] = ()  # the sole outlines of the CoP panels
    metrics: dict[str, Any] = field(default_factory=dict)
    leg_joints: dict[str, str] = field(default_factory=dict)  # left-leg role -> joint name

    @property
    def t(self) -> np.ndarray:
        return self.arrays["t"]

    def feet(self) -> list[str]:
        """Contact names with a CoP series, soles first in their order."""
        names = [s.name for s in self.soles]
        logged = sorted({k.split(":", 1)[1] for k in self.arrays if k.startswith("cop_")})
        return [n for n in names if n in logged] + [n for n in logged if n not in names]

    def sole(self, name: str) -> ContactSurface | None:
        return next((s for s in self.soles if s.name == name), None)


# --------------------------------------------------------------------------- loading
def extra_arrays(result) -> dict[str, np.ndarray]:
    """Arrays to save in ``log.npz`` beside ``loop.log.arrays()`` so :func:`plot_log` can redraw.

    Keys: ``joint_names`` (str), ``events`` (JSON str), ``scenario`` (str), ``sole:<contact>``
    ([length, width, toe_joint_from_tip or NaN] [m]), ``active:<contact>`` (1.0 while the
    controller holds that contact, per tick), ``leg_joints`` (JSON str: the left leg's joints
    by role) and, for a step recovery, ``sole_pose:<contact>`` (:func:`_sole_ground_poses`).
    All load without ``allow_pickle``.
    """
    robot = result.loop.robot
    out: dict[str, np.ndarray] = {
        "joint_names": np.array(robot.actuated_joint_names, dtype=str),
        "events": np.array(json.dumps(_jsonable_events(result.events))),
        "scenario": np.array(result.name),
        "leg_joints": np.array(json.dumps(_leg_joints(robot))),
    }
    for c in robot.contacts:
        toe = np.nan if c.toe_joint_from_tip is None else c.toe_joint_from_tip
        out[f"sole:{c.name}"] = np.array([c.length, c.width, toe], dtype=float)
        out[f"active:{c.name}"] = np.array([c.name in a for a in result.loop.log.active], dtype=float)
    out.update(_sole_ground_poses(result.loop))
    return out


def _sole_ground_poses(loop) -> dict[str, np.ndarray]:
    """``sole_pose:<contact>``: (T, 4) the true sole's [x, y, z, yaw] per tick ([m], [rad]:
    its heading in the ground plane), from the logged plant state, for a loop with a step
    recovery (none otherwise, or where the loop logs no plant state)."""
    if getattr(loop, "recovery", None) is None:
        return {}
    log, plant = loop.log, loop.plant
    try:
        qpos = log.array("plant_qpos")[:log.n]
    except KeyError:
        return {}
    if not hasattr(plant, "sole_placements_at") or not len(qpos):
        return {}
    positions, rotations = plant.sole_placements_at(qpos)
    frames = list(plant.sole_frames)
    out = {}
    for c in loop.robot.contacts:
        if c.frame in frames:
            k = frames.index(c.frame)
            yaw = np.arctan2(rotations[:, k, 1, 0], rotations[:, k, 0, 0])
            out[f"sole_pose:{c.name}"] = np.column_stack([positions[:, k], yaw])
    return out


def _leg_joints(robot) -> dict[str, str]:
    try:
        return robot.leg_joints("left")
    except HidynError:  # e.g. a leg too short for a knee: Fig. 2 picks joints by name
        return {}


def _jsonable_events(events: dict) -> dict:
    def conv(v):
        if isinstance(v, (list, tuple)):
            return [conv(x) for x in v]
        return float(v)

    return {k: conv(v) for k, v in events.items()}


def run_data_from_result(result) -> RunData:
    """:class:`RunData` of a :class:`~hidyn.experiments.scenarios.ScenarioResult`."""
    robot = result.loop.robot
    soles = tuple(robot.contacts)
    arrays = {**result.loop.log.arrays(), **_sole_ground_poses(result.loop)}
    return RunData(result.name, arrays, dict(result.events),
                   tuple(robot.actuated_joint_names), soles, dict(result.metrics),
                   _leg_joints(robot))


def run_data_from_files(npz_path: str | Path, metrics_path: str | Path | None = None) -> RunData:
    """:class:`RunData` from a saved ``log.npz`` (and ``metrics.json``, if given).

    Without :func:`extra_arrays` in the npz, joint names and soles come from the robot named in
    the metrics (loaded from its description), and events are unknown.

    Raises:
        ConfigurationError: the npz has no time series ``t``.
    """
    with np.load(npz_path) as npz:
        arrays = {k: npz[k] for k in npz.files}
    if "t" not in arrays:
        raise ConfigurationError(f"{npz_path} has no 't' array; keys: {sorted(arrays)}")
    metrics = json.loads(Path(metrics_path).read_text()) if metrics_path else {}
    scenario = str(arrays.pop("scenario", metrics.get("scenario", "")))
    events = json.loads(str(arrays.pop("events"))) if "events" in arrays else {}
    leg_joints = json.loads(str(arrays.pop("leg_joints"))) if "leg_joints" in arrays else {}
    joint_names = tuple(str(n) for n in arrays.pop("joint_names", ()))
    soles = tuple(ContactSurface(k.split(":", 1)[1], "", float(v[0]), float(v[1]),
                                 toe_joint_from_tip=None if np.isnan(v[2]) else float(v[2]))
                  for k, v in list(arrays.items()) if k.startswith("sole:"))
    for k in [k for k in arrays if k.startswith("sole:")]:
        del arrays[k]
    if (not joint_names or not soles) and metrics.get("robot"):
        joint_names, soles = _robot_info(metrics.get("robot_source", metrics["robot"]),
                                         joint_names, soles)
    return RunData(scenario, arrays, events, joint_names, soles, metrics, leg_joints)


def _robot_info(name: str, joint_names, soles):
    from hidyn.model.robots import load_robot

    try:
        robot = load_robot(name)
    except Exception:  # noqa: BLE001 -- the figures still draw, with generic names and no soles
        return joint_names, soles
    return (joint_names or tuple(robot.actuated_joint_names),
            soles or tuple(robot.contacts))


# --------------------------------------------------------------------------- entry points
def plot_result(result, out_dir: str | Path) -> list[Path]:
    """Write the figures that apply to ``result`` into ``out_dir``; returns their paths."""
    return plot_run(run_data_from_result(result), out_dir)


def plot_log(npz_path: str | Path, metrics_path: str | Path | None, out_dir: str | Path) -> list[Path]:
    """Redraw the figures from a saved ``log.npz`` and ``metrics.json``; returns their paths."""
    return plot_run(run_data_from_files(npz_path, metrics_path), out_dir)


def plot_run(run: RunData, out_dir: str | Path) -> list[Path]:
    """Write every figure that applies to ``run``; returns their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figures = [("fig2_torque_tracking.png", fig2_torque_tracking, "tau_des" in run.arrays),
               ("fig4_momentum_cop.png", fig4_momentum_cop, "momentum" in run.arrays),
               ("fig6_tracking.png", fig6_tracking, is_tracking(run)),
               ("fig7_push_force_com.png", fig7_push_force_com, is_push(run)),
               ("solve_time.png", solve_time, "step_time" in run.arrays),
               ("footprints.png", footprints, has_footprints(run))]
    written = []
    for name, draw, applies in figures:
        if applies and len(run.t) > 1:
            fig = draw(run)
            written.append(_save(fig, out / name))
    return written


def is_tracking(run: RunData) -> bool:
    """Whether Fig. 6 applies: a CoM tracking run."""
    return "tracking" in run.events or run.scenario.startswith("track")


def is_push(run: RunData) -> bool:
    """Whether Fig. 7 applies: a push force was applied during the run (a planned push that the
    run did not reach, e.g. after a fall, or a run without one, draws no Fig. 7)."""
    return "push_force" in run.arrays and bool(np.any(np.abs(run.arrays["push_force"]) > 0))


def applied_impulse(run: RunData) -> float:
    """The impulse of the logged push force [N s] (per-tick samples times the tick)."""
    force = np.linalg.norm(run.arrays["push_force"], axis=1)
    dt = float(np.median(np.diff(run.t))) if len(run.t) > 1 else 0.0
    return float(force.sum() * dt)


# --------------------------------------------------------------------------- helpers
def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _intervals(value) -> list[tuple[float, float]] | list[float]:
    """An event value as a list of (t0, t1) intervals, or of instants."""
    if np.isscalar(value):
        return [float(value)]
    value = list(value)
    if len(value) == 2 and all(np.isscalar(v) for v in value):
        return [(float(value[0]), float(value[1]))]
    return [tuple(map(float, v)) if not np.isscalar(v) else float(v) for v in value]


def single_support_intervals(run: RunData) -> list[tuple[float, float]]:
    """Intervals with one contact active, from ``active:<contact>`` arrays (empty if absent)."""
    active = [v for k, v in run.arrays.items() if k.startswith("active:")]
    if len(active) < 2:
        return []
    single = np.sum(active, axis=0) == 1
    edges = np.flatnonzero(np.diff(np.r_[0, single.astype(int), 0]))
    t = run.t
    return [(t[a], t[min(b, len(t) - 1)]) for a, b in zip(edges[::2], edges[1::2])]


def mark_fall(ax: Axes, run: RunData, label: bool = True) -> None:
    """A vertical line at the fall (the end of a run that fell) with its reason."""
    if not run.metrics.get("fell") or not len(run.t):
        return
    t_fall = run.metrics.get("fall_time_s") or float(run.t[-1])
    reason = run.metrics.get("fall_reason", "")
    text = f"fell at {t_fall:.2f} s" + (f" ({reason})" if reason else "")
    ax.axvline(min(t_fall, float(run.t[-1])), color="k", lw=2.0, label=text if label else None)


def shade_events(ax: Axes, run: RunData, label: bool = True) -> None:
    """Shade the run's event intervals (push, board motion, single support), mark instants and
    the fall."""
    mark_fall(ax, run, label)
    events = dict(run.events)
    if "single_support" not in events:
        derived = single_support_intervals(run)
        if derived:
            events["single_support"] = derived
    end = float(run.t[-1]) if len(run.t) else np.inf
    for kind, value in events.items():
        color, text = EVENT_STYLE.get(kind, ("tab:purple", kind.replace("_", " ")))
        if color is None:
            continue
        first = label
        for item in _intervals(value):
            if (item[0] if isinstance(item, tuple) else item) > end:
                continue  # planned after the run ended (e.g. after a fall): not drawn
            lab = text if first else None
            if isinstance(item, tuple):
                ax.axvspan(item[0], item[1], color=color, alpha=0.25, lw=0, label=lab)
            else:
                ax.axvline(item, color=color, ls=":", lw=1.0, label=lab)
            first = False


def _finish_time_axis(ax: Axes, run: RunData) -> None:
    # a run that fell ends on its fall line: leave room to see it
    room = 0.02 * (run.t[-1] - run.t[0]) if run.metrics.get("fell") else 0.0
    ax.set_xlim(run.t[0], run.t[-1] + room)
    ax.grid(alpha=0.3)


def fig2_joints(joint_names: tuple[str, ...], n_tau: int,
                leg_joints: dict[str, str] | None = None) -> list[tuple[str, int]]:
    """(title, index) of the Fig. 2 joints of the left leg: by role when ``leg_joints`` (role ->
    name) has the four, else by name, else the first 4 left-leg joints."""
    names = joint_names or tuple(f"joint {i}" for i in range(n_tau))
    roles = leg_joints or {}
    if all(roles.get(role) in names for role, _ in FIG2_ROLES):
        return [(f"left {title} ({roles[role]})", names.index(roles[role]))
                for role, title in FIG2_ROLES]
    left = [i for i, n in enumerate(names) if "left" in n.lower()]
    chosen = []
    for title, keys in FIG2_JOINTS:
        idx = next((i for i in left if any(k in names[i].lower() for k in keys)), None)
        if idx is not None and idx not in [c[1] for c in chosen]:
            chosen.append((f"left {title} ({names[idx]})", idx))
    if len(chosen) == len(FIG2_JOINTS):
        return chosen
    pool = left or list(range(len(names)))
    return [(names[i], i) for i in pool[:4]]


# --------------------------------------------------------------------------- figures
def fig2_torque_tracking(run: RunData) -> Figure:
    """Fig. 2: desired vs actuator torque of the left hip, knee and ankle joints."""
    tau_des, tau = run.arrays["tau_des"], run.arrays["tau_applied"]
    joints = fig2_joints(run.joint_names, tau_des.shape[1], run.leg_joints)
    fig, axes = plt.subplots(len(joints), 1, sharex=True, figsize=(8, 2.0 * len(joints) + 0.8),
                             squeeze=False)
    for ax, (title, i) in zip(axes[:, 0], joints):
        shade_events(ax, run, label=ax is axes[0, 0])
        # the desired torque is noisy (sensor noise through the controller): thin, underneath
        ax.plot(run.t, tau_des[:, i], color=DESIRED["color"], lw=0.6, alpha=0.8, label="desired")
        ax.plot(run.t, tau[:, i], label="actual (actuator)", **ACTUAL)
        ax.set_title(title, fontsize=10)
        ax.set_ylabel("torque [N m]")
        _finish_time_axis(ax, run)
    axes[0, 0].legend(loc="upper right", fontsize=8, ncol=3)
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle(f"Torque tracking ({run.scenario})")
    fig.tight_layout()
    return fig


def _plot_xyz(ax: Axes, t: np.ndarray, actual: np.ndarray, desired: np.ndarray | None,
              scale: float) -> None:
    for k in range(3):
        ax.plot(t, scale * actual[:, k], color=AXIS_COLORS[k], lw=1.2, label=AXES[k])
        if desired is not None:
            ax.plot(t, scale * desired[:, k], color=AXIS_COLORS[k], lw=1.0, ls="--")


def fig4_momentum_cop(run: RunData) -> Figure:
    """Figs. 4/5: CoG (actual vs desired), linear and angular momentum, CoP in each sole."""
    a, t = run.arrays, run.t
    feet = run.feet()
    fig = plt.figure(figsize=(9, 12))
    grid = fig.add_gridspec(4, max(len(feet), 1), height_ratios=[1, 1, 1, 1.9])
    com0 = a["com"][0]
    panels = [(a["com"] - com0, a["com_des"] - com0, 100.0, "CoG − initial [cm]"),
              (a["momentum"][:, :3], None, 1.0, "linear momentum [N s]"),
              (a["momentum"][:, 3:], None, 1.0, "angular momentum [N m s]")]
    top = None
    for row, (actual, desired, scale, ylabel) in enumerate(panels):
        ax = fig.add_subplot(grid[row, :], sharex=top)
        top = top or ax
        shade_events(ax, run, label=row == 0)
        _plot_xyz(ax, t, actual, desired, scale)
        ax.set_ylabel(ylabel)
        _finish_time_axis(ax, run)
        if row == 0:
            ax.plot([], [], "k-", lw=1.2, label="actual")
            ax.plot([], [], "k--", lw=1.0, label="desired")
            ax.legend(loc="upper right", fontsize=8, ncol=3)
        if row < 2:
            ax.tick_params(labelbottom=False)
    ax.set_xlabel("time [s]")
    for col, foot in enumerate(feet):
        _cop_panel(fig.add_subplot(grid[3, col]), run, foot, legend=col == 0)
    fig.suptitle(f"CoG, momentum and CoP ({run.scenario})")
    fig.tight_layout()
    return fig


def _cop_panel(ax: Axes, run: RunData, foot: str, legend: bool) -> None:
    """The CoP in one sole seen from above, forward up, the foot's left on the left [cm]."""
    meas = run.arrays.get(f"cop_meas:{foot}")
    pred = run.arrays.get(f"cop_pred:{foot}")
    sole = run.sole(foot)
    if sole is not None:
        hx, hy = 50.0 * sole.length, 50.0 * sole.width
        ax.add_patch(Rectangle((-hy, -hx), 2 * hy, 2 * hx, fill=False, color="k", lw=1.5,
                               label="sole"))
        if sole.toe_joint_from_tip is not None:
            x_toe = hx - 100.0 * sole.toe_joint_from_tip
            ax.plot([-hy, hy], [x_toe, x_toe], "k--", lw=1.0, label="toe joint")
        margin = 0.15 * hy
        ax.set_xlim(-hy - margin, hy + margin)
        ax.set_ylim(-hx - margin, hx + margin)
    # sole frame x forward, y left: plot y on the horizontal axis, left to the left
    if meas is not None:
        ax.plot(100.0 * meas[:, 1], 100.0 * meas[:, 0], color="tab:blue", lw=1.2,
                label="measured (F/T)", zorder=3)
    if pred is not None:
        ax.plot(100.0 * pred[:, 1], 100.0 * pred[:, 0], color="tab:red", lw=1.0, ls="--",
                label="predicted")
    ax.set_aspect("equal", adjustable="box")
    ax.invert_xaxis()
    ax.set_xlabel("y (left) [cm]")
    ax.set_ylabel("x (forward) [cm]")
    ax.set_title(foot.replace("_", " "), fontsize=10)
    ax.grid(alpha=0.3)
    if legend:
        ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)


def _rmse(err: np.ndarray, window: np.ndarray) -> float:
    return float(np.sqrt(np.nanmean(err[window] ** 2))) if window.any() else float("nan")


def fig6_tracking(run: RunData) -> Figure:
    """Fig. 6: vertical and forward CoM, position and velocity, desired vs actual, with RMSE."""
    a, t = run.arrays, run.t
    com_des, com = a["com_des"], a["com"]
    vel_des = np.gradient(com_des, t, axis=0)
    window = np.ones_like(t, dtype=bool)
    if "tracking" in run.events:
        t0, t1 = _intervals(run.events["tracking"])[0]
        window = (t >= t0) & (t <= t1)
    fig, axes = plt.subplots(2, 2, sharex=True, figsize=(11, 6.5))
    rmses = []
    for col, (k, name) in enumerate(((2, "vertical (z)"), (0, "forward (x)"))):
        rmse = _rmse(com[:, k] - com_des[:, k], window)
        rmses.append(f"{name.split()[0]} {rmse:.4f} m")
        pos, vel = axes[0, col], axes[1, col]
        pos.plot(t, com[:, k], label="actual", **ACTUAL)
        pos.plot(t, com_des[:, k], label="desired", **DESIRED)
        pos.set_ylabel(f"CoM {name} [m]")
        pos.set_title(f"{name}: RMSE {rmse:.4f} m", fontsize=10)
        vel.plot(t, a["com_vel"][:, k], label="actual", **ACTUAL)
        vel.plot(t, vel_des[:, k], label="desired", **DESIRED)
        vel.set_ylabel(f"CoM velocity {name} [m/s]")
        vel.set_xlabel("time [s]")
        for ax in (pos, vel):
            shade_events(ax, run, label=False)
            _finish_time_axis(ax, run)
    axes[0, 0].legend(loc="upper right", fontsize=8)
    scored = run.metrics.get("com_rmse_m")
    extra = f"; scored 3-D RMSE {scored:.4f} m" if isinstance(scored, float) else ""
    fig.suptitle(f"CoM tracking ({run.scenario}): position RMSE {', '.join(rmses)}{extra}")
    fig.tight_layout()
    return fig


def fig7_push_force_com(run: RunData) -> Figure:
    """Fig. 7: CoM, desired vs actual (top), and the push-force magnitude (bottom)."""
    a, t = run.arrays, run.t
    fig, (top, bottom) = plt.subplots(2, 1, sharex=True, figsize=(8, 6),
                                      gridspec_kw={"height_ratios": [2, 1]})
    com0 = a["com"][0]
    shade_events(top, run)
    _plot_xyz(top, t, a["com"] - com0, a["com_des"] - com0, 100.0)
    top.plot([], [], "k-", lw=1.2, label="actual")
    top.plot([], [], "k--", lw=1.0, label="desired")
    top.set_ylabel("CoM − initial [cm]")
    top.legend(loc="upper right", fontsize=8, ncol=3)
    force = np.linalg.norm(a["push_force"], axis=1) if "push_force" in a else np.zeros_like(t)
    shade_events(bottom, run, label=False)
    bottom.plot(t, force, color="tab:red", lw=1.2, label="push force |F|")
    bottom.set_ylabel("push force [N]")
    bottom.set_xlabel("time [s]")
    bottom.legend(loc="upper right", fontsize=8)
    for ax in (top, bottom):
        _finish_time_axis(ax, run)
    impulse = applied_impulse(run)
    planned = run.metrics.get("impulse_ns")
    plan = (f" of the planned {planned:.1f} N s"
            if isinstance(planned, (int, float)) and abs(planned - impulse) > 0.05 * max(planned, 1e-9)
            else "")
    fell = f", fell at {run.metrics['fall_time_s']:.2f} s" if run.metrics.get("fell") else ""
    fig.suptitle(f"CoM under a push ({run.scenario}): peak {force.max():.0f} N, "
                 f"applied impulse {impulse:.1f} N s{plan}{fell}")
    fig.tight_layout()
    return fig


def has_footprints(run: RunData) -> bool:
    """A run with a step recovery (its metrics list ``steps``) and the soles' ground poses."""
    return "steps" in run.metrics and any(k.startswith("sole_pose:") for k in run.arrays)


def footprints(run: RunData) -> Figure:
    """The ground plane of a step recovery: where each sole stood at the start and where it
    landed, the soles' CoP paths (true, each while loaded), the CoM and the capture point
    ``c + v / omega`` (true state), the push's direction."""
    a, t = run.arrays, run.t
    fig, ax = plt.subplots(figsize=(6.4, 6.4))
    colors = dict(zip(run.feet() or [k.split(":", 1)[1] for k in a if k.startswith("sole_pose:")],
                      ("tab:blue", "tab:orange", "tab:green", "tab:purple"), strict=False))
    steps = run.metrics.get("steps") or []
    for foot, color in colors.items():
        pose = a.get(f"sole_pose:{foot}")
        sole = run.sole(foot)
        if pose is None or sole is None:
            continue
        shown = [0]
        for step in steps:  # where it landed: once its load is on (the end of the log at most)
            if step.get("foot") == foot and step.get("t_touch_s") is not None:
                shown.append(min(int(np.searchsorted(t, step["t_touch_s"] + 0.1)), len(t) - 1))
        for j, k in enumerate(shown):
            x, y, _, yaw = pose[k]
            corners = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1], [1, 1]]) * [
                0.5 * sole.length, 0.5 * sole.width]
            c, s = np.cos(yaw), np.sin(yaw)
            world = corners @ np.array([[c, s], [-s, c]]) + [x, y]
            label = (f"{foot}: start" if j == 0 else f"{foot}: landed" if j == 1 else None)
            ax.plot(world[:, 0], world[:, 1], color=color, lw=1.6 if j else 1.0,
                    ls="-" if j else "--", label=label)
        cop = a.get(f"cop_true:{foot}")
        if cop is not None:
            c, s = np.cos(pose[:, 3]), np.sin(pose[:, 3])
            wx = pose[:, 0] + c * cop[:, 0] - s * cop[:, 1]
            wy = pose[:, 1] + s * cop[:, 0] + c * cop[:, 1]
            ax.plot(wx, wy, ".", color=color, ms=1.5, alpha=0.5, label=f"CoP, {foot}")
    com, vel = a["com"], a["com_vel"]
    # the LIP's height above the lower sole, tick by tick
    ground = np.min([a[k][:, 2] for k in a if k.startswith("sole_pose:")], axis=0)
    omega = np.sqrt(9.81 / np.maximum(com[:, 2] - ground, 1e-3))
    dcm = com[:, :2] + vel[:, :2] / omega[:, None]
    ax.plot(com[:, 0], com[:, 1], color="0.4", lw=1.2, label="CoM")
    ax.plot(dcm[:, 0], dcm[:, 1], color="tab:red", lw=1.2, label="capture point")
    push = a.get("push_force")
    if push is not None and np.abs(push).max() > 0:
        k = int(np.argmax(np.linalg.norm(push[:, :2], axis=1)))
        d = push[k, :2] / np.linalg.norm(push[k, :2])
        ax.annotate("", xy=com[k, :2] + 0.08 * d, xytext=com[k, :2],
                    arrowprops={"arrowstyle": "->", "color": "tab:red", "lw": 1.5})
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (forward) [m]")
    ax.set_ylabel("y (left) [m]")
    outcome = ("fell" if run.metrics.get("fell") else
               "at rest" if run.metrics.get("survived") else "not at rest")
    ax.set_title(f"Footprints ({run.scenario}): {len(steps)} step(s), {outcome}", fontsize=10)
    ax.legend(loc="best", fontsize=7)
    fig.tight_layout()
    return fig


def solve_time(run: RunData) -> Figure:
    """Controller time per tick [ms] against the control period (the 1 ms deadline)."""
    t, ms = run.t, 1e3 * run.arrays["step_time"]
    deadline = 1e3 * float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    fig, ax = plt.subplots(figsize=(8, 3.8))
    shade_events(ax, run)
    ax.plot(t, ms, color="tab:blue", lw=0.6,
            label=f"controller: median {np.median(ms):.3f} ms, p99 {np.percentile(ms, 99):.3f} ms")
    ax.axhline(deadline, color="k", ls=":", lw=1.2, label=f"deadline {deadline:g} ms")
    ax.set_yscale("log")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("controller time per tick [ms]")
    misses = int(np.sum(ms > deadline))
    ax.set_title(f"Solve time ({run.scenario}): {misses} of {len(ms)} ticks over the deadline",
                 fontsize=10)
    _finish_time_axis(ax, run)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return fig
