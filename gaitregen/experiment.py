"""One experiment: scenario -> pattern -> closed loop -> trace.mcap + summary.json.

State topics are written every reference period (10 ms, 100 Hz); events (/step, /push, /fault)
when they happen. The run stops at ``duration``, or ``FALL_GRACE`` after a detected fall (the
fall itself stays in the trace).
"""

from __future__ import annotations

import json
import logging
import math
import time as wallclock
from pathlib import Path

import mujoco
import numpy as np

import gaitregen
from gaitregen.contacts import FallDetector, StepDetector
from gaitregen.feedback import FeedbackGains
from gaitregen.model import ANKLE_HEIGHT, SIDES, Robot, model_hash
from gaitregen.multibody import PinocchioMultiBody
from gaitregen.pattern import (
    SUPPORT_DOUBLE,
    SUPPORT_LEFT,
    SUPPORT_RIGHT,
    GaitParameters,
    generate_pattern,
)
from gaitregen.preview import PreviewController
from gaitregen.pushes import body_name, resolve_direction, schedule_pushes
from gaitregen.regeneration import Regenerator, RunningPattern
from gaitregen.scenario import Scenario
from gaitregen.simulation import ClosedLoop, LoopTiming
from gaitregen.trace import TraceWriter

log = logging.getLogger("gaitregen")

FALL_GRACE = 0.5          # [s] simulated after a detected fall, so the trace shows it
PROGRESS_INTERVAL = 0.5   # [s] of simulated time between progress callbacks
_SUPPORT = {SUPPORT_DOUBLE: "double", SUPPORT_LEFT: "left", SUPPORT_RIGHT: "right"}


def build_pattern(robot: Robot, scenario: Scenario, pelvis_height: float | None = None):
    """The initial gait pattern of the scenario (paper Sec. II-A) with the multi-body model."""
    return build_planner(robot, scenario, pelvis_height)[0]


def build_planner(robot: Robot, scenario: Scenario, pelvis_height: float | None = None):
    """(initial pattern, multi-body model, preview controller): what regeneration reuses."""
    g = scenario.gait
    multibody = PinocchioMultiBody(robot)
    standing = robot.standing_qpos()
    pelvis_z = float(standing[2]) if pelvis_height is None else pelvis_height
    ankle_z = ANKLE_HEIGHT
    # COM height of the LIP: the multi-body COM at the standing posture [m].
    half = g.step_width / 2.0
    com = multibody.com_in_world(np.array([[0.0, 0.0, pelvis_z]]),
                                 np.array([[0.0, half, ankle_z]]), np.array([[0.0, -half, ankle_z]]))[0]
    params = GaitParameters(
        velocity=g.velocity, step_time=g.step_time, step_width=g.step_width,
        double_support_time=g.double_support_time, swing_height=g.swing_height,
        standing_time=g.standing_time, duration=scenario.duration, com_height=float(com[2]),
        ankle_height=ankle_z, pelvis_height=pelvis_z, first_swing_foot=g.first_swing_foot)
    preview = PreviewController(scenario.sim.reference_period, params.com_height)
    pattern = generate_pattern(params, dt=scenario.sim.reference_period, multibody=multibody,
                               preview=preview)
    return pattern, multibody, preview


def build_regenerator(scenario: Scenario, pattern, multibody, preview) -> Regenerator:
    """The online regenerator of the scenario (paper Sec. II-B), solvers built once."""
    from gaitregen.optimizer import OptimizerSettings, StepOptimizer

    rc = scenario.regeneration

    def optimizer(min_width, max_width):
        return StepOptimizer(OptimizerSettings(
            lower_bounds=rc.lower_bounds, upper_bounds=rc.upper_bounds, weights=rc.weights,
            t_ref=rc.t_ref, min_width=min_width, max_width=max_width))

    constrained = optimizer(rc.min_step_width, rc.max_step_width)
    paper = optimizer(-math.inf, math.inf) if rc.when_infeasible == "clamp" else None
    return Regenerator(pattern.parameters, constrained, rc, multibody, preview, pattern.footsteps,
                       unconstrained=paper)


def _vec(v) -> list[float]:
    return [float(x) for x in v]


def run_experiment(scenario: Scenario, out_dir: Path, progress=None, reference_hook=None) -> dict:
    """Run one scenario; writes out_dir/trace.mcap and out_dir/summary.json, returns the summary.

    progress(sim_time, total) is called about every 0.5 s of simulated time, and
    reference_hook(time, pattern, regenerator, estimate) every reference period (benchmarks).
    On KeyboardInterrupt the trace and summary of what was simulated are written, then the
    interrupt propagates.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    wall_start = wallclock.perf_counter()
    robot = Robot.load()
    initial, multibody, preview = build_planner(robot, scenario)
    pattern = RunningPattern(initial)
    regenerator = (build_regenerator(scenario, initial, multibody, preview)
                   if scenario.controller.regeneration else None)
    rc = scenario.regeneration
    timing = LoopTiming(scenario.sim.timestep, scenario.sim.control_period,
                        scenario.sim.reference_period)
    c = scenario.controller
    gains = FeedbackGains(c.com_kp, c.com_kd, c.zmp_ki, c.pelvis_shift_limit)
    loop = ClosedLoop(robot, pattern, timing, c.feedback, gains, c.velocity_window,
                      swing_foot_feedback=getattr(c, "swing_foot_feedback", False))
    loop.settle()
    falls = FallDetector(robot, scenario.fall.pelvis_min_height, scenario.fall.max_tilt_deg)
    steps = StepDetector()
    if pattern.footsteps:
        # Step 1 is timed from the exchange that would have preceded it (its touchdown - T).
        first = pattern.footsteps[0]
        steps.last_exchange = first.touchdown_time - first.duration
    pushes = schedule_pushes(scenario.pushes, pattern.footsteps)
    planned = {fs.index: fs.duration for fs in pattern.footsteps}

    metadata = {
        "scenario": {"name": scenario.name, "path": scenario.source_path, "toml": scenario.to_toml()},
        "gaitregen": {"version": gaitregen.__version__, "model_sha256": model_hash(),
                      "mujoco": mujoco.__version__, "seed": str(scenario.seed)},
        "joints": {"names": json.dumps(list(robot.actuator_names))},
    }
    summary = {"scenario": scenario.name, "seed": scenario.seed, "fell": False, "fall_time": None,
               "fall_reason": None, "sim_time": 0.0, "wall_time": 0.0, "steps": [], "pushes": [],
               "regenerations": [], "max_com_error": 0.0, "max_true_com_error": 0.0}
    d, m = loop.d, loop.m
    pelvis_id = robot.pelvis_body_id
    foot_ids = robot.foot_body_id
    n_ticks = math.floor(scenario.duration / timing.control_period + 1e-9)
    ref_every = timing.ticks_per_reference
    progress_every = max(1, round(PROGRESS_INTERVAL / timing.control_period))
    stop_tick = n_ticks
    trace = TraceWriter(out_dir / "trace.mcap", metadata)
    try:
        for k in range(n_ticks):
            if k >= stop_tick:
                break
            t = d.time
            for p in pushes:
                if p.step is not None and not p.started:
                    # by step and phase: follows the plan as regenerated so far
                    fs = next((f for f in pattern.footsteps if f.index == p.step), None)
                    if fs is not None:
                        p.start = fs.start_time + p.phase * fs.duration
                if not p.started and t >= p.start - 1e-9:
                    ankles = {s: d.xpos[foot_ids[s]] for s in SIDES}
                    support = _SUPPORT[int(pattern.sample(t).support)]
                    stance = support if support != "double" else min(
                        SIDES, key=lambda s: abs(ankles[s][1] - d.subtree_com[pelvis_id][1]))
                    p.force_in_world = p.force_magnitude * resolve_direction(
                        p.direction, stance, d.subtree_com[pelvis_id], ankles)
                    bid = m.body(body_name(p.body)).id
                    d.xfrc_applied[bid, :3] = p.force_in_world
                    p.started = True
                    trace.write("/push", t, {"event": "start", "force": _vec(p.force_in_world),
                                             "body": p.body})
                    summary["pushes"].append(p.as_dict())
                elif p.started and not p.ended and t >= p.start + p.duration - 1e-9:
                    d.xfrc_applied[m.body(body_name(p.body)).id, :3] = 0.0
                    p.ended = True
                    trace.write("/push", t, {"event": "end", "force": [0.0, 0.0, 0.0], "body": p.body})

            state = loop.tick()
            ref, est = state.reference, state.estimate
            com_true = d.subtree_com[pelvis_id]
            err = float(np.hypot(*(est.position_in_world[:2] - ref.com_in_world[:2])))
            true_err = float(np.hypot(*(com_true[:2] - ref.com_in_world[:2])))
            if summary["fell"] is False:
                summary["max_com_error"] = max(summary["max_com_error"], err)
                summary["max_true_com_error"] = max(summary["max_true_com_error"], true_err)

            forces = {s: float(f) for s, f in zip(SIDES, state.foot_force)}
            ankles_true = {s: d.xpos[foot_ids[s]] for s in SIDES}
            index = steps.count + 1
            record = steps.update(d.time, forces, ankles_true, planned.get(index))
            if record is not None and not summary["fell"]:
                summary["steps"].append(record.as_dict())
                trace.write("/step", d.time, record.as_dict())

            reason = (regenerator.due(state.time, est.position_in_world[:2] - ref.com_in_world[:2],
                                      pattern.pattern)
                      if regenerator is not None and k % ref_every == 0 and not summary["fell"]
                      else None)
            if reason is not None:
                outcome = regenerator.regenerate(state.time, pattern.pattern,
                                                 est.position_in_world, est.velocity_in_world,
                                                 reason, state.zmp_measured)
                if outcome is not None:
                    rec = outcome.record
                    summary["regenerations"].append(rec)
                    trace.write("/regeneration", state.time, rec)
                    if outcome.pattern is not None:
                        pattern.switch(outcome.pattern, state.time + rc.latency, rc.blend_time)
                        planned.update({fs.index: fs.duration for fs in outcome.pattern.footsteps})
                    else:
                        log.warning("regeneration at %.3f s failed (%s): keeping the last pattern",
                                    state.time, rec["status"])
                        trace.write("/fault", state.time, {
                            "kind": "regeneration_failed",
                            "message": f"{rec['status']}; kept the last good pattern"})
                        summary.setdefault("faults", []).append(
                            {"time": rec["time"], "kind": "regeneration_failed",
                             "message": rec["status"]})
            if reference_hook is not None and k % ref_every == 0:
                reference_hook(state.time, pattern.pattern, regenerator, est)
            if k % ref_every == 0:
                _write_state(trace, state, d, robot, loop, com_true, ankles_true, forces)
                if not summary["fell"]:
                    reason = falls.check(d)
                    if reason is not None:
                        summary.update(fell=True, fall_time=round(d.time, 6), fall_reason=reason)
                        trace.write("/fault", d.time, {"kind": "fall", "message": reason})
                        stop_tick = min(n_ticks, k + round(FALL_GRACE / timing.control_period))
            if progress is not None and k % progress_every == 0:
                progress(d.time, scenario.duration)
    finally:
        summary["sim_time"] = round(d.time, 6)
        summary["wall_time"] = round(wallclock.perf_counter() - wall_start, 3)
        summary["max_com_error"] = round(summary["max_com_error"], 6)
        summary["max_true_com_error"] = round(summary["max_true_com_error"], 6)
        summary["planned_steps"] = len(pattern.footsteps)
        summary["ik_unreachable_ticks"] = loop.ik_unreachable_ticks
        summary["foot_bounces"] = steps.bounces
        summary["lift_off_chatter"] = steps.chatter
        trace.close()
        (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _write_state(trace, state, d, robot, loop, com_true, ankles_true, forces) -> None:
    t = state.time
    ref, est = state.reference, state.estimate
    trace.write("/com/reference", t, {"position": _vec(ref.com_in_world),
                                      "velocity": _vec(ref.com_velocity_in_world)})
    trace.write("/com/estimate", t, {"position": _vec(est.position_in_world),
                                     "velocity": _vec(est.velocity_in_world)})
    trace.write("/com/true", t, {"position": _vec(com_true),
                                 "velocity": _vec(d.subtree_linvel[robot.pelvis_body_id])})
    trace.write("/zmp/reference", t, {"position": _vec(ref.zmp_reference_in_world)})
    if state.zmp_measured is not None:
        trace.write("/zmp/measured", t, {"position": _vec(state.zmp_measured)})
    trace.write("/feet", t, {
        "left_reference": _vec(ref.l_ankle_in_world), "right_reference": _vec(ref.r_ankle_in_world),
        "left_measured": _vec(ankles_true["left"]), "right_measured": _vec(ankles_true["right"]),
        "support": _SUPPORT[int(ref.support)],
        "left_force": forces["left"], "right_force": forces["right"]})
    fb = state.feedback
    trace.write("/controller", t, {
        "zmp_modified": _vec(fb.zmp_modified_in_world) if fb else _vec(ref.zmp_reference_in_world),
        "pelvis_shift": _vec(fb.pelvis_shift) if fb else [0.0, 0.0],
        "com_error": _vec(fb.com_error) if fb else _vec(est.position_in_world[:2] - ref.com_in_world[:2])})
    s = d.sensordata
    trace.write("/joints", t, {"link_position": _vec(s[robot.link_encoder_adr]),
                               "motor_position": _vec(d.act),
                               "spring_torque": _vec(s[robot.spring_torque_adr])})
    m = robot.mj_model  # every body but the world, on /tf (foxglove.FrameTransform)
    bodies = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, i) for i in range(1, m.nbody)]
    trace.write_body_poses(t, bodies, d.xpos[1:], d.xquat[1:])
