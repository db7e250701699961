"""Determinism with regeneration and a push: the same scenario and seed give a
byte-identical trace and summary.json, wall-clock values aside, and a summary-only run (no
trace, nothing written) the same summary.

push_stepping cut to 7 s with its push in step 3 (so it is not the last step, where the plan is
frozen): regenerations that fail and ones that succeed and switch the pattern, ~1.5 s per run.
The run without regeneration is tests/test_experiments.py::test_same_scenario_same_trace.
"""

from __future__ import annotations

import dataclasses
import json
import re

import pytest

from gaitregen.experiment import WALL_CLOCK_SUMMARY_KEYS, _StateRecorder, run_experiment
from gaitregen.regeneration import WALL_CLOCK_FIELDS
from gaitregen.scenario import load_scenario
from gaitregen.trace import read_trace
from conftest import EXPERIMENTS

# the machine-dependent values of summary.json (json.dumps(indent=2) layout): numbers, and the
# wall_clock_faults list, empty or not
_MASKS = [re.compile(rf'("{key}": )-?[0-9.eE+-]+')
          for key in ("wall_time", *WALL_CLOCK_FIELDS)]
_MASKS.append(re.compile(r'("wall_clock_faults": )\[(\]|.*?\n  \])', re.DOTALL))


def _masked(text: str) -> str:
    for mask in _MASKS:
        text = mask.sub(r"\1<wall clock>", text)
    return text


def test_masks_cover_the_wall_clock_keys():
    assert set(WALL_CLOCK_SUMMARY_KEYS) == {"wall_time", "wall_clock_faults"}
    text = ('{\n  "wall_time": 1.25,\n  "regenerations": [\n    {\n      "solve_time_ms": 0.1,\n'
            '      "total_time_ms": 12.5,\n      "cost": 3.0\n    }\n  ],\n'
            '  "wall_clock_faults": [\n    {\n      "time": 4.0\n    }\n  ],\n  "fell": false\n}')
    assert _masked(text) == (
        '{\n  "wall_time": <wall clock>,\n  "regenerations": [\n    {\n'
        '      "solve_time_ms": <wall clock>,\n      "total_time_ms": <wall clock>,\n'
        '      "cost": 3.0\n    }\n  ],\n  "wall_clock_faults": <wall clock>,\n  "fell": false\n}')


@pytest.mark.slow
def test_same_pushed_scenario_with_regeneration_same_trace_and_summary(tmp_path):
    scenario = load_scenario(EXPERIMENTS / "push_stepping.toml", ["push.0.step=3"])
    scenario = dataclasses.replace(scenario, duration=7.0, pushes=scenario.pushes[:1])
    a, b = tmp_path / "a", tmp_path / "b"
    summary = run_experiment(scenario, a)
    run_experiment(scenario, b)

    statuses = [r["status"] for r in summary["regenerations"]]
    assert any(s.startswith("ok") for s in statuses), statuses        # patterns switched
    assert any(not s.startswith("ok") for s in statuses), statuses    # and some were kept
    text_a, text_b = ((d / "summary.json").read_text() for d in (a, b))
    assert _masked(text_a) == _masked(text_b)
    assert (a / "trace.mcap").read_bytes() == (b / "trace.mcap").read_bytes()
    # the trace holds no wall-clock value: the regenerations' timings are unset there
    regenerations = read_trace(a / "trace.mcap")["/regeneration"]
    assert len(regenerations) == len(statuses)
    assert all(m[key] is None for _, m in regenerations for key in WALL_CLOCK_FIELDS)
    assert all(r[key] is not None for r in summary["regenerations"] for key in WALL_CLOCK_FIELDS)

    # a summary-only run (a sweep's cell) writes nothing and returns the traced run's summary
    before = sorted(tmp_path.rglob("*"))
    only = run_experiment(scenario, None)
    assert sorted(tmp_path.rglob("*")) == before
    assert _masked(json.dumps(only, indent=2, allow_nan=False) + "\n") == _masked(text_a)


@pytest.mark.slow
def test_summary_only_run_with_the_noise_on_and_a_fall_same_summary(tmp_path):
    # the noise's draws, the /sensors topic the traced run writes, and a fall (no regeneration,
    # the second stepping push): none of it may depend on whether a trace is written
    scenario = load_scenario(EXPERIMENTS / "push_stepping.toml",
                             ["sensors.noise=true", "controller.regeneration=false"])
    traced = run_experiment(scenario, tmp_path / "traced")
    only = run_experiment(scenario, None)
    assert traced["fell"] and traced["estimate_error"]["samples"] > 0
    assert _masked(json.dumps(only, indent=2)) == _masked(json.dumps(traced, indent=2))
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["summary.json", "trace.mcap", "traced"]


@pytest.mark.slow
@pytest.mark.parametrize(("method", "push", "skips"), [
    ("kryczka2015", "{step=6, phase=0.6, force=110.0, duration=0.1, direction=\"stance\"}", True),
    ("kryczka2015_sole", "{step=6, phase=0.3, force=60.0, duration=0.1, direction=\"stance\"}",
     True),
    ("position_only", "{step=6, phase=0.5, force=90.0, duration=0.1, direction=\"swing\"}",
     True),   # it falls
    # re-planned every reference period of a swing: every reference tick is the Python loop's
    ("ihmc_icp", "{step=6, phase=0.4, force=60.0, duration=0.1, direction=\"forward\"}", False),
])
def test_summary_only_runs_skip_quiet_reference_ticks_and_give_the_same_summary(
        tmp_path, monkeypatch, method, push, skips):
    # without a trace the C ticks run through the reference ticks at which nothing would act
    # (no fall, COM errors below the trigger's threshold, no plan horizon ahead): far fewer
    # returns to Python, the same summary (regenerations, steps, falls, estimate errors)
    from gaitregen import compiled

    calls = []
    advance = compiled.CompiledTicks.advance

    def counted(self, count, next_push):
        calls.append(count)
        return advance(self, count, next_push)
    monkeypatch.setattr(compiled.CompiledTicks, "advance", counted)
    scenario = load_scenario(EXPERIMENTS / "push_walking.toml", [
        f'regeneration.method="{method}"', f"push=[{push}]", "duration=16"])
    traced = run_experiment(scenario, tmp_path / "traced")
    calls.clear()
    only = run_experiment(scenario, None)
    assert only["loop"] == "compiled"
    assert _masked(json.dumps(only, indent=2)) == _masked(json.dumps(traced, indent=2))
    reference_ticks = round(scenario.duration / 0.01)
    if skips:
        assert len(calls) < reference_ticks / 3, (len(calls), reference_ticks)
    else:
        assert len(calls) >= reference_ticks


@pytest.mark.slow
def test_traced_runs_skip_the_checks_the_c_ticks_rule_out_and_write_the_same_trace(
        tmp_path, monkeypatch):
    # the C ticks flag each reference tick with a fall candidate or a trigger measure at its
    # threshold; where neither, the fall detector and the trigger are not asked: the trace and
    # summary are those of a run that asks them at every reference tick (flags ignored)
    from gaitregen import compiled
    from gaitregen.contacts import FallDetector
    from gaitregen.regeneration import Regenerator

    scenario = load_scenario(EXPERIMENTS / "push_walking.toml", [
        "push=[{step=6, phase=0.6, force=110.0, duration=0.1, direction=\"stance\"}]",
        "duration=14"])
    counts = {"check": 0, "due": 0}
    check, due = FallDetector.check, Regenerator.due

    def counted_check(self, d):
        counts["check"] += 1
        return check(self, d)

    def counted_due(self, *args, **kwargs):
        counts["due"] += 1
        return due(self, *args, **kwargs)
    monkeypatch.setattr(FallDetector, "check", counted_check)
    monkeypatch.setattr(Regenerator, "due", counted_due)
    flagged = run_experiment(scenario, tmp_path / "flagged")
    asked = dict(counts)
    counts.update(check=0, due=0)
    monkeypatch.setattr(compiled.CompiledTicks, "reference_flags", property(lambda self: None))
    # and every reference tick seen here (no capture: each frame written as its tick is seen)
    monkeypatch.setattr(_StateRecorder, "capture", lambda self, ticks: False)
    every = run_experiment(scenario, tmp_path / "every")
    assert ((tmp_path / "flagged" / "trace.mcap").read_bytes()
            == (tmp_path / "every" / "trace.mcap").read_bytes())
    assert _masked(json.dumps(flagged, indent=2)) == _masked(json.dumps(every, indent=2))
    assert flagged["regenerations"]
    assert asked["check"] < counts["check"] / 10 and asked["due"] < counts["due"] / 3, (
        asked, counts)


@pytest.mark.parametrize("settings", [
    [],                                                    # pushes, regenerations, faults
    ["sensors.noise=true", "controller.regeneration=false"],   # /sensors; a fall
    ["robot.actuator=\"servo\"", "controller.feedback=false"],  # the servo's motor position
], ids=["pushed", "noise", "servo-no-feedback"])
def test_captured_frames_are_the_frames_written_tick_by_tick(tmp_path, monkeypatch, settings):
    # the C ticks gather each reference tick's state into rows the recorder writes in batches
    # (_StateRecorder.capture); the same file as writing each frame when its tick is seen
    scenario = load_scenario(EXPERIMENTS / "push_stepping.toml", ["push.0.step=3", *settings])
    scenario = dataclasses.replace(scenario, duration=7.0, pushes=scenario.pushes[:1])
    captured = run_experiment(scenario, tmp_path / "captured")
    with monkeypatch.context() as patch:
        patch.setattr(_StateRecorder, "capture", lambda self, ticks: False)
        each = run_experiment(scenario, tmp_path / "each")
    assert captured["loop"] == "compiled"
    assert ((tmp_path / "captured" / "trace.mcap").read_bytes()
            == (tmp_path / "each" / "trace.mcap").read_bytes())
    assert _masked(json.dumps(captured, indent=2)) == _masked(json.dumps(each, indent=2))
    frames = [t for t, _ in read_trace(tmp_path / "captured" / "trace.mcap")["/com/true"]]
    assert len(frames) == round(captured["sim_time"] / 0.01)


@pytest.mark.parametrize("at", range(1, 13))
def test_an_interrupt_while_frames_are_written_loses_none_and_repeats_none(tmp_path,
                                                                           monkeypatch, at):
    # SIGINT while the batches are written: its KeyboardInterrupt comes where the writer
    # holds the signals back (here: the at-th time, before a compiled call's staging is added
    # or a chunk closed); the frames of the batch not yet in the file are written when the
    # trace closes, once each
    import gaitregen.trace.writer as writer

    calls = []

    def interrupted():
        calls.append(1)
        if len(calls) == at:
            raise KeyboardInterrupt
    monkeypatch.setattr(writer, "_run_pending_handlers", interrupted)
    scenario = load_scenario(EXPERIMENTS / "com_feedback.toml", ["duration=5"])
    with pytest.raises(KeyboardInterrupt):
        run_experiment(scenario, tmp_path / "run")
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    frames = [t for t, _ in read_trace(tmp_path / "run" / "trace.mcap")["/com/true"]]
    assert frames == pytest.approx([0.01 * i for i in range(len(frames))])
    assert summary["sim_time"] - 0.012 <= frames[-1] <= summary["sim_time"]
    assert len(calls) > at   # the close wrote the rest
