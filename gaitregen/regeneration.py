"""Online gait regeneration (Kryczka et al., IROS 2015, Sec. II-B).

When the estimated COM leaves the pattern by more than a threshold, the regenerator

1. takes the estimated COM state relative to the present stance ankle and the references of the
   running pattern (COM relative to the next two supports at the foot exchanges, present step
   length, forward velocity at the start of the second step, lateral velocity after two steps);
2. asks the step-adjustment method (``regeneration.method``, :mod:`gaitregen.methods`; the
   paper's: eqs. (1)-(14) of :mod:`gaitregen.optimizer`) for the remaining time of the present
   step ``T0``, the next two step times ``T1``, ``T2``, the present step length ``x_SL`` and the
   next two lateral footsteps (eq. (7) for the paper's);
3. re-plans the footsteps from now on: the present swing lands at ``(x_stance + x_SL, foot1_y)``
   after ``T0``, the next one at ``foot2_y`` (sagittally one commanded step length further, which
   keeps the terminal velocity of the optimisation), then the remaining steps of the commanded gait
   at ``T_ref`` and their commanded lateral positions, ending standing (the paper's safety rule);
   every one of them within ``min_step_width`` .. ``max_step_width`` of the footstep before it
   (:func:`feasible_y`), and each regeneration's record lists them
   (``planned_footsteps_in_world``);
4. rebuilds the ZMP reference for the new timing and runs the preview control with the multi-body
   model in the loop, initialised from the estimated COM (paper Sec. II-B);
5. hands the new pattern to :class:`gaitregen.pattern.RunningPattern`, which switches to it
   after the compute latency and blends old into new over ``blend_time`` (paper: 150 ms).

With sagittal re-planning, ``sagittal_deviation = "sole"`` (the default) makes the trigger and
steps 1 and 4 see only the part of the sagittal DCM deviation beyond the stance sole's heel or
toe, which the ankle holds (:func:`sagittal_capture_room`, :meth:`Regenerator._planned_com`),
and re-plans the sagittal step only when there is such a part (the sagittal references kept
otherwise, :meth:`Regenerator._sagittal_active`): the compliant robot's phase-locked +-13 mm
sagittal error is no divergence; ``"sole_always"`` re-plans it at every regeneration, ``"raw"``
keeps the paper's estimate (docs/results.md "The step-adjustment methods").

A regenerated plan ends standing after ``EXTRA_STEPS`` commanded steps (the paper's safety rule);
when it is about to run out while the commanded gait goes on, a ``"horizon"`` regeneration
extends it. That is no response to a disturbance (the COM error is below the threshold, so the
paper would not regenerate): with ``extension = "keep"`` it keeps the present and the next
step's timing and footsteps as planned, appends the commanded gait, and continues the COM
reference from the running pattern's own state instead of the estimate. Re-optimising there
(``"replan"``) makes the LIP answer the ordinary tracking error of the compliant robot at the
foot exchange (a few cm/s of lateral velocity) with a step 0.15-0.28 s shorter, and a push that
then comes early in that short step is fatal (docs/results.md).

Timeline of a step in the LIP sense: step ``i`` runs from the foot exchange in the middle of the
double support before its lift-off to the exchange in the middle of the double support after its
touchdown (the convention of :mod:`gaitregen.pattern`). ``T0`` is measured to the next exchange.

No regeneration happens before the first step's exchange, after the last step's touchdown, or
within ``freeze_time`` before a planned touchdown until the exchange that follows it (the landing
target and the present timing are frozen then).

Faults: :meth:`Regenerator.regenerate` never raises for what the solver or the pattern
build does. A solver that raises, reports success with non-finite numbers, or uses
``max_iterations`` iterations or more counts as failed like one that reports failure, and so
does a new pattern with non-finite samples; the outcome then has no pattern (the loop keeps the
last one) and names the fault (``RegenerationOutcome.fault``, kinds in ``FAULT_KINDS``). The
record holds no NaN (JSON ``null`` instead) and its two wall-clock fields, ``solve_time_ms`` and
``total_time_ms``, are the only values that differ between two runs of the same scenario.
"""

from __future__ import annotations

import bisect
import dataclasses
import logging
import math
import time as wallclock
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from gaitregen import pattern_kernel
from gaitregen.contacts import TOUCHDOWN_FORCE
from gaitregen.lip import GRAVITY
from gaitregen.methods import MethodSetup, StepContext, StepPlan, build_method
from gaitregen.pattern import (
    MULTIBODY_PASSES,
    SAMPLED_FIELDS,
    DeferredMultibody,
    Footstep,
    GaitParameters,
    GaitPattern,
    _correct_multibody_zmp,
    _match_multibody_com,
    ankle_trajectories,
    support_phases,
    zmp_reference_trajectory,
)

if TYPE_CHECKING:
    from gaitregen.model import RobotDescription
    from gaitregen.scenario import RegenerationConfig

log = logging.getLogger("gaitregen")

EXTRA_STEPS = 2  # commanded steps planned after the optimised three (paper II-B: "more than 3
#                  steps with gait ending in standing position"; 2 assumed, the fewest that leave
#                  a closing step after the optimised ones)

# ---- sagittal: the deviation the sole absorbs ---------------------------------------------------
SAGITTAL_COP_MARGIN = 0.0  # [m] sole length kept back at toe and heel: none, measured. The COM
#                   feedback alone (regeneration off) holds a sagittal DCM deviation up to the
#                   heel edge: push_stepping, backward at phase 0.6, 65 N survived with the
#                   deviation down to -73 mm, 70 N fell after -110 mm; at 0.3, 85 N survived at
#                   -63 mm, 90 N fell after -78 mm; push_walking 0.6: 85 N at -74 mm survived, 90 N
#                   fell after -118 mm (seed 0, the servo model with free springs). The
#                   ordinary phase-locked deviation of the unpushed runs (seed 0, regeneration off,
#                   t > 2 s) spans -29..+35 mm (com_feedback), -35..+40 mm (walk 0.04 m/s),
#                   -48..+46 mm (walk 0.1 m/s): 22 mm inside the heel edge at worst


def sagittal_capture_room(robot: RobotDescription) -> tuple[float, float]:
    """(backward, forward) [m]: how far the sagittal DCM may deviate from the pattern's and the
    stance ankle still hold it, on ``robot``'s sole (its heel and toe from the ankle, 0.07 and
    0.13 m for COMAN). The pattern's ZMP reference is at the stance ankle in single
    support (:func:`gaitregen.pattern.zmp_reference_trajectory`); the deviation of the DCM
    ``xi = x + xd / omega`` from the pattern's obeys ``d(dxi)/dt = omega (dxi - dp)`` with
    ``dp`` the CoP's offset from the reference, so a CoP held at ``dp = dxi`` stops it and one
    beyond brings it back: any ``dxi`` the sole reaches (less ``SAGITTAL_COP_MARGIN``) needs no
    other step, however long the step has left; at the next exchange the next sole offers the
    same room.
    In double support the support polygon spans both feet, so the room is larger there."""
    return robot.sole_heel - SAGITTAL_COP_MARGIN, robot.sole_toe - SAGITTAL_COP_MARGIN


def sagittal_excess(dcm_deviation: float, room: tuple[float, float]) -> float:
    """The part of a sagittal DCM deviation [m] beyond the capture ``room`` (backward, forward)
    [m], signed; 0 inside it."""
    backward, forward = room
    if dcm_deviation > forward:
        return dcm_deviation - forward
    if dcm_deviation < -backward:
        return dcm_deviation + backward
    return 0.0


# ---- step phase bookkeeping ------------------------------------------------------------------
def exchange_times(pattern: GaitPattern) -> list[tuple[float, float]]:
    """(start, end) of every footstep's LIP step: mid double support before and after it."""
    t_ds = pattern.parameters.double_support_time
    return [(fs.start_time - 0.5 * t_ds, fs.touchdown_time + 0.5 * t_ds)
            for fs in pattern.footsteps]


@dataclass(frozen=True)
class PresentStep:
    """Where in the plan the robot is at time ``t``."""

    position: int            # index into pattern.footsteps of the present (LIP) step
    footstep: Footstep
    exchange_start: float    # [s] LIP step start (mid double support before lift-off)
    exchange_end: float      # [s] LIP step end (mid double support after touchdown)


def present_step(pattern: GaitPattern, t: float) -> PresentStep | None:
    """The LIP step ``t`` [s] lies in, or None (before the first, after the last).

    Bisection: the steps of a plan follow one another, so their starts and ends both increase;
    the first step ending after ``t`` is then the only candidate (O(log n): called every
    reference period, and an hour's plan has 3600 steps).
    """
    steps = pattern.footsteps
    half = 0.5 * pattern.parameters.double_support_time
    i = bisect.bisect_right(steps, t, key=lambda fs: fs.touchdown_time + half)
    if i < len(steps):
        fs = steps[i]
        start, end = fs.start_time - half, fs.touchdown_time + half
        if start <= t < end:
            return PresentStep(i, fs, start, end)
    return None


def frozen_reason(pattern: GaitPattern, t: float, freeze_time: float,
                  min_remaining: float = 0.0, foot_force=None) -> str | None:
    """Why no regeneration may start at ``t`` (None if it may).

    ``freeze_time`` [s] before the planned touchdown the landing target is frozen.
    ``min_remaining`` [s]: closer to the exchange than this no regeneration starts (the
    ``"freeze"`` late policy passes eq. (4)'s lower bound of ``T0``); 0 under the ``"lengthen"``
    policy, which still regenerates there with ``T0`` bounded below by the planned remaining time
    (keep or lengthen the present step, the remedy for a late push toward the stance foot;
    :meth:`Regenerator.late_policy`).
    ``foot_force``: the measured vertical forces (left, right) [N] under the ``"measured"``
    touchdown policy, None under ``"planned"``: no plan pivots about the present step's stance
    foot before the robot stands on it alone, that foot carrying ``contacts.TOUCHDOWN_FORCE``
    or more and the other less (:meth:`Regenerator.touchdown_policy`). Nominally that is the
    lift-off, half a double support after the exchange; after a late push toward the stance
    foot the landing and the lift-off come up to 0.15 s late.
    """
    present = present_step(pattern, t)
    if present is None:
        return "not stepping"
    if present.position + 1 >= len(pattern.footsteps):
        return "last step"
    if t > present.footstep.touchdown_time - freeze_time:
        return "touchdown freeze"
    if present.exchange_end - t < min_remaining:
        return "remaining time below the T0 bound"
    if foot_force is not None:
        left = present.footstep.stance_foot == "left"
        stance, swing = (float(f) for f in (foot_force if left else foot_force[::-1]))
        if not stance >= TOUCHDOWN_FORCE:   # NaN (a held sensor) counts as not landed
            return "stance foot not landed"
        if not swing < TOUCHDOWN_FORCE:
            return "swing foot still loaded"
    return None


# ---- the regenerator -------------------------------------------------------------------------
WALL_CLOCK_FIELDS = ("solve_time_ms", "total_time_ms")
"""The record's wall-clock fields [ms]: machine-dependent, kept out of the trace."""

FAULT_KINDS = {
    "solver_failed": "the solver reported failure (status says why)",
    "solver_nan": "the solver returned non-finite numbers",
    "solver_input_nan": "the optimisation's input (the COM estimate) was not finite",
    "solver_exception": "the solver raised an exception",
    "solver_iteration_limit": "the solver used regeneration.max_iterations iterations or more",
    "pattern_failed": "the new pattern could not be built or is not finite",
}
"""/fault kinds of a failed regeneration -> meaning; the last pattern is kept for all."""

# status prefix -> kind (statuses written here and by gaitregen.optimizer); first match wins
_STATUS_KINDS = (("solver raised", "solver_exception"), ("non-finite input", "solver_input_nan"),
                 ("non-finite", "solver_nan"), ("iteration limit", "solver_iteration_limit"),
                 ("pattern build failed", "pattern_failed"))


def fault_kind(status: str) -> str:
    """The ``FAULT_KINDS`` key of a failed regeneration's status."""
    return next((kind for prefix, kind in _STATUS_KINDS if status.startswith(prefix)),
                "solver_failed")


@dataclass
class RegenerationOutcome:
    """One regeneration: the record for the trace and summary, and the new pattern (or None).

    ``fault``: ``(kind, message)`` when no new pattern came out (kind in ``FAULT_KINDS``).
    """

    record: dict
    pattern: GaitPattern | None
    fault: tuple[str, str] | None = None


class Regenerator:
    """Builds new patterns from the estimated COM state (paper Sec. II-B).

    Args:
        params: the commanded gait (the initial pattern's parameters).
        optimizer: a :class:`gaitregen.optimizer.StepOptimizer`, built once.
        config: the scenario's ``[regeneration]`` table.
        multibody: the multi-body model of the initial pattern; its robot's description
            (``multibody.robot.description``: mass, sole, leg) is what the regenerator and the
            method take of the robot.
        preview: the preview controller of the initial pattern (same dt and COM height).
        unconstrained: the paper's problem without width limits (``when_infeasible =
            "clamp"``), or None.
        method: the :class:`gaitregen.methods.StepAdjustment` that decides where and when the
            next steps go; None builds ``config.method`` (:func:`gaitregen.methods.build_method`).
    """

    def __init__(self, params: GaitParameters, optimizer, config: RegenerationConfig, multibody,
                 preview, commanded_steps, multibody_passes: int = MULTIBODY_PASSES,
                 unconstrained=None,
                 method=None):
        self.params = params
        self.config = config         # read where used: no copies of its fields
        self.commanded = {fs.index: fs for fs in commanded_steps}
        self.last_commanded = max(self.commanded, default=0)
        self.extra_steps = EXTRA_STEPS
        self.optimizer = optimizer
        self.unconstrained = unconstrained   # paper's problem without width limits, or None
        self.multibody = multibody
        self.robot: RobotDescription = multibody.robot.description
        self.preview = preview
        self.multibody_passes = multibody_passes
        self.omega = math.sqrt(GRAVITY / params.com_height)   # [1/s] the LIP's
        self._sagittal_now = bool(config.sagittal)   # this regeneration re-plans the sagittal step
        self.last_time = -math.inf
        self.last_success = None     # [s] trigger time of the last regeneration that succeeded
        # (time [s], COM velocity estimate (x, y) [m/s]) at the reference periods of the last
        # min_period, for state_velocity = "period_mean" (due, _planned_com)
        self._velocity_samples: list[tuple[float, float, float]] = []
        # where and when the next steps go: regeneration.method (gaitregen.methods)
        self.method = (method if method is not None else
                       build_method(MethodSetup(config, params, self.robot, optimizer,
                                                unconstrained)))
        pattern_kernel.prepare()   # its new patterns' kernel, compiled before the first one

    @property
    def late_policy(self) -> str:
        """``"lengthen"`` or ``"freeze"``: what a regeneration does with less of the present step
        left than eq. (4)'s lower bound of ``T0`` (``regeneration.late_regeneration``; its
        default ``"method"`` takes the method's ``LATE_REGENERATION``)."""
        policy = self.config.late_regeneration
        return policy if policy != "method" else self.method.LATE_REGENERATION

    def _late_min_remaining(self) -> float:
        return self.config.lower_bounds[0] if self.late_policy == "freeze" else 0.0

    @property
    def touchdown_policy(self) -> str:
        """``"planned"`` or ``"measured"``: whether the present step counts as begun at the
        plan's exchange alone, or also not before its stance foot is loaded
        (``regeneration.touchdown``; its default ``"method"`` takes the method's
        ``TOUCHDOWN``)."""
        policy = self.config.touchdown
        return policy if policy != "method" else self.method.TOUCHDOWN

    @property
    def resolve_policy(self) -> str:
        """``"trigger"`` or ``"continuous"``: how often the method is asked
        (``regeneration.resolve``; its default ``"method"`` takes the method's ``RESOLVE``)."""
        policy = self.config.resolve
        return policy if policy != "method" else self.method.RESOLVE

    @property
    def freeze_time(self) -> float:
        """[s] no plan this long before the planned touchdown: the method's ``FREEZE_TIME`` under
        its own re-solve rule (``regeneration.resolve = "method"``), else
        ``regeneration.freeze_time``; never less than the latency (a later plan would take
        effect after the touchdown)."""
        own = self.method.FREEZE_TIME if self.config.resolve == "method" else None
        return max(self.config.freeze_time if own is None else float(own), self.config.latency)

    def _frozen(self, t, pattern, foot_force) -> str | None:
        """:func:`frozen_reason` under this regenerator's policies."""
        force = foot_force if self.touchdown_policy == "measured" else None
        return frozen_reason(pattern, t, self.freeze_time, self._late_min_remaining(), force)

    # -- trigger
    def due(self, t: float, com_error_xy, pattern: GaitPattern,
            com_velocity_error_xy=None, com_velocity=None) -> str | None:
        """Why a regeneration is due at ``t`` (None if none is).

        Called every reference period; ``com_velocity``: the estimator's COM velocity [m/s]
        (world) at ``t``, kept for ``state_velocity = "period_mean"`` (:meth:`_plan_velocity`).

        ``"com_error"``: the COM error (estimate - reference, x and y [m]; only y without
        sagittal re-planning) is above the threshold (paper Sec. II-A), at most once per
        ``min_period``. Sagittally, with ``sagittal_deviation = "sole"`` (or ``"sole_always"``),
        the error counted is the part of the DCM deviation (``com_velocity_error_xy``, estimate
        - reference [m/s], for its velocity; the position alone when None) beyond what the
        stance sole holds (:func:`sagittal_capture_room`); ``"raw"`` counts the position error
        (the paper's). ``"horizon"``: a regenerated plan is truncated (the safety rule) and
        fewer than ``extra_steps`` steps remain after the present one while the commanded gait
        goes on, so the plan is extended (``extension``: kept as planned, or re-planned from the
        estimated state).
        """
        if com_velocity is not None and self.config.state_velocity == "period_mean":
            samples = self._velocity_samples
            samples.append((float(t), float(com_velocity[0]), float(com_velocity[1])))
            while samples[0][0] <= t - self.config.min_period + 1e-9:
                samples.pop(0)
        if self.resolve_policy == "continuous":   # every reference period of a swing
            if self._horizon_due(t, pattern):
                return "horizon"
            present = present_step(pattern, t)
            swinging = present is not None and t >= present.footstep.start_time - 1e-9
            return "resolve" if swinging else None
        if t - self.last_time < self.config.min_period - 1e-9:
            return None
        if (self.config.wait_for_blend and self.last_success is not None
                and t < self.last_success + self.config.latency + self.config.blend_time - 1e-9):
            return None   # the last new pattern is not fully in effect yet
        if not self.config.sagittal:
            com_error = abs(com_error_xy[1])
        elif self.config.sagittal_deviation == "raw":
            com_error = math.hypot(com_error_xy[0], com_error_xy[1])
        else:
            dcm = float(com_error_xy[0]) + (0.0 if com_velocity_error_xy is None else
                                            float(com_velocity_error_xy[0]) / self.omega)
            com_error = math.hypot(sagittal_excess(dcm, sagittal_capture_room(self.robot)),
                                   com_error_xy[1])
        if com_error > self.config.com_error_threshold:
            return "com_error"
        return "horizon" if self._horizon_due(t, pattern) else None

    def wakes(self) -> bool:
        """Whether :meth:`due` can be None at every reference tick whose COM errors are below the
        threshold (compiled.py's skipped reference ticks): not so with the ``continuous``
        policy (every tick of a swing) or ``state_velocity = "period_mean"`` (a sample each
        reference period)."""
        return self.resolve_policy != "continuous" and self.config.state_velocity != "period_mean"

    def horizon_from(self, pattern: GaitPattern) -> float:
        """[s] the earliest time at which :meth:`due` may return ``"horizon"`` for ``pattern``
        (inf: not with this plan): the start of the first present step from which fewer than
        ``extra_steps`` planned steps remain while the commanded gait goes on."""
        steps = pattern.footsteps
        if not steps or steps[-1].index >= self.last_commanded:
            return math.inf
        first = steps[-1].index - self.extra_steps + 1   # present step index it is due from
        half = 0.5 * pattern.parameters.double_support_time
        return next((fs.start_time - half for fs in steps if fs.index >= first), math.inf)

    def _horizon_due(self, t: float, pattern: GaitPattern) -> bool:
        """Whether a regenerated plan is about to run out while the commanded gait goes on:
        fewer than ``extra_steps`` steps after the present one (:meth:`due`'s ``"horizon"``)."""
        present = present_step(pattern, t)
        if present is None or not pattern.footsteps:
            return False
        planned_last = pattern.footsteps[-1].index
        return (planned_last < self.last_commanded
                and planned_last - present.footstep.index < self.extra_steps)

    # -- one regeneration
    def regenerate(self, t: float, pattern: GaitPattern, com_position: np.ndarray,
                   com_velocity: np.ndarray, reason: str = "com_error", zmp=None,
                   foot_force=None) -> RegenerationOutcome | None:
        """Re-plan from the estimated COM at ``t``; None when the plan is frozen at ``t``.

        ``pattern`` is the latest plan (references and footsteps come from it), ``com_*`` the
        estimate in the world frame [m], [m/s], ``zmp`` the measured ZMP (world [m]) and
        ``foot_force`` the measured vertical forces (left, right) [N] (the ``"measured"``
        touchdown policy needs them: without them it waits for nothing). Never raises for a failed, non-finite, raising
        or over-long solve or pattern build (module docstring): the outcome then has no pattern,
        its record's status says why and ``fault`` names the kind.
        """
        if self._frozen(t, pattern, foot_force) is not None:
            return None
        self.last_time = t
        wall_start = wallclock.perf_counter()
        present = present_step(pattern, t)
        plan_position, plan_velocity, excess = self._planned_com(t, pattern, com_position,
                                                                 com_velocity)
        self._sagittal_now = self._sagittal_active(excess)
        state, stance, offset = self._state(t, pattern, present, plan_position, plan_velocity,
                                            zmp)
        keep = reason == "horizon" and self.config.extension == "keep"
        context = self._context(t, pattern, present, stance, offset, plan_position,
                                plan_velocity, zmp, foot_force)
        solution = (self._kept_plan(state, pattern, present, stance) if keep
                    else self._plan(state, context))
        if reason == "resolve" and _unchanged(solution, context, self._sagittal_now):
            return None   # the running plan stands: no pattern, no record
        record = {
            "time": round(t, 6), "reason": reason, "com_position": _numbers(com_position[:2]),
            "com_velocity": _numbers(com_velocity[:2]),
            "step": present.footstep.index,
            "state": {"y0": _number(state.y0), "yd0": _number(state.yd0),
                      "x0": _number(state.x0), "xd0": _number(state.xd0),
                      "stance_y": _number(state.stance_y), "stance_side": state.stance_side},
            "T": _numbers(solution.T), "step_length": _number(solution.step_length),
            "lip_footsteps_y": _numbers(solution.lip_footsteps_y),
            "status": solution.status, "iterations": solution.iterations,
            "solver": solution.solver, "cost": _number(solution.cost),
            "solve_time_ms": round(solution.solve_time_s * 1e3, 4),
        }
        if excess is not None and self._sagittal_now:   # the sagittal step re-planned, from
            record["sagittal_dcm_deviation"] = _numbers(excess)   # this DCM deviation, excess
        if any(solution.cop_offset):   # only methods that move the CoP (kryczka2015_sole)
            record["cop_offset"] = _numbers(solution.cop_offset)
        new = None
        if solution.success:
            own = pattern.sample(t)
            if keep or self.method.START == "plan":
                # the plan's own COM state: a continuation (keep), or a method that re-plans the
                # steps under the running reference (START = "plan")
                start_position = np.array(own.com_in_world, dtype=float)
                start_velocity = np.array(own.com_velocity_in_world, dtype=float)
            else:
                start_position = np.array(plan_position, dtype=float)
                start_velocity = np.array(plan_velocity, dtype=float)
                if not self._sagittal_now:
                    # sagittal references kept at their initial values (paper IV-B): the new
                    # pattern continues the running one's own sagittal COM state, only the
                    # lateral one starts from the estimate
                    start_position[0] = own.com_in_world[0]
                    start_velocity[0] = own.com_velocity_in_world[0]
            steps = pattern.footsteps
            feet_y = ((float(steps[present.position].landing_in_world[1]),
                       float(steps[present.position + 1].landing_in_world[1])) if keep
                      else solution.footsteps_y)   # final: the method applied the width limits
            record["footsteps_y"] = list(feet_y)
            try:
                new = self._pattern(t, pattern, present, stance, solution, feet_y,
                                    start_position, start_velocity)
            except Exception as error:   # noqa: BLE001 - never crash the loop: keep the last one
                log.warning("regeneration at %.3f s: pattern build failed: %s", t, error)
                record["status"] = f"pattern build failed: {type(error).__name__}: {error}"
            else:
                bad = _non_finite_field(new)
                if bad is not None:
                    record["status"] = f"pattern build failed: non-finite values in {bad}"
                    new = None
                else:   # every footstep of the new plan, from the present one on
                    record["footsteps_y"] = [float(f.landing_in_world[1])
                                             for f in new.footsteps[present.position:][:2]]
                    record["planned_footsteps_in_world"] = [
                        _numbers(f.landing_in_world) for f in new.footsteps[present.position:]]
        fault = None
        if new is not None:
            self.last_success = t   # a new pattern is on its way (wait_for_blend)
        else:
            fault = (fault_kind(record["status"]),
                     f"{record['status']}; solver {record['solver']}; kept the last pattern")
        record["total_time_ms"] = round((wallclock.perf_counter() - wall_start) * 1e3, 4)
        return RegenerationOutcome(record, new, fault)

    def problem_state(self, t: float, pattern: GaitPattern, com_position, com_velocity, zmp=None,
                      foot_force=None):
        """The optimisation's input a regeneration at ``t`` would use (None when frozen)."""
        if self._frozen(t, pattern, foot_force) is not None:
            return None
        position, velocity, excess = self._planned_com(t, pattern, com_position, com_velocity)
        self._sagittal_now = self._sagittal_active(excess)
        return self._state(t, pattern, present_step(pattern, t), position, velocity, zmp)[0]

    def _sagittal_active(self, excess) -> bool:
        """Whether this regeneration re-plans the sagittal step: with ``sagittal_deviation =
        "sole"`` only when the sagittal DCM deviation is beyond the sole (``excess`` = (DCM
        deviation, excess) [m] from :meth:`_planned_com`); inside it the sagittal references
        are kept as with ``sagittal = false`` (the ankle holds the sagittal state, and the
        point-foot LIP's sagittal terms would re-plan the step length for the lateral re-timing
        alone: measured on the servo model with free springs). ``"sole_always"``, ``"step"``
        and ``"raw"``: whenever ``sagittal`` is on."""
        if not self.config.sagittal:
            return False
        if self.config.sagittal_deviation == "sole":
            return excess is not None and excess[1] != 0.0
        return True

    def _planned_com(self, t, pattern, com_position, com_velocity):
        """The COM state (world [m], [m/s]) the plan starts from, and ``(DCM deviation, excess)``
        [m] (None with ``sagittal_deviation = "raw"`` or without sagittal re-planning).

        With sagittal re-planning and ``sagittal_deviation = "sole"`` or ``"sole_always"`` the
        sagittal part is the pattern's own state at ``t`` plus the fraction of the deviation (estimate - own) whose
        DCM is the excess beyond the capture room (:func:`sagittal_capture_room`): a deviation
        the sole holds leaves the sagittal plan as it is (the COM feedback keeps correcting it,
        as it does the compliant robot's phase-locked +-13 mm), a larger one gives the LIP only
        what the sole cannot hold, and the new pattern starts from that state, so the robot's
        error against it is the part the sole holds; with ``"step"`` the whole deviation once
        its DCM is beyond the room (the step, not the sole, is to catch it: kryczka2015_sole
        holds the sagittal CoP at the ankle then). Otherwise the estimate, unchanged (the
        lateral part always is). The velocity is first :meth:`_plan_velocity`'s
        (``state_velocity``)."""
        com_velocity = self._plan_velocity(t, com_velocity)
        if not self.config.sagittal or self.config.sagittal_deviation == "raw":
            return com_position, com_velocity, None
        own = pattern.sample(t)
        dx = float(com_position[0] - own.com_in_world[0])
        dxd = float(com_velocity[0] - own.com_velocity_in_world[0])
        dcm = dx + dxd / self.omega
        excess = sagittal_excess(dcm, sagittal_capture_room(self.robot))
        # the part of the deviation the plan sees, in [0, 1]: with "step" all of it once beyond
        # the sole (the step catches it, the CoP held at the ankle), else the excess's share
        if excess == 0.0:
            share = 0.0
        else:
            share = 1.0 if self.config.sagittal_deviation == "step" else excess / dcm
        position = np.array(com_position, dtype=float)
        velocity = np.array(com_velocity, dtype=float)
        position[0] = float(own.com_in_world[0]) + share * dx
        velocity[0] = float(own.com_velocity_in_world[0]) + share * dxd
        return position, velocity, (dcm, excess)

    def _plan_velocity(self, t, com_velocity):
        """The COM velocity [m/s] (world) the plan starts from: the estimate at ``t``, or with
        ``state_velocity = "period_mean"`` the mean (x, y) of the estimates :meth:`due` was given
        over the last ``min_period`` (the estimate at ``t`` when it was given none at ``t``).

        Why (docs/results.md "Survival rates with the noise on, and one model error at a time"): with ``sensors.noise`` the
        30-sample velocity carries 12.5 mm/s (1 sigma) of white noise: the COM position's
        0.26 mm per tick (the IMU's orientation resolution ~10 mm/s of it, the encoders' ~7)
        differenced over 30 ms. That is 2.9 mm of lateral DCM, as large as the margin by
        which the pushed state is held on the sole. The COM feedback needs the 30 ms velocity;
        a plan made every ``min_period`` (40 ms) for the next second does not: four samples
        10 ms apart (windows sharing one endpoint) average the noise down ~2.3x, at ~15 ms
        more lag."""
        samples = self._velocity_samples
        if (self.config.state_velocity != "period_mean" or not samples
                or abs(samples[-1][0] - t) > 1e-9):
            return com_velocity
        velocity = np.array(com_velocity, dtype=float)
        velocity[0] = math.fsum(s[1] for s in samples) / len(samples)
        velocity[1] = math.fsum(s[2] for s in samples) / len(samples)
        return velocity

    def _kept_plan(self, state, pattern: GaitPattern, present: PresentStep, stance):
        """The running plan's own timing and present step length as a solution (no solve):
        ``T0`` = the planned remaining time, ``T1``, ``T2`` = the next two steps' planned
        durations (commanded where the plan has ended). The record's ``lip_footsteps_y`` and
        ``cost`` are eq. (7)'s and eq. (5)'s for the estimated state at these times, kept for
        comparison; the footsteps used are the plan's (:meth:`regenerate`)."""
        started = wallclock.perf_counter()
        steps = pattern.footsteps
        durations = []
        for k, index in ((1, present.footstep.index + 1), (2, present.footstep.index + 2)):
            planned = (steps[present.position + k].duration
                       if present.position + k < len(steps) else None)
            command = self.commanded.get(index)
            durations.append(planned if planned is not None
                             else command.duration if command is not None else self.config.t_ref)
        v = (state.planned_remaining_time, *durations,
             state.step_length_ref if not self._sagittal_now   # 0: no sagittal LIP (_state)
             else float(present.footstep.landing_in_world[0] - stance[0]))
        report = self.optimizer.evaluate(state, v)
        ok = all(math.isfinite(float(x)) for x in v)
        feet = (float(steps[present.position].landing_in_world[1]),
                float(steps[present.position + 1].landing_in_world[1]))
        return StepPlan(T=tuple(v[:3]), step_length=v[3], footsteps_y=feet,
                        lip_footsteps_y=(report["foot1_y"], report["foot2_y"]),
                        cost=report["cost"],
                        status="ok (plan extended as planned)" if ok else "non-finite",
                        success=ok, iterations=0,
                        solve_time_s=wallclock.perf_counter() - started, solver="extension")

    # -- the decision: where and when the next steps go (gaitregen.methods)
    def _plan(self, state, context: StepContext) -> StepPlan:
        """``self.method.plan``, never raising; a plan counts as successful only when the method
        says so, every number the new pattern uses is finite, and it took fewer than
        ``max_iterations`` iterations (where the method reports them)."""
        name = self.method.name or type(self.method).__name__
        try:
            plan = self.method.plan(state, context)
        except Exception as error:   # noqa: BLE001 - a method bug must not stop the closed loop
            log.warning("method %s raised %s: %s", name, type(error).__name__, error)
            return StepPlan.failed(f"solver raised {type(error).__name__}: {error}", name)
        if not isinstance(plan, StepPlan):
            return StepPlan.failed(f"solver raised TypeError: method {name} returned "
                                   f"{type(plan).__name__}, not a StepPlan", name)
        if not plan.success:
            return plan
        used = (*plan.T, plan.step_length, *plan.footsteps_y)
        if len(plan.T) != 3 or not all(math.isfinite(float(v)) for v in used):
            return dataclasses.replace(
                plan, success=False,
                status=f"non-finite solution reported as {plan.status!r}: "
                       f"T = {_numbers(plan.T)}, x_SL = {_number(plan.step_length)}, "
                       f"footsteps_y = {_numbers(plan.footsteps_y)}")
        limit = self.config.max_iterations
        if limit is not None and plan.iterations is not None and plan.iterations >= limit:
            return dataclasses.replace(
                plan, success=False,
                status=f"iteration limit: {plan.iterations} iterations, "
                       f"regeneration.max_iterations = {limit}")
        return plan

    def _context(self, t, pattern, present, stance, offset, com_position, com_velocity,
                 zmp, foot_force=None) -> StepContext:
        """What a method sees of the present step (:class:`gaitregen.methods.StepContext`)."""
        steps = pattern.footsteps
        fs, nxt = present.footstep, steps[present.position + 1]
        half = 0.5 * pattern.parameters.double_support_time   # exchange_times(), for two steps
        e1, e2 = present.exchange_end, nxt.touchdown_time + half
        e3 = (steps[present.position + 2].touchdown_time + half
              if present.position + 2 < len(steps) else e2 + self.config.t_ref)
        zmp_xy = (None if zmp is None or not np.isfinite(np.asarray(zmp[:2], dtype=float)).all()
                  else np.array(zmp[:2], dtype=float))
        now = pattern.sample(t)

        def reference_dcm(at: float) -> np.ndarray:   # the running plan's DCM at ``at`` [m]
            sample = pattern.sample(at)
            return (np.array(sample.com_in_world[:2], dtype=float)
                    + np.array(sample.com_velocity_in_world[:2], dtype=float) / self.omega)

        command = [self.commanded.get(i) for i in (fs.index - 1, fs.index, fs.index + 1,
                                                    fs.index + 2)]
        commanded_landings = commanded_stance = None
        if command[1] is not None and command[2] is not None:
            commanded_landings = np.array((command[1].landing_in_world,
                                           command[2].landing_in_world), dtype=float)
            commanded_stance = (np.array(command[0].landing_in_world, dtype=float)
                                if command[0] is not None else None)
        commanded_times = tuple(c.duration if c is not None else self.config.t_ref
                                for c in command[1:])
        contact = None
        if foot_force is not None:
            left = fs.stance_foot == "left"
            loaded = float(foot_force[0] if left else foot_force[1])
            contact = bool(loaded >= TOUCHDOWN_FORCE)
        return StepContext(
            time=float(t), step_index=fs.index, stance_in_world=np.array(stance, dtype=float),
            stance_side=1 if fs.stance_foot == "left" else -1,
            com_position_in_world=np.array(com_position, dtype=float),
            com_velocity_in_world=np.array(com_velocity, dtype=float), zmp_in_world=zmp_xy,
            planned_landings_in_world=np.array((fs.landing_in_world, nxt.landing_in_world),
                                               dtype=float),
            nominal_times=(e1 - t, e2 - e1, e3 - e2),
            step_length_ref=float(fs.landing_in_world[0] - stance[0]),
            lip_offset=(float(offset[0]), float(offset[1])),
            omega=self.omega, robot=self.robot, min_step_width=self.config.min_step_width,
            max_step_width=self.config.max_step_width, sagittal=bool(self._sagittal_now),
            params=self.params, config=self.config,
            swing_phase=min(max((t - fs.start_time) / fs.single_support_time, 0.0), 1.0),
            lift_off_time=float(fs.start_time), step_start_time=float(present.exchange_start),
            touchdown_time=float(fs.touchdown_time),
            double_support_time=float(self.params.double_support_time),
            reference_dcm_in_world=reference_dcm(t),
            reference_dcm_at_touchdown_in_world=reference_dcm(fs.touchdown_time),
            reference_dcm_at_step_end_in_world=reference_dcm(e1),
            reference_zmp_in_world=np.array(now.zmp_reference_in_world[:2], dtype=float),
            commanded_landings_in_world=commanded_landings,
            commanded_stance_in_world=commanded_stance, commanded_times=commanded_times,
            stance_in_contact=contact)

    def _state(self, t, pattern, present, com_position, com_velocity, zmp=None):
        from gaitregen.optimizer import RegenerationState

        fs = present.footstep
        steps = pattern.footsteps
        nxt = steps[present.position + 1]
        ref = pattern.sample(t)
        stance = np.array((ref.l_ankle_in_world if fs.stance_foot == "left"
                           else ref.r_ankle_in_world)[:2], dtype=float)
        half = 0.5 * pattern.parameters.double_support_time   # exchange_times(), for two steps
        e1 = present.exchange_end
        e2 = nxt.touchdown_time + half
        e3 = (steps[present.position + 2].touchdown_time + half
              if present.position + 2 < len(steps) else e2 + self.config.t_ref)
        landing1 = np.array(fs.landing_in_world)
        landing2 = np.array(nxt.landing_in_world)
        s1, s3 = pattern.sample(e1), pattern.sample(e3)
        # The running pattern's own state at t, and its nominal plan from there.
        own_y, own_yd = float(ref.com_in_world[1] - stance[1]), float(ref.com_velocity_in_world[1])
        own_x, own_xd = float(ref.com_in_world[0] - stance[0]), float(ref.com_velocity_in_world[0])
        x0, xd0 = float(com_position[0] - stance[0]), float(com_velocity[0])
        step_length_ref = float(landing1[0] - stance[0])
        if not self._sagittal_now:
            # sagittal references kept at their initial values (paper IV-B): the sagittal LIP
            # drops out of the problem, state and step-length reference alike, so cost terms 3
            # and 6 (eq. 6) vanish; a zeroed state with the plan's step length kept would be a
            # fictitious LIP whose 2xd penalises T1 != T_ref
            own_x = own_xd = x0 = xd0 = step_length_ref = 0.0
        nominal_T = (e1 - t, e2 - e1, e3 - e2)
        dy3 = float(s3.com_in_world[1] - s1.com_in_world[1])
        yd3 = float(s3.com_velocity_in_world[1])
        side = 1 if fs.stance_foot == "left" else -1
        # References: what eqs. (7)-(13) give for the pattern's own state at the nominal plan,
        # so that an undisturbed state reproduces the nominal plan (module docstring); the same
        # evaluation gives its eq. (7) footsteps, whose offset to the pattern's real footsteps is
        # the LIP model error, removed from the new footsteps.
        own = self.optimizer.evaluate(RegenerationState(
            com_height=self.params.com_height, y0=own_y, yd0=own_yd, x0=own_x, xd0=own_xd,
            stance_y=float(stance[1]), stance_side=side, y1_ref=0.0, y2_ref=0.0,
            step_length_ref=step_length_ref, xd2_ref=0.0, yd3_ref=yd3, dy3=dy3),
            (*nominal_T, step_length_ref))
        y1_ref, y2_ref, xd2_ref = own["y1"], own["y2"], own["xd2"]
        offset = (float(landing1[1] - own["foot1_y"]), float(landing2[1] - own["foot2_y"]))
        # Pivot of the present step: the stance ankle (paper), or the measured centre of pressure
        # clamped to the sole ("cop"; the foot is 0.10 m wide, not a point).
        pivot = float(stance[1])
        if self.config.pivot == "cop" and zmp is not None and math.isfinite(zmp[1]):
            half_width = self.robot.sole_half_width
            pivot += min(max(float(zmp[1]) - pivot, -half_width), half_width)
        state = RegenerationState(
            com_height=self.params.com_height,
            y0=float(com_position[1] - pivot), yd0=float(com_velocity[1]),
            x0=x0, xd0=xd0,
            stance_y=pivot, stance_side=side,
            y1_ref=y1_ref, y2_ref=y2_ref, step_length_ref=step_length_ref, xd2_ref=xd2_ref,
            yd3_ref=yd3, dy3=dy3, planned_remaining_time=nominal_T[0],
            # late in the step (less left than eq. (4)'s T0 bound): keep or lengthen it, the
            # swing lands when planned or later (frozen_reason)
            t0_lower_bound=(nominal_T[0] if nominal_T[0] < self.config.lower_bounds[0]
                            and self.late_policy == "lengthen" else 0.0),
            # widths measured from the stance ankle, for the footsteps really planned
            inner_width_offset=-side * (offset[0] + pivot - float(stance[1])),
            next_width_offset=side * (offset[1] - offset[0]),
        )
        return state, stance, offset

    # -- the new pattern
    def _pattern(self, t, pattern, present, stance, solution, feet_y, com_position,
                 com_velocity):
        p = self.params
        t_ds = p.double_support_time
        half_ds = 0.5 * t_ds
        old_steps = pattern.footsteps
        i = present.position
        fs = present.footstep
        T0, T1, T2 = solution.T
        foot1_y, foot2_y = feet_y
        step_length = (solution.step_length if self._sagittal_now
                       else fs.landing_in_world[0] - stance[0])
        # -- footsteps from now on
        touchdown0 = t + T0 - half_ds
        lift0 = min(fs.start_time, touchdown0 - 0.1)
        lo, hi = self.config.min_step_width, self.config.max_step_width
        foot1_y = feasible_y(float(stance[1]), foot1_y, fs.foot, lo, hi)
        new_steps = [Footstep(fs.index, fs.foot, lift0, t + T0 - present.exchange_start,
                              touchdown0 - lift0,
                              (float(stance[0] + step_length), foot1_y))]
        exchange = t + T0
        # then the commanded gait: T1, T2, then T_ref; at most extra_steps more steps, the last
        # closing the feet side by side (the paper's safety rule: the plan ends standing)
        last = min(fs.index + 2 + self.extra_steps, self.last_commanded)
        for index in range(fs.index + 1, last + 1):
            command, previous = self.commanded[index], self.commanded[index - 1]
            duration = (T1 if index == fs.index + 1 else T2 if index == fs.index + 2
                        else command.duration)
            advance = command.landing_in_world[0] - previous.landing_in_world[0]
            if last < self.last_commanded and index == last:
                advance = 0.0
            elif last < self.last_commanded and index == last - 1:
                advance *= 0.5
            x = new_steps[-1].landing_in_world[0] + advance
            y = foot2_y if index == fs.index + 1 else command.landing_in_world[1]
            # every planned step within the width limits of the one before it: a foot the
            # method moved sideways takes the commanded track back as far as they allow
            y = feasible_y(float(new_steps[-1].landing_in_world[1]), float(y), command.foot,
                           lo, hi)
            new_steps.append(Footstep(index, command.foot, exchange + half_ds, duration,
                                      duration - t_ds, (float(x), float(y))))
            exchange += duration
        # -- time grid from t on the pattern's grid
        dt = pattern.dt
        end_needed = new_steps[-1].touchdown_time + p.weight_shift_time + p.settle_time
        end = end_needed
        count = round((end - t) / dt) + 1
        time = t + np.arange(count) * dt
        ref = pattern.sample(t)
        feet = {"left": np.array(ref.l_ankle_in_world, dtype=float),
                "right": np.array(ref.r_ankle_in_world, dtype=float)}
        # the present swing, if in the air at t, continues from its phase in the old timing
        swing_phase = min(max((t - fs.start_time) / fs.single_support_time, 0.0), 1.0)
        compiled_feet = pattern_kernel.feet_and_support(p, new_steps, time, feet, swing_phase)
        if compiled_feet is None:
            ankles = ankle_trajectories(p, new_steps, time, feet, swing_phase)
            support = support_phases(new_steps, time)
        else:
            ankles, support = compiled_feet[:2], compiled_feet[2]
        zmp_reference = zmp_reference_trajectory(p, new_steps, time, feet,
                                                 ref.zmp_reference_in_world)
        cop = np.asarray(solution.cop_offset, dtype=float)
        if np.any(cop != 0.0):
            # the method's centre of pressure off the stance ankle for the rest of the present
            # step (kryczka2015_sole): held until the touchdown, then ramped out over the double
            # support as the ZMP moves to the new foot
            hold = np.clip((touchdown0 + t_ds - time) / t_ds, 0.0, 1.0)
            zmp_reference[:, :2] += hold[:, None] * cop
        # -- COM: preview control from the estimated state (paper Sec. II-B), then the pelvis
        z = p.com_height
        accel = (np.asarray(com_position[:2]) - zmp_reference[0]) * GRAVITY / z
        pelvis_offset = (np.asarray(ref.pelvis_in_world[:2]) - np.asarray(ref.com_in_world[:2]))
        motion = pattern_kernel.motion(
            self.multibody, self.preview, zmp_reference,
            np.stack([np.asarray(com_position[:2]), np.asarray(com_velocity[:2]), accel], axis=1),
            pelvis_offset, p.pelvis_height, z, ankles[0], ankles[1], self.multibody_passes)
        if motion is not None:   # the same floats as the stages below, in one compiled call
            com, com_vel, pelvis = motion
            pelvis.setflags(write=False)
            mb_com = mb_zmp = DeferredMultibody(self.multibody, self.preview.dt, pelvis,
                                                ankles[0], ankles[1])
        else:
            cart = self.preview.track(zmp_reference,
                                      initial_position=np.asarray(com_position[:2]),
                                      initial_velocity=np.asarray(com_velocity[:2]),
                                      initial_acceleration=accel)
            com = np.empty((count, 3))
            com[:, :2] = cart.position
            com[:, 2] = z
            com_vel = np.zeros((count, 3))
            com_vel[:, :2] = cart.velocity
            pelvis = np.empty((count, 3))
            pelvis[:, :2] = cart.position + pelvis_offset
            pelvis[:, 2] = p.pelvis_height
            pelvis, sensitivity = _match_multibody_com(self.multibody, cart.position, pelvis,
                                                       ankles[0], ankles[1])
            # the final motion's multi-body COM and ZMP only when asked (nothing in the loop
            # does)
            pelvis, *multibody = _correct_multibody_zmp(
                self.multibody, self.preview, zmp_reference, pelvis, ankles[0], ankles[1],
                sensitivity, self.multibody_passes, defer_final=True)
            mb_com, mb_zmp = multibody if len(multibody) == 2 else (multibody[0], multibody[0])
        return GaitPattern(
            time=time, com_in_world=com, com_velocity_in_world=com_vel,
            zmp_reference_in_world=zmp_reference, pelvis_in_world=pelvis,
            l_ankle_in_world=ankles[0], r_ankle_in_world=ankles[1], support=support,
            footsteps=tuple(old_steps[:i]) + tuple(new_steps),
            multibody_zmp_in_world=mb_zmp, multibody_com_in_world=mb_com,
            steady_lip_com_in_world=np.full((count, 2), np.nan), parameters=p)


CHANGE_TOLERANCE = (1e-3, 1e-3)
"""([s], [m]) a continuously re-solved plan (``RESOLVE = "continuous"``) closer than this to the
running one in every time and footstep changes nothing (assumed: a 1 ms step, a 1 mm
footstep)."""


def _unchanged(solution: StepPlan, context: StepContext, sagittal: bool) -> bool:
    """Whether ``solution`` is the running plan of ``context`` to :data:`CHANGE_TOLERANCE` (a
    failed plan is not: it is recorded and logged as a fault, and the running plan kept)."""
    if not solution.success:
        return False
    time_tol, length_tol = CHANGE_TOLERANCE
    times = all(abs(float(a) - float(b)) < time_tol
                for a, b in zip(solution.T, context.nominal_times))
    feet = all(abs(float(a) - float(b)) < length_tol
               for a, b in zip(solution.footsteps_y, context.planned_landings_in_world[:, 1]))
    length = (not sagittal
              or abs(float(solution.step_length) - context.step_length_ref) < length_tol)
    return times and feet and length


def feasible_y(previous_y: float, y: float, foot: str, min_width: float,
               max_width: float) -> float:
    """``y`` [m], a landing of ``foot`` ("left" or "right"), moved as little as keeps it
    ``min_width`` .. ``max_width`` [m] from the footstep before it (``previous_y``, the other
    foot) on its own side: never crossing, never out of reach."""
    side = 1.0 if foot == "left" else -1.0
    return previous_y + side * min(max(side * (y - previous_y), min_width), max_width)


def _number(value) -> float | None:
    """A float for the record, None (JSON null) if not finite."""
    value = float(value)
    return value if math.isfinite(value) else None


def _numbers(values) -> list[float | None]:
    return [_number(v) for v in values]


def _non_finite_field(pattern: GaitPattern) -> str | None:
    """The first array the loop follows that holds a non-finite value, or None."""
    return next((name for name in SAMPLED_FIELDS
                 if not np.isfinite(getattr(pattern, name)).all()), None)


