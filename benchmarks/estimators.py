"""The two built-in COM estimators (``estimator.method``) on the paper's three experiments.

* Sensor noise on (``sensors.noise``, its defaults), seeds 0-19: IV-A with the COM feedback,
  IV-B and IV-C with the regeneration, for ``kryczka2015`` and ``kryczka2015_sole``; no
  ``regeneration.state_velocity = "period_mean"``, no tilt correction (the defaults).
* Sensor noise off, seed 0: each experiment with its switch on and off, and the push
  experiments with ``kryczka2015_sole``.

Each run keeps its outcome, fall time, the steps' durations and ``summary.json``'s
``estimate_error`` (the estimate against the true COM). Writes ``results/estimators.json`` with
the commit and the overrides of every run; ``benchmarks/results_pages.py`` makes
experiments/README.md's table from it.

    python benchmarks/estimators.py [--out results/estimators.json] [--seeds N] [--jobs N]

252 runs of 20-30 s simulated: ~8 min on 2 cores.
"""

from __future__ import annotations

import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ESTIMATORS = ("kryczka2015", "kalman")
METHODS = ("kryczka2015", "kryczka2015_sole")
EXPERIMENTS = [("com_feedback", "controller.feedback"), ("push_stepping", "controller.regeneration"),
               ("push_walking", "controller.regeneration")]


def _run(job: tuple[str, str, bool, str | None, str, bool, int]) -> dict:
    from gaitregen.experiment import run_experiment
    from gaitregen.scenario import load_scenario

    name, switch, on, method, estimator, noise, seed = job
    overrides = [f'estimator.method="{estimator}"', f"{switch}={str(on).lower()}",
                 f"sensors.noise={str(noise).lower()}", f"seed={seed}"]
    if method is not None:
        overrides.append(f'regeneration.method="{method}"')
    scenario = load_scenario(ROOT / "experiments" / f"{name}.toml", overrides)
    with tempfile.TemporaryDirectory() as out:
        s = run_experiment(scenario, Path(out) / "run")
    return {"experiment": name, "switch": switch, "on": on, "method": s["method"],
            "estimator": s["estimator"], "noise": noise, "seed": s["seed"],
            "overrides": overrides, "fell": s["fell"], "fall_time": s["fall_time"],
            "fall_reason": s["fall_reason"],
            "steps": [{"index": st["index"], "duration": st["duration"]} for st in s["steps"]],
            "regenerations": len(s["regenerations"]),
            "estimate_error": s["estimate_error"], "max_com_error": s["max_com_error"]}


def jobs(seeds: int) -> list[tuple]:
    """Noise on: every seed, the switch on; noise off: seed 0, the switch on and off."""
    out = []
    for estimator in ESTIMATORS:
        for name, switch in EXPERIMENTS:
            methods = METHODS if switch == "controller.regeneration" else (None,)
            for method in methods:
                out += [(name, switch, True, method, estimator, True, seed)
                        for seed in range(seeds)]
                out.append((name, switch, True, method, estimator, False, 0))
            out.append((name, switch, False, None, estimator, False, 0))
    return out


def main() -> int:
    from gaitregen import provenance

    args = sys.argv[1:]
    out = (Path(args[args.index("--out") + 1]) if "--out" in args
           else ROOT / "results" / "estimators.json")
    seeds = int(args[args.index("--seeds") + 1]) if "--seeds" in args else 20
    workers = int(args[args.index("--jobs") + 1]) if "--jobs" in args else 2
    with ProcessPoolExecutor(max_workers=workers) as pool:
        runs = list(pool.map(_run, jobs(seeds)))
    provenance.write_result(
        out, f"the two built-in estimators on the paper's three experiments: sensor noise on, "
        f"seeds 0-{seeds - 1}; noise off, seed 0", "benchmarks/estimators.py", runs)
    for r in runs:
        e = r["estimate_error"]
        print(f"{r['estimator']:12} {r['experiment']:13} {r['method']:16} "
              f"{'on ' if r['on'] else 'off'} noise={r['noise']!s:5} seed={r['seed']:2} "
              f"fell={r['fell']!s:5} v_rms={e['velocity_rms']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
