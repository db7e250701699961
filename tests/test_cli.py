"""The command line: exit codes, one-line errors, nothing written on bad input, summaries.

The experiment itself is replaced by a fake ``gaitregen.experiment`` module.
"""

import json
import logging
import re
import sys
import types

import pytest

from gaitregen.cli import main
from gaitregen.trace import TraceWriter, read_trace
from conftest import scenario_text

SCENARIO = scenario_text(duration=10.0, seed=3, controller={"regeneration": False},
                         push=[{"step": 4, "phase": 0.3, "force": 80.0, "duration": 0.1, "direction": "stance"}])

SUMMARY = {"scenario": "demo", "seed": 3, "fell": False, "fall_time": None, "fall_reason": None,
           "sim_time": 10.0, "wall_time": 2.0,
           "steps": [{"index": 1}, {"index": 2}], "pushes": [], "regenerations": [],
           "max_com_error": 0.0312}


class FakeExperiment:
    """Stands in for gaitregen.experiment; ``behaviour`` picks what run_experiment does."""

    def __init__(self):
        self.behaviour = "ok"
        self.calls = []

    def run_experiment(self, scenario, out_dir, progress):
        self.calls.append((scenario, out_dir))
        out_dir.mkdir(parents=True, exist_ok=True)  # as the real one, after its plan check
        progress(0.0, scenario.duration)
        progress(5.0, scenario.duration)
        with TraceWriter(out_dir / "trace.mcap", {"scenario": {"toml": scenario.to_toml()}}) as t:
            t.write("/fault", 1.0, {"kind": "test", "message": "fake run"})
            if self.behaviour == "interrupt":
                raise KeyboardInterrupt
        if self.behaviour == "error":
            raise RuntimeError("solver exploded\nsecond line")
        if self.behaviour == "warn":
            logging.getLogger("gaitregen").warning("something odd")
        summary = dict(SUMMARY)
        if self.behaviour == "fall":
            summary.update(fell=True, fall_time=3.2, fall_reason="pelvis below 0.3 m")
        (out_dir / "summary.json").write_text(json.dumps(summary))
        return summary


@pytest.fixture
def experiment(monkeypatch):
    fake = FakeExperiment()
    module = types.ModuleType("gaitregen.experiment")
    module.run_experiment = fake.run_experiment
    monkeypatch.setitem(sys.modules, "gaitregen.experiment", module)
    return fake


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    """An empty working directory holding scenario.toml; default output goes to ./runs."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "scenario.toml").write_text(SCENARIO)
    return tmp_path


def run_main(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


# (scenario text or None for the default one, extra arguments, text the error line must contain)
BAD_INPUTS = {
    "unknown top-level key": ("speed = 3\n" + SCENARIO, [], "scenario.toml: speed: unknown key"),
    "unknown nested key": (SCENARIO.replace("step_time", "step_tim"), [], "gait.step_tim"),
    "bool as number": (SCENARIO.replace("feedback = true", "feedback = 1"), [],
                       "controller.feedback"),
    "float for int": (SCENARIO.replace("seed = 3", "seed = 3.0"), [], "seed"),
    "string for number": (SCENARIO.replace("10.0", '"10"'), [], "duration"),
    "nan": (SCENARIO.replace("force = 80.0", "force = nan"), [], "push.0.force"),
    "negative duration": (SCENARIO.replace("10.0", "-10.0"), [], "duration"),
    "push in a step that never comes": (SCENARIO.replace("step = 4", "step = 9"), [],
                                        "push.0.step: push never happens"),
    "push with step and time": (SCENARIO.replace("phase = 0.3", "phase = 0.3\ntime = 2.0"), [],
                                "push.0: give either"),
    "missing file": (None, ["--set", "seed=1", "missing.toml"], "missing.toml: no such file"),
    "TOML syntax error": (SCENARIO + "[fall\n", [], "invalid TOML"),
    "bad --set syntax": (SCENARIO, ["--set", "gait.step_time"], "--set: expected KEY=VALUE"),
    "--set unknown key": (SCENARIO, ["--set", "controller.feedbak=false"],
                          "controller.feedbak: unknown key"),
    "--set push.5 out of range": (SCENARIO, ["--set", "push.5.force=90"], "push.5: no such entry"),
    "--set bad value": (SCENARIO, ["--set", "gait.step_time=-1"], "gait.step_time"),
    "--seed negative": (SCENARIO, ["--seed", "-1"], "--seed: must be an integer >= 0"),
    "--seed not a number": (SCENARIO, ["--seed", "x"], "--seed"),
}


@pytest.mark.parametrize("case", BAD_INPUTS)
@pytest.mark.parametrize("with_out", [False, True], ids=["default-out", "--out"])
def test_bad_input_exits_2_with_one_line_and_writes_nothing(
    workdir, experiment, capsys, case, with_out
):
    text, extra, expected = BAD_INPUTS[case]
    if text is not None:
        (workdir / "scenario.toml").write_text(text)
    argv = ["run", *extra] if "missing.toml" in extra else ["run", "scenario.toml", *extra]
    if with_out:
        argv += ["--out", "out/run1"]
    code, out, err = run_main(capsys, *argv)
    assert code == 2
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert expected in err, err
    assert out == ""
    assert sorted(p.name for p in workdir.iterdir()) == ["scenario.toml"]
    assert experiment.calls == []


def test_run_writes_into_default_dir_and_prints_summary(workdir, experiment, capsys):
    code, out, err = run_main(capsys, "run", "scenario.toml")
    assert code == 0, err
    (run_dir,) = (workdir / "runs").iterdir()
    assert re.fullmatch(r"demo-\d{8}T\d{6}Z", run_dir.name)
    assert (run_dir / "summary.json").exists()
    assert read_trace(run_dir / "trace.mcap")["/fault"][0][1]["message"] == "fake run"
    assert "demo (seed 3): did not fall" in out
    assert "steps: 2, max COM error: 0.0312 m" in out
    assert "simulated 10 s in 2 s (5.0x real time; set-up " in out
    assert f"output: runs/{run_dir.name}" in out
    assert err == ""  # not a terminal: no progress line


def test_two_runs_in_the_same_second_get_two_dirs(workdir, experiment, capsys):
    assert main(["run", "scenario.toml"]) == 0
    assert main(["run", "scenario.toml"]) == 0
    assert len(list((workdir / "runs").iterdir())) == 2


def test_overrides_and_seed_reach_the_experiment(workdir, experiment, capsys):
    code, _, err = run_main(capsys, "run", "scenario.toml", "--set", "gait.step_time=0.8",
                            "--set", "push.0.direction=[0, 1]", "--seed", "11",
                            "--out", "out/a")
    assert code == 0, err
    ((scenario, out_dir),) = experiment.calls
    assert str(out_dir) == "out/a"
    assert scenario.seed == 11
    assert scenario.gait.step_time == 0.8
    assert scenario.pushes[0].direction == (0.0, 1.0)
    assert "seed = 11" in scenario.to_toml()


def test_fall_still_exits_0(workdir, experiment, capsys):
    experiment.behaviour = "fall"
    code, out, _ = run_main(capsys, "run", "scenario.toml")
    assert code == 0
    assert "FELL at 3.2 s (pelvis below 0.3 m)" in out


def test_existing_empty_out_dir_is_used(workdir, experiment, capsys):
    (workdir / "empty").mkdir()
    code, _, err = run_main(capsys, "run", "scenario.toml", "--out", "empty")
    assert code == 0, err
    assert (workdir / "empty" / "summary.json").exists()


def test_non_empty_out_dir_is_refused(workdir, experiment, capsys):
    previous = workdir / "old"
    previous.mkdir()
    (previous / "summary.json").write_text("{}")
    code, out, err = run_main(capsys, "run", "scenario.toml", "--out", "old")
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and "--out old: directory is not empty" in err
    assert (previous / "summary.json").read_text() == "{}"
    assert experiment.calls == []


def test_out_pointing_to_a_file_is_refused(workdir, experiment, capsys):
    code, _, err = run_main(capsys, "run", "scenario.toml", "--out", "scenario.toml")
    assert code == 2 and "not a directory" in err


def test_ctrl_c_exits_130_with_a_finished_trace(workdir, experiment, capsys):
    experiment.behaviour = "interrupt"
    code, out, err = run_main(capsys, "run", "scenario.toml", "--out", "out")
    assert code == 130 and out == ""
    assert "interrupted" in err and "out/trace.mcap" in err
    assert len(read_trace(workdir / "out" / "trace.mcap")["/fault"]) == 1


def test_internal_error_is_one_line_without_debug(workdir, experiment, capsys):
    experiment.behaviour = "error"
    code, out, err = run_main(capsys, "run", "scenario.toml")
    assert code == 1 and out == ""
    assert err == ("gaitregen: internal error: RuntimeError: solver exploded "
                   "(run with --debug for the traceback)\n")


def test_internal_error_shows_traceback_with_debug(workdir, experiment, capsys):
    experiment.behaviour = "error"
    code, _, err = run_main(capsys, "run", "scenario.toml", "--debug")
    assert code == 1
    assert "Traceback (most recent call last)" in err and "run_experiment" in err
    assert err.rstrip().endswith("gaitregen: internal error: RuntimeError: solver exploded")


def test_missing_experiment_module_is_an_internal_error(workdir, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "gaitregen.experiment", None)  # import raises ImportError
    code, _, err = run_main(capsys, "run", "scenario.toml")
    assert code == 1 and "internal error" in err
    assert not (workdir / "runs").exists()


def test_progress_line_on_a_terminal(workdir, experiment, capsys, monkeypatch):
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    code, out, err = run_main(capsys, "run", "scenario.toml")
    assert code == 0
    assert "\r  sim    5.00 / 10.00 s" in err and "x real time" in err
    assert err.endswith("\n") and "did not fall" in out


def test_library_warnings_reach_stderr(workdir, experiment, capsys):
    experiment.behaviour = "warn"
    code, _, err = run_main(capsys, "run", "scenario.toml")
    assert code == 0
    assert "gaitregen: WARNING: something odd" in err


def test_bench_json_is_one_object_on_stdout(workdir, capsys, monkeypatch):
    import json

    import gaitregen.bench

    calls = []

    def fake_run_bench(parts, progress=None):
        calls.append((parts, progress))
        return {"closed_loop": {"scenario": "push_stepping", "realtime_factor": 4.0}}

    monkeypatch.setattr(gaitregen.bench, "run_bench", fake_run_bench)
    code, out, err = run_main(capsys, "bench", "--json", "--only", "closed_loop")
    assert code == 0 and err == ""
    assert json.loads(out) == {"closed_loop": {"scenario": "push_stepping",
                                               "realtime_factor": 4.0}}
    assert calls == [(("closed_loop",), None)]


@pytest.mark.parametrize("argv", [[], ["fly"], ["run"], ["run", "a.toml", "--bogus"]])
def test_usage_errors_exit_2_in_one_line(workdir, capsys, argv):
    code, _, err = run_main(capsys, *argv)
    assert code == 2
    assert err.count("\n") == 1 and "error:" in err


def test_help_exits_0(capsys):
    code, out, _ = run_main(capsys, "run", "--help")
    assert code == 0 and "--set KEY=VALUE" in out


def test_bench_table_shows_every_part():
    from gaitregen.bench import format_table

    text = format_table({
        "solver": {"states": 2000, "reference": {"name": "ipopt", "median_ms": 2.5, "p99_ms": 6.0},
                   "fast": {"name": "sqp", "median_ms": 0.03, "p99_ms": 0.4},
                   "speedup_median": 85.0, "max_rel_cost_gap": 1e-12, "fast_failures": 3,
                   "reference_failures": 3},
        "physics": {"step_ms": 0.04, "scenario": "push_stepping", "probe_duration": 4.0,
                    "probes": 5},
        "regeneration": {"method": "kryczka2015", "samples": 200, "median_ms": 25.0,
                         "p99_ms": 28.0, "succeeded": 150, "built_median_ms": 26.0,
                         "plan_median_ms": 0.5, "plan_p99_ms": 1.0, "median_steps": 625.0,
                         "p99_steps": 700.0, "built_median_steps": 650.0,
                         "plan_median_steps": 12.5, "plan_p99_steps": 25.0},
        "regeneration_sole": {"method": "kryczka2015_sole", "samples": 100, "median_ms": 3.0,
                              "p99_ms": 4.0, "succeeded": 100, "built_median_ms": 3.0,
                              "plan_median_ms": 1.25, "plan_p99_ms": 2.0},
        "closed_loop": {"scenario": "push_stepping", "sim_time": 14.9, "realtime_factor": 6.7,
                        "physics_realtime_factor": 43.0, "overhead_ratio": 6.5,
                        "summary_only_overhead_ratio": 1.25, "loop": "compiled", "repeats": 3},
        "sweep": {"cells": 6, "scenario": "push_stepping", "sim_time": 14.0,
                  "cell_physics_ratio": 1.3, "physics_wall_per_cell": 0.5,
                  "sweep_wall_per_cell_1_job": 0.7, "warm_run_wall_per_cell": 0.69,
                  "overhead": 0.01, "dispatch_overhead": 0.001, "cpu_overhead": 0.01,
                  "scaling_2_jobs": 1.9, "cpus": 2, "worker_startup_1_job": 0.5}})
    for needle in ("2000 states", "median 2.500 ms", "median 0.0300 ms", "85.0x",
                   "40.0 us: the unit", "regeneration kryczka2015 (200 samples): median "
                   "25.00 ms (625 physics steps)",
                   "the 150 that built a pattern: median 26.00 ms (650 physics steps)",
                   "the method's plan: median 0.500 ms (12 physics steps)",
                   "regeneration kryczka2015_sole (100 samples): median 3.00 ms",
                   "plan: median 1.250 ms, p99 2.000 ms", "6.7x real time",
                   "overhead ratio 6.50, summary-only 1.25", "compiled ticks, median of 3",
                   "a cell in its worker 1.30x its own physics"):
        assert needle in text, needle
