"""``regeneration.method = "kryczka2015"``: the paper's eqs. (1)-(14) (Kryczka et al., IROS 2015).

The decision vector ``v = [T0, T1, T2, x_SL]`` is optimised by :class:`gaitregen.optimizer.
StepOptimizer` (the fast CasADi SQP, IPOPT as the paper's solver and as a fallback); eq. (7) then
fixes the next two lateral footsteps, corrected by the running pattern's LIP model error
(``StepContext.lip_offset``) and kept inside the width limits so the feet never cross.

When the width limits leave no solution, ``regeneration.when_infeasible = "clamp"`` uses the
paper's unconstrained optimum (footsteps clamped), ``"keep"`` reports failure (the regenerator
keeps the last pattern). Re-planning the same step starts from its last plan
(``regeneration.continuation``).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import re

from gaitregen.methods import StepAdjustment, StepContext, StepPlan

log = logging.getLogger("gaitregen")

HOPELESS_VIOLATION = 1e-3  # [m] the fast solver ended this far outside the width limits: the
#                          problem has no solution and IPOPT is not tried (measured on the 3125
#                          states of `gaitregen bench`: IPOPT solved none of the 807 the fast
#                          solver failed on, all of them with such violations)
_VIOLATION = re.compile(r"width violation ([0-9.eE+-]+)")


def _hopeless(status: str) -> bool:
    """A fast-solver failure that IPOPT is not tried on (``fallback_to_ipopt``): an end this far
    outside the width limits (HOPELESS_VIOLATION), or an evaluation that failed (the SQP's
    iterates went non-finite). Measured on the 2213 states of `gaitregen bench`: 25 evaluation
    failures, IPOPT found every one of them infeasible (Infeasible_Problem_Detected) and took
    6-8 ms to say so, the 1 % tail of the whole regeneration's time."""
    return (_width_violation(status) >= HOPELESS_VIOLATION
            or (status.startswith("solver error") and "Evaluation failed" in status))


def _width_violation(status: str) -> float:
    """The violation [s or m] in a fast-solver failure status, 0 if it names none."""
    match = _VIOLATION.search(status or "")
    try:
        return float(match.group(1)) if match else 0.0
    except ValueError:
        return 0.0


def _number(value) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


def _numbers(values) -> list[float | None]:
    return [_number(v) for v in values]


def planned_footsteps_y(solution, context: StepContext) -> tuple[float, float]:
    """The new lateral footsteps [m]: eq. (7)'s, corrected by the LIP model error of the running
    pattern (``context.lip_offset``: its two footsteps minus eq. (7)'s for its own state), then
    kept ``min_step_width`` .. ``max_step_width`` from the previous support so the feet never
    cross."""
    offset = context.lip_offset
    return context.clamp_width(solution.foot1_y + offset[0], solution.foot2_y + offset[1])


def as_plan(solution, context: StepContext) -> StepPlan:
    """A :class:`gaitregen.optimizer.Solution` as a :class:`StepPlan` (footsteps clamped only
    when it succeeded)."""
    feet = (planned_footsteps_y(solution, context) if solution.success
            else (math.nan, math.nan))
    return StepPlan(T=tuple(solution.T), step_length=solution.step_length, footsteps_y=feet,
                    lip_footsteps_y=(solution.foot1_y, solution.foot2_y),
                    status=solution.status, success=solution.success, solver=solution.solver,
                    cost=solution.cost, iterations=solution.iterations,
                    solve_time_s=solution.solve_time_s, v=solution.v)


class Kryczka2015(StepAdjustment):
    """The paper's optimisation of ``[T0, T1, T2, x_SL]`` (module docstring)."""

    name = "kryczka2015"

    def __init__(self, setup):
        super().__init__(setup)
        config = setup.config
        if setup.optimizer is None:
            raise ValueError("kryczka2015 needs MethodSetup.optimizer (a StepOptimizer)")
        self.optimizer = setup.optimizer
        self.unconstrained = setup.unconstrained   # paper's problem without width limits
        self.solver = config.solver
        self.fallback = config.fallback_to_ipopt
        self.continuation = config.continuation
        self.max_iterations = config.max_iterations   # [iterations]
        self.lower_bounds, self.upper_bounds = config.lower_bounds, config.upper_bounds
        self._previous = None    # (step index, v, time) of the last successful plan

    def plan(self, state, context: StepContext) -> StepPlan:
        solution = self._solve(state, context)
        if solution.success and self.continuation:
            self._previous = (context.step_index, solution.v, context.time)
        return as_plan(solution, context)

    def _solve(self, state, context: StepContext):
        """Constrained (feet apart) solve, IPOPT if the fast one fails; when the width limits
        leave no solution, optionally the paper's unconstrained optimum (feet then clamped)."""
        solution = None
        previous = self._previous
        if previous is not None and previous[0] == context.step_index:
            # the same step re-planned: continue from its last plan (one basin of the cost, so
            # successive plans do not jump between local optima), shifted by the time elapsed
            T0 = previous[1][0] - (context.time - previous[2])
            start = (min(max(T0, self.lower_bounds[0]), self.upper_bounds[0]), *previous[1][1:])
            solution = self._checked(self.optimizer, state, self.solver, x0=start)
            if not solution.success:
                solution = None
        if solution is None:
            solution = self._checked(self.optimizer, state, self.solver)
        if (not solution.success and self.fallback and self.solver != "ipopt"
                and not _hopeless(solution.status)):
            retry = self._checked(self.optimizer, state, "ipopt")
            if retry.success:
                return retry
        if not solution.success and self.unconstrained is not None:
            paper = self._checked(self.unconstrained, state, self.solver)
            if not paper.success and self.fallback and self.solver != "ipopt":
                paper = self._checked(self.unconstrained, state, "ipopt")
            if paper.success:
                return dataclasses.replace(
                    paper, status=f"ok (width limits infeasible: {solution.status}; paper's "
                                  f"optimum, footsteps clamped)")
        return solution

    def _checked(self, optimizer, state, solver: str, **options):
        """``optimizer.solve``, never raising; a solution counts as successful only when the
        solver says so, every number the new pattern uses is finite, and it took fewer than
        ``max_iterations`` iterations (where the solver reports them)."""
        from gaitregen.optimizer import Solution

        try:
            solution = optimizer.solve(state, solver=solver, **options)
        except Exception as error:   # noqa: BLE001 - a solver bug must not stop the closed loop
            log.warning("solver %s raised %s: %s", solver, type(error).__name__, error)
            nan = math.nan
            return Solution(T=(nan, nan, nan), step_length=nan, y1=nan, y2=nan, foot1_y=nan,
                            foot2_y=nan, xd2=nan, cost=nan, success=False, iterations=None,
                            status=f"solver raised {type(error).__name__}: {error}",
                            solve_time_s=0.0, solver=solver)
        if not solution.success:
            return solution
        used = (*solution.T, solution.step_length, solution.foot1_y, solution.foot2_y)
        if not all(math.isfinite(float(v)) for v in used):
            return dataclasses.replace(
                solution, success=False,
                status=f"non-finite solution reported as {solution.status!r}: "
                       f"T = {_numbers(solution.T)}, x_SL = {_number(solution.step_length)}")
        limit = self.max_iterations
        if solution.iterations is not None and solution.iterations >= limit:
            return dataclasses.replace(
                solution, success=False,
                status=f"iteration limit: {solution.iterations} iterations, "
                       f"regeneration.max_iterations = {limit}")
        return solution
