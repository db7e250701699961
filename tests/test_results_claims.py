"""What the docs say in words about the shipped results, checked against the data.

The tables are generated from results/ (tests/test_results_pages.py); the sentences around them
are not. Each claim below pairs a sentence as it stands in its page with the check of the data
that makes it true: a new result that breaks a claim fails here, and so does a reworded claim
until its check is reviewed.
"""

from __future__ import annotations

import importlib.util
import json
import math
import re
import sys

import numpy as np
import pytest
from conftest import EXPERIMENTS

ROOT = EXPERIMENTS.parent
BENCHMARKS = ROOT / "benchmarks"
BASELINES = ("position_only", "kryczka2015", "dcm_timing", "dcm_timing_trigger", "ihmc_icp")


def _module(name: str):
    sys.path.insert(0, str(BENCHMARKS))
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def envelope():
    return _module("envelope_summary").summary(ROOT / "results")["scenarios"]


@pytest.fixture(scope="module")
def unpushed():
    data = json.loads((ROOT / "results" / "unpushed.json").read_text())
    return {(r["scenario"], r["variant"]): r for r in data["runs"]}


def _text(page: str) -> str:
    return re.sub(r"\s+", " ", (ROOT / page).read_text(encoding="utf-8"))


def _says(page: str, sentence: str) -> None:
    assert re.sub(r"\s+", " ", sentence) in _text(page), (
        f"{page} no longer says: {sentence!r}; update the claim and its check together")


def _direction(per: dict, variant: str, direction: str, kind: str) -> int:
    return per[variant]["by_direction"].get(direction, {}).get(kind, 0)


def test_sole_survives_the_largest_inward_push_from_phase_02_and_is_never_worse_than_off(
        envelope):
    _says("docs/results.md", "Toward the stance foot, `kryczka2015_sole` survives a push "
          "at least as large as any other method's at every phase from 0.2 on, and it falls "
          "where regeneration off survives only in off's islands: cells above a force off "
          "already fell at in the same direction and phase (one cell, walking, forward at "
          "phase 0.6: off falls from 175 N on but survives 235 and 240 N).")
    for scenario, per in envelope.items():
        sole = per["kryczka2015_sole"]["largest_stance"]
        for phase, force in sole.items():
            if float(phase) < 0.2 - 1e-9:
                continue
            others = max(per[v]["largest_stance"][phase] for v in (*BASELINES, "off") if v in per)
            assert force >= others, (scenario, phase, force, others)
        sole_worse = per["kryczka2015_sole"]["worse_than_off"]
        assert sole_worse == per["kryczka2015_sole"]["worse_than_off_in_islands"], scenario
    assert sum(per["kryczka2015_sole"]["worse_than_off"] for per in envelope.values()) == 1
    assert envelope["walking"]["kryczka2015_sole"]["by_direction"]["forward"]["worse"] == 1


def test_only_sagittal_stepping_survives_backward_pushes_off_does_not(envelope):
    _says("docs/results.md", "Backward pushes, no method but sagittal stepping survives a cell "
          "that off does not. With it (`kryczka2015_sole_step`, `regeneration.sagittal_deviation "
          "= \"step\"`; while walking, as `push_stepping` keeps its sagittal references) a step "
          "back catches backward pelvis pushes of nearly twice the force every other variant "
          "survives, and it too falls where off survives only in off's islands.")
    for scenario, per in envelope.items():
        for variant, figures in per.items():
            backward = figures["by_direction"].get("backward", {}).get("better", 0)
            if variant != "kryczka2015_sole_step":
                assert backward == 0, (scenario, variant)
        step = per["kryczka2015_sole_step"]
        assert step["worse_than_off"] == step["worse_than_off_in_islands"], scenario
    assert envelope["walking"]["kryczka2015_sole_step"]["by_direction"]["backward"]["better"] >= 20


def test_a_plan_during_the_blend_saves_swing_side_cells_and_loses_a_few_toward_the_stance_foot():
    _says("docs/results.md", "With a new plan allowed while the last one blends in "
          "(`kryczka2015_sole_noblend`, `regeneration.wait_for_blend = false`) "
          "`kryczka2015_sole` survives 42 cells the default falls in, 37 of them toward the "
          "swing side, and falls in 7 the default survives: toward the stance foot 115 N at "
          "phase 0.4 and 130 N at 0.5 in both scenarios and 140 N at 0.7 while walking, toward "
          "the swing side 165 N at phase 0.3 and forward 220 N at 0.6 while stepping.")
    import pyarrow.parquet as pq

    better, worse = [], []
    for scenario in ("stepping", "walking"):
        fell = {}
        for kind in ("stance", "other"):
            for row in pq.read_table(ROOT / "results" / f"envelope-{scenario}-{kind}"
                                     / "results.parquet").to_pylist():
                cell = (row.get("push.0.direction") or "stance", round(row["push.0.phase"], 2),
                        row["push.0.force"])
                fell[row["variant"], cell] = row["fell"]
        for (variant, cell), noblend in fell.items():
            if variant != "kryczka2015_sole_noblend":
                continue
            default = fell["kryczka2015_sole", cell]
            if default and not noblend:
                better.append((scenario, *cell))
            elif noblend and not default:
                worse.append((scenario, *cell))
    assert len(better) == 42 and sum(c[1] == "swing" for c in better) == 37
    assert sorted(worse) == sorted([
        ("stepping", "stance", 0.4, 115), ("walking", "stance", 0.4, 115),
        ("stepping", "stance", 0.5, 130), ("walking", "stance", 0.5, 130),
        ("walking", "stance", 0.7, 140), ("stepping", "swing", 0.3, 165),
        ("stepping", "forward", 0.6, 220)])


def test_the_papers_method_falls_in_a_few_cells_off_survives(envelope):
    _says("docs/results.md", "The paper's `kryczka2015` moves the survivable force by a "
          "few newtons and falls in a few cells that off survives.")
    for scenario, per in envelope.items():
        assert 0 < per["kryczka2015"]["worse_than_off"] <= 10, scenario
        change = (per["kryczka2015"]["mean_largest_stance_0.3_0.7"]
                  - per["off"]["mean_largest_stance_0.3_0.7"])
        assert 0 < change <= 15, (scenario, change)


def test_position_only_methods_split_by_direction(envelope):
    _says("docs/results.md", "`ihmc_icp`, which moves the foot into the capture region "
          "and speeds the swing up, survives swing-side pushes that off does not and falls in "
          "none of them where off survives, but toward the stance foot it falls in more cells "
          "where off survives than it saves, and so does `position_only`")
    _says("docs/methods/ihmc_icp.md", "It survives swing-side pushes that regeneration off does "
          "not and falls in none of them where off survives;")
    for scenario, per in envelope.items():
        assert _direction(per, "ihmc_icp", "swing", "better") > 0, scenario
        assert _direction(per, "ihmc_icp", "swing", "worse") == 0, scenario
        for variant in ("ihmc_icp", "position_only"):
            assert (_direction(per, variant, "stance", "worse")
                    > _direction(per, variant, "stance", "better")), (scenario, variant)


def test_ihmc_never_adjusts_an_unpushed_step(unpushed):
    _says("docs/methods/ihmc_icp.md", "With no push the capture point stays in the CoP area and "
          "the method never adjusts a step.")
    for scenario in ("push_stepping", "push_walking"):
        run = unpushed[(scenario, "ihmc_icp")]
        assert not run["fell"] and run["regenerations"] == 0, scenario


def test_dcm_timing_falls_unpushed_when_re_solved_every_period(envelope, unpushed):
    _says("docs/results.md", "`dcm_timing`, re-solved every 10 ms as its authors run it, "
          "falls with no push at all on COMAN's 1 s steps")
    _says("docs/methods/dcm_timing.md", "moves the planned end of the step by tenths of a second "
          "from one solve to the next, and the robot falls with no push at all:")
    _says("docs/methods/dcm_timing.md", "the envelope has it as `dcm_timing_trigger`, which "
          "survives with no push.")
    for scenario in ("push_stepping", "push_walking"):
        run = unpushed[(scenario, "dcm_timing")]
        assert run["fell"] and run["largest_step_end_jump"] >= 0.1, scenario
        assert not unpushed[(scenario, "dcm_timing_trigger")]["fell"], scenario
    for scenario, per in envelope.items():
        assert per["dcm_timing"]["fell"] == per["dcm_timing"]["cells"], scenario


def test_dcm_timing_under_the_trigger_saves_and_loses_cells_on_both_sides(envelope):
    _says("docs/results.md", "under the paper's trigger (`dcm_timing_trigger`) it saves "
          "cells toward both sides and falls in others where off survives.")
    for scenario, per in envelope.items():
        for direction in ("stance", "swing"):
            assert _direction(per, "dcm_timing_trigger", direction, "better") > 0
        assert per["dcm_timing_trigger"]["worse_than_off"] > 0, scenario


def test_forward_pushes_the_sole_variants_differ_from_off_only_beyond_its_first_fall():
    _says("docs/results.md", "Forward pushes, every cell either `kryczka2015_sole` variant wins "
          "or loses against off lies above a force off already fell at; the paper's method and "
          "every baseline also lose a forward push well inside off's range (100 N while "
          "walking, at phase 0.3).")
    import pyarrow.parquet as pq

    for scenario in ("stepping", "walking"):
        rows = [r for r in pq.read_table(ROOT / "results" / f"envelope-{scenario}-other"
                                         / "results.parquet").to_pylist()
                if r["push.0.direction"] == "forward"]
        off = {(r["push.0.phase"], r["push.0.force"]): r["fell"] for r in rows
               if r["variant"] == "off"}
        first_fall = {}
        for (phase, force), fell in off.items():
            if fell:
                first_fall[phase] = min(first_fall.get(phase, force), force)
        for r in rows:
            key = (r["push.0.phase"], r["push.0.force"])
            if r["variant"].startswith("kryczka2015_sole") and r["fell"] != off[key]:
                assert r["push.0.force"] > first_fall[r["push.0.phase"]], (scenario, r)
            if scenario == "walking" and key == (0.3, 100.0) and r["variant"] in (
                    *BASELINES, "kryczka2015"):
                assert r["fell"] and not off[key], r["variant"]


def test_no_planned_step_is_narrower_than_the_width_limit(envelope, unpushed):
    from gaitregen.scenario import RegenerationConfig

    _says("docs/results.md", "No regeneration in any cell planned two consecutive "
          "footsteps closer than the 0.12 m width limit.")
    limit = RegenerationConfig().min_step_width
    assert limit == pytest.approx(0.12)
    widths = [v["narrowest_step"] for per in envelope.values() for v in per.values()]
    widths += [r["narrowest_step"] for r in unpushed.values()]
    widths = [w for w in widths if w is not None]
    assert widths, "no regeneration recorded its planned footsteps"
    assert min(widths) >= limit - 1e-9, min(widths)


def _survived(name: str, variant: str) -> int:
    import pyarrow.parquet as pq

    rows = pq.read_table(ROOT / "results" / name / "results.parquet").to_pylist()
    return sum(1 for r in rows if r["variant"] == variant and not r["fell"])


def test_what_the_noise_costs_each_drive():
    _says("docs/results.md", "with the paper's regeneration the push scenarios survive in "
          "3 and 5 of 10 seeds against 5 and 8 (the always-feasible method 4 and 6 against 7 "
          "and 7).")
    _says("docs/results.md", "with it off the rates rise to 6 and 6 of 10, and with every "
          "magnitude a tenth of its default to 8 and 10 of 10.")
    figures = [(f"realism-{s}", "on") for s in ("push_stepping", "push_walking")]
    figures += [(f"servo-realism-{s}", "on") for s in ("push_stepping", "push_walking")]
    figures += [(f"realism-{s}-sole", "sole") for s in ("push_stepping", "push_walking")]
    figures += [(f"servo-realism-{s}", "sole") for s in ("push_stepping", "push_walking")]
    figures += [(f"realism-{s}-swing", "swing_off") for s in ("push_stepping", "push_walking")]
    figures += [(f"realism-{s}-tenth", "") for s in ("push_stepping", "push_walking")]
    assert [_survived(*f) for f in figures] == [3, 5, 5, 8, 4, 6, 7, 7, 6, 6, 8, 10]


@pytest.fixture(scope="module")
def estimators():
    data = json.loads((ROOT / "results" / "estimators.json").read_text())
    return data["runs"]


def _rate(runs, **match) -> tuple[int, int]:
    mine = [r for r in runs if all(r[k] == v for k, v in match.items())]
    return sum(not r["fell"] for r in mine), len(mine)


def test_the_kalman_velocity_error_is_about_two_thirds_of_the_papers(estimators):
    _says("docs/estimators.md", "on the runs both estimators survive, its error is about 0.66 "
          "of the paper's average's, with the noise on and off.")
    pages = _module("results_pages")
    for noise in (True, False):
        assert 0.6 <= pages.estimator_error_ratio(noise) <= 0.72


def test_the_kalman_filter_keeps_the_robot_up_in_more_seeds(estimators):
    _says("docs/estimators.md", "`push_stepping` 15 and 10 of 20 against 5 and 8, "
          "`push_walking` 18 and 15 against 9 and 13; `com_feedback` 20 of 20.")
    _says("docs/results.md", "raises the rates to 15 and 10 of 20 in `push_stepping` and "
          "18 and 15 in `push_walking`")
    said = {("push_stepping", "kryczka2015"): (15, 5), ("push_stepping", "kryczka2015_sole"): (10, 8),
            ("push_walking", "kryczka2015"): (18, 9), ("push_walking", "kryczka2015_sole"): (15, 13),
            ("com_feedback", "off"): (20, None)}
    for (name, method), (kalman, paper) in said.items():
        assert _rate(estimators, part="noise", experiment=name, method=method,
                     estimator="kalman") == (kalman, 20)
        if paper is not None:
            assert _rate(estimators, part="noise", experiment=name, method=method,
                         estimator="kryczka2015") == (paper, 20)


def test_without_the_tilt_measurement_the_filters_rates_are_the_papers(estimators):
    _says("docs/estimators.md", "without that measurement the filter's rates are the paper's "
          "estimator's, within five seeds of 20.")
    for name in ("com_feedback", "push_stepping", "push_walking"):
        for method in (("off",) if name == "com_feedback" else ("kryczka2015", "kryczka2015_sole")):
            paper = _rate(estimators, part="noise", experiment=name, method=method,
                          estimator="kryczka2015")
            plain = _rate(estimators, part="no_tilt", experiment=name, method=method)
            assert abs(paper[0] - plain[0]) <= 5, (name, method, paper, plain)


def test_the_true_com_with_the_imus_drift_and_without(estimators):
    _says("docs/estimators.md", "with the simulator's true COM in place of any estimate but the "
          "IMU's orientation as measured, `push_stepping` survives only 5 of 10 seeds with "
          "`kryczka2015`, and 10 of 10 with the IMU's drift off as well.")
    _says("docs/results.md", "in place of any estimate `push_stepping` survives 5 of 10 "
          "seeds, with the IMU's drift off as well 10 of 10")
    assert _rate(estimators, part="oracle", experiment="push_stepping",
                 method="kryczka2015") == (5, 10)
    assert _rate(estimators, part="oracle_drift_off") == (10, 10)


def test_without_noise_both_estimators_give_the_papers_outcomes(estimators):
    _says("docs/estimators.md", "Without noise both estimators give the paper's outcomes with the "
          "regeneration on, in every experiment and with either method; the 80 N pushes of "
          "`push_stepping` sit at the edge of what it survives (80 N with `kryczka2015`, 82 N "
          "with `kryczka2015_sole`, the same with either estimator).")
    clean = [r for r in estimators if r["part"] == "clean"]
    on = [r for r in clean if "controller.regeneration=true" in r["overrides"]
          or "controller.feedback=true" in r["overrides"] and r["experiment"] == "com_feedback"]
    assert len(on) == 10 and not any(r["fell"] for r in on)
    margin = [r for r in estimators if r["part"] == "margin"]
    for method, edge in (("kryczka2015", 80.0), ("kryczka2015_sole", 82.0)):
        for estimator in ("kryczka2015", "kalman"):
            kept = sorted(r["force"] for r in margin if r["method"] == method
                          and r["estimator"] == estimator and not r["fell"])
            assert kept[-1] == edge and kept == [f for f in sorted(
                {r["force"] for r in margin}) if f <= edge], (method, estimator, kept)


def test_a_plan_while_the_last_blends_in_catches_swing_side_pushes_and_loses_none():
    # docs/results.md "Every direction": kryczka2015_sole with wait_for_blend = false against
    # its default, cell by cell (results/directions/)
    import pyarrow.parquet as pq

    rows = pq.read_table(ROOT / "results" / "directions" / "results.parquet").to_pylist()
    fell = {(r["variant"], r["push.0.direction"], r["push.0.phase"], r["push.0.force"]): r["fell"]
            for r in rows}
    cells = [key[1:] for key in fell if key[0] == "kryczka2015_sole"]
    changed = [c for c in cells
               if fell[("kryczka2015_sole_noblend", *c)] != fell[("kryczka2015_sole", *c)]]
    assert not [c for c in changed if fell[("kryczka2015_sole_noblend", *c)]]   # none worse
    assert [c for c in changed if c[0] != "swing"] == [("forward", 0.5, 153.0)]
    largest = {}
    for r in rows:
        if r["variant"] == "kryczka2015_sole_noblend" and r["push.0.direction"] == "swing" \
                and not r["fell"]:
            phase = r["push.0.phase"]
            largest[phase] = max(largest.get(phase, 0.0), r["delta_v"])
    assert [round(largest[p], 2) for p in sorted(largest)] == [0.45, 0.5, 0.45, 0.3]
    _says("docs/results.md", "toward the swing side it survives 0.45–0.50 m/s at phases "
          "0.3–0.5; it falls in no cell the default survives, and elsewhere survives one push "
          "more (forward, 0.45 m/s at phase 0.5)")


def test_the_kalman_estimate_moves_forward_pushes_both_ways():
    # docs/results.md "Every direction": sagittal stepping on the Kalman estimator against the
    # paper's, cell by cell and by the pushes survived without a smaller one falling
    import pyarrow.parquet as pq

    rows = pq.read_table(ROOT / "results" / "directions" / "results.parquet").to_pylist()
    fell = {(r["variant"], r["push.0.direction"], r["push.0.phase"], r["push.0.force"]): r["fell"]
            for r in rows}
    delta_v = {r["push.0.force"]: r["delta_v"] for r in rows}
    kalman, paper = "kryczka2015_sole_step_kalman", "kryczka2015_sole_step"
    cells = [key[1:] for key in fell if key[0] == kalman]
    better = [c for c in cells if not fell[(kalman, *c)] and fell[(paper, *c)]]
    worse = [c for c in cells if fell[(kalman, *c)] and not fell[(paper, *c)]]
    assert (len(better), len(worse)) == (11, 9)

    def unbroken(variant, phase):
        # [m/s] the largest forward push below which every push was survived
        survived = 0.0
        for force in sorted(delta_v):
            if fell[(variant, "forward", phase, force)]:
                break
            survived = delta_v[force]
        return round(survived, 2)
    assert [unbroken(kalman, p) for p in (0.3, 0.4, 0.5, 0.6)] == [0.25, 0.2, 0.35, 0.35]
    assert [unbroken(paper, p) for p in (0.3, 0.4, 0.5, 0.6)] == [0.35, 0.35, 0.3, 0.3]
    for phase in (0.5, 0.6):   # the 0.65 m/s entries: one cell above pushes that fell
        forces = sorted(delta_v)
        survived = "".join("x" if fell[(kalman, "forward", phase, f)] else "." for f in forces)
        assert survived.rstrip("x").endswith("x.")   # the largest survived lies above a fall
        first_fall = survived.index("x")
        assert survived[first_fall:].count(".") == 1
        largest = max(delta_v[f] for f in forces if not fell[(kalman, "forward", phase, f)])
        assert round(largest, 2) == 0.65
    _says("docs/results.md", "sagittal stepping survives every forward push up to 0.35 m/s at "
          "phases 0.5 and 0.6 (0.30 on the paper's estimator) but only up to 0.20–0.25 m/s at "
          "0.3 and 0.4 (0.35); its 0.65 m/s entries are single cells above pushes that fell. "
          "Over the four directions it survives 11 pushes the paper's estimator falls from "
          "and falls in 9 that one survives.")


def _forward_push(force: float, *extra: str):
    """The summary and (traced) trace of push_walking with a forward torso push of ``force`` [N]
    at phase 0.6 of step 6, kryczka2015_sole with sagittal stepping (benchmarks/directions.sh's
    cell), or the summary alone when ``extra`` asks for another estimator."""
    import tempfile
    from pathlib import Path

    from gaitregen.experiment import run_experiment
    from gaitregen.scenario import load_scenario
    from gaitregen.trace.data import TraceData

    scenario = load_scenario(EXPERIMENTS / "push_walking.toml", [
        "duration=13", 'push.0.body="torso"', 'push.0.direction="forward"', "push.0.phase=0.6",
        f"push.0.force={force}", "controller.regeneration=true",
        'regeneration.method="kryczka2015_sole"', 'regeneration.sagittal_deviation="step"',
        *extra])
    if extra:
        return run_experiment(scenario, None), None
    with tempfile.TemporaryDirectory() as out:
        summary = run_experiment(scenario, Path(out))
        return summary, TraceData.load(Path(out) / "trace.mcap")


@pytest.mark.slow
def test_a_late_forward_push_is_planned_at_the_touchdown_on_a_misleading_estimate():
    summary, trace = _forward_push(119.0)
    assert summary["fell"]
    push_end = summary["pushes"][0]["start"] + summary["pushes"][0]["duration"]
    plans = [r for r in summary["regenerations"] if r["time"] > push_end]
    first, second = plans[0], plans[1]
    assert first["time"] - push_end > 0.25
    touchdowns = [s.time for s in trace.steps]
    assert min(abs(first["time"] - t) for t in touchdowns) <= 0.01   # at the touchdown
    true_velocity = trace.series("/com/true", "velocity").at(first["time"])[0]
    assert first["state"]["xd0"] >= 0.45 and abs(true_velocity) < 0.05
    assert first["step_length"] == pytest.approx(0.18, abs=0.005)   # the longest step
    assert second["state"]["xd0"] <= -0.5
    # the foot the robot stood on until that touchdown (the last to land before it), heel up:
    # pitched toe down about its y axis by more than 5 degrees 0.02 s before the plan
    stance = [s for s in trace.steps if s.time < first["time"] - 0.05][-1].foot
    poses = trace.poses()["LFoot" if stance == "left" else "RFoot"]
    i = int(np.searchsorted(poses.time, first["time"] - 0.02))
    x, y, z, w = poses.quaternion[i]   # /tf: x y z w
    assert math.degrees(math.asin(2.0 * (w * y - z * x))) > 5.0
    _says("docs/results.md", "the first plan comes at the touchdown, more than 0.25 s after the "
          "push: the paper's estimator then says 0.45 m/s or more forward while the true COM has "
          "nearly stopped, the robot having pitched over its stance foot (its heel up")


@pytest.mark.slow
def test_the_true_com_survives_that_forward_push_to_0_45_m_s():
    sys.path.insert(0, str(BENCHMARKS))
    oracle = ['estimator.method="oracle_estimator:Oracle"']
    assert not _forward_push(119.0, *oracle)[0]["fell"]
    assert not _forward_push(153.0, *oracle)[0]["fell"]
    assert _forward_push(170.0, *oracle)[0]["fell"]
    _says("docs/results.md", "With the true COM in place of the estimate "
          "(`benchmarks/oracle_estimator.py`) that push and one of 0.45 m/s are survived and one "
          "of 0.50 m/s is not")
