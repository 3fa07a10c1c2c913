"""Sweeps as independent episodes: one push run each, on a local process pool or on Ray.

An :class:`Episode` is a frozen set of parameters (controller, support phase, direction,
impulse, push point, model error, seed, duration). Running it is deterministic per seed: the
plant, the sensor noise and the controllers have no other source of randomness and no
deadline. Its result row holds the parameters, the metrics, the package versions and the git
commit; rows are appended to a Parquet file (:class:`ResultStore`) as episodes finish, and
an episode whose id is already there is not run again (resume).

Back-ends:
    local: a ``multiprocessing`` pool (spawn) on at most ``os.cpu_count()`` workers, with a
        progress bar (tqdm when installed).
    ray: the same episodes as Ray tasks on ``ray.init(address=...)`` (a local cluster when no
        address is given); the workers must be able to import hidyn (``pip install hidyn[ray]``
        on every node).
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.metadata
import json
import multiprocessing
import os
import subprocess
import sys
import time
import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self

import numpy as np

from hidyn.controller.balance import COP_REGIONS, DEFAULT_BALANCE, DEFAULT_COP_REGION
from hidyn.errors import ConfigurationError, HidynError
from hidyn.experiments.scenarios.push import PUSH_OBSERVER_GATE

#: hidyn with a designed momentum feedback, by controller key ``hidyn-<balance>-<cop region>``
#: (``hidyn run --balance BALANCE --cop-region REGION``), ``-split`` when the demanded CoP also
#: shares the wrench between the soles (``BalanceDesign.distribute``): (StackGains.balance,
#: BalanceDesign.cop_region, BalanceDesign.distribute)
DESIGNED = {f"hidyn-{law}-{region}{'-split' if split else ''}": (law, region, split)
            for law in ("lqr", "dcm")
            for region in sorted(COP_REGIONS, key=lambda r: r != DEFAULT_COP_REGION)
            for split in (False, True)}
#: the default controller of the sweeps, as of ``hidyn run``: the designed LQR, octagon region
DEFAULT_CONTROLLER = ("hidyn-paper" if DEFAULT_BALANCE == "paper"
                      else f"hidyn-{DEFAULT_BALANCE}-{DEFAULT_COP_REGION}")
#: every controller key: the designed ones, ``hidyn-paper`` (the paper's PD, Eq. 17,
#: ``hidyn run --balance paper``), ``baseline`` (ID + force optimisation [8]) and ``weighted``
#: (TSID's biped set-up as two weighted levels, :mod:`hidyn.studies.tsid_peer`)
#: hidyn controllers that step when the feet cannot hold the push (``hidyn run push
#: --recovery step``, :class:`hidyn.controller.step_recovery.StepRecovery`; double support):
#: ``<key>-step`` -> the key of the same controller standing
STEPPING = {f"{key}-step": key for key, (_, _, split) in DESIGNED.items() if not split}
CONTROLLERS = (*DESIGNED, "hidyn-paper", "baseline", "weighted", *STEPPING)
#: the keys of earlier releases, accepted for one release (a FutureWarning; the CLI says so on
#: stderr): the sweeps' "hidyn" was the paper's PD and "hidyn-lqr" the box region
DEPRECATED_CONTROLLERS = {"hidyn": "hidyn-paper", "tsid-like": "weighted",
                          "hidyn-dcm": "hidyn-dcm-box", "hidyn-lqr": "hidyn-lqr-box",
                          "hidyn-lqr-diamond": "hidyn-lqr-octagon",
                          "hidyn-lqr-split": "hidyn-lqr-octagon-split"}
SUPPORTS = ("double", "single")
#: push of the double-support episodes: start [s] and width [s] (as the "push" scenario)
PUSH_START, PUSH_WIDTH = 1.0, 0.1
#: columns that depend on wall-clock time (left out when comparing runs)
TIMING_COLUMNS = ("solve_ms_median", "solve_ms_p99", "solve_ms_max", "deadline_misses",
                  "realtime_factor", "wall_s", "finished_at")
_PACKAGES = ("hidyn", "numpy", "scipy", "pin", "mujoco", "daqp", "proxsuite", "pyarrow", "ray")


class MissingExtraError(HidynError):
    """An optional dependency is not installed; the message names the pip extra."""


def controller_key(name: str, *, warn: bool = True, stacklevel: int = 2) -> str:
    """The current key of controller ``name`` (:data:`CONTROLLERS`); a key of an earlier
    release (:data:`DEPRECATED_CONTROLLERS`) is mapped, with a :class:`FutureWarning` if
    ``warn``.

    Raises:
        ConfigurationError: an unknown name."""
    if name in CONTROLLERS:
        return name
    if name in DEPRECATED_CONTROLLERS:
        if warn:
            warnings.warn(f"controller {name!r} is deprecated and will be refused in the next "
                          f"release; use {DEPRECATED_CONTROLLERS[name]!r}", FutureWarning,
                          stacklevel=stacklevel + 1)
        return DEPRECATED_CONTROLLERS[name]
    raise ConfigurationError(f"unknown controller {name!r}; use one of {CONTROLLERS}")


def controller_label(key: str) -> str:
    """How a controller is named in tables and plots: its key, then what it is."""
    key = controller_key(key, warn=False)
    if key in STEPPING:
        standing = STEPPING[key]
        what = controller_label(standing)[len(standing):].rstrip(")")
        return f"{key}{what}, stepping)"
    if key == "weighted":
        from hidyn.studies.tsid_peer import LABEL

        return LABEL
    if key in DESIGNED:
        law, region, split = DESIGNED[key]
        what = {"lqr": "LQR", "dcm": "capture-point"}[law]
        return (f"{key} (hidyn, {what} momentum feedback, {region} CoP region"
                + (", load split)" if split else ")"))
    return {"baseline": "baseline [8] (ID + force optimisation)",
            "hidyn-paper": "hidyn-paper (hidyn, the paper's momentum PD, Eq. 17)"}[key]


# ------------------------------------------------------------------- episode
@dataclass(frozen=True)
class Episode:
    """One run: a push of ``impulse_ns`` at ``point`` along ``direction_deg``.

    Attributes:
        sweep: name of the sweep the episode belongs to ("envelope", "grid", ...).
        controller: a key of :data:`CONTROLLERS` (default :data:`DEFAULT_CONTROLLER`):
            ``hidyn-<balance>-<cop region>[-split]`` (:data:`DESIGNED`), ``hidyn-paper``,
            ``baseline`` or ``weighted`` (double support only; the ``-split`` variants and
            the stepping ``-step`` ones, :data:`STEPPING`, too); a key of an earlier release
            is mapped (:data:`DEPRECATED_CONTROLLERS`).
        support: "double" (the "push" scenario, push at 1 s for 0.1 s) or "single" (the
            "single-support" scenario, half-sine push at 5 s).
        direction_deg: [deg], 0 = forward, 90 = left.
        impulse_ns: [N s].
        point: push point ("pelvis", "left_hip", ...).
        model_error: relative mass error of the plant against the controller's model (the
            plant's masses and inertias are scaled by ``1 + model_error``, on top of the real
            conditions' added base mass and joint friction).
        seed: sensor-noise seed.
        duration: simulated time [s] (at most: envelope episodes stop once judged).
        robot: robot name.
        rest_hold: [s] the robot must be back at rest this long after the push to survive
            (:class:`hidyn.studies.survival.RestCriteria`).
    """

    sweep: str = "grid"
    controller: str = DEFAULT_CONTROLLER
    support: str = "double"
    direction_deg: float = 0.0
    impulse_ns: float = 8.0
    point: str = "pelvis"
    model_error: float = 0.0
    seed: int = 0
    duration: float = 3.0
    robot: str = "sarcos-lower-body"
    rest_hold: float = 2.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "controller", controller_key(self.controller, stacklevel=4))
        if self.support not in SUPPORTS:
            raise ConfigurationError(f"support must be one of {SUPPORTS}, got {self.support!r}")
        if self.support == "single" and self.controller == "weighted":
            raise ConfigurationError("the weighted peer is TSID's double-support biped balance "
                                     "set-up; run it with support='double'")
        if self.support == "single" and self.controller in DESIGNED and \
                DESIGNED[self.controller][2]:
            raise ConfigurationError(f"{self.controller!r} runs the double-support push only "
                                     "(the single-support scenario takes every controller but "
                                     "'weighted' and the '-split' variants)")
        if self.support == "single" and self.controller in STEPPING:
            raise ConfigurationError(f"{self.controller!r} steps in the double-support push "
                                     "only; use support='double'")
        if self.support == "single" and self.model_error != 0.0:
            raise ConfigurationError("single-support episodes run the 'single-support' scenario "
                                     "under its real conditions; model_error must be 0")
        if (self.impulse_ns < 0 or self.duration <= 0 or self.model_error <= -1
                or not self.rest_hold > 0):
            raise ConfigurationError(f"bad episode: impulse {self.impulse_ns} N s, duration "
                                     f"{self.duration} s, model error {self.model_error}, "
                                     f"rest hold {self.rest_hold} s")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @property
    def id(self) -> str:
        """Stable id of the parameters (16 hex digits)."""
        d = self.to_dict()
        d["direction_deg"] = round(float(d["direction_deg"]), 6)
        d["impulse_ns"] = round(float(d["impulse_ns"]), 6)
        blob = json.dumps(d, sort_keys=True).encode()
        return hashlib.sha1(blob).hexdigest()[:16]


#: the joint observer's innovation gate [sd] of the double-support episodes' estimator, the
#: ``push`` scenario's (:data:`hidyn.experiments.scenarios.push.PUSH_OBSERVER_GATE`, which says
#: why; off in ``Conditions.real()``)
ENVELOPE_OBSERVER_GATE = PUSH_OBSERVER_GATE


def _conditions(episode: Episode):
    from hidyn.sim import Conditions

    cond = Conditions.real(seed=episode.seed)
    cond = dataclasses.replace(cond, estimator=dataclasses.replace(
        cond.estimator, observer_gate=ENVELOPE_OBSERVER_GATE))
    if episode.model_error:
        plant = cond.plant
        error = dataclasses.replace(plant.model_error, mass_scale=1.0 + episode.model_error)
        cond = dataclasses.replace(cond, plant=dataclasses.replace(plant, model_error=error))
    return cond


def make_loop(episode: Episode):
    """The reset closed loop of a double-support episode, for any of :data:`CONTROLLERS`."""
    from hidyn.experiments.loop import ClosedLoop

    kind = "baseline" if episode.controller == "baseline" else "hidyn"
    controller = STEPPING.get(episode.controller, episode.controller)
    options = None
    if controller in DESIGNED:
        from hidyn.controller.balance import BalanceDesign
        from hidyn.controller.paper_stacks import StackGains
        from hidyn.model.robots import load_robot

        law, region, split = DESIGNED[controller]
        # as ScenarioOptions.stack_options (hidyn run): the defaults scaled to the robot
        options = {"gains": StackGains.for_robot(load_robot(episode.robot), balance=law,
                                                 balance_design=BalanceDesign(
                                                     cop_region=region, distribute=split))}
    loop = ClosedLoop(episode.robot, _conditions(episode), controller=kind, stack="table2-balance",
                      stack_options=options)
    if episode.controller == "weighted":
        from hidyn.studies.tsid_peer import weighted_controller

        loop.controller = weighted_controller(loop.robot)
        loop.stack = loop.controller.stack
    if episode.controller in STEPPING:  # as hidyn run push --recovery step
        from hidyn.controller.step_recovery import StepRecovery

        loop.recovery = StepRecovery(loop.controller, loop.dt)
    loop.reset()
    return loop


def _run_double(episode: Episode) -> dict:
    """The push episode, judged by :class:`~hidyn.studies.survival.RestMonitor`; envelope
    episodes stop as soon as the verdict is certain."""
    from hidyn.experiments.metrics import compute_metrics, detect_fall
    from hidyn.experiments.scenarios import push_body
    from hidyn.studies.survival import RestCriteria, RestMonitor

    loop = make_loop(episode)
    body = push_body(loop, episode.point)
    u = np.array([np.cos(np.radians(episode.direction_deg)),
                  np.sin(np.radians(episode.direction_deg)), 0.0])
    if episode.impulse_ns > 0:
        loop.plant.apply_push(body, episode.impulse_ns / PUSH_WIDTH * u, start=PUSH_START,
                              duration=PUSH_WIDTH)
    criteria = RestCriteria(hold=episode.rest_hold)
    if loop.recovery is not None:  # as the push scenario's: a sole may tip or lift in a step
        from hidyn.experiments.scenarios.push import STEPPING_REST

        criteria = dataclasses.replace(STEPPING_REST, hold=episode.rest_hold)
    monitor = RestMonitor(loop, [c.frame for c in loop.robot.contacts], PUSH_START + PUSH_WIDTH,
                          criteria, stop_when_survived=episode.sweep == "envelope")

    def stop(lp) -> str:
        return detect_fall(lp) or monitor(lp)

    reason = loop.run(episode.duration, stop=stop)
    fell = bool(reason) and not monitor.survived
    metrics = compute_metrics(loop, fell, reason if fell else "",
                              disturbance_end=PUSH_START + PUSH_WIDTH)
    metrics["push_body"] = body
    verdict = monitor.verdict()
    if fell and not monitor.failed:
        verdict.update(survived=False, judgement=f"fell: {reason}")
    metrics.update(verdict)
    if loop.recovery is not None:
        from hidyn.experiments.scenarios.phases import recovery_metrics

        steps = recovery_metrics(loop)
        metrics.update(step_count=steps["step_count"],
                       max_torque_jump_nm=steps.get("max_torque_jump_nm"),
                       max_stance_slip_m=steps.get("max_stance_slip_m"))
    return metrics


def judge_log(loop, after: float, hold: float, com_speed: float = 0.02) -> dict:
    """Survival judged after the run from the log alone (CoM speed, true): at rest for the
    last ``hold`` seconds, which must all lie after ``after``. Weaker than the tick-by-tick
    :class:`~hidyn.studies.survival.RestMonitor` (no pelvis or sole check) and used only where
    the run is not built here (the single-support scenario)."""
    t = np.asarray(loop.log.t, dtype=float)
    if t.size == 0:
        return {"survived": False, "judgement": "no ticks", "rest_since_s": None}
    end = float(t[-1] + loop.dt)
    speed = np.linalg.norm(np.asarray(loop.log.com_vel, dtype=float), axis=1)
    moving = np.flatnonzero((speed > com_speed) | (t < after))
    since = float(t[moving[-1]] + loop.dt) if moving.size else float(t[0])
    ok = end - since >= hold - 1e-9
    text = (f"CoM at rest from {since:.2f} s to the end ({end:.2f} s)" if ok
            else f"CoM not at rest for {hold:g} s by {end:.2f} s")
    return {"survived": bool(ok), "judgement": text + " (judged on the log)",
            "rest_since_s": since if ok else None}


def _run_single(episode: Episode) -> dict:
    from hidyn.experiments.registry import run_scenario

    law, region, _ = DESIGNED.get(episode.controller, ("paper", DEFAULT_COP_REGION, False))
    result = run_scenario("single-support", robot=episode.robot,
                          controller="baseline" if episode.controller == "baseline" else "hidyn",
                          seed=episode.seed, duration=episode.duration,
                          impulse=episode.impulse_ns, direction=episode.direction_deg,
                          point=episode.point, balance=law, cop_region=region)
    metrics = result.metrics
    after = result.events.get("push", (0.0, 0.0))[1]
    if metrics.get("fell"):
        metrics.update(survived=False, judgement=f"fell: {metrics.get('fall_reason')}",
                       rest_since_s=None)
    else:
        metrics.update(judge_log(result.loop, after, episode.rest_hold))
    return metrics


_METRICS = ("survived", "judgement", "rest_since_s", "fell", "fall_reason", "duration_s", "max_com_deviation_m", "recovery_time_s",
            "min_true_cop_margin_m", "min_measured_cop_margin_m", "max_foot_slip_m", "cop_prediction_error_m", "max_torque_step_nm",
            "deadline_misses", "realtime_factor", "mean_qp_solves", "push_body", "step_count",
            "max_torque_jump_nm", "max_stance_slip_m")


def run_episode(params: dict) -> dict:
    """Run one episode (its :meth:`Episode.to_dict`); returns its result row (plain types).

    A failure inside the run is a result (``error`` set, ``fell`` None), not an exception, so
    one bad episode does not stop a sweep.
    """
    episode = Episode(**params)
    start = time.perf_counter()
    row: dict[str, Any] = {"episode_id": episode.id, **episode.to_dict(),
                           "controller_label": controller_label(episode.controller)}
    try:
        metrics = _run_double(episode) if episode.support == "double" else _run_single(episode)
        error = ""
    except HidynError as e:
        metrics, error = {"survived": False}, f"{type(e).__name__}: {e}"
    for key in _METRICS:
        value = metrics.get(key)
        row[key] = value.item() if isinstance(value, np.generic) else value
    for stat in ("median", "p99", "max"):
        row[f"solve_ms_{stat}"] = metrics.get("solve_ms", {}).get(stat)
    row["error"] = error
    row["wall_s"] = time.perf_counter() - start
    row["finished_at"] = time.time()
    row.update(provenance())
    return row


_PROVENANCE: dict | None = None


def provenance() -> dict:
    """Package versions (``version_<name>``) and the git commit of the hidyn checkout."""
    global _PROVENANCE
    if _PROVENANCE is None:
        out: dict[str, Any] = {}
        for name in _PACKAGES:
            try:
                out[f"version_{name}"] = importlib.metadata.version(name)
            except importlib.metadata.PackageNotFoundError:
                out[f"version_{name}"] = None
        root = Path(__file__).resolve().parents[2]
        try:
            commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                                    text=True, timeout=10, check=False).stdout.strip()
        except (OSError, subprocess.TimeoutExpired):
            commit = ""
        out["git_commit"] = commit or None
        out["python"] = sys.version.split()[0]
        _PROVENANCE = out
    return dict(_PROVENANCE)


# --------------------------------------------------------------------- store
def _pyarrow():
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError as e:
        raise MissingExtraError("writing results needs pyarrow: pip install 'hidyn[studies]'") from e
    return pa, pq


class ResultStore:
    """Result rows in one Parquet file, appended as episodes finish (atomic rewrite).

    Args:
        path: the .parquet file (created with its folder on the first append).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._rows: list[dict] | None = None

    def rows(self) -> list[dict]:
        """Every row stored, oldest first."""
        if self._rows is None:
            if self.path.exists():
                _, pq = _pyarrow()
                self._rows = pq.read_table(self.path).to_pylist()
            else:
                self._rows = []
        return list(self._rows)

    def by_id(self) -> dict[str, dict]:
        """The latest row of each episode id."""
        return {r["episode_id"]: r for r in self.rows()}

    def append(self, new: Sequence[dict]) -> None:
        if not new:
            return
        pa, pq = _pyarrow()
        rows = self.rows() + list(new)
        # every row with every column any row has (a column newer than the stored rows is
        # None there): the table's schema would otherwise be the first row's keys alone
        keys = dict.fromkeys(k for r in rows for k in r)
        rows = [{k: r.get(k) for k in keys} for r in rows]
        table = pa.Table.from_pylist(rows)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(".parquet.tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, self.path)
        self._rows = rows


# ------------------------------------------------------------------ back-ends
class _Progress:
    def __init__(self, total: int, desc: str, enabled: bool) -> None:
        self.bar = None
        self.n, self.total, self.desc, self.enabled = 0, total, desc, enabled and total > 0
        if self.enabled:
            try:
                from tqdm import tqdm

                self.bar = tqdm(total=total, desc=desc, unit="episode", file=sys.stderr)
            except ImportError:
                pass

    def update(self) -> None:
        self.n += 1
        if self.bar is not None:
            self.bar.update(1)
        elif self.enabled:
            print(f"\r{self.desc}: {self.n}/{self.total} episodes", end="", file=sys.stderr,
                  flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        elif self.enabled:
            print(file=sys.stderr)


class Backend:
    """Runs batches of episode dicts; a context manager that owns its workers."""

    name = "base"

    def imap(self, params: list[dict]) -> Iterator[dict]:  # pragma: no cover - interface
        raise NotImplementedError

    def close(self) -> None:
        pass

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class LocalBackend(Backend):
    """A spawn-context process pool on ``workers`` processes (default: every core).

    With one worker the episodes run in this process (same results, no start-up cost).
    """

    name = "local"

    def __init__(self, workers: int | None = None) -> None:
        cores = os.cpu_count() or 1
        self.workers = max(1, min(cores, workers or cores))
        self._pool = None

    def imap(self, params: list[dict]) -> Iterator[dict]:
        if self.workers == 1 or len(params) <= 1:
            yield from map(run_episode, params)
            return
        if self._pool is None:
            for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
                os.environ.setdefault(var, "1")  # one BLAS thread per worker process
            self._pool = multiprocessing.get_context("spawn").Pool(self.workers)
        yield from self._pool.imap_unordered(run_episode, params)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.close()
            self._pool.join()
            self._pool = None


def import_ray():
    """The ``ray`` module, or :class:`MissingExtraError` naming the extra."""
    try:
        import ray
    except ImportError as e:
        raise MissingExtraError("the ray back-end needs Ray: pip install 'hidyn[ray]'") from e
    return ray


class RayBackend(Backend):
    """Episodes as Ray tasks (one CPU each) on ``address`` or on a new local cluster.

    Args:
        address: a Ray cluster address ("auto", "ray://host:10001", ...); None starts a
            local cluster with ``workers`` CPUs (default: every core).
    """

    name = "ray"

    def __init__(self, address: str | None = None, workers: int | None = None) -> None:
        self.ray = import_ray()
        self._started = False
        if not self.ray.is_initialized():
            if address:
                self.ray.init(address=address, log_to_driver=False)
            else:
                self.ray.init(num_cpus=workers or os.cpu_count(), include_dashboard=False,
                              log_to_driver=False)
            self._started = True
        self._remote = self.ray.remote(num_cpus=1)(run_episode)

    def imap(self, params: list[dict]) -> Iterator[dict]:
        pending = [self._remote.remote(p) for p in params]
        while pending:
            done, pending = self.ray.wait(pending, num_returns=1)
            yield self.ray.get(done[0])

    def close(self) -> None:
        if self._started:
            self.ray.shutdown()
            self._started = False


def make_backend(name: str, workers: int | None = None, address: str | None = None) -> Backend:
    """A back-end by name ("local" or "ray").

    Raises:
        ConfigurationError: unknown name. MissingExtraError: Ray is not installed.
    """
    if name == "local":
        return LocalBackend(workers)
    if name == "ray":
        return RayBackend(address, workers)
    raise ConfigurationError(f"unknown back-end {name!r}; use 'local' or 'ray'")


def run_episodes(episodes: Iterable[Episode], store: ResultStore, backend: Backend,
                 progress: bool = True, desc: str = "sweep") -> list[dict]:
    """Run the episodes not yet in ``store``; rows are appended as they finish.

    Returns:
        The rows of every requested episode (stored ones included), in request order.
    """
    episodes = list(episodes)
    done = store.by_id()
    todo, seen = [], set()
    for e in episodes:
        if e.id not in done and e.id not in seen:
            todo.append(e.to_dict())
            seen.add(e.id)
    bar = _Progress(len(todo), desc, progress)
    try:
        for row in backend.imap(todo):
            store.append([row])
            bar.update()
    finally:
        bar.close()
    done = store.by_id()
    return [done[e.id] for e in episodes]


# ---------------------------------------------------------------------- grid
def grid(sweep: str = "grid", **axes: Sequence[Any]) -> list[Episode]:
    """Every combination of the given axes (names of :class:`Episode` fields)."""
    names = list(axes)
    unknown = set(names) - {f.name for f in dataclasses.fields(Episode)}
    if unknown:
        raise ConfigurationError(f"unknown sweep axes {sorted(unknown)}; use fields of Episode: "
                                 f"{[f.name for f in dataclasses.fields(Episode)]}")
    out = [Episode(sweep=sweep)]
    for name in names:
        out = [dataclasses.replace(e, **{name: v}) for e in out for v in axes[name]]
    return out


def compare_rows(a: Sequence[dict], b: Sequence[dict],
                 ignore: Callable[[str], bool] = lambda k: k in TIMING_COLUMNS
                 or k.startswith("version_ray")) -> list[str]:
    """Differences between two result lists matched by episode id (timings ignored)."""
    ia, ib = {r["episode_id"]: r for r in a}, {r["episode_id"]: r for r in b}
    diffs = []
    for key in sorted(set(ia) | set(ib)):
        if key not in ia or key not in ib:
            diffs.append(f"{key}: only in one")
            continue
        for col in sorted(set(ia[key]) | set(ib[key])):
            if not ignore(col) and ia[key].get(col) != ib[key].get(col):
                diffs.append(f"{key}.{col}: {ia[key].get(col)!r} != {ib[key].get(col)!r}")
    return diffs
