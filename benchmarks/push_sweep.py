"""Largest push toward the stance foot each configuration survives (experiments/README.md table).

For push_stepping (its first push only, step 4) and push_walking (step 6): push phases 0.1, 0.3,
0.6 of the step, forces 40..160 N for 0.1 s, regeneration off, on, and position-only (eq. 7's
footsteps at the nominal times, no timing change); each run lasts until 6 s after the push.
Prints a Markdown table and, with --json, the raw outcomes.

    .venv/bin/python benchmarks/push_sweep.py [--jobs 2] [--configs off,on,position-only]
        [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FORCES = list(range(40, 161, 10))          # [N]
PHASES = (0.1, 0.3, 0.6)
CASES = {  # scenario -> (push step, simulated duration [s]: 6 s after the push)
    "push_stepping": (4, 11.0),
    "push_walking": (6, 13.0),
}


CONFIGS = {
    "off": ["controller.regeneration=false"],
    "on": ["controller.regeneration=true"],
    "position-only": ["controller.regeneration=true", "regeneration.timing=false"],
}


def _overrides(name: str, phase: float, force: float, config: str) -> list[str]:
    step, duration = CASES[name]
    return [f"duration={duration}", *CONFIGS[config],
            f"push.0.step={step}", f"push.0.phase={phase}", f"push.0.force={force}"]


def one(job):
    name, phase, force, config = job
    logging.disable(logging.WARNING)
    from gaitregen.experiment import run_experiment
    from gaitregen.scenario import load_scenario

    text = (ROOT / "experiments" / f"{name}.toml").read_text()
    first_push_only = text.split("[[push]]")
    text = "[[push]]".join(first_push_only[:2])
    with tempfile.TemporaryDirectory() as out:
        path = Path(out) / f"{name}.toml"
        path.write_text(text)
        scenario = load_scenario(path, _overrides(name, phase, force, config))
        summary = run_experiment(scenario, Path(out) / "run")
    durations = [s["duration"] for s in summary["steps"]]
    return {"scenario": name, "phase": phase, "force": force, "config": config,
            "fell": summary["fell"], "fall_time": summary["fall_time"],
            "regenerations": len(summary["regenerations"]), "durations": durations}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--json", type=Path)
    parser.add_argument("--configs", default="off,on,position-only",
                        help=f"comma-separated, of {', '.join(CONFIGS)}")
    args = parser.parse_args(argv)
    configs = [c for c in args.configs.split(",") if c]
    unknown = [c for c in configs if c not in CONFIGS]
    if unknown:
        parser.error(f"--configs: unknown {unknown}; known: {', '.join(CONFIGS)}")
    jobs = [(n, ph, f, c) for n in CASES for ph in PHASES for c in configs for f in FORCES]
    with ProcessPoolExecutor(args.jobs) as pool:
        results = list(pool.map(one, jobs))
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    print("| scenario | phase | " + " | ".join(
        f"{c}: largest survived [N] (N·s), forces survived of {len(FORCES)}" for c in configs)
        + " |")
    print("|---|---|" + "---|" * len(configs))
    for name in CASES:
        for phase in PHASES:
            cells = []
            for config in configs:
                ok = [r["force"] for r in results if r["scenario"] == name and r["phase"] == phase
                      and r["config"] == config and not r["fell"]]
                cells.append(f"{max(ok)} ({max(ok) * 0.1:.0f}), {len(ok)}" if ok else "none, 0")
            print(f"| {name} | {phase} | {' | '.join(cells)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
