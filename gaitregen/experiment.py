"""One experiment: scenario -> pattern -> closed loop -> trace.mcap + summary.json.

State topics are written every reference period (10 ms, 100 Hz); events (/step, /push, /fault)
when they happen. A summary-only run (``out_dir`` None, a sweep's cell) writes nothing. Without
hooks the compiled ticks run through the reference ticks at which this loop would not act (they
sum the estimate's error and judge falls and the trigger's COM errors themselves), with the same
summary; in a traced run they gather each such tick's state topics into a row
(:meth:`_StateRecorder.capture`), written as frames when the rows are full, before any other
record, and by the time the trace's open chunk would close (so a killed run loses no more than
the trace writer's promise): the same trace, byte for byte. The run stops at ``duration``, or
``FALL_GRACE`` after a detected fall (the fall itself stays in the trace).

Faults inside the loop never stop a run with an exception; each is logged, written to
``/fault`` (kind, message) and appended to ``summary["faults"]`` (time, kind, message):

- a failed regeneration (the solver fails, returns NaN, raises, hits ``max_iterations``, or the
  new pattern is not finite; kinds in :data:`gaitregen.regeneration.FAULT_KINDS`): the last
  pattern is kept;
- ``estimator_nan``: a sensor reading is NaN or infinite. :class:`~gaitregen.simulation.SensorGuard` gives each such
  sensor its last finite reading before the tick reads it, so the estimator, the feedback and
  the IK never see it and the motor commands stay finite; ``estimator_nan_end`` when all
  readings are finite again (``summary["estimator_nan_ticks"]`` counts the ticks). A non-finite
  COM estimate despite finite input is reported the same way;
- ``fall``: the fall detector's reason, or "simulation unstable (...)" when MuJoCo reports a
  bad position, velocity, acceleration or control (it then resets its data, so the run stops at
  once instead of after ``FALL_GRACE``).

Determinism: the same scenario and seed give the same trace, byte for byte, and the same
summary.json except for the machine-dependent values, ``WALL_CLOCK_SUMMARY_KEYS`` and the
regenerations' ``WALL_CLOCK_FIELDS``. None of these is in the trace: /regeneration leaves the two
wall-clock fields unset. Wall time never changes what is simulated (the regeneration latency is
simulated); a regeneration that takes longer than that latency on this machine is recorded as a
``solver_slow`` entry in ``summary["wall_clock_faults"]`` only.
"""

from __future__ import annotations

import itertools
import json
import logging
import math
import time as wallclock
from pathlib import Path

import mujoco
import numpy as np

import gaitregen
from gaitregen import backend, cbuild
from gaitregen.compiled import (
    EVENT_CAPTURE,
    REFERENCE_FALL,
    REFERENCE_TRIGGER,
    make_ticker,
)
from gaitregen.contacts import FallDetector, StepDetector
from gaitregen.loop_layout import OUT, ROW
from gaitregen.model import ANKLE_HEIGHT, SIDES, Robot, apply_model_error, lumped_robot, model_hash
from gaitregen.multibody import PinocchioMultiBody
from gaitregen.pattern import (
    SUPPORT_DOUBLE,
    SUPPORT_LEFT,
    SUPPORT_RIGHT,
    GaitParameters,
    RunningPattern,
    generate_pattern,
)
from gaitregen.preview import PreviewController
from gaitregen.pushes import PushSchedule, external_push_entry, push_message
from gaitregen.regeneration import WALL_CLOCK_FIELDS, Regenerator
from gaitregen.scenario import Scenario, check_against_plan
from gaitregen.simulation import ClosedLoop, SensorGuard
from gaitregen.trace import TraceWriter
from gaitregen.trace.writer import signals_held

log = logging.getLogger("gaitregen")

FALL_GRACE = 0.5          # [s] simulated after a detected fall, so the trace shows it
MAX_LOGGED_FAULTS = 3     # faults of one kind shown on the console per run (all are recorded)
PROGRESS_INTERVAL = 0.5   # [s] of simulated time between progress callbacks
_SUPPORT = {SUPPORT_DOUBLE: "double", SUPPORT_LEFT: "left", SUPPORT_RIGHT: "right"}

WALL_CLOCK_SUMMARY_KEYS = ("wall_time", "wall_clock_faults")
"""summary.json keys that depend on the machine, not on the scenario (module docstring)."""

# MuJoCo warnings after which its data are no longer the simulation (it resets them on a bad
# acceleration, zeroes the controls on a bad control): the run stops as a fall.
_UNSTABLE_WARNINGS = tuple((int(w), w.name) for w in (
    mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADCTRL))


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
    params = GaitParameters.from_config(g, duration=scenario.duration, com_height=float(com[2]),
                                        pelvis_height=pelvis_z, ankle_height=ankle_z)
    preview = PreviewController(scenario.sim.reference_period, params.com_height)
    pattern = generate_pattern(params, dt=scenario.sim.reference_period, multibody=multibody,
                               preview=preview)
    return pattern, multibody, preview


def build_regenerator(scenario: Scenario, pattern, multibody, preview) -> Regenerator:
    """The online regenerator of the scenario (paper Sec. II-B), solvers built once."""
    from gaitregen.optimizer import OptimizerSettings, StepOptimizer

    rc = scenario.regeneration
    constrained = StepOptimizer(OptimizerSettings.from_config(rc))
    paper = (StepOptimizer(OptimizerSettings.paper(rc)) if rc.when_infeasible == "clamp"
             else None)
    return Regenerator(pattern.parameters, constrained, rc, multibody, preview, pattern.footsteps,
                       unconstrained=paper)


def run_experiment(scenario: Scenario, out_dir: Path | None, progress=None, reference_hook=None,
                   state_hook=None, timing: dict | None = None) -> dict:
    """Run one scenario; writes out_dir/trace.mcap and out_dir/summary.json, returns the summary.

    ``out_dir`` None: a summary-only run (a sweep's cell): nothing is written, no trace is
    encoded, and the summary returned is the one the traced run writes. ``timing``: a dict that
    gets ``physics`` [s], the wall time the ticks spent in ``mj_step`` (NaN on the Python loop),
    and ``steps``, their number (machine-dependent, so not in the summary; the benchmarks' unit).

    progress(sim_time, total) is called about every 0.5 s of simulated time,
    reference_hook(time, pattern, regenerator, estimate) and state_hook(tick_state, loop) every
    reference period (benchmarks, the live viewer). state_hook may return (event, force [N] (3,),
    body) tuples for pushes it applied itself ("start"/"end"); they go to /push and the
    summary's pushes. Faults inside the loop are recorded, not raised (module docstring). On
    KeyboardInterrupt the trace and summary of what was simulated are written, then the
    interrupt propagates.
    Raises ScenarioError, before anything is written (out_dir is created after the check), for a
    push by step that the gait plan cannot hold (gaitregen.scenario.check_against_plan).
    """
    run = Experiment(scenario, None if out_dir is None else Path(out_dir), progress,
                     reference_hook, state_hook)
    try:
        run.simulate()
    finally:
        summary = run.finish()
        if timing is not None:
            timing["physics"], timing["steps"] = run.ticks.physics_time
    return summary


class Experiment:
    """One run's state: built by the constructor (pattern, regenerator, settled closed loop,
    detectors, push schedule, open trace), advanced by :meth:`simulate`, summed up and closed by
    :meth:`finish` (see :func:`run_experiment`, which is how it is used)."""

    def __init__(self, scenario: Scenario, out_dir: Path | None, progress=None,
                 reference_hook=None, state_hook=None):
        self.scenario = scenario
        self.out_dir = out_dir
        self.progress, self.reference_hook, self.state_hook = progress, reference_hook, state_hook
        self.wall_start = wallclock.perf_counter()
        self.compile_start = cbuild.compile_time()   # first-use C compilation: not in wall_time
        self.robot = robot = Robot.load(config=scenario.robot)
        apply_model_error(robot, scenario.model_error)   # the simulated robot only
        if scenario.estimator.model == "lumped":   # the controller's model: 7 masses
            self.robot = robot = lumped_robot(robot)
        initial, multibody, preview = build_planner(robot, scenario)
        self.multibody, self.preview = multibody, preview
        check_against_plan(scenario, initial.footsteps)  # bad input the plan shows: nothing written
        if out_dir is not None:
            out_dir.mkdir(parents=True, exist_ok=True)
        self.pattern = pattern = RunningPattern(initial)
        self.regenerator = (build_regenerator(scenario, initial, multibody, preview)
                            if scenario.controller.regeneration else None)
        rc = scenario.regeneration
        self.budget_ms = rc.latency * 1e3   # [ms] wall time a regeneration may take (solver_slow)
        self.loop = loop = ClosedLoop.from_config(robot, pattern, scenario)
        self.timing = timing = loop.timing
        loop.settle()
        self.falls = FallDetector(robot, scenario.fall.pelvis_min_height, scenario.fall.max_tilt_deg)
        self.steps = StepDetector()
        if pattern.footsteps:
            # Step 1 is timed from the exchange that would have preceded it (its touchdown - T).
            first = pattern.footsteps[0]
            self.steps.last_exchange = first.touchdown_time - first.duration
        self.pushes = PushSchedule(scenario.pushes, pattern.footsteps, robot)
        self.planned = {fs.index: fs.duration for fs in pattern.footsteps}   # step -> [s]
        self.summary = _new_summary(scenario)
        self.summary["estimator"] = loop.estimator.name
        # sums of squares and maxima of the estimate's position and velocity errors, samples
        self.estimate_error = [0.0, 0.0, 0.0, 0.0, 0]
        # regeneration.method: the step-adjustment method, "off" without regeneration
        self.summary["method"] = (self.regenerator.method.name if self.regenerator is not None
                                  else "off")
        self.d = d = loop.d
        m = loop.m
        self.pelvis_id, self.foot_ids = robot.pelvis_body_id, robot.foot_body_id
        bodies = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, i)
                  for i in range(1, robot.robot_body_count + 1)]   # not the motor model's rotors
        self.n_ticks = math.floor(scenario.duration / timing.control_period + 1e-9)
        self.ref_every = timing.ticks_per_reference
        self.progress_every = max(1, round(PROGRESS_INTERVAL / timing.control_period))
        self.stop_tick = self.n_ticks          # moved closer by a fall (FALL_GRACE)
        sensors = SensorGuard(m, d)
        self.warnings = d.warning.number       # a view: MuJoCo's warning counters
        self.warning_counts = self.warnings.tolist()
        self.nan_since = None                  # [s] start of the present non-finite estimator run
        self.sim_end = d.time                  # [s] simulated so far
        if out_dir is not None:
            self.trace = TraceWriter(out_dir / "trace.mcap", _metadata(scenario, robot))
            self.recorder = _StateRecorder(self.trace, robot, bodies,
                                           sensors=scenario.sensors.noise)
        else:   # summary-only: what the summary needs is computed all the same
            self.trace = self.recorder = _NO_TRACE
        self.logged = {}                       # fault kind -> times logged at WARNING
        self.ticks = ticks = make_ticker(loop, sensors)   # compiled.py: C ticks, or Python's
        self.next_tick = 0                     # the index of the next tick to run
        self._horizon = (None, math.inf)       # (latest plan, Regenerator.horizon_from of it)
        ticks.set_run_checks(self.ref_every, self.falls)   # the C ticks' estimate error, falls
        # A summary-only run without hooks lets the C ticks run through the reference ticks at
        # which nothing here would act (no fall, COM errors below the trigger's threshold, no
        # plan horizon ahead: _advance): the summary is the same.
        regenerator = self.regenerator
        # A traced one has the C ticks capture the state topics' inputs at every reference tick
        # (_StateRecorder.capture), the frames written before any other record and by the time
        # the open chunk would close: the same trace.
        captured = out_dir is not None and self.recorder.capture(ticks)
        self.skip_reference = (reference_hook is None and state_hook is None
                               and (regenerator is None or regenerator.wakes())
                               and (out_dir is None or captured))
        ticks.set_wake(self.skip_reference, math.inf if regenerator is None
                       else rc.com_error_threshold, 1.0 if regenerator is None
                       else regenerator.omega)

    # ---- the loop --------------------------------------------------------------------------
    def simulate(self) -> None:
        """Runs the ticks to ``duration`` or FALL_GRACE after a fall, acting on the ticks that
        need it: pushes, reference periods, events, progress. On KeyboardInterrupt, wherever it
        comes, the run ends at the ticks that ran (their frames are written on closing)."""
        try:
            self._simulate()
        except KeyboardInterrupt:
            self.sim_end = self.d.time
            raise

    def _simulate(self) -> None:
        d, ref_every = self.d, self.ref_every
        while self.next_tick < self.stop_tick:
            t = d.time
            if self.pushes.due(t):
                for event in self.pushes.apply(t, d, self.pattern):
                    self._record_push(t, event.message(), event.summary_entry())
            if self._advance() == 0:
                continue                   # a push starts or ends first
            held, state = self.ticks.held, self.ticks.state
            tick_index = self.next_tick - 1
            if self._unstable(state.time):
                break
            self.sim_end = d.time
            com_in_sim = d.subtree_com[self.pelvis_id]     # the true COM, MuJoCo's world
            self._check_estimate(state, held, com_in_sim)
            forces = {s: float(f) for s, f in zip(SIDES, state.foot_force)}
            ankles_in_sim = {s: d.xpos[self.foot_ids[s]] for s in SIDES}
            self._detect_step(forces, ankles_in_sim)
            if tick_index % ref_every == 0:   # a reference tick
                # what the C ticks judged here (None: check everything): a fall, the trigger
                flags = self.ticks.reference_flags
                if (self.regenerator is not None and not self.summary["fell"]
                        and self._may_regenerate(flags, state.time)):
                    self._regenerate(state)
                self._reference_period(state, tick_index, com_in_sim, ankles_in_sim, forces, flags)
            if self.progress is not None and tick_index % self.progress_every == 0:
                self.progress(d.time, self.scenario.duration)

    def _advance(self) -> int:
        """Runs the ticks to the next one this loop acts on: a reference or progress tick, the
        last one or one with an event (compiled.py); the ticks in between need nothing from
        here. Returns how many ran (0: a push starts or ends first)."""
        k, ref_every = self.next_tick, self.ref_every
        last = min(self.stop_tick - 1,
                   k + (-k) % self.progress_every if self.progress is not None else self.stop_tick)
        if not self.skip_reference:
            last = min(last, k + (-k) % ref_every)
        elif self.regenerator is not None:   # the C ticks stop where a trigger may fire (set_wake)
            horizon = self._horizon_time()
            if horizon < math.inf:   # and at the last reference tick starting before this
                ahead = max(0, math.floor((horizon - self.d.time) / self.timing.control_period))
                target = k + ahead - (k + ahead) % ref_every
                last = min(last, target if target >= k else k + (-k) % ref_every)
        self.ticks.set_checks([self.steps.in_contact[s] for s in SIDES], not self.summary["fell"],
                              self.nan_since is not None)
        count, ran = last - k + 1, 0
        while True:
            ran += self.ticks.advance(count - ran, self.pushes.next_time)
            if getattr(self.ticks, "events", 0) != EVENT_CAPTURE:   # (Python ticks: none)
                break
            self.recorder.flush()   # that tick wants nothing else: on to the next
        self.next_tick += ran
        return ran

    # ---- the checks of each tick seen ------------------------------------------------------
    def _unstable(self, t: float) -> bool:
        """Whether MuJoCo has reported, in the tick at ``t`` [s], a warning after which its data
        are no longer the simulation (then recorded as a fall); logs the other warnings."""
        counts = self.warnings.tolist()
        if counts == self.warning_counts:   # usual: no counter moved
            return False
        names = [name for i, name in _UNSTABLE_WARNINGS if counts[i] > self.warning_counts[i]]
        self.warning_counts = counts
        if not names:
            log.warning("MuJoCo warning at %.3f s (counters %s)", t, counts)
            return False
        # MuJoCo has reset or zeroed what it could not integrate: the state is gone
        self.sim_end = t + self.timing.control_period
        reason = f"simulation unstable (MuJoCo {', '.join(names)})"
        if not self.summary["fell"]:
            self.summary.update(fell=True, fall_time=round(self.sim_end, 6), fall_reason=reason)
        self._fault(self.sim_end, "fall", reason)
        return True

    def _check_estimate(self, state, held, com_in_sim) -> None:
        """The COM errors' maxima (until a fall; the compiled ticks take those of the ticks
        they track, ``last_tick_tracked``), and the estimator_nan faults: held sensors or a
        non-finite estimate, and the first tick after them. The true COM error takes the true
        COM (``com_in_sim``, MuJoCo's world) minus the reference (the pattern's world): it
        includes the feet's drift from their references, which the estimate's error does not."""
        summary = self.summary
        com_error, velocity = state.com_error, state.estimate.velocity_in_world
        err = math.hypot(com_error[0], com_error[1])   # estimate - reference, from the tick
        if summary["fell"] is False and not self.ticks.last_tick_tracked:
            ref = state.reference.com_in_world
            true_err = math.hypot(com_in_sim[0] - ref[0], com_in_sim[1] - ref[1])
            summary["max_com_error"] = max(summary["max_com_error"], err)
            summary["max_true_com_error"] = max(summary["max_true_com_error"], true_err)
        if held or not math.isfinite(err + velocity[0] + velocity[1]):
            summary["estimator_nan_ticks"] += 1
            if self.nan_since is None:
                self.nan_since = state.time
                self._fault(state.time, "estimator_nan",
                            f"non-finite readings of {', '.join(held)}: held at their last "
                            "finite values" if held else "non-finite COM estimate")
        elif self.nan_since is not None:
            self._fault(state.time, "estimator_nan_end", "estimator input and output finite "
                        f"again after {state.time - self.nan_since:.3f} s")
            self.nan_since = None

    def _detect_step(self, forces, ankles_in_sim) -> None:
        """A touchdown ends a step: to /step and the summary (until a fall); its position is
        the ankle's in MuJoCo's world."""
        d, steps = self.d, self.steps
        record = steps.update(d.time, forces, ankles_in_sim, self.planned.get(steps.count + 1))
        if record is not None and not self.summary["fell"]:
            self.summary["steps"].append(record.as_dict())
            self.trace.write("/step", d.time, record.as_dict())

    # ---- the checks of each reference period ------------------------------------------------
    def _may_regenerate(self, flags: int | None, t: float) -> bool:
        """Whether :meth:`Regenerator.due` may fire at ``t`` [s] given the C ticks' ``flags``
        (None: not judged): the trigger's COM-error measure at its threshold, a plan horizon
        ahead, or a policy that is asked every reference period (Regenerator.wakes)."""
        if flags is None or flags & REFERENCE_TRIGGER or not self.regenerator.wakes():
            return True
        return t >= self._horizon_time() - 1e-9

    def _horizon_time(self) -> float:
        """[s] Regenerator.horizon_from of the latest plan (kept until a regeneration changes
        the plan)."""
        latest = self.pattern.pattern
        if self._horizon[0] is not latest:
            self._horizon = (latest, self.regenerator.horizon_from(latest))
        return self._horizon[1]

    def _regenerate(self, state) -> None:
        """Regenerates the pattern if the regenerator's trigger fires: the new one runs from
        ``latency`` on, blended, and re-times the pushes by step; a failure is a fault."""
        est, pattern, regenerator = state.estimate, self.pattern, self.regenerator
        velocity_error = est.velocity_in_world[:2] - state.reference.com_velocity_in_world[:2]
        reason = regenerator.due(state.time, state.com_error, pattern.pattern, velocity_error,
                                 est.velocity_in_world)
        if reason is None:
            return
        outcome = regenerator.regenerate(state.time, pattern.pattern, est.position_in_world,
                                         est.velocity_in_world, reason,
                                         state.zmp_measured_in_world, state.foot_force)
        if outcome is None:
            return
        rec = outcome.record
        self.summary["regenerations"].append(rec)
        # no wall-clock time in the trace (module docstring)
        self.trace.write("/regeneration", state.time, {**rec, **dict.fromkeys(WALL_CLOCK_FIELDS)})
        if rec["total_time_ms"] > self.budget_ms:
            message = (f"regeneration took {rec['total_time_ms']:.1f} ms of wall time "
                       f"(solve {rec['solve_time_ms']:.1f} ms), more than the "
                       f"{self.budget_ms:g} ms regeneration.latency it is simulated with; "
                       "results unaffected")
            log.warning("solver_slow at %.3f s: %s", state.time, message)
            self.summary["wall_clock_faults"].append(
                {"time": rec["time"], "kind": "solver_slow", "message": message})
        if outcome.pattern is not None:
            rc = self.scenario.regeneration
            pattern.switch(outcome.pattern, state.time + rc.latency, rc.blend_time)
            self.ticks.set_pattern(pattern, self.d.time)
            self.planned.update({fs.index: fs.duration for fs in outcome.pattern.footsteps})
            self.pushes.retime(pattern.footsteps)
        else:
            self._fault(state.time, *outcome.fault)

    def _reference_period(self, state, tick_index, com_in_sim, ankles_in_sim, forces,
                          flags: int | None = None) -> None:
        """The hooks, the state topics, and the fall check (a fall stops the run FALL_GRACE
        later). ``flags``: what the C ticks judged at this tick (CompiledTicks.reference_flags;
        they have also filled ``subtree_linvel`` then); None: everything is done here."""
        d, summary = self.d, self.summary
        if self.reference_hook is not None:
            self.reference_hook(state.time, self.pattern.pattern, self.regenerator,
                                state.estimate)
        if self.state_hook is not None:
            # a hook may report external pushes it applied (the live viewer's mouse)
            for event, force, body in self.state_hook(state, self.loop) or ():
                self._record_push(state.time, push_message(event, force, body),
                                  external_push_entry(state.time, force, body)
                                  if event == "start" else None)
        if flags is None:   # MuJoCo fills subtree_linvel only on demand: for /com/true and
            mujoco.mj_subtreeVel(self.loop.m, d)   # the estimate's error (else the C ticks did)
        self.recorder.write(state, d, com_in_sim, ankles_in_sim, forces)
        if not summary["fell"]:
            if self.ticks.estimate_error is None or not self.ticks.last_tick_tracked:
                self._estimate_error(state, d, com_in_sim)   # else summed by the C ticks
            may_fall = flags is None or bool(flags & REFERENCE_FALL)
            reason = self.falls.check(d) if may_fall else None
            if reason is not None:
                summary.update(fell=True, fall_time=round(d.time, 6), fall_reason=reason)
                self._fault(d.time, "fall", reason)
                self.stop_tick = min(self.n_ticks,
                                     tick_index + round(FALL_GRACE / self.timing.control_period))

    def _estimate_error(self, state, d, com_in_sim) -> None:
        """The estimate's horizontal error against the true COM, at a reference tick before a
        fall (summed into ``summary.json``'s ``estimate_error`` by :meth:`finish`).

        Velocity: against MuJoCo's COM velocity (``subtree_linvel``, computed for this
        reference tick by :meth:`_reference_period`). Position: against the true COM moved into the estimator's frame, the pattern's
        world, by the measured ZMP: the COM relative to the centre of pressure on the floor is
        the same in both worlds (``com_in_sim + zmp_measured_in_world - zmp_in_sim``; the
        sensors' torque noise shifts both ZMPs alike), so neither the feet's drift from their
        references nor a stance foot rolling about its edge counts as an error of the estimate
        (``max_true_com_error`` has the drift). Ticks with no foot loaded are left out. The true
        state is the one after this tick's physics, one physics step after what the tick read:
        ~0.1 mm and ~1 mm/s at these speeds and accelerations, below what is measured here."""
        if state.zmp_measured_in_world is None:
            return
        # floats, not 2-vectors (called 100 times a simulated second)
        (mx, my), (sx, sy) = state.zmp_measured_in_world.tolist(), state.zmp_in_sim.tolist()
        (cx, cy), (ex, ey) = com_in_sim[:2].tolist(), state.estimate.position_in_world[:2].tolist()
        (vx, vy), (tx, ty) = (state.estimate.velocity_in_world[:2].tolist(),
                              d.subtree_linvel[self.pelvis_id][:2].tolist())
        position = math.hypot(ex - (cx + (mx - sx)), ey - (cy + (my - sy)))
        velocity = math.hypot(vx - tx, vy - ty)
        if not math.isfinite(position + velocity):
            return   # the estimator_nan fault counts those ticks
        e = self.estimate_error
        e[0] += position * position
        e[1] = max(e[1], position)
        e[2] += velocity * velocity
        e[3] = max(e[3], velocity)
        e[4] += 1

    # ---- records ---------------------------------------------------------------------------
    def _record_push(self, time: float, message: dict, entry: dict | None) -> None:
        self.trace.write("/push", time, message)
        if entry is not None:
            self.summary["pushes"].append(entry)

    def _fault(self, time: float, kind: str, message: str) -> None:
        # every fault goes to the trace and the summary; the console gets the first few of
        # each kind (a pushed run can fail ~40 regenerations in a row), the rest at DEBUG
        count = self.logged.get(kind, 0)
        self.logged[kind] = count + 1
        if count < MAX_LOGGED_FAULTS or kind == "fall":
            log.warning("%s at %.3f s: %s", kind, time, message)
            if count == MAX_LOGGED_FAULTS - 1 and kind != "fall":
                log.warning("further %s faults are in the trace and summary.json only", kind)
        else:
            log.debug("%s at %.3f s: %s", kind, time, message)
        self.trace.write("/fault", time, {"kind": kind, "message": message})
        self.summary["faults"].append({"time": round(time, 6), "kind": kind, "message": message})

    def finish(self) -> dict:
        """Completes the summary, closes the trace, writes summary.json; returns the summary."""
        summary, ticks = self.summary, self.ticks
        summary["sim_time"] = round(self.sim_end, 6)
        summary["wall_time"] = round(wallclock.perf_counter() - self.wall_start
                                     - (cbuild.compile_time() - self.compile_start), 3)
        # the compiled ticks track the maxima over the ticks this loop does not see
        max_err, max_true_err = ticks.maxima
        summary["max_com_error"] = round(max(summary["max_com_error"], max_err), 6)
        summary["max_true_com_error"] = round(max(summary["max_true_com_error"], max_true_err), 6)
        summary["planned_steps"] = len(self.pattern.footsteps)
        summary["ik_unreachable_ticks"] = ticks.ik_unreachable_ticks
        summary["loop"] = ticks.backend   # "compiled" or "python" (gaitregen.compiled)
        summary["backends"] = backend.ran(ticks, self.multibody, self.preview, self.regenerator)
        total_p2, max_p, total_v2, max_v, n = self.estimate_error
        compiled = ticks.estimate_error   # the C ticks' sums, over the reference ticks they ran
        if compiled is not None:
            total_p2, max_p = total_p2 + compiled[0], max(max_p, compiled[1])
            total_v2, max_v, n = total_v2 + compiled[2], max(max_v, compiled[3]), n + compiled[4]
        summary["estimate_error"] = {   # gaitregen.experiment Experiment._estimate_error
            "position_rms": round(math.sqrt(total_p2 / n), 6) if n else None,   # [m]
            "position_max": round(max_p, 6) if n else None,                     # [m]
            "velocity_rms": round(math.sqrt(total_v2 / n), 6) if n else None,   # [m/s]
            "velocity_max": round(max_v, 6) if n else None,                     # [m/s]
            "samples": n}
        summary["foot_bounces"] = self.steps.bounces
        summary["lift_off_chatter"] = self.steps.chatter
        self.summary = summary = _json_safe(summary)
        self.trace.close()
        if self.out_dir is not None:
            (self.out_dir / "summary.json").write_text(
                json.dumps(summary, indent=2, allow_nan=False) + "\n")
        return summary


class _NoTrace:
    """The trace and state recorder of a summary-only run: every record dropped."""

    def write(self, *_) -> None:
        pass

    def close(self) -> None:
        pass


_NO_TRACE = _NoTrace()


def _metadata(scenario: Scenario, robot: Robot) -> dict:
    """The trace's metadata: the scenario (name, path, resolved TOML), versions, joint names."""
    return {
        "scenario": {"name": scenario.name, "path": scenario.source_path,
                     "toml": scenario.to_toml()},
        "gaitregen": {"version": gaitregen.__version__, "model_sha256": model_hash(),
                      "mujoco": mujoco.__version__, "seed": str(scenario.seed)},
        "joints": {"names": json.dumps(list(robot.actuator_names))},
    }


def _new_summary(scenario: Scenario) -> dict:
    """The summary before the first tick (Experiment fills it in, :meth:`Experiment.finish`
    completes it)."""
    return {"scenario": scenario.name, "seed": scenario.seed, "fell": False, "fall_time": None,
            "fall_reason": None, "sim_time": 0.0, "wall_time": 0.0, "steps": [], "pushes": [],
            "regenerations": [], "max_com_error": 0.0, "max_true_com_error": 0.0,
            "faults": [], "wall_clock_faults": [], "estimator_nan_ticks": 0,
            "realism": realism_settings(scenario)}


def realism_settings(scenario: Scenario) -> dict:
    """The realism settings that were on (docs/results.md "Sensors, model error and delay"):
    the sensor magnitudes if ``sensors.noise``, ``delay_ticks`` if not 0, the model errors that
    differ from their defaults; empty for the ideal robot."""
    from dataclasses import asdict, fields

    from gaitregen.scenario import ModelErrorConfig

    settings = {}
    if scenario.estimator.model != "exact":
        settings["estimator_model"] = scenario.estimator.model
    if scenario.estimator.tilt_correction not in ("auto", "none"):   # set explicitly
        settings["estimator_tilt_correction"] = scenario.estimator.tilt_correction
    if scenario.sensors.noise:
        settings["sensors"] = asdict(scenario.sensors)
    if scenario.controller.delay_ticks:
        settings["delay_ticks"] = scenario.controller.delay_ticks
    nominal = ModelErrorConfig()
    changed = {f.name: getattr(scenario.model_error, f.name) for f in fields(nominal)
               if getattr(scenario.model_error, f.name) != getattr(nominal, f.name)}
    if changed:
        settings["model_error"] = {k: list(v) if isinstance(v, tuple) else v
                                   for k, v in changed.items()}
    return settings


def _json_safe(value):
    """``value`` with every non-finite float as None (JSON has no NaN)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {key: _json_safe(v) for key, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


SENSOR_FIELDS = ("imu_quat_true", "imu_quat_measured", "encoders_true", "encoders_measured",
                 "foot_force_true", "foot_force_measured")
"""/sensors' fields, in the order _StateRecorder fills them (true and measured readings)."""


def state_topics(joints: int, sensors: bool = False) -> list[tuple[str, dict]]:
    """The state topics written every reference tick and their fields -> width (a number of
    floats, 0 for one float, ``str`` for text): what :class:`_StateRecorder` fills, ``joints``
    wide where per joint; ``/sensors`` only with the sensor noise on."""
    vec3, vec2 = {"position": 3, "velocity": 3}, {"position": 2}
    topics = [
        ("/com/reference", vec3), ("/com/estimate", vec3), ("/com/true", vec3),
        ("/zmp/reference", vec2), ("/zmp/measured", vec2),
        ("/feet", {"left_reference": 3, "right_reference": 3, "left_measured_in_sim": 3,
                   "right_measured_in_sim": 3, "support": str, "left_force": 0,
                   "right_force": 0}),
        ("/controller", {"zmp_modified": 2, "pelvis_shift": 2, "com_error": 2}),
        ("/joints", {"link_position": joints, "motor_position": joints, "spring_torque": joints,
                     "motor_torque": joints}),
    ]
    if sensors:
        topics.append(("/sensors", dict(zip(SENSOR_FIELDS, (4, 4, joints, joints, 2, 2)))))
    return topics


class _StateRecorder:
    """The state topics of every reference tick, written as one ``StateFrame`` (trace.py):
    the bytes ``trace.write`` of each topic in turn and ``write_body_poses`` would write."""

    def __init__(self, trace: TraceWriter, robot: Robot, bodies: list[str], sensors=False):
        """sensors: write /sensors too (sensors.noise on: the true and measured readings)."""
        self._sensors = sensors
        self._trace = trace
        self._frame = frame = trace.state_frame(
            state_topics(len(robot.actuator_names), sensors), bodies)
        self._slot = {(topic, field): frame.slot(topic, field) for topic, field in [
            ("/com/reference", "position"), ("/com/reference", "velocity"),
            ("/com/estimate", "position"), ("/com/estimate", "velocity"),
            ("/com/true", "position"), ("/com/true", "velocity"),
            ("/zmp/reference", "position"), ("/zmp/measured", "position"),
            ("/feet", "left_reference"), ("/feet", "right_reference"),
            ("/feet", "left_measured_in_sim"), ("/feet", "right_measured_in_sim"),
            ("/feet", "left_force"), ("/feet", "right_force"),
            ("/controller", "zmp_modified"), ("/controller", "pelvis_shift"),
            ("/controller", "com_error"), ("/joints", "link_position"),
            ("/joints", "motor_position"), ("/joints", "spring_torque"),
            ("/joints", "motor_torque")]}
        self._sensor_slots = ([frame.slot("/sensors", field) for field in SENSOR_FIELDS]
                              if sensors else [])
        # /sensors' fields side by side in SENSOR_FIELDS' order (the frame's layout): the
        # readings go in as one array (SensorReadings.packed; ~3 us a frame less than field
        # by field)
        slots = self._sensor_slots
        side_by_side = all(a.stop == b.start for a, b in itertools.pairwise(slots))
        self._sensor_span = (frame.values[slots[0].start:slots[-1].stop]
                             if slots and side_by_side else None)
        self._robot = robot
        self._poses = frame.poses
        self._ticks = None   # the compiled ticks capturing the frames' inputs (capture)
        self._rows = None    # their rows' writer (capture)

    def write(self, state, d, com_in_sim, ankles_in_sim, forces) -> None:
        """One reference tick: ``state`` (the pattern's world), the true COM and ankles
        (MuJoCo's world, [m]) and the vertical foot forces [N] by side; ``d.subtree_linvel``
        computed for this tick. While the compiled ticks capture (:meth:`capture`), ``state``
        is their last tick's and ``d`` as it left: its row is gathered now and written with
        those waiting."""
        if self._ticks is not None:
            if not self._ticks.capture_now():   # full: write those waiting first
                self.flush()
                self._ticks.capture_now()
            if round(state.time * 1e9) >= self._trace.closing_time_ns:
                self.flush()   # this frame closes the open chunk: what a kill loses as before
            return
        robot, slot, v = self._robot, self._slot, self._frame.values
        ref, est = state.reference, state.estimate
        v[slot["/com/reference", "position"]] = ref.com_in_world
        v[slot["/com/reference", "velocity"]] = ref.com_velocity_in_world
        v[slot["/com/estimate", "position"]] = est.position_in_world
        v[slot["/com/estimate", "velocity"]] = est.velocity_in_world
        v[slot["/com/true", "position"]] = com_in_sim
        v[slot["/com/true", "velocity"]] = d.subtree_linvel[robot.pelvis_body_id]
        v[slot["/zmp/reference", "position"]] = ref.zmp_reference_in_world
        measured = state.zmp_measured_in_world is not None
        if measured:
            v[slot["/zmp/measured", "position"]] = state.zmp_measured_in_world
        v[slot["/feet", "left_reference"]] = ref.l_ankle_in_world
        v[slot["/feet", "right_reference"]] = ref.r_ankle_in_world
        v[slot["/feet", "left_measured_in_sim"]] = ankles_in_sim["left"]
        v[slot["/feet", "right_measured_in_sim"]] = ankles_in_sim["right"]
        v[slot["/feet", "left_force"]] = forces["left"]
        v[slot["/feet", "right_force"]] = forces["right"]
        fb = state.feedback
        if fb is not None:
            v[slot["/controller", "zmp_modified"]] = fb.zmp_modified_in_world
            v[slot["/controller", "pelvis_shift"]] = fb.pelvis_shift
            v[slot["/controller", "com_error"]] = fb.com_error
        else:
            v[slot["/controller", "zmp_modified"]] = ref.zmp_reference_in_world
            v[slot["/controller", "pelvis_shift"]] = 0.0
            v[slot["/controller", "com_error"]] = state.com_error
        link, motor, spring, torque = robot.joint_readings(d)   # at the sensors' instant
        v[slot["/joints", "link_position"]] = link
        v[slot["/joints", "motor_position"]] = motor
        v[slot["/joints", "spring_torque"]] = spring
        v[slot["/joints", "motor_torque"]] = torque
        poses = self._poses   # the robot's bodies, on /tf (foxglove.FrameTransform), MuJoCo's
        end = robot.robot_body_count + 1
        poses[:, :3] = d.xpos[1:end]
        poses[:, 3:6] = d.xquat[1:end, 1:]
        poses[:, 6] = d.xquat[1:end, 0]
        present = (True, True, True, True, measured, True, True, True)
        if self._sensors:   # the readings' fields, in SensorReadings' order
            if self._sensor_span is not None:
                self._sensor_span[:] = state.readings.packed()
            else:
                for where, value in zip(self._sensor_slots, state.readings):
                    v[where] = value
            present += (True,)
        self._frame.write(state.time, present, (_SUPPORT[int(ref.support)],))

    CAPTURE_ROWS = 64   # reference ticks the compiled ticks gather before returning (0.64 s)

    def capture(self, ticks) -> bool:
        """Have ``ticks`` gather what :meth:`write` reads at the reference ticks they run
        through (CompiledTicks.set_capture), for :meth:`flush` to write: the same frames, from
        the same floats, without a return to Python each. Returns whether they do (the Python
        ticks cannot: every reference tick is then written by :meth:`write`).

        A captured row is laid out as the frame's :attr:`StateFrame.values` (each number
        gathered where the frame reads it), then the inputs of the fields computed here."""
        if not hasattr(ticks, "set_capture"):
            return False
        robot, frame, slot = self._robot, self._frame, self._slot
        size = frame.values.size
        sources = [("zero", 0)] * size   # the frame's time slots and computed fields: set later
        reference = OUT["reference"].start

        def put(where, array, indices) -> None:
            positions = (range(where.start, where.stop) if isinstance(where, slice)
                         else np.asarray(where).ravel().tolist())
            indices = [int(i) for i in indices]
            if len(positions) != len(indices):
                raise ValueError(f"state frame: {len(positions)} values from {len(indices)}")
            for position, index in zip(positions, indices):
                sources[position] = (array, index)

        def out(name):
            return range(OUT[name].start, OUT[name].stop)

        def row(name):
            return range(reference + ROW[name].start, reference + ROW[name].stop)

        def body(body_id):
            return range(3 * body_id, 3 * body_id + 3)
        nu = robot.mj_model.nu
        put(slot["/com/reference", "position"], "out", row("com_in_world"))
        put(slot["/com/reference", "velocity"], "out", row("com_velocity_in_world"))
        put(slot["/com/estimate", "position"], "out", out("position"))
        put(slot["/com/estimate", "velocity"], "out", out("velocity"))
        put(slot["/com/true", "position"], "subtree_com", body(robot.pelvis_body_id))
        put(slot["/com/true", "velocity"], "subtree_linvel", body(robot.pelvis_body_id))
        put(slot["/zmp/reference", "position"], "out", row("zmp_reference_in_world"))
        put(slot["/zmp/measured", "position"], "out", out("zmp_measured_in_world"))
        put(slot["/feet", "left_reference"], "out", row("l_ankle_in_world"))
        put(slot["/feet", "right_reference"], "out", row("r_ankle_in_world"))
        put(slot["/feet", "left_measured_in_sim"], "xpos", body(robot.foot_body_id["left"]))
        put(slot["/feet", "right_measured_in_sim"], "xpos", body(robot.foot_body_id["right"]))
        put(slot["/feet", "left_force"], "out", out("foot_force")[:1])
        put(slot["/feet", "right_force"], "out", out("foot_force")[1:])
        put(slot["/controller", "com_error"], "out", out("com_error"))
        if ticks.loop.config.feedback_enabled:   # else as write() without a FeedbackOutput
            put(slot["/controller", "zmp_modified"], "out", out("zmp_modified"))
            put(slot["/controller", "pelvis_shift"], "out", out("pelvis_shift"))
        else:
            put(slot["/controller", "zmp_modified"], "out", row("zmp_reference_in_world"))
        put(slot["/joints", "link_position"], "sensordata", robot.link_encoder_adr)
        put(slot["/joints", "motor_torque"], "actuator_force", range(nu))
        if robot.motor_encoder_adr is not None:
            put(slot["/joints", "motor_position"], "sensordata", robot.motor_encoder_adr)
        end = robot.robot_body_count + 1
        tf = (np.arange(frame.poses.size) + size - frame.poses.size).reshape(frame.poses.shape)
        put(tf[:, :3], "xpos", range(3, 3 * end))
        xquat = np.arange(4, 4 * end).reshape(-1, 4)
        put(tf[:, 3:6], "xquat", xquat[:, 1:].ravel())
        put(tf[:, 6], "xquat", xquat[:, 0])
        if self._sensors:
            put(np.concatenate([np.arange(where.start, where.stop)
                                for where in self._sensor_slots]),
                "out", ticks.readings_out_index)
        extra = {}   # after the frame's values: what flush needs besides them

        def append(name, array, indices) -> None:
            start = len(sources)
            sources.extend((array, int(i)) for i in indices)
            extra[name] = slice(start, len(sources))
        append("time", "out", out("time"))
        append("support", "out", out("support"))
        append("zmp_valid", "out", out("zmp_valid"))
        if robot.motor_encoder_adr is None:   # the servo model's activation (joint_readings)
            append("ctrl", "ctrl", range(nu))
            append("act_dot", "act_dot", range(nu))
        # the frames are written from the rows by the compiled writer (trace.RowWriter): the
        # time, the support and the ZMP flag columns give each frame's time and shape; the
        # fields computed here, in this order: the servo model's motor position
        # (Robot.joint_readings), then the spring torque k (motor - link), or the motor's
        # torque where there is no spring
        columns = {name: range(s.start, s.stop) for name, s in slot.items()}
        motor, link = columns["/joints", "motor_position"], columns["/joints", "link_position"]
        spring, torque = columns["/joints", "spring_torque"], columns["/joints", "motor_torque"]
        ops = []
        if robot.motor_encoder_adr is None:
            timeconst = robot.mj_model.actuator_dynprm[:, 0]
            ops += [("minus_scaled", out, a, b, float(w)) for out, a, b, w in zip(
                motor, range(extra["ctrl"].start, extra["ctrl"].stop),
                range(extra["act_dot"].start, extra["act_dot"].stop), timeconst)]
        stiffness = robot.spring_stiffness
        ops += [("scaled_difference", out, a, b, float(w))
                for out, a, b, w in zip(spring, motor, link, stiffness)]
        ops += [("copy", out, a, 0, 0.0)
                for out, a, k in zip(spring, torque, stiffness) if not k > 0.0]
        tail = (True,) if self._sensors else ()
        self._rows = frame.row_writer(
            ticks.library, time=extra["time"].start, support=extra["support"].start,
            flag=extra["zmp_valid"].start,
            present={flag: (True, True, True, True, flag, True, True, True) + tail
                     for flag in (False, True)},
            strings=[(_SUPPORT[side],) for side in range(len(_SUPPORT))], ops=ops)
        ticks.set_capture(sources, self.CAPTURE_ROWS)
        self._ticks = ticks
        self._trace.before_write = self.flush   # the frames waiting go first: the file's order
        return True

    def flush(self) -> None:
        """Write the frames the compiled ticks captured since the last call (:meth:`capture`),
        in tick order: the values :meth:`write` would have put in each. Called by the trace
        before any other record is written and when it closes, and when the capture is full.
        An interrupt (KeyboardInterrupt) may stop the writing at any frame: those written are
        counted, and the close's flush writes the rest."""
        ticks = self._ticks
        if ticks is None:
            return
        rows = ticks.captured()
        writer = self._rows
        if len(rows) > writer.written:
            writer.write(rows)
        if writer.written >= len(rows):
            with signals_held():   # both or neither: a later flush would skip rows
                ticks.clear_capture()
                writer.restart()
        ticks.set_capture_deadline(self._trace.closing_time_ns)
