"""Fig. 3 again: per-cycle solve time of the Table I stepping motion, reduced vs full.

The closed loop runs the ``stepping`` scenario's motion on ``sarcos-full`` with the reduced
formulation (Sect. II-C) driving the robot. At every tick a second controller in the full
formulation (Eq. 12 kept as an equality, 25 more rows and variables on the Sarcos) solves the
very same problem: the same estimated (q, v), the same contact set and a copy of the same task
stack with the same targets. Its command is not applied, so both series are timed on one state
sequence. The plot follows Fig. 3: single-support intervals shaded, the maxima as dotted lines.

With ``repeats`` R > 1 each tick's problem is solved R times, the first R - 1 on copies of the
cascade as it stood before the tick (the same warm start and held rows), the last on the cascade
itself, and each series also keeps the fastest of the R (``*_best``): a solve the machine
preempted or slowed does not set that series' maximum, the problem's own worst tick does
(the paper timed on a real-time system). The plain series are the first solve of each tick.

The stepping script itself is the one of :func:`hidyn.experiments.scenarios.stepping.stepping`,
driven here step by step (the scenario runs its loop to the end, with no place for a second
controller), through the same public pieces: the force regulariser's ``unload``,
``set_active_contacts`` and a swing-foot :class:`~hidyn.tasks.FrameTask`.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hidyn.controller import Controller
from hidyn.experiments.loop import ClosedLoop
from hidyn.experiments.metrics import detect_fall
from hidyn.experiments.scenarios.stepping import stepping_script
from hidyn.hqp import HierarchicalSolver
from hidyn.sim import Conditions


@dataclass
class Fig3Result:
    """Per-tick cascade solve times [s] (wall and thread CPU) of both formulations on the
    same states, and whether each solve reached every level."""

    t: np.ndarray
    reduced_solve: np.ndarray
    full_solve: np.ndarray
    reduced_ok: np.ndarray
    full_ok: np.ndarray
    reduced_cpu: np.ndarray
    full_cpu: np.ndarray
    single_support: list[tuple[float, float]] = field(default_factory=list)
    reduced_cpu_best: np.ndarray | None = None
    full_cpu_best: np.ndarray | None = None
    repeats: int = 1
    fell: bool = False
    fall_reason: str = ""
    variables: dict = field(default_factory=dict)

    def summary(self) -> dict:
        """Medians, p99s and maxima [ms] and the full/reduced ratios."""
        out: dict = {"ticks": int(self.t.size), "fell": self.fell, "fall_reason": self.fall_reason,
                     "single_support_s": [list(iv) for iv in self.single_support],
                     "variables": self.variables, "repeats": self.repeats}
        series = [("reduced_solve", self.reduced_solve), ("full_solve", self.full_solve),
                  ("reduced_cpu", self.reduced_cpu), ("full_cpu", self.full_cpu)]
        if self.reduced_cpu_best is not None and self.full_cpu_best is not None:
            series += [("reduced_cpu_best", self.reduced_cpu_best),
                       ("full_cpu_best", self.full_cpu_best)]
        for name, x in series:
            out[f"{name}_ms"] = {"median": float(np.median(x) * 1e3),
                                 "p99": float(np.percentile(x, 99) * 1e3),
                                 "max": float(x.max() * 1e3)}
        for stat in ("median", "p99", "max"):
            out[f"ratio_full_over_reduced_{stat}"] = (out["full_solve_ms"][stat]
                                                       / out["reduced_solve_ms"][stat])
            out[f"cpu_ratio_full_over_reduced_{stat}"] = (out["full_cpu_ms"][stat]
                                                           / out["reduced_cpu_ms"][stat])
            if "reduced_cpu_best_ms" in out:
                out[f"best_cpu_ratio_full_over_reduced_{stat}"] = (
                    out["full_cpu_best_ms"][stat] / out["reduced_cpu_best_ms"][stat])
        single = np.zeros(self.t.shape, dtype=bool)
        for t0, t1 in self.single_support:
            single |= (self.t >= t0) & (self.t < t1)
        first_switch = self.single_support[0][0] if self.single_support else np.inf
        phases = {"initial_double_support": self.t < first_switch, "single_support": single,
                  "double_support_all": ~single}
        out["phases_cpu_ms"] = {}
        for phase, mask in phases.items():
            if not mask.any():
                continue
            r, f = self.reduced_cpu[mask] * 1e3, self.full_cpu[mask] * 1e3
            out["phases_cpu_ms"][phase] = {
                "ticks": int(mask.sum()),
                "reduced": {"median": float(np.median(r)), "max": float(r.max())},
                "full": {"median": float(np.median(f)), "max": float(f.max())},
                "ratio_median": float(np.median(f) / np.median(r)),
                "ratio_max": float(f.max() / r.max())}
        out["all_levels_solved_fraction"] = {"reduced": float(np.mean(self.reduced_ok)),
                                              "full": float(np.mean(self.full_ok))}
        out["reduction_of_max_percent"] = 100.0 * (1 - 1 / out["ratio_full_over_reduced_max"])
        out["cpu_reduction_of_max_percent"] = 100.0 * (1 - 1 / out["cpu_ratio_full_over_reduced_max"])
        return out


class _Shadow:
    """At the start of tick k+1, solve tick k's problem again in one formulation (not applied).

    The driving controller's state holds tick k's estimate (q, v) and its stack tick k's
    targets. The shadow builds the hierarchy from a deep copy of that stack (so integral terms
    are not advanced twice) for the same contact set, in its own formulation, and solves it
    with its own warm-started cascade, as :meth:`Controller.step` does. The solve is timed in
    wall-clock time and in thread CPU time, which the preemptions of a busy machine do not
    inflate (run with ``OMP_NUM_THREADS=1`` so that BLAS stays on the timed thread).
    """

    def __init__(self, loop: ClosedLoop, formulation: str, backend: str = "daqp",
                 repeats: int = 1) -> None:
        self.loop = loop
        self.repeats = max(int(repeats), 1)
        self.best: list[float] = []  # [s] CPU, the fastest of the tick's repeats
        self.ctrl = Controller(loop.robot, copy.deepcopy(loop.stack), formulation=formulation)  # type: ignore[arg-type]
        self.backend = backend
        self._solvers: dict[tuple[str, ...], HierarchicalSolver] = {}
        self.t: list[float] = []
        self.solve: list[float] = []
        self.cpu: list[float] = []
        self.ok: list[bool] = []
        self.variables: dict = {}

    def __call__(self, lp: ClosedLoop, t: float) -> None:
        if lp.last_output is None:
            return
        state = lp.controller.state
        contacts = tuple(lp.controller.active_contacts)
        self.ctrl.set_active_contacts(contacts)
        stack = copy.deepcopy(lp.stack)
        self.ctrl.state.update(state.q.copy(), state.v.copy())
        layout = self.ctrl.layout
        levels = stack.build_levels(self.ctrl.state, layout)
        solver = self._solvers.get(contacts)
        if solver is None:
            solver = HierarchicalSolver(layout.n, backend=self.backend, start_from_previous=True)
            self._solvers[contacts] = solver
        cpus, walls = [], []
        for r in range(self.repeats):  # copies of the cascade first, the cascade itself last
            s = solver if r == self.repeats - 1 else copy.deepcopy(solver)
            c0 = time.thread_time()
            t0 = time.perf_counter()
            sol = s.solve(levels)
            walls.append(time.perf_counter() - t0)
            cpus.append(time.thread_time() - c0)
        self.solve.append(walls[0])
        self.cpu.append(cpus[0])
        self.best.append(min(cpus))
        self.t.append(t - lp.dt)
        self.ok.append(bool(sol.ok))
        self.variables[f"{len(contacts)} contacts"] = layout.n


def run_fig3(duration: float = 6.0, conditions: str = "real", seed: int = 0,
             robot: str = "sarcos-full", repeats: int = 1) -> Fig3Result:
    """Run the stepping motion with the reduced controller and the full one as a shadow
    (``repeats``: solves per tick and formulation, see the module's docstring)."""
    cond = Conditions.ideal() if conditions == "ideal" else Conditions.real(seed=seed)
    loop = ClosedLoop(robot, cond, controller="hidyn", stack="table1-stepping",
                      formulation="reduced")
    loop.reset()
    reduced, full = _Shadow(loop, "reduced", repeats=repeats), _Shadow(loop, "full", repeats=repeats)
    script, steps = stepping_script(loop)  # the registered scenario's motion
    loop.on_tick += [reduced, full, script]  # shadows first: they redo the previous tick
    reason = ""
    for _ in range(round(duration / loop.dt)):
        loop.step()
        reason = detect_fall(loop)
        if reason:
            break
    reduced(loop, loop.tick * loop.dt)  # the last tick
    full(loop, loop.tick * loop.dt)
    t = np.asarray(full.t)
    end = float(t[-1]) if t.size else 0.0
    t_lift, t_touch = steps["t_lift"], steps["t_touch"]
    single = [(t_lift, t_touch if t_touch is not None else end)] if t_lift is not None else []
    variables = {k: {"reduced": n, "full": full.variables[k]} for k, n in reduced.variables.items()}
    return Fig3Result(t=t, reduced_solve=np.asarray(reduced.solve),
                      full_solve=np.asarray(full.solve),
                      reduced_ok=np.asarray(reduced.ok), full_ok=np.asarray(full.ok),
                      reduced_cpu=np.asarray(reduced.cpu), full_cpu=np.asarray(full.cpu),
                      single_support=single, fell=bool(reason),
                      fall_reason=reason, variables=variables,
                      reduced_cpu_best=np.asarray(reduced.best) if repeats > 1 else None,
                      full_cpu_best=np.asarray(full.best) if repeats > 1 else None,
                      repeats=max(int(repeats), 1))


def plot_fig3(result: Fig3Result, path: str | Path) -> Path:
    """Fig. 3: cascade solve CPU time per cycle, reduced (red) and full (blue), maxima dotted."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3.2))
    for t0, t1 in result.single_support:
        ax.axvspan(t0, t1, color="0.85", label="single support")
    ax.plot(result.t, result.full_cpu * 1e3, color="tab:blue", lw=0.6, label="full EoM (Eq. 12)")
    ax.plot(result.t, result.reduced_cpu * 1e3, color="tab:red", lw=0.6,
            label="reduced (Sect. II-C)")
    ax.axhline(result.full_cpu.max() * 1e3, color="tab:blue", ls=":")
    ax.axhline(result.reduced_cpu.max() * 1e3, color="tab:red", ls=":")
    s = result.summary()
    title = (f"Table I stepping on sarcos-full: max full / reduced = "
             f"{s['cpu_ratio_full_over_reduced_max']:.2f}, median "
             f"{s['cpu_ratio_full_over_reduced_median']:.2f}")
    if result.reduced_cpu_best is not None and result.full_cpu_best is not None:
        ax.axhline(result.full_cpu_best.max() * 1e3, color="tab:blue", ls="--", lw=0.8)
        ax.axhline(result.reduced_cpu_best.max() * 1e3, color="tab:red", ls="--", lw=0.8)
        title += (f"; fastest of {result.repeats} (dashed maxima): max "
                  f"{s['best_cpu_ratio_full_over_reduced_max']:.2f}")
    ax.set_title(title, fontsize=8)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("cascade solve, CPU time [ms]")
    ax.set_yscale("log")
    ax.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path
