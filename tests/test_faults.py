"""Faults inside the closed loop, each injected into a short pushed run.

The run is push_stepping cut to 5 s with one push in step 1 (regenerations from 1.75 s to 2 s,
measured). Every fault must leave a completed run (``gaitregen run`` exits 0), the fault on
/fault and in ``summary["faults"]``, and a strictly valid summary.json. Each run takes ~1-2 s.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time

import numpy as np
import pytest

from gaitregen import experiment
from gaitregen.cli import main
from gaitregen.experiment import FALL_GRACE, run_experiment
from gaitregen.optimizer import StepOptimizer
from gaitregen.regeneration import FAULT_KINDS
from gaitregen.scenario import load_scenario
from gaitregen.simulation import SensorGuard
from gaitregen.trace import read_trace
from conftest import scenario_text

# every test runs a closed-loop scenario (5 s simulated) through run_experiment
pytestmark = pytest.mark.slow


def scenario(force: float) -> str:
    """push_stepping (paper IV-B) cut to 5 s, one push of ``force`` [N] for 0.1 s toward the
    stance foot in step 1."""
    return scenario_text(name="fault_stepping", duration=5.0, regeneration={"sagittal": False},
                         push=[{"step": 1, "phase": 0.1, "force": force, "duration": 0.1,
                                "direction": "stance"}])


PUSH_START = 1.6   # [s] step 1 starts at 1.5 s (standing 1 s + weight shift), phase 0.1 of 1 s
INJECT_START, INJECT_END = 2.0, 2.1   # [s] sensor fault window: single support of step 1


@pytest.fixture(scope="module")
def scenario_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("scenario") / "fault_stepping.toml"
    path.write_text(scenario(80.0))
    return path


@pytest.fixture(scope="module")
def baseline(scenario_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("baseline")
    return run_experiment(load_scenario(scenario_file), out), out


def _run_cli(scenario_file, out, *overrides):
    args = ["run", str(scenario_file), "--out", str(out)]
    for item in overrides:
        args += ["--set", item]
    assert main(args) == 0
    return _strict_summary(out), read_trace(out / "trace.mcap")


def _strict_summary(out):
    def reject(constant):
        raise AssertionError(f"summary.json holds {constant}, not valid JSON")
    return json.loads((out / "summary.json").read_text(), parse_constant=reject)


def _faults_agree(summary, trace):
    """The summary's faults are exactly the trace's /fault messages."""
    on_trace = [(round(t, 6), m["kind"], m["message"]) for t, m in trace.get("/fault", [])]
    assert on_trace == [(f["time"], f["kind"], f["message"]) for f in summary["faults"]]


def _completed(summary, duration=5.0):
    end = summary["fall_time"] + FALL_GRACE if summary["fell"] else duration
    assert summary["sim_time"] == pytest.approx(min(end, duration), abs=2e-3)
    if summary["fell"]:
        assert summary["fall_reason"]


def test_baseline_regenerates_after_the_push(baseline):
    summary, _ = baseline
    assert summary["pushes"][0]["start"] == pytest.approx(PUSH_START)
    assert summary["regenerations"], "the injections below need regenerations to act on"
    assert any(r["status"].startswith("ok") for r in summary["regenerations"])


def _inject(monkeypatch, transform):
    """Every StepOptimizer.solve (fast, IPOPT, fallbacks) passes through ``transform``."""
    original = StepOptimizer.solve

    def solve(self, state, *args, **kwargs):
        return transform(original(self, state, *args, **kwargs))
    monkeypatch.setattr(StepOptimizer, "solve", solve)


def test_failing_solver_keeps_the_last_pattern(scenario_file, tmp_path, monkeypatch):
    _inject(monkeypatch, lambda s: dataclasses.replace(s, success=False, status="injected failure"))
    summary, trace = _run_cli(scenario_file, tmp_path / "run")
    _completed(summary)
    regenerations = summary["regenerations"]
    assert regenerations and all(r["status"] == "injected failure" for r in regenerations)
    assert [f["kind"] for f in summary["faults"] if f["kind"] != "fall"] == \
        ["solver_failed"] * len(regenerations)
    _faults_agree(summary, trace)
    # no new pattern: every step keeps its nominal plan
    assert all(s["planned_duration"] == pytest.approx(1.0) for s in summary["steps"])


def test_nan_solution_reported_as_success_is_a_failure(scenario_file, tmp_path, monkeypatch):
    nan = math.nan
    _inject(monkeypatch, lambda s: dataclasses.replace(s, T=(nan, nan, nan)) if s.success else s)
    summary, trace = _run_cli(scenario_file, tmp_path / "run")
    _completed(summary)
    regenerations = summary["regenerations"]
    nan_ones = [r for r in regenerations if r["status"].startswith("non-finite solution")]
    assert nan_ones, [r["status"] for r in regenerations]
    assert not any(r["status"].startswith("ok") for r in regenerations)
    for r in nan_ones:
        assert r["T"] == [None, None, None] and "footsteps_y" not in r
    kinds = [f["kind"] for f in summary["faults"] if f["kind"] != "fall"]
    assert kinds.count("solver_nan") == len(nan_ones)
    assert set(kinds) == {"solver_nan", "solver_failed"}   # the others: the solver's own failures
    _faults_agree(summary, trace)
    assert sum(m["T"] == [None] * 3 for _, m in trace["/regeneration"]) == len(nan_ones)


def test_raising_solver_is_caught_and_recorded(scenario_file, tmp_path, monkeypatch):
    def crash(solution):
        raise RuntimeError("injected solver crash")
    _inject(monkeypatch, crash)
    summary, trace = _run_cli(scenario_file, tmp_path / "run")
    _completed(summary)
    faults = [f for f in summary["faults"] if f["kind"] != "fall"]
    assert faults and len(faults) == len(summary["regenerations"])
    for f in faults:
        assert f["kind"] == "solver_exception"
        assert "RuntimeError: injected solver crash" in f["message"]
    _faults_agree(summary, trace)


def test_iteration_limit_counts_as_failure(scenario_file, tmp_path):
    # IPOPT reports its iterations; every solve needs at least one, so a limit of 1 fails all
    summary, trace = _run_cli(scenario_file, tmp_path / "run", "regeneration.solver=ipopt",
                              "regeneration.max_iterations=1")
    _completed(summary)
    regenerations = summary["regenerations"]
    limited = [r for r in regenerations if r["status"].startswith("iteration limit")]
    assert limited and all(r["iterations"] >= 1 for r in limited)
    assert not any(r["status"].startswith("ok") for r in regenerations)
    kinds = [f["kind"] for f in summary["faults"] if f["kind"] != "fall"]
    assert kinds.count("solver_iteration_limit") == len(limited)
    assert set(kinds) <= {"solver_iteration_limit", "solver_failed"}
    _faults_agree(summary, trace)


def test_slow_solver_is_recorded_and_changes_nothing(scenario_file, baseline, tmp_path,
                                                     monkeypatch):
    def slow(solution):
        time.sleep(0.045)   # [s] past the 40 ms regeneration.latency the run simulates
        return solution
    _inject(monkeypatch, slow)
    out = tmp_path / "slow"
    summary = run_experiment(load_scenario(scenario_file), out)
    slow_entries = summary["wall_clock_faults"]
    assert len(slow_entries) == len(summary["regenerations"]) > 0
    assert {e["kind"] for e in slow_entries} == {"solver_slow"}
    assert all(r["total_time_ms"] > 40.0 for r in summary["regenerations"])
    # what was simulated is the baseline's, to the byte in the trace
    expected, expected_out = baseline
    assert _without_wall_clock(summary) == _without_wall_clock(expected)
    assert (out / "trace.mcap").read_bytes() == (expected_out / "trace.mcap").read_bytes()
    assert not any(f["kind"] == "solver_slow" for _, f in read_trace(out / "trace.mcap")["/fault"])


def _without_wall_clock(summary):
    out = {k: v for k, v in summary.items() if k not in ("wall_time", "wall_clock_faults")}
    out["regenerations"] = [{k: v for k, v in r.items()
                             if k not in ("solve_time_ms", "total_time_ms")}
                            for r in summary["regenerations"]]
    return out


@pytest.fixture(params=["compiled", "python"])
def loop_backend(request, monkeypatch):
    """Run the test on the compiled ticks and on the Python loop (gaitregen.compiled)."""
    monkeypatch.setenv("GAITREGEN_LOOP", request.param)
    return request.param


def _corrupt_sensors(monkeypatch, corrupt, start=INJECT_START, end=INJECT_END):
    """After each tick whose end lies in [start, end) [s], ``corrupt(loop)`` the sensor data the
    next tick reads. The run's ticks are taken one at a time so that the corruption lands
    between the two ticks it names, on either backend."""
    make_ticker = experiment.make_ticker

    def corrupting_ticker(loop, guard):
        ticker = make_ticker(loop, guard)
        advance = ticker.advance

        def one_tick_then_corrupt(count, next_push):
            ran = advance(min(count, 1), next_push)
            if ran and start - 1e-6 <= loop.d.time < end - 1e-6:
                corrupt(loop)
            return ran
        ticker.advance = one_tick_then_corrupt
        return ticker
    monkeypatch.setattr(experiment, "make_ticker", corrupting_ticker)


def _nan_quaternion(loop):
    loop.d.sensordata[loop.robot.imu_quat_slice] = np.nan


def _nan_encoder(loop):
    loop.d.sensordata[loop.robot.link_encoder_adr[5]] = np.nan


@pytest.mark.parametrize("corrupt, sensor", [(_nan_quaternion, "imu_quat"),
                                              (_nan_encoder, None)])
def test_nan_sensor_reading_is_held_out_of_the_loop(scenario_file, tmp_path, monkeypatch,
                                                    corrupt, sensor, loop_backend):
    _corrupt_sensors(monkeypatch, corrupt)
    out = tmp_path / "run"
    summary = run_experiment(load_scenario(scenario_file), out)
    trace = read_trace(out / "trace.mcap")
    faults = [f for f in summary["faults"] if f["kind"].startswith("estimator")]
    assert [(f["kind"], f["time"]) for f in faults] == [
        ("estimator_nan", pytest.approx(INJECT_START, abs=2e-3)),
        ("estimator_nan_end", pytest.approx(INJECT_END, abs=2e-3))]
    if sensor is not None:
        assert sensor in faults[0]["message"]
    assert summary["estimator_nan_ticks"] == pytest.approx(100, abs=1)   # 0.1 s of 1 ms ticks
    _faults_agree(summary, trace)
    # nothing non-finite got past the guard: estimates and commands stayed finite
    for topic in ("/com/estimate", "/controller"):
        for _, message in trace[topic]:
            assert all(v is not None for values in message.values() if isinstance(values, list)
                       for v in values), (topic, message)
    assert not summary["fell"], summary["fall_reason"]
    assert summary["sim_time"] == pytest.approx(5.0)


def test_without_the_guard_the_nan_reaches_mujoco_and_the_run_stops_unstable(
        scenario_file, tmp_path, monkeypatch):
    """The counterfactual of the test above: it is the guard that keeps the run alive; without
    it the NaN quaternion makes NaN motor commands, which MuJoCo reports (and zeroes). On the
    Python loop, whose guard can be taken out."""
    monkeypatch.setenv("GAITREGEN_LOOP", "python")
    _corrupt_sensors(monkeypatch, _nan_quaternion)
    monkeypatch.setattr(SensorGuard, "filter", lambda self: ())
    summary, trace = _run_cli(scenario_file, tmp_path / "run")
    assert summary["fell"]
    assert summary["fall_reason"].startswith("simulation unstable")
    assert "mjWARN_BADCTRL" in summary["fall_reason"]
    # stopped at once, at the time it happened (MuJoCo's own clock may have been reset)
    assert summary["sim_time"] == summary["fall_time"] == pytest.approx(INJECT_START, abs=2e-3)
    assert trace["/fault"][-1][1]["kind"] == "fall"
    _faults_agree(summary, trace)


def test_unstable_physics_stops_the_run_as_a_fall(scenario_file, tmp_path, monkeypatch,
                                                  loop_backend):
    # a NaN joint velocity: MuJoCo warns (bad qvel) and resets its data to the model's qpos0
    def break_physics(loop):
        loop.d.qvel[loop.robot.mj_model.nv - 1] = np.nan
    _corrupt_sensors(monkeypatch, break_physics, INJECT_START, INJECT_START + 1e-3)
    summary, trace = _run_cli(scenario_file, tmp_path / "run")
    assert summary["fell"] and summary["fall_reason"].startswith("simulation unstable")
    assert summary["sim_time"] == pytest.approx(INJECT_START + 1e-3, abs=2e-3)
    assert trace["/com/true"][-1][0] < summary["sim_time"]   # nothing written after the reset
    _faults_agree(summary, trace)


def test_push_too_strong_ends_in_a_clean_fall(tmp_path):
    path = tmp_path / "strong.toml"
    path.write_text(scenario(2000.0))   # 200 N s on the 34 kg robot
    summary, trace = _run_cli(path, tmp_path / "run")
    assert summary["fell"]
    assert summary["fall_reason"] and not summary["fall_reason"].startswith("simulation")
    push = summary["pushes"][0]
    assert push["force"][1] == pytest.approx(-2000.0)   # toward the right (stance) foot
    assert push["start"] < summary["fall_time"] < push["start"] + 2.0
    assert summary["sim_time"] == pytest.approx(summary["fall_time"] + FALL_GRACE, abs=2e-3)
    assert ("fall", summary["fall_reason"]) in [(m["kind"], m["message"])
                                                for _, m in trace["/fault"]]
    _faults_agree(summary, trace)
    # the trace runs to the end of the grace period, the push has its start and end
    assert trace["/com/true"][-1][0] == pytest.approx(summary["sim_time"], abs=0.011)
    assert [m["event"] for _, m in trace["/push"]] == ["start", "end"]
    assert all(f["kind"] in FAULT_KINDS or f["kind"] == "fall" for f in summary["faults"])


def test_both_loops_report_an_unstable_run_alike(scenario_file, tmp_path, monkeypatch):
    """The tick MuJoCo resets enters no maximum on either loop (it is judged first)."""
    def break_physics(loop):
        loop.d.qvel[loop.robot.mj_model.nv - 1] = np.nan
    summaries = {}
    for backend in ("python", "compiled"):
        monkeypatch.setenv("GAITREGEN_LOOP", backend)
        _corrupt_sensors(monkeypatch, break_physics, INJECT_START, INJECT_START + 1e-3)
        summaries[backend], _ = _run_cli(scenario_file, tmp_path / backend)
    a, b = (_without_wall_clock(summaries[k]) for k in ("python", "compiled"))
    assert (a.pop("loop"), b.pop("loop")) == ("python", "compiled")
    assert a["max_true_com_error"] == pytest.approx(b["max_true_com_error"], abs=1e-9)
    assert a["max_com_error"] == pytest.approx(b["max_com_error"], abs=1e-9)
    assert a["fall_reason"] == b["fall_reason"] and a["sim_time"] == b["sim_time"]
