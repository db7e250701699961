"""The two built-in COM estimators (``estimator.method``) on the paper's three experiments.

Parts (``part`` of each run in the results):

* ``noise``: sensor noise on (``sensors.noise``, its defaults), seeds 0-19: IV-A with the COM
  feedback, IV-B and IV-C with the regeneration, for ``kryczka2015`` and ``kryczka2015_sole``;
  no ``regeneration.state_velocity = "period_mean"``; every estimator with its own tilt
  correction (``estimator.tilt_correction = "auto"``: none for the paper's, the kinematic one
  for the Kalman filter), and the Kalman filter once more without it (``no_tilt``).
* ``clean``: sensor noise off, seed 0: each experiment with its switch on and off, and the push
  experiments with ``kryczka2015_sole``.
* ``margin``: sensor noise off, ``push_stepping`` with every push's force from 70 to 90 N in
  2 N steps (the scenario's is 80 N): where each estimator's and method's outcome turns.
* ``oracle``: the noise part's push experiments, seeds 0-9, with the simulator's true COM in
  place of an estimate (``benchmarks/oracle_estimator.py``, the Python loop), and once more for
  ``kryczka2015`` with the IMU's drift off (gyro bias, its walk and rate noise 0): what the
  noise costs that no estimate of the COM can remove.

Each run keeps its outcome, fall time, the steps' durations and ``summary.json``'s
``estimate_error`` (the estimate against the true COM). Writes ``results/estimators.json`` with
the commit and the overrides of every run; ``benchmarks/results_pages.py`` makes the tables of
docs/estimators.md from it.

    python benchmarks/estimators.py [--out results/estimators.json] [--seeds N] [--jobs N]

410 runs of 20-30 s simulated, 50 of them on the Python loop: ~15 min on 2 cores.
"""

from __future__ import annotations

import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))   # oracle_estimator, in the workers too
ESTIMATORS = ("kryczka2015", "kalman")
METHODS = ("kryczka2015", "kryczka2015_sole")
EXPERIMENTS = [("com_feedback", "controller.feedback"), ("push_stepping", "controller.regeneration"),
               ("push_walking", "controller.regeneration")]
MARGIN_FORCES = range(70, 91, 2)   # [N] the margin part's push forces
ORACLE = "oracle_estimator:Oracle"
ORACLE_SEEDS = 10
DRIFT_OFF = ["sensors.gyro_bias=0", "sensors.gyro_bias_walk=0", "sensors.gyro_noise_density=0"]
NO_TILT = ['estimator.tilt_correction="none"']


def _run(job: tuple[str, str, list[str]]) -> dict:
    from gaitregen.experiment import run_experiment
    from gaitregen.scenario import load_scenario

    part, name, overrides = job
    scenario = load_scenario(ROOT / "experiments" / f"{name}.toml", overrides)
    with tempfile.TemporaryDirectory() as out:
        s = run_experiment(scenario, Path(out) / "run")
    return {"part": part, "experiment": name, "method": s["method"],
            "estimator": s["estimator"], "noise": scenario.sensors.noise, "seed": s["seed"],
            "force": scenario.pushes[0].force if scenario.pushes else None,
            "overrides": overrides, "fell": s["fell"], "fall_time": s["fall_time"],
            "fall_reason": s["fall_reason"], "loop": s["loop"],
            "steps": [{"index": st["index"], "duration": st["duration"]} for st in s["steps"]],
            "regenerations": len(s["regenerations"]),
            "estimate_error": s["estimate_error"], "max_com_error": s["max_com_error"]}


def _overrides(estimator: str, switch: str, on: bool, method: str | None, noise: bool,
               seed: int, extra=()) -> list[str]:
    out = [f'estimator.method="{estimator}"', f"{switch}={str(on).lower()}",
           f"sensors.noise={str(noise).lower()}", f"seed={seed}", *extra]
    if method is not None:
        out.append(f'regeneration.method="{method}"')
    return out


def jobs(seeds: int) -> list[tuple[str, str, list[str]]]:
    out = []
    for estimator in ESTIMATORS:
        for name, switch in EXPERIMENTS:
            methods = METHODS if switch == "controller.regeneration" else (None,)
            for method in methods:
                out += [("noise", name, _overrides(estimator, switch, True, method, True, seed))
                        for seed in range(seeds)]
                if estimator == "kalman":
                    out += [("no_tilt", name, _overrides(estimator, switch, True, method, True,
                                                         seed, NO_TILT)) for seed in range(seeds)]
                out.append(("clean", name, _overrides(estimator, switch, True, method, False, 0)))
            out.append(("clean", name, _overrides(estimator, switch, False, None, False, 0)))
        for method in METHODS:
            for force in MARGIN_FORCES:
                pushes = [f"push.{i}.force={float(force)}" for i in range(4)]
                out.append(("margin", "push_stepping", _overrides(
                    estimator, "controller.regeneration", True, method, False, 0, pushes)))
    for name in ("push_stepping", "push_walking"):
        for method in METHODS:
            out += [("oracle", name, _overrides(ORACLE, "controller.regeneration", True, method,
                                                True, seed)) for seed in range(ORACLE_SEEDS)]
    out += [("oracle_drift_off", "push_stepping", _overrides(
        ORACLE, "controller.regeneration", True, "kryczka2015", True, seed, DRIFT_OFF))
        for seed in range(ORACLE_SEEDS)]
    return out


def main() -> int:
    from gaitregen import provenance

    args = sys.argv[1:]
    out = (Path(args[args.index("--out") + 1]) if "--out" in args
           else ROOT / "results" / "estimators.json")
    seeds = int(args[args.index("--seeds") + 1]) if "--seeds" in args else 20
    workers = int(args[args.index("--jobs") + 1]) if "--jobs" in args else 2
    todo = jobs(seeds)
    todo.sort(key=lambda job: job[0] != "oracle" and job[0] != "oracle_drift_off")  # slow first
    with ProcessPoolExecutor(max_workers=workers) as pool:
        runs = list(pool.map(_run, todo))
    provenance.write_result(
        out, f"the two built-in estimators on the paper's three experiments: sensor noise on, "
        f"seeds 0-{seeds - 1}; noise off; the push's margin; the true COM in place of an "
        f"estimate", "benchmarks/estimators.py", runs)
    for r in runs:
        e = r["estimate_error"]
        print(f"{r['part']:16} {r['estimator']:12} {r['experiment']:13} {r['method']:16} "
              f"noise={r['noise']!s:5} seed={r['seed']:2} force={r['force']} "
              f"fell={r['fell']!s:5} v_rms={e['velocity_rms']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
