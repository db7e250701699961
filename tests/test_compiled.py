"""The compiled ticks (gaitregen/_loop.c via gaitregen.compiled) against the Python loop.

From the same settled state, both backends tick the same pattern (with a blend into a second
one) and must give the same motor commands, estimates, ZMP, feedback and pattern samples to
rounding; the run-level checks (events, maxima) and the fall-back to Python are tested too.
"""

from __future__ import annotations

import math
import re

import mujoco
import numpy as np
import pytest
from conftest import EXPERIMENTS, run_on_both_loops

from gaitregen import cbuild, compiled, loop_layout, loop_library
from gaitregen.compiled import EVENT_CONTACT, EVENT_PUSH, CompiledTicks, PythonTicks, make_ticker
from gaitregen.errors import GaitregenError
from gaitregen.estimator import ComEstimator, EstimatorSetup, build_estimator
from gaitregen.experiment import build_pattern, run_experiment
from gaitregen.feedback import FeedbackGains
from gaitregen.model import Robot
from gaitregen.pattern import RunningPattern
from gaitregen.scenario import EstimatorConfig, RobotConfig, SimConfig, load_scenario
from gaitregen.simulation import ClosedLoop, LoopTiming, SensorGuard

TOLERANCE = 1e-11   # [rad], [m], [m/s]: rounding only (the two round differently in places)


@pytest.fixture(scope="module")
def patterns(robot):
    """The walking pattern, and a second one (narrower steps) to blend into."""
    scenario = load_scenario(f"{EXPERIMENTS}/walk.toml", ["duration=6"])
    other = load_scenario(f"{EXPERIMENTS}/walk.toml", ["duration=6", "gait.step_width=0.16"])
    return scenario, build_pattern(robot, scenario), build_pattern(robot, other)


def _loop(robot, scenario, pattern, feedback=True, estimator="kryczka2015"):
    c = scenario.controller
    timing = LoopTiming.from_config(scenario.sim)
    if estimator == "kryczka2015":
        built = ComEstimator(robot, timing.control_period, scenario.estimator.velocity_window)
    else:
        built = build_estimator(EstimatorSetup(
            robot, timing.control_period, EstimatorConfig(method=estimator), scenario.sensors,
            pattern.parameters.com_height, pattern.parameters.step_time))
    loop = ClosedLoop(robot, RunningPattern(pattern), timing, feedback,
                      FeedbackGains(c.com_kp, c.com_kd, c.zmp_ki, c.pelvis_shift_limit), built,
                      swing_foot_feedback=c.swing_foot_feedback)
    loop.settle()
    return loop


def _difference(a, b) -> float:
    if a is None or b is None:
        assert a is None and b is None
        return 0.0
    return float(np.max(np.abs(np.asarray(a, dtype=float) - np.asarray(b, dtype=float))))


@pytest.fixture(scope="module")
def servo_patterns():
    """patterns() on the servo model (robot.actuator = "servo"), with its robot."""
    servo = Robot.load(config=RobotConfig(actuator="servo", springs="free"))
    scenario = load_scenario(f"{EXPERIMENTS}/walk.toml", ["duration=6"])
    other = load_scenario(f"{EXPERIMENTS}/walk.toml", ["duration=6", "gait.step_width=0.16"])
    return servo, (scenario, build_pattern(servo, scenario), build_pattern(servo, other))


@pytest.mark.slow
@pytest.mark.parametrize(("actuator", "feedback", "estimator"), [
    ("motor", True, "kryczka2015"), ("motor", False, "kryczka2015"),
    ("servo", True, "kryczka2015"), ("servo", False, "kryczka2015"), ("motor", True, "kalman")])
def test_compiled_ticks_give_the_python_loops_commands(robot, patterns, servo_patterns, feedback,
                                                       actuator, estimator):
    """The default robot (the motor model: rotors behind springs) and the servo model, with the
    paper's estimator; the Kalman filter on the default robot."""
    if actuator == "servo":
        robot, patterns = servo_patterns
    assert robot.actuator == actuator
    scenario, first, second = patterns
    python_loop, c_loop = (_loop(robot, scenario, first, feedback, estimator),
                           _loop(robot, scenario, first, feedback, estimator))
    assert np.array_equal(python_loop.d.qpos, c_loop.d.qpos)
    python = PythonTicks(python_loop, SensorGuard(python_loop.m, python_loop.d))
    fast = CompiledTicks(c_loop, SensorGuard(c_loop.m, c_loop.d))
    fast.set_checks((True, True), True, False)
    switch_at = 2.5   # [s] in single support: the blend moves both legs' references
    worst = dict.fromkeys(("ctrl", "estimate", "velocity", "reference", "zmp", "feedback",
                           "pelvis", "qpos"), 0.0)
    for k in range(4000):
        if k == round(switch_at / 1e-3):
            for loop, ticks in ((python_loop, python), (c_loop, fast)):
                loop.pattern.switch(second, switch_at + 0.04, 0.15)
                ticks.set_pattern(loop.pattern, loop.d.time)
        assert python.advance(1, math.inf) == 1 and fast.advance(1, math.inf) == 1
        a, b = python.state, fast.state
        assert a.time == b.time and a.reference.support == b.reference.support
        worst["ctrl"] = max(worst["ctrl"], _difference(python_loop.d.ctrl, c_loop.d.ctrl))
        worst["estimate"] = max(worst["estimate"], _difference(
            a.estimate.position_in_world, b.estimate.position_in_world))
        worst["velocity"] = max(worst["velocity"], _difference(
            a.estimate.velocity_in_world, b.estimate.velocity_in_world))
        worst["reference"] = max(worst["reference"], *(
            _difference(getattr(a.reference, name), getattr(b.reference, name))
            for name in ("com_in_world", "com_velocity_in_world", "zmp_reference_in_world",
                         "pelvis_in_world", "l_ankle_in_world", "r_ankle_in_world")))
        worst["zmp"] = max(worst["zmp"],
                           _difference(a.zmp_measured_in_world, b.zmp_measured_in_world),
                           _difference(a.zmp_in_sim, b.zmp_in_sim))
        if feedback:
            worst["feedback"] = max(worst["feedback"], *(
                _difference(x, y) for x, y in zip(a.feedback, b.feedback)))
        else:
            assert a.feedback is None and b.feedback is None
        worst["pelvis"] = max(worst["pelvis"], _difference(a.pelvis_command_in_world,
                                                           b.pelvis_command_in_world))
        worst["qpos"] = max(worst["qpos"], _difference(python_loop.d.qpos, c_loop.d.qpos))
    assert max(worst.values()) < TOLERANCE, worst
    assert python.ik_unreachable_ticks == fast.ik_unreachable_ticks
    # the blend was crossed: the two patterns differ there by much more than the tolerance
    assert _difference(first.sample(3.0).l_ankle_in_world, second.sample(3.0).l_ankle_in_world) > 1e-3


def test_advance_stops_at_a_push_and_at_a_foot_contact_change(robot, patterns):
    scenario, first, _ = patterns
    loop = _loop(robot, scenario, first)
    ticks = CompiledTicks(loop, SensorGuard(loop.m, loop.d))
    ticks.set_checks((True, True), True, False)
    # a push due in 25 ms: 25 ticks run (t = 0 .. 0.024), the one at 0.025 s is left to the caller
    assert ticks.advance(1000, 0.025) == 25 and ticks.events & EVENT_PUSH
    assert loop.d.time == pytest.approx(0.025)
    assert ticks.advance(1000, 0.025) == 0
    # the first lift-off: the swing foot's force drops below the step detector's threshold
    ran = ticks.advance(10_000, math.inf)
    lift_off = first.footsteps[0].start_time
    assert ticks.events & EVENT_CONTACT
    assert min(ticks.state.foot_force) < compiled.LIFTOFF_FORCE
    assert lift_off - 0.2 < loop.d.time < lift_off + 0.2, (ran, loop.d.time, lift_off)
    # the physics' own wall time (gaitregen bench's unit): every mj_step of these ticks counted
    seconds, steps = ticks.physics_time
    assert steps == (25 + ran) * loop.timing.substeps and 0.0 < seconds < 60.0


@pytest.mark.slow
@pytest.mark.parametrize("actuator", ["motor", "servo"])
def test_both_backends_run_the_experiment_alike(tmp_path, monkeypatch, actuator):
    scenario = load_scenario(f"{EXPERIMENTS}/com_feedback.toml",
                             ["duration=6", f"robot.actuator={actuator}"])
    a, b = run_on_both_loops(scenario, tmp_path, monkeypatch)
    assert len(a["steps"]) >= 3
    assert a["backends"]["loop"] == "python" and b["backends"]["loop"] == "compiled"
    assert set(a["backends"]) == {"loop", "multibody", "preview"}   # no regenerator here
    # the maxima cover every tick, not only those the Python loop sees (they differ at 1e-6)
    assert a["max_com_error"] == pytest.approx(b["max_com_error"], abs=2e-6)
    assert a["max_true_com_error"] == pytest.approx(b["max_true_com_error"], abs=2e-6)
    assert a["max_com_error"] > 0.003   # a run with an error to compare (4.5 mm on the motor model)


def test_the_python_loop_is_chosen_by_environment_or_without_a_compiler(robot, patterns,
                                                                        monkeypatch, caplog,
                                                                        tmp_path):
    scenario, first, _ = patterns
    loop = _loop(robot, scenario, first)
    guard = SensorGuard(loop.m, loop.d)
    monkeypatch.setenv("GAITREGEN_LOOP", "python")
    assert isinstance(make_ticker(loop, guard), PythonTicks)
    monkeypatch.setenv("GAITREGEN_LOOP", "fast")
    with pytest.raises(GaitregenError, match="GAITREGEN_LOOP"):
        make_ticker(loop, guard)
    monkeypatch.delenv("GAITREGEN_LOOP")
    assert isinstance(make_ticker(loop, guard), CompiledTicks)
    monkeypatch.setenv("GAITREGEN_BACKEND", "python")     # the one switch of gaitregen.backend
    assert isinstance(make_ticker(loop, guard), PythonTicks)
    monkeypatch.setenv("GAITREGEN_LOOP", "compiled")      # the loop's own switch wins where set
    assert isinstance(make_ticker(loop, guard), CompiledTicks)
    monkeypatch.delenv("GAITREGEN_LOOP")
    monkeypatch.setenv("GAITREGEN_BACKEND", "fast")
    with pytest.raises(GaitregenError, match="GAITREGEN_BACKEND"):
        make_ticker(loop, guard)
    monkeypatch.delenv("GAITREGEN_BACKEND")
    assert isinstance(make_ticker(loop, guard), CompiledTicks)
    monkeypatch.setattr(loop_library, "_library", None)
    monkeypatch.setattr(cbuild, "compiler", lambda: None)
    monkeypatch.setattr(cbuild, "installed_library", lambda *_: None)   # nor at install
    monkeypatch.setenv("GAITREGEN_CACHE_DIR", str(tmp_path))   # nothing built there yet
    ticker = make_ticker(loop, guard)
    assert isinstance(ticker, PythonTicks)
    assert "compiled loop unavailable" in caplog.text


@pytest.mark.slow
def test_both_backends_agree_on_a_pushed_walk_with_regeneration(tmp_path, monkeypatch):
    scenario = load_scenario(f"{EXPERIMENTS}/push_walking.toml")
    a, b = run_on_both_loops(scenario, tmp_path, monkeypatch)
    assert a["fell"] == b["fell"] and len(a["pushes"]) == len(b["pushes"]) == 1
    assert [(r["time"], r["reason"]) for r in a["regenerations"]] == [
        (r["time"], r["reason"]) for r in b["regenerations"]]
    assert len(a["regenerations"]) >= 3   # the push was answered by regenerations


def test_a_long_chain_of_blends_is_sampled_as_in_python(robot, patterns):
    """Twenty switches 10 ms apart, each blended over 150 ms: up to 16 patterns blend at once."""
    scenario, first, second = patterns
    python_loop, c_loop = _loop(robot, scenario, first), _loop(robot, scenario, first)
    python = PythonTicks(python_loop, SensorGuard(python_loop.m, python_loop.d))
    fast = CompiledTicks(c_loop, SensorGuard(c_loop.m, c_loop.d))
    fast.set_checks((True, True), True, False)
    worst = 0.0
    for k in range(1000):
        t = python_loop.d.time
        if 100 <= k < 300 and k % 10 == 0:
            new = second if (k // 10) % 2 else first
            for loop, ticks in ((python_loop, python), (c_loop, fast)):
                loop.pattern.switch(new, t + 0.005, 0.15)
                ticks.set_pattern(loop.pattern, loop.d.time)
        python.advance(1, math.inf)
        fast.advance(1, math.inf)
        worst = max(worst, _difference(python_loop.d.ctrl, c_loop.d.ctrl),
                    _difference(python.state.reference.l_ankle_in_world,
                                fast.state.reference.l_ankle_in_world))
    assert worst < TOLERANCE


@pytest.mark.parametrize("backend", ["compiled", "python"])
def test_a_mujoco_fatal_error_ends_the_run_with_an_exception_and_a_finished_trace(
        tmp_path, monkeypatch, backend):
    """MuJoCo's default error handler exits the process; inside the compiled ticks the error
    becomes mujoco.FatalError, as mujoco.mj_step raises it for the Python loop."""
    from gaitregen.trace import read_trace

    monkeypatch.setenv("GAITREGEN_LOOP", backend)
    scenario = load_scenario(f"{EXPERIMENTS}/com_feedback.toml", ["duration=2"])
    library = loop_library.load()

    def failing_after_half_a_second(advance):
        def run(self, count, next_push):
            if self.loop.d.time > 0.5:   # [s]
                library.gr_test_failing_control(1)
            return advance(self, count, next_push)
        return run

    for ticks in (CompiledTicks, PythonTicks):
        monkeypatch.setattr(ticks, "advance", failing_after_half_a_second(ticks.advance))
    try:
        with pytest.raises(mujoco.FatalError, match="injected MuJoCo error"):
            run_experiment(scenario, tmp_path / "run")
    finally:
        library.gr_test_failing_control(0)
    trace = read_trace(tmp_path / "run" / "trace.mcap")
    assert 0.4 < trace["/com/true"][-1][0] < 0.6
    assert (tmp_path / "run" / "summary.json").exists()


# ---- the C boundary's layout (gaitregen/loop_layout.py and the generated _loop_layout.h) -------
def _header_defines(text: str) -> dict[str, int]:
    return {name: int(value) for name, value in re.findall(r"#define (GR_\w+) (\d+)", text)}


def test_the_checked_in_header_is_the_one_the_layout_tables_generate():
    """Editing loop_layout.py without regenerating _loop_layout.h (or the header alone) fails
    here: run ``python -m gaitregen.loop_layout``."""
    on_disk = loop_layout.HEADER.read_text()
    assert on_disk == loop_layout.header_text()
    defines = _header_defines(on_disk)
    for layout in loop_layout.LAYOUTS:
        assert defines[f"{layout.prefix}_COUNT"] == layout.count
        for field in layout.fields.values():
            assert defines[f"{layout.prefix}_{field.name.upper()}"] == field.offset


def test_an_edited_table_or_header_is_told_apart(monkeypatch):
    """The comparison above can fail: one field widened in the table changes the header text
    and every offset after it."""
    original = loop_layout.header_text()
    widened = loop_layout.Layout("GR_O", tuple(
        (f.name, f.size + (f.name == "support"), f.doc) for f in loop_layout.OUT.fields.values()))
    monkeypatch.setattr(loop_layout, "LAYOUTS", (*loop_layout.LAYOUTS[:3], widened,
                                                 loop_layout.LAYOUTS[4]))
    edited = loop_layout.header_text()
    assert edited != original
    before, after = _header_defines(original), _header_defines(edited)
    assert after["GR_O_POSITION"] == before["GR_O_POSITION"] + 1


def test_a_library_built_with_other_array_sizes_is_refused(monkeypatch, robot, patterns, caplog):
    """The load-time check: gr_layout's sizes against the tables' (here a table one longer)."""
    longer = loop_layout.Layout("GR_O", (*((f.name, f.size, f.doc) for f in
                                           loop_layout.OUT.fields.values()), ("extra", 1, "")))
    monkeypatch.setattr(loop_library, "_library", None)
    monkeypatch.setattr(loop_library, "OUT", longer)
    with pytest.raises(OSError, match="array sizes"):
        loop_library.load()
    scenario, first, _ = patterns
    loop = _loop(robot, scenario, first)
    assert isinstance(make_ticker(loop, SensorGuard(loop.m, loop.d)), PythonTicks)


def test_no_positional_configuration_or_literal_offsets_in_the_c():
    """_loop.c reads the shared arrays through the generated offsets only."""
    source = loop_library.SOURCE.read_text()
    assert '#include "_loop_layout.h"' in source
    assert not re.search(r"\b(ints|doubles)\[k\+\+\]", source)
    assert not re.search(r"\bout\[\d", source) and not re.search(r"\brow\s*\+\s*\d", source)


def test_the_configuration_is_read_from_the_loops_public_config(robot, patterns):
    """Every field of the INTS and DOUBLES tables is given, from ClosedLoop.config."""
    scenario, first, _ = patterns
    loop = _loop(robot, scenario, first)
    config = loop.config
    ints, doubles = CompiledTicks._configuration(config)
    assert ints.keys() == loop_layout.INTS.fields.keys()
    assert doubles.keys() == loop_layout.DOUBLES.fields.keys()
    assert ints["substeps"] == config.substeps == LoopTiming.from_config(SimConfig()).substeps
    assert ints["window_len"] == scenario.estimator.velocity_window
    assert ints["estimator_kind"] == 0
    with pytest.raises(AttributeError):
        config.substeps = 2
    assert not config.imu_to_pelvis_rotation.flags.writeable


def test_the_summary_records_every_backend_that_ran(tmp_path, monkeypatch):
    """GAITREGEN_BACKEND=python runs every kernel's reference, and summary.json says so (the
    solver with the regenerator of push_stepping); the default runs the compiled kernels."""
    scenario = load_scenario(f"{EXPERIMENTS}/push_stepping.toml", ["duration=2", "push=[]"])
    monkeypatch.delenv("GAITREGEN_LOOP", raising=False)
    monkeypatch.setenv("GAITREGEN_BACKEND", "python")
    reference = run_experiment(scenario, tmp_path / "python")
    assert reference["backends"] == {"loop": "python", "multibody": "python",
                                     "preview": "python", "solver": "casadi-vm"}
    assert reference["loop"] == "python"
    if cbuild.compiler() is not None:
        monkeypatch.delenv("GAITREGEN_BACKEND")
        fast = run_experiment(scenario, tmp_path / "compiled")
        assert set(fast["backends"].values()) == {"compiled"}
