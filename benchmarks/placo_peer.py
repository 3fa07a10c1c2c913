#!/usr/bin/env python3
"""hidyn's Table II tick against placo 0.10.2's ``DynamicsSolver``, interleaved in one run.

Run (from the project root, in hidyn's venv)::

    python benchmarks/placo_peer.py [--robots sarcos-lower-body talos] [--ticks 2000]
        [--block 200] [--json out.json] [--placo-venv DIR] [--hidyn-path DIR]
    python benchmarks/placo_peer.py --setup      # creates the placo venv (default .venv-placo)

placo pins ``pin==3.8.0`` and hidyn ``pin==4.1.0``, so the two cannot share a venv. The parent
(hidyn's venv) spawns one worker process per controller: the hidyn worker with hidyn's Python,
the placo worker with the placo venv's Python (this same file, ``--worker hidyn|placo``). They
talk over pipes, one JSON message a line; the state sequence goes once, as an ``.npz`` file.
Both workers build their controller once (set-up time reported apart), then run the same
sequence in blocks of ``--block`` ticks, interleaved A B B A (A = hidyn, B = placo), each
worker timing each tick itself with ``time.perf_counter`` (wall) and ``time.thread_time``
(thread CPU). Both get the same BLAS thread count (1 unless OMP_NUM_THREADS etc. are set).

A tick, on both sides: take (q, v) from the sequence, update the model (Pinocchio), set the
CoM target of the tracking experiment (``hidyn.tools.bench_controller.state_sequence``), solve,
read the joint torques.

* hidyn: ``Controller(robot, build_stack("table2-balance", robot)).step(q, v, t)`` with the
  momentum task's ``com_des`` set first (strict hierarchy, two levels, reduced formulation).
* placo: one weighted QP (:func:`placo_mapping` says what maps to what): ``robot.state.q``,
  ``robot.state.qd``, ``robot.update_kinematics()``, ``com_task.target_world``,
  ``solver.solve(False).tau``. Hard: floating-base dynamics (placo's ``tau[:6] == 0``), torque
  limits (``enable_torque_limits``), zero sole acceleration (the contacts' frame tasks, hard,
  kp = kd = 0), unilateral planar contacts (CoP inside the sole less hidyn's CoP margin,
  friction pyramids with hidyn's mu). Soft: CoM PD, base orientation PD, posture PD (joints
  and base position), contact forces, with hidyn's gains and hidyn's relative weights.

Prints per robot the median, p99 and max per tick of both controllers (wall; thread CPU
medians too), the ratios hidyn / placo, and a sanity line: the largest torque difference at
tick 0 (the reference posture plus the sequence's first offsets) and over the run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path
from typing import Any

import numpy as np

PROJECT_ROOT = Path(__file__).resolve().parents[1]
PLACO_VERSION = "0.10.2"
DEFAULT_PLACO_VENV = PROJECT_ROOT / ".venv-placo"
#: overrides the default placo venv (tests, CI)
PLACO_VENV_ENV = "HIDYN_PLACO_VENV"
ROBOTS = ("sarcos-lower-body", "talos")
STACK = "table2-balance"
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                    "NUMBA_NUM_THREADS")


class PeerError(RuntimeError):
    """A worker could not be started, built its controller wrongly, or died."""


# =============================================================================== set-up


def placo_python(venv: Path) -> Path:
    """The Python interpreter of a placo venv."""
    return Path(venv) / "bin" / "python"


def setup_commands(venv: Path) -> list[list[str]]:
    """The commands that create a placo venv at ``venv``."""
    return [[sys.executable, "-m", "venv", str(venv)],
            [str(Path(venv) / "bin" / "pip"), "install", f"placo=={PLACO_VERSION}"]]


def missing_venv_message(venv: Path) -> str:
    return (f"no placo venv at {venv} (placo {PLACO_VERSION} pins pin==3.8.0 and cannot share "
            f"hidyn's venv). Create it with\n    python {Path(__file__).name} --setup"
            f"{'' if Path(venv) == DEFAULT_PLACO_VENV else f' --placo-venv {venv}'}\n"
            f"which runs: python3 -m venv {venv} && {venv}/bin/pip install placo=={PLACO_VERSION}"
            f"\n(or pass --placo-venv DIR, or --hidyn-only)")


def setup_venv(venv: Path) -> int:
    """Create the placo venv (if absent) and check that placo imports."""
    py = placo_python(venv)
    commands = setup_commands(venv)
    if py.exists():
        print(f"{venv} exists; installing placo=={PLACO_VERSION} into it")
        commands = commands[1:]
    for cmd in commands:
        print("+ " + " ".join(cmd), flush=True)
        done = subprocess.run(cmd, check=False)
        if done.returncode != 0:
            print(f"error: {' '.join(cmd)} failed with exit code {done.returncode}",
                  file=sys.stderr)
            return 2
    done = subprocess.run([str(py), "-c", "import placo"], check=False, env=_placo_env())
    if done.returncode != 0:
        print(f"error: placo does not import in {venv}", file=sys.stderr)
        return 2
    print(f"placo venv ready: {venv}")
    return 0


# ======================================================================= task mapping


def _base_frame(model) -> str:
    """The body frame of the free-flyer's child link (the pelvis / base link)."""
    for frame in model.frames:
        if frame.parentJoint == 1 and str(frame.type).endswith("BODY"):
            return str(frame.name)
    raise PeerError("the model has no body frame on its free flyer")


def _strip_geometry(urdf_xml: str) -> str:
    """The URDF without <visual> and <collision> elements: the dynamics only, no meshes."""
    return re.sub(r"<(visual|collision)\b.*?</\1>", "", urdf_xml, flags=re.DOTALL)


def placo_mapping(robot, gains=None) -> dict[str, Any]:
    """How hidyn's Table II stack maps onto placo's weighted QP, for ``robot``.

    placo's soft weights multiply squared residuals, hidyn's row weights multiply rows, so a
    hidyn row weight ``w`` on rows in the same units becomes ``w**2``; hidyn's linear-momentum
    rows are ``m`` times placo's CoM-acceleration rows, so the CoM weight is ``(1 * m)**2``.

    Not in placo's DynamicsSolver (left out): hidyn's angular-momentum rows (weight 1, D 8 1/s)
    and joint acceleration limits (hard); the integral terms of the momentum task. hidyn's GRF
    regulariser penalises (fx, fy, mx, my, mz) in the sole frame with fz free; placo's
    ``weight_forces`` penalises (fx, fy, fz) (``weight_tangentials`` penalises (fy, fz), so it
    stays 0), and ``weight_moments`` stays 0: without the angular-momentum rows it makes placo
    pitch the torso to unload the ankles (measured on Talos: 0.85 rad/s^2 at rest).
    placo's ``torque_cost`` (1e-3 on tau^2 by default) is 0: hidyn has no torque
    regularisation, and at the default placo's Talos torques at rest are off gravity
    compensation by up to 11 N m.
    """
    import pinocchio as pin

    from hidyn.controller.paper_stacks import StackGains

    gains = gains or StackGains()
    model = robot.model
    q_ref = np.asarray(robot.reference_q, dtype=float)
    mass = float(pin.computeTotalMass(model))
    margin = gains.cop_margin
    quat = pin.Quaternion(q_ref[6], q_ref[3], q_ref[4], q_ref[5])  # (w, x, y, z)
    return {
        "robot": robot.name,
        "nq": int(model.nq), "nv": int(model.nv),
        "joint_names": list(robot.actuated_joint_names),
        "base_frame": _base_frame(model),
        "mass": mass,
        "q_ref": q_ref.tolist(),
        "base_rotation_ref": quat.toRotationMatrix().tolist(),
        "contacts": [{"frame": c.frame, "length": c.length - 2 * margin,
                      "width": c.width - 2 * margin} for c in robot.contacts],
        "mu": gains.mu,
        "com": {"kp": gains.momentum_P, "kd": gains.momentum_D_linear, "weight": mass ** 2},
        "base_orientation": {"kp": gains.base_orientation_P, "kd": gains.base_orientation_D,
                             "weight": gains.base_orientation_weight ** 2},
        "base_position": {"kp": 0.0, "kd": 0.0, "weight": gains.posture_weight ** 2},
        "posture": {"kp": gains.posture_P, "kd": gains.posture_D,
                    "weight": gains.posture_weight ** 2},
        "weight_forces": gains.force_regularizer_weight ** 2,
        "weight_moments": 0.0,
        "weight_tangentials": 0.0,
        "torque_cost": 0.0,
    }


# ============================================================================== workers


class _Worker:
    """Worker side: builds one controller, runs blocks of ticks, returns per-tick samples."""

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self.tick = None

    def setup(self, msg: dict) -> dict:
        data = np.load(msg["sequence"])
        self.t = [float(x) for x in data["t"]]
        self.q = [np.ascontiguousarray(x) for x in data["q"]]
        self.v = [np.ascontiguousarray(x) for x in data["v"]]
        self.com = [np.ascontiguousarray(x) for x in data["com_des"]]
        ticks = len(self.t)
        spec = msg["spec"]
        self.tau = np.full((ticks, len(spec["joint_names"])), np.nan)
        self.ok = np.zeros(ticks, dtype=bool)
        self.qps = np.zeros(ticks, dtype=int)  # QPs solved per tick (placo: its one QP)
        t0 = time.perf_counter()
        info = (self._build_hidyn if self.kind == "hidyn" else self._build_placo)(spec, msg)
        info["build_s"] = time.perf_counter() - t0
        return info

    # ------------------------------------------------------------------------- hidyn
    def _build_hidyn(self, spec: dict, msg: dict) -> dict:
        t0 = time.perf_counter()
        import hidyn
        from hidyn.controller.controller import Controller
        from hidyn.controller.paper_stacks import build_stack
        from hidyn.model.robots import load_robot
        import_s = time.perf_counter() - t0

        robot = load_robot(spec["robot"])
        if robot.model.nq != spec["nq"] or not np.allclose(robot.reference_q, spec["q_ref"]):
            raise PeerError(f"the hidyn worker's {spec['robot']!r} (hidyn at "
                            f"{Path(hidyn.__file__).parent}) differs from the parent's model; "
                            f"run the parent with the same PYTHONPATH as --hidyn-path")
        if list(robot.actuated_joint_names) != spec["joint_names"]:
            raise PeerError("the hidyn worker's joint order differs from the parent's")
        controller = Controller(robot, build_stack(STACK, robot))
        task = controller.stack.task("momentum")
        step = controller.step

        def tick(q, v, t, com_des):
            task.com_des = com_des
            out = step(q, v, t)
            return out.tau, out.mode == "ok", 0 if out.solution is None else out.solution.qp_solves

        self.tick = tick
        return {"import_s": import_s, "hidyn": str(Path(hidyn.__file__).parent),
                "kernel_setup_s": float(getattr(controller, "setup_time_s", float("nan")))}

    # ------------------------------------------------------------------------- placo
    def _build_placo(self, spec: dict, msg: dict) -> dict:
        t0 = time.perf_counter()
        from importlib.metadata import version

        import placo
        import_s = time.perf_counter() - t0

        robot = placo.RobotWrapper(msg["urdf_path"], placo.Flags.ignore_collisions)
        names = list(robot.joint_names())
        if names != spec["joint_names"]:
            raise PeerError(f"placo's joint order {names} differs from hidyn's "
                            f"{spec['joint_names']}")
        if robot.model.nq != spec["nq"] or robot.model.nv != spec["nv"]:
            raise PeerError("placo's model size differs from hidyn's")
        q_ref = np.asarray(spec["q_ref"], dtype=float)
        state = robot.state  # a reference to the wrapper's state (checked below)
        state.q = q_ref.copy()
        state.qd = np.zeros(robot.model.nv)
        if not np.array_equal(robot.state.q, q_ref):
            raise PeerError("placo's robot.state is not a reference: the state is not set")
        robot.update_kinematics()

        solver = placo.DynamicsSolver(robot)
        solver.mask_fbase(False)  # floating base: tau[:6] == 0 (hard)
        solver.enable_torque_limits(True)  # |tau| <= the URDF's effort limits (hard)
        solver.torque_cost = spec["torque_cost"]
        self._keep = []  # placo's Python task handles
        for c in spec["contacts"]:
            frame_task = solver.add_frame_task(c["frame"], robot.get_T_world_frame(c["frame"]))
            frame_task.configure(c["frame"], "hard", 1.0, 1.0)
            for sub in (frame_task.position(), frame_task.orientation()):
                sub.kp = 0.0  # J qdd + dJ v = 0: zero sole acceleration (Eq. 2)
                sub.kd = 0.0
            contact = solver.add_planar_contact(frame_task)  # unilateral, CoP, friction
            contact.length = c["length"]
            contact.width = c["width"]
            contact.mu = spec["mu"]
            contact.weight_forces = spec["weight_forces"]
            contact.weight_moments = spec["weight_moments"]
            contact.weight_tangentials = spec["weight_tangentials"]  # penalises (fy, fz): 0
            self._keep += [frame_task, contact]
        com = solver.add_com_task(np.asarray(self.com[0]))
        com.configure("com", "soft", spec["com"]["weight"])
        com.kp, com.kd = spec["com"]["kp"], spec["com"]["kd"]
        base = spec["base_frame"]
        orientation = solver.add_orientation_task(base, np.asarray(spec["base_rotation_ref"]))
        orientation.configure("base_orientation", "soft", spec["base_orientation"]["weight"])
        orientation.kp = spec["base_orientation"]["kp"]
        orientation.kd = spec["base_orientation"]["kd"]
        position = solver.add_position_task(base, robot.get_T_world_frame(base)[:3, 3].copy())
        position.configure("base_position", "soft", spec["base_position"]["weight"])
        position.kp = spec["base_position"]["kp"]
        position.kd = spec["base_position"]["kd"]
        posture = solver.add_joints_task()
        posture.set_joints({n: float(x) for n, x in zip(names, q_ref[7:])})
        posture.configure("posture", "soft", spec["posture"]["weight"])
        posture.kp, posture.kd = spec["posture"]["kp"], spec["posture"]["kd"]
        self._keep += [solver, robot, com, orientation, position, posture]
        update = robot.update_kinematics
        solve = solver.solve

        def tick(q, v, t, com_des):
            state.q = q
            state.qd = v
            update()
            com.target_world = com_des
            result = solve(False)
            return result.tau[6:], result.success, 1

        self.tick = tick
        return {"import_s": import_s, "placo": version("placo"), "pin": version("pin"),
                "numpy": version("numpy"), "python": platform.python_version()}

    # ------------------------------------------------------------------------- ticks
    def run(self, msg: dict) -> dict:
        start, stop = int(msg["start"]), int(msg["stop"])
        wall = np.empty(stop - start)
        cpu = np.empty(stop - start)
        tick, perf, thread = self.tick, time.perf_counter, time.thread_time
        qs, vs, ts, coms, taus, oks, qps = (self.q, self.v, self.t, self.com, self.tau, self.ok,
                                             self.qps)
        for i, k in enumerate(range(start, stop)):
            q, v, t, com_des = qs[k], vs[k], ts[k], coms[k]
            c0 = thread()
            w0 = perf()
            tau, ok, qp = tick(q, v, t, com_des)
            w1 = perf()
            c1 = thread()
            wall[i] = w1 - w0
            cpu[i] = c1 - c0
            taus[k] = tau
            oks[k] = ok
            qps[k] = qp
        return {"wall": wall.tolist(), "cpu": cpu.tolist(),
                "not_ok": int(np.count_nonzero(~self.ok[start:stop])),
                "qps": int(self.qps[start:stop].sum())}

    def finish(self, msg: dict) -> dict:
        np.savez(msg["out"], tau=self.tau, ok=self.ok)
        return {}


def worker_main(kind: str) -> int:
    """A worker: JSON requests on stdin, JSON replies on the original stdout."""
    proto = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)  # anything else written to stdout (C++ included) goes to stderr
    sys.stdout = sys.stderr
    worker = _Worker(kind)
    for line in sys.stdin:
        msg = json.loads(line)
        try:
            reply = getattr(worker, msg["cmd"])(msg)
            reply["ok"] = True
        except Exception as e:  # noqa: BLE001 (reported to the parent, which raises PeerError)
            reply = {"ok": False, "error": f"{type(e).__name__}: {e}",
                     "traceback": traceback.format_exc()}
        proto.write(json.dumps(reply) + "\n")
    return 0


# =============================================================================== parent


class _Peer:
    """Parent side of one worker process."""

    def __init__(self, name: str, python: str | Path, env: dict[str, str],
                 cpu: int | None = None) -> None:
        self.name = name
        cmd = [str(python), str(Path(__file__).resolve()), "--worker", name]
        try:
            self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                         text=True, bufsize=1, env=env, cwd=PROJECT_ROOT)
            if cpu is not None:  # (its threads inherit the affinity)
                os.sched_setaffinity(self.proc.pid, {cpu})
        except OSError as e:
            raise PeerError(f"cannot start the {name} worker ({cmd[0]}): {e}") from e

    def call(self, cmd: str, **fields: Any) -> dict:
        try:
            self.proc.stdin.write(json.dumps({"cmd": cmd, **fields}) + "\n")
            self.proc.stdin.flush()
            line = self.proc.stdout.readline()
        except BrokenPipeError:
            line = ""
        if not line:
            code = self.proc.wait(timeout=10)
            raise PeerError(f"the {self.name} worker died during {cmd!r} (exit code {code}; "
                            f"its stderr is above)")
        reply = json.loads(line)
        if not reply.pop("ok"):
            raise PeerError(f"the {self.name} worker failed in {cmd!r}: {reply['error']}\n"
                            f"{reply.get('traceback', '')}")
        return reply

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.stdin.close()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def _thread_env(env: dict[str, str]) -> dict[str, str]:
    for key in THREAD_VARIABLES:
        env.setdefault(key, os.environ.get(key, "1"))
    return env


def _hidyn_env(hidyn_path: Path | None) -> dict[str, str]:
    env = dict(os.environ)
    if hidyn_path is not None:
        env["PYTHONPATH"] = os.pathsep.join(
            [str(hidyn_path)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    return _thread_env(env)


def _placo_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    return _thread_env(env)


def block_schedule(warmup: int, ticks: int, block: int, names: tuple[str, ...]):
    """(name, start, stop, timed) in running order: every worker's warm-up block, then the
    timed blocks over the rest of the sequence, order A B | B A | A B | ... (A B B A rounds)."""
    out = [(n, 0, warmup, False) for n in names if warmup > 0]
    starts = range(warmup, warmup + ticks, block)
    for b, start in enumerate(starts):
        stop = min(start + block, warmup + ticks)
        order = names if b % 2 == 0 else names[::-1]
        out += [(n, start, stop, True) for n in order]
    return out


def _stats(samples_s) -> dict[str, float]:
    a = np.asarray(samples_s, dtype=float) * 1e6
    return {"median_us": float(np.median(a)), "p99_us": float(np.percentile(a, 99)),
            "max_us": float(a.max()), "mean_us": float(a.mean()), "samples": int(a.size)}


def bench_robot(robot_name: str, *, ticks: int, block: int, warmup: int, seed: int,
                placo_venv: Path | None, hidyn_path: Path | None,
                hidyn_python: str = sys.executable, pin_cpu: int | None = None) -> dict:
    """Both workers on one robot; per-controller timing statistics and the sanity figures
    (``pin_cpu``: both workers pinned to that CPU, else where the scheduler puts them)."""
    from hidyn.model.robots import load_robot
    from hidyn.tools.bench_controller import state_sequence

    robot = load_robot(robot_name)
    spec = placo_mapping(robot)
    sequence = state_sequence(robot, warmup + ticks, seed)
    names = ("hidyn",) if placo_venv is None else ("hidyn", "placo")
    with tempfile.TemporaryDirectory(prefix="placo_peer_") as tmp:
        seq_path = Path(tmp) / "sequence.npz"
        np.savez(seq_path, t=np.array([s[0] for s in sequence]),
                 q=np.array([s[1] for s in sequence]), v=np.array([s[2] for s in sequence]),
                 com_des=np.array([s[3] for s in sequence]))
        urdf_path = Path(tmp) / f"{robot_name}.urdf"
        urdf_path.write_text(_strip_geometry(robot.urdf_xml))
        peers: dict[str, _Peer] = {}
        try:
            peers["hidyn"] = _Peer("hidyn", hidyn_python, _hidyn_env(hidyn_path), pin_cpu)
            if placo_venv is not None:
                peers["placo"] = _Peer("placo", placo_python(placo_venv), _placo_env(), pin_cpu)
            setup = {n: p.call("setup", spec=spec, sequence=str(seq_path),
                               urdf_path=str(urdf_path)) for n, p in peers.items()}
            wall: dict[str, list[float]] = {n: [] for n in names}
            cpu: dict[str, list[float]] = {n: [] for n in names}
            not_ok = {n: 0 for n in names}
            qps = {n: 0 for n in names}
            for name, start, stop, timed in block_schedule(warmup, ticks, block, names):
                reply = peers[name].call("run", start=start, stop=stop)
                if timed:
                    wall[name] += reply["wall"]
                    cpu[name] += reply["cpu"]
                not_ok[name] += reply["not_ok"]
                qps[name] += reply["qps"]
            taus = {}
            for n, p in peers.items():
                out = Path(tmp) / f"tau_{n}.npz"
                p.call("finish", out=str(out))
                with np.load(out) as data:
                    taus[n] = data["tau"]
        finally:
            for p in peers.values():
                p.close()
    result: dict[str, Any] = {"robot": robot_name, "nq": spec["nq"], "nv": spec["nv"],
                              "timed_ticks": ticks, "warmup_ticks": warmup, "block": block,
                              "controllers": {}}
    for n in names:
        result["controllers"][n] = {"wall": _stats(wall[n]), "cpu": _stats(cpu[n]),
                                    "not_ok_ticks": not_ok[n], "setup": setup[n],
                                    "qps_per_tick": qps[n] / (warmup + ticks),
                                    "wall_samples_us": (np.asarray(wall[n]) * 1e6).tolist(),
                                    "cpu_samples_us": (np.asarray(cpu[n]) * 1e6).tolist()}
    result["tau0"] = {n: taus[n][0].tolist() for n in names}
    if placo_venv is not None:
        h, p = result["controllers"]["hidyn"], result["controllers"]["placo"]
        result["hidyn_over_placo"] = {
            "median": h["wall"]["median_us"] / p["wall"]["median_us"],
            "p99": h["wall"]["p99_us"] / p["wall"]["p99_us"],
            "max": h["wall"]["max_us"] / p["wall"]["max_us"],
            "cpu_median": h["cpu"]["median_us"] / p["cpu"]["median_us"],
            "cpu_p99": h["cpu"]["p99_us"] / p["cpu"]["p99_us"]}
        diff = np.abs(taus["hidyn"] - taus["placo"]).max(axis=1)
        result["sanity"] = {"tick0_max_abs_tau_diff": float(diff[0]),
                            "tick0_max_abs_tau": float(np.abs(taus["hidyn"][0]).max()),
                            "median_max_abs_tau_diff": float(np.nanmedian(diff)),
                            "max_abs_tau_diff": float(np.nanmax(diff)),
                            "max_abs_tau_diff_per_tick": diff.tolist()}
    result["mapping"] = spec | {"q_ref": None}
    return result


def report(results: list[dict], header: str) -> str:
    lines = [header, "",
             (f"{'robot':<18} {'controller':<12} {'build s':>7} {'median':>8} {'p99':>8} "
              f"{'max':>8}   {'cpu med':>7} {'cpu p99':>7}  not ok  QPs/tick   [us per tick]")]
    for r in results:
        for i, (n, c) in enumerate(r["controllers"].items()):
            w, u = c["wall"], c["cpu"]
            lines.append(f"{r['robot'] if i == 0 else '':<18} {n:<12} "
                         f"{c['setup']['build_s']:7.2f} {w['median_us']:8.1f} {w['p99_us']:8.1f} "
                         f"{w['max_us']:8.1f}   {u['median_us']:7.1f} {u['p99_us']:7.1f}  "
                         f"{c['not_ok_ticks']:6d}  {c['qps_per_tick']:8.3f}")
        if "hidyn_over_placo" in r:
            x = r["hidyn_over_placo"]
            lines.append(f"{'':<18} {'hidyn/placo':<12} {'':>7} {x['median']:8.2f} "
                         f"{x['p99']:8.2f} {x['max']:8.2f}   {x['cpu_median']:7.2f} {x['cpu_p99']:7.2f}")
            s = r["sanity"]
            lines.append(f"{'':<18} sanity: tick 0 max |tau_hidyn - tau_placo| = "
                         f"{s['tick0_max_abs_tau_diff']:.2f} N m (max |tau_hidyn| "
                         f"{s['tick0_max_abs_tau']:.1f} N m); over the run: median "
                         f"{s['median_max_abs_tau_diff']:.2f}, max {s['max_abs_tau_diff']:.2f} N m")
    return "\n".join(lines)


def _default_hidyn_path() -> Path:
    import hidyn

    return Path(hidyn.__file__).resolve().parent.parent


def _choose_cpu(value: str) -> int | None:
    """The CPU both workers are pinned to: ``auto`` (the last this process may use), ``none``
    (not pinned) or a number in this process's affinity set."""
    if value == "none" or not hasattr(os, "sched_getaffinity"):
        return None
    allowed = sorted(os.sched_getaffinity(0))
    if value == "auto":
        return allowed[-1]
    if not value.isdigit() or int(value) not in allowed:
        raise ValueError(f"--cpu must be 'auto', 'none' or one of {allowed}, got {value!r}")
    return int(value)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="placo_peer.py", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--robots", nargs="+", default=list(ROBOTS), metavar="ROBOT")
    parser.add_argument("--ticks", type=int, default=2000, help="timed ticks per controller")
    parser.add_argument("--block", type=int, default=200, help="ticks per block")
    parser.add_argument("--warmup", type=int, default=50, help="untimed ticks per controller")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", help="also write the figures (and per-tick samples) here")
    parser.add_argument("--placo-venv", type=Path, default=None,
                        help=f"placo's venv (default ${PLACO_VENV_ENV} or {DEFAULT_PLACO_VENV})")
    parser.add_argument("--hidyn-path", type=Path, default=None,
                        help="PYTHONPATH entry of the hidyn worker (default: this hidyn's tree)")
    parser.add_argument("--hidyn-only", action="store_true",
                        help="run the hidyn worker alone (no placo venv needed)")
    parser.add_argument("--setup", action="store_true",
                        help=f"create the placo venv (python3 -m venv DIR && DIR/bin/pip "
                             f"install placo=={PLACO_VERSION}) and exit")
    parser.add_argument("--cpu", default="auto",
                        help="pin both workers to this CPU, so that other load on the machine "
                             "falls on both alike ('auto': the last CPU this process may use; "
                             "'none': no pinning)")
    parser.add_argument("--worker", choices=("hidyn", "placo"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        return worker_main(args.worker)
    venv = args.placo_venv or Path(os.environ.get(PLACO_VENV_ENV, DEFAULT_PLACO_VENV))
    if args.setup:
        return setup_venv(venv)
    if args.ticks < 1 or args.block < 1 or args.warmup < 0:
        parser.error("--ticks and --block must be >= 1, --warmup >= 0")
    if not args.hidyn_only and not placo_python(venv).exists():
        print("error: " + missing_venv_message(venv), file=sys.stderr)
        return 2
    hidyn_path = args.hidyn_path or _default_hidyn_path()
    placo_venv = None if args.hidyn_only else venv
    try:
        cpu = _choose_cpu(args.cpu)
    except ValueError as e:
        parser.error(str(e))
    results = []
    try:
        for name in args.robots:
            results.append(bench_robot(name, ticks=args.ticks, block=args.block,
                                       warmup=args.warmup, seed=args.seed,
                                       placo_venv=placo_venv, hidyn_path=hidyn_path,
                                       pin_cpu=cpu))
    except PeerError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    blocks = -(-args.ticks // args.block)
    setup = results[0]["controllers"]
    header = (f"{STACK} tick: hidyn ({setup['hidyn']['setup']['hidyn']})"
              + ("" if placo_venv is None else
                 f" vs placo {setup['placo']['setup']['placo']} (pin "
                 f"{setup['placo']['setup']['pin']}, numpy {setup['placo']['setup']['numpy']}, "
                 f"python {setup['placo']['setup']['python']}, {placo_venv})")
              + f"\n{args.ticks} timed ticks per controller after {args.warmup} warm-up ticks, "
              f"{blocks} blocks of {args.block}"
              + ("" if placo_venv is None else ", interleaved A B B A (A = hidyn, B = placo)")
              + ("; both on CPU " + str(cpu) if cpu is not None else "; not pinned")
              + f"; wall = perf_counter, cpu = thread_time; "
              f"{'/'.join(THREAD_VARIABLES[:2])}={_thread_env({})['OMP_NUM_THREADS']}")
    from hidyn.tools.machine import format_machine_header, machine_header

    machine = machine_header()  # this interpreter's packages: the hidyn worker's
    print(format_machine_header(machine))
    if placo_venv is not None:  # placo runs in its own venv, with its own packages
        placo = setup["placo"]["setup"]
        machine["placo_venv"] = {"path": str(placo_venv), "python": placo["python"],
                                 "numpy": placo["numpy"], "pinocchio": placo["pin"],
                                 "placo": placo["placo"]}
        print("placo's venv: " + "  ".join(f"{k} {v}" for k, v in machine["placo_venv"].items()
                                           if k != "path"))
    print(report(results, header))
    if args.json:
        doc = {"machine": machine, "stack": STACK, "placo_version": PLACO_VERSION, "ticks": args.ticks,
               "block": args.block, "warmup": args.warmup, "seed": args.seed,
               "order": "A B B A" if placo_venv else "A", "cpu": cpu, "robots": results}
        Path(args.json).write_text(json.dumps(doc, indent=1))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
