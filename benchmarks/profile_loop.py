"""Per-tick cost of the 1 kHz closed loop: where the wall time of a run goes.

Runs the first ``--seconds`` of simulated time (default 5) of a scenario (default
``experiments/com_feedback.toml``) through the real ``gaitregen.experiment.run_experiment``, into a
temporary directory, four times:

1. plain: the closed-loop wall time per tick, no instrumentation (the default loop: the
   compiled ticks of gaitregen.compiled where a C compiler is present);
2. cProfile: the top functions by own time (``tottime``), same loop;
3. timed, on the Python loop (GAITREGEN_LOOP=python, the reference the compiled ticks follow): every component wrapped in a perf_counter timer (mj_step, estimator, feedback, IK,
   pattern sample, ZMP measurement, swing-leg correction, step detection, fall check, sensor
   guard, regeneration, trace writing), giving µs/tick for each; the wrapper's own cost, measured
   on a no-op, is subtracted;
4. bare physics: the controls (and applied forces) of run 3 replayed into ``mj_step`` alone,
   from the state at the start of its window, so the physics does exactly the same work for the
   same simulated time (reported: whether the replay ends in the same state).

The timers are put in by ``unittest.mock.patch`` on names the two modules look up at run time
(``experiment.ClosedLoop``, ``StepDetector``, ``FallDetector``, ``Regenerator``,
``SensorGuard`` when present, ``_StateRecorder.write``; ``simulation.legs_ik_flat_feet``,
``simulation.mujoco.mj_step``), on the float-path methods the tick calls (``ClosedLoop._zmp``,
``_leg_commands``, ``_correct_swing_leg``, ``estimator.update_floats``,
``feedback.update_floats``) and on the loop's ``pattern``; renaming one of these breaks the
timed run, loudly. Regeneration (``Regenerator.regenerate``, 25 Hz at most, the optimizer and a
new pattern) is reported apart from the per-tick glue.

Only the tick loop is measured: timing starts at the first progress callback (after the pattern
generation and the settle) and the run is stopped from the progress callback once ``--seconds``
of simulated time have passed (so the pattern is the one of the full scenario). Each figure is
from one run; this shared 2-core machine drifts by about +-30 % between runs
and much more when other jobs run, so compare figures from the same invocation, or repeat.

    .venv/bin/python benchmarks/profile_loop.py [--seconds 5] [--scenario FILE] [--json]
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import pstats
import sys
import tempfile
import time
from contextlib import ExitStack
from pathlib import Path
from unittest import mock

import mujoco
import numpy as np

from gaitregen import experiment, simulation
from gaitregen.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_SCENARIO = ROOT / "experiments" / "com_feedback.toml"
PROGRESS_INTERVAL = experiment.PROGRESS_INTERVAL   # [s] simulated time between progress callbacks


class _Stop(Exception):
    """Raised from the progress callback to end a run after the measured window."""


class _Window:
    """Progress callback: marks the start of the tick loop, stops the run after ``seconds``."""

    def __init__(self, seconds: float, on_start=None, on_stop=None):
        self.seconds = seconds
        self.on_start, self.on_stop = on_start, on_stop
        self.start_wall = self.stop_wall = None
        self.start_sim = self.stop_sim = None

    def __call__(self, sim_time: float, total: float) -> None:
        if self.start_wall is None:
            if self.on_start is not None:
                self.on_start()
            self.start_sim, self.start_wall = sim_time, time.perf_counter()
        elif sim_time >= self.start_sim + self.seconds - 1e-9:
            self.stop_wall, self.stop_sim = time.perf_counter(), sim_time
            if self.on_stop is not None:
                self.on_stop()
            raise _Stop

    @property
    def wall(self) -> float:
        return self.stop_wall - self.start_wall

    @property
    def sim(self) -> float:
        return self.stop_sim - self.start_sim


def _run(scenario, window: _Window) -> None:
    with tempfile.TemporaryDirectory(prefix="profile_loop_") as out:
        try:
            experiment.run_experiment(scenario, Path(out), progress=window)
        except _Stop:
            pass
    if window.stop_wall is None:
        raise SystemExit(f"the run ended before {window.seconds} s of simulated time: "
                         "lower --seconds or check the scenario (did the robot fall?)")


# ---- run 1: plain ------------------------------------------------------------------------------
def plain_run(scenario, seconds: float) -> dict:
    window = _Window(seconds)
    _run(scenario, window)
    return {"wall": window.wall, "sim": window.sim}


# ---- run 2: cProfile ---------------------------------------------------------------------------
def profiled_run(scenario, seconds: float, top: int) -> str:
    profiler = cProfile.Profile()
    window = _Window(seconds, on_start=profiler.enable, on_stop=profiler.disable)
    _run(scenario, window)
    text = io.StringIO()
    stats = pstats.Stats(profiler, stream=text)
    stats.sort_stats("tottime").print_stats(top)
    return text.getvalue()


# ---- run 3: timed components -------------------------------------------------------------------
class _Timers:
    def __init__(self):
        self.seconds: dict[str, float] = {}
        self.calls: dict[str, int] = {}
        self.recording = False

    def wrap(self, name: str, function):
        self.seconds.setdefault(name, 0.0)
        self.calls.setdefault(name, 0)
        clock = time.perf_counter

        def timed(*args, **kwargs):
            if not self.recording:
                return function(*args, **kwargs)
            start = clock()
            try:
                return function(*args, **kwargs)
            finally:
                self.seconds[name] += clock() - start
                self.calls[name] += 1

        return timed

    def reset(self):
        for name in self.seconds:
            self.seconds[name] = 0.0
            self.calls[name] = 0
        self.recording = True


class _PatternProxy:
    """The closed loop's pattern with a timed ``sample`` (GaitPattern is frozen)."""

    def __init__(self, pattern, sample):
        self._pattern = pattern
        self.sample = sample

    def __getattr__(self, name):
        return getattr(self._pattern, name)


class _MujocoProxy:
    """The mujoco module as seen by simulation.py, with a timed mj_step."""

    def __init__(self, mj_step):
        self.mj_step = mj_step

    def __getattr__(self, name):
        return getattr(mujoco, name)


def _wrapper_overhead(calls: int = 100_000) -> float:
    """Seconds a timed() wrapper adds to a call, inside its own measurement (no-op function)."""
    probe = _Timers()
    noop = probe.wrap("noop", lambda: None)
    probe.reset()
    for _ in range(calls):
        noop()
    return probe.seconds["noop"] / calls


def timed_run(scenario, seconds: float) -> dict:
    """Run 3 on the Python loop (GAITREGEN_LOOP=python): its components are Python functions
    that can be wrapped; the compiled ticks (runs 1 and 2) run the same formulas in C."""
    previous = os.environ.get("GAITREGEN_LOOP")
    os.environ["GAITREGEN_LOOP"] = "python"
    try:
        return _timed_run(scenario, seconds)
    finally:
        if previous is None:
            del os.environ["GAITREGEN_LOOP"]
        else:
            os.environ["GAITREGEN_LOOP"] = previous


def _timed_run(scenario, seconds: float) -> dict:
    timers = _Timers()
    loops: list = []
    record = {"start": None, "controls": [], "forces": []}

    base_loop = experiment.ClosedLoop

    def snapshot(loop):
        """The state before the first timed tick, where the bare-physics replay starts."""
        if record["start"] is None:
            record["start"] = mujoco.MjData(loop.m)
            mujoco.mj_copyData(record["start"], loop.m, loop.d)

    def keep_inputs(loop):
        """What the tick sent to the physics, for the replay."""
        record["controls"].append(loop.d.ctrl.copy())
        record["forces"].append(loop.d.xfrc_applied.copy())

    class TimedLoop(base_loop):
        _zmp = timers.wrap("measured ZMP", base_loop._zmp)
        _leg_commands = timers.wrap("leg commands (IK + ctrl)", base_loop._leg_commands)
        _correct_swing_leg = timers.wrap("swing-leg correction", base_loop._correct_swing_leg)
        _timed_tick = timers.wrap("ClosedLoop.tick (total)", base_loop.tick)
        _snapshot = timers.wrap("(profiler bookkeeping)", snapshot)
        _keep_inputs = timers.wrap("(profiler bookkeeping)", keep_inputs)

        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.estimator.update_floats = timers.wrap("estimator", self.estimator.update_floats)
            self.feedback.update_floats = timers.wrap("feedback", self.feedback.update_floats)
            self.pattern = _PatternProxy(self.pattern, timers.wrap("pattern.sample",
                                                                   self.pattern.sample))
            loops.append(self)

        def tick(self):
            if timers.recording:
                self._snapshot()
            state = self._timed_tick()
            if timers.recording:
                self._keep_inputs()
            return state

    class TimedSteps(experiment.StepDetector):
        update = timers.wrap("StepDetector.update", experiment.StepDetector.update)

    class TimedFalls(experiment.FallDetector):
        check = timers.wrap("FallDetector.check", experiment.FallDetector.check)

    class TimedRegenerator(experiment.Regenerator):
        due = timers.wrap("Regenerator.due", experiment.Regenerator.due)
        regenerate = timers.wrap("Regenerator.regenerate", experiment.Regenerator.regenerate)

    def start():
        timers.reset()
        record["start"] = None
        record["controls"].clear()
        record["forces"].clear()

    window = _Window(seconds, on_start=start)
    patches = [(experiment, "ClosedLoop", TimedLoop),
               (experiment, "StepDetector", TimedSteps), (experiment, "FallDetector", TimedFalls),
               (experiment, "Regenerator", TimedRegenerator),
               (experiment._StateRecorder, "write",
                timers.wrap("trace: state frame (100 Hz)", experiment._StateRecorder.write)),
               (simulation, "legs_ik_flat_feet",
                timers.wrap("legs IK", simulation.legs_ik_flat_feet)),
               (simulation, "mujoco", _MujocoProxy(timers.wrap("mj_step", mujoco.mj_step)))]
    guard = getattr(experiment, "SensorGuard", None)
    if guard is not None:   # the sensor guard, where the experiment has one

        class TimedGuard(guard):
            filter = timers.wrap("SensorGuard.filter", guard.filter)

        patches.append((experiment, "SensorGuard", TimedGuard))
    with ExitStack() as stack:
        for module, name, value in patches:
            stack.enter_context(mock.patch.object(module, name, value))
        _run(scenario, window)
    timers.recording = False
    loop = loops[-1]
    ticks = timers.calls["ClosedLoop.tick (total)"]
    overhead = _wrapper_overhead()
    per_tick = {}
    for name, total in timers.seconds.items():
        calls = timers.calls[name]
        per_tick[name] = {"us_per_tick": 1e6 * max(total - calls * overhead, 0.0) / ticks,
                          "calls": calls}
    replay = bare_physics(loop.m, record["start"], record["controls"], record["forces"], loop.d,
                          loop.timing)
    return {"ticks": ticks, "wall": window.wall, "sim": window.sim, "components": per_tick,
            "wrapper_overhead_us": 1e6 * overhead, "bare": replay}


# ---- run 4: bare physics -----------------------------------------------------------------------
def bare_physics(m, start, controls, forces, final, timing) -> dict:
    """Replay the recorded controls (and applied forces) into mj_step alone from ``start``."""
    d = mujoco.MjData(m)
    mujoco.mj_copyData(d, m, start)
    substeps = timing.substeps
    step = mujoco.mj_step
    begin = time.perf_counter()
    for ctrl, xfrc in zip(controls, forces):
        d.ctrl[:] = ctrl
        d.xfrc_applied[:] = xfrc
        for _ in range(substeps):
            step(m, d)
    wall = time.perf_counter() - begin
    same = bool(np.array_equal(d.qpos, final.qpos) and np.array_equal(d.qvel, final.qvel))
    sim = len(controls) * timing.control_period
    return {"wall": wall, "sim": sim, "real_time_factor": sim / wall,
            "us_per_tick": 1e6 * wall / len(controls), "same_final_state": same}


# ---- report ------------------------------------------------------------------------------------
def report(scenario_path: str, seconds: float, top: int, profile: bool = True) -> dict:
    scenario = load_scenario(scenario_path)
    plain = plain_run(scenario, seconds)
    profile_text = profiled_run(scenario, seconds, top) if profile else ""
    timed = timed_run(scenario, seconds)
    ticks_plain = round(plain["sim"] / scenario.sim.control_period)
    closed_us = 1e6 * plain["wall"] / ticks_plain
    bare = timed["bare"]
    return {
        "scenario": scenario_path, "seconds": plain["sim"], "ticks": ticks_plain,
        "closed_loop": {"wall": plain["wall"], "us_per_tick": closed_us,
                        "real_time_factor": plain["sim"] / plain["wall"]},
        "bare_physics": bare,
        "overhead_ratio": closed_us / bare["us_per_tick"],
        "components": timed["components"],
        "timed_run_us_per_tick": 1e6 * timed["wall"] / timed["ticks"],
        "wrapper_overhead_us": timed["wrapper_overhead_us"],
        "profile": profile_text,
    }


_ORDER = ["mj_step", "pattern.sample", "estimator", "measured ZMP", "feedback", "legs IK",
          "leg commands (IK + ctrl)", "swing-leg correction", "ClosedLoop.tick (total)",
          "SensorGuard.filter", "StepDetector.update", "FallDetector.check", "Regenerator.due",
          "trace: state frame (100 Hz)", "Regenerator.regenerate"]
# Timed inside ClosedLoop.tick, not nested in one another (legs IK is inside the other two).
_INNER = ["mj_step", "pattern.sample", "estimator", "measured ZMP", "feedback",
          "leg commands (IK + ctrl)", "swing-leg correction"]
# Timed in the experiment loop, outside the tick.
_OUTER = ["ClosedLoop.tick (total)", "SensorGuard.filter", "StepDetector.update",
          "FallDetector.check", "Regenerator.due", "Regenerator.regenerate",
          "trace: state frame (100 Hz)", "(profiler bookkeeping)"]


def format_text(result: dict, top: int) -> str:
    lines = [(f"scenario {result['scenario']}: {result['seconds']:.3f} s simulated, "
              f"{result['ticks']} ticks"), ""]
    if result["profile"]:
        lines += [f"cProfile, top {top} by tottime (tick loop only; profiling inflates times):",
                  result["profile"].rstrip(), ""]
    comps = result["components"]
    lines.append("per-component cost, timed run [µs/tick] (wrapper cost "
                 f"{result['wrapper_overhead_us']:.2f} µs/call subtracted; calls per tick):")
    for name in _ORDER + sorted(set(comps) - set(_ORDER)):
        if name in comps:
            c = comps[name]
            lines.append(f"  {name:32s} {c['us_per_tick']:8.2f}   {c['calls'] / result['ticks']:.2f}")

    def cost(names):
        return sum(comps[n]["us_per_tick"] for n in names if n in comps)

    glue = comps["ClosedLoop.tick (total)"]["us_per_tick"] - cost(_INNER)
    experiment_glue = result["timed_run_us_per_tick"] - cost(_OUTER)
    regeneration = cost(["Regenerator.regenerate"])
    lines += [f"  {'tick glue (rest of tick())':32s} {glue:8.2f}",
              f"  {'experiment loop glue (rest)':32s} {experiment_glue:8.2f}",
              f"  {'timed run, whole loop':32s} {result['timed_run_us_per_tick']:8.2f}",
              (f"  {'  of which not regeneration':32s} "
               f"{result['timed_run_us_per_tick'] - regeneration:8.2f}"), ""]
    cl, bare = result["closed_loop"], result["bare_physics"]
    lines += [(f"closed loop (plain run): {cl['us_per_tick']:.1f} µs/tick, "
               f"{cl['real_time_factor']:.2f}x real time"),
              (f"bare physics (same controls replayed): {bare['us_per_tick']:.1f} µs/tick, "
               f"{bare['real_time_factor']:.1f}x real time, "
               f"same final state: {bare['same_final_state']}"),
              f"overhead ratio (closed loop / bare): {result['overhead_ratio']:.2f}"]
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=5.0,
                        help=f"simulated time to measure [s], a multiple of {PROGRESS_INTERVAL} s")
    parser.add_argument("--scenario", default=str(DEFAULT_SCENARIO.relative_to(ROOT)))
    parser.add_argument("--top", type=int, default=25, help="cProfile rows")
    parser.add_argument("--no-profile", action="store_true", help="skip the cProfile run")
    parser.add_argument("--json", action="store_true", help="print the results as JSON")
    args = parser.parse_args(argv)
    if not args.seconds >= PROGRESS_INTERVAL:
        parser.error(f"--seconds must be at least {PROGRESS_INTERVAL}")
    scenario = args.scenario if Path(args.scenario).is_absolute() else str(ROOT / args.scenario)
    result = report(scenario, args.seconds, args.top, profile=not args.no_profile)
    result["scenario"] = args.scenario
    if args.json:
        json.dump(result, sys.stdout, indent=2)
        print()
    else:
        print(format_text(result, args.top))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
