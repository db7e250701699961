"""The documentation's result sections, generated from the results that ship as data.

The data live under ``results/`` with the commit and settings that made them:

* ``results/drives.json``: the paper's three experiments on the four robot drives, seed 0
  (``benchmarks/drives.py``);
* ``results/envelope-*/results.parquet``: the push envelope of every method
  (``benchmarks/envelope.sh`` with ``--out`` under ``results``), with its ``envelope.png`` and
  ``envelope.md`` (``gaitregen sweep --envelope-only``);
* ``results/envelope-before.json``: the envelope's per-method figures before the baselines were
  made their originals (``benchmarks/envelope_summary.py --freeze``), the "before" of the
  comparison table;
* ``results/realism-*/results.parquet``: survival rates with the sensor noise on, seeds 0-9, and
  one model-error axis at a time (``benchmarks/realism_sweep.sh``), with ``results/robustness.png``;
* ``results/estimators.json``: the two built-in estimators on the paper's experiments, noise on
  and off, the push's margin and the true COM in place of an estimate (``benchmarks/estimators.py``);
* ``results/bench.json``: ``gaitregen bench --json`` on one machine, every part, with the commit
  and the machine (docs/performance.md);
* the step-adjustment methods' own declarations (``gaitregen.methods``): the protocol table.

Each section between ``<!-- results:NAME -->`` and ``<!-- /results:NAME -->`` of the page
``SECTIONS`` names (README.md, docs/index.md, docs/results.md, docs/performance.md, docs/methods/,
docs/estimators.md) is rewritten from them;
``--check`` only compares (exit 1 if a section is out of date: the suite's
tests/test_results_pages.py runs it). When the code changes a result, re-run the script that makes
its data, then this.

    python benchmarks/results_pages.py [--check] [--figures]
"""

from __future__ import annotations

import functools
import json
import re
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))

import envelope_summary  # the benchmarks' own modules, beside this file
import envelope_table
import realism_table

RESULTS = ROOT / "results"
README = ROOT / "docs" / "results.md"
TOP_README = ROOT / "README.md"
METHODS = ROOT / "docs" / "methods"
DRIVES = [("motor", "locked"), ("motor", "free"), ("servo", "locked"), ("servo", "free")]
DRIVE_LABELS = {("motor", "locked"): "motor, locked (default)", ("motor", "free"): "motor, free",
                ("servo", "locked"): "servo, locked", ("servo", "free"): "servo, free (earlier)"}
EXPERIMENT_LABELS = {"com_feedback": "IV-A `com_feedback`, feedback",
                     "push_stepping": "IV-B `push_stepping`, regeneration",
                     "push_walking": "IV-C `push_walking`, regeneration"}
PAPER = {("com_feedback", True): "steps (Figs. 5-6)", ("com_feedback", False): "falls, 5th s",
         ("push_stepping", True): "survives every push", ("push_stepping", False): "falls (1st push)",
         ("push_walking", True): "survives", ("push_walking", False): "falls"}


def _provenance(meta: dict) -> str:
    commit = meta.get("commit") or "unknown"
    return f"commit `{commit[:10]}`" + (" (uncommitted changes)" if commit.endswith("-dirty")
                                         else "")


def _outcome(run: dict) -> str:
    if not run["fell"]:
        return "survives"
    pushes = [p for p in run["pushes"] if p["start"] < run["fall_time"]]
    after = f", after push {len(pushes)}" if pushes else ""
    return f"falls at {run['fall_time']:.1f} s{after}"


def _pushed_steps(run: dict) -> str:
    """The measured durations [s] of each pushed step and the one after it."""
    steps = {s["index"]: s["duration"] for s in run["steps"]}
    parts = []
    for push in run["pushes"]:
        step = push["step"]
        pair = [f"{steps[i]:.2f}" for i in (step, step + 1) if i in steps]
        if pair:
            parts.append(f"{step}: " + "/".join(pair))
    return "; ".join(parts) or "–"


def drives_markdown(path: Path = RESULTS / "drives.json") -> str:
    data = json.loads(path.read_text())
    runs = {(r["actuator"], r["springs"], r["experiment"], r["on"], r["method"]): r
            for r in data["runs"]}
    head = "| experiment | switch | paper | " + " | ".join(DRIVE_LABELS[d] for d in DRIVES) + " |"
    lines = [f"Seed 0, {_provenance(data)}, `benchmarks/drives.py` (`results/drives.json`).", "",
             head, "|---|---|---|" + "---|" * len(DRIVES)]
    for name, label in EXPERIMENT_LABELS.items():
        rows = [(True, "on", PAPER[(name, True)]), (False, "off", PAPER[(name, False)])]
        if name != "com_feedback":
            rows.insert(1, (True, "on, `kryczka2015_sole`", "–"))
        for on, switch, paper in rows:
            method = _method(name, on, switch)
            cells = [_outcome(runs[(a, s, name, on, method)]) for a, s in DRIVES]
            lines.append(f"| {label} | {switch} | {paper} | " + " | ".join(cells) + " |")
    lines += ["", ("Measured durations [s] of each pushed step and the next, regeneration on "
                   "(the paper's Figs. 7-8; T_ref = 1 s):"), "",
              "| drive | method | `push_stepping` | `push_walking` |", "|---|---|---|---|"]
    for a, s in DRIVES:
        for method in ("kryczka2015", "kryczka2015_sole"):
            lines.append(f"| {DRIVE_LABELS[(a, s)]} | `{method}` | "
                         f"{_pushed_steps(runs[(a, s, 'push_stepping', True, method)])} | "
                         f"{_pushed_steps(runs[(a, s, 'push_walking', True, method)])} |")
    return "\n".join(lines) + "\n"


def _method(name: str, on: bool, switch: str) -> str:
    """The summary's method of a drives run: "off" without its switch's regeneration."""
    if name == "com_feedback":
        return "off"   # no regeneration in IV-A
    if not on:
        return "off"
    return "kryczka2015_sole" if "sole" in switch else "kryczka2015"


def _sweep_provenance(names: list[str]) -> str:
    from gaitregen.sweep.results import read_results

    commits = set()
    for name in names:
        _, meta = read_results(RESULTS / name)
        if meta is not None:
            commits.update(c or "unknown" for c in meta.get("commits", [meta.get("commit")]))
    return ", ".join(f"`{c[:10]}`" for c in sorted(commits)) or "unknown"


@functools.cache
def _envelope() -> dict:
    """The shipped envelope's per-method figures (benchmarks/envelope_summary.py), read once."""
    return envelope_summary.summary(RESULTS)


def envelope_markdown() -> str:
    names = sorted(p.parent.name for p in RESULTS.glob("envelope-*/results.parquet"))
    return (f"Made on commit {_sweep_provenance(names)} by `benchmarks/envelope.sh` "
            f"({len(names)} sweeps, `results/envelope-*/`, {envelope_cells()} cells).\n\n"
            + envelope_table.markdown(RESULTS) + "\n" + envelope_change_markdown())


def envelope_cells() -> str:
    cells = sum(v["cells"] for per in _envelope()["scenarios"].values()
                for v in per.values())
    return f"{cells:,}"


def _arrow(before, after, fmt="{:g}") -> str:
    show = (lambda x: "–" if x is None else fmt.format(x))
    if before is None:
        return show(after)
    return f"{show(before)} → {show(after)}"


def envelope_change_markdown(before_path: Path = RESULTS / "envelope-before.json") -> str:
    """Per scenario and method, the envelope's headline figures before (the frozen summary) and
    after (the shipped sweeps), and the narrowest step any regeneration planned."""
    from gaitregen.scenario import RegenerationConfig

    after = _envelope()
    before = json.loads(before_path.read_text()) if before_path.exists() else {"scenarios": {}}
    lines = [(f"Before and after the baselines were made their originals (before: commit "
             f"{', '.join(f'`{c[:10]}`' for c in before.get('commits', [])) or 'unknown'}, "
             "`results/envelope-before.json`): toward the stance foot at phases 0.3-0.7, the "
             "mean largest survived force [N]; over every direction and phase, the cells where "
             "the method fell and off survived (worse) and where it survived and off fell "
             "(better); the narrowest lateral distance between consecutive planned footsteps "
             "of any regeneration [m] (the width limit: "
             f"{RegenerationConfig().min_step_width:g} m):"), ""]
    for scenario, per in after["scenarios"].items():
        old = before.get("scenarios", {}).get(scenario, {})
        lines += [f"`push_{scenario}`:", "",
                  ("| method | mean largest, stance 0.3-0.7 [N] | worse than off | "
                  "better than off | narrowest planned step [m] |"), "|---|---|---|---|---|"]
        for variant in [v for v in envelope_table.VARIANTS if v in per]:
            now, was = per[variant], old.get(variant, {})
            lines.append(
                f"| `{variant}` | "
                f"{_arrow(was.get('mean_largest_stance_0.3_0.7'), now['mean_largest_stance_0.3_0.7'], '{:.0f}')} | "
                f"{_arrow(was.get('worse_than_off'), now['worse_than_off'])} | "
                f"{_arrow(was.get('better_than_off'), now['better_than_off'])} | "
                f"{_arrow(None, now['narrowest_step'], '{:.3f}')} |")
        lines.append("")
        directions = sorted({d for v in per.values() for d in v["by_direction"]},
                            key=lambda d: (d != "stance", d != "swing", d))
        lines += [(f"`push_{scenario}`, per push direction: the cells the method survives where "
                  "off falls / falls where off survives:"), "",
                  "| method | " + " | ".join(directions) + " |",
                  "|---|" + "---|" * len(directions)]
        for variant in [v for v in envelope_table.VARIANTS if v in per and v != "off"]:
            counts = per[variant]["by_direction"]
            lines.append(f"| `{variant}` | " + " | ".join(
                f"{counts.get(d, {}).get('better', 0)} / {counts.get(d, {}).get('worse', 0)}"
                for d in directions) + " |")
        lines.append("")
    return "\n".join(lines)


def _range(values) -> str:
    values = sorted(round(v) for v in values if v is not None)
    return (f"{values[0]}" if values[0] == values[-1] else f"{values[0]}–{values[-1]}") \
        if values else "–"


def status_markdown() -> str:
    """The site's sentence on the push envelope, from the shipped sweeps."""
    data = _envelope()["scenarios"]
    per = lambda variant, key: [s[variant][key] for s in data.values() if variant in s]
    worse = sum(per("kryczka2015_sole", "worse_than_off"))
    variants = sorted({v for s in data.values() for v in s})
    return (f"The push envelope (one 0.1 s push, both scenarios, {len(variants)} variants, "
            f"{envelope_cells()} cells): toward the stance foot at phases 0.3–0.7 the "
            f"always-feasible `kryczka2015_sole` survives on average "
            f"{_range(per('kryczka2015_sole', 'mean_largest_stance_0.3_0.7'))} N against "
            f"{_range(per('off', 'mean_largest_stance_0.3_0.7'))} N with no regeneration and "
            f"{_range(per('kryczka2015', 'mean_largest_stance_0.3_0.7'))} N with the paper's "
            f"method, and falls in {'no cell' if worse == 0 else f'{worse} cells'}"
            " that no regeneration survives.\n")


HEADLINE_METHODS = (("off", "no regeneration"), ("kryczka2015", "the paper's"),
                    ("kryczka2015_sole", "always feasible"), ("position_only", "footsteps only"),
                    ("ihmc_icp", "IHMC capture point"),
                    ("dcm_timing_trigger", "DCM timing, on the trigger"))
REALISM_VARIANTS = {"off": "off", "kryczka2015": "on", "kryczka2015_sole": "sole"}


def headline_markdown() -> str:
    """The README's and the site's headline table: each method on the default robot, from the
    shipped drives, envelope and noise-on sweeps."""
    drives = json.loads((RESULTS / "drives.json").read_text())
    default = [r for r in drives["runs"] if (r["actuator"], r["springs"]) == DRIVES[0]]
    env = _envelope()["scenarios"]

    def paper(method: str) -> str:
        wanted = [r for r in default if r["experiment"] in ("push_stepping", "push_walking")
                  and r["method"] == method]
        if not wanted:
            return "–"
        return ", ".join("survives" if not r["fell"] else "falls"
                         for r in sorted(wanted, key=lambda r: r["experiment"]))

    def rate(method: str) -> str:
        variant = REALISM_VARIANTS.get(method)
        if variant is None:
            return "–"
        parts = []
        for scenario in ("push_stepping", "push_walking"):
            rows = [r for r in realism_table._rows(RESULTS / f"realism-{scenario}")
                    if r["variant"] == variant]
            ok, n = realism_table._rate(rows)
            parts.append(f"{ok}/{n}")
        return ", ".join(parts)

    lines = [("| method | the paper's pushes (IV-B, IV-C) | largest push toward the stance "
              "foot, phases 0.3–0.7, mean [N] (stepping, walking) | envelope cells worse / "
              "better than off | seeds surviving with sensor noise (IV-B, IV-C) |"),
             "|---|---|---|---|---|"]
    for method, label in HEADLINE_METHODS:
        figures = [env[s][method] for s in ("stepping", "walking") if method in env[s]]
        largest = ", ".join(f"{f['mean_largest_stance_0.3_0.7']:.0f}" for f in figures)
        cells = ("–" if method == "off" else
                 f"{sum(f['worse_than_off'] for f in figures)} / "
                 f"{sum(f['better_than_off'] for f in figures)}")
        lines.append(f"| `{method}` ({label}) | {paper(method)} | {largest} | {cells} | "
                     f"{rate(method)} |")
    return (f"On the default robot (COMAN's drive, the lower body's springs locked as in the "
            f"paper's experiments). The envelope: one 0.1 s push, toward the stance foot at phases "
            f"0.1–0.7, forward, backward and to the swing side at 0.3 and 0.6, {envelope_cells()} "
            f"cells; sensor noise: seeds 0–9.\n\n"
            + "\n".join(lines) + "\n")


def protocol_markdown() -> str:
    """Each built-in method's protocol, from its class (gaitregen.methods)."""
    from gaitregen.methods import BUILTIN, method_class
    from gaitregen.scenario import RegenerationConfig

    config = RegenerationConfig()
    asked = {"trigger": f"on the trigger ({config.com_error_threshold * 100:g} cm, at most "
                        f"every {config.min_period * 1e3:g} ms)",
             "continuous": "every reference period of a swing"}
    late = {"freeze": "no plan", "lengthen": "plan, the step kept or lengthened"}
    begun = {"planned": "at the plan's exchange",
             "measured": "at the exchange, once on the stance foot alone (measured forces)"}
    start = {"estimate": "the estimated COM state", "plan": "the running plan's"}
    lines = [("| method | asked | no plan before a touchdown | with < "
             f"{config.lower_bounds[0]:g} s of the step left | a step begins | new COM "
             "reference from |"), "|---|---|---|---|---|---|"]
    for name in BUILTIN:
        cls = method_class(name)
        own = cls.FREEZE_TIME
        freeze = max(config.freeze_time if own is None else float(own), config.latency)
        lines.append(f"| `{name}` | {asked[cls.RESOLVE]} | {freeze * 1e3:.0f} ms | "
                     f"{late[cls.LATE_REGENERATION]} | {begun[cls.TOUCHDOWN]} | "
                     f"{start[cls.START]} |")
    return "\n".join(lines) + "\n"


def _unpushed(path: Path = RESULTS / "unpushed.json") -> dict:
    data = json.loads(path.read_text()) if path.exists() else {"runs": []}
    return {(r["scenario"], r["variant"]): r for r in data["runs"]}, data.get("commit")


def method_markdown(method: str) -> str:
    """A method's page: its variants' envelope figures beside off's, and its runs with no push."""
    data = _envelope()
    unpushed, unpushed_commit = _unpushed()
    lines = [(f"Measured: the push envelope (`results/envelope-*`, commit "
             f"{', '.join(f'`{c[:10]}`' for c in data['commits'])}) and the same scenarios "
             f"with no push, seed 0 (`results/unpushed.json`, `benchmarks/unpushed.py`, commit "
             f"`{(unpushed_commit or 'unknown')[:10]}`):"), "",
             ("| scenario | variant | no push | fell / cells | mean largest, stance 0.3-0.7 [N] "
             "| worse than off | better than off |"), "|---|---|---|---|---|---|---|"]
    for scenario, per in data["scenarios"].items():
        variants = [v for v in envelope_table.VARIANTS
                    if v in per and (v == "off" or v == method or v.startswith(method + "_"))]
        for variant in variants:
            v = per[variant]
            mean = v["mean_largest_stance_0.3_0.7"]
            quiet = unpushed.get((f"push_{scenario}", variant))
            calm = ("–" if quiet is None else
                    f"falls at {quiet['fall_time']:.1f} s" if quiet["fell"] else "survives")
            if quiet is not None and quiet["regenerations"]:
                jump = quiet["largest_step_end_jump"]
                calm += (f" ({quiet['regenerations']} plans" +
                         (f"; a step's planned end moved up to {jump:.2f} s between two "
                          "consecutive plans)" if jump is not None else ")"))
            lines.append(f"| `push_{scenario}` | `{variant}` | {calm} | {v['fell']} / "
                         f"{v['cells']} | {'–' if mean is None else f'{mean:.0f}'} | "
                         f"{v['worse_than_off']} | {v['better_than_off']} |")
    return "\n".join(lines) + "\n"


def realism_markdown() -> str:
    names = sorted(p.parent.name for p in RESULTS.glob("*realism-*/results.parquet"))
    table = realism_table.robustness(RESULTS)
    parts = [realism_table.nominal_table(RESULTS), realism_table.robustness_table(table)]
    if any(RESULTS.glob("servo-realism-*")):
        parts.insert(1, "The nominal rates on the servo model with free springs (the model of "
                        "earlier results), for comparison:\n\n"
                        + realism_table.nominal_table(RESULTS, prefix="servo-realism-"))
    if any(RESULTS.glob("realism-*-diagnosis")):
        parts.append("Which sensor, or which path, the falls come from (regeneration on, "
                     "`kryczka2015`):\n\n" + realism_table.diagnosis_table(RESULTS))
    if any(RESULTS.glob("realism-quiet-*")):
        parts.append("The same model errors with the noise off, one run a cell: the fall time "
                     "[s], or – for none:\n\n" + realism_table.quiet_table(RESULTS))
    return (f"Made on commit {_sweep_provenance(names)} by `benchmarks/realism_sweep.sh` "
            f"(`results/realism-*`, `results/servo-realism-*`).\n\n" + "\n\n".join(parts) + "\n")


ESTIMATORS = ("kryczka2015", "kalman")
ESTIMATOR_EXPERIMENTS = (("com_feedback", "controller.feedback"),
                         ("push_stepping", "controller.regeneration"),
                         ("push_walking", "controller.regeneration"))


def _estimator_runs(path: Path = RESULTS / "estimators.json") -> tuple[dict, list[dict]]:
    data = json.loads(path.read_text())
    return data, data["runs"]


def _switch_on(run: dict, switch: str) -> bool:
    return f"{switch}=true" in run["overrides"]


def _rate(runs: list[dict]) -> str:
    return f"{sum(not r['fell'] for r in runs)}/{len(runs)}" if runs else "–"


def _survived_pairs(runs: list[dict]) -> list[dict]:
    """The runs of every estimator given with the same settings otherwise, where none fell:
    ``{estimator: run}`` each."""
    by, names = {}, {r["estimator"] for r in runs}
    for r in runs:
        settings = (r["experiment"], r["method"], r["seed"],
                    tuple(o for o in r["overrides"] if not o.startswith("estimator.")))
        by.setdefault(settings, {})[r["estimator"]] = r
    return [pair for pair in by.values() if all(e in pair and not pair[e]["fell"]
                                                and pair[e]["estimate_error"]["samples"]
                                                for e in names)]


def estimator_error_ratio(noise: bool = True) -> float:
    """The median of the paired runs' velocity rms, kalman over kryczka2015 (claims' check)."""
    _, runs = _estimator_runs()
    pairs = _survived_pairs([r for r in runs if r["part"] == ("noise" if noise else "clean")])
    return (statistics.median(p["kalman"]["estimate_error"]["velocity_rms"] for p in pairs)
            / statistics.median(p["kryczka2015"]["estimate_error"]["velocity_rms"] for p in pairs))


def estimators_markdown() -> str:
    """docs/estimators.md's tables, from results/estimators.json (benchmarks/estimators.py)."""
    data, runs = _estimator_runs()
    noise = [r for r in runs if r["part"] == "noise"]
    no_tilt = [r for r in runs if r["part"] == "no_tilt"]
    seeds = sorted({r["seed"] for r in noise})
    oracle = [r for r in runs if r["part"] == "oracle"]
    oracle_seeds = sorted({r["seed"] for r in oracle})
    lines = [(f"Made on {_provenance(data)} by `benchmarks/estimators.py` "
              f"(`results/estimators.json`)."), "",
             (f"**Survival with the sensor noise on**, seeds {seeds[0]}–{seeds[-1]} (the true COM "
              f"in place of an estimate: seeds {oracle_seeds[0]}–{oracle_seeds[-1]}, "
              "`benchmarks/oracle_estimator.py`):"), "",
             ("| experiment | method | `kryczka2015` | `kalman` | `kalman`, tilt correction "
              "`none` | true COM |"), "|---|---|---|---|---|---|"]
    for name, switch in ESTIMATOR_EXPERIMENTS:
        methods = ("kryczka2015", "kryczka2015_sole") if name != "com_feedback" else ("off",)
        for method in methods:
            cells = [_rate([r for r in noise if r["experiment"] == name and r["method"] == method
                            and r["estimator"] == e]) for e in ESTIMATORS]
            cells.append(_rate([r for r in no_tilt if r["experiment"] == name
                                and r["method"] == method]))
            cells.append(_rate([r for r in oracle if r["experiment"] == name
                                and r["method"] == method]))
            label = EXPERIMENT_LABELS[name]
            shown = "–" if method == "off" else f"`{method}`"
            lines.append(f"| {label} | {shown} | " + " | ".join(cells) + " |")
    drift = [r for r in runs if r["part"] == "oracle_drift_off"]
    if drift:
        lines += ["", (f"The true COM with the IMU's drift off as well (gyro bias, its walk and "
                       f"rate noise 0), `push_stepping`, `kryczka2015`: **{_rate(drift)}**.")]
    lines += ["", ("**The estimate's error against the true COM** (`summary.json`'s "
                   "`estimate_error`), on the runs both estimators survive (the same experiment, "
                   "method and seed: the same pushes on nearly the same trajectory); medians over "
                   "those runs of each run's rms and max:"), "",
              ("| sensor noise | estimator | velocity rms [m/s] | velocity max [m/s] | "
               "position rms [mm] | position max [mm] | runs |"), "|---|---|---|---|---|---|---|"]
    clean = [r for r in runs if r["part"] == "clean"]
    for label, part in (("on, seeds " + f"{seeds[0]}–{seeds[-1]}", noise), ("off, seed 0", clean)):
        pairs = _survived_pairs(part + ([dict(r, estimator="kalman, tilt correction `none`")
                                         for r in no_tilt] if part is noise else []))
        for e in ESTIMATORS + (("kalman, tilt correction `none`",) if part is noise else ()):
            mine = [pair[e]["estimate_error"] for pair in pairs]
            shown = f"`{e}`" if e in ESTIMATORS else "`kalman`, tilt correction `none`"
            lines.append(
                f"| {label} | {shown} | {statistics.median(x['velocity_rms'] for x in mine):.4f} | "
                f"{statistics.median(x['velocity_max'] for x in mine):.3f} | "
                f"{1e3 * statistics.median(x['position_rms'] for x in mine):.1f} | "
                f"{1e3 * statistics.median(x['position_max'] for x in mine):.1f} | {len(mine)} |")
    lines += ["", "**Sensor noise off**, seed 0:", "",
              "| experiment | switch | paper | `kryczka2015` | `kalman` |", "|---|---|---|---|---|"]
    for name, switch in ESTIMATOR_EXPERIMENTS:
        rows = [(True, "on", None), (False, "off", None)]
        if name != "com_feedback":
            rows.insert(1, (True, "on, `kryczka2015_sole`", "kryczka2015_sole"))
        for on, label, method in rows:
            cells = []
            for e in ESTIMATORS:
                match = [r for r in clean if r["experiment"] == name and r["estimator"] == e
                         and _switch_on(r, switch) == on
                         and (method is None or r["method"] == method)
                         and (method is not None or r["method"] != "kryczka2015_sole")]
                cells.append("survives" if match and not match[0]["fell"]
                             else f"falls at {match[0]['fall_time']:.1f} s" if match else "–")
            lines.append(f"| {EXPERIMENT_LABELS[name]} | {label} | {PAPER[(name, on)]} | "
                         + " | ".join(cells) + " |")
    margin = [r for r in runs if r["part"] == "margin"]
    if margin:
        forces = sorted({r["force"] for r in margin})
        lines += ["", (f"**The push's margin**, sensor noise off, `push_stepping` with every "
                       f"push's force from {forces[0]:g} to {forces[-1]:g} N (the scenario's: "
                       "80 N): the forces survived"), "",
                  "| method | `kryczka2015` | `kalman` |", "|---|---|---|"]
        for method in ("kryczka2015", "kryczka2015_sole"):
            cells = []
            for e in ESTIMATORS:
                kept = [f"{r['force']:g}" for r in sorted(margin, key=lambda r: r["force"])
                        if r["method"] == method and r["estimator"] == e and not r["fell"]]
                cells.append(", ".join(kept) + " N" if kept else "none")
            lines.append(f"| `{method}` | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


TIMING_TARGETS = {   # the figures the project holds itself to, as ratios to the physics
    "closed": "≤ 1.4×", "cell": "≤ 1.15×", "regeneration": "≤ 40", "regeneration_p99": "≤ 100",
    "plan": "≤ 20 steps"}


def timing_markdown(path: Path = RESULTS / "bench.json") -> str:
    """The Performance page's timing table, from ``gaitregen bench --json`` (results/bench.json)."""
    b = json.loads(path.read_text(encoding="utf-8"))
    m, step = b["machine"], b["physics"]["step_ms"]
    c, r, o, w = b["closed_loop"], b["regeneration"], b["regeneration_sole"], b["sweep"]
    f, u = b["solver"], b.get("startup")
    commit = (m.get("commit") or "?")[:7]
    rows = [
        ("physics step (`mj_step` inside `push_stepping`'s loop)", f"{step * 1e3:.1f} µs", "1",
         ""),
        (f"closed loop `{c['scenario']}`, {c['sim_time']:g} s, full trace",
         f"{c['realtime_factor']:.1f}× real time", f"{c['overhead_ratio']:.2f}×",
         TIMING_TARGETS["closed"]),
        ("the same run summary-only (no trace)",
         f"{c['summary_only_realtime_factor']:.1f}× real time",
         f"{c['summary_only_overhead_ratio']:.2f}×", ""),
        (f"sweep cell in a worker (`{w['scenario']}`, {w['sim_time']:g} s, summary-only)",
         f"{w['cell_wall_in_worker_1_job']:.3f} s", f"{w['cell_physics_ratio']:.2f}×",
         TIMING_TARGETS["cell"]),
        ("sweep, 2 jobs against 1", f"{w['scaling_2_jobs']:.2f}×", "", ""),
        (f"regeneration `{r['method']}`, median / p99",
         f"{r['median_ms']:.2f} / {r['p99_ms']:.2f} ms",
         f"{r['median_steps']:.0f} / {r['p99_steps']:.0f} steps",
         f"{TIMING_TARGETS['regeneration']} / {TIMING_TARGETS['regeneration_p99']}"),
        (f"`{o['method']}`'s plan, median / p99",
         f"{o['plan_median_ms']:.2f} / {o['plan_p99_ms']:.2f} ms",
         f"{o['plan_median_steps']:.0f} / {o['plan_p99_steps']:.0f} steps",
         TIMING_TARGETS["plan"]),
        (f"regeneration `{o['method']}`, median", f"{o['median_ms']:.2f} ms",
         f"{o['median_steps']:.0f} steps", ""),
        ("fast solver (the paper's problem), median", f"{f['fast']['median_ms'] * 1e3:.0f} µs",
         f"{f['fast']['median_steps']:.1f} steps", ""),
        ("IPOPT on the same states, median", f"{f['reference']['median_ms']:.2f} ms",
         f"{f['reference']['median_ms'] / step:.0f} steps", ""),
    ]
    a, n, e = b.get("actuators"), b.get("noise"), b.get("estimator")
    if a:
        rows.append(("motor model against the servo model, closed loop",
                     f"{a['ratio']:.2f}× the servo's real-time factor",
                     (f"{a['overhead_ratio_motor']:.2f}× / "
                      f"{a['overhead_ratio_servo']:.2f}× (motor / servo)"), ""))
    if n:
        rows.append(("`sensors.noise = true`, cost",
                     f"{100 * n['cost']:.1f} % (CPU {100 * n['cpu_cost']:.1f} %)", "", ""))
    if e:
        rows.append(("`estimator.method = \"kalman\"`, cost",
                     f"{100 * e['cost']:.1f} % (CPU {100 * e['cpu_cost']:.1f} %)", "", ""))
    if u:
        rows.append(("start-up, command to the first tick (`com_feedback`)",
                     f"{u['median_s']:.2f} s (imports alone {u['floor_s']:.2f} s)", "", ""))
    lines = [(f"`gaitregen bench` on {m['cpus']} × {m['cpu']}, {m['date']}, commit {commit} "
              f"(`results/bench.json`). Ratios are to the physics of the same run (the time its "
              f"ticks spent in `mj_step`), or in physics steps of {step * 1e3:.1f} µs, so they "
              "compare across machines."), "",
             "| figure | measured | ratio to the physics | target |", "|---|---|---|---|"]
    lines += [f"| {a} | {b_} | {c_} | {d} |" for a, b_, c_, d in rows]
    speed = RESULTS / "envelope-speed.json"
    if speed.exists():
        e = json.loads(speed.read_text(encoding="utf-8"))
        before, after = e["runs"]["before"], e["runs"]["after"]
        lines += ["", f"A {after['cells']}-cell slice of the push envelope "
                  f"(`benchmarks/envelope_speed.py`, {e['jobs']} jobs, every variant): "
                  f"{before['wall_s']:.0f} s at commit {before['commit'][:7]}, "
                  f"{after['wall_s']:.0f} s at {after['commit'][:7]} ({e['speedup']:.2f}×), "
                  + ("every results row the same but the wall times."
                     if e["same_rows"] else
                     f"{len(e['differing_cells'])} cells' rows differ"
                     + _differing_variants(e["differing_cells"]) + "."
                     + (f" {e['note']}" if e.get("note") else ""))]
    return "\n".join(lines) + "\n"


def _differing_variants(cells) -> str:
    """" (all of them `name`'s)" or " (`a`, `b`)": the variants of envelope_speed.py's
    differing cells ("sweep/cell (variant)"), "" if they name none."""
    names = sorted({c.rsplit(" (", 1)[1].rstrip(")") for c in cells if c.endswith(")")})
    if not names:
        return ""
    if len(names) == 1:
        return f" (all of them `{names[0]}`'s)"
    return " (" + ", ".join(f"`{n}`" for n in names) + ")"


DIRECTIONS = ("stance", "swing", "forward", "backward")
DIRECTION_GOALS = {"forward": 0.7, "backward": 0.5, "swing": 0.35, "stance": 0.3}   # [m/s]
DIRECTION_VARIANTS = ("off", "kryczka2015", "kryczka2015_sole", "kryczka2015_sole_step",
                      "kryczka2015_sole_noblend", "off_kalman", "kryczka2015_sole_step_kalman")
DIRECTION_JUDGED = {"kryczka2015_sole": "`kryczka2015_sole`",
                    "kryczka2015_sole_step": "with sagittal stepping (`sagittal_deviation = \"step\"`)",
                    "kryczka2015_sole_noblend": "with a new plan allowed while the last one "
                                                "blends in (`wait_for_blend = false`)",
                    "kryczka2015_sole_step_kalman": "with sagittal stepping on the Kalman "
                                                    "estimator (`estimator.method = \"kalman\"`)"}
DIRECTION_BASELINE = {"kryczka2015_sole_step_kalman": "off_kalman"}
"""The variant a judged one is held to where it is not ``off`` (the same estimator)."""


def _largest_survived(rows: list[dict]) -> str:
    """The largest COM velocity change [m/s] survived (its force [N]), ``*`` if a smaller push
    fell, ``—`` if none was survived."""
    survived = [r for r in rows if not r["fell"]]
    if not survived:
        return "—"
    best = max(survived, key=lambda r: r["delta_v"])
    fell_below = any(r["fell"] and r["delta_v"] < best["delta_v"] for r in rows)
    return f"{best['delta_v']:.2f} ({best['push.0.force']:.0f} N){'*' if fell_below else ''}"


def directions_markdown() -> str:
    """The Results page's table of pushes from every direction while walking
    (benchmarks/directions.sh, results/directions/)."""
    import pyarrow.parquet as pq

    path = RESULTS / "directions"
    rows = pq.read_table(path / "results.parquet").to_pylist()
    variants = [v for v in DIRECTION_VARIANTS if any(r["variant"] == v for r in rows)]
    lines = ["| direction | phase | goal [m/s] | " + " | ".join(f"`{v}`" for v in variants)
             + " |", "|---|---|---|" + "---|" * len(variants)]
    phases = sorted({r["push.0.phase"] for r in rows})
    met = {}
    for direction in DIRECTIONS:
        for phase in phases:
            cells = []
            for variant in variants:
                sel = [r for r in rows if r["push.0.direction"] == direction
                       and r["push.0.phase"] == phase and r["variant"] == variant]
                cells.append(_largest_survived(sel))
                ok = [r["delta_v"] for r in sel if not r["fell"]]
                met.setdefault((variant, direction), []).append(
                    bool(ok) and max(ok) >= DIRECTION_GOALS[direction] - 1e-9)
            lines.append(f"| {direction} | {phase:.1f} | {DIRECTION_GOALS[direction]:.2f} | "
                         + " | ".join(cells) + " |")
    names = {"stance": "toward the stance foot", "swing": "toward the swing side"}
    fell = {(r["variant"], r["push.0.direction"], r["push.0.phase"], r["push.0.force"]):
            r["fell"] for r in rows}
    sentences = []
    for variant, label in DIRECTION_JUDGED.items():
        if variant not in variants:
            continue
        baseline = DIRECTION_BASELINE.get(variant, "off")
        reached = [f"{names.get(d, d)} at phase{'s' if sum(met[variant, d]) > 1 else ''} "
                   + ", ".join(f"{ph:.1f}" for ph, ok in zip(phases, met[variant, d]) if ok)
                   for d in DIRECTIONS if any(met[variant, d])]
        worse = sum(1 for r in rows if r["variant"] == variant and r["fell"]
                    and not fell[(baseline, r["push.0.direction"], r["push.0.phase"],
                                  r["push.0.force"])])
        sentences.append(f"{label} reaches the goal " + ("; ".join(reached) if reached else
                                                         "nowhere")
                         + f", and falls in {worse or 'no'} cell{'' if worse == 1 else 's'} "
                         f"that `{baseline}` survives")
    return (f"Made on commit {_sweep_provenance(['directions'])} by `benchmarks/directions.sh` "
            f"(`results/directions/`, {len(rows):,} cells). Each entry: the largest COM velocity "
            "change survived [m/s] and its force [N] (the impulse is a tenth of it, in N·s); "
            "`*`: a smaller push fell; `—`: none of 0.10–0.80 m/s was survived. "
            + "; ".join(sentences) + ".\n\n" + "\n".join(lines) + "\n")


def _json_commits(data: dict) -> list[str]:
    """The commits a results JSON file names, wherever its maker put them."""
    found = [data.get("commit"), (data.get("machine") or {}).get("commit"), *data.get("commits", [])]
    runs = data.get("runs")
    if isinstance(runs, dict):   # envelope-speed.json: the two commits it compares
        found += [run.get("commit") for run in runs.values() if isinstance(run, dict)]
    return [c for c in dict.fromkeys(found) if c]


def data_markdown() -> str:
    """Every file under results/, what made it and the commits it was made on."""
    from gaitregen.sweep.results import read_results

    lines = ["| file | what | made by | commit |", "|---|---|---|---|"]
    for path in sorted(RESULTS.glob("*.json")):
        data = json.loads(path.read_text())
        commits = ", ".join(f"`{c[:10]}`" for c in _json_commits(data)) or "–"
        what = data.get("what", "`gaitregen bench --json`" if path.name == "bench.json" else "")
        made_by = data.get("made_by", "`gaitregen bench --json`" if path.name == "bench.json"
                           else "")
        made_by = made_by if made_by.startswith("`") else f"`{made_by}`"
        lines.append(f"| [{path.name}](data/{path.name}) | {what} | {made_by} | {commits} |")
    for path in sorted(RESULTS.glob("*/results.parquet")):
        _, meta = read_results(path.parent)
        commits = _sweep_provenance([path.parent.name])
        sets = ", ".join(f"`{s}`" for s in (meta or {}).get("sets", []))
        what = f"a sweep of `{(meta or {}).get('scenario', '?')}`" + (f" ({sets})" if sets else "")
        made_by = ("`benchmarks/envelope.sh`" if path.parent.name.startswith("envelope-")
                   else "`benchmarks/directions.sh`" if path.parent.name == "directions"
                   else "`benchmarks/realism_sweep.sh`")
        name = f"{path.parent.name}/results.parquet"
        lines.append(f"| [{name}](data/{name}) | {what} | {made_by} | {commits} |")
    return ("Each sweep's `results.parquet` carries its scenario, its settings, the grid and the "
            "variants in its metadata (`gaitregen.sweep.results.read_results`).\n\n"
            + "\n".join(lines) + "\n")


SECTIONS = {   # name: (the page holding it, what makes it)
    "drives": (README, drives_markdown),
    "envelope": (README, envelope_markdown),
    "realism": (README, realism_markdown),
    "directions": (README, directions_markdown),
    "data": (README, data_markdown),
    "status": (ROOT / "docs" / "index.md", status_markdown),
    "headline": (TOP_README, headline_markdown),
    "headline_site": (ROOT / "docs" / "index.md", headline_markdown),
    "timing": (ROOT / "docs" / "performance.md", timing_markdown),
    "protocol": (METHODS / "README.md", protocol_markdown),
    "dcm_timing": (METHODS / "dcm_timing.md", lambda: method_markdown("dcm_timing")),
    "ihmc_icp": (METHODS / "ihmc_icp.md", lambda: method_markdown("ihmc_icp")),
    "estimators": (ROOT / "docs" / "estimators.md", estimators_markdown),
}
PAGES = sorted({page for page, _ in SECTIONS.values()})


def _pattern(name: str) -> re.Pattern:
    return re.compile(rf"(<!-- results:{name} -->\n)(.*?)(<!-- /results:{name} -->)", re.DOTALL)


def rendered(text: str, page: Path = README) -> str:
    """``text`` (of ``page``) with every results section it holds rewritten from the data."""
    for name, (where, make) in SECTIONS.items():
        if where != page:
            continue
        pattern = _pattern(name)
        if pattern.search(text):
            body = make()
            text = pattern.sub(lambda m, body=body: m.group(1) + body + m.group(3), text)
    return text


def figures() -> list[Path]:
    """The envelope figures beside their data, and the robustness figure."""
    from gaitregen.sweep.envelope import write_envelope

    paths = []
    for results in sorted(RESULTS.glob("envelope-*/results.parquet")):
        paths += write_envelope(results.parent)
    if any(RESULTS.glob("realism-*-mass")):
        path = RESULTS / "robustness.png"
        realism_table.figure(realism_table.robustness(RESULTS), path)
        paths.append(path)
    return paths


def main() -> int:
    args = sys.argv[1:]
    stale = False
    for page in PAGES:
        text = page.read_text(encoding="utf-8")
        new = rendered(text, page)
        if new == text:
            continue
        if "--check" in args:
            print(f"{page}: a results section is out of date; run: python "
                  "benchmarks/results_pages.py", file=sys.stderr)
            stale = True
        else:
            page.write_text(new, encoding="utf-8")
            print(f"{page}: results sections rewritten")
    if "--check" in args:
        return 1 if stale else 0
    if "--figures" in args:
        for path in figures():
            print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
