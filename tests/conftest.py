"""Shared fixtures: the robot, the repository's experiments, and one scenario-text builder.

Paths are resolved from this file, never from the working directory, so the suite runs from
anywhere (``cd /tmp && python -m pytest /path/to/repo/tests``). Every test that writes a file
writes it under its own ``tmp_path`` (the suite runs in parallel under pytest-xdist).

The builder is a plain function as well as a fixture: modules that build their scenario texts at
import time (the bad-input corpus) import it (``from conftest import scenario_text``; pytest puts
this directory on ``sys.path``).
"""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
EXPERIMENTS = ROOT / "experiments"

# A minimal valid scenario: every required key, nothing else (stepping in place, the
# paper's Sec. IV gait: 1 s steps, 0.145 m wide). [controller] last, so that a text can append
# controller keys.
_MINIMAL = {
    "name": "demo",
    "duration": 20.0,       # [s]
    "seed": 0,
    "gait": {"velocity": 0.0, "step_time": 1.0, "step_width": 0.145},   # [m/s], [s], [m]
    "controller": {"feedback": True, "regeneration": True},
}


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"no TOML form for {value!r}")


def scenario_text(*, push=(), **overrides) -> str:
    """The minimal valid scenario's TOML with ``overrides`` applied.

    A scalar keyword replaces a top-level key (``duration=5.0``); a dict keyword is merged into
    that table (``gait={"step_time": 0.8}``; a new name adds a table, in keyword order, before
    [controller]); ``None`` removes a key or a whole table (``gait=None``,
    ``gait={"velocity": None}``). ``push``: a list of dicts, one ``[[push]]`` each, at the end.
    Tables are written as ``[name]`` followed by ``key = value`` lines, one blank line between
    tables.
    """
    scalars = {k: v for k, v in _MINIMAL.items() if not isinstance(v, dict)}
    tables = {k: dict(v) for k, v in _MINIMAL.items() if isinstance(v, dict)}
    for key, value in overrides.items():
        if isinstance(value, dict):
            table = tables.setdefault(key, {})
            for name, entry in value.items():
                if entry is None:
                    table.pop(name, None)
                else:
                    table[name] = entry
        elif value is None:
            scalars.pop(key, None)
            tables.pop(key, None)
        else:
            scalars[key] = value
    if "controller" in tables:   # last, as in the minimal text
        tables["controller"] = tables.pop("controller")
    blocks = ["".join(f"{k} = {_toml_value(v)}\n" for k, v in scalars.items())]
    blocks += [f"[{name}]\n" + "".join(f"{k} = {_toml_value(v)}\n" for k, v in table.items())
               for name, table in tables.items()]
    blocks += ["[[push]]\n" + "".join(f"{k} = {_toml_value(v)}\n" for k, v in entry.items())
               for entry in push]
    return "\n".join(blocks)


@pytest.fixture(scope="session")
def robot():
    """The COMAN model (MuJoCo and Pinocchio), loaded once per test process. Tests that change
    the MuJoCo model load their own (``Robot.load()``)."""
    from gaitregen.model import Robot

    return Robot.load()


@pytest.fixture()
def write_scenario(tmp_path):
    """``write_scenario(name="scenario.toml", **overrides)``: writes :func:`scenario_text`
    under the test's tmp_path and returns the file's path."""

    def write(filename: str = "scenario.toml", **overrides) -> Path:
        path = tmp_path / filename
        path.write_text(scenario_text(**overrides))
        return path

    return write


@pytest.fixture(scope="session")
def experiments() -> Path:
    """The repository's experiments/ directory (absolute)."""
    return EXPERIMENTS


def run_on_both_loops(scenario, tmp_path, monkeypatch):
    """The summaries of ``scenario`` run on the Python loop and on the compiled ticks, after
    checking that each ran where it should and that both made the same steps (1 ms)
    (tests/test_compiled.py, tests/test_tilt.py; a plain function: ``from conftest import``)."""
    from gaitregen.experiment import run_experiment

    summaries = []
    for backend in ("python", "compiled"):
        monkeypatch.setenv("GAITREGEN_LOOP", backend)
        summaries.append(run_experiment(scenario, tmp_path / backend))
        assert summaries[-1]["loop"] == backend
    a, b = summaries
    assert [(s["index"], s["foot"]) for s in a["steps"]] == [(s["index"], s["foot"])
                                                             for s in b["steps"]]
    for x, y in zip(a["steps"], b["steps"]):
        assert x["duration"] == pytest.approx(y["duration"], abs=1e-3)   # [s]
    return a, b
