"""The compact tables of docs/results.md's shipped envelope, from benchmarks/envelope.sh's
results (runs/envelope-*/results.parquet): per scenario, direction and push phase, the largest
survived force per variant [N] (impulse N·s = force x 0.1 s), a * where a smaller force fell
(survival not monotonic), "≥" where the largest force of the grid was survived, "—" where none
was (benchmarks/envelope_summary.py has the per-method figures).

    python benchmarks/envelope_table.py [RUNS_DIR]
"""

from __future__ import annotations

import sys
from collections import defaultdict
from pathlib import Path

import pyarrow.parquet as pq

VARIANTS = ("off", "position_only", "kryczka2015", "kryczka2015_sole", "kryczka2015_sole_step",
            "kryczka2015_sole_noblend", "dcm_timing", "dcm_timing_trigger", "ihmc_icp")


def _rows(path: Path) -> list[dict]:
    return pq.read_table(path).to_pylist()


def _largest(rows: list[dict]) -> tuple[float | None, bool, bool]:
    """(largest survived force, a smaller force fell, the grid's largest force survived)."""
    forces = sorted({r["push.0.force"] for r in rows})
    survived = sorted(r["push.0.force"] for r in rows if not r["fell"])
    if not survived:
        return None, False, False
    best = survived[-1]
    dip = any(r["fell"] and r["push.0.force"] < best for r in rows)
    return best, dip, best == forces[-1]


def _cell(value: tuple[float | None, bool, bool]) -> str:
    best, dip, top = value
    if best is None:
        return "—"
    return f"{'≥' if top else ''}{best:g}{'*' if dip else ''}"


def markdown(runs: Path) -> str:
    """The tables of the sweeps ``runs/envelope-{stepping,walking}-{stance,other}``."""
    out: list[str] = []
    for scenario in ("stepping", "walking"):
        groups: dict = defaultdict(list)
        for part in ("stance", "other"):
            path = runs / f"envelope-{scenario}-{part}" / "results.parquet"
            if not path.exists():
                continue
            for row in _rows(path):
                direction = row.get("push.0.direction", "stance")
                groups[(direction, round(row["push.0.phase"], 3), row["variant"])].append(row)
        if not groups:
            continue
        variants = [v for v in VARIANTS if any(k[2] == v for k in groups)]
        out.append(f"\n#### push_{scenario}\n")
        out.append("| direction | phase | " + " | ".join(variants) + " |")
        out.append("|---|---|" + "---|" * len(variants))
        keys = sorted({(d, p) for d, p, _ in groups}, key=lambda k: (k[0] != "stance", k))
        for direction, phase in keys:
            cells = [_cell(_largest(groups[(direction, phase, v)])) for v in variants]
            out.append(f"| {direction} | {phase:g} | " + " | ".join(cells) + " |")
    return "\n".join(out).strip() + "\n"


def main() -> int:
    print(markdown(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("runs")), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
