"""The sweep: :func:`prepare` (parse, validate, check DIR; nothing written), :func:`run_sweep`."""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import math
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from gaitregen import provenance
from gaitregen.sweep.columns import RESULTS_FILE, RUNS_SUBDIR
from gaitregen.sweep.envelope import ENVELOPE_MD, ENVELOPE_PNG, write_envelope
from gaitregen.sweep.grid import (
    SweepError,
    cell_text,
    make_cells,
    parse_grid,
    parse_variant,
    validate_cells,
)
from gaitregen.sweep.results import (
    ResultsFile,
    check_resume,
    key_value,
    read_results,
    results_schema,
    widen_schema,
)
from gaitregen.sweep.workers import import_ray, run_local, run_ray

log = logging.getLogger("gaitregen")

# --- the sweep -----------------------------------------------------------------------------


@dataclasses.dataclass
class SweepReport:
    """What a sweep did: cells in the grid, already done, run now, failed; wall times [s]."""

    total: int
    skipped: int
    ran: int = 0
    fell: int = 0
    failed: list[tuple[str, str]] = dataclasses.field(default_factory=list)
    startup_time: float = 0.0     # [s] from the start until every worker was ready
    run_time: float = 0.0         # [s] from then until the last cell's row was written
    cpu_times: list[float] = dataclasses.field(default_factory=list)   # [s] each cell's, in
    #                               its worker (the bench's load-insensitive figure)
    physics_times: list[float] = dataclasses.field(default_factory=list)   # [s] each cell's
    #                               ticks in mj_step (the bench's unit)
    results: Path | None = None
    envelope: list[Path] = dataclasses.field(default_factory=list)


def prepare(scenario_path: str | os.PathLike[str], grids: Sequence[str],
            variants: Sequence[str], sets: Sequence[str], out_dir: Path):
    """Parse, validate every cell and check DIR; nothing is written. Returns what run needs."""
    scenario_path = os.fspath(scenario_path)
    axes = [parse_grid(g) for g in grids]
    parsed_variants = [parse_variant(v) for v in variants]
    cells = make_cells(axes, parsed_variants, sets)
    validate_cells(scenario_path, cells, axes, parsed_variants)
    text = Path(scenario_path).read_text(encoding="utf-8")   # readable: it just loaded
    metadata = {"scenario": scenario_path,
                "scenario_sha256": hashlib.sha256(text.encode()).hexdigest(),
                "sets": list(sets), "grid_keys": [a.key for a in axes],
                "variants": {v.name: [f"{k}={t}" for k, t in v.overrides]
                             for v in parsed_variants},
                **provenance.stamp()}   # the code that runs these cells
    metadata["commits"] = [metadata["commit"]]    # and, resumed, every one that added cells
    schema = results_schema(cells)
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise SweepError(f"--out {out_dir}: exists and is not a directory")
    table, meta = read_results(out_dir)
    if table is not None:
        schema = widen_schema(schema, table.schema)
        check_resume(out_dir / RESULTS_FILE, meta, table, schema, metadata)
        metadata["variants"] = {**meta.get("variants", {}), **metadata["variants"]}
        metadata["commits"] = list(dict.fromkeys([*meta.get("commits", []), metadata["commit"]]))
        metadata["grid_keys"] = sorted(set(meta.get("grid_keys", [])) | set(metadata["grid_keys"]),
                                       key=(meta.get("grid_keys", []) + metadata["grid_keys"]).index)
    elif out_dir.is_dir():
        ours = {RESULTS_FILE, ENVELOPE_PNG, ENVELOPE_MD, RUNS_SUBDIR}
        other = [p.name for p in out_dir.iterdir()
                 if p.name not in ours and not p.name.startswith(f".{RESULTS_FILE}.")]
        if other:
            raise SweepError(f"--out {out_dir}: directory holds other files ({other[0]}, ...) and "
                             f"no {RESULTS_FILE}; choose an empty or new directory")
    return dict(path=scenario_path, text=text, cells=cells, schema=schema, metadata=metadata,
                existing=table, out_dir=out_dir)


def run_sweep(plan: dict, *, jobs: int = 1, backend: str = "local", address: str | None = None,
              keep_runs: bool = False, progress: Callable[[int, int, int, float | None], None]
              | None = None, debug: bool = False, envelope: bool = True) -> SweepReport:
    """Run the cells of ``prepare``'s plan not yet in the results file; returns a report.

    progress(done, total, fell, seconds_left or None) after each cell (and once at the start).
    """
    out_dir: Path = plan["out_dir"]
    existing = plan["existing"]
    done_ids = set(existing.column("cell").to_pylist()) if existing is not None else set()
    fell = sum(existing.column("fell").to_pylist()) if existing is not None else 0
    todo = [c for c in plan["cells"] if c.id not in done_ids]
    report = SweepReport(total=len(plan["cells"]), skipped=len(plan["cells"]) - len(todo))
    report.results = out_dir / RESULTS_FILE
    if backend == "ray":
        import_ray()   # before anything is written
    out_dir.mkdir(parents=True, exist_ok=True)
    results = ResultsFile(out_dir, plan["schema"], plan["metadata"], existing)
    by_id = {c.id: c for c in todo}
    types = {f.name: f.type for f in plan["schema"]}
    tasks = [(c.id, {"path": plan["path"], "text": plan["text"], "overrides": list(c.overrides),
                     "keep": str((out_dir / RUNS_SUBDIR / c.id).resolve()) if keep_runs else None})
             for c in todo]
    started = time.perf_counter()
    ready_at = [started]

    def on_ready():
        ready_at[0] = time.perf_counter()

    done, finished_at = report.skipped, started
    if progress:
        progress(done, report.total, fell, None)
    if tasks:
        stream = (run_local(tasks, jobs, debug, on_ready) if backend == "local"
                  else run_ray(tasks, jobs, address, debug, on_ready))
        for kind, cell_id, payload in stream:
            done += 1
            if kind == "error":
                report.failed.append((cell_id, payload))
                log.error("sweep cell %s (%s) failed: %s", cell_id, cell_text(by_id[cell_id]),
                          payload)
            else:
                cell = by_id[cell_id]
                row = {k: key_value(t, types[k]) for k, t in cell.values}
                report.cpu_times.append(payload.pop("cpu_time", math.nan))
                report.physics_times.append(payload.pop("physics_time", math.nan))
                row.update(cell=cell.id, variant=cell.variant, **payload)
                results.add(row)
                finished_at = time.perf_counter()
                report.ran += 1
                fell += bool(payload["fell"])
            if progress:
                elapsed = time.perf_counter() - started
                run_now = done - report.skipped
                left = (report.total - done) * elapsed / run_now if run_now else None
                progress(done, report.total, fell, left)
    report.fell = fell
    report.startup_time = ready_at[0] - started
    report.run_time = max(0.0, finished_at - ready_at[0])
    if envelope and report.results.exists():
        report.envelope = write_envelope(out_dir)
    return report



def format_report(report: SweepReport) -> str:
    """A few lines for a human (the CLI prints them)."""
    lines = [f"sweep: {report.total} cells, {report.skipped} already done, {report.ran} run now"
             + (f", {len(report.failed)} failed" if report.failed else "")
             + f"; {report.fell} fell in all",
             f"  results: {report.results}"]
    if report.envelope:
        lines.append("  envelope: " + ", ".join(str(p) for p in report.envelope))
    return "\n".join(lines)


def seconds_text(seconds: float | None) -> str:
    if seconds is None or not math.isfinite(seconds):
        return "?"
    seconds = round(seconds)
    return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m" if seconds >= 3600 else \
        f"{seconds // 60}m{seconds % 60:02d}s"
