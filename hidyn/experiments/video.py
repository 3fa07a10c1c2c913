"""Offscreen video of a run, rendered with MuJoCo's renderer.

The tick log keeps no MuJoCo state, so a run is filmed while it runs: a :class:`VideoRecorder`
hooked into the loop stores the plant's ``qpos``, mocap poses and push forces at the video rate,
and :func:`render_video` turns those states into an MP4 afterwards::

    result = run_scenario("push", record_video=True)  # scenarios attach a recorder
    render_video(result, "out/video.mp4")

or, for a loop you build yourself, ``VideoRecorder.attach(loop)`` before running it.

Rendering happens in a child process that sets ``MUJOCO_GL`` before it imports MuJoCo (the
parent has imported MuJoCo long before, with whatever backend was set then): EGL first, then
OSMesa, else a :class:`~hidyn.errors.SimulationError` that says what is missing.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import warnings
import weakref
from pathlib import Path

import numpy as np

from hidyn.errors import SimulationError

#: GL backends tried in turn (after the one in ``MUJOCO_GL``, if set)
GL_BACKENDS = ("egl", "osmesa")

#: tracking camera: distance [m], azimuth [deg], elevation [deg]
CAMERA = (2.2, 135.0, -15.0)

#: push arrows: length per force [m/N], shaft width [m]
PUSH_ARROW = (0.005, 0.012)

_RECORDERS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


class VideoRecorder:
    """Stores the plant's state at the video rate while a loop runs.

    Args:
        plant: the :class:`~hidyn.sim.Plant` to film.
        fps: frames per second of the video [1/s].

    Raises:
        ValueError: fps not positive.
    """

    def __init__(self, plant, fps: float = 30.0) -> None:
        if not fps > 0:
            raise ValueError(f"fps must be positive, got {fps}")
        self.plant = plant
        self.fps = float(fps)
        self.times: list[float] = []
        self.qpos: list[np.ndarray] = []
        self.mocap_pos: list[np.ndarray] = []
        self.mocap_quat: list[np.ndarray] = []
        self.push: list[np.ndarray] = []  # (nbody, 3) applied forces [N], world
        self._next = 0.0

    @classmethod
    def attach(cls, loop, fps: float = 30.0) -> VideoRecorder:
        """A recorder on ``loop`` (``loop.on_tick``), found again by :func:`recorder_of`."""
        recorder = _RECORDERS.get(loop)
        if recorder is None:
            recorder = cls(loop.plant, fps)
            loop.on_tick.append(recorder.hook)
            _RECORDERS[loop] = recorder
        return recorder

    def hook(self, loop, t: float) -> None:
        """``loop.on_tick`` hook: :meth:`capture` before each tick."""
        self.capture()

    def capture(self) -> bool:
        """Store the state if a frame is due; returns whether one was stored."""
        data = self.plant.data
        now = float(data.time)
        if self.times and now + 1e-9 < self._next:
            return False
        self.times.append(now)
        self.qpos.append(np.array(data.qpos))
        self.mocap_pos.append(np.array(data.mocap_pos))
        self.mocap_quat.append(np.array(data.mocap_quat))
        self.push.append(np.array(data.xfrc_applied[:, :3]))
        self._next = now + 1.0 / self.fps
        return True

    def __len__(self) -> int:
        return len(self.times)


def recorder_of(loop) -> VideoRecorder | None:
    """The recorder attached to ``loop``, or None."""
    return _RECORDERS.get(loop)


#: What to install for MP4 output (without it the video is a GIF through Pillow).
MISSING_VIDEO_EXTRA = ("an MP4 needs imageio and imageio-ffmpeg, which are not installed: "
                       "pip install 'hidyn[video]'; wrote a GIF instead")


def mp4_available() -> bool:
    """Whether imageio and its ffmpeg binary (the ``video`` extra) are installed."""
    import importlib.util

    return all(importlib.util.find_spec(m) is not None for m in ("imageio", "imageio_ffmpeg"))


def render_video(result, path: str | Path, fps: float = 30.0, width: int = 640,
                 height: int = 480) -> Path:
    """Render a run to ``path`` (MP4; a GIF beside it, with a warning naming the ``video`` extra,
    if imageio-ffmpeg is missing) with a pelvis-tracking camera.

    Uses the recorder attached to ``result.loop`` (every scenario attaches one when run with
    ``record_video=True``, ``hidyn run --video``); a run is never re-run to film it.

    Args:
        result: a :class:`~hidyn.experiments.scenarios.ScenarioResult`.
        path: output file.
        fps: frames per second [1/s].
        width: frame width [px].
        height: frame height [px].

    Returns:
        The file written.

    Raises:
        SimulationError: the run was not recorded, or no GL backend can render offscreen (the
            message gives each error).
    """
    recorder = recorder_of(result.loop)
    if recorder is None or len(recorder) == 0:
        raise SimulationError(
            f"run {result.name!r} was not recorded: run it with record_video=True "
            "(hidyn run --video), or VideoRecorder.attach(loop) before running a loop of your own")
    return render_recording(recorder, path, fps=recorder.fps, width=width, height=height)


def render_recording(recorder: VideoRecorder, path: str | Path, fps: float = 30.0,
                     width: int = 640, height: int = 480) -> Path:
    """Render a recorder's states to ``path`` in a child process; returns the file written.

    Raises:
        SimulationError: nothing recorded, or no GL backend can render offscreen.
    """
    import mujoco

    if len(recorder) == 0:
        raise SimulationError("nothing recorded: call VideoRecorder.capture() while the loop runs")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    plant = recorder.plant
    with tempfile.TemporaryDirectory(prefix="hidyn-video-") as tmp:
        model_file = Path(tmp) / "model.mjb"
        job = Path(tmp) / "job.npz"
        mujoco.mj_saveModel(plant.model, str(model_file), None)
        np.savez(job, qpos=np.array(recorder.qpos), mocap_pos=np.array(recorder.mocap_pos),
                 mocap_quat=np.array(recorder.mocap_quat), push=np.array(recorder.push),
                 fps=fps, width=width, height=height, track_body=plant.root_body)
        errors = []
        for backend in _backends():
            done = _run_worker(backend, model_file, job, path)
            if isinstance(done, Path):
                if done.suffix != path.suffix:
                    warnings.warn(MISSING_VIDEO_EXTRA, stacklevel=2)
                return done
            errors.append(f"MUJOCO_GL={backend}: {done}")
    raise SimulationError("no OpenGL backend could render offscreen (install libegl1 for EGL or "
                          "libosmesa6 for OSMesa):\n  " + "\n  ".join(errors))


def _backends() -> list[str]:
    preferred = os.environ.get("MUJOCO_GL", "").lower()
    return ([preferred] if preferred else []) + [b for b in GL_BACKENDS if b != preferred]


def _run_worker(backend: str, model_file: Path, job: Path, out: Path) -> Path | str:
    """Render in a child process with ``MUJOCO_GL=backend``; the file written, or the error."""
    env = dict(os.environ, MUJOCO_GL=backend)
    if backend in ("egl", "osmesa"):
        env["PYOPENGL_PLATFORM"] = backend
    proc = subprocess.run([sys.executable, "-m", "hidyn.experiments.video", str(model_file),
                           str(job), str(out)], env=env, capture_output=True, text=True,
                          check=False)
    if proc.returncode == 0:
        return Path(proc.stdout.strip().splitlines()[-1])
    lines = (proc.stderr or proc.stdout).strip().splitlines()
    return lines[-1] if lines else f"exit code {proc.returncode}"


# ------------------------------------------------------------------- child process
def _render_frames(model_file: Path, job: Path) -> tuple[list[np.ndarray], float]:
    os.environ.setdefault("MUJOCO_GL", "egl")  # before MuJoCo is imported in this process
    import mujoco

    model = mujoco.MjModel.from_binary_path(str(model_file))
    rec = np.load(job)
    width, height = int(rec["width"]), int(rec["height"])
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    data = mujoco.MjData(model)
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    camera.trackbodyid = int(rec["track_body"])
    camera.distance, camera.azimuth, camera.elevation = CAMERA
    frames = []
    with mujoco.Renderer(model, height, width) as renderer:
        for i in range(len(rec["qpos"])):
            data.qpos[:] = rec["qpos"][i]
            if model.nmocap:
                data.mocap_pos[:] = rec["mocap_pos"][i]
                data.mocap_quat[:] = rec["mocap_quat"][i]
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera)
            _draw_pushes(renderer.scene, data, rec["push"][i])
            frames.append(renderer.render().copy())
    return frames, float(rec["fps"])


def _draw_pushes(scene, data, forces: np.ndarray) -> None:
    """A red arrow ending at each pushed body, along the force."""
    import mujoco

    scale, width = PUSH_ARROW
    for body in np.flatnonzero(np.linalg.norm(forces, axis=1) > 0):
        if scene.ngeom >= scene.maxgeom:
            return
        tip = data.xpos[body]
        geom = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_ARROW, np.zeros(3), np.zeros(3),
                            np.eye(3).ravel(), np.array([1.0, 0.1, 0.1, 1.0], dtype=np.float32))
        mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_ARROW, width,
                             tip - scale * forces[body], tip)
        scene.ngeom += 1


def _write(frames: list[np.ndarray], fps: float, out: Path) -> Path:
    """MP4 through imageio's ffmpeg; without it, a GIF through Pillow next to ``out``."""
    try:
        import imageio.v2 as imageio
        import imageio_ffmpeg  # noqa: F401 -- the ffmpeg binary
    except ImportError:
        from PIL import Image

        out = out.with_suffix(".gif")
        images = [Image.fromarray(f) for f in frames]
        images[0].save(out, save_all=True, append_images=images[1:],
                       duration=round(1000 / fps), loop=0)
        return out
    with imageio.get_writer(out, fps=fps, codec="libx264", quality=7,
                            macro_block_size=8) as writer:
        for frame in frames:
            writer.append_data(frame)
    return out


def _main(argv: list[str]) -> int:
    model_file, job, out = (Path(a) for a in argv)
    frames, fps = _render_frames(model_file, job)
    print(_write(frames, fps, out))
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
