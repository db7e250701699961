"""Step adjustment: where and when the next steps go, behind one interface.

The regenerator (:mod:`gaitregen.regeneration`) decides *that* it re-plans (trigger, latency),
builds the state and the context of the present step, and turns the answer into a pattern (ZMP
reference, preview control with the multi-body model, blend, trace records). What the answer is
comes from a :class:`StepAdjustment`, chosen by ``regeneration.method``:

| value | module | what it decides |
|---|---|---|
| ``"kryczka2015"`` | :mod:`.kryczka2015` | ``T0, T1, T2, x_SL`` by the paper's eqs. (1)-(14) |
| ``"kryczka2015_sole"`` | :mod:`.kryczka2015_sole` | the same, always feasible: CoP on the sole, free footsteps |
| ``"position_only"`` | :mod:`.position_only` | eq. (7)'s footsteps at the nominal step times |
| ``"dcm_timing"`` | :mod:`.dcm_timing` | next step and ``T0`` by Khadiv et al.'s DCM QP |
| ``"ihmc_icp"`` | :mod:`.ihmc_icp` | next step at the capture point, swing sped up |
| ``"package.module:Class"`` | the user's | anything; a subclass of :class:`StepAdjustment` |

A method is built once per run, ``Class(setup)`` with a :class:`MethodSetup`, and asked
``plan(state, context) -> StepPlan`` at every regeneration. It must not raise for a bad state:
it returns a :class:`StepPlan` with ``success = False`` and a ``status`` saying why (the
regenerator still guards against exceptions and non-finite numbers, and keeps the last pattern).

A scenario's ``method`` is checked for its form when the scenario is loaded
(:func:`method_problem`: nothing is imported then) and loaded when the run is built
(:func:`method_class`, through :func:`gaitregen.scenario.check_method`: a user's module is
imported there).
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from gaitregen import plugins

if TYPE_CHECKING:
    from gaitregen.model import RobotDescription
    from gaitregen.optimizer import StepOptimizer
    from gaitregen.pattern import GaitParameters
    from gaitregen.scenario import RegenerationConfig

BUILTIN = ("kryczka2015", "kryczka2015_sole", "position_only", "dcm_timing", "ihmc_icp")
"""The method names ``regeneration.method`` accepts besides ``"package.module:Class"``."""


@dataclass(frozen=True)
class MethodSetup:
    """What a method is built from, once per run.

    Attributes:
        config: the scenario's ``[regeneration]`` table.
        params: the commanded gait (of the initial pattern).
        robot: the robot's mass, sole and leg (``Robot.description``).
        optimizer: the paper's problem with the width limits, or None.
        unconstrained: the paper's problem without width limits, or None.
    """

    config: RegenerationConfig
    params: GaitParameters
    robot: RobotDescription
    optimizer: StepOptimizer | None = None
    unconstrained: StepOptimizer | None = None


@dataclass(frozen=True)
class StepContext:
    """The present step, as the running plan and the estimate see it (world-aligned axes).

    Attributes:
        time: regeneration time [s].
        step_index: index of the present footstep (the swing that lands next).
        stance_in_world: present stance ankle, x and y [m].
        stance_side: +1 if the present stance foot is the left one, -1 if the right one.
        com_position_in_world, com_velocity_in_world: the COM estimate [m], [m/s], (3,).
        zmp_in_world: measured ZMP x, y [m], or None.
        planned_landings_in_world: the running plan's next two footsteps, (2, 2) [m].
        nominal_times: the running plan's ``T0`` (to the next exchange), ``T1``, ``T2`` [s].
        step_length_ref: the running plan's present step length (stance to foot 1, x) [m].
        lip_offset: the running plan's two lateral footsteps minus eq. (7)'s for its own state
            (its LIP model error) [m]; used by ``kryczka2015`` and ``position_only``.
        omega: LIP natural frequency sqrt(g / z) [1/s].
        robot: the robot's mass, sole (toe and heel from the ankle, half width) and leg
            (``Robot.description``).
        min_step_width, max_step_width: lateral ankle distance limits (non-crossing, reach) [m].
        sagittal: whether the sagittal step may change (``regeneration.sagittal``).
        params: the commanded gait.
        config: the ``[regeneration]`` table.
        swing_phase: phase of the present swing at ``time`` in [0, 1] (0 before its lift-off),
            as the new pattern continues it (:func:`gaitregen.pattern.ankle_trajectories`).
        lift_off_time: the running plan's lift-off of the present swing [s] (NaN: unknown).
        step_start_time: the running plan's start of the present (LIP) step, the foot exchange
            in the middle of the double support before its lift-off [s].
        touchdown_time: the running plan's touchdown of the present swing [s].
        double_support_time: the commanded gait's double support [s].
        reference_dcm_in_world: the running plan's DCM (capture point) at ``time``, x and y [m].
        reference_dcm_at_touchdown_in_world: the running plan's DCM at ``touchdown_time`` [m].
        reference_dcm_at_step_end_in_world: the running plan's DCM at the present step's end, the
            next foot exchange (``time + nominal_times[0]``) [m].
        reference_zmp_in_world: the running plan's ZMP reference at ``time``, x and y [m].
        commanded_landings_in_world: the commanded gait's landings of the present and the next
            footstep, (2, 2) [m], and ``commanded_stance_in_world`` its present stance [m]: what
            the gait asked for before any regeneration.
        commanded_times: the commanded durations of the present and the next two steps [s].
        stance_in_contact: whether the present stance foot carries load by the measured vertical
            forces (``contacts.TOUCHDOWN_FORCE``), None when no forces were given. The stance
            ankle itself (``stance_in_world``) is where the estimator places it: the running
            plan's, as the COM estimate (paper Sec. III-A).
    """

    time: float
    step_index: int
    stance_in_world: np.ndarray
    stance_side: int
    com_position_in_world: np.ndarray
    com_velocity_in_world: np.ndarray
    zmp_in_world: np.ndarray | None
    planned_landings_in_world: np.ndarray
    nominal_times: tuple[float, float, float]
    step_length_ref: float
    lip_offset: tuple[float, float]
    omega: float
    robot: RobotDescription
    min_step_width: float
    max_step_width: float
    sagittal: bool
    params: GaitParameters
    config: RegenerationConfig
    swing_phase: float = 0.0
    lift_off_time: float = math.nan
    step_start_time: float = math.nan
    touchdown_time: float = math.nan
    double_support_time: float = 0.1
    reference_dcm_in_world: np.ndarray | None = None
    reference_dcm_at_touchdown_in_world: np.ndarray | None = None
    reference_dcm_at_step_end_in_world: np.ndarray | None = None
    reference_zmp_in_world: np.ndarray | None = None
    commanded_landings_in_world: np.ndarray | None = None
    commanded_stance_in_world: np.ndarray | None = None
    commanded_times: tuple[float, float, float] | None = None
    stance_in_contact: bool | None = None

    def dcm_in_stance(self) -> np.ndarray:
        """The estimated DCM (capture point) relative to the stance ankle, x and y [m]:
        ``c + ċ / ω`` (Khadiv et al. 2016, eq. 2)."""
        com = np.asarray(self.com_position_in_world[:2], dtype=float)
        velocity = np.asarray(self.com_velocity_in_world[:2], dtype=float)
        return com + velocity / self.omega - self.stance_in_world

    def clamp_width(self, foot1_y: float, foot2_y: float) -> tuple[float, float]:
        """Keep foot 1 ``min_step_width`` .. ``max_step_width`` from the stance ankle, and foot 2
        as far from foot 1, on the sides that never cross [m]."""
        side, lo, hi = self.stance_side, self.min_step_width, self.max_step_width
        stance_y = float(self.stance_in_world[1])
        foot1 = stance_y - side * min(max(side * (stance_y - foot1_y), lo), hi)
        foot2 = foot1 + side * min(max(side * (foot2_y - foot1), lo), hi)
        return float(foot1), float(foot2)


@dataclass(frozen=True)
class StepPlan:
    """A method's answer.

    Attributes:
        T: ``(T0, T1, T2)``: remaining time of the present step (to the next foot exchange) and
            the next two step times [s].
        step_length: present step length, stance ankle to foot 1, x [m] (ignored without
            ``regeneration.sagittal``).
        footsteps_y: world lateral positions of the next two footsteps, final (width limits
            applied) [m]; NaN when ``success`` is False.
        lip_footsteps_y: the method's own footsteps before any correction or clamping [m] (the
            record's ``lip_footsteps_y``).
        status: ``"ok..."`` or why it failed.
        success: whether the plan may be used.
        solver: name of what produced it (the record's ``solver``).
        cost: the method's cost at the answer [-] (NaN if it has none).
        iterations: solver iterations (None where not reported).
        solve_time_s: wall time of the decision [s].
        v: the method's own decision vector, for continuation (kryczka2015) [mixed], or None.
        cop_offset: centre-of-pressure offset about the stance ankle for the rest of the
            present step, x and y [m] (``kryczka2015_sole``; 0: the ankle, the paper's point
            foot); the new pattern's ZMP reference holds it until the touchdown.
    """

    T: tuple[float, float, float]
    step_length: float
    footsteps_y: tuple[float, float]
    lip_footsteps_y: tuple[float, float]
    status: str
    success: bool
    solver: str
    cost: float = math.nan
    iterations: int | None = None
    solve_time_s: float = 0.0
    v: tuple | None = None
    cop_offset: tuple[float, float] = (0.0, 0.0)

    @staticmethod
    def failed(status: str, solver: str, solve_time_s: float = 0.0) -> StepPlan:
        """A plan that may not be used."""
        nan = math.nan
        return StepPlan(T=(nan, nan, nan), step_length=nan, footsteps_y=(nan, nan),
                        lip_footsteps_y=(nan, nan), status=status, success=False, solver=solver,
                        solve_time_s=solve_time_s)


class StepAdjustment(abc.ABC):
    """Base class of every step-adjustment method (``regeneration.method``).

    Subclasses implement :meth:`plan`; ``__init__`` receives a :class:`MethodSetup` (override
    it to build solvers once). ``name`` is what ``summary.json`` records as the method.
    """

    name: str = ""
    LATE_REGENERATION = "freeze"
    """With less of the present step left than eq. (4)'s lower bound of ``T0``: ``"freeze"`` (no
    regeneration until the exchange) or ``"lengthen"`` (regenerate, ``T0`` bounded below by the
    planned remaining time); ``regeneration.late_regeneration`` overrides it."""
    TOUCHDOWN = "planned"
    """When the present step counts as begun: ``"planned"`` (at the plan's exchange) or
    ``"measured"`` (also not before the robot stands on its stance foot alone, by the measured
    foot forces); ``regeneration.touchdown`` overrides it."""
    RESOLVE = "trigger"
    """How often the method is asked: ``"trigger"`` (when the COM error passes the threshold,
    at most every ``min_period``, the paper's rule) or ``"continuous"`` (every reference period
    of a swing, from the lift-off until the freeze before the touchdown, as controllers that
    re-plan every control cycle of a swing do; a plan that leaves the running one as it is, to
    1 mm and 1 ms, builds no pattern and no record)."""
    START = "estimate"
    """Where a new plan's COM reference starts: ``"estimate"`` (the estimated COM state, the
    paper's Sec. II-B) or ``"plan"`` (the running plan's own state: the new footsteps and timing
    re-plan the reference from where it was, and the COM feedback keeps tracking the error, as
    controllers that adjust the steps under a running capture-point plan do)."""
    FREEZE_TIME = None
    """[s] how long before the planned touchdown the method stops re-planning; None:
    ``regeneration.freeze_time``. Never less than ``regeneration.latency``: a plan made later
    would take effect only after the touchdown."""

    def __init__(self, setup: MethodSetup):
        self.setup = setup

    @abc.abstractmethod
    def plan(self, state, context: StepContext) -> StepPlan:
        """Where and when the next steps go.

        Args:
            state: the paper's optimisation input (:class:`gaitregen.optimizer.
                RegenerationState`): COM relative to the pivot, references of eqs. (7)-(13).
            context: the present step (:class:`StepContext`).
        """


class MethodError(ValueError):
    """``regeneration.method`` names nothing usable: its form, when the scenario is loaded
    (:func:`method_problem`), or what it names, when the run is built (:func:`method_class`,
    through :func:`gaitregen.scenario.check_method`); either is a one-line ScenarioError,
    exit 2, nothing written."""


def spec_problem(spec: str) -> str | None:
    """Why ``spec`` is neither a built-in method name nor of the form ``"package.module:Class"``,
    None if it is one of them (:func:`gaitregen.plugins.form_problem`). Nothing is imported."""
    return plugins.form_problem(spec, BUILTIN)


def method_class(spec: str) -> type[StepAdjustment]:
    """The class ``regeneration.method`` names, a user's module imported; :class:`MethodError`
    (one line) if none."""
    if spec == "kryczka2015":
        from gaitregen.methods.kryczka2015 import Kryczka2015
        return Kryczka2015
    if spec == "kryczka2015_sole":
        from gaitregen.methods.kryczka2015_sole import Kryczka2015Sole
        return Kryczka2015Sole
    if spec == "position_only":
        from gaitregen.methods.position_only import PositionOnly
        return PositionOnly
    if spec == "dcm_timing":
        from gaitregen.methods.dcm_timing import DcmTiming
        return DcmTiming
    if spec == "ihmc_icp":
        from gaitregen.methods.ihmc_icp import IhmcIcp
        return IhmcIcp
    cls = plugins.import_class(spec, BUILTIN, StepAdjustment, MethodError)
    if getattr(cls, "__abstractmethods__", None):
        raise MethodError(f"{spec!r} does not implement plan()")
    return cls


def effective_method(config: RegenerationConfig) -> str:
    """The method a ``[regeneration]`` table selects: ``method``, with the older
    ``timing = false`` meaning ``"position_only"``."""
    if not config.timing and config.method == "kryczka2015":
        return "position_only"
    return config.method


def build_method(setup: MethodSetup) -> StepAdjustment:
    """The configured method, built once (:class:`MethodError` if it cannot be)."""
    spec = effective_method(setup.config)
    method = method_class(spec)(setup)
    if not method.name:
        method.name = spec
    return method


def method_problem(config: RegenerationConfig) -> str | None:
    """Why a ``[regeneration]`` table's ``method`` is malformed, None if its form is right (the
    scenario loader's check: a built-in name or ``"package.module:Class"``, and no conflict
    with ``timing = false``). Nothing is imported: whether a user's class loads is found when
    the run is built (:func:`method_class`)."""
    method = config.method
    if not config.timing and method not in ("kryczka2015", "position_only"):
        return (f"regeneration.timing = false means method 'position_only', which conflicts "
                f"with method = {method!r}; drop timing = false")
    return spec_problem(method)
