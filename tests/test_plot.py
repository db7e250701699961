"""gaitregen plot: TraceData from a synthetic trace, the figures, labels, CLI and bad input.

``write_trace`` (also used by test_view and test_render) writes a 100 Hz synthetic trace whose
events are known by construction: two reference touchdowns, two measured steps, two
regenerations, one push, and body poses from MuJoCo kinematics of a moving posture.
"""

import math

import mujoco
import numpy as np
import pytest
from matplotlib.image import imread

from gaitregen.cli import main
from gaitregen.model import Robot, model_hash
from gaitregen.plot import FIGURES, default_labels, write_figures
from gaitregen.trace import TraceError, TraceWriter
from gaitregen.trace.data import TraceData
from conftest import scenario_text

DT = 0.01          # [s] trace period (100 Hz, as gaitregen run writes)
ANKLE_Y = 0.0725   # [m]
PUSH = (0.2, 0.3, [0.0, -60.0, 0.0])  # start [s], end [s], force [N]
# (time of the /step message [s], index, foot, start, duration, planned, position)
STEPS = [(0.52, 1, "right", 0.2, 0.32, 0.3, [0.041, -0.071]),
         (0.93, 2, "left", 0.52, 0.41, 0.4, [0.052, 0.07])]
REGENERATIONS = [(0.35, "ok"), (0.75, "max_iterations")]

def scenario_toml(name: str, duration: float, regeneration: bool) -> str:
    return scenario_text(name=name, duration=duration, gait={"velocity": None, "step_time": 0.8,
                         "step_width": None}, controller={"regeneration": regeneration})




def support(t):
    """Reference support: double, left (right swings), double, right (left swings), double."""
    if t < 0.2 - 1e-9:
        return "double"
    if t < 0.5 - 1e-9:
        return "left"
    if t < 0.6 - 1e-9:
        return "double"
    if t < 0.9 - 1e-9:
        return "right"
    return "double"


def ankle_reference(t):
    """Right foot moves 0 -> 0.04 m in x while swinging, left foot 0 -> 0.05 m."""
    right_x = 0.04 * np.clip((t - 0.2) / 0.3, 0.0, 1.0)
    left_x = 0.05 * np.clip((t - 0.6) / 0.3, 0.0, 1.0)
    return [left_x, ANKLE_Y, 0.09], [right_x, -ANKLE_Y, 0.09]


def com_y(t):
    return 0.05 * math.sin(2.0 * math.pi * t)


def posture(robot, standing, t):
    """qpos of a moving robot: pelvis sways and pitches a little, knees bend."""
    qpos = standing.copy()
    qpos[0] += 0.01 * t
    qpos[1] += 0.02 * math.sin(2.0 * math.pi * t)
    pitch = 0.05 * math.sin(2.0 * math.pi * t)
    qpos[3:7] = [math.cos(pitch / 2), 0.0, math.sin(pitch / 2), 0.0]
    for joint in ("LKneeSag", "RKneeSag"):
        i = robot.actuator_index(joint)
        bend = 0.2 * math.sin(2.0 * math.pi * t)
        qpos[robot.link_qpos_adr[i]] += bend
        if robot.motor_qpos_adr is not None:   # the motor model's rotor: springs relaxed
            qpos[robot.motor_qpos_adr[i]] += bend
    return qpos


def write_trace(path, *, duration=1.0, regeneration=True, name="synthetic", poses=True):
    """Write the synthetic trace; returns {time: qpos} of the posture at each sample."""
    robot = Robot.load()
    m = robot.mj_model
    d = mujoco.MjData(m)
    standing = robot.standing_qpos()
    bodies = [m.body(i).name for i in range(1, robot.robot_body_count + 1)]
    metadata = {
        "scenario": {"name": name, "toml": scenario_toml(
            name, duration, regeneration)},
        "gaitregen": {"version": "test", "model_sha256": model_hash()},
        "joints": {"names": "[" + ", ".join(f'"{n}"' for n in robot.actuator_names) + "]"},
    }
    steps = list(STEPS)
    regenerations = list(REGENERATIONS) if regeneration else []
    qpos_at = {}
    with TraceWriter(path, metadata) as trace:
        for i in range(round(duration / DT)):
            t = i * DT
            x, y = 0.01 * t, com_y(t)
            trace.write("/com/reference", t, {"position": [x, y, 0.52],
                                              "velocity": [0.01, 0.0, 0.0]})
            trace.write("/com/estimate", t, {"position": [x, y + 0.002, 0.52],
                                             "velocity": [0.01, 0.0, 0.0]})
            trace.write("/com/true", t, {"position": [x, y + 0.003, 0.52],
                                         "velocity": [0.01, 0.0, 0.0]})
            zmp_y = {"left": ANKLE_Y, "right": -ANKLE_Y, "double": 0.0}[support(t)]
            trace.write("/zmp/reference", t, {"position": [x, zmp_y]})
            if i > 0:  # as in gaitregen run: no measured ZMP before the first contact reading
                trace.write("/zmp/measured", t, {"position": [x, zmp_y + 0.01]})
            trace.write("/controller", t, {"zmp_modified": [x, zmp_y + 0.005],
                                           "pelvis_shift": [0.0, 0.0], "com_error": [0.0, 0.0]})
            left, right = ankle_reference(t)
            trace.write("/feet", t, {
                "left_reference": left, "right_reference": right,
                "left_measured_in_sim": [left[0] + 0.001, left[1], left[2]],
                "right_measured_in_sim": [right[0] + 0.001, right[1], right[2]],
                "support": support(t), "left_force": 160.0, "right_force": 170.0})
            qpos = posture(robot, standing, t)
            qpos_at[t] = qpos
            link = qpos[robot.link_qpos_adr]
            trace.write("/joints", t, {"link_position": link, "motor_position": link,
                                       "spring_torque": np.zeros_like(link),
                                       "motor_torque": np.zeros_like(link)})
            if poses:
                d.qpos[:] = qpos
                mujoco.mj_kinematics(m, d)
                n = len(bodies) + 1
                trace.write_body_poses(t, bodies, d.xpos[1:n], d.xquat[1:n])
            if abs(t - PUSH[0]) < 1e-9:
                trace.write("/push", t, {"event": "start", "force": PUSH[2], "body": "pelvis"})
            if abs(t - PUSH[1]) < 1e-9:
                trace.write("/push", t, {"event": "end", "force": [0.0, 0.0, 0.0],
                                         "body": "pelvis"})
            while steps and steps[0][0] <= t + 1e-9:
                time, index, foot, start, duration_s, planned, position = steps.pop(0)
                trace.write("/step", time, {"index": index, "foot": foot, "start": start,
                                            "duration": duration_s, "planned_duration": planned,
                                            "position": position})
            while regenerations and regenerations[0][0] <= t + 1e-9:
                time, status = regenerations.pop(0)
                trace.write("/regeneration", time, {
                    "time": time, "com_position": [0.01 * time, com_y(time) + 0.002],
                    "com_velocity": [0.01, 0.0], "T": [0.2, 0.8, 0.8], "step_length": 0.0,
                    "status": status, "iterations": 5, "solve_time_ms": 0.05,
                    "total_time_ms": 1.9})
    return qpos_at


@pytest.fixture
def trace_path(tmp_path):
    path = tmp_path / "on" / "trace.mcap"
    path.parent.mkdir()
    write_trace(path)
    return path


# ---- TraceData ----------------------------------------------------------------------------------
def test_trace_data_series_and_events(trace_path):
    data = TraceData.load(trace_path.parent)  # a run directory means its trace.mcap
    assert data.path == trace_path
    reference = data.series("/com/reference", "position")
    assert reference.values.shape == (100, 3)
    assert reference.values[25, 1] == pytest.approx(com_y(0.25))
    assert len(data.series("/zmp/measured", "position")) == 99
    assert data.zmp_present_reference.values[0, 1] == pytest.approx(0.005)  # /controller
    assert data.reference_step_time == 0.8 and data.name == "synthetic"

    planned = data.planned_footsteps
    assert [(f.index, f.foot, f.time) for f in planned] == [(1, "right", 0.5), (2, "left", 0.9)]
    np.testing.assert_allclose(planned[0].position, [0.04, -ANKLE_Y], atol=1e-12)
    np.testing.assert_allclose(planned[1].position, [0.05, ANKLE_Y], atol=1e-12)

    assert [(s.index, s.foot, s.time, s.duration) for s in data.steps] == \
        [(1, "right", 0.52, 0.32), (2, "left", 0.93, 0.41)]
    (push,) = data.pushes
    assert (push.start, push.end, push.body) == (0.2, 0.3, "pelvis")
    assert push.active(0.25) and not push.active(0.3) and not push.active(0.1)
    assert [m["status"] for _, m in data.regenerations] == ["ok", "max_iterations"]
    poses = data.poses()
    assert len(poses) == Robot.load().robot_body_count
    assert poses["Waist"].translation.shape == (100, 3)


def test_null_values_become_nan(tmp_path):
    path = tmp_path / "trace.mcap"
    with TraceWriter(path, {}) as trace:
        for i, y in enumerate([0.1, float("nan"), 0.3]):
            trace.write("/zmp/measured", i * DT, {"position": [0.0, y]})
    values = TraceData.load(path, required=()).series("/zmp/measured", "position").values
    assert values[0, 1] == 0.1 and math.isnan(values[1, 1]) and values[2, 1] == 0.3


def test_unpaired_push_stays_on_until_the_end(tmp_path):
    path = tmp_path / "trace.mcap"
    with TraceWriter(path, {}) as trace:
        trace.write("/push", 0.5, {"event": "start", "force": [10.0, 0.0, 0.0], "body": "torso"})
    (push,) = TraceData.load(path, required=()).pushes
    assert push.end is None and push.active(100.0) and push.body == "torso"


# ---- labels -------------------------------------------------------------------------------------
def test_labels_name_what_differs(tmp_path):
    write_trace(tmp_path / "a.mcap", regeneration=False)
    write_trace(tmp_path / "b.mcap", regeneration=True)
    a, b = (TraceData.load(tmp_path / f"{x}.mcap") for x in "ab")
    assert default_labels([a, b]) == ["regeneration off", "regeneration on"]
    assert default_labels([a]) == ["synthetic"]
    assert default_labels([a, a]) == ["synthetic (1)", "synthetic (2)"]


# ---- figures ------------------------------------------------------------------------------------
def red_pixels(image):
    """Pixels of matplotlib's tab:red (214, 39, 40), give or take antialiasing."""
    rgb = image[..., :3]
    return int(np.sum((rgb[..., 0] > 0.7) & (rgb[..., 1] < 0.35) & (rgb[..., 2] < 0.35)))


def test_one_trace_writes_every_figure_non_blank(trace_path, tmp_path):
    paths = write_figures([TraceData.load(trace_path)], tmp_path / "figs")
    assert [p.name for p in paths] == list(FIGURES)
    for path in paths:
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        image = imread(path)
        assert image.shape[:2] == (480, 960)
        drawn = np.any(image[..., :3] < 0.9, axis=-1).mean()
        assert drawn > 0.02, f"{path.name}: only {drawn:.1%} of the pixels are drawn"
        assert red_pixels(image) < 50, f"{path.name}: one trace is drawn in black only"


def test_two_traces_overlay_in_black_and_red(tmp_path):
    write_trace(tmp_path / "off.mcap", regeneration=False)
    write_trace(tmp_path / "on.mcap", regeneration=True)
    traces = [TraceData.load(tmp_path / f"{x}.mcap") for x in ("off", "on")]
    paths = write_figures(traces, tmp_path / "figs")
    for path in paths:
        assert red_pixels(imread(path)) > 200, f"{path.name}: no red (second) trace"


def test_figures_are_deterministic(trace_path, tmp_path):
    data = TraceData.load(trace_path)
    first = [p.read_bytes() for p in write_figures([data], tmp_path / "1")]
    second = [p.read_bytes() for p in write_figures([data], tmp_path / "2")]
    assert first == second


# ---- command line -------------------------------------------------------------------------------
def test_cli_plot_prints_paths_next_to_the_trace(trace_path, capsys):
    assert main(["plot", str(trace_path)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out == [str(trace_path.parent / name) for name in FIGURES]
    assert all((trace_path.parent / name).exists() for name in FIGURES)


def test_cli_plot_two_traces_with_labels(tmp_path, capsys):
    write_trace(tmp_path / "a.mcap", regeneration=False)
    write_trace(tmp_path / "b.mcap")
    code = main(["plot", str(tmp_path / "a.mcap"), str(tmp_path / "b.mcap"), "--out",
                 str(tmp_path / "figs"), "--label", "A", "--label", "B"])
    assert code == 0, capsys.readouterr().err
    assert len(list((tmp_path / "figs").glob("*.png"))) == len(FIGURES)


def bad_inputs(tmp_path):
    (tmp_path / "text.mcap").write_text("hello\n")
    (tmp_path / "empty_dir").mkdir()
    with TraceWriter(tmp_path / "events_only.mcap", {}) as trace:
        trace.write("/fault", 1.0, {"kind": "test", "message": "no state"})
    return {
        "missing file": (["missing.mcap"], "missing.mcap: no such file"),
        "not MCAP": (["text.mcap"], "text.mcap: not a"),
        "no state topics": (["events_only.mcap"], "topic /com/reference: no messages"),
        "directory without trace": (["empty_dir"], "a directory without trace.mcap"),
        "three traces": (["a", "b", "c"], "at most two traces"),
        "labels do not match": (["text.mcap", "--label", "A", "--label", "B"],
                                "--label given 2 time(s) for 1 trace(s)"),
    }


@pytest.mark.parametrize("case", ["missing file", "not MCAP", "no state topics",
                                  "directory without trace", "three traces",
                                  "labels do not match"])
def test_cli_plot_bad_input_exits_2_in_one_line(tmp_path, monkeypatch, capsys, case):
    monkeypatch.chdir(tmp_path)
    argv, expected = bad_inputs(tmp_path)[case]
    before = sorted(p.name for p in tmp_path.iterdir())
    assert main(["plot", *argv, "--out", "figs"]) == 2
    out, err = capsys.readouterr()
    assert err.count("\n") == 1 and "Traceback" not in err and expected in err, err
    assert out == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written


def test_trace_error_is_raised_for_a_truncated_file(trace_path, tmp_path):
    truncated = tmp_path / "truncated.mcap"
    truncated.write_bytes(trace_path.read_bytes()[:20000])
    with pytest.raises(TraceError, match="truncated.mcap"):
        TraceData.load(truncated)


def test_regeneration_wall_times_come_from_the_summary_beside_the_trace(tmp_path):
    import json

    # gaitregen run leaves the wall-clock fields out of /regeneration (determinism)
    topics = {"/regeneration": [(0.35, {"time": 0.35, "status": "ok"}),
                                (0.75, {"time": 0.75, "status": "ok"})]}
    records = [{"time": 0.35, "solve_time_ms": 0.03, "total_time_ms": 20.0},
               {"time": 0.75, "solve_time_ms": 0.04, "total_time_ms": 21.0}]
    (tmp_path / "summary.json").write_text(json.dumps({"regenerations": records}))
    filled = TraceData(tmp_path / "trace.mcap", topics, {}).regenerations
    assert [(m["solve_time_ms"], m["total_time_ms"]) for _, m in filled] == [(0.03, 20.0),
                                                                              (0.04, 21.0)]
    # the summary of another run (a different count) is not used
    (tmp_path / "summary.json").write_text(json.dumps({"regenerations": records[:1]}))
    assert all("solve_time_ms" not in m
               for _, m in TraceData(tmp_path / "trace.mcap", topics, {}).regenerations)
