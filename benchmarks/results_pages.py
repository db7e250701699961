"""experiments/README.md's result sections, generated from the results that ship as data.

The data live under ``results/`` with the commit and settings that made them:

* ``results/drives.json``: the paper's three experiments on the four robot drives, seed 0
  (``benchmarks/drives.py``);
* ``results/envelope-*/results.parquet``: the push envelope of every method
  (``benchmarks/envelope.sh`` with ``--out`` under ``results``), with its ``envelope.png`` and
  ``envelope.md`` (``gaitregen sweep --envelope-only``);
* ``results/realism-*/results.parquet``: survival rates with the sensor noise on, seeds 0-9, and
  one model-error axis at a time (``benchmarks/realism_sweep.sh``), with ``results/robustness.png``.

Each section of the README between ``<!-- results:NAME -->`` and ``<!-- /results:NAME -->`` is
rewritten from them; ``--check`` only compares (exit 1 if a section is out of date: the suite's
tests/test_results_pages.py runs it). When the code changes a result, re-run the script that makes
its data, then this.

    python benchmarks/results_pages.py [--check] [--figures]
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))

import envelope_table  # the benchmarks' own modules, beside this file
import realism_table

RESULTS = ROOT / "results"
README = ROOT / "experiments" / "README.md"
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


def envelope_markdown() -> str:
    names = sorted(p.parent.name for p in RESULTS.glob("envelope-*/results.parquet"))
    return (f"Made on commit {_sweep_provenance(names)} by `benchmarks/envelope.sh` "
            f"({len(names)} sweeps, `results/envelope-*/`).\n\n" + envelope_table.markdown(RESULTS))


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


SECTIONS = {"drives": drives_markdown, "envelope": envelope_markdown,
            "realism": realism_markdown}


def _pattern(name: str) -> re.Pattern:
    return re.compile(rf"(<!-- results:{name} -->\n)(.*?)(<!-- /results:{name} -->)", re.DOTALL)


def rendered(text: str) -> str:
    """``text`` with every results section it holds rewritten from the data."""
    for name, make in SECTIONS.items():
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
    text = README.read_text(encoding="utf-8")
    new = rendered(text)
    if "--check" in args:
        if new != text:
            print(f"{README}: a results section is out of date; run: python "
                  "benchmarks/results_pages.py", file=sys.stderr)
            return 1
        return 0
    if new != text:
        README.write_text(new, encoding="utf-8")
        print(f"{README}: results sections rewritten")
    if "--figures" in args:
        for path in figures():
            print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
