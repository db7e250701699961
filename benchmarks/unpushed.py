"""Every variant of the push envelope with no push: the two push scenarios at their full length
(``push_stepping`` 20 s, ``push_walking`` 30 s), seed 0, for regeneration off and each method as
``benchmarks/envelope.sh`` runs it (its ``--variant`` lines). Writes ``results/unpushed.json``:
per run the outcome, fall time and reason, the regenerations, the narrowest planned step and the
largest change of a step's planned end between two consecutive plans, with the commit that made
it. A method that falls here falls in the envelope whatever the push;
``benchmarks/results_pages.py`` shows it on the method's page.

    python benchmarks/unpushed.py [--out results/unpushed.json]

14 runs: ~2 min on 2 cores.
"""

from __future__ import annotations

import json
import re
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ("push_stepping", "push_walking")


def envelope_variants() -> list[tuple[str, list[str]]]:
    """(name, overrides) of every ``--variant name=key=value,...`` in benchmarks/envelope.sh."""
    text = (ROOT / "benchmarks" / "envelope.sh").read_text(encoding="utf-8")
    variants = []
    for name, spec in re.findall(r"--variant ([A-Za-z0-9_]+)=(\S+)", text):
        variants.append((name, spec.split(",")))
    if not variants:
        raise SystemExit("benchmarks/envelope.sh: no --variant lines found")
    return variants


def largest_step_end_jump(regenerations: list[dict]) -> float | None:
    """[s] the largest change of the present step's planned end (time + T0) between two
    consecutive plans of the same step: how far successive answers disagree."""
    largest, previous = None, None
    for r in regenerations:
        if not str(r.get("status", "")).startswith("ok") or not r.get("T"):
            continue
        end = float(r["time"]) + float(r["T"][0])
        if previous is not None and previous[0] == r["step"]:
            jump = abs(end - previous[1])
            largest = jump if largest is None else max(largest, jump)
        previous = (r["step"], end)
    return largest


def _run(job: tuple[str, str, list[str]]) -> dict:
    from gaitregen.sweep.workers import run_cell

    scenario, variant, overrides = job
    path = ROOT / "experiments" / f"{scenario}.toml"
    with tempfile.TemporaryDirectory() as keep:
        row = run_cell({"path": str(path), "text": path.read_text(encoding="utf-8"),
                        "overrides": [*overrides, "push=[]"], "keep": keep})
        summary = json.loads((Path(keep) / "summary.json").read_text())
    return {"scenario": scenario, "variant": variant, "overrides": overrides,
            **{k: row[k] for k in ("fell", "fall_time", "fall_reason", "steps", "regenerations",
                                   "failed_regenerations", "max_com_error", "narrowest_step")},
            "largest_step_end_jump": largest_step_end_jump(summary["regenerations"])}


def main() -> int:
    from gaitregen import provenance

    args = sys.argv[1:]
    out = Path(args[args.index("--out") + 1]) if "--out" in args else ROOT / "results" / "unpushed.json"
    jobs = [(s, name, overrides) for s in SCENARIOS for name, overrides in envelope_variants()]
    with ProcessPoolExecutor(max_workers=2) as pool:
        runs = list(pool.map(_run, jobs))
    provenance.write_result(out, "the envelope's variants with no push, seed 0",
                            "benchmarks/unpushed.py", runs)
    for r in runs:
        print(f"{r['scenario']:13} {r['variant']:20} fell={r['fell']!s:5} {r['fall_time']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
