"""Initial gait pattern (Kryczka et al., IROS 2015, Sec. II-A; their ref. [7]).

From an average forward velocity the generator plans footsteps, a ZMP reference, the swing-foot
trajectories, the COM (ZMP preview control on the cart-table model, Kajita et al. 2003) and the
pelvis. With a multi-body model in the loop (Kajita's two-stage preview control) the pelvis is
corrected so that the multi-body ZMP, not only the cart-table one, tracks the reference.

Timeline (all times [s] from the pattern start, ``T = step_time``, ``T_ds = double_support_time``,
``T_ss = T - T_ds``, ``T_w = T / 2`` the weight-shift time):

* ``[0, standing_time)``: standing, ZMP at the midpoint of the feet (side by side, ``x = 0``,
  ``y = +-step_width/2``).
* ``[standing_time, standing_time + T_w)``: weight shift, ZMP linear from the midpoint to the first
  stance ankle.
* step ``i`` (1-based) lifts its swing foot at ``t_i = standing_time + T_w + (i - 1) T``; single
  support ``[t_i, t_i + T_ss)`` with the ZMP at the stance ankle; the swing foot lands at
  ``t_i + T_ss``; double support ``[t_i + T_ss, t_i + T)`` with the ZMP linear from the old to the
  new stance ankle. A footstep's ``start_time`` is ``t_i`` and its planned ``duration`` is ``T``.
  The LIP idealisation (instantaneous foot exchange, :mod:`gaitregen.lip`) puts the exchange at
  the middle of the double support.
* after the last touchdown: final shift, ZMP linear from the last stance ankle to the midpoint of
  the feet over ``T_w``, then standing for at least ``settle_time`` until ``duration``.

Start/stop rule (step length ``L = velocity * step_time`` between consecutive footprints): the
first and the second-to-last footprints advance ``L/2``, the others ``L``, and the last step
closes the feet side by side. The pattern is thus symmetric in time: the first and the last swing
travel ``L/2``, the steady ones ``2L``.

The same ZMP, ankle and support trajectories serve a regenerated plan
(:mod:`gaitregen.regeneration`), which starts mid-plan from the present feet, ZMP and swing phase.
:class:`RunningPattern` is what the loop samples: the latest pattern, each new one blended in
(:class:`Blend`).

Frames: ``_in_world`` in this codebase means *the pattern's world*, the frame the controller
lives in: the references here, the COM estimate (:mod:`gaitregen.estimator`) and the measured
ZMP the feedback uses, all anchored on the reference foot positions (paper Sec. III-A): x
forward, y left, z up, origin on the floor between the initial feet. The simulator's world
(MuJoCo's: the true COM, the real feet, ``mjData.xpos``, the push forces) is written
``_in_sim``. The two coincide when the robot starts and share their axes; they drift apart as
the real feet land away from their references (README "Units and frames").
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import NamedTuple, Protocol

import numpy as np

from gaitregen.errors import GaitregenError
from gaitregen.lip import lateral_limit_cycle, propagate, sagittal_steady_state
from gaitregen.preview import PreviewController

SUPPORT_DOUBLE = 0  # both feet on the ground (standing, weight shift, double support)
SUPPORT_LEFT = 1  # the left foot alone supports
SUPPORT_RIGHT = 2  # the right foot alone supports

_FEET = ("left", "right")

SETTLE_TIME = 1.0
"""[s] minimum standing after the final shift (assumed: about 4 LIP time constants for COMAN,
k = 0.23 s, enough for the COM to come to rest); not a scenario key."""

MULTIBODY_PASSES = 2
"""ZMP corrections of the second preview stage with the multi-body model (Kajita's two-stage
preview control; assumed: on test_pattern's point-mass model two passes leave 0.6-0.8 mm RMS of
multi-body ZMP error, against 3-10 mm with the first stage only)."""


@dataclass(frozen=True, kw_only=True)
class GaitParameters:
    """What the initial pattern is made from: the scenario's ``[gait]`` table, the run's duration
    and the robot's heights (:meth:`from_config`). No field has a default here: the defaults, their
    units and sources are the scenario schema's (:class:`gaitregen.scenario.GaitConfig`).

    Attributes:
        com_height: LIP / cart-table COM height above the ground [m], from the caller's model.
        pelvis_height: pelvis origin height above the ground [m], kept constant, from the caller.
        velocity: average forward velocity [m/s]; 0 = stepping in place (paper Sec. IV-B).
        step_time: full step duration incl. double support [s] (paper T_ref, Sec. II-B).
        step_width: lateral distance between the feet [m].
        double_support_time: double support per step [s].
        swing_height: swing ankle apex above its ground height [m].
        standing_time: standing before the weight shift [s].
        settle_time: minimum standing after the final shift [s] (:data:`SETTLE_TIME`).
        duration: total pattern length [s]; as many steps as fit, then standing.
        ankle_height: ankle axis above the sole [m], from the caller's model
            (:data:`gaitregen.model.ANKLE_HEIGHT`).
        first_swing_foot: ``"right"`` (first stance foot left) or ``"left"``.
    """

    com_height: float
    pelvis_height: float
    velocity: float
    step_time: float
    step_width: float
    double_support_time: float
    swing_height: float
    standing_time: float
    settle_time: float
    duration: float
    ankle_height: float
    first_swing_foot: str

    @classmethod
    def from_config(cls, gait, *, duration: float, com_height: float, pelvis_height: float,
                    ankle_height: float, settle_time: float = SETTLE_TIME) -> GaitParameters:
        """The parameters of a scenario's ``[gait]`` table (a
        :class:`gaitregen.scenario.GaitConfig`) over ``duration`` [s], for a robot with these
        COM, pelvis and ankle heights [m]."""
        return cls(velocity=gait.velocity, step_time=gait.step_time, step_width=gait.step_width,
                   double_support_time=gait.double_support_time, swing_height=gait.swing_height,
                   standing_time=gait.standing_time, first_swing_foot=gait.first_swing_foot,
                   duration=duration, com_height=com_height, pelvis_height=pelvis_height,
                   ankle_height=ankle_height, settle_time=settle_time)

    def __post_init__(self):
        for name in ("com_height", "pelvis_height", "step_time", "step_width",
                     "double_support_time", "duration"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0.0):
                raise GaitregenError(f"GaitParameters.{name} must be > 0, got {value!r}")
        for name in ("swing_height", "standing_time", "settle_time", "ankle_height"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0.0):
                raise GaitregenError(f"GaitParameters.{name} must be >= 0, got {value!r}")
        if not np.isfinite(self.velocity):
            raise GaitregenError(f"GaitParameters.velocity must be finite, got {self.velocity!r}")
        if not self.double_support_time < self.step_time:
            raise GaitregenError(
                f"GaitParameters.double_support_time must be < step_time = {self.step_time!r} s, "
                f"got {self.double_support_time!r}")
        if self.first_swing_foot not in _FEET:
            raise GaitregenError(f"GaitParameters.first_swing_foot must be 'left' or 'right', "
                                 f"got {self.first_swing_foot!r}")

    @property
    def step_length(self) -> float:
        """Steady distance between consecutive footprints ``velocity * step_time`` [m]."""
        return self.velocity * self.step_time

    @property
    def single_support_time(self) -> float:
        """``step_time - double_support_time`` [s]."""
        return self.step_time - self.double_support_time

    @property
    def weight_shift_time(self) -> float:
        """Initial and final ZMP shift between the feet midpoint and a foot [s].

        Assumed ``step_time / 2``: from standing at rest, a gentler shift than the in-gait double
        support keeps the first lateral sway close to the limit cycle's.
        """
        return 0.5 * self.step_time


@dataclass(frozen=True)
class Footstep:
    """One planned step.

    Attributes:
        index: 1-based; step 1 is the first swing.
        foot: the swing foot that lands, ``"left"`` or ``"right"``.
        start_time: lift-off of the swing foot [s].
        duration: planned step duration, single support and the following double support [s].
        single_support_time: swing duration [s]; touchdown at ``start_time + single_support_time``.
        landing_in_world: ankle position ``(x, y)`` where the swing foot lands [m].
    """

    index: int
    foot: str
    start_time: float
    duration: float
    single_support_time: float
    landing_in_world: tuple[float, float]

    @property
    def stance_foot(self) -> str:
        """The foot that supports during this step's single support."""
        return "left" if self.foot == "right" else "right"

    @property
    def touchdown_time(self) -> float:
        """Touchdown of the swing foot [s]."""
        return self.start_time + self.single_support_time


class MultiBodyModel(Protocol):
    """What the two-stage preview control needs from a robot model (feet flat, pelvis upright)."""

    def com_in_world(self, pelvis_in_world: np.ndarray, l_ankle_in_world: np.ndarray,
                     r_ankle_in_world: np.ndarray) -> np.ndarray:
        """Whole-body COM (N, 3) [m] for pelvis and ankle positions (N, 3) each [m]."""
        ...

    def zmp_in_world(self, dt: float, pelvis_in_world: np.ndarray,
                     l_ankle_in_world: np.ndarray, r_ankle_in_world: np.ndarray) -> np.ndarray:
        """Multi-body ZMP on the ground (N, 2) [m] of trajectories (N, 3) sampled at ``dt`` [s]."""
        ...


class PatternSample(NamedTuple):
    """Every pattern quantity at one time, linearly interpolated (see :class:`GaitPattern`).

    A named tuple (immutable, built positionally or by keyword, cheap enough for the 1 kHz loop).
    The arrays are the sample's own: views of one fresh row per sample, never of the pattern.
    """

    time: float                          # [s]
    com_in_world: np.ndarray             # [m] (3,)
    com_velocity_in_world: np.ndarray    # [m/s] (3,)
    zmp_reference_in_world: np.ndarray   # [m] (2,)
    pelvis_in_world: np.ndarray          # [m] (3,)
    l_ankle_in_world: np.ndarray         # [m] (3,)
    r_ankle_in_world: np.ndarray         # [m] (3,)
    support: int                         # SUPPORT_DOUBLE, SUPPORT_LEFT or SUPPORT_RIGHT


# name and width of the interpolated columns of GaitPattern, in PatternSample order
_SAMPLED = (("com_in_world", 3), ("com_velocity_in_world", 3), ("zmp_reference_in_world", 2),
            ("pelvis_in_world", 3), ("l_ankle_in_world", 3), ("r_ankle_in_world", 3))
SAMPLED_COLUMNS = _SAMPLED   # public: the row layout of GaitPattern.columns (gaitregen.loop_layout)


@dataclass(frozen=True, eq=False)
class GaitPattern:
    """A gait pattern on a uniform time grid; the arrays are copied and made read-only.

    Attributes:
        time: sample times (N,) [s], uniform spacing ``dt``.
        com_in_world: COM reference (N, 3) [m]: the preview-control COM, z = com_height.
        com_velocity_in_world: its velocity (N, 3) [m/s].
        zmp_reference_in_world: ZMP reference on the ground (N, 2) [m].
        pelvis_in_world: pelvis origin (N, 3) [m], orientation upright.
        l_ankle_in_world, r_ankle_in_world: ankle positions (N, 3) [m], feet flat.
        support: (N,) int8, ``SUPPORT_DOUBLE`` (0), ``SUPPORT_LEFT`` (1), ``SUPPORT_RIGHT`` (2).
        footsteps: the planned steps.
        multibody_zmp_in_world: ZMP (N, 2) [m] of the final motion on the multi-body model (the
            cart-table ZMP of the COM when planned without one), for checking.
        multibody_com_in_world: COM (N, 3) [m] of the final motion on the multi-body model (equal
            to ``com_in_world`` without one); it differs from ``com_in_world`` by the second-stage
            corrections. Either may be given as one :class:`DeferredMultibody` for both (a
            regenerated pattern: the loop reads neither): computed on first access.
        steady_lip_com_in_world: closed-form LIP COM (N, 2) [m] with the steady limit cycle
            (:mod:`gaitregen.lip`) during the steady steps, NaN elsewhere.
        parameters: what the pattern was made from, or None.
    """

    time: np.ndarray
    com_in_world: np.ndarray
    com_velocity_in_world: np.ndarray
    zmp_reference_in_world: np.ndarray
    pelvis_in_world: np.ndarray
    l_ankle_in_world: np.ndarray
    r_ankle_in_world: np.ndarray
    support: np.ndarray
    footsteps: tuple[Footstep, ...]
    multibody_zmp_in_world: np.ndarray
    multibody_com_in_world: np.ndarray
    steady_lip_com_in_world: np.ndarray
    parameters: GaitParameters | None = None
    _columns: np.ndarray = field(init=False, repr=False)
    _start_time: float = field(init=False, repr=False)
    _samples_per_second: float = field(init=False, repr=False)
    _last_index: int = field(init=False, repr=False)
    _interval: tuple = field(init=False, repr=False, compare=False)   # sample()'s cache

    def __post_init__(self):
        deferred = self.multibody_com_in_world
        if isinstance(deferred, DeferredMultibody):
            if self.multibody_zmp_in_world is not deferred:
                raise GaitregenError("GaitPattern: a DeferredMultibody stands for both "
                                     "multibody_com_in_world and multibody_zmp_in_world")
            object.__setattr__(self, "_deferred", deferred)
            object.__delattr__(self, "multibody_com_in_world")   # __getattr__ computes them
            object.__delattr__(self, "multibody_zmp_in_world")
        time = _frozen_copy(self.time, float)
        count = time.shape[0]
        if time.ndim != 1 or count < 2:
            raise GaitregenError(f"GaitPattern.time must have shape (N,), N >= 2, got {time.shape}")
        dt = (time[-1] - time[0]) / (count - 1)
        # (np.allclose(np.diff(time), dt, rtol=0, atol=1e-9), without its overhead; NaN fails)
        if not dt > 0.0 or not np.max(np.abs(np.diff(time) - dt)) <= 1e-9:
            raise GaitregenError("GaitPattern.time must be uniformly spaced and increasing")
        object.__setattr__(self, "time", time)
        widths = dict(_SAMPLED, steady_lip_com_in_world=2)
        if not isinstance(deferred, DeferredMultibody):
            widths.update(multibody_zmp_in_world=2, multibody_com_in_world=3)
        for name, width in widths.items():
            array = _frozen_copy(getattr(self, name), float)
            if array.shape != (count, width):
                raise GaitregenError(
                    f"GaitPattern.{name} must have shape ({count}, {width}), got {array.shape}")
            object.__setattr__(self, name, array)
        support = _frozen_copy(self.support, np.int8)
        if support.shape != (count,):
            raise GaitregenError(f"GaitPattern.support must have shape ({count},), "
                                 f"got {support.shape}")
        object.__setattr__(self, "support", support)
        object.__setattr__(self, "footsteps", tuple(self.footsteps))
        columns = np.ascontiguousarray(np.hstack([getattr(self, name) for name, _ in _SAMPLED]))
        columns.setflags(write=False)
        object.__setattr__(self, "_columns", columns)
        object.__setattr__(self, "_start_time", float(time[0]))
        object.__setattr__(self, "_samples_per_second", float(1.0 / dt))
        object.__setattr__(self, "_last_index", count - 1)
        object.__setattr__(self, "_interval", (-1,))

    def __getattr__(self, name: str):
        # only for attributes not set: the deferred multi-body fields (__post_init__)
        deferred = self.__dict__.get("_deferred")
        if deferred is None or name not in ("multibody_com_in_world", "multibody_zmp_in_world"):
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        com, zmp = deferred.compute()
        count = self._last_index + 1
        for field_name, value, width in (("multibody_com_in_world", com, 3),
                                         ("multibody_zmp_in_world", zmp, 2)):
            array = _frozen_copy(value, float)
            if array.shape != (count, width):
                raise GaitregenError(f"GaitPattern.{field_name} must have shape ({count}, "
                                     f"{width}), got {array.shape}")
            object.__setattr__(self, field_name, array)
        del self.__dict__["_deferred"]
        return getattr(self, name)

    @property
    def dt(self) -> float:
        """Sample spacing [s]."""
        return 1.0 / self._samples_per_second

    # ---- read by the compiled loop (gaitregen.compiled) ----------------------------------------
    @property
    def columns(self) -> np.ndarray:
        """The interpolated quantities as one read-only C-contiguous (N, 17) array, columns as
        :data:`SAMPLED_COLUMNS`."""
        return self._columns

    @property
    def start_time(self) -> float:
        """Time of the first sample [s]."""
        return self._start_time

    @property
    def samples_per_second(self) -> float:
        """1 / dt [1/s], the factor sample() uses."""
        return self._samples_per_second
    # ---- end of what the compiled loop reads ---------------------------------------------------

    @property
    def duration(self) -> float:
        """Time from the first to the last sample [s]."""
        return float(self.time[-1] - self.time[0])

    def sample(self, time: float) -> PatternSample:
        """All interpolated quantities at ``time`` [s], held constant outside the grid.

        Linear interpolation between the two neighbouring samples; ``support`` is the earlier
        sample's. Cheap enough for every tick of a 1 kHz loop: the grid interval of the last call
        (its lower row, the difference to the next row and its support) is kept, so the ten
        ticks of a 10 ms interval compute one small row each, ``below + weight * difference``,
        the same floats as without the cache. Mirrored in gaitregen/_loop.c: sample_plain().
        """
        position = (time - self._start_time) * self._samples_per_second
        last = self._last_index
        # the 1e-9 sample makes a time on a grid point (up to rounding) select that point
        grid = min(int(position + 1e-9), last) if position > 0.0 else 0
        interval = self._interval
        if interval[0] != grid:
            interval = self._load_interval(grid)
        _, index, support, below, difference = interval
        weight = min(max(position - index, 0.0), 1.0)
        row = below + weight * difference
        return PatternSample(float(time), row[0:3], row[3:6], row[6:8], row[8:11], row[11:14],
                             row[14:17], support)

    def _load_interval(self, grid: int) -> tuple:
        """(grid index, lower row index, support, lower row, next row - lower row), kept."""
        index = grid - 1 if grid == self._last_index else grid
        below = self._columns[index]
        interval = (grid, index, int(self.support[grid]), below, self._columns[index + 1] - below)
        object.__setattr__(self, "_interval", interval)
        return interval


SAMPLED_FIELDS = tuple(name for name, _ in _SAMPLED)
"""The array fields a pattern sample has (and a :class:`Blend` blends), in PatternSample order."""


# ---- the pattern the loop follows ------------------------------------------------------------
class Blend:
    """Pattern ``old`` until ``start`` [s], then a smooth blend into ``new`` over ``duration`` [s].

    ``old`` may itself be a blend (a chain of regenerations); ``footsteps`` are ``new``'s.
    """

    __slots__ = ("duration", "footsteps", "new", "old", "start")

    def __init__(self, old, new, start: float, duration: float):
        self.old, self.new, self.start, self.duration = old, new, start, duration
        self.footsteps = new.footsteps

    def sample(self, t: float) -> PatternSample:
        """The sample at ``t`` [s]. Mirrored in _loop.c (sample_level)."""
        if t < self.start - 1e-9:
            return self.old.sample(t)
        new = self.new.sample(t)
        if self.duration <= 0.0 or t >= self.start + self.duration:
            return new
        u = (t - self.start) / self.duration
        w = u * u * (3.0 - 2.0 * u)   # smoothstep: no velocity jump at either end
        old = self.old.sample(t)
        values = {name: (1.0 - w) * getattr(old, name) + w * getattr(new, name)
                  for name in SAMPLED_FIELDS}
        return PatternSample(time=float(t), support=new.support, **values)


class RunningPattern:
    """What :class:`gaitregen.simulation.ClosedLoop` samples: the latest pattern, blended in.

    ``footsteps`` are those of the latest pattern (what the plan is now); ``pattern`` is it.
    """

    def __init__(self, pattern: GaitPattern):
        self._node = pattern   # the pattern or Blend chain sampled (public: followed)
        self.pattern = pattern

    @property
    def footsteps(self):
        return self.pattern.footsteps

    @property
    def parameters(self):
        return self.pattern.parameters

    @property
    def followed(self):
        """What :meth:`sample` samples now (read by gaitregen.compiled): a GaitPattern, or a
        :class:`Blend` with ``old`` and ``new`` (each a GaitPattern or a blend), ``start`` [s]
        and ``duration`` [s]."""
        return self._node

    def switch(self, new: GaitPattern, effective_time: float, blend_time: float) -> None:
        """Follow ``new`` from ``effective_time`` [s], blended over ``blend_time`` [s]."""
        self._node = Blend(self._node, new, effective_time, blend_time)
        self.pattern = new

    def sample(self, t: float) -> PatternSample:
        """The sample at ``t`` [s]. Mirrored in _loop.c (sample_pattern)."""
        node = self._node
        if isinstance(node, Blend) and t >= node.start + node.duration:
            self._node = node = node.new   # blend over: drop the chain
        return node.sample(t)


def plan_footsteps(params: GaitParameters) -> tuple[Footstep, ...]:
    """Footsteps filling ``params.duration`` by the module's timeline and start/stop rule."""
    step_time = params.step_time
    first_lift_off = params.standing_time + params.weight_shift_time
    # the last touchdown, the final shift and the settling must fit in the duration
    room = (params.duration - first_lift_off - params.single_support_time
            - params.weight_shift_time - params.settle_time)
    count = int(np.floor(room / step_time + 1e-9)) + 1 if room >= -1e-9 else 0
    if count == 0:
        logging.getLogger("gaitregen").info(
            "pattern of %.3f s has no room for a step: standing only", params.duration)
    swing_foot = params.first_swing_foot
    feet_x = {"left": 0.0, "right": 0.0}
    half_width = 0.5 * params.step_width
    footsteps = []
    for index in range(1, count + 1):
        if index == count:
            advance = 0.0  # close the feet side by side
        elif index == 1 or index == count - 1:
            advance = 0.5 * params.step_length
        else:
            advance = params.step_length
        stance_foot = "left" if swing_foot == "right" else "right"
        feet_x[swing_foot] = feet_x[stance_foot] + advance
        footsteps.append(Footstep(
            index=index, foot=swing_foot, start_time=first_lift_off + (index - 1) * step_time,
            duration=step_time, single_support_time=params.single_support_time,
            landing_in_world=(feet_x[swing_foot],
                              half_width if swing_foot == "left" else -half_width)))
        swing_foot = stance_foot
    return tuple(footsteps)


def generate_pattern(params: GaitParameters, dt: float = 0.01,
                     multibody: MultiBodyModel | None = None,
                     preview: PreviewController | None = None,
                     multibody_passes: int = MULTIBODY_PASSES) -> GaitPattern:
    """The initial gait pattern (paper Sec. II-A).

    Args:
        params: gait parameters.
        dt: sample spacing [s]; 0.01 s, the paper's 10 ms reference period (Sec. II-A).
        multibody: robot model for the two-stage preview control; None plans for a single mass
            (pelvis horizontal position = COM's).
        preview: a prebuilt controller with the same ``dt`` and ``com_height``, or None to build
            one with the default weights.
        multibody_passes: ZMP corrections of the second stage (ignored without ``multibody``).

    Returns:
        The pattern, sampled from 0 to ``params.duration``.
    """
    if not (np.isfinite(dt) and dt > 0.0):
        raise GaitregenError(f"dt must be > 0 s, got {dt!r}")
    if multibody_passes < 0:
        raise GaitregenError(f"multibody_passes must be >= 0, got {multibody_passes!r}")
    if preview is None:
        preview = PreviewController(dt, params.com_height)
    elif abs(preview.dt - dt) > 1e-12 or abs(preview.com_height - params.com_height) > 1e-9:
        raise GaitregenError(
            f"preview controller built for dt = {preview.dt} s, com_height = "
            f"{preview.com_height} m; the pattern needs {dt} s, {params.com_height} m")

    time = np.arange(round(params.duration / dt) + 1) * dt
    footsteps = plan_footsteps(params)
    zmp_reference = zmp_reference_trajectory(params, footsteps, time)
    support = support_phases(footsteps, time)
    l_ankle, r_ankle = ankle_trajectories(params, footsteps, time)

    cart = preview.track(zmp_reference, initial_position=zmp_reference[0])
    count = time.shape[0]
    com = np.empty((count, 3))
    com[:, :2] = cart.position
    com[:, 2] = params.com_height
    com_velocity = np.zeros((count, 3))
    com_velocity[:, :2] = cart.velocity

    pelvis = np.empty((count, 3))
    pelvis[:, :2] = cart.position
    pelvis[:, 2] = params.pelvis_height
    if multibody is None:
        multibody_zmp = cart.zmp
        multibody_com = com
    else:
        pelvis, sensitivity = _match_multibody_com(multibody, cart.position, pelvis,
                                                   l_ankle, r_ankle)
        pelvis, multibody_com, multibody_zmp = _correct_multibody_zmp(
            multibody, preview, zmp_reference, pelvis, l_ankle, r_ankle, sensitivity,
            multibody_passes)

    return GaitPattern(
        time=time, com_in_world=com, com_velocity_in_world=com_velocity,
        zmp_reference_in_world=zmp_reference, pelvis_in_world=pelvis,
        l_ankle_in_world=l_ankle, r_ankle_in_world=r_ankle, support=support,
        footsteps=footsteps, multibody_zmp_in_world=multibody_zmp,
        multibody_com_in_world=multibody_com,
        steady_lip_com_in_world=_steady_lip_com(params, footsteps, time), parameters=params)


def standing_ankles(params: GaitParameters) -> dict[str, np.ndarray]:
    """The ankles (3,) [m] of the standing start: side by side at x = 0, ``step_width`` apart."""
    half_width = 0.5 * params.step_width
    return {"left": np.array([0.0, half_width, params.ankle_height]),
            "right": np.array([0.0, -half_width, params.ankle_height])}


def zmp_reference_trajectory(params: GaitParameters, footsteps, time: np.ndarray,
                             ankles_at_start=None, zmp_at_start=None) -> np.ndarray:
    """Piecewise-linear ZMP reference (N, 2) [m] through the timeline's breakpoints.

    The initial pattern (``zmp_at_start`` None): standing at the midpoint of the
    ``ankles_at_start`` until ``standing_time``, then the weight shift. A regenerated one starts
    at ``zmp_at_start`` (2,) [m] at ``time[0]``, mid-plan; a first footstep lifted off before
    ``time[0]`` is in single support there until its touchdown. ``ankles_at_start``: ``{"left",
    "right"}`` -> ankle (2,) or (3,) [m] at ``time[0]`` (default :func:`standing_ankles`); each
    footstep moves its foot to its landing, and the ZMP ends at the final feet's midpoint
    ``weight_shift_time`` after the last touchdown.
    """
    if ankles_at_start is None:
        ankles_at_start = standing_ankles(params)
    feet = {side: np.array(ankles_at_start[side][:2], dtype=float) for side in _FEET}
    start_time = float(time[0])
    if zmp_at_start is None:
        midpoint = 0.5 * (feet["left"] + feet["right"])
        knots = [(start_time, midpoint), (params.standing_time, midpoint)]
    else:
        knots = [(start_time, np.array(zmp_at_start, dtype=float))]
    for k, step in enumerate(footsteps):
        stance = feet[step.stance_foot]
        if k == 0 and step.start_time < start_time:   # in single support already
            knots.append((step.touchdown_time, stance))
        else:
            knots += [(max(step.start_time, start_time + 1e-6), stance),
                      (step.touchdown_time, stance)]
        feet[step.foot] = np.array(step.landing_in_world)
    if footsteps:
        midpoint = 0.5 * (feet["left"] + feet["right"])
        knots.append((footsteps[-1].touchdown_time + params.weight_shift_time, midpoint))
    knot_time = np.array([t for t, _ in knots])
    knot_zmp = np.array([zmp for _, zmp in knots])
    return np.stack([np.interp(time, knot_time, knot_zmp[:, axis]) for axis in range(2)], axis=1)


def support_phases(footsteps, time: np.ndarray) -> np.ndarray:
    """Support phase per sample (N,) int8: single support from lift-off to touchdown."""
    support = np.full(time.shape, SUPPORT_DOUBLE, dtype=np.int8)
    for step in footsteps:
        single = (time >= step.start_time - 1e-9) & (time < step.touchdown_time - 1e-9)
        support[single] = SUPPORT_LEFT if step.stance_foot == "left" else SUPPORT_RIGHT
    return support


def _quintic(u):
    """``10 u^3 - 15 u^4 + 6 u^5``: 0 to 1 with zero velocity and acceleration at both ends."""
    return u**3 * (10.0 - 15.0 * u + 6.0 * u**2)


def ankle_trajectories(params: GaitParameters, footsteps, time: np.ndarray,
                       ankles_at_start=None, swing_phase_at_start: float = 0.0):
    """Left and right ankle positions (N, 3) [m].

    The swing ankle moves during single support with the quintic ``s = 10 u^3 - 15 u^4 + 6 u^5``
    in x and y (zero velocity and acceleration at lift-off and touchdown) and rises by
    ``swing_height * 64 u^3 (1 - u)^3`` in z (apex at mid swing, zero velocity and acceleration
    at both ends), with ``u`` the swing phase in [0, 1].

    ``ankles_at_start``: ``{"left", "right"}`` -> ankle (3,) [m] at ``time[0]`` (default
    :func:`standing_ankles`). A first footstep lifted off before ``time[0]`` (a regenerated plan
    mid-swing) is in the air there at phase ``swing_phase_at_start`` of its old swing: it
    continues from its ankle at ``time[0]``, its phase re-timed linearly to reach 1 at the new
    touchdown and its x-y quintic rescaled to end at the new landing.
    """
    if ankles_at_start is None:
        ankles_at_start = standing_ankles(params)
    ankles = {side: np.tile(ankles_at_start[side], (time.shape[0], 1)) for side in _FEET}
    start_time = float(time[0])
    for k, step in enumerate(footsteps):
        ankle = ankles[step.foot]
        first, landed = np.searchsorted(time, [step.start_time - 1e-9,
                                               step.touchdown_time - 1e-9])
        landing = np.array(step.landing_in_world)
        if k == 0 and step.start_time < start_time:
            u0 = swing_phase_at_start
            lift_off = np.array(ankles_at_start[step.foot][:2], dtype=float)
            first = 0
            phase = u0 + (1.0 - u0) * (time[first:landed] - start_time) / (
                step.touchdown_time - start_time)
            s0 = _quintic(u0)
            blend = (_quintic(phase) - s0) / max(1.0 - s0, 1e-9)
        else:
            lift_off = ankle[first, :2].copy()
            phase = (time[first:landed] - step.start_time) / step.single_support_time
            blend = _quintic(phase)
        ankle[first:landed, :2] = lift_off + blend[:, None] * (landing - lift_off)
        ankle[first:landed, 2] = (params.ankle_height
                                  + params.swing_height * 64.0 * (phase * (1.0 - phase))**3)
        ankle[landed:, :2] = landing
        ankle[landed:, 2] = params.ankle_height
    return ankles["left"], ankles["right"]


def _steady_lip_com(params: GaitParameters, footsteps, time: np.ndarray) -> np.ndarray:
    """LIP COM (N, 2) [m] on the limit cycle during the steady steps (3 .. n-2), NaN elsewhere.

    A steady step has full-length footprints on both sides of its stance foot; its LIP phase
    runs from the foot exchange at the middle of the preceding double support for ``step_time``.
    """
    lip_com = np.full((time.shape[0], 2), np.nan)
    x_exchange, x_velocity = sagittal_steady_state(params.step_time, params.step_length,
                                                   params.com_height)
    landings = {"left": (0.0, 0.5 * params.step_width), "right": (0.0, -0.5 * params.step_width)}
    for step in footsteps:
        stance = landings[step.stance_foot]
        if 3 <= step.index <= len(footsteps) - 2:
            exchange_time = step.start_time - 0.5 * params.double_support_time
            inside = (time >= exchange_time) & (time < exchange_time + params.step_time)
            elapsed = time[inside] - exchange_time
            y_exchange, y_velocity = lateral_limit_cycle(params.step_time, params.step_width,
                                                         params.com_height, step.stance_foot)
            lip_com[inside, 0] = stance[0] + propagate(x_exchange, x_velocity, elapsed,
                                                       params.com_height)[0]
            lip_com[inside, 1] = stance[1] + propagate(y_exchange, y_velocity, elapsed,
                                                       params.com_height)[0]
        landings[step.foot] = step.landing_in_world
    return lip_com


MATCH_PROBE = 0.01   # [m] stage 2's finite-difference step, assumed: well inside the leg's reach
MATCH_TOLERANCE = 1e-6   # [m] stage 2's tolerance on the largest COM error, assumed: far below
#                          the COM estimate's noise with sensors.noise on (0.26 mm a tick:
#                          gaitregen/regeneration.py, Regenerator._plan_velocity)
MATCH_ITERATIONS = 10    # stage 2's most chord iterations (it takes 2-3), assumed


def _match_multibody_com(model: MultiBodyModel, com_target_xy: np.ndarray, pelvis: np.ndarray,
                         l_ankle: np.ndarray, r_ankle: np.ndarray,
                         tolerance: float = MATCH_TOLERANCE,
                         max_iterations: int = MATCH_ITERATIONS):
    """Stage 2: pelvis horizontal trajectory whose multi-body COM equals the target (N, 2) [m].

    Chord iteration ``pelvis += (target - com) / s`` for all samples at once, with the per-axis
    sensitivity ``s = d com / d pelvis`` estimated once by a 1 cm finite difference (about the
    fraction of the mass carried by the pelvis; ``s = 1`` is the plain fixed-point iteration).
    ``tolerance`` [m] on the largest COM error.

    Returns:
        ``(pelvis (N, 3), sensitivity (2,))``.
    """
    pelvis = pelvis.copy()
    com = np.asarray(model.com_in_world(pelvis, l_ankle, r_ankle), dtype=float)
    probe = MATCH_PROBE
    shifted = pelvis.copy()
    shifted[:, :2] += probe
    com_shifted = np.asarray(model.com_in_world(shifted, l_ankle, r_ankle), dtype=float)
    sensitivity = np.mean(com_shifted[:, :2] - com[:, :2], axis=0) / probe
    if not np.all(sensitivity > 0.05):
        raise GaitregenError(f"multi-body COM barely follows the pelvis (d com / d pelvis = "
                             f"{sensitivity}); is com_in_world using the pelvis?")
    fused = getattr(model, "match_com", None)   # the loop below in one compiled call
    converged = None if fused is None else fused(com_target_xy, pelvis, l_ankle, r_ankle, com,
                                                 sensitivity, tolerance, max_iterations)
    if converged is None:
        converged = False
        for _ in range(max_iterations):
            error = com_target_xy - com[:, :2]
            if np.max(np.abs(error)) < tolerance:
                converged = True
                break
            pelvis[:, :2] += error / sensitivity
            com = np.asarray(model.com_in_world(pelvis, l_ankle, r_ankle), dtype=float)
    if not converged:
        logging.getLogger("gaitregen").warning(
            "multi-body COM matched to %.2e m only after %d iterations",
            np.max(np.abs(com_target_xy - com[:, :2])), max_iterations)
    return pelvis, sensitivity


class DeferredMultibody:
    """The multi-body COM and ZMP of a pattern's final motion, computed when first asked
    (:class:`GaitPattern`): ``compute()`` -> (COM (N, 3), ZMP (N, 2)) [m]."""

    def __init__(self, model: MultiBodyModel, dt: float, pelvis: np.ndarray, l_ankle: np.ndarray,
                 r_ankle: np.ndarray):
        self._inputs = (model, dt, pelvis, l_ankle, r_ankle)

    def compute(self) -> tuple[np.ndarray, np.ndarray]:
        model, dt, pelvis, l_ankle, r_ankle = self._inputs
        both = getattr(model, "com_and_zmp_in_world", None)
        if both is not None:
            com, zmp = both(dt, pelvis, l_ankle, r_ankle)
        else:
            com = model.com_in_world(pelvis, l_ankle, r_ankle)
            zmp = model.zmp_in_world(dt, pelvis, l_ankle, r_ankle)
        return np.asarray(com, dtype=float), np.asarray(zmp, dtype=float)


def _correct_multibody_zmp(model: MultiBodyModel, preview: PreviewController,
                           zmp_reference: np.ndarray, pelvis: np.ndarray, l_ankle: np.ndarray,
                           r_ankle: np.ndarray, sensitivity: np.ndarray, passes: int,
                           defer_final: bool = False):
    """Stage 3 (Kajita's second preview stage), ``passes`` times.

    The ZMP error ``zmp_reference - zmp_multibody`` is fed to the preview controller (from rest);
    the COM correction it returns, divided by the pelvis-to-COM ``sensitivity`` (2,) of stage 2,
    is added to the pelvis.

    Returns:
        ``(pelvis (N, 3), multibody COM (N, 3), multibody ZMP (N, 2))`` of the final motion;
        with ``defer_final`` (and ``passes`` >= 1) ``(pelvis, DeferredMultibody)``: the final
        motion's COM and ZMP are not needed to make it (a regeneration's pattern: one
        multi-body pass of three saved), the same floats when asked.
    """
    pelvis = pelvis.copy()
    dt = preview.dt
    both = getattr(model, "com_and_zmp_in_world", None)   # the final COM from the ZMP's pass

    def evaluate(last: bool):
        if last and both is not None:
            return both(dt, pelvis, l_ankle, r_ankle)
        return None, model.zmp_in_world(dt, pelvis, l_ankle, r_ankle)

    com, zmp = evaluate(passes == 0)
    for index in range(passes):
        correction = preview.track(zmp_reference - np.asarray(zmp, dtype=float)).position
        pelvis[:, :2] += correction / sensitivity
        if defer_final and index == passes - 1:
            pelvis.setflags(write=False)
            return pelvis, DeferredMultibody(model, dt, pelvis, l_ankle, r_ankle)
        com, zmp = evaluate(index == passes - 1)
    if com is None:
        com = model.com_in_world(pelvis, l_ankle, r_ankle)
    return pelvis, np.asarray(com, dtype=float), np.asarray(zmp, dtype=float)


def _frozen_copy(value, dtype) -> np.ndarray:
    array = np.array(value, dtype=dtype, copy=True)
    array.setflags(write=False)
    return array
