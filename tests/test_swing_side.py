"""Pushes toward the swing side while walking, with ``kryczka2015_sole``: one plan made during
the push, and none after it while that plan blends in, lets the robot fall; with
``regeneration.wait_for_blend = false`` the plans that follow catch it (docs/results.md "Every
direction", results/directions/)."""

from __future__ import annotations

import pytest
from conftest import EXPERIMENTS

from gaitregen.experiment import run_experiment
from gaitregen.scenario import load_scenario

SOLE = ["controller.regeneration=true", "regeneration.method=kryczka2015_sole"]


@pytest.mark.slow
@pytest.mark.parametrize("phase", [0.4, 0.5])
def test_a_swing_side_push_is_caught_by_the_plans_after_the_first(phase):
    """push_walking, 119 N x 0.1 s on the torso toward the swing side (a COM velocity change of
    0.35 m/s) in mid-swing of step 6: the default falls, and its only plan before the touchdown
    comes during the push; without the blend wait, more plans come before the touchdown and the
    robot walks on."""
    base = ["duration=13.0", "push.0.body=torso", "push.0.direction=swing",
            f"push.0.phase={phase}", "push.0.force=119.0", *SOLE]
    summaries = {}
    for name, extra in (("default", []), ("noblend", ["regeneration.wait_for_blend=false"])):
        summaries[name] = run_experiment(load_scenario(EXPERIMENTS / "push_walking.toml",
                                                       base + extra), None)
    push = summaries["default"]["pushes"][0]
    end = push["start"] + push["duration"]
    touchdown = next(s["start"] + s["duration"] for s in summaries["default"]["steps"]
                     if s["index"] == push["step"])

    def plans_before_touchdown(summary):
        return [r["time"] for r in summary["regenerations"]
                if push["start"] <= r["time"] < touchdown and r["status"].startswith("ok")]
    default, noblend = (plans_before_touchdown(summaries[n]) for n in ("default", "noblend"))
    assert summaries["default"]["fell"] and len(default) == 1 and default[0] < end
    assert not summaries["noblend"]["fell"], summaries["noblend"]["fall_reason"]
    assert len(noblend) > 1


@pytest.mark.slow
def test_without_the_blend_wait_an_unpushed_walk_is_not_re_planned():
    scenario = load_scenario(EXPERIMENTS / "push_walking.toml",
                             ["duration=30.0", "push=[]", *SOLE,
                              "regeneration.wait_for_blend=false"])
    summary = run_experiment(scenario, None)
    assert not summary["fell"] and summary["regenerations"] == []
