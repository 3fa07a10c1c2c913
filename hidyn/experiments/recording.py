"""Rerun recordings of a run (``--rerun FILE.rrd``), to scrub through in the rerun viewer.

Per recorded tick, on the timeline ``sim_time``: the robot in 3D (its kinematic tree as line
strips and its soles as boxes, from Pinocchio at the logged configuration), the CoM and its
target, the CoPs in the soles (planned and measured), the contact wrenches (arrows at the soles,
planned), the centroidal momentum, the joint torques desired and measured, and each priority
level's solver status (0 failed, 1 no freedom/empty, 2 least squares, 3 QP). Open with
``rerun FILE.rrd`` (``pip install hidyn[rerun]``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin

from hidyn.errors import ConfigurationError

#: level status -> the number logged
STATUS_CODE = {"failed": 0, "no_freedom": 1, "empty": 1, "optimal_least_squares": 2,
               "optimal_pinned": 2, "optimal_qp": 3}
#: arrow length per newton [m/N]
FORCE_SCALE = 1.0 / 600.0


def _rerun():
    try:
        import rerun as rr
    except ImportError as e:
        raise ConfigurationError("--rerun needs rerun-sdk: pip install 'hidyn[rerun]'") from e
    return rr


class RerunRecorder:
    """Writes one run to an .rrd file.

    Args:
        path: the .rrd file.
        robot: the robot (its Pinocchio model draws the robot).
        every: record one tick in ``every``.
    """

    def __init__(self, path: str | Path, robot, every: int = 1) -> None:
        rr = _rerun()
        if every < 1:
            raise ConfigurationError(f"every must be >= 1, got {every}")
        self.rr = rr
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.robot = robot
        self.every = every
        self.rec = rr.RecordingStream("hidyn")
        self.rec.save(str(self.path))
        self.data = robot.model.createData()
        self.joints = list(robot.actuated_joint_names)
        self.contacts = list(robot.contacts)
        self._count = 0
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.rec.log("world/ground", rr.Boxes3D(centers=[[0, 0, -0.005]], half_sizes=[[1, 1, 0.005]],
                                                colors=[[90, 90, 90]]), static=True)

    def log(self, t: float, q: np.ndarray, com: np.ndarray, com_des: np.ndarray, out,
            cop_meas: dict[str, np.ndarray], momentum: np.ndarray, tau_applied: np.ndarray) -> None:
        """Record one tick (skipped unless it is one of ``every``).

        Args:
            t: time [s].
            q: configuration drawn (the plant's true one, or the controller's estimate).
            com, com_des: CoM and its target [m].
            out: the controller's :class:`~hidyn.controller.controller.ControlOutput`.
            cop_meas: {contact: (2,)} measured CoPs in the sole frame [m].
            momentum: centroidal momentum [N s, N m s].
            tau_applied: measured joint torques [N m].
        """
        self._count += 1
        if (self._count - 1) % self.every:
            return
        rr, rec, model, data = self.rr, self.rec, self.robot.model, self.data
        rec.set_time("sim_time", duration=float(t))
        pin.framesForwardKinematics(model, data, q)
        segments = [[data.oMi[model.parents[j]].translation, data.oMi[j].translation]
                    for j in range(2, model.njoints)]
        rec.log("world/robot/links", rr.LineStrips3D(segments, radii=0.01, colors=[[200, 200, 220]]))
        centers, rotations, halves, cop_pred, cop_m, origins, vectors = [], [], [], [], [], [], []
        for c in self.contacts:
            sole = data.oMf[self.robot.frame_id(c.frame)]
            centers.append(sole.translation)
            rotations.append(rr.Quaternion(xyzw=pin.Quaternion(sole.rotation).coeffs()))
            halves.append([c.length / 2, c.width / 2, 0.002])
            if c.name in out.cop:
                p = out.cop[c.name]
                cop_pred.append(sole.act(np.array([p[0], p[1], 0.0])))
            if c.name in cop_meas:
                p = cop_meas[c.name]
                cop_m.append(sole.act(np.array([p[0], p[1], 0.0])))
            w = out.wrenches.get(c.name)
            if w is not None:
                origins.append(sole.translation)
                vectors.append(np.asarray(w[:3]) * FORCE_SCALE)
                for i, axis in enumerate(("fx", "fy", "fz", "mx", "my", "mz")):
                    rec.log(f"wrench/{c.name}/{axis}", rr.Scalars(float(w[i])))
        rec.log("world/robot/soles", rr.Boxes3D(centers=centers, half_sizes=halves,
                                                quaternions=rotations, colors=[[120, 160, 120]]))
        rec.log("world/com", rr.Points3D([com], radii=0.02, colors=[[230, 60, 60]]))
        rec.log("world/com_target", rr.Points3D([com_des], radii=0.015, colors=[[60, 200, 60]]))
        rec.log("world/cop/planned", rr.Points3D(cop_pred or np.zeros((0, 3)), radii=0.01,
                                                 colors=[[60, 120, 230]]))
        rec.log("world/cop/measured", rr.Points3D(cop_m or np.zeros((0, 3)), radii=0.01,
                                                  colors=[[230, 160, 40]]))
        rec.log("world/wrenches", rr.Arrows3D(origins=origins or np.zeros((0, 3)),
                                              vectors=vectors or np.zeros((0, 3))))
        for i, axis in enumerate(("lx", "ly", "lz", "kx", "ky", "kz")):
            rec.log(f"momentum/{axis}", rr.Scalars(float(momentum[i])))
        for i, name in enumerate(self.joints):
            rec.log(f"tau/desired/{name}", rr.Scalars(float(out.tau[i])))
            rec.log(f"tau/measured/{name}", rr.Scalars(float(tau_applied[i])))
        if out.solution is not None:
            for k, level in enumerate(out.solution.levels):
                code = STATUS_CODE.get(level.status.value, 0)
                rec.log(f"solver/level{k}", rr.Scalars(float(code)))
        rec.log("controller/mode", rr.TextLog(str(out.mode)))

    def close(self) -> None:
        """Flush and close the file."""
        self.rec.flush()
        self.rec.disconnect()


def attach(loop, path: str | Path, every: int = 1) -> RerunRecorder:
    """Record a :class:`~hidyn.experiments.loop.ClosedLoop` (``hidyn run --rerun``): each tick
    logs the previous one (its output, the plant's true configuration, CoM and momentum)."""
    recorder = RerunRecorder(path, loop.robot, every)

    def hook(lp, _t: float) -> None:
        k = lp.log.n - 1
        if k < 0 or lp.last_output is None:
            return
        log = lp.log
        cop = {c: log.array("cop_meas")[k, j] for j, c in enumerate(log.contacts)
               if not np.isnan(log.array("cop_meas")[k, j, 0])}
        recorder.log(float(log.array("t")[k]), lp.plant.true_q(), log.array("com")[k],
                     log.array("com_des")[k], lp.last_output, cop, log.array("momentum")[k],
                     log.array("tau_applied")[k])

    loop.on_tick.append(hook)
    return recorder


def read_back(path: str | Path) -> dict[str, int]:
    """{entity path: rows} of an .rrd file (to check a recording without a viewer)."""
    from rerun.chunk import RrdReader

    rows: dict[str, int] = {}
    for chunk in RrdReader(str(path)).stream().to_chunks():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    return rows


__all__ = ["STATUS_CODE", "RerunRecorder", "attach", "read_back"]
