"""A user's class named by a scenario key as ``"package.module:Class"`` (``regeneration.method``,
``estimator.method``): its form checked without importing anything (the scenario's validation),
then its module imported and the class checked (the run's building)."""

from __future__ import annotations

import importlib
from collections.abc import Sequence


def form_problem(spec: str, builtin: Sequence[str]) -> str | None:
    """Why ``spec`` is neither one of ``builtin`` nor of the form ``"package.module:Class"``
    (dotted Python identifiers, a colon, an identifier), None if it is one of them. Nothing is
    imported."""
    if spec in builtin:
        return None
    module_name, colon, attribute = spec.partition(":")
    if (colon and attribute.isidentifier()
            and all(part.isidentifier() for part in module_name.split("."))):
        return None
    return (f"must be one of {', '.join(repr(m) for m in builtin)} or "
            f"'package.module:Class', got {spec!r}")


def import_class(spec: str, builtin: Sequence[str], base: type, error: type[Exception]) -> type:
    """The subclass of ``base`` that ``spec`` (``"package.module:Class"``) names, its module
    imported; ``error`` with a one-line message if the form is wrong, the module does not
    import, it has no such attribute, or the attribute is no subclass of ``base``."""
    problem = form_problem(spec, builtin)
    if problem is not None:
        raise error(problem)
    module_name, _, attribute = spec.partition(":")
    try:
        module = importlib.import_module(module_name)
    except Exception as failure:
        raise error(f"cannot import {module_name!r} ({type(failure).__name__}: "
                    f"{failure})") from failure
    cls = getattr(module, attribute, None)
    if cls is None:
        raise error(f"module {module_name!r} has no {attribute!r}")
    if not (isinstance(cls, type) and issubclass(cls, base)):
        raise error(f"{spec!r} is not a subclass of {base.__module__}.{base.__name__}")
    return cls
