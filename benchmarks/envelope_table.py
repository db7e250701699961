"""The compact tables of experiments/README.md's shipped envelope, from benchmarks/envelope.sh's
results (runs/envelope-*/results.parquet): per scenario, direction and push phase, the largest
survived force per variant [N] (impulse N·s = force x 0.1 s), a * where a smaller force fell
(survival not monotonic), "≥" where the largest force of the grid was survived, "—" where none
was; then per variant the mean of the largest survived force over phases 0.3-0.7 toward the
stance foot, and the cells (phase, force) where it fell but "off" survived.

    python benchmarks/envelope_table.py [RUNS_DIR]
"""

from __future__ import annotations

import sys
from collections import defaultdict
from pathlib import Path

import pyarrow.parquet as pq

VARIANTS = ("off", "position_only", "kryczka2015", "kryczka2015_sole", "dcm_timing",
            "dcm_timing_trigger", "ihmc_icp")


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
        out.append("\nToward the stance foot, phases 0.3-0.7: mean largest survived force [N]; "
                   "cells (phase/force) that fell where off survived:\n")
        for v in variants:
            bests, worse = [], []
            for (direction, phase, variant), rows in groups.items():
                if direction != "stance" or variant != v:
                    continue
                if 0.3 - 1e-9 <= phase <= 0.7 + 1e-9:
                    bests.append(_largest(rows)[0] or 0.0)
                off = {r["push.0.force"]: r["fell"] for r in groups[(direction, phase, "off")]}
                worse += [f"{phase:g}/{r['push.0.force']:g}" for r in rows
                          if r["fell"] and off.get(r["push.0.force"]) is False]
            mean = sum(bests) / len(bests) if bests else float("nan")
            out.append(f"- {v}: {mean:.1f} N; worse than off in {len(worse)} cells"
                       + (f" ({', '.join(sorted(worse)[:12])}{', ...' if len(worse) > 12 else ''})"
                          if worse else ""))
    return "\n".join(out).strip() + "\n"


def main() -> int:
    print(markdown(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("runs")), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
