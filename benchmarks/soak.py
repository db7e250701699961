"""Soak: stepping in place for one simulated hour, COM feedback and regeneration on.

The scenario is experiments/com_feedback.toml (paper IV-A) with ``duration`` set, regeneration on
and ``regeneration.sagittal = false`` (as push_stepping, paper IV-B); ``--push-every N`` adds
push_stepping's push (80 N for 0.1 s toward the stance foot at phase 0.1) every N steps.
Reports falls, the COM error per 5-minute window of simulated time (its drift), the foot drift
(measured ankle vs the pattern's, per window; touchdown positions), memory (resident set size
and, with ``--tracemalloc``, Python heap, sampled every simulated minute), the faults, and wall
time. A benchmark, not a test: it takes minutes.

    .venv/bin/python benchmarks/soak.py [--duration 3600] [--push-every N] [--json out.json]
                                        [--keep DIR] [--tracemalloc]
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import resource
import sys
import tempfile
import time
import tracemalloc
from collections import Counter
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
WINDOW = 300.0          # [s] simulated: COM error and foot drift are reported per 5 minutes
MEMORY_PERIOD = 60.0    # [s] simulated between memory samples
NOMINAL_HALF_WIDTH = 0.0725   # [m] half of com_feedback's 0.145 m step width (paper IV-A)
PUSH = ("phase = 0.1\nforce = 80.0\nduration = 0.1\ndirection = \"stance\"\n")  # push_stepping's


def _rss_mb() -> float:
    """Current resident set size [MB] (Linux /proc; the peak from getrusage elsewhere)."""
    with open("/proc/self/statm") as statm:
        return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _scenario(duration: float, push_every: int, directory: Path):
    from gaitregen.scenario import load_scenario, max_step_index

    text = (ROOT / "experiments" / "com_feedback.toml").read_text()
    path = directory / "soak.toml"
    path.write_text(text)
    overrides = [f"duration={duration}", "controller.regeneration=true",
                 "regeneration.sagittal=false"]
    scenario = load_scenario(path, overrides)
    if push_every:
        last = max_step_index(scenario)
        for step in range(push_every, last + 1, push_every):
            text += f"\n[[push]]\nstep = {step}\n{PUSH}"
        path.write_text(text)
        scenario = load_scenario(path, overrides)
    return scenario


class _Monitor:
    """state_hook of run_experiment: per-window maxima and memory samples."""

    def __init__(self, use_tracemalloc: bool):
        from gaitregen.model import SIDES

        self.sides = SIDES
        self.windows: dict[int, dict[str, float]] = {}
        self.memory: list[dict[str, float]] = []
        self.next_sample = 0.0
        self.tracemalloc = use_tracemalloc
        self.first_tick_wall = None

    def __call__(self, state, loop) -> None:
        if self.first_tick_wall is None:
            self.first_tick_wall = time.perf_counter()
        t = state.time
        d = loop.d
        ref, est = state.reference, state.estimate
        robot = loop.robot
        com_true = d.subtree_com[robot.pelvis_body_id]
        w = self.windows.setdefault(int(t // WINDOW), {
            "com_error": 0.0, "true_com_error": 0.0, "foot_error": 0.0})
        w["com_error"] = max(w["com_error"], math.hypot(
            est.position_in_world[0] - ref.com_in_world[0],
            est.position_in_world[1] - ref.com_in_world[1]))
        w["true_com_error"] = max(w["true_com_error"], math.hypot(
            com_true[0] - ref.com_in_world[0], com_true[1] - ref.com_in_world[1]))
        for side, reference in zip(self.sides, (ref.l_ankle_in_world, ref.r_ankle_in_world)):
            ankle = d.xpos[robot.foot_body_id[side]]
            w["foot_error"] = max(w["foot_error"], math.hypot(ankle[0] - reference[0],
                                                              ankle[1] - reference[1]))
        if t >= self.next_sample - 1e-9:
            sample = {"time": round(t, 3), "wall": time.perf_counter(), "rss_mb": _rss_mb()}
            if self.tracemalloc:
                sample["python_heap_mb"] = tracemalloc.get_traced_memory()[0] / 2**20
            self.memory.append(sample)
            self.next_sample += MEMORY_PERIOD


def _slope_per_hour(times, values) -> float:
    if len(times) < 2:
        return 0.0
    return float(np.polyfit(np.asarray(times) / 3600.0, np.asarray(values), 1)[0])


def soak(duration: float, push_every: int, keep: Path | None, use_tracemalloc: bool) -> dict:
    from gaitregen.experiment import run_experiment

    logging.disable(logging.WARNING)   # every failed regeneration logs a warning
    if use_tracemalloc:
        tracemalloc.start()
    monitor = _Monitor(use_tracemalloc)
    with tempfile.TemporaryDirectory() as scratch:
        scratch = Path(scratch)
        scenario = _scenario(duration, push_every, scratch)
        out = keep if keep is not None else scratch / "run"
        wall_start = time.perf_counter()
        summary = run_experiment(scenario, out, state_hook=monitor)
        wall = time.perf_counter() - wall_start
        trace_mb = (out / "trace.mcap").stat().st_size / 2**20
    setup = (monitor.first_tick_wall or wall_start) - wall_start
    steps = summary["steps"]
    touchdowns = {}
    for s in steps:
        window = touchdowns.setdefault(int(s["start"] // WINDOW), {"x": 0.0, "y": 0.0})
        window["x"] = max(window["x"], abs(s["position"][0]))
        window["y"] = max(window["y"], abs(abs(s["position"][1]) - NOMINAL_HALF_WIDTH))
    windows = []
    for index in sorted(monitor.windows):
        w = monitor.windows[index]
        t = touchdowns.get(index, {"x": math.nan, "y": math.nan})
        windows.append({"start": index * WINDOW, **{k: round(v, 5) for k, v in w.items()},
                        "touchdown_x": round(t["x"], 5), "touchdown_y_off_nominal": round(t["y"], 5)})
    memory = monitor.memory
    regenerations = summary["regenerations"]
    total_ms = np.array([r["total_time_ms"] for r in regenerations]) if regenerations else None
    report = {
        "duration": duration, "push_every": push_every, "pushes": len(summary["pushes"]),
        "sim_time": summary["sim_time"], "fell": summary["fell"],
        "fall_time": summary["fall_time"], "fall_reason": summary["fall_reason"],
        "steps": len(steps), "planned_steps": summary["planned_steps"],
        "wall_time_s": round(wall, 1), "setup_s": round(setup, 1),
        "realtime_factor": round(summary["sim_time"] / max(wall - setup, 1e-9), 2),
        "trace_mb": round(trace_mb, 1),
        "regenerations": len(regenerations),
        "regenerations_ok": sum(r["status"].startswith("ok") for r in regenerations),
        "regeneration_ms": None if total_ms is None else {
            "median": round(float(np.median(total_ms)), 2),
            "p99": round(float(np.percentile(total_ms, 99)), 2),
            "max": round(float(total_ms.max()), 2)},
        "faults": dict(Counter(f["kind"] for f in summary["faults"])),
        "wall_clock_faults": len(summary["wall_clock_faults"]),
        "max_com_error": summary["max_com_error"],
        "windows": windows,
        "memory": [{k: (round(v, 1) if k != "time" else v) for k, v in m.items() if k != "wall"}
                   for m in memory],
        "rss_last_mb": round(memory[-1]["rss_mb"], 1) if memory else None,
        "rss_growth_mb_per_sim_hour": round(_slope_per_hour(
            [m["time"] for m in memory[1:]], [m["rss_mb"] for m in memory[1:]]), 1),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    }
    if use_tracemalloc and memory:
        report["python_heap_growth_mb_per_sim_hour"] = round(_slope_per_hour(
            [m["time"] for m in memory[1:]], [m["python_heap_mb"] for m in memory[1:]]), 1)
    return report


def _print(report: dict) -> None:
    out = sys.stdout
    fell = (f"FELL at {report['fall_time']} s ({report['fall_reason']})" if report["fell"]
            else "no fall")
    print(f"soak: {report['sim_time']:g} of {report['duration']:g} s simulated, "
          f"push every {report['push_every'] or '-'} steps ({report['pushes']} pushes): {fell}",
          file=out)
    print(f"  steps {report['steps']} of {report['planned_steps']} planned; wall "
          f"{report['wall_time_s']} s (set-up incl. pattern {report['setup_s']} s), "
          f"{report['realtime_factor']}x real time; trace {report['trace_mb']} MB", file=out)
    print(f"  regenerations {report['regenerations']} ({report['regenerations_ok']} ok), "
          f"whole regeneration [ms] {report['regeneration_ms']}; faults {report['faults']}; "
          f"solver_slow {report['wall_clock_faults']}", file=out)
    print("  window [s] | max COM error est / true [m] | max ankle vs pattern [m] | "
          "touchdown |x|, ||y|-0.0725| [m]", file=out)
    for w in report["windows"]:
        print(f"  {w['start']:7.0f}    | {w['com_error']:.4f} / {w['true_com_error']:.4f}"
              f"              | {w['foot_error']:.4f}                   | "
              f"{w['touchdown_x']:.4f}, {w['touchdown_y_off_nominal']:.4f}", file=out)
    memory = report["memory"]
    if memory:
        after_setup = (f", {memory[1]['rss_mb']} MB at {memory[1]['time']:g} s"
                       if len(memory) > 1 else "")
        print(f"  RSS {memory[0]['rss_mb']} MB at 0 s (set-up garbage not yet freed)"
              f"{after_setup} -> {report['rss_last_mb']} MB at {memory[-1]['time']:g} s: "
              f"{report['rss_growth_mb_per_sim_hour']} MB per simulated hour (fit from the "
              f"second sample on); peak {report['peak_rss_mb']} MB", file=out)
    if "python_heap_growth_mb_per_sim_hour" in report:
        print(f"  Python heap growth {report['python_heap_growth_mb_per_sim_hour']} MB per "
              "simulated hour (tracemalloc)", file=out)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=3600.0, help="simulated [s]")
    parser.add_argument("--push-every", type=int, default=0, metavar="N",
                        help="push toward the stance foot every N steps (0: none)")
    parser.add_argument("--json", type=Path, help="also write the report as JSON")
    parser.add_argument("--keep", type=Path, help="write the run (trace, summary) here")
    parser.add_argument("--tracemalloc", action="store_true",
                        help="also sample the Python heap (slows the run ~2x)")
    args = parser.parse_args(argv)
    report = soak(args.duration, args.push_every, args.keep, args.tracemalloc)
    _print(report)
    if args.json:
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
