"""Remove some variants' rows from sweep results, to re-run them on changed code (the sweep
resumes into the same file and records both commits).

    python benchmarks/drop_variants.py DIR [DIR ...] --variants NAME [NAME ...]
"""

from __future__ import annotations

import sys
from pathlib import Path


def drop(directory: Path, variants: set[str]) -> int:
    """Rewrite ``directory``/results.parquet without the rows of ``variants``; returns how many
    rows went."""
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    from gaitregen.sweep.results import RESULTS_FILE, read_results

    table, _ = read_results(directory)
    if table is None:
        raise SystemExit(f"{directory}: no {RESULTS_FILE}")
    keep = pc.invert(pc.is_in(table["variant"], value_set=pa.array(sorted(variants))))
    kept = table.filter(keep)
    path = Path(directory) / RESULTS_FILE
    tmp = path.with_name(f".{path.name}.drop.tmp")
    pq.write_table(kept.replace_schema_metadata(table.schema.metadata), tmp)
    tmp.replace(path)
    return table.num_rows - kept.num_rows


def main() -> int:
    args = sys.argv[1:]
    if "--variants" not in args:
        print(__doc__, file=sys.stderr)
        return 2
    cut = args.index("--variants")
    dirs, variants = [Path(a) for a in args[:cut]], set(args[cut + 1:])
    for directory in dirs:
        print(f"{directory}: {drop(directory, variants)} rows dropped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
