"""Tests of hidyn.experiments.plots (the paper's figures) and hidyn.experiments.video."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from hidyn.errors import SimulationError
from hidyn.experiments import plots
from hidyn.experiments.plots import RunData, extra_arrays, plot_log, plot_result, plot_run
from hidyn.experiments.registry import run_scenario
from hidyn.experiments.video import (
    VideoRecorder,
    recorder_of,
    render_recording,
    render_video,
)
from hidyn.model.contact_surface import ContactSurface

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def push_result():
    """A short push run (push at 1.0-1.1 s), recorded for the video."""
    return run_scenario("push", duration=1.5, record_video=True)


def check_png(path, min_size=(400, 250)) -> None:
    assert path.stat().st_size > 5_000
    assert path.read_bytes()[:8] == PNG_SIGNATURE
    with Image.open(path) as im:
        assert im.size[0] >= min_size[0] and im.size[1] >= min_size[1]


def synthetic_track_run() -> RunData:
    """Arrays shaped like TickLog.arrays() of a tracking run with a single-support phase."""
    t = np.arange(0.0, 3.0, 0.001)
    n = len(t)
    s = np.sin(2 * np.pi * 0.3 * t)
    com_des = np.c_[0.02 * s, np.zeros(n), 0.55 + 0.03 * s]
    com = com_des + 0.002 * np.c_[np.cos(t), np.zeros(n), np.cos(t)]
    cop = 0.01 * np.c_[s, np.cos(t)]
    left = np.ones(n)
    right = np.where((t > 1.0) & (t < 2.0), 0.0, 1.0)
    arrays = {"t": t, "com": com, "com_des": com_des, "com_est": com,
              "com_vel": np.gradient(com, t, axis=0), "momentum": 0.1 * np.c_[s, s, s, s, s, s],
              "base_height": com[:, 2] + 0.3, "tau_des": np.tile(s[:, None], (1, 4)),
              "tau_applied": np.tile(s[:, None], (1, 4)), "push_force": np.zeros((n, 3)),
              "step_time": np.full(n, 4e-4), "qp_solves": np.ones(n),
              "cop_pred:left_foot": cop, "cop_meas:left_foot": cop,
              "cop_pred:right_foot": cop, "cop_meas:right_foot": np.where(right[:, None] > 0, cop, np.nan),
              "active:left_foot": left, "active:right_foot": right}
    soles = tuple(ContactSurface(f"{side}_foot", "", 0.25, 0.09, toe_joint_from_tip=0.10)
                  for side in ("left", "right"))
    names = ("left_a", "left_b", "right_a", "right_b")
    return RunData("track", arrays, {"tracking": (0.5, 3.0), "switch": 1.0}, names, soles,
                   {"com_rmse_m": 0.002})


def test_push_figures_written(push_result, tmp_path):
    paths = plot_result(push_result, tmp_path)
    names = {p.name for p in paths}
    assert names == {"fig2_torque_tracking.png", "fig4_momentum_cop.png",
                     "fig7_push_force_com.png", "solve_time.png"}
    for p in paths:
        check_png(p)


def test_tracking_figures_written(tmp_path):
    paths = plot_run(synthetic_track_run(), tmp_path)
    assert {p.name for p in paths} == {"fig2_torque_tracking.png", "fig4_momentum_cop.png",
                                       "fig6_tracking.png", "solve_time.png"}
    for p in paths:
        check_png(p)


def test_plot_log_round_trip(push_result, tmp_path):
    npz, metrics = tmp_path / "log.npz", tmp_path / "metrics.json"
    np.savez_compressed(npz, **push_result.loop.log.arrays(), **extra_arrays(push_result))
    metrics.write_text(json.dumps(push_result.metrics, default=float))
    run = plots.run_data_from_files(npz, metrics)
    assert run.scenario == "push"
    assert run.events == {"push": [1.0, 1.1]}
    assert run.joint_names == push_result.loop.robot.actuated_joint_names
    assert [s.name for s in run.soles] == ["left_foot", "right_foot"]
    paths = plot_log(npz, metrics, tmp_path / "redrawn")
    assert {p.name for p in paths} == {p.name for p in plot_result(push_result, tmp_path / "direct")}
    for p in paths:
        check_png(p)


def test_plot_log_without_extras_loads_the_robot(push_result, tmp_path):
    npz, metrics = tmp_path / "log.npz", tmp_path / "metrics.json"
    np.savez_compressed(npz, **push_result.loop.log.arrays())
    metrics.write_text(json.dumps(push_result.metrics, default=float))
    run = plots.run_data_from_files(npz, metrics)
    assert run.joint_names == push_result.loop.robot.actuated_joint_names
    sole = run.sole("left_foot")
    assert (sole.name, sole.length, sole.width, sole.toe_joint_from_tip) == (
        "left_foot", 0.25, 0.09, 0.10)
    assert plots.is_push(run)  # from the logged push force, without the events


def test_plot_log_rejects_npz_without_time(tmp_path):
    np.savez(tmp_path / "bad.npz", com=np.zeros((3, 3)))
    with pytest.raises(plots.ConfigurationError, match="has no 't' array"):
        plot_log(tmp_path / "bad.npz", None, tmp_path)


@pytest.mark.parametrize("names, expected", [
    (("left_hip_fe", "left_hip_aa", "left_knee", "left_ankle_fe", "left_ankle_aa", "right_knee"),
     [0, 2, 3, 4]),
    (tuple(f"leg_left_{i}_joint" for i in range(1, 7)), [2, 3, 4, 5]),
    (("left_hip_pitch_joint", "left_hip_roll_joint", "left_knee_joint", "left_ankle_pitch_joint",
      "left_ankle_roll_joint"), [0, 2, 3, 4]),
    (("left_a", "left_b", "left_c", "left_d", "left_e"), [0, 1, 2, 3]),  # fallback
])
def test_fig2_joints_by_name(names, expected):
    assert [i for _, i in plots.fig2_joints(names, len(names))] == expected


def test_single_support_from_active_contacts():
    run = synthetic_track_run()
    (t0, t1), = plots.single_support_intervals(run)
    assert t0 == pytest.approx(1.0, abs=2e-3) and t1 == pytest.approx(2.0, abs=2e-3)


def test_video_renders_headless(push_result, tmp_path):
    recorder = recorder_of(push_result.loop)
    assert recorder is not None and len(recorder) == pytest.approx(1.5 * recorder.fps, abs=2)
    try:
        path = render_video(push_result, tmp_path / "video.mp4", fps=20, width=320, height=240)
    except SimulationError as e:  # pragma: no cover -- a machine without EGL or OSMesa
        pytest.skip(str(e))
    assert path.exists() and path.stat().st_size > 2_000
    if path.suffix == ".mp4":
        import imageio.v2 as imageio

        with imageio.get_reader(path) as reader:
            frames = [f for f in reader]
        assert len(frames) == len(recorder)
        assert frames[0].shape == (240, 320, 3)
        assert frames[0].std() > 5.0  # a scene, not a blank frame


def test_video_errors(push_result, tmp_path):
    with pytest.raises(ValueError, match="fps must be positive"):
        VideoRecorder(push_result.loop.plant, fps=0)
    with pytest.raises(SimulationError, match="nothing recorded"):
        render_recording(VideoRecorder(push_result.loop.plant), tmp_path / "v.mp4")


def test_render_video_never_reruns_an_unrecorded_run(tmp_path):
    """An unrecorded run is refused with the way to record it (it used to be run again)."""
    result = run_scenario("push", duration=0.05)
    with pytest.raises(SimulationError, match="not recorded: run it with record_video=True"):
        render_video(result, tmp_path / "video.mp4")
    assert not any(tmp_path.iterdir())


def test_gif_fallback_names_the_video_extra(push_result, tmp_path, monkeypatch):
    from hidyn.experiments import video

    def fake_worker(backend, model_file, job, out):  # the child found no imageio-ffmpeg
        gif = out.with_suffix(".gif")
        gif.write_bytes(b"GIF89a")
        return gif

    monkeypatch.setattr(video, "_run_worker", fake_worker)
    with pytest.warns(UserWarning, match=r"pip install 'hidyn\[video\]'; wrote a GIF instead"):
        path = render_recording(recorder_of(push_result.loop), tmp_path / "video.mp4")
    assert path.suffix == ".gif"


def test_fig2_joints_by_role_whatever_the_naming():
    names = ("LEFT_HIP_X", "LEFT_HIP_Z", "LEFT_HIP_Y", "LEFT_KNEE_Y", "LEFT_ANKLE_Y", "LEFT_ANKLE_X")
    roles = {"hip_pitch": "LEFT_HIP_Y", "knee": "LEFT_KNEE_Y", "ankle_pitch": "LEFT_ANKLE_Y",
             "ankle_roll": "LEFT_ANKLE_X"}
    chosen = plots.fig2_joints(names, len(names), roles)
    assert [i for _, i in chosen] == [2, 3, 4, 5]
    assert chosen[0][0] == "left hip flexion/extension (LEFT_HIP_Y)"


def test_footprints_of_a_step_recovery_drawn_from_the_log(tmp_path):
    """A run with a step recovery draws its ground plane (from the result and again from
    log.npz and metrics.json); the sole poses come from the logged true state, one row per
    tick; a run without a recovery has no such figure."""
    from hidyn.experiments.scenarios.base import ScenarioOptions, make_loop
    from hidyn.experiments.scenarios.phases import capture_bound

    direction = 22.5
    bound = capture_bound(make_loop(ScenarioOptions(), "table2-balance"), direction)
    result = run_scenario("push", recovery="step", impulse=1.3 * bound, direction=direction,
                          duration=1.6)
    assert result.metrics["step_count"] == 1
    extra = extra_arrays(result)
    pose = extra["sole_pose:right_foot"]
    assert pose.shape == (len(result.loop.log.t), 4)
    landed = np.array(result.metrics["steps"][0]["position_m"][:2])  # the estimate at touch-down
    assert np.linalg.norm(pose[-1, :2] - landed) < 0.05  # the true sole, where it landed
    assert np.linalg.norm(pose[-1, :2] - pose[0, :2]) > 0.2  # it stepped forward
    assert np.abs(extra["sole_pose:left_foot"][-1, :2] - extra["sole_pose:left_foot"][0, :2]).max() < 0.02
    written = plot_result(result, tmp_path / "result")
    assert (tmp_path / "result" / "footprints.png") in written
    check_png(tmp_path / "result" / "footprints.png")
    np.savez_compressed(tmp_path / "log.npz", **result.loop.log.arrays(), **extra)
    (tmp_path / "metrics.json").write_text(json.dumps(result.metrics, default=float))
    again = plot_log(tmp_path / "log.npz", tmp_path / "metrics.json", tmp_path / "again")
    assert (tmp_path / "again" / "footprints.png") in again
    standing = run_scenario("push", duration=0.2)
    assert not (set(plot_result(standing, tmp_path / "standing"))
                & {tmp_path / "standing" / "footprints.png"})
