"""The regeneration problem of :mod:`gaitregen.optimizer` as CasADi expressions: eqs. (1)-(14)
(its docstring derives them), the start grid over ``T0 x T1`` and the KKT check the fast
solver's result must pass. :class:`gaitregen.optimizer.StepOptimizer` builds these once and
solves them with IPOPT or the compiled SQP; nothing here solves anything."""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from gaitregen.lip import GRAVITY

if TYPE_CHECKING:
    from gaitregen.optimizer import OptimizerSettings

START_PENALTY = 1e6  # [cost/m^2] weight of squared width violation when picking the start (assumed)
# start grid (cell centres) over [T0_min, T0_max] x [T1_min, T1_max]: 0.1 s x 0.15 s with eq. (4).
# Measured on 600 states of the paper's problem: with 12 x 3 or 12 x 4 the SQP ends in a worse local
# minimum than IPOPT on one state (gap 2e-3, 6e-4), with 9 x 3 up to 6e-2; 12 x 6 on none; ~4 us
T0_GRID_POINTS = 12
T1_GRID_POINTS = 6

STATE_FIELDS = (
    "com_height", "y0", "yd0", "x0", "xd0", "stance_y", "stance_side",
    "y1_ref", "y2_ref", "step_length_ref", "xd2_ref", "yd3_ref", "dy3",
    "inner_width_offset", "next_width_offset", "t0_lower_bound",
)
N_PARAMETERS = len(STATE_FIELDS)
REPORT_FIELDS = (
    "step_length", "cost", "y1", "y2", "foot1_y", "foot2_y", "xd2", "inner_width", "next_width",
)


@dataclass(frozen=True)
class Expressions:
    """The problem as SX expressions of ``v`` (4) and ``p`` (13), and the reduced (fast) form."""

    v: ca.SX
    p: ca.SX
    cost: ca.SX
    constraints: ca.SX  # [inner_width, next_width] [m]
    report: ca.SX  # REPORT_FIELDS
    times: ca.SX  # [T0, T1, T2] symbols of the reduced problem
    optimal_step_length: ca.SX  # x_SL minimising the cost for given times, of (times, p)
    reduced_cost: ca.SX
    reduced_constraints: ca.SX
    time_lower_bounds: ca.SX  # [T0, T1, T2] lower bounds of this solve, of p [s]


@functools.lru_cache(maxsize=16)   # once a process per settings (a sweep's worker runs many)
def build_expressions(settings: OptimizerSettings) -> Expressions:
    v = ca.SX.sym("v", 4)
    p = ca.SX.sym("p", N_PARAMETERS)
    (com_height, y0, yd0, x0, xd0, stance_y, side,
     y1_ref, y2_ref, step_length_ref, xd2_ref, yd3_ref, dy3,
     inner_offset, next_offset, t0_lower) = ca.vertsplit(p)
    t0, t1, t2, step_length = ca.vertsplit(v)
    k = ca.sqrt(com_height / GRAVITY)

    a0, b0, c0 = ca.cosh(t0 / k), k * ca.sinh(t0 / k), ca.sinh(t0 / k) / k
    a1, b1, c1 = ca.cosh(t1 / k), k * ca.sinh(t1 / k), ca.sinh(t1 / k) / k
    # eqs. (8), (9)
    y1_world = stance_y + y0 * a0 + yd0 * b0
    yd1 = y0 * c0 + yd0 * a0
    # eq. (7), Cramer's rule in the half-angle form of the module docstring
    phi1, phi2 = t1 / k, t2 / k
    q1, q3 = k * yd1, k * yd3_ref
    sum_half = ca.sinh((phi1 + phi2) / 2)
    y1 = (ca.cosh(phi2 / 2) * dy3 - ca.sinh(phi2 / 2) * q3 - ca.sinh(phi1 + phi2 / 2) * q1) / (
        2 * ca.sinh(phi1 / 2) * sum_half
    )
    y2 = (
        q3 * (ca.cosh(phi1 / 2) * ca.sinh(phi2) + ca.sinh(phi1 / 2))
        - dy3 * ca.cosh(phi1 / 2) * ca.cosh(phi2)
        + q1 * ca.sinh(phi1 / 2) * ca.cosh(phi2)
    ) / (2 * ca.sinh(phi2 / 2) * sum_half)
    foot1_y = y1_world - y1
    foot2_y = foot1_y + y1 * a1 + yd1 * b1 - y2
    # eqs. (10)-(13)
    x_end0 = x0 * a0 + xd0 * b0
    xd1 = x0 * c0 + xd0 * a0
    xd2 = (x_end0 - step_length) * c1 + xd1 * a1
    # eqs. (5), (6), (14)
    residuals = ca.vertcat(
        y1 - y1_ref, y2 - y2_ref, step_length - step_length_ref,
        t1 - settings.t_ref, t2 - settings.t_ref, xd2 - xd2_ref,
    )
    cost = ca.dot(ca.DM(settings.weights), residuals**2)
    inner_width = side * (stance_y - foot1_y) + inner_offset
    next_width = side * (foot2_y - foot1_y) + next_offset
    constraints = ca.vertcat(inner_width, next_width)
    report = ca.vertcat(step_length, cost, y1, y2, foot1_y, foot2_y, xd2, inner_width, next_width)

    # x_SL eliminated: xd2 = xd2_free - C1 x_SL, cost terms 3 and 6 are a 1-D convex quadratic
    times = ca.SX.sym("t", 3)
    w3, w6 = settings.weights[2], settings.weights[5]
    xd2_free = ca.substitute(xd2, step_length, 0.0)
    denominator = w3 + w6 * c1**2
    unclipped = ca.if_else(
        denominator > 0.0,
        (w3 * step_length_ref + w6 * c1 * (xd2_free - xd2_ref)) / denominator,
        step_length_ref,
    )
    optimal = ca.fmin(ca.fmax(unclipped, settings.lower_bounds[3]), settings.upper_bounds[3])
    optimal = ca.substitute(optimal, v[:3], times)
    full = ca.vertcat(times, optimal)
    bound0 = settings.lower_bounds[0]
    time_lower_bounds = ca.vertcat(
        ca.if_else(t0_lower > 0.0, ca.fmin(t0_lower, bound0), bound0), *settings.lower_bounds[1:3])
    return Expressions(
        v=v, p=p, cost=cost, constraints=constraints, report=report, times=times,
        optimal_step_length=optimal,
        # x_SL* appears several times; sharing it shrinks the SQP's derivative code
        reduced_cost=ca.cse(ca.substitute(cost, v, full)),
        reduced_constraints=ca.cse(ca.substitute(constraints, v, full)),
        time_lower_bounds=time_lower_bounds,
    )


def start_function(expressions: Expressions, settings: OptimizerSettings) -> ca.Function:
    """``(p, candidate[3], use_grid) -> times[3]``: the candidate, or with ``use_grid > 0`` the best
    of the candidate and the grid, by cost + ``START_PENALTY`` x squared width violation."""
    p = expressions.p
    candidate = ca.SX.sym("candidate", 3)
    use_grid = ca.SX.sym("use_grid")
    lower, upper = settings.lower_bounds, settings.upper_bounds
    t2_grid = min(max(settings.t_ref, lower[2]), upper[2])
    grid = [
        (t0, t1, t2_grid)
        for t0 in cell_centres(lower[0], upper[0], T0_GRID_POINTS)
        for t1 in cell_centres(lower[1], upper[1], T1_GRID_POINTS)
    ]
    merit_of_times = ca.vertcat(expressions.reduced_cost, expressions.reduced_constraints)
    t0_lower = expressions.time_lower_bounds[0]

    def _clipped(point):
        # the grid's T0 values lie inside eq. (4)'s bounds, hence above a lowered T0 bound too:
        # the same numbers either way; fmax only states that the start respects the bound
        return ca.vertcat(ca.fmax(point[0], t0_lower), point[1], point[2])

    # one expression for all grid points, common subexpressions (sinh/cosh of the grid times)
    # shared: ~4e3 operations instead of ~1.5e4
    values = ca.cse(ca.horzcat(
        ca.substitute(merit_of_times, expressions.times, candidate),
        *(ca.substitute(merit_of_times, expressions.times, _clipped(point)) for point in grid),
    ))

    def merit(column):
        f, g = values[0, column], values[1:, column]
        # 0 for infinite limits
        violation = ca.fmax(0.0, settings.min_width - g) + ca.fmax(0.0, g - settings.max_width)
        value = f + START_PENALTY * ca.sumsqr(violation)
        return ca.if_else(value < ca.inf, value, ca.inf)  # a NaN merit (overflow) never wins

    best = candidate
    best_merit = merit(0)
    for column, point in enumerate(grid, start=1):
        value = merit(column)
        better = ca.logic_and(use_grid > 0, value < best_merit)
        best = ca.if_else(better, _clipped(point), best)
        best_merit = ca.if_else(better, value, best_merit)
    return ca.Function("gaitregen_start", [p, candidate, use_grid], [best])


def cell_centres(lower: float, upper: float, count: int) -> np.ndarray:
    """``count`` points at the centres of equal cells of ``[lower, upper]``: never on a bound, where
    the first QP of the SQP is degenerate (measured: qrqp cycles when the start is a box corner)."""
    return lower + (np.arange(count) + 0.5) * (upper - lower) / count


def kkt_function(expressions: Expressions, settings: OptimizerSettings) -> ca.Function:
    """``(times, p, lam_x, lam_g) -> [stationarity, complementarity, primal violation]`` of the
    reduced problem, the first two relative to ``1 + |grad f|_inf`` (CasADi sign convention:
    a positive multiplier means the upper bound is active)."""
    times, p = expressions.times, expressions.p
    lam_x = ca.SX.sym("lam_x", 3)
    lam_g = ca.SX.sym("lam_g", 2)
    gradient = ca.gradient(expressions.reduced_cost, times)
    jacobian = ca.jacobian(expressions.reduced_constraints, times)
    scale = 1.0 + ca.norm_inf(gradient)
    stationarity = ca.norm_inf(gradient + jacobian.T @ lam_g + lam_x) / scale
    g = expressions.reduced_constraints
    lbx, ubx = expressions.time_lower_bounds, ca.DM(settings.upper_bounds[:3])
    lbg = ca.DM([settings.min_width] * 2)
    ubg = ca.DM([settings.max_width] * 2)

    def slack_times_multiplier(lam, lower_gap, upper_gap):
        # fmin(.., 1) keeps an infinite bound from producing inf * 0
        return ca.norm_inf(
            ca.fmax(lam, 0.0) * ca.fmin(upper_gap, 1.0) + ca.fmax(-lam, 0.0) * ca.fmin(lower_gap, 1.0)
        )

    complementarity = ca.fmax(
        slack_times_multiplier(lam_x, times - lbx, ubx - times),
        slack_times_multiplier(lam_g, g - lbg, ubg - g),
    ) / scale
    violation = ca.fmax(
        ca.norm_inf(ca.vertcat(ca.fmax(lbx - times, 0.0), ca.fmax(times - ubx, 0.0))),
        ca.norm_inf(ca.vertcat(ca.fmax(lbg - g, 0.0), ca.fmax(g - ubg, 0.0))),
    )
    return ca.Function(
        "gaitregen_kkt", [times, p, lam_x, lam_g],
        [ca.vertcat(stationarity, complementarity, violation)],
    )
