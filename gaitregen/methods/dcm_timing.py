"""``regeneration.method = "dcm_timing"``: step location and timing adaptation from the DCM.

Khadiv, Herzog, Moosavian and Righetti, "Step timing adjustment: a step toward generating robust
gaits" (Humanoids 2016) and "Walking control based on step timing adaptation" (IEEE T-RO 2020), as
their code runs it: machines-in-motion/reactive_planners (commit ``d6d72a71``, 2021-09-24),
``src/dcm_vrp_planner.cpp`` (the QP) and ``src/dcm_reactive_stepper.cpp`` (re-solved every
planner cycle until the step ends).

On the LIP with its pivot at the stance ankle ``u0``, the DCM ``ξ = c + ċ/ω`` diverges as
``ξ(t') - u0 = (ξ - u0) e^{ω t'}``. The decision variables are the next footstep relative to the
stance ankle ``u`` (x, y) [m], ``τ = e^{ω T}`` with ``T`` the *whole* step's duration [s] (from
the step's start, so that a shortening is never taken as the next nominal), the DCM offset at the
step's end ``b`` (x, y) [m], and four slacks ``ψ`` [m] (``dcm_vrp_planner.cpp`` lines 67-103)::

    min  ½ Σ w_i (z_i - z_nom,i)²  over z = (u_x, u_y, τ, b_x, b_y), + ½ Σ w_ψ ψ²
    s.t. u + b - ξ_0 τ = 0,   ξ_0 = (ξ - u0) e^{-ω t_elapsed}   (the DCM at the step's start,
                                                                  lines 234-244)
         l_min <= u_x <= l_max,  w_min <= -side·u_y <= w_max    (lines 204-215, 221-224)
         e^{ω max(t_min, t_elapsed + t_swing,min)} <= τ <= e^{ω t_max}   (lines 216-218)
         b_x + ψ1 <= b_x,max,  -b_x + ψ0 <= -b_x,min  (and y): the viability bounds, softened

The nominal values are the *commanded* gait's, relative to the present stance foot
(``compute_nominal_step_values``, lines 110-122): the commanded step length and width, the
commanded step time ``T_nom`` (τ_nom = e^{ω T_nom}), and the DCM offset of that periodic gait
(:func:`nominal_dcm_offset`, the same closed form as lines 119-121). The method is asked every
reference period until the touchdown (``RESOLVE = "continuous"``), as the original re-solves every
planner cycle (10 ms in the authors' demos, our reference period).

What departs, and why:

* the weights are the demo's (``demos/demo_reactive_planners_bolt_step_adjustment.py`` line 89:
  ``[1, 1, 5, 1000, 1000, 1e5 x 4]``) with the τ weight scaled by (τ_nom,Bolt / τ_nom)²: τ grows
  as e^{ωT}, and the demo's τ_nom = e^{ω_Bolt 0.25 s} = 3.65 (ω_Bolt = √(9.81 / 0.365 m),
  line 86) against COMAN's e^{4.33 x 1.0 s} = 76; unscaled, the same relative change of the step
  time would cost (76 / 3.65)² = 430 times more, freezing the timing;
* the lateral viability bounds: the original's closed form (lines 59-64, 201-215) gives, with
  COMAN's widths and times, an interval that excludes COMAN's own nominal offset (left stance:
  b_y in [-0.026, -0.007] m against the nominal +0.0019 m). The bounds here are the same
  construction written for the lateral offset's sign, ``side W / (1 + τ)`` over the widths
  ``min_step_width .. max_step_width`` and the step times ``t_min .. t_max``;
* the step times: ``t_min``, ``t_max`` are eq. (4)'s bounds of a whole step
  (``regeneration.lower_bounds[1]``, ``upper_bounds[1]``), and ``t_swing,min`` is what the loop
  needs of a swing to apply a plan: the regeneration latency and half the double support (the
  original's is 0 outside its dynamically consistent swing mode);
* without ``regeneration.sagittal`` the step length is the commanded one and the sagittal
  equality is dropped (``b_x`` stays at its nominal): the timing follows the lateral DCM alone;
* the original plans one step; the footstep after it keeps the commanded width from it and the
  commanded time (``T1 = T2 = T_nom``).

It is a point-foot method designed for 0.25 s steps: at COMAN's 1 s step τ ~ 76, so a 2 cm DCM
error asks for a ~1.5 m step, and its answer to an inward push is the shortest step at the inner
width limit (the original's answer, for any of these weights).
"""

from __future__ import annotations

import math
import time as wallclock

import numpy as np

from gaitregen.methods import StepAdjustment, StepContext, StepPlan

# Source weights (demos/demo_reactive_planners_bolt_step_adjustment.py line 89) and the τ scaling
SOURCE_WEIGHTS = (1.0, 1.0, 5.0, 1000.0, 1000.0)   # u_x, u_y [1/m²], τ [-], b_x, b_y [1/m²]
SLACK_WEIGHT = 1e5                                 # ψ [1/m²]
SOURCE_STEP_TIME = 0.25                            # [s] the original's t_nom (dcm_vrp_planner.cpp
#                                                    line 25)
SOURCE_COM_HEIGHT = 0.36487417                     # [m] the demo's com_height (line 86)


def source_tau_nominal() -> float:
    """τ_nom of the source: e^{ω 0.25 s} with the Bolt demo's ω = √(9.81 / 0.365 m) [-]."""
    return math.exp(math.sqrt(9.81 / SOURCE_COM_HEIGHT) * SOURCE_STEP_TIME)


def nominal_dcm_offset(omega: float, step_time: float, step_length: float, step_width: float,
                       stance_side: int) -> np.ndarray:
    """The DCM at a foot exchange relative to the new foot in a periodic LIP gait, x and y [m].

    Sagittal: ``L / (e^{ωT} - 1)``; lateral: ``side·W / (1 + e^{ωT})`` toward the previous
    stance foot (Khadiv et al. 2016, Sec. III; ``dcm_vrp_planner.cpp`` lines 119-121). From the
    DCM's periodicity: with alternating footsteps W apart, ``d τ + side W = -d`` at the start of
    each step. ``step_time`` [s] is the step's, ``stance_side`` +1 when the present stance is
    left.
    """
    tau = math.exp(omega * step_time)
    return np.array((step_length / (tau - 1.0), stance_side * step_width / (1.0 + tau)))


class DcmTiming(StepAdjustment):
    """The QP of the module docstring, built once (CasADi ``conic`` with DAQP, a dual active-set
    method as the original's eigen-quadprog)."""

    name = "dcm_timing"
    RESOLVE = "continuous"        # re-solved every planner cycle (dcm_reactive_stepper.cpp)
    FREEZE_TIME = 0.0             # until the touchdown (the loop's latency bounds it)
    START = "plan"                # the steps re-planned under the running reference
    LATE_REGENERATION = "lengthen"   # no T0 freeze: the τ bound decides (line 216)
    N = 9   # [u_x, u_y, τ, b_x, b_y, ψ0, ψ1, ψ2, ψ3]

    def __init__(self, setup):
        super().__init__(setup)
        import casadi as ca

        self._ca = ca
        c = setup.config
        self.step_bounds = (c.lower_bounds[1], c.upper_bounds[1])     # [s] t_min, t_max
        self.length_bounds = (c.lower_bounds[3], c.upper_bounds[3])   # [m] l_min, l_max
        self.swing_min = c.latency + 0.5 * setup.params.double_support_time   # [s]
        h = ca.Sparsity.diag(self.N)
        a = ca.Sparsity.dense(6, self.N)
        # DAQP through CasADi: a dual active-set method, as the original's eigen-quadprog
        # (Goldfarb-Idnani); deterministic. CasADi's qrqp failed on states whose optimum sits
        # on several bounds at once (the shortest step, the inner width and a slack: "Failed to
        # calculate search direction", iteration limit; tests/test_methods.py)
        self._solver = ca.conic("dcm_timing", "daqp", {"h": h, "a": a},
                                {"error_on_fail": False})

    def nominal(self, context: StepContext) -> tuple[np.ndarray, float, float]:
        """The commanded step relative to the present stance foot, (l_nom, w_nom) [m], and the
        commanded step time T_nom [s]."""
        if context.commanded_landings_in_world is not None and \
                context.commanded_stance_in_world is not None:
            step = context.commanded_landings_in_world[0] - context.commanded_stance_in_world
        else:   # the first step: the running plan's
            step = context.planned_landings_in_world[0] - context.stance_in_world
        times = context.commanded_times or context.nominal_times
        return np.asarray(step, dtype=float), float(times[0]), float(times[1])

    @staticmethod
    def plan_consistency(context: StepContext) -> tuple[np.ndarray, np.ndarray | None]:
        """(the running plan's own LIP error over the rest of the step, x and y [m]; its DCM
        offset at the step's end from the next footstep [m], or None without a reference):
        ``m = (ξ_end - u0) - (ξ_ref - u0) e^{ω T0}`` from the plan's DCM now and at the step's
        end. The equality becomes ``u + b - ξ_0 τ = m`` and the nominal offset the plan's, so
        that the running plan's own state gives the running plan (module docstring)."""
        now = context.reference_dcm_in_world
        end = context.reference_dcm_at_step_end_in_world
        if now is None or end is None:
            return np.zeros(2), None
        u0 = context.stance_in_world
        predicted = (now - u0) * math.exp(context.omega * float(context.nominal_times[0]))
        return (end - u0) - predicted, end - context.planned_landings_in_world[0]

    def problem(self, context: StepContext):
        """The QP data (H diagonal, g, A, lba, uba, lbx, ubx) in the scaled variables (τ / τ_nom),
        the scaled nominal values, the time elapsed in the step [s], the next step time [s] and
        τ_nom."""
        omega, side = context.omega, context.stance_side
        elapsed = max(float(context.time - context.step_start_time), 0.0)
        u_nom, t_nom, t_next = self.nominal(context)
        tau_nom = math.exp(omega * t_nom)
        b_nom = nominal_dcm_offset(omega, t_nom, float(u_nom[0]), abs(float(u_nom[1])), side)
        xi0 = context.dcm_in_stance() * math.exp(-omega * elapsed)
        lip_error, b_own = self.plan_consistency(context)
        if b_own is not None:
            b_nom = b_own
        t_min, t_max = self.step_bounds
        tau_short, tau_long = math.exp(omega * t_min), math.exp(omega * t_max)
        lo, hi = context.min_step_width, context.max_step_width
        b_y = sorted((side * lo / (1.0 + tau_long), side * hi / (1.0 + tau_short)))
        b_x = sorted((self.length_bounds[0] / (tau_short - 1.0),
                      self.length_bounds[1] / (tau_short - 1.0)))
        tau_weight = SOURCE_WEIGHTS[2] * (source_tau_nominal() / tau_nom) ** 2
        weights = np.array((SOURCE_WEIGHTS[0], SOURCE_WEIGHTS[1], tau_weight,
                            SOURCE_WEIGHTS[3], SOURCE_WEIGHTS[4], *(SLACK_WEIGHT,) * 4))
        nominal = np.array((*u_nom, tau_nom, *b_nom, 0.0, 0.0, 0.0, 0.0))
        tau_low = math.exp(omega * max(t_min, elapsed + self.swing_min))
        y_band = (-hi, -lo) if side > 0 else (lo, hi)
        lbx = np.array((self.length_bounds[0], y_band[0], tau_low, -math.inf, -math.inf,
                        -math.inf, -math.inf, -math.inf, -math.inf))
        ubx = np.array((self.length_bounds[1], y_band[1], tau_long, math.inf, math.inf,
                        math.inf, math.inf, math.inf, math.inf))
        if tau_low > tau_long:   # past the longest step: end it as soon as the swing can
            ubx[2] = tau_low
        if not context.sagittal:   # the commanded step length: x out of the problem (u_x fixed,
            lbx[0] = ubx[0] = u_nom[0]   # b_x at its nominal, no x equality below)
            b_x = [-math.inf, math.inf]
        # solved in τ / τ_nom (the same optimum; the QP's numbers stay of order 1)
        scale = np.ones(self.N)
        scale[2] = tau_nom
        H = weights * scale ** 2
        g = -weights * nominal * scale
        lbx, ubx, nominal = lbx / scale, ubx / scale, nominal / scale
        A = np.zeros((6, self.N))
        A[0, [0, 3]] = 1.0                 # u_x + b_x - ξ0_x τ = m_x
        A[0, 2] = -xi0[0] * tau_nom
        A[1, [1, 4]] = 1.0                 # u_y + b_y - ξ0_y τ = m_y
        A[1, 2] = -xi0[1] * tau_nom
        A[2, 3], A[2, 6] = 1.0, 1.0        # b_x + ψ1 <= b_x,max
        A[3, 3], A[3, 5] = -1.0, 1.0       # -b_x + ψ0 <= -b_x,min
        A[4, 4], A[4, 7] = 1.0, 1.0        # b_y + ψ2 <= b_y,max
        A[5, 4], A[5, 8] = -1.0, 1.0       # -b_y + ψ3 <= -b_y,min
        lba = np.array((*lip_error, -math.inf, -math.inf, -math.inf, -math.inf))
        uba = np.array((*lip_error, b_x[1], -b_x[0], b_y[1], -b_y[0]))
        if not context.sagittal:
            lba[0], uba[0] = -math.inf, math.inf
        return H, g, A, lba, uba, lbx, ubx, nominal, elapsed, t_next, tau_nom

    def plan(self, state, context: StepContext) -> StepPlan:
        started = wallclock.perf_counter()
        ca = self._ca
        H, g, A, lba, uba, lbx, ubx, nominal, elapsed, t_next, tau_nom = self.problem(context)
        if not all(np.isfinite(x).all() for x in (g, A, nominal)):
            return StepPlan.failed("non-finite input: DCM or plan", self.name,
                                   wallclock.perf_counter() - started)
        bounded = [np.where(np.isfinite(b), b, np.sign(b) * 1e20) for b in (lba, uba, lbx, ubx)]
        out = self._solver(h=ca.DM(ca.Sparsity.diag(self.N), H), g=g, a=A, lba=bounded[0],
                           uba=bounded[1], lbx=bounded[2], ubx=bounded[3],
                           x0=np.clip(nominal, lbx, ubx))
        stats = self._solver.stats()
        elapsed_s = wallclock.perf_counter() - started
        z = np.asarray(out["x"]).ravel()
        if not stats.get("success", False):
            return StepPlan.failed(f"daqp: {stats.get('return_status', 'failed')}",
                                   self.name, elapsed_s)
        u, tau, slack = z[0:2], float(z[2]) * tau_nom, z[5:9]
        step_time = math.log(tau) / context.omega
        T0 = step_time - elapsed
        foot = context.stance_in_world + u
        u_nom = nominal[0:2]   # unscaled
        foot2_y = float(foot[1] - u_nom[1])   # the commanded width from foot 1, other side
        feet = context.clamp_width(float(foot[1]), foot2_y)
        used = " (viability slack used)" if float(np.max(np.abs(slack))) > 1e-6 else ""
        return StepPlan(T=(T0, t_next, t_next), step_length=float(u[0]),
                        footsteps_y=feet, lip_footsteps_y=(float(foot[1]), foot2_y),
                        status=f"ok{used}", success=True, solver="dcm_timing/daqp",
                        cost=float(out["cost"]) + float(0.5 * H @ nominal ** 2),
                        iterations=stats.get("iter_count"),
                        solve_time_s=elapsed_s, v=(T0, t_next, t_next, float(u[0]),
                                                   *z[3:5], *slack))
