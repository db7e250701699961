"""Three defects the regenerator had (sagittal part off, the late-step freeze, the sagittal
start state) and the always-feasible, sole-aware method ``kryczka2015_sole``."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from gaitregen.experiment import build_planner, build_regenerator
from gaitregen.lip import GRAVITY
from gaitregen.model import Robot
from gaitregen.optimizer import OptimizerSettings, StepOptimizer
from gaitregen.regeneration import frozen_reason, present_step
from gaitregen.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]


def _planner(name, overrides=()):
    scenario = load_scenario(ROOT / "experiments" / f"{name}.toml", list(overrides))
    pattern, multibody, preview = build_planner(Robot.load(), scenario)
    return scenario, pattern, multibody, preview


@pytest.fixture(scope="module")
def walking():
    # 0.04 m steps; the defects' tests are of the sagittal part off (push_walking has it on)
    return _planner("push_walking", ["regeneration.sagittal=false"])


@pytest.fixture(scope="module")
def stepping():
    return _planner("push_stepping")    # stepping in place, regeneration.sagittal = false


def _own_state(pattern, t):
    s = pattern.sample(t)
    return np.array(s.com_in_world), np.array(s.com_velocity_in_world)


def _side(pattern, t):
    return 1 if present_step(pattern, t).footstep.stance_foot == "left" else -1


# ---- defect 1: no phantom sagittal terms with the sagittal part off -----------------------------

@pytest.mark.parametrize("t1", [0.6, 1.0, 1.5])
def test_sagittal_off_leaves_no_sagittal_cost(walking, t1):
    """With ``sagittal = false`` cost terms 3 and 6 (x_SL and 2xd, eq. 6) must vanish at the
    reference step length for every T1: the 0.04 m step of push_walking with a zeroed sagittal
    state made them a fictitious LIP that penalises T1 != 1 s."""
    scenario, pattern, multibody, preview = walking
    assert not scenario.regeneration.sagittal
    regenerator = build_regenerator(scenario, pattern, multibody, preview)
    t = 7.0   # step 6, left stance
    position, velocity = _own_state(pattern, t)
    velocity[1] -= _side(pattern, t) * 0.1   # outward push
    state = regenerator.problem_state(t, pattern, position, velocity)
    report = regenerator.optimizer.evaluate(state, (0.45, t1, 1.0, state.step_length_ref))
    w = scenario.regeneration.weights
    sagittal = w[2] * (report["step_length"] - state.step_length_ref) ** 2 + w[5] * (
        report["xd2"] - state.xd2_ref) ** 2
    assert sagittal == pytest.approx(0.0, abs=1e-12), (state, report)


def test_sagittal_off_optimum_is_the_lateral_problems(walking):
    """The optimum with the sagittal part off equals that of the problem without terms 3 and 6."""
    scenario, pattern, multibody, preview = walking
    regenerator = build_regenerator(scenario, pattern, multibody, preview)
    t = 7.0
    position, velocity = _own_state(pattern, t)
    velocity[1] -= _side(pattern, t) * 0.1
    state = regenerator.problem_state(t, pattern, position, velocity)
    w = list(scenario.regeneration.weights)
    w[2] = w[5] = 0.0
    lateral = StepOptimizer(dataclasses.replace(
        OptimizerSettings.from_config(scenario.regeneration), weights=tuple(w)), compile=False)
    ours = regenerator.optimizer.solve(state, solver="ipopt")
    theirs = lateral.solve(state, solver="ipopt")
    assert ours.success and theirs.success
    assert ours.T == pytest.approx(theirs.T, abs=1e-4), (ours.T, theirs.T)


# ---- defect 2: lengthening stays possible late in the step --------------------------------------

def test_late_in_the_step_regeneration_may_lengthen(stepping):
    """eq. (4) bounds T0 from below only: with 0.25 s left (< the 0.3 s bound) a push toward
    the stance foot is still answered, by keeping or lengthening the step, never shortening it;
    the touchdown freeze still holds."""
    scenario, pattern, multibody, preview = stepping
    present = present_step(pattern, 5.0)      # step 4, left stance
    t = round(present.exchange_end - 0.25, 6)
    remaining = present.exchange_end - t
    assert remaining < scenario.regeneration.lower_bounds[0]
    assert frozen_reason(pattern, t, scenario.regeneration.freeze_time) is None
    position, velocity = _own_state(pattern, t)
    velocity[1] += _side(pattern, t) * 0.03   # toward the stance foot
    # kryczka2015's own late policy is "freeze" (regeneration.late_regeneration): no plan here
    paper = build_regenerator(scenario, pattern, multibody, preview)
    assert paper.late_policy == "freeze"
    assert paper.regenerate(t, pattern, position, velocity) is None
    assert frozen_reason(pattern, t, scenario.regeneration.freeze_time,
                         scenario.regeneration.lower_bounds[0]) is not None
    for late in ("lengthen", "method"):   # "method": kryczka2015_sole's own, "lengthen"
        rc = dataclasses.replace(scenario.regeneration, late_regeneration=late,
                                 method="kryczka2015" if late == "lengthen" else
                                 "kryczka2015_sole")
        regenerator = build_regenerator(dataclasses.replace(scenario, regeneration=rc), pattern,
                                        multibody, preview)
        assert regenerator.late_policy == "lengthen"
    regenerator = build_regenerator(dataclasses.replace(scenario, regeneration=dataclasses.replace(
        scenario.regeneration, late_regeneration="lengthen")), pattern, multibody, preview)
    outcome = regenerator.regenerate(t, pattern, position, velocity)
    assert outcome is not None and outcome.pattern is not None, outcome and outcome.record
    assert outcome.record["T"][0] >= remaining - 1e-6, outcome.record
    late = present.footstep.touchdown_time - 0.5 * scenario.regeneration.freeze_time
    assert frozen_reason(pattern, late, scenario.regeneration.freeze_time) == "touchdown freeze"


# ---- defect 3: the sagittal COM state is the pattern's own with the sagittal part off ----------

def test_sagittal_off_keeps_the_patterns_sagittal_com(stepping):
    scenario, pattern, multibody, preview = stepping
    regenerator = build_regenerator(scenario, pattern, multibody, preview)
    t = 5.0
    own_position, own_velocity = _own_state(pattern, t)
    position, velocity = own_position.copy(), own_velocity.copy()
    position[0] += 0.013      # the compliant robot's ordinary sagittal tracking error [m]
    velocity[0] += 0.05
    velocity[1] += _side(pattern, t) * 0.05
    outcome = regenerator.regenerate(t, pattern, position, velocity)
    assert outcome.pattern is not None, outcome.record
    start = outcome.pattern.sample(t)
    assert start.com_in_world[0] == pytest.approx(own_position[0], abs=1e-9)
    assert start.com_velocity_in_world[0] == pytest.approx(own_velocity[0], abs=1e-6)
    assert start.com_in_world[1] == pytest.approx(position[1], abs=1e-9)   # lateral: estimate


# ---- kryczka2015_sole ----------------------------------------------------------------------------

def _sole_regenerator(planner, **settings):
    scenario, pattern, multibody, preview = planner
    variant = dataclasses.replace(scenario, regeneration=dataclasses.replace(
        scenario.regeneration, method="kryczka2015_sole", **settings))
    return variant, build_regenerator(variant, pattern, multibody, preview)


def _problem(regenerator, pattern, t, dv):
    position, velocity = _own_state(pattern, t)
    velocity[1] += dv
    present = present_step(pattern, t)
    state, stance, offset = regenerator._state(t, pattern, present, position, velocity)
    context = regenerator._context(t, pattern, present, stance, offset, position, velocity,
                                   None)
    return state, context


def _lip_end(state, context, plan):
    """Independent LIP propagation (eqs. 8, 9 about ankle + p, then the two footsteps): the world
    COM position and velocity at the first and third exchange."""
    k = math.sqrt(state.com_height / GRAVITY)
    pivot = float(context.stance_in_world[1]) + plan.cop_offset[1]
    y, yd = state.stance_y + state.y0 - pivot, state.yd0
    feet = plan.lip_footsteps_y
    worlds = []
    for T, base, nxt in ((plan.T[0], pivot, feet[0]), (plan.T[1], feet[0], feet[1]),
                         (plan.T[2], feet[1], None)):
        y, yd = y * math.cosh(T / k) + yd * k * math.sinh(T / k), (
            y * math.sinh(T / k) / k + yd * math.cosh(T / k))
        worlds.append((base + y, yd))
        if nxt is not None:
            y = base + y - nxt
    return worlds[0], worlds[2]


def test_sole_on_a_feasible_state_is_the_papers_optimum(stepping):
    """On a state the paper's problem solves, the method's plan (the relaxed problem) is the
    paper's optimum to its grid's resolution: p ~ 0, eq. (7)'s footsteps; with
    ``regeneration.paper_first`` (the earlier rule, kept to compare) it is the paper's exactly."""
    _, regenerator = _sole_regenerator(stepping)
    pattern = stepping[1]
    state, context = _problem(regenerator, pattern, 5.0, _side(pattern, 5.0) * 0.05)
    paper = regenerator.optimizer.solve(state)
    assert paper.success
    plan = regenerator.method.plan(state, context)
    assert plan.success, plan.status
    assert abs(plan.cop_offset[1]) < 2e-3
    assert plan.T[0] == pytest.approx(paper.T[0], abs=0.05)
    assert plan.T[1:] == pytest.approx(paper.T[1:], abs=0.05)
    assert plan.lip_footsteps_y == pytest.approx((paper.foot1_y, paper.foot2_y), abs=3e-3)
    _, first = _sole_regenerator(stepping, paper_first=True)
    assert first.method.paper_first
    exact = first.method.plan(state, context)
    assert exact.success and exact.cop_offset == (0.0, 0.0)
    assert exact.T == pytest.approx(paper.T, abs=1e-6)


def test_sole_answers_an_inward_push_the_paper_cannot(stepping):
    """0.15 m/s toward the stance foot at phase 0.5 of step 4: kryczka2015 finds no uncrossed
    plan; kryczka2015_sole succeeds with the CoP toward the stance side's edge and/or a longer
    step, feet inside the non-crossing band, and its plan closes eq. (7)'s limit cycle on the LIP
    (checked by independent propagation)."""
    scenario, regenerator = _sole_regenerator(stepping)
    pattern = stepping[1]
    t = 5.0
    side = _side(pattern, t)
    state, context = _problem(regenerator, pattern, t, side * 0.15)
    assert not regenerator.optimizer.solve(state).success
    plan = regenerator.method.plan(state, context)
    assert plan.success, plan.status
    nominal = context.nominal_times[0]
    assert side * plan.cop_offset[1] > 0.005 or plan.T[0] > nominal + 0.15, plan
    assert abs(plan.cop_offset[1]) <= 0.05 - 0.015 + 1e-9
    ankle = float(context.stance_in_world[1])
    rc = scenario.regeneration
    f1, f2 = plan.footsteps_y
    assert rc.min_step_width - 1e-9 <= side * (ankle - f1) <= rc.max_step_width + 1e-9
    assert rc.min_step_width - 1e-9 <= side * (f2 - f1) <= rc.max_step_width + 1e-9
    (y1w, _), (y3w, yd3) = _lip_end(state, context, plan)
    assert y3w - y1w == pytest.approx(state.dy3, abs=1e-3)
    assert yd3 == pytest.approx(state.yd3_ref, abs=5e-3)


@pytest.mark.parametrize("dv", [-0.4, -0.2, 0.1, 0.2, 0.3, 0.5])
@pytest.mark.parametrize("t", [4.6, 5.0, 5.3])
def test_sole_always_succeeds(stepping, t, dv):
    """Any finite state has a plan (inside the bounds and the band); failure is only a fault."""
    scenario, regenerator = _sole_regenerator(stepping)
    pattern = stepping[1]
    state, context = _problem(regenerator, pattern, t, dv)
    plan = regenerator.method.plan(state, context)
    assert plan.success, plan.status
    rc = scenario.regeneration
    lower0 = min(rc.lower_bounds[0], state.t0_lower_bound or rc.lower_bounds[0])
    assert lower0 - 1e-9 <= plan.T[0] <= rc.upper_bounds[0] + 1e-9
    for i in (1, 2):
        assert rc.lower_bounds[i] - 1e-9 <= plan.T[i] <= rc.upper_bounds[i] + 1e-9


def test_sole_pattern_holds_the_cop_offset(stepping):
    """The new pattern's ZMP reference sits at ankle + p during the rest of the present step."""
    _, regenerator = _sole_regenerator(stepping)
    pattern = stepping[1]
    t = 5.0
    side = _side(pattern, t)
    position, velocity = _own_state(pattern, t)
    velocity[1] += side * 0.15
    outcome = regenerator.regenerate(t, pattern, position, velocity)
    assert outcome.pattern is not None, outcome.record
    p = outcome.record["cop_offset"]
    assert side * p[1] > 0.0
    ankle = pattern.sample(t).l_ankle_in_world if side > 0 else pattern.sample(t).r_ankle_in_world
    zmp = outcome.pattern.sample(t + 0.1).zmp_reference_in_world
    assert zmp[1] == pytest.approx(ankle[1] + p[1], abs=1e-9)


# ---- closed loop ----------------------------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("name", ["com_feedback", "push_stepping", "push_walking"])
def test_sole_closed_loop(tmp_path, name):
    """Unpushed stepping (regeneration on) and the paper's two push experiments with
    kryczka2015_sole: no fall (sagittal part off, as the push scenarios have it)."""
    from gaitregen.experiment import run_experiment

    overrides = ["controller.regeneration=true", "regeneration.method=kryczka2015_sole",
                 "regeneration.sagittal=false"]
    if name == "com_feedback":
        overrides.append("duration=20.0")
    summary = run_experiment(load_scenario(ROOT / "experiments" / f"{name}.toml", overrides),
                             tmp_path)
    assert summary["method"] == "kryczka2015_sole"
    assert summary["fell"] is False, summary["fall_reason"]
    failed = [r for r in summary["regenerations"] if not str(r["status"]).startswith("ok")]
    assert not failed, failed[:3]
    # the pushed runs were re-planned (unpushed stepping needs none: measured 0)
    used = [r for r in summary["regenerations"] if r["reason"] == "com_error"]
    if summary["pushes"]:
        assert len(used) >= len(summary["pushes"]), summary["regenerations"][:3]
    else:
        assert used == []


# ---- the swing must be able to follow the plan (never worse than off late in a step) ----------

def test_swing_accel_max_is_the_documented_figure():
    """8.8 m/s^2 for COMAN: the bound was set with the model's mass as 34.0 kg (33.964 kg to
    0.1 kg; the unrounded mass would change this method's plans)."""
    from gaitregen.methods.kryczka2015_sole import COP_MARGIN_Y, SWING_LEG_MOMENT, swing_accel_max
    from gaitregen.model import COMAN

    assert round(COMAN.mass, 1) == 34.0
    assert swing_accel_max(COMAN) == COP_MARGIN_Y * 34.0 * GRAVITY / SWING_LEG_MOMENT
    assert swing_accel_max(COMAN) == pytest.approx(8.8, abs=0.05)


def test_paper_first_and_limit_landing_move_are_scenario_keys(stepping):
    scenario = load_scenario(ROOT / "experiments" / "push_stepping.toml", [
        "regeneration.method=kryczka2015_sole", "regeneration.paper_first=true",
        "regeneration.limit_landing_move=false"])
    assert scenario.regeneration.paper_first and not scenario.regeneration.limit_landing_move
    _, pattern, multibody, preview = stepping
    method = build_regenerator(scenario, pattern, multibody, preview).method
    assert method.paper_first and not method.limit_landing_move
    _, default = _sole_regenerator(stepping)
    assert not default.method.paper_first and default.method.limit_landing_move


def test_landing_move_limit_is_the_quintics_acceleration_bound(stepping):
    """``landing_move_limit``: a rest-to-rest quintic of that length over the swing time left
    peaks at swing_accel_max (finite differences of pattern.py's profile, not the formula)."""
    from gaitregen.methods.kryczka2015_sole import (
        landing_move_limit,
        swing_accel_max,
        swing_time_left,
    )
    from gaitregen.pattern import _quintic

    _, regenerator = _sole_regenerator(stepping)
    pattern = stepping[1]
    present = present_step(pattern, 5.0)
    t = round(present.exchange_end - 0.4, 6)          # mid swing: the swing time is T0's
    _, context = _problem(regenerator, pattern, t, 0.0)
    for T0 in (0.25, 0.4, 0.8):
        swing = float(swing_time_left(T0, context))
        assert swing == pytest.approx(T0 - 0.05 - 0.04)   # T_ds / 2, latency (defaults)
        D = float(landing_move_limit(T0, context))
        time = np.linspace(0.0, swing, 4001)
        y = D * _quintic(time / swing)
        accel = np.diff(y, 2) / (time[1] - time[0]) ** 2
        assert np.max(np.abs(accel)) == pytest.approx(swing_accel_max(context.robot), rel=2e-3)


def test_sole_late_landing_point_moves_no_further_than_the_swing_can(stepping):
    """0.23 s before step 4's exchange (phase 0.8 of its swing), the COM 0.1 m/s faster toward
    the swing side: the paper's problem is feasible and moves foot 1 outward by more than the
    swing can follow (measured in a closed loop: the foot, already on the ground, is dragged 6 cm
    and the robot falls where regeneration off survives); kryczka2015_sole keeps the move within
    ``landing_move_limit`` and makes up with the CoP."""
    from gaitregen.methods.kryczka2015 import Kryczka2015
    from gaitregen.methods.kryczka2015_sole import landing_move_limit

    _, regenerator = _sole_regenerator(stepping)
    pattern = stepping[1]
    present = present_step(pattern, 5.0)
    t = round(present.exchange_end - 0.23, 6)
    side = _side(pattern, t)
    state, context = _problem(regenerator, pattern, t, -side * 0.1)
    planned = float(context.planned_landings_in_world[0][1])
    paper = Kryczka2015.plan(regenerator.method, state, context)
    assert paper.success, paper.status
    assert abs(paper.footsteps_y[0] - planned) > float(landing_move_limit(paper.T[0], context))
    regenerator.method._previous = None
    plan = regenerator.method.plan(state, context)
    assert plan.success, plan.status
    move = abs(plan.footsteps_y[0] - planned)
    assert move <= float(landing_move_limit(plan.T[0], context)) + 1e-9, plan
    assert side * (planned - plan.footsteps_y[0]) > 0.0   # still outward, as far as it can
    assert side * plan.cop_offset[1] < 0.0                # the rest on the sole, swing side


def test_sole_new_swing_stays_within_its_acceleration(stepping):
    """Early in step 5 with the COM 0.2 m/s faster toward the swing side, the paper's answer
    T0 = 0.3 s leaves the swing 0.2 s to lift 4 cm and land (7x the nominal swing's vertical
    acceleration); kryczka2015_sole's new pattern swings the foot with at most swing_accel_max
    (second differences of the new pattern's ankle height)."""
    from gaitregen.methods.kryczka2015 import Kryczka2015
    from gaitregen.methods.kryczka2015_sole import swing_accel_max

    _, regenerator = _sole_regenerator(stepping)
    pattern = stepping[1]
    present = present_step(pattern, 6.0)
    t = round(present.exchange_start + 0.05, 6)
    side = _side(pattern, t)
    state, context = _problem(regenerator, pattern, t, -side * 0.2)
    paper = Kryczka2015.plan(regenerator.method, state, context)
    assert paper.success and paper.T[0] < 0.35, paper
    regenerator.method._previous = None
    position, velocity = _own_state(pattern, t)
    velocity[1] -= side * 0.2
    outcome = regenerator.regenerate(t, pattern, position, velocity)
    assert outcome.pattern is not None, outcome.record
    new = outcome.pattern
    swing = "r_ankle_in_world" if present.footstep.foot == "right" else "l_ankle_in_world"
    z = getattr(new, swing)[:, 2]
    touchdown = t + outcome.record["T"][0] - 0.05
    inside = new.time <= touchdown + 1e-9
    accel = np.diff(z[inside], 2) / (new.time[1] - new.time[0]) ** 2
    limit = swing_accel_max(regenerator.robot)
    assert np.max(np.abs(accel)) <= limit * 1.02, (outcome.record["T"], accel.max())
    assert outcome.record["T"][0] > paper.T[0] + 0.05


@pytest.mark.slow
@pytest.mark.parametrize("name, phase, force, duration", [
    ("push_stepping", 0.6, 90.0, 11.0),   # off survives; before the swing bound: fell at 7.15 s
    ("push_walking", 0.7, 110.0, 13.0),   # off survives; before: fell at 9.75 s
])
def test_sole_survives_late_pushes_off_survives(tmp_path, name, phase, force, duration):
    """Two of the envelope's cells where kryczka2015_sole fell and regeneration off survives
    (toward the stance foot, push_stepping's step 4 and push_walking's step 6)."""
    from gaitregen.experiment import run_experiment

    step = 4 if name == "push_stepping" else 6
    push = (f'push=[{{step={step}, phase={phase}, force={force}, duration=0.1, '
            f'direction="stance"}}]')
    summary = run_experiment(load_scenario(
        ROOT / "experiments" / f"{name}.toml",
        [f"duration={duration}", push, "regeneration.method=kryczka2015_sole"]), tmp_path)
    assert summary["pushes"] and summary["pushes"][0]["step"] == step
    assert summary["fell"] is False, (summary["fall_time"], summary["fall_reason"])


# ---- a plan pivots only about a stance foot that has landed (regeneration.touchdown) ----------

def test_touchdown_gate_waits_for_the_stance_foot(stepping):
    """Under the ``"measured"`` policy no regeneration starts before the robot stands on the
    present step's stance foot alone (it carries contacts.TOUCHDOWN_FORCE or more, the other
    foot less); under ``"planned"`` the plan's time alone decides (the paper's), and the method
    picks the default."""
    from gaitregen.contacts import TOUCHDOWN_FORCE

    scenario, pattern, multibody, preview = stepping
    t = 4.6    # step 4, early in single support
    assert frozen_reason(pattern, t, 0.1) is None
    stance = present_step(pattern, t).footstep.stance_foot
    light = (TOUCHDOWN_FORCE - 1.0, 300.0) if stance == "left" else (300.0, TOUCHDOWN_FORCE - 1.0)
    loaded = (TOUCHDOWN_FORCE + 1.0, 0.0) if stance == "left" else (0.0, TOUCHDOWN_FORCE + 1.0)
    assert frozen_reason(pattern, t, 0.1, foot_force=light) == "stance foot not landed"
    assert frozen_reason(pattern, t, 0.1, foot_force=(math.nan, math.nan)) == \
        "stance foot not landed"
    assert frozen_reason(pattern, t, 0.1, foot_force=loaded) is None
    both = (300.0, TOUCHDOWN_FORCE) if stance == "left" else (TOUCHDOWN_FORCE, 300.0)
    assert frozen_reason(pattern, t, 0.1, foot_force=both) == "swing foot still loaded"
    position, velocity = _own_state(pattern, t)
    velocity[1] += 0.3
    for method, policy in (("kryczka2015", "planned"), ("kryczka2015_sole", "measured")):
        for override, expected in (("method", policy), ("planned", "planned"),
                                   ("measured", "measured")):
            s = dataclasses.replace(scenario, regeneration=dataclasses.replace(
                scenario.regeneration, method=method, touchdown=override))
            regenerator = build_regenerator(s, pattern, multibody, preview)
            assert regenerator.touchdown_policy == expected
            outcome = regenerator.regenerate(t, pattern, position, velocity, foot_force=light)
            assert (outcome is None) == (expected == "measured")


@pytest.mark.slow
@pytest.mark.parametrize("policy", ["measured", "planned"])
def test_sole_waits_for_a_late_touchdown(tmp_path, policy):
    """A 120 N push toward the stance foot at phase 0.75 of push_stepping's step 8 rolls the
    robot onto that foot's outer edge, and the swing foot lands ~0.1 s after its planned
    touchdown (docs/results.md "The step-adjustment methods"). Regeneration off survives it. Waiting until
    the robot stands on the new stance foot (the sole method's default) survives too and plans
    only from the measured touchdown on; planning at the planned exchange about the foot in the
    air cut the next step to 0.42 s and fell at 11.4 s (the planned policy, kept to compare)."""
    from gaitregen.experiment import run_experiment

    push = 'push=[{step=8, phase=0.75, force=120.0, duration=0.1, direction="stance"}]'
    summary = run_experiment(load_scenario(
        ROOT / "experiments" / "push_stepping.toml",
        ["duration=15.0", push, "regeneration.method=kryczka2015_sole",
         f"regeneration.touchdown={policy}"]), tmp_path)
    push_end = summary["pushes"][0]["start"] + summary["pushes"][0]["duration"]
    landing = next(s for s in summary["steps"] if s["start"] + s["duration"] > push_end)
    touchdown = landing["start"] + landing["duration"]   # the measured exchange after the push
    first = min(r["time"] for r in summary["regenerations"] if r["time"] > push_end)
    if policy == "measured":
        assert first >= touchdown - 0.01, (first, touchdown)
        assert summary["fell"] is False, (summary["fall_time"], summary["fall_reason"])
    else:
        assert first < touchdown - 0.01, (first, touchdown)


# ---- the grid of times: the refined rows evaluated alone give the one-batch plans -------------

def _one_batch_plan(method, state, context, grid_times, fine_times):
    """The relaxed plan's choice with the coarse and refined rows evaluated as one batch."""
    times = np.vstack([grid_times, fine_times])
    cost, extra, lands = method._evaluate(times, state, context)
    cost = method._admissible(cost, lands)
    i = int(np.argmin(cost))
    return tuple(times[i]), float(cost[i]), tuple(float(e[i]) for e in extra)


def _recorded_evaluations(count: int = 30) -> list:
    """(method, times, state, context) of every ``Kryczka2015Sole._evaluate`` call the
    regenerations of ``count`` states of the pushed runs make (gaitregen.bench's sample)."""
    from gaitregen.bench import sample_run_states
    from gaitregen.methods import kryczka2015_sole as sole

    asked = []
    evaluate = sole.Kryczka2015Sole._evaluate

    def recording(self, times, state, context, scalars=None):
        asked.append((self, times, state, context))
        return evaluate(self, times, state, context, scalars)
    _, snapshots = sample_run_states(min_states=0, method="kryczka2015_sole")
    sole.Kryczka2015Sole._evaluate = recording
    try:
        for i in np.linspace(0, len(snapshots) - 1, count).astype(int):
            regenerator, t, pattern, position, velocity = snapshots[i]
            regenerator.last_time = -math.inf
            regenerator.regenerate(t, pattern, position, velocity)
    finally:
        sole.Kryczka2015Sole._evaluate = evaluate
    return asked


@pytest.mark.slow
def test_the_compiled_residual_rows_are_the_numpy_ones_to_the_bit():
    # gr_sole_rows (_boxlsq.c) against residual_rows on states of the pushed runs: sagittal
    # and lateral rows, the limit cycle's miss, for the coarse grid of each
    from gaitregen.boxlsq import sole_rows
    from gaitregen.methods import kryczka2015_sole as sole

    asked = _recorded_evaluations()
    assert len(asked) >= 30
    rng = np.random.default_rng(3)
    for _, times, state, context in asked:
        k = math.sqrt(state.com_height / GRAVITY)
        A, B, C = np.cosh(times / k), k * np.sinh(times / k), np.sinh(times / k) / k
        parameters = dict(zip(("S", "y0", "yd0", "root", "root_k", "dy3", "yd3_ref", "w0",
                               "y1_ref", "w1", "y2_ref", "cop", "x0", "xd0", "w2",
                               "step_length_ref", "w5", "xd2_ref"), rng.normal(size=18)))
        parameters.update(S=state.stance_y, y0=state.y0, yd0=state.yd0, x0=state.x0,
                          xd0=state.xd0, dy3=state.dy3)
        for sagittal in (False, True):
            compiled = sole_rows(A, B, C, parameters, sagittal)
            reference = sole.residual_rows(A, B, C, parameters, sagittal)
            assert compiled is not None
            for got, want in zip(compiled, reference):
                assert (got is None) == (want is None)
                if want is not None:
                    assert got.shape == want.shape and got.tobytes() == want.tobytes()


@pytest.mark.slow
def test_the_compiled_evaluation_is_the_numpy_one_to_the_bit():
    # gr_sole_evaluate (_boxlsq.c: rows, boxes, both box problems, miss, timing, lands in one
    # call) against _evaluate_numpy and swing_can_land on the grids of states of the pushed
    # runs, with the landing limit on and off and each sagittal mode on each state. The
    # reference runs the compiled rows and box problems (gr_sole_rows, gr_box_lsq; tested
    # against numpy in test_boxlsq.py and above): what is under test is the glue between them
    from gaitregen import boxlsq

    assert boxlsq._load_kernel() is not None   # else both sides would be the numpy path
    asked = _recorded_evaluations()
    assert len(asked) >= 30
    compared = {"sagittal": 0, "lateral": 0, "landing limit": 0, "lands": 0}
    for method, times, state, context in asked:
        # the last: the running plan's landing 1 m away, out of the band of footsteps that do
        # not cross the legs, so the landing limit's box is empty on some rows (kept there)
        far = context.planned_landings_in_world + np.array([[0.0, 1.0], [0.0, 1.0]])
        for limit, sagittal, mode, landings in (
                (True, context.sagittal, context.config.sagittal_deviation, None),
                (False, True, "raw", None), (True, True, "step", None),
                (True, True, "sole", None), (True, False, "raw", far)):
            config = dataclasses.replace(context.config, sagittal_deviation=mode)
            ctx = dataclasses.replace(context, sagittal=sagittal, config=config,
                                      planned_landings_in_world=(
                                          context.planned_landings_in_world if landings is None
                                          else landings))
            saved = method.limit_landing_move
            method.limit_landing_move = limit
            try:
                k, parameters, bounds, _ = method._scalars(state, ctx)
                cost, extra, lands = method._evaluate(times, state, ctx)
                scaled = times / k
                A, sinh = np.cosh(scaled), np.sinh(scaled)
                want_cost, want_extra = method._evaluate_numpy(
                    times, A, k * sinh, sinh / k, parameters, bounds, state, ctx)
                want_lands = method._lands(times, ctx)
            finally:
                method.limit_landing_move = saved
            assert cost.tobytes() == want_cost.tobytes()
            assert len(extra) == len(want_extra) == 6
            for which, (got, want) in enumerate(zip(extra, want_extra)):
                assert np.asarray(got).tobytes() == np.asarray(want, dtype=float).tobytes(), (
                    which, np.max(np.abs(np.asarray(got) - want)), mode, sagittal, limit)
            assert (lands is None) == (not limit)
            if limit:
                assert lands.tolist() == want_lands.tolist()
                compared["landing limit"] += 1
                compared["lands"] += int(0 < want_lands.sum() < len(want_lands))
            compared["sagittal" if sagittal else "lateral"] += 1
    # both problems, and rows on both sides of the landing rule, were compared
    assert min(compared.values()) > 0, compared


@pytest.mark.slow
def test_sole_plans_on_recorded_states_are_the_one_batch_plans():
    # states of the pushed runs of push_stepping and push_walking (the sagittal part on there)
    # at reference ticks where a regeneration could start, re-planned by the method: the same
    # times, cost and embedded variables, to the bit, as evaluating the coarse and the refined
    # grid together (the rows are independent)
    from gaitregen.bench import sample_run_states
    from gaitregen.methods import kryczka2015_sole as sole

    asked = []
    original = sole.Kryczka2015Sole.relaxed_plan

    def recording(self, state, context, around=None):
        plan = original(self, state, context, around)
        asked.append((self, state, context, around, plan))
        return plan
    _, snapshots = sample_run_states(min_states=0, method="kryczka2015_sole")
    sole.Kryczka2015Sole.relaxed_plan = recording
    try:
        for i in np.linspace(0, len(snapshots) - 5, 60).astype(int):
            for j in (i, i + 4):   # the second, 40 ms on, mostly continues the first's plan
                regenerator, t, pattern, position, velocity = snapshots[j]
                regenerator.last_time = -math.inf
                regenerator.regenerate(t, pattern, position, velocity)
    finally:
        sole.Kryczka2015Sole.relaxed_plan = original
    assert len(asked) >= 60, len(asked)
    assert any(around is not None for _, _, _, around, _ in asked)
    grids = []
    real_product = sole._product

    def keeping(axes):
        rows = real_product(axes)
        grids.append(rows)
        return rows
    sole._product = keeping
    try:
        for method, state, context, around, plan in asked:
            grids.clear()
            again = method.relaxed_plan(state, context, around=around)
            assert again.T == plan.T and again.cost == plan.cost
            times, cost, extra = _one_batch_plan(method, state, context, *grids)
            assert times == plan.T and cost == plan.cost
            p_y, f1, f2, p_x, step_length, _ = extra
            offset = context.lip_offset
            assert plan.footsteps_y == (f1 + offset[0], f2 + offset[1])
            assert plan.cop_offset == (p_x, p_y) and plan.step_length == step_length
    finally:
        sole._product = real_product


@pytest.mark.slow
def test_sole_box_problems_on_recorded_states_are_solved_to_their_minimum():
    """The lateral and sagittal box problems of kryczka2015_sole's plans on states of the pushed
    runs: the compiled kernel and the numpy reference (every face counted) agree to 1e-9, and
    where the problem's unconstrained minimum (LAPACK's) is in the box the cost is that
    minimum's to 1e-7. Before the right-hand side was swept with the Gram-Schmidt columns, the
    lateral rows (condition numbers up to ~1e9) cost up to 1000x their minimum, and the two
    backends' plans differed by up to 0.6 mm of footstep."""
    from gaitregen import boxlsq
    from gaitregen.bench import sample_run_states
    from gaitregen.methods import kryczka2015_sole as sole

    problems = []
    real = sole.box_least_squares

    def keeping(M, c, lo, hi):
        problems.append(tuple(np.array(a, dtype=float) for a in (M, c, lo, hi)))
        return real(M, c, lo, hi)
    _, snapshots = sample_run_states(min_states=0, method="kryczka2015_sole")
    sole.box_least_squares = keeping
    compiled = sole.sole_evaluate
    sole.sole_evaluate = lambda *_: None   # the numpy path, which solves them one by one
    try:
        for i in np.linspace(0, len(snapshots) - 1, 40).astype(int):
            regenerator, t, pattern, position, velocity = snapshots[i]
            regenerator.last_time = -math.inf
            regenerator.regenerate(t, pattern, position, velocity)
    finally:
        sole.box_least_squares = real
        sole.sole_evaluate = compiled
    assert len(problems) >= 40
    worst_conditioned, inside_rows = 0.0, 0
    for M, c, lo, hi in problems:
        z, cost = boxlsq.box_least_squares(M, c, lo, hi)
        z_ref, cost_ref = boxlsq.box_least_squares_numpy(M, c, lo, hi, shortcuts=False)
        np.testing.assert_allclose(cost, cost_ref, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(z, z_ref, rtol=0, atol=1e-9)
        if M.shape[2] != 3:
            continue
        for row in range(0, len(M), 7):
            free = np.linalg.lstsq(M[row], -c[row], rcond=None)[0]
            worst_conditioned = max(worst_conditioned, np.linalg.cond(M[row]))
            if np.all(free >= lo[row]) and np.all(free <= hi[row]):
                inside_rows += 1
                least = float(np.sum((M[row] @ free + c[row]) ** 2))
                assert cost[row] == pytest.approx(least, rel=1e-7, abs=1e-12)
    assert worst_conditioned > 1e8 and inside_rows > 100, (worst_conditioned, inside_rows)


def test_the_plans_grid_helpers_give_numpys_floats():
    # the relaxed plan's axes and grids without numpy's general paths: the same floats as
    # np.linspace, np.unique and itertools.product (the plans are compared bit for bit)
    import itertools

    from gaitregen.methods import kryczka2015_sole as sole

    rng = np.random.default_rng(3)
    for _ in range(200):
        start, stop = sorted(rng.uniform(0.0, 1.5, size=2))
        if rng.random() < 0.1:
            stop = start   # a degenerate cell
        assert np.array_equal(sole._fine_axis(start, stop),
                              np.linspace(start, stop, sole.REFINE_POINTS))
        assert np.array_equal(sole._steps_axis(start, stop),
                              np.linspace(start, stop, sole.AROUND_POINTS))
        clipped = np.clip(np.linspace(start - 0.2, stop + 0.2, 5), start, stop)
        assert np.array_equal(sole._distinct(clipped), np.unique(clipped))
        assert np.array_equal(sole._linspace(start, stop, 16), np.linspace(start, stop, 16))
    axes = [rng.normal(size=n) for n in (4, 3, 2)]
    assert np.array_equal(sole._product(axes), np.array(list(itertools.product(*axes))))
    assert sole._swing_peak(0.3) == sole._swing_peak_from(0.3) and sole._swing_peak(-1.0) == 24.0
