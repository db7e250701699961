"""``regeneration.method = "ihmc_icp"``: IHMC's capture-point step adjustment and swing speed-up.

As ihmcrobotics/ihmc-open-robotics-software runs it in its walking controller, read from
``ErrorBasedStepAdjustmentController`` (``compute``, ``projectAdjustedStepIntoCaptureRegion``,
``deadbandAndApplyStepAdjustment``), ``OneStepCaptureRegionCalculator``, ``SwingSpeedUpCalculator``,
``WalkingSingleSupportState.requestSwingSpeedUpIfNeeded`` and ``SwingState.requestSwingSpeedUp``,
and the defaults of ``StepAdjustmentParameters`` and ``AtlasWalkingControllerParameters``. Asked
every reference period during the swing (``RESOLVE = "continuous"``: IHMC computes every control
tick and keeps the adjusted footstep as the next tick's nominal), a plan:

1. **Capture region.** With ``t_s`` the swing time the running plan has left, the allowable CoP
   area is the stance sole shrunk by the CoP distances from its front, back, inside and outside
   (``computeLimitedAreaForCoP``). If the capture point ``ξ`` is inside it the robot needs no
   step to stop and the region is the whole reachable area (no adjustment). Otherwise the region
   is where a foot placed at touchdown captures the robot: ``p + λ (ξ - p)`` for ``p`` in the
   CoP area and ``λ >= e^{ω t_s}``, out to the kinematic limit (1.5 x the longest step,
   ``OneStepCaptureRegionCalculator``'s far points): a convex set, the hull of the CoP area's
   two images at the near and the far ``λ``.
2. **Projection.** The running plan's next footstep (the nominal) is projected orthogonally onto
   the reachable part of the region, or, when the two do not meet, onto the region and then onto
   the reachable area (``projectAdjustedStepIntoCaptureRegion``). Reachable: the non-crossing
   width band ``min_step_width .. max_step_width`` and the step-length bounds (the planned length
   without ``regeneration.sagittal``); IHMC's cross-over steps are off by default there too.
3. **Deadband.** An adjustment shorter than ``DEADBAND`` is dropped
   (``deadbandAndApplyStepAdjustment``).
4. **Swing speed-up.** When the capture-point error against the plan's exceeds
   ``SPEED_UP_ERROR`` or the footstep was adjusted: with the plan's capture point and CMP now and
   its capture point at touchdown, the time the disturbance took off the swing is
   ``Δt = ln(|CMP - ξ_proj| / |CMP - ξ_des|) / ω`` (``SwingSpeedUpCalculator``, ``ξ_proj`` the
   capture point projected on the plan's capture-point path); the remaining swing becomes
   ``t_s / f`` with ``f = t_s / (t_s - Δt)`` when ``f > 1.1``, at most the factor that leaves the
   whole swing ``MIN_SWING_TIME`` long (``SwingState.requestSwingSpeedUp``). Steps are never
   lengthened; ``T1 = T2`` are the commanded step times; the footstep after the adjusted one keeps
   the running plan's width from it.

IHMC's figures are for Atlas; lengths are scaled here by COMAN's leg length over Atlas's,
``LENGTH_SCALE`` = (0.2258 + 0.201) / (0.422 + 0.374) = 0.536 (AtlasPhysicalProperties
``thighLength``, ``shinLength``), times by its square root (Froude scaling). What departs: the
step ends at the *planned* touchdown (IHMC's is contact-driven: a foot that lands early or late
ends the swing there); the error-based shift of the nominal (``considerICPErrorForStepAdjustment``)
and the multi-step capture region are left out (a single next step is adjusted); the allowable
CoP area is the sole's rectangle.
"""

from __future__ import annotations

import math
import time as wallclock

import numpy as np

from gaitregen.methods import StepAdjustment, StepContext, StepPlan
from gaitregen.model import SHANK_LENGTH, THIGH_LENGTH

ATLAS_LEG_LENGTH = 0.422 + 0.374
"""[m] Atlas's thigh and shin (AtlasPhysicalProperties ``thighLength``, ``shinLength``)."""
LENGTH_SCALE = (THIGH_LENGTH + SHANK_LENGTH) / ATLAS_LEG_LENGTH
"""[-] COMAN's leg (thigh and shank as coman.xml gives them, gaitregen.model.COMAN) over Atlas's:
IHMC's lengths are scaled by this, its times by its root."""
TIME_SCALE = math.sqrt(LENGTH_SCALE)

DEADBAND = 0.02 * LENGTH_SCALE
"""[m] the step adjustment's deadband (AtlasStepAdjustmentParameters ``getAdjustmentDeadband``
0.02 m, scaled)."""
COP_FROM_FRONT = 0.02 * LENGTH_SCALE    # [m] StepAdjustmentParameters getCoPDistanceFromFrontOfFoot
COP_FROM_BACK = 0.05 * LENGTH_SCALE     # [m] ... FromBackOfFoot
COP_FROM_INSIDE = 0.01 * LENGTH_SCALE   # [m] ... FromInsideOfFoot
COP_FROM_OUTSIDE = 0.03 * LENGTH_SCALE  # [m] ... FromOutsideOfFoot
SPEED_UP_ERROR = 0.05 * LENGTH_SCALE
"""[m] the capture-point error above which the swing is sped up
(AtlasWalkingControllerParameters ``getICPErrorThresholdToSpeedUpSwing`` 0.05 m, scaled)."""
MIN_SWING_TIME = 0.3 * TIME_SCALE
"""[s] the shortest swing a speed-up leaves (AtlasWalkingControllerParameters
``getMinimumSwingTimeForDisturbanceRecovery``, 0.3 s in simulation, scaled)."""
SPEED_UP_FACTOR_MIN = 1.1
"""[-] a speed-up smaller than this is not applied (``SwingState.requestSwingSpeedUp``)."""
MIN_TIME_FOR_ADJUSTMENT = 0.02 * TIME_SCALE
"""[s] no adjustment with less swing left (StepAdjustmentParameters
``getMinimumTimeForStepAdjustment`` 0.02 s, scaled; the loop's latency bounds it anyway)."""
FAR_REACH = 1.5
"""[-] the capture region's far points at this times the longest step
(ErrorBasedStepAdjustmentController: ``1.5 * lengthLimit``)."""


# ---- convex polygons (counter-clockwise vertex arrays, (n, 2)) ------------------------------
def convex_hull(points: np.ndarray) -> np.ndarray:
    """The convex hull of ``points`` (n, 2), counter-clockwise (Andrew's monotone chain)."""
    pts = sorted({(float(x), float(y)) for x, y in points})
    if len(pts) <= 2:
        return np.array(pts, dtype=float)

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1], dtype=float)


def inside(polygon: np.ndarray, point: np.ndarray, tolerance: float = 1e-12) -> bool:
    """Whether ``point`` is in the counter-clockwise convex ``polygon`` (its edge included)."""
    n = len(polygon)
    if n < 3:
        return False
    for i in range(n):
        a, b = polygon[i], polygon[(i + 1) % n]
        if (b[0] - a[0]) * (point[1] - a[1]) - (b[1] - a[1]) * (point[0] - a[0]) < -tolerance:
            return False
    return True


def clip_to_box(polygon: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """``polygon`` intersected with the box ``low .. high`` (Sutherland-Hodgman); empty (0, 2)
    if they do not meet."""
    out = [tuple(p) for p in polygon]
    for axis, bound, keep_below in ((0, high[0], True), (0, low[0], False),
                                    (1, high[1], True), (1, low[1], False)):
        if not out:
            break
        clipped = []
        for i, current in enumerate(out):
            previous = out[i - 1]
            inside_now = current[axis] <= bound if keep_below else current[axis] >= bound
            inside_before = previous[axis] <= bound if keep_below else previous[axis] >= bound
            if inside_now != inside_before:
                share = (bound - previous[axis]) / (current[axis] - previous[axis])
                clipped.append(tuple(previous[k] + share * (current[k] - previous[k])
                                     for k in (0, 1)))
            if inside_now:
                clipped.append(current)
        out = clipped
    return np.array(out, dtype=float).reshape(-1, 2)


def project(polygon: np.ndarray, point: np.ndarray) -> np.ndarray:
    """The point of the convex ``polygon`` (a vertex array, or a single point) closest to
    ``point``."""
    point = np.asarray(point, dtype=float)
    if len(polygon) == 1:
        return polygon[0].copy()
    if len(polygon) >= 3 and inside(polygon, point):
        return point.copy()
    best, best_d = None, math.inf
    for i in range(len(polygon)):
        a, b = polygon[i], polygon[(i + 1) % len(polygon)]
        edge = b - a
        share = 0.0 if not edge.any() else min(max(float((point - a) @ edge / (edge @ edge)),
                                                   0.0), 1.0)
        candidate = a + share * edge
        d = float(np.hypot(*(candidate - point)))
        if d < best_d:
            best, best_d = candidate, d
    return best


def box(low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """The box ``low .. high`` as a counter-clockwise polygon."""
    return np.array(((low[0], low[1]), (high[0], low[1]), (high[0], high[1]),
                     (low[0], high[1])), dtype=float)


class IhmcIcp(StepAdjustment):
    """IHMC's step adjustment and swing speed-up (module docstring)."""

    name = "ihmc_icp"
    RESOLVE = "continuous"                 # computed every control tick during the swing
    FREEZE_TIME = MIN_TIME_FOR_ADJUSTMENT
    START = "plan"                # the steps re-planned under the running reference
    LATE_REGENERATION = "lengthen"         # adjusted late in the swing too (no T0 freeze)

    def __init__(self, setup):
        super().__init__(setup)
        c = setup.config
        self.length_bounds = (c.lower_bounds[3], c.upper_bounds[3])   # [m] x_SL

    def cop_area(self, context: StepContext) -> np.ndarray:
        """The allowable CoP area about the stance ankle, x and y [m], a polygon."""
        side = context.stance_side   # +1: left stance, its outside is +y
        toe = context.robot.sole_toe     # [m] the toe ahead of the ankle (COMAN: 0.13)
        heel = context.robot.sole_heel   # [m] the heel behind it (COMAN: 0.07)
        half = context.robot.sole_half_width
        outer, inner = half - COP_FROM_OUTSIDE, half - COP_FROM_INSIDE
        y = sorted((side * outer, -side * inner))
        return box(np.array((-heel + COP_FROM_BACK, y[0])),
                   np.array((toe - COP_FROM_FRONT, y[1])))

    def reachable(self, context: StepContext) -> tuple[np.ndarray, np.ndarray]:
        """The reachable next footstep about the stance ankle, (low, high) x and y [m]."""
        side, lo, hi = context.stance_side, context.min_step_width, context.max_step_width
        y = (-hi, -lo) if side > 0 else (lo, hi)
        x = self.length_bounds if context.sagittal else (context.step_length_ref,) * 2
        return np.array((x[0], y[0])), np.array((x[1], y[1]))

    def capture_region(self, context: StepContext, swing_left: float) -> np.ndarray | None:
        """The one-step capture region about the stance ankle for ``swing_left`` [s], a polygon,
        or None when the capture point is inside the allowable CoP area (no step needed)."""
        cop = self.cop_area(context)
        xi = context.dcm_in_stance()
        if inside(cop, xi):
            return None
        near = math.exp(context.omega * max(swing_left, 0.0))
        reach = FAR_REACH * max(abs(self.length_bounds[0]), abs(self.length_bounds[1]),
                                context.max_step_width)
        distance = float(np.min(np.hypot(*(xi - cop).T)))   # the CoP area's nearest vertex
        far = max(near, reach / max(distance, 1e-9))
        images = [p + lam * (xi - p) for lam in (near, far) for p in cop]
        return convex_hull(np.array(images))

    def speed_up(self, context: StepContext, swing_left: float, adjusted: bool) -> float:
        """The swing time left after IHMC's speed-up [s] (``swing_left`` when none applies)."""
        omega = context.omega
        xi = context.dcm_in_stance() + context.stance_in_world
        desired = context.reference_dcm_in_world
        final = context.reference_dcm_at_touchdown_in_world
        cmp = context.reference_zmp_in_world
        if desired is None or final is None or cmp is None or swing_left <= 0.0:
            return swing_left
        error = float(np.hypot(*(desired - xi)))
        if not (error > SPEED_UP_ERROR or adjusted):
            return swing_left
        segment = final - desired
        if float(np.hypot(*segment)) < 1e-10:
            return swing_left
        share = float((xi - desired) @ segment / (segment @ segment))
        projected = desired + (share if share < 0.0 else min(share, 1.0)) * segment
        expected = float(np.hypot(*(cmp - desired)))
        if expected < 1e-12:
            return swing_left
        ratio = float(np.hypot(*(cmp - projected))) / expected
        delta = 0.0 if ratio < 1e-3 else math.log(ratio) / omega
        remaining = swing_left - delta
        factor = swing_left / remaining if remaining > 1e-3 else math.inf
        swing = context.touchdown_time - context.lift_off_time   # the whole swing [s]
        max_factor = max(swing / MIN_SWING_TIME, 1.0)
        if not factor > SPEED_UP_FACTOR_MIN:
            return swing_left
        return swing_left / min(factor, max_factor)

    def plan(self, state, context: StepContext) -> StepPlan:
        started = wallclock.perf_counter()
        nominal_times = tuple(float(t) for t in context.nominal_times)
        swing_left = float(context.touchdown_time - context.time)
        landing1, landing2 = context.planned_landings_in_world
        nominal = np.asarray(landing1, dtype=float) - context.stance_in_world
        xi = context.dcm_in_stance()
        if not (np.isfinite(xi).all() and math.isfinite(swing_left)):
            return StepPlan.failed("non-finite input: DCM or plan", self.name,
                                   wallclock.perf_counter() - started)
        low, high = self.reachable(context)
        reach = box(low, high)
        region = self.capture_region(context, swing_left)
        status = "ok"
        if swing_left < MIN_TIME_FOR_ADJUSTMENT:
            target = nominal   # frozen in the world
        elif region is None:
            target = project(reach, nominal)
        else:
            reachable_region = clip_to_box(region, low, high)
            if len(reachable_region):
                target = project(reachable_region, nominal)
            else:
                target = project(reach, project(region, nominal))
                status = "ok (capture region out of reach)"
        adjustment = target - nominal
        adjusted = float(np.hypot(*adjustment)) >= DEADBAND
        if not adjusted:
            target = nominal
        new_swing = self.speed_up(context, swing_left, adjusted)
        if new_swing < swing_left - 1e-9:
            status += f" (swing sped up by {swing_left - new_swing:.3f} s)"
        T0 = nominal_times[0] - (swing_left - new_swing)
        foot = context.stance_in_world + target
        foot2_y = float(foot[1] + (landing2[1] - landing1[1]))
        feet = context.clamp_width(float(foot[1]), foot2_y)
        times = context.commanded_times or nominal_times
        return StepPlan(T=(T0, float(times[1]), float(times[2])),
                        step_length=float(target[0]), footsteps_y=feet,
                        lip_footsteps_y=(float(foot[1]), foot2_y), status=status,
                        success=True, solver="ihmc_icp",
                        cost=float(np.hypot(*adjustment)), iterations=None,
                        solve_time_s=wallclock.perf_counter() - started)
