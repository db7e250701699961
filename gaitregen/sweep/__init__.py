"""``gaitregen sweep``: one scenario over a grid of overrides, in persistent workers (README.md,
"Quick tour").

A sweep is the cartesian product of its grids (``--grid KEY=VALUES``), times its variants
(``--variant NAME=KEY=V[,KEY=V...]``, named override sets; none given: one unnamed variant
``""``). Each cell is one ``run_experiment`` of the scenario loaded with the sweep's fixed
``--set`` overrides, then the cell's grid values, then its variant's overrides, through the same
``load_scenario`` as ``gaitregen run --set``. Every cell is loaded (validated) before anything
runs or is written.

Cells run in ``jobs`` persistent worker processes (``spawn`` context): each imports gaitregen and
loads the model once, then takes cells from a queue until none is left, so a cell costs its
``run_experiment`` and one message each way. With ``backend="ray"`` the cells are Ray tasks
(the optional extra ``gaitregen[cluster]``) on an existing cluster (``address``: its nodes need
the same gaitregen installed; the scenario's text travels with each task) or on a local Ray
started with ``jobs`` CPUs; a Ray worker process is reused between tasks the same way. From
Python, call :func:`run_sweep` under ``if __name__ == "__main__":`` (``spawn`` re-imports the
main module in each worker).

Results: ``DIR/results.parquet``, one row per cell (:data:`RESULT_COLUMNS` after one column per
grid key and per variant override key), rewritten atomically (temporary file, ``os.replace``)
each time a cell finishes, so a killed sweep loses only the cells that were running; the same
command on the same DIR runs only the cells whose ``cell`` id is not in the file yet. The file's
schema metadata records the scenario (SHA-256 of its text), the fixed overrides and the variants;
a sweep whose columns, scenario, ``--set`` or variant definitions differ from the file's is
refused (:class:`SweepError`, exit 2) rather than mixed into it.

``DIR/envelope.png`` and ``DIR/envelope.md`` (:func:`write_envelope`): per variant, the largest
survived force against the other grid axes, every cell shown as survived/fell.

The package: :mod:`~gaitregen.sweep.grid` (grids, variants, cells and their validation),
:mod:`~gaitregen.sweep.workers` (one cell, local workers, Ray tasks),
:mod:`~gaitregen.sweep.columns` and :mod:`~gaitregen.sweep.results` (the results file),
:mod:`~gaitregen.sweep.envelope` (the figure and table), :mod:`~gaitregen.sweep.run` (the sweep).
"""

from gaitregen.sweep.columns import METADATA_KEY, RESULT_COLUMNS, RESULTS_FILE, RUNS_SUBDIR
from gaitregen.sweep.envelope import ENVELOPE_MD, ENVELOPE_PNG, write_envelope
from gaitregen.sweep.grid import (
    MAX_CELLS,
    Axis,
    Cell,
    SweepError,
    Variant,
    make_cells,
    parse_grid,
    parse_variant,
    validate_cells,
)
from gaitregen.sweep.results import ResultsFile, read_results
from gaitregen.sweep.run import SweepReport, format_report, prepare, run_sweep, seconds_text
from gaitregen.sweep.workers import import_ray, robot_mass, run_cell

__all__ = [
    "ENVELOPE_MD", "ENVELOPE_PNG", "MAX_CELLS", "METADATA_KEY", "RESULTS_FILE", "RESULT_COLUMNS",
    "RUNS_SUBDIR", "Axis", "Cell", "ResultsFile", "SweepError", "SweepReport", "Variant",
    "format_report", "import_ray", "make_cells", "parse_grid", "parse_variant", "prepare",
    "read_results", "robot_mass", "run_cell", "run_sweep", "seconds_text", "validate_cells",
    "write_envelope",
]
