"""Checks of a scenario that need its gait plan or its code: run when the run is built, after
planning, before anything is written.

A push by step and phase starts at its step's planned lift-off plus ``phase`` x the step's
planned duration, and only the planned footsteps (:func:`gaitregen.pattern.plan_footsteps`, the
start/stop rule and timeline of the initial pattern) say how many steps fit in the run and when
each starts. Loading checks the step against :func:`~gaitregen.scenario.schema.max_step_index`,
an upper bound of the planned count from the nominal gait; :func:`check_against_plan` checks the
plan itself. Regenerations may later move a step; the check is against the initial plan, the
one the run starts with.

``regeneration.method = "package.module:Class"`` is loaded here too, not at load: loading the
scenario checks the name's form only, and importing a user's module is building the run.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from gaitregen.scenario.schema import Scenario, max_step_index
from gaitregen.scenario.validate import one_line_error

_TIME_TOLERANCE = 1e-9  # [s] slack of the end-of-run comparison (sums of decimal times)


def check_against_plan(scenario: Scenario, footsteps: Sequence[Any]) -> None:
    """Refuse pushes by step that the initial gait plan cannot hold, and a step-adjustment
    method that does not load.

    Args:
        scenario: the loaded scenario; messages name ``scenario.source_path``.
        footsteps: the initial plan's footsteps (``index`` 1-based, ``start_time`` [s] of the
            lift-off, planned ``duration`` [s]), as :func:`gaitregen.pattern.plan_footsteps`.

    Raises:
        ScenarioError: a push in a step the plan does not have (it would never happen), or one
            that starts in the plan but ends after the run's ``duration``; a
            ``regeneration.method`` whose module does not import, has no such attribute, or
            whose attribute is not a :class:`gaitregen.methods.StepAdjustment` subclass
            (:func:`check_method`); the same for ``estimator.method`` (:func:`check_estimator`).
    """
    check_method(scenario)
    check_estimator(scenario)
    by_index = {}
    for footstep in footsteps:
        by_index.setdefault(footstep.index, footstep)
    for i, push in enumerate(scenario.pushes):
        if push.step is None:
            continue  # pushes by time: checked at load
        footstep = by_index.get(push.step)
        if footstep is None:
            raise one_line_error(scenario.source_path, f"push.{i}.step", (
                f"push never happens: the gait plan has {len(by_index)} steps within duration "
                f"{scenario.duration!r} s, got step {push.step} (the estimate at load allows "
                f"{max(max_step_index(scenario), 0)}; see gaitregen.pattern.plan_footsteps)"))
        start = footstep.start_time + push.phase * footstep.duration  # [s] as pushes.py times it
        end = start + push.duration
        if end > scenario.duration + _TIME_TOLERANCE:
            raise one_line_error(scenario.source_path, f"push.{i}.duration", (
                f"push extends past the end of the run: step {push.step} at phase "
                f"{push.phase!r} starts at {start:.6g} s in the gait plan and the push ends at "
                f"{end:.6g} s, after duration {scenario.duration!r} s"))


def check_method(scenario: Scenario) -> None:
    """Load a user's ``regeneration.method`` (``"package.module:Class"``: its module imported,
    :func:`gaitregen.methods.method_class`); the built-in names need no loading. Checked with
    regeneration off too, as the name's form is at load.

    Raises:
        ScenarioError: one line naming ``regeneration.method``, if the module does not import,
            has no such attribute, or the attribute is no :class:`gaitregen.methods.
            StepAdjustment` subclass implementing ``plan``.
    """
    from gaitregen.methods import BUILTIN, MethodError, effective_method, method_class

    _load(scenario, "regeneration.method", effective_method(scenario.regeneration), BUILTIN,
          method_class, MethodError)


def check_estimator(scenario: Scenario) -> None:
    """Load a user's ``estimator.method`` (``"package.module:Class"``: its module imported,
    :func:`gaitregen.estimator.estimator_class`); the built-in names need no loading.

    Raises:
        ScenarioError: one line naming ``estimator.method``, if the module does not import, has
            no such attribute, or the attribute is no :class:`gaitregen.estimator.Estimator`
            subclass implementing ``filter`` or ``update_floats``.
    """
    from gaitregen.estimator import BUILTIN, EstimatorError, estimator_class

    _load(scenario, "estimator.method", scenario.estimator.method, BUILTIN, estimator_class,
          EstimatorError)


def _load(scenario: Scenario, key: str, spec: str, builtin, load, error: type[Exception]) -> None:
    """``load(spec)`` for a plug-in name; its ``error`` as a one-line ScenarioError on ``key``."""
    if spec in builtin:
        return
    try:
        load(spec)
    except error as failure:
        raise one_line_error(scenario.source_path, key, str(failure)) from None
