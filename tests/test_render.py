"""gaitregen render: qpos rebuilt from a trace, the pelvis fit, frame times, MP4 output, CLI.

Rendering tests need offscreen OpenGL (MUJOCO_GL=egl by default) and are skipped, with the
reason, where it is unavailable.
"""

import math

import imageio.v2 as imageio
import mujoco
import numpy as np
import pytest
from test_plot import PUSH, write_trace

from gaitregen import render
from gaitregen.cli import main
from gaitregen.model import SIDES
from gaitregen.trace.data import TraceData
from conftest import scenario_text

def scenario(name: str, duration: float) -> str:
    return scenario_text(name=name, duration=duration, controller={"regeneration": False})



SIZE = (64, 48)  # [px] small frames: the tests check counts and content, not looks


@pytest.fixture(scope="module")
def opengl(robot):
    try:
        with render.OffscreenRenderer(robot.mj_model, *SIZE):
            pass
    except render.RenderError as error:
        pytest.skip(f"offscreen OpenGL unavailable here: {error}")


@pytest.fixture(scope="module")
def trace(tmp_path_factory):
    path = tmp_path_factory.mktemp("render") / "trace.mcap"
    return path, write_trace(path)


def test_frame_times():
    np.testing.assert_allclose(render.frame_times(0.0, 0.99, 10.0), np.arange(10) / 10)
    assert len(render.frame_times(0.0, 1.0, 30.0)) == 31  # both ends
    assert len(render.frame_times(2.0, 2.0, 30.0)) == 1


@pytest.mark.parametrize("value", [{"fps": 0.0}, {"width": 641}, {"height": 8}])
def test_video_settings_are_checked(value):
    with pytest.raises(ValueError):
        render.VideoSettings(**value)


def test_playback_rebuilds_the_written_qpos(robot, trace):
    path, qpos_at = trace
    playback = render.Playback(TraceData.load(path), robot)
    assert (playback.start, playback.end) == (0.0, 0.99)
    for time in (0.0, 0.37, 0.99):
        np.testing.assert_allclose(playback.qpos(time), qpos_at[time], atol=1e-12)
    np.testing.assert_allclose(playback.qpos(0.374), qpos_at[0.37], atol=1e-12)  # sample & hold


def test_fit_pelvis_pose_recovers_a_known_pose(robot):
    m = robot.mj_model
    d = mujoco.MjData(m)
    qpos = robot.standing_qpos()
    qpos[robot.link_qpos_adr[robot.actuator_index("LHipLat")]] = 0.15
    qpos[0:3] = [0.3, -0.2, 0.45]
    axis, angle = np.array([0.3, 1.0, 0.2]) / np.linalg.norm([0.3, 1.0, 0.2]), 0.4
    qpos[3:7] = np.r_[math.cos(angle / 2), math.sin(angle / 2) * axis]
    d.qpos[:] = qpos
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    points = np.array([d.subtree_com[robot.pelvis_body_id],
                       *(d.xpos[robot.foot_body_id[s]] for s in SIDES)])
    fitted = render.fit_pelvis_pose(robot, qpos, points)
    np.testing.assert_allclose(fitted[:3], qpos[:3], atol=1e-12)
    assert abs(np.dot(fitted[3:], qpos[3:7])) == pytest.approx(1.0, abs=1e-12)


def test_playback_without_tf_fits_the_pelvis(robot, tmp_path, caplog):
    path = tmp_path / "trace.mcap"
    qpos_at = write_trace(path, poses=False)
    playback = render.Playback(TraceData.load(path), robot)
    assert "fitting it" in caplog.text
    # The synthetic /com/true and /feet are not the model's, so only check that a pose comes
    # out, unit quaternion, near where the points are.
    qpos = playback.qpos(0.5)
    assert np.linalg.norm(qpos[3:7]) == pytest.approx(1.0)
    assert abs(qpos[1] - qpos_at[0.5][1]) < 0.2


def red_pixels(frame):
    return int(np.sum((frame[..., 0] > 150) & (frame[..., 1] < 70) & (frame[..., 2] < 70)))


def test_render_trace_writes_the_expected_frames(opengl, trace, tmp_path):
    path, _ = trace
    out = tmp_path / "video" / "clip.mp4"
    frames = render.render_trace(path, out, render.VideoSettings(10.0, 160, 120))
    assert frames == 10  # t = 0, 0.1, ..., 0.9 s of a 0 ... 0.99 s trace
    reader = imageio.get_reader(out)
    assert reader.count_frames() == 10
    assert reader.get_meta_data()["size"] == (160, 120)
    images = [reader.get_data(i) for i in range(10)]
    assert all(image.std() > 10 for image in images)  # not blank
    assert not np.array_equal(images[0], images[5])  # the robot moves
    during = [i for i in range(10) if PUSH[0] <= i / 10 < PUSH[1]]
    assert during == [2]
    assert red_pixels(images[2]) > 3 * max(red_pixels(images[0]), 1)  # the push arrow


@pytest.mark.slow
def test_cli_render_scenario_runs_then_renders(opengl, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "s.toml").write_text(scenario("short", 1.2))
    code = main(["render", "s.toml", "--out", "s.mp4", "--fps", "5", "--width", "64",
                 "--height", "48", "--set", "duration=1.0"])
    out, err = capsys.readouterr()
    assert code == 0, err
    frames = imageio.get_reader(tmp_path / "s.mp4").count_frames()
    assert frames == 5  # 100 Hz trace of 1.0 s: 0 ... 0.99 s, one frame every 0.2 s
    assert out == f"s.mp4 ({frames} frames at 5 fps)\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.mp4", "s.toml"]  # no run left over


@pytest.mark.parametrize("argv, expected", [
    (["missing.mcap", "--out", "x.mp4"], "missing.mcap: no such file"),
    (["t.mcap", "--out", "x.mp4", "--set", "duration=1"], "--set: only applies to a scenario"),
    (["t.mcap", "--out", "x.avi"], "--out x.avi: must end in .mp4"),
    (["s.toml", "--out", "x.mp4", "--set", "gait.stepp_time=1"], "gait.stepp_time"),
    (["t.mcap", "--out", "x.mp4", "--width", "101"], "--width"),
])
def test_cli_render_bad_input_exits_2(tmp_path, monkeypatch, capsys, argv, expected):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "s.toml").write_text(scenario("x", 1.0))
    (tmp_path / "t.mcap").write_bytes(b"")
    before = sorted(p.name for p in tmp_path.iterdir())
    assert main(["render", *argv]) == 2
    out, err = capsys.readouterr()
    assert err.count("\n") == 1 and expected in err and "Traceback" not in err, err
    assert out == "" and sorted(p.name for p in tmp_path.iterdir()) == before
