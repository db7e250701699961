"""A slice of the push envelope (benchmarks/envelope.sh) run by two commits on this machine: the
wall time of each, and whether every results row but the wall times is the same.

The slice: every variant of envelope.sh; ``push_stepping`` (11 s, the push in step 4) toward the
stance foot at phases 0.3 and 0.6, and ``push_walking`` (13 s) toward the swing side, forward and
backward at phase 0.6; forces 40-150 N in 10 N steps: 420 cells, 2 jobs. Each commit is checked
out into a temporary git worktree and run with this checkout's ``gaitregen`` executable and that
worktree first on ``PYTHONPATH``, one after the other (nothing else should run meanwhile).

    python benchmarks/envelope_speed.py --before COMMIT [--after COMMIT] [--out FILE] [--note TEXT]

Before its slice is timed, each worktree runs one cell per variant, untimed: its C kernels and
the fast solvers' generated C are compiled there (once per machine for an installed package,
here once per worktree: the cache's key holds the source's directory), so the walls compare
the sweeps, not the compilers.

Writes ``results/envelope-speed.json`` (or ``--out``): the commits, the cells, the walls [s],
and the cells whose rows differ (sweep/cell (variant)).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parent.parent
GAITREGEN = Path(sys.executable).with_name("gaitregen")
VARIANTS = [
    "off=controller.regeneration=false",
    "position_only=controller.regeneration=true,regeneration.method=position_only",
    "kryczka2015=controller.regeneration=true,regeneration.method=kryczka2015",
    "dcm_timing=controller.regeneration=true,regeneration.method=dcm_timing",
    ("dcm_timing_trigger=controller.regeneration=true,regeneration.method=dcm_timing,"
     "regeneration.resolve=trigger"),
    "ihmc_icp=controller.regeneration=true,regeneration.method=ihmc_icp",
    "kryczka2015_sole=controller.regeneration=true,regeneration.method=kryczka2015_sole",
]
FORCES = "push.0.force=40:150:10"
SWEEPS = {   # name: the sweep's arguments after the scenario
    "stance": ["experiments/push_stepping.toml", "--set", "duration=11", "--set",
               'push=[{step=4, phase=0.1, force=80.0, duration=0.1, direction="stance"}]',
               "--grid", "push.0.phase=0.3,0.6", "--grid", FORCES],
    "other": ["experiments/push_walking.toml", "--set", "duration=13", "--grid",
              "push.0.direction=swing,forward,backward", "--grid", "push.0.phase=0.6",
              "--grid", FORCES],
}
JOBS = 2


WARM_UP = ["--grid", "push.0.phase=0.3", "--grid", "push.0.force=40"]   # one cell a variant


def run_slice(checkout: Path, out: Path) -> float:
    """[s] the wall time of the slice's sweeps run from ``checkout`` into ``out``, after the
    untimed warm-up (module docstring) into ``out``/warm-up."""
    env = {**os.environ, "PYTHONPATH": str(checkout)}
    variants = [arg for v in VARIANTS for arg in ("--variant", v)]
    scenario = SWEEPS["stance"][:SWEEPS["stance"].index("--grid")]
    subprocess.run([str(GAITREGEN), "sweep", *scenario, *WARM_UP, "--jobs", str(JOBS), "--out",
                    str(out / "warm-up"), *variants], cwd=checkout, env=env, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    started = time.perf_counter()
    for name, args in SWEEPS.items():
        subprocess.run([str(GAITREGEN), "sweep", *args, "--jobs", str(JOBS), "--out",
                        str(out / name), *variants], cwd=checkout, env=env, check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - started


def rows(out: Path) -> dict:
    """cell -> its results row without the wall time, over the slice's sweeps."""
    table = {}
    for name in SWEEPS:
        for row in pq.read_table(out / name / "results.parquet").to_pylist():
            row.pop("wall_time")
            table[(name, row["cell"])] = row
    return table


def same(a, b) -> bool:
    """Equal, NaN equal to NaN."""
    return a == b or (isinstance(a, float) and isinstance(b, float)
                      and math.isnan(a) and math.isnan(b))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", required=True)
    parser.add_argument("--after", default="HEAD")
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "envelope-speed.json")
    parser.add_argument("--note", default=None,
                        help="why rows differ, if they do (a change of results between the two "
                             "commits), shown with the figures")
    args = parser.parse_args()
    result = {"what": "a 420-cell slice of the push envelope, before and after",
              "made_by": "benchmarks/envelope_speed.py", "jobs": JOBS, "cpus": os.cpu_count(),
              "variants": VARIANTS, "sweeps": SWEEPS, "runs": {}}
    tables = {}
    with tempfile.TemporaryDirectory(prefix="gaitregen-speed-") as tmp:
        for label, commit in (("before", args.before), ("after", args.after)):
            sha = subprocess.run(["git", "rev-parse", commit], cwd=ROOT, check=True,
                                 capture_output=True, text=True).stdout.strip()
            checkout = Path(tmp) / label
            subprocess.run(["git", "worktree", "add", "--detach", "-f", str(checkout), sha],
                           cwd=ROOT, check=True, capture_output=True)
            try:
                wall = run_slice(checkout, Path(tmp) / f"{label}-runs")
                tables[label] = rows(Path(tmp) / f"{label}-runs")
            finally:
                subprocess.run(["git", "worktree", "remove", "--force", str(checkout)],
                               cwd=ROOT, check=False, capture_output=True)
            result["runs"][label] = {"commit": sha, "wall_s": round(wall, 1),
                                     "cells": len(tables[label])}
            print(f"{label} {sha[:7]}: {wall:.1f} s, {len(tables[label])} cells", flush=True)
    before, after = tables["before"], tables["after"]
    differing = sorted({f"{name}/{cell} ({row.get('variant')})"
                        for (name, cell), row in before.items()
                        if (name, cell) not in after
                        or not all(same(v, after[(name, cell)].get(k)) for k, v in row.items())})
    result["same_rows"] = not differing and before.keys() == after.keys()
    result["differing_cells"] = differing
    if args.note:
        result["note"] = args.note
    result["speedup"] = round(result["runs"]["before"]["wall_s"]
                              / result["runs"]["after"]["wall_s"], 3)
    args.out.write_text(json.dumps(result, indent=1) + "\n", encoding="utf-8")
    print(f"{args.out}: speed-up {result['speedup']}x, rows the same: {result['same_rows']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
