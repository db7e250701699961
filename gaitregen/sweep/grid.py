"""Grids (``--grid``), variants (``--variant``) and the cells of a sweep, each validated through
``load_scenario`` before anything runs."""

from __future__ import annotations

import dataclasses
import decimal
import hashlib
import itertools
import json
import logging
import re
import tomllib
from collections.abc import Sequence
from typing import Any

from gaitregen.errors import GaitregenError, ScenarioError
from gaitregen.sweep.columns import RESULT_COLUMNS

log = logging.getLogger("gaitregen")


MAX_CELLS = 100_000          # a typo in a range (0:1000:0.001) is caught before it runs
# start:stop:step: three parts, the first like a number (a value "pkg.mod:Name" is not a range)
_RANGE = re.compile(r"^\s*([-+.\d][^:]*):([^:]+):([^:]+)\s*$")
_VARIANT_NAME = re.compile(r"^[A-Za-z0-9_.+-]{1,64}$")
class SweepError(GaitregenError):
    """Bad sweep input (grid, variant, output directory); one line naming the flag or file."""



# --- grids and variants --------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Axis:
    """One ``--grid KEY=VALUES``: the key and its values as ``--set`` texts, in order."""

    key: str
    texts: tuple[str, ...]


@dataclasses.dataclass(frozen=True)
class Variant:
    """One ``--variant NAME=KEY=V,...``: a named set of ``KEY=VALUE`` overrides."""

    name: str
    overrides: tuple[tuple[str, str], ...]   # (key, value text)


@dataclasses.dataclass(frozen=True)
class Cell:
    """One run of a sweep: its id, variant, grid values and the overrides to load it with."""

    id: str
    variant: str
    values: tuple[tuple[str, str], ...]      # (key, value text): grid, then variant keys
    overrides: tuple[str, ...]               # KEY=VALUE, in load order


def parse_grid(text: str) -> Axis:
    """``KEY=a,b,c`` or ``KEY=start:stop:step`` (inclusive; decimal arithmetic, so
    ``0.1:0.7:0.1`` ends at 0.7 and ``40:60:5`` gives 40, 45, 50, 55, 60)."""
    key, sep, values = text.partition("=")
    key = key.strip()
    if not sep or not key or not values.strip():
        raise SweepError(f"--grid {text}: expected KEY=VALUES (a,b,c or start:stop:step)")
    _check_key(key, f"--grid {text}")
    match = _RANGE.match(values)
    if match:
        texts = _range_texts(match.groups(), f"--grid {text}")
    else:
        texts = tuple(v.strip() for v in _split_top(values))
        if not all(texts):
            raise SweepError(f"--grid {text}: empty value in the list {values!r}")
    if len(set(map(_canonical, texts))) != len(texts):
        raise SweepError(f"--grid {text}: a value is repeated")
    return Axis(key, texts)


def _range_texts(parts: Sequence[str], flag: str) -> tuple[str, ...]:
    try:
        start, stop, step = (decimal.Decimal(p.strip()) for p in parts)
    except decimal.InvalidOperation:
        raise SweepError(f"{flag}: start:stop:step must be three numbers, got "
                         f"{':'.join(parts)!r}") from None
    if not all(d.is_finite() for d in (start, stop, step)):
        raise SweepError(f"{flag}: start, stop and step must be finite")
    if step == 0 or (stop - start) * step < 0:
        raise SweepError(f"{flag}: step {step} does not lead from {start} to {stop}")
    count = int((stop - start) / step) + 1
    if count > MAX_CELLS:
        raise SweepError(f"{flag}: {count} values, more than {MAX_CELLS}")
    values = [start + i * step for i in range(count)]
    return tuple(_decimal_text(v) for v in values)


def _decimal_text(value: decimal.Decimal) -> str:
    """40 -> "40", 0.10 -> "0.1", 2.00 -> "2.0" (a float stays a float for the scenario)."""
    text = format(value, "f")
    if "." in text:
        text = text.rstrip("0")
        text += "0" if text.endswith(".") else ""
    return "0" if text == "-0" else ("0.0" if text == "-0.0" else text)


def parse_variant(text: str) -> Variant:
    """``NAME=KEY=V[,KEY=V...]``, e.g. ``off=controller.regeneration=false``."""
    name, sep, body = text.partition("=")
    name = name.strip()
    if not sep or not _VARIANT_NAME.match(name):
        raise SweepError(f"--variant {text}: expected NAME=KEY=V[,KEY=V...] with NAME of letters, "
                         "digits, _ . + -")
    overrides = []
    for item in _split_top(body):
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key or not value.strip():
            raise SweepError(f"--variant {text}: expected KEY=V, got {item.strip()!r}")
        _check_key(key, f"--variant {text}")
        overrides.append((key, value.strip()))
    keys = [k for k, _ in overrides]
    if len(set(keys)) != len(keys):
        raise SweepError(f"--variant {text}: a key is given twice")
    return Variant(name, tuple(overrides))


def _check_key(key: str, flag: str) -> None:
    if key in RESULT_COLUMNS:
        raise SweepError(f"{flag}: {key!r} is a results column, not a scenario key")


def _split_top(text: str) -> list[str]:
    """Split at commas outside brackets, braces and quotes (``[1, 0],stance`` is two items)."""
    items, depth, quote, start = [], 0, "", 0
    for i, c in enumerate(text):
        if quote:
            quote = "" if c == quote else quote
        elif c in "\"'":
            quote = c
        elif c in "[{":
            depth += 1
        elif c in "]}":
            depth -= 1
        elif c == "," and depth == 0:
            items.append(text[start:i])
            start = i + 1
    items.append(text[start:])
    return items


def parse_value(text: str) -> Any:
    """A value text as ``--set`` reads it: TOML, else the plain string (scenario.py)."""
    try:
        document = tomllib.loads("v = " + text)
    except (ValueError, RecursionError):
        return text
    return document["v"] if document.keys() == {"v"} else text


def _canonical(text: str) -> str:
    """The same value written differently (40, 40.0, +40) has one canonical form."""
    value = parse_value(text)
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return repr(float(value))
    return json.dumps(value, sort_keys=True, default=str)


def make_cells(axes: Sequence[Axis], variants: Sequence[Variant],
               sets: Sequence[str] = ()) -> list[Cell]:
    """The cartesian product of the axes, times the variants (variant-major order)."""
    grid_keys = [a.key for a in axes]
    if len(set(grid_keys)) != len(grid_keys):
        raise SweepError("--grid: a key is given twice")
    names = [v.name for v in variants]
    if len(set(names)) != len(names):
        raise SweepError("--variant: a name is given twice")
    set_keys = {item.partition("=")[0].strip() for item in sets}
    for v in variants:
        for key, _ in v.overrides:
            if key in grid_keys:
                raise SweepError(f"--variant {v.name}: {key} is also a --grid key")
            if key in set_keys:
                raise SweepError(f"--variant {v.name}: {key} is also given with --set")
    for key in grid_keys:
        if key in set_keys:
            raise SweepError(f"--grid {key}: also given with --set")
    variants = list(variants) or [Variant("", ())]
    combos = list(itertools.product(*(a.texts for a in axes)))
    if len(combos) * len(variants) > MAX_CELLS:
        raise SweepError(f"--grid: {len(combos) * len(variants)} cells, more than {MAX_CELLS}")
    cells = []
    for v in variants:
        for combo in combos:
            grid = tuple(zip(grid_keys, combo))
            identity = json.dumps([v.name, [[k, _canonical(t)] for k, t in grid]])
            cells.append(Cell(
                id=hashlib.sha256(identity.encode()).hexdigest()[:16], variant=v.name,
                values=grid + v.overrides,
                overrides=(*sets, *(f"{k}={t}" for k, t in grid),
                           *(f"{k}={t}" for k, t in v.overrides))))
    return cells


def validate_cells(scenario_path: str, cells: Sequence[Cell], axes: Sequence[Axis],
                   variants: Sequence[Variant]) -> None:
    """Load every cell's scenario, its step-adjustment method and its estimator (a user's module
    imported, gaitregen.scenario.check_method and check_estimator, as a run's build does before
    writing); the first bad one raises a SweepError naming the flag."""
    from gaitregen.scenario import check_estimator, check_method, load_scenario

    flags = {a.key: "--grid" for a in axes}
    for v in variants:
        flags.update({k: f"--variant {v.name}" for k, _ in v.overrides})
    for cell in cells:
        try:
            scenario = load_scenario(scenario_path, cell.overrides)
            check_method(scenario)
            check_estimator(scenario)
        except ScenarioError as error:
            if not error.key:   # the file itself (missing, unreadable, not TOML)
                raise SweepError(str(error)) from None
            flag = next((f for k, f in flags.items()
                         if error.key == k or error.key.startswith(k + ".")
                         or k.startswith(error.key + ".")), "--set or the file")
            where = f", cell {cell_text(cell)}" if cell.values else ""
            raise SweepError(f"{error} ({flag}{where})") from None


def cell_text(cell: Cell) -> str:
    return ", ".join(f"{k}={t}" for k, t in cell.values)
