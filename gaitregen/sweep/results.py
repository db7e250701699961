"""`DIR/results.parquet`: column types, atomic rewrites as cells finish, resume checks."""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from gaitregen.sweep.columns import METADATA_KEY, RESULTS_FILE
from gaitregen.sweep.grid import Cell, SweepError, parse_value

log = logging.getLogger("gaitregen")

# --- the results file ----------------------------------------------------------------------


def _column_types(cells: Sequence[Cell]):
    """Arrow type of each key column: int64, float64 (ints promoted), bool, else string."""
    import pyarrow as pa

    kinds: dict[str, set[type]] = {}
    for cell in cells:
        for key, text in cell.values:
            value = parse_value(text)
            kinds.setdefault(key, set()).add(type(value) if isinstance(
                value, (bool, int, float)) else str)
    types = {}
    for key, found in kinds.items():
        if found == {bool}:
            types[key] = pa.bool_()
        elif found == {int}:
            types[key] = pa.int64()
        elif found <= {int, float}:
            types[key] = pa.float64()
        else:
            types[key] = pa.string()
    return types


def key_value(text: str, typ) -> Any:
    import pyarrow as pa

    value = parse_value(text)
    if typ == pa.string():
        return text
    if typ == pa.float64():
        return float(value)
    return value


def results_schema(cells: Sequence[Cell]):
    import pyarrow as pa

    types = _column_types(cells)
    fixed = [("cell", pa.string()), ("variant", pa.string()), ("fell", pa.bool_()),
             ("fall_time", pa.float64()), ("fall_reason", pa.string()),
             ("impulse", pa.float64()), ("delta_v", pa.float64()), ("steps", pa.int64()),
             ("regenerations", pa.int64()), ("failed_regenerations", pa.int64()),
             ("max_com_error", pa.float64()), ("narrowest_step", pa.float64()),
             ("wall_time", pa.float64())]
    return pa.schema([*types.items(), *fixed])


def read_results(out_dir: Path):
    """(table, metadata dict) of DIR/results.parquet, or (None, None) if there is none."""
    import pyarrow.parquet as pq

    path = Path(out_dir) / RESULTS_FILE
    if not path.exists():
        return None, None
    try:
        table = pq.read_table(path)
    except Exception as error:   # noqa: BLE001 - any unreadable file is bad input here
        raise SweepError(f"{path}: not a readable parquet file ({error})") from None
    meta = (table.schema.metadata or {}).get(METADATA_KEY)
    return table, (json.loads(meta) if meta else None)


class ResultsFile:
    """DIR/results.parquet: the rows so far, rewritten atomically with each new row."""

    def __init__(self, out_dir: Path, schema, metadata: dict, existing=None):
        self.path = Path(out_dir) / RESULTS_FILE
        self.results_schema = schema.with_metadata({METADATA_KEY: json.dumps(metadata)})
        self._tables = [existing.select(schema.names).cast(schema)] if existing is not None \
            else []
        self._rows: list[dict] = []

    def add(self, row: dict) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        self._rows.append(row)
        table = pa.concat_tables([*self._tables, pa.Table.from_pylist(self._rows,
                                                                      schema=self.results_schema)])
        table = table.replace_schema_metadata(self.results_schema.metadata)
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, self.path)


def widen_schema(schema, old):
    """This sweep's schema with an int64 key column float64 where the file's is (and the
    file's int64 column is cast up where this sweep's is float64: ResultsFile casts it)."""
    import pyarrow as pa

    fields = []
    for f in schema:
        if f.name in old.names and {f.type, old.field(f.name).type} == {pa.int64(), pa.float64()}:
            f = f.with_type(pa.float64())
        fields.append(f)
    return pa.schema(fields)


def check_resume(path: Path, meta: dict | None, table, schema, metadata: dict) -> None:
    """Refuse to add this sweep's rows to a results file of another sweep."""
    import pyarrow as pa

    if meta is None:
        raise SweepError(f"{path}: has no gaitregen sweep metadata; use another --out")
    old, new = sorted(table.schema.names), sorted(schema.names)
    if old != new:
        raise SweepError(f"{path}: its columns {_columns_text(old, new)} differ from this "
                         "sweep's (another grid or variants); use another --out")
    for name in schema.names:
        types = {table.schema.field(name).type, schema.field(name).type}
        if len(types) > 1 and types != {pa.int64(), pa.float64()}:
            raise SweepError(f"{path}: column {name} is {table.schema.field(name).type}, this "
                             f"sweep's is {schema.field(name).type}; use another --out")
    for what in ("scenario_sha256", "sets"):
        if meta.get(what) != metadata[what]:
            label = "the scenario file's text" if what == "scenario_sha256" else "--set"
            raise SweepError(f"{path}: was written with a different {label} "
                             f"({meta.get(what)!r}); use another --out")
    for name, overrides in metadata["variants"].items():
        if name in meta.get("variants", {}) and meta["variants"][name] != overrides:
            raise SweepError(f"{path}: variant {name!r} was {meta['variants'][name]!r} there, "
                             f"here {overrides!r}; use another --out or another name")


def _columns_text(old: list[str], new: list[str]) -> str:
    extra = [c for c in old if c not in new]
    missing = [c for c in new if c not in old]
    return "(" + "; ".join(filter(None, [
        f"it has {', '.join(extra)}" if extra else "",
        f"it lacks {', '.join(missing)}" if missing else ""])) + ")"
