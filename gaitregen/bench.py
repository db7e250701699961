"""``gaitregen bench``: solver, regeneration and closed-loop benchmarks (README.md, "Timing").

* ``solver``: the paper's problem (eqs. 1-14) from states sampled from real pushed runs
  (``push_stepping`` and ``push_walking`` with regeneration on: every reference tick at which a
  regeneration could start), solved by IPOPT (the paper's solver) and the fast solver in one run.
* ``regeneration``: the whole regeneration (optimisation, footsteps, ZMP reference, preview control
  with the multi-body model, the new pattern) from a subset of those states.
* ``closed_loop``: ``push_stepping``'s whole run (``run_experiment``: model, pattern, solvers,
  settle, the loop and its trace), then the bare physics of the same model (``mj_step`` with
  constant controls) for the same simulated time, in the same process; three times, medians.
* ``sweep``: ``gaitregen sweep``'s per-cell overhead over warm in-process runs and its 2-job
  scaling (:func:`bench_sweep`).
* ``actuators``: ``push_stepping``'s whole run on the servo and on the motor model
  (``[robot] actuator``), interleaved pairs, and each model's bare physics
  (:func:`bench_actuators`).

* ``startup``: ``gaitregen run`` of ``com_feedback`` in fresh subprocesses, the wall time from
  starting the command to its first tick (the CLI's "first tick" debug line on stderr, timed as it
  arrives): interpreter, imports, model, pattern, settle; and the CPU time the process had used
  by then (it reports it), less sensitive to other load on the machine than the wall time.

Wall times are host-dependent; the numbers are what this machine measured, not assertions.
"""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import mujoco
import numpy as np

from gaitregen.experiment import run_experiment
from gaitregen.lip import lateral_limit_cycle, propagate, sagittal_steady_state
from gaitregen.model import Robot
from gaitregen.optimizer import RegenerationState, StepOptimizer
from gaitregen.scenario import load_scenario

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"
STATE_SCENARIOS = ("push_stepping.toml", "push_walking.toml")
MIN_STATES = 2000          # at least 2000 sampled states
REGENERATION_SAMPLES = 200  # whole regenerations timed (each builds a pattern)
CLOSED_LOOP_REPEATS = 3     # closed-loop runs (each with its bare-physics run), medians reported


# ---- solver: IPOPT and the fast solver on the same states ---------------------------------
COST_FLOOR = 1e-9
"""Denominator floor of the relative cost gap [cost units]: ``950 * (1e-6 m)^2`` ~ 1e-9, the cost
of a 1 um error in ``1y``. Below it, cost differences are reported relative to this floor instead of
to a near-zero optimum (see :func:`relative_cost_gap`)."""


def sample_states(n: int, rng: np.random.Generator, step_time: float = 1.0,
                  max_push: float = 0.3) -> list[RegenerationState]:
    """``n`` plausible regeneration states, for tests and benchmarks.

    Each is a point of the nominal gait plus a push: COM height U(0.48, 0.53) m
    (models/coman_mjcf/README.md: 0.506 m at the walking posture without the battery, 0.524 m
    with it), step width U(0.135, 0.155) m (paper IV: 0.145 m), forward velocity 0
    (stepping in place, half the states) or U(0, 0.1) m/s, step time ``step_time`` [s], the stance
    side at random, elapsed time in the present step U(0, 0.8) x ``step_time``; the COM state is
    the LIP's on the limit cycle (:mod:`gaitregen.lip`), then a lateral velocity jump
    U(-max_push, +max_push) m/s (toward either foot), sagittal velocity error U(-0.05, 0.05) m/s
    and lateral position error U(-0.005, 0.005) m (assumed estimation errors). The references are
    the nominal cycle's: ``1y = s w/2``, ``2y = -s w/2``, ``x_SL = v T``, ``2xd`` the steady
    velocity, ``3yd`` the cycle's velocity at step 3, ``dy3 = 0``.
    """
    states = []
    for _ in range(n):
        com_height = rng.uniform(0.48, 0.53)
        step_width = rng.uniform(0.135, 0.155)
        velocity = 0.0 if rng.random() < 0.5 else rng.uniform(0.0, 0.1)
        side = 1 if rng.random() < 0.5 else -1
        elapsed = rng.uniform(0.0, 0.8) * step_time
        push = rng.uniform(-max_push, max_push)
        sagittal_error = rng.uniform(-0.05, 0.05)
        lateral_error = rng.uniform(-0.005, 0.005)
        offset = rng.uniform(-0.05, 0.05)

        foot = "left" if side == 1 else "right"
        other = "right" if side == 1 else "left"
        y_start, yd_start = lateral_limit_cycle(step_time, step_width, com_height, foot)
        y_now, yd_now = propagate(y_start, yd_start, elapsed, com_height)
        step_length = velocity * step_time
        x_start, xd_start = sagittal_steady_state(step_time, step_length, com_height)
        x_now, xd_now = propagate(x_start, xd_start, elapsed, com_height)
        _, yd3 = lateral_limit_cycle(step_time, step_width, com_height, other)
        states.append(RegenerationState(
            com_height=float(com_height),
            y0=float(y_now + lateral_error),
            yd0=float(yd_now + push),
            x0=float(x_now),
            xd0=float(xd_now + sagittal_error),
            stance_y=float(side * step_width / 2 + offset),
            stance_side=side,
            y1_ref=float(side * step_width / 2),
            y2_ref=float(-side * step_width / 2),
            step_length_ref=float(step_length),
            xd2_ref=float(xd_start),
            yd3_ref=float(yd3),
            dy3=0.0,
            planned_remaining_time=float(step_time - elapsed),
        ))
    return states


def relative_cost_gap(cost: float, reference_cost: float) -> float:
    """``(cost - reference) / max(|reference|, COST_FLOOR)``: positive when ``cost`` is worse.

    At optima with cost ~0 (undisturbed states) a pure relative gap divides rounding noise by
    ~0; there the difference is measured against :data:`COST_FLOOR` (the cost of a 1 um
    footstep error), so ``gap <= 1e-6`` means ``|cost - reference| <= 1e-15`` there.
    """
    return (cost - reference_cost) / max(abs(reference_cost), COST_FLOOR)


def benchmark_solvers(optimizer: StepOptimizer, states: Sequence[RegenerationState]) -> dict:
    """The bench's ``"solver"`` object: both solvers on the same ``states``, each from the same
    start (the grid start of :meth:`StepOptimizer.initial_guess`, no warm start).

    Times are the solver calls' wall times (``Solution.solve_time_s``; for the fast solver that
    includes its start search and KKT check), medians and 99th percentiles over the states. All
    reference solves run first, then all fast ones. ``max_rel_cost_gap`` is the largest
    :func:`relative_cost_gap` (fast vs reference, positive = fast worse) over the states both
    solved; ``max_abs_rel_cost_gap`` the largest in either direction. ``fast_failures`` counts
    every state the fast solver failed on, ``fast_failures_where_reference_succeeded`` those the
    reference solved; ``reference_failures`` the reference's failures.
    """
    reference = [optimizer.solve(state, "ipopt", warm_start=False) for state in states]
    fast = [optimizer.solve(state, "fast", warm_start=False) for state in states]
    gaps = [relative_cost_gap(f.cost, r.cost)
            for f, r in zip(fast, reference) if f.success and r.success]

    def timing(solutions):
        times_ms = np.array([s.solve_time_s for s in solutions]) * 1e3
        return float(np.median(times_ms)), float(np.percentile(times_ms, 99))

    reference_median, reference_p99 = timing(reference)
    fast_median, fast_p99 = timing(fast)
    return {
        "states": len(states),
        "reference": {"name": "ipopt", "median_ms": reference_median, "p99_ms": reference_p99},
        "fast": {"name": optimizer.fast_name, "median_ms": fast_median, "p99_ms": fast_p99},
        "speedup_median": reference_median / fast_median if fast_median > 0 else math.inf,
        "max_rel_cost_gap": max(gaps) if gaps else None,
        "max_abs_rel_cost_gap": max(map(abs, gaps)) if gaps else None,
        "fast_failures": sum(not f.success for f in fast),
        "fast_failures_where_reference_succeeded": sum(
            r.success and not f.success for f, r in zip(fast, reference)
        ),
        "reference_failures": sum(not r.success for r in reference),
        "width_limits_m": [
            x if math.isfinite(x) else None
            for x in (optimizer.settings.min_width, optimizer.settings.max_width)
        ],
    }


# ---- states and regenerations from pushed runs ----------------------------------------------

def sample_run_states(min_states: int = MIN_STATES, method: str | None = None):
    """(states, snapshots): optimisation inputs from pushed runs, and what a regeneration needs.
    ``method``: ``regeneration.method`` of the runs (the scenarios' own when None)."""
    states, snapshots = [], []
    extra = [] if method is None else [f'regeneration.method="{method}"']

    def hook(t, pattern, regenerator, estimate):
        if regenerator is None:
            return
        pos, vel = estimate.position_in_world.copy(), estimate.velocity_in_world.copy()
        state = regenerator.problem_state(t, pattern, pos, vel)
        if state is not None and all(math.isfinite(v) for v in state.parameters()):
            states.append(state)
            snapshots.append((regenerator, t, pattern, pos, vel))

    for name in STATE_SCENARIOS:
        scenario = load_scenario(EXPERIMENTS / name, ["controller.regeneration=true", *extra])
        with tempfile.TemporaryDirectory() as out:
            run_experiment(scenario, Path(out), reference_hook=hook)
    rounds = 0
    while len(states) < min_states and rounds < 4:   # more pushed runs, other seeds/phases
        rounds += 1
        scenario = load_scenario(EXPERIMENTS / STATE_SCENARIOS[0], [
            "controller.regeneration=true", f"push.0.phase={0.1 + 0.2 * rounds:.2f}",
            f"push.1.phase={0.1 + 0.2 * rounds:.2f}", *extra])
        with tempfile.TemporaryDirectory() as out:
            run_experiment(scenario, Path(out), reference_hook=hook)
    return states, snapshots


PROBE_EVERY = 20   # regenerations timed between two bare-physics probes


def bench_regeneration(snapshots, count: int = REGENERATION_SAMPLES, probe=None) -> dict:
    """Whole regenerations from ``count`` of the ``snapshots`` (spread over them), and the
    method's plan inside each (``method.plan``: what a method costs apart from the pattern
    build): medians and 99th percentiles [ms]. With ``probe`` (() -> [ms] of one bare physics
    step now, :func:`physics_probe`), called before every :data:`PROBE_EVERY` regenerations, the
    same in physics steps, each timing divided by its block's probe (the machine's speed drifts
    on a shared machine; the ratio holds)."""
    picks = np.linspace(0, len(snapshots) - 1, min(count, len(snapshots))).astype(int)
    times, built, plans, units, plan_units, probes = [], [], [], [], [], []
    for n, i in enumerate(picks):
        if probe is not None and n % PROBE_EVERY == 0:
            probes.append(probe())
        regenerator, t, pattern, pos, vel = snapshots[i]
        regenerator.last_time = -math.inf
        method = regenerator.method
        plan = type(method).plan

        def timed(state, context, plan=plan, method=method):
            started = time.perf_counter()
            try:
                return plan(method, state, context)
            finally:
                plans.append((time.perf_counter() - started) * 1e3)
        method.plan = timed   # this instance only, for this call
        try:
            started = time.perf_counter()
            outcome = regenerator.regenerate(t, pattern, pos, vel)
            times.append((time.perf_counter() - started) * 1e3)
        finally:
            del method.plan
        built.append(outcome is not None and outcome.pattern is not None)
        if probes:
            units.append(probes[-1])
            plan_units += [probes[-1]] * (len(plans) - len(plan_units))
    times, built = np.array(times), np.array(built, dtype=bool)
    # all regenerations (a failed solve builds no pattern and is quick), and those that built one
    result = {"method": snapshots[0][0].method.name if snapshots else None,
              "samples": len(picks), "succeeded": int(built.sum()),
              "median_ms": float(np.median(times)), "p99_ms": float(np.percentile(times, 99)),
              "built_median_ms": float(np.median(times[built])) if built.any() else None,
              "plan_median_ms": float(np.median(plans)) if plans else None,
              "plan_p99_ms": float(np.percentile(plans, 99)) if plans else None}
    if probes:
        steps = times / np.array(units)
        plan_steps = np.array(plans) / np.array(plan_units)
        result.update(
            physics_step_ms=float(np.median(probes)), physics_probes=len(probes),
            median_steps=float(np.median(steps)), p99_steps=float(np.percentile(steps, 99)),
            built_median_steps=float(np.median(steps[built])) if built.any() else None,
            plan_median_steps=float(np.median(plan_steps)) if plans else None,
            plan_p99_steps=float(np.percentile(plan_steps, 99)) if plans else None)
    return result


PROBE_DURATION = 4.0   # [s] simulated by each probe run of physics_probe (its first steps)
PHYSICS_PROBES = 5     # probes of physics_step_ms; the median is reported


def timed_run(scenario, out_dir: Path | None) -> dict:
    """The scenario's whole run (``run_experiment``; ``out_dir`` None: summary-only) timed:
    ``wall`` [s], ``setup`` [s] (to the first tick: its first progress call), ``physics``
    [s] the wall time its ticks spent in ``mj_step`` (the compiled loop's timer: the bare
    physics of this very run, contacts and all) over ``steps`` of them, and ``summary``."""
    ticking, timing = [], {}

    def first_tick(*_):
        if not ticking:
            ticking.append(time.perf_counter())
    started = time.perf_counter()
    summary = run_experiment(scenario, out_dir, progress=first_tick, timing=timing)
    wall = time.perf_counter() - started
    return {"summary": summary, "wall": wall, "setup": (ticking[0] - started) if ticking
            else math.nan, "physics": timing["physics"], "steps": timing["steps"]}


def physics_probe(name: str = "push_stepping"):
    """() -> [ms] the mean wall time of one physics step (``mj_step``) inside a summary-only
    run of the scenario cut to :data:`PROBE_DURATION`, on this machine now: the unit of the
    bench's ratios (the robot stepping, its contacts as in the runs timed)."""
    scenario = load_scenario(EXPERIMENTS / f"{name}.toml", [f"duration={PROBE_DURATION}", "push=[]"])

    def probe() -> float:
        run = timed_run(scenario, None)
        return run["physics"] / run["steps"] * 1e3
    return probe


def physics_step_ms(name: str = "push_stepping") -> float:
    """[ms] median of :data:`PHYSICS_PROBES` :func:`physics_probe` s."""
    probe = physics_probe(name)
    return float(np.median([probe() for _ in range(PHYSICS_PROBES)]))


def bench_closed_loop(name: str = "push_stepping", repeats: int = CLOSED_LOOP_REPEATS) -> dict:
    """The scenario's whole run (``run_experiment``: set-up, loop, trace) and the same run
    summary-only (no trace: a sweep's cell), ``repeats`` times in turn, each against the bare
    physics of that very run (:func:`timed_run`'s ``physics``: its ticks' time in ``mj_step``);
    medians of the walls and of the per-run ratios (this shared machine drifts by tens of
    percent between runs). ``bare_physics_realtime_factor``: ``mj_step`` of the robot standing
    with constant controls (it falls) for the same simulated time, for comparison."""
    scenario = load_scenario(EXPERIMENTS / f"{name}.toml")
    robot = Robot.load(config=scenario.robot)
    traced, summary_only, bare = [], [], []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as out:
            traced.append(timed_run(scenario, Path(out)))
        summary_only.append(timed_run(scenario, None))
        bare.append(_physics_wall(robot, traced[-1]["summary"]["sim_time"], scenario.sim.timestep))
    summary = traced[-1]["summary"]
    sim_time = summary["sim_time"]

    def median(runs, key):
        return float(np.median([run[key] for run in runs]))

    def ratio(runs, of="wall"):
        return float(np.median([run[of] / run["physics"] for run in runs]))
    return {"scenario": name, "sim_time": sim_time, "wall_time": median(traced, "wall"),
            "realtime_factor": sim_time / median(traced, "wall"),
            "physics_realtime_factor": sim_time / median(traced, "physics"),
            "overhead_ratio": ratio(traced),
            "summary_only_overhead_ratio": ratio(summary_only),
            "summary_only_realtime_factor": sim_time / median(summary_only, "wall"),
            "setup_time": median(traced, "setup"),
            "ticks_only_overhead_ratio": float(np.median(
                [(run["wall"] - run["setup"]) / run["physics"] for run in traced])),
            "physics_step_ms": median(traced, "physics") / traced[-1]["steps"] * 1e3,
            "bare_physics_realtime_factor": sim_time / float(np.median(bare)),
            "repeats": repeats, "loop": summary.get("loop"), "fell": summary["fell"],
            "wall_times": [round(run["wall"], 4) for run in traced],
            "summary_only_wall_times": [round(run["wall"], 4) for run in summary_only],
            "physics_wall_times": [round(run["physics"], 4) for run in traced]}


# --- actuators: the motor model's cost against the servo model's ---------------------------
ACTUATOR_REPEATS = 5   # interleaved servo/motor pairs; the median of the per-pair ratios reported


def _physics_wall(robot: Robot, sim_time: float, timestep: float) -> float:
    """[s] wall time of the bare physics (``mj_step``, constant controls) of ``robot`` standing,
    for ``sim_time`` [s]."""
    m = robot.mj_model
    m.opt.timestep = timestep
    d = mujoco.MjData(m)
    d.qpos[:] = robot.standing_qpos()
    robot.set_joint_positions(d, d.qpos[robot.link_qpos_adr])
    started = time.perf_counter()
    for _ in range(round(sim_time / timestep)):
        mujoco.mj_step(m, d)
    return time.perf_counter() - started


def bench_actuators(name: str = "push_stepping", repeats: int = ACTUATOR_REPEATS,
                    duration: float | None = None) -> dict:
    """The scenario's whole run with ``robot.actuator = "servo"`` and ``"motor"`` (the springs
    as the scenario has them), ``repeats`` pairs in turn, each followed by its model's bare
    physics for the same simulated time: the real-time factors, and the median of the pairs'
    ratios motor / servo (the motor model's rotors cost physics; the tick is the same).
    ``duration`` [s]: the scenario's, or this."""
    from gaitregen.scenario import RobotConfig

    extra = [] if duration is None else [f"duration={duration}"]
    scenarios = {a: load_scenario(EXPERIMENTS / f"{name}.toml", [f"robot.actuator={a}", *extra])
                 for a in ("servo", "motor")}
    robots = {a: Robot.load(config=RobotConfig(actuator=a, springs=s.robot.springs))
              for a, s in scenarios.items()}
    loop = {"servo": [], "motor": []}
    physics = {"servo": [], "motor": []}
    own = {"servo": [], "motor": []}   # the loop over its own physics (timed_run)
    fell = {}
    for _ in range(repeats):
        for actuator, scenario in scenarios.items():
            with tempfile.TemporaryDirectory() as out:
                run = timed_run(scenario, Path(out))
            summary = run["summary"]
            loop[actuator].append(summary["sim_time"] / run["wall"])
            own[actuator].append(run["wall"] / run["physics"])
            fell[actuator] = summary["fell"]
            physics[actuator].append(summary["sim_time"] / _physics_wall(
                robots[actuator], summary["sim_time"], scenario.sim.timestep))
    ratios = [m / s for s, m in zip(loop["servo"], loop["motor"])]
    physics_ratios = [m / s for s, m in zip(physics["servo"], physics["motor"])]
    return {"scenario": name, "springs": scenarios["motor"].robot.springs, "repeats": repeats,
            "realtime_factor_servo": float(np.median(loop["servo"])),
            "realtime_factor_motor": float(np.median(loop["motor"])),
            "ratio": float(np.median(ratios)), "ratios": [round(r, 4) for r in ratios],
            "physics_realtime_factor_servo": float(np.median(physics["servo"])),
            "physics_realtime_factor_motor": float(np.median(physics["motor"])),
            "physics_ratio": float(np.median(physics_ratios)),
            "overhead_ratio_servo": float(np.median(own["servo"])),
            "overhead_ratio_motor": float(np.median(own["motor"])),
            "nv": {a: int(r.mj_model.nv) for a, r in robots.items()}, "fell": fell}


# --- noise: what sensors.noise = true costs the closed loop ---------------------------------
NOISE_REPEATS = 5      # interleaved off/on pairs; the median of the per-pair ratios reported
NOISE_DURATION = 10.0  # [s] simulated per run


def _paired_cost(name: str, repeats: int, duration: float, variants: dict[str, list[str]]):
    """The scenario's loop (``run_experiment`` from its first tick to its end) under two sets of
    overrides, ``repeats`` pairs in turn (this shared machine drifts between runs): the
    real-time factors of wall and of process CPU time per variant, in ``variants``' order, and
    the per-pair ratios second / first of each."""
    scenarios = {k: load_scenario(EXPERIMENTS / f"{name}.toml", [f"duration={duration}", *o])
                 for k, o in variants.items()}
    for scenario in scenarios.values():   # warm-up, not timed: first-use imports and caches
        with tempfile.TemporaryDirectory() as out:
            run_experiment(dataclasses.replace(scenario, duration=0.1), Path(out))
    wall = {k: [] for k in variants}
    cpu = {k: [] for k in variants}
    for _ in range(repeats):
        for key, scenario in scenarios.items():
            with tempfile.TemporaryDirectory() as out:
                ticking = []

                def progress(*_, ticking=ticking):
                    if not ticking:
                        ticking.append((time.perf_counter(), time.process_time()))
                summary = run_experiment(scenario, Path(out), progress=progress)
                wall[key].append(summary["sim_time"] / (time.perf_counter() - ticking[0][0]))
                cpu[key].append(summary["sim_time"] / (time.process_time() - ticking[0][1]))
    first, second = variants

    def ratios(rtf):
        return [b / a for a, b in zip(rtf[first], rtf[second])]
    return wall, cpu, ratios(wall), ratios(cpu)


def bench_noise_cost(name: str = "com_feedback", repeats: int = NOISE_REPEATS,
                     duration: float = NOISE_DURATION) -> dict:
    """The scenario's loop with ``sensors.noise`` off and on (:func:`_paired_cost`); the median
    of the per-pair ratios of each (the CPU time's ratio is the one to trust under load)."""
    wall, cpu, walls, cpus = _paired_cost(name, repeats, duration, {
        False: ["sensors.noise=false"], True: ["sensors.noise=true"]})
    return {"scenario": name, "sim_time": duration, "repeats": repeats,
            "realtime_factor_off": float(np.median(wall[False])),
            "realtime_factor_on": float(np.median(wall[True])),
            "cost": 1.0 - float(np.median(walls)), "ratios": [round(r, 4) for r in walls],
            "cpu_realtime_factor_off": float(np.median(cpu[False])),
            "cpu_realtime_factor_on": float(np.median(cpu[True])),
            "cpu_cost": 1.0 - float(np.median(cpus)), "cpu_ratios": [round(r, 4) for r in cpus]}


ESTIMATOR_REPEATS = 5   # interleaved kryczka2015/kalman pairs


def bench_estimator_cost(name: str = "com_feedback", repeats: int = ESTIMATOR_REPEATS,
                         duration: float = NOISE_DURATION) -> dict:
    """The scenario's loop, sensor noise on, with ``estimator.method = "kryczka2015"`` and
    ``"kalman"`` (both in the compiled tick; :func:`_paired_cost`): what the Kalman filter
    costs the closed loop's real-time factor, medians of the pairs' ratios."""
    wall, cpu, walls, cpus = _paired_cost(name, repeats, duration, {
        "kryczka2015": ["sensors.noise=true", 'estimator.method="kryczka2015"'],
        "kalman": ["sensors.noise=true", 'estimator.method="kalman"']})
    return {"scenario": name, "sim_time": duration, "repeats": repeats,
            "realtime_factor_kryczka2015": float(np.median(wall["kryczka2015"])),
            "realtime_factor_kalman": float(np.median(wall["kalman"])),
            "cost": 1.0 - float(np.median(walls)), "ratios": [round(r, 4) for r in walls],
            "cpu_realtime_factor_kryczka2015": float(np.median(cpu["kryczka2015"])),
            "cpu_realtime_factor_kalman": float(np.median(cpu["kalman"])),
            "cpu_cost": 1.0 - float(np.median(cpus)), "cpu_ratios": [round(r, 4) for r in cpus]}


STARTUP_REPEATS = 5   # fresh subprocesses after one warm-up; medians reported
FLOOR_IMPORTS = "import numpy, mujoco, pinocchio"   # what any run must import


def _startup_env() -> dict[str, str]:
    """The child's environment: this one, unbuffered, and without ``PYTHONDONTWRITEBYTECODE``
    (set in some shells and containers, this one included): a user's Python caches bytecode,
    and without the cache every start compiles gaitregen's ~40 modules again (~0.1 s)."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return env


def bench_startup(name: str = "com_feedback", repeats: int = STARTUP_REPEATS) -> dict:
    """Seconds from starting ``python -m gaitregen.cli run`` (a fresh process) to its first
    tick, ``repeats`` times after one warm-up (which writes the bytecode cache if missing and
    reads the files from disk); the run is cut to 1 s simulated. The C kernels must have been
    built (at install or a run before) or the warm-up includes compiling them.

    ``floor_s``: a fresh process that only imports what every run needs (numpy, MuJoCo without
    its OpenGL backend, Pinocchio) and exits, the same number of times: the part of the start-up
    that is the libraries', not gaitregen's."""
    env = _startup_env()
    times, cpu_times = [], []
    for attempt in range(repeats + 1):
        with tempfile.TemporaryDirectory() as out:
            command = [sys.executable, "-m", "gaitregen.cli", "run", "--debug",
                       str(EXPERIMENTS / f"{name}.toml"), "--set", "duration=1.0",
                       "--out", str(Path(out) / "run")]
            started = time.perf_counter()
            child = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                     text=True, env=env)
            first_tick = None
            cpu = None
            for line in child.stderr:
                if first_tick is None and "DEBUG: first tick (process CPU time " in line:
                    first_tick = time.perf_counter() - started
                    cpu = float(line.rsplit(" ", 2)[-2])
            if child.wait() != 0 or first_tick is None:
                raise RuntimeError(f"{' '.join(command)}: exit {child.returncode}, "
                                   f"first tick {'seen' if first_tick else 'not seen'}")
            if attempt > 0:
                times.append(first_tick)
                cpu_times.append(cpu)
    floor = []
    for _ in range(repeats):
        started = time.perf_counter()
        subprocess.run([sys.executable, "-c", FLOOR_IMPORTS], check=True,
                       env={**env, "MUJOCO_GL": "disable"})
        floor.append(time.perf_counter() - started)
    return {"scenario": name, "repeats": repeats, "median_s": float(np.median(times)),
            "times_s": [round(t, 3) for t in times],
            "cpu_median_s": float(np.median(cpu_times)),
            "floor_s": float(np.median(floor)), "floor_imports": FLOOR_IMPORTS}


def machine() -> dict:
    """What ran the bench: the code (gaitregen.provenance), the CPU, the libraries."""
    import platform

    from gaitregen import provenance

    cpu = platform.processor() or platform.machine()
    try:   # the model name, where Linux tells it
        with open("/proc/cpuinfo", encoding="utf-8") as info:
            cpu = next((line.split(":", 1)[1].strip() for line in info
                        if line.startswith("model name")), cpu)
    except OSError:
        pass
    return {**provenance.stamp(), "cpu": cpu, "cpus": os.cpu_count(),
            "python": platform.python_version(), "mujoco": mujoco.__version__,
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}


def run_bench(parts=("solver", "regeneration", "closed_loop"), progress=None) -> dict:
    result = {"machine": machine(), "parts": list(parts)}
    if progress:
        progress("bare physics step")
    result["physics"] = {"step_ms": physics_step_ms(), "scenario": "push_stepping",
                         "probe_duration": PROBE_DURATION, "probes": PHYSICS_PROBES}
    if "solver" in parts or "regeneration" in parts:
        if progress:
            progress("sampling states from pushed runs")
        states, snapshots = sample_run_states()
        if "solver" in parts:
            if progress:
                progress(f"solving {len(states)} states with both solvers")
            optimizer = snapshots[0][0].optimizer
            result["solver"] = benchmark_solvers(optimizer, states)
            result["solver"]["fast"]["median_steps"] = (result["solver"]["fast"]["median_ms"]
                                                        / result["physics"]["step_ms"])
        if "regeneration" in parts:
            if progress:
                progress("timing whole regenerations")
            probe = physics_probe()   # the machine's speed next to each block of timings
            result["regeneration"] = bench_regeneration(snapshots, probe=probe)
            if progress:
                progress("timing whole regenerations of kryczka2015_sole")
            _, sole = sample_run_states(min_states=0, method="kryczka2015_sole")
            result["regeneration_sole"] = bench_regeneration(sole, probe=probe)
    if "closed_loop" in parts:
        if progress:
            progress("closed loop vs bare physics")
        result["closed_loop"] = bench_closed_loop()
    if "sweep" in parts:
        if progress:
            progress("sweep: warm in-process runs, then 1 and 2 worker processes")
        result["sweep"] = bench_sweep()
    if "actuators" in parts:
        if progress:
            progress("closed loop on the servo and the motor model")
        result["actuators"] = bench_actuators()
    if "noise" in parts:
        if progress:
            progress("closed loop with sensor noise off and on")
        result["noise"] = bench_noise_cost()
    if "estimator" in parts:
        if progress:
            progress("closed loop with the paper's estimator and the Kalman filter")
        result["estimator"] = bench_estimator_cost()
    if "startup" in parts:
        if progress:
            progress("start-up of fresh runs")
        result["startup"] = bench_startup()
    return result


def _format_regeneration(r: dict) -> str:
    def both(key, digits=2):
        ms = r.get(f"{key}_ms")
        if ms is None:
            return "-"
        steps = r.get(f"{key}_steps")
        return f"{ms:.{digits}f} ms" + (f" ({steps:.0f} physics steps)" if steps else "")
    return (f"regeneration {r.get('method') or ''} ({r['samples']} samples): median "
            f"{both('median')}, p99 {both('p99')}"
            + (f"; the {r['succeeded']} that built a pattern: median {both('built_median')}"
               if r.get("built_median_ms") else "")
            + (f"; the method's plan: median {both('plan_median', 3)}, p99 {both('plan_p99', 3)}"
               if r.get("plan_median_ms") is not None else ""))


def format_table(result: dict) -> str:
    lines = []
    s = result.get("solver")
    if s:
        ref, fast = s["reference"], s["fast"]
        lines += [
            f"solver ({s['states']} states from pushed runs)",
            (f"  reference {ref['name']:>14}: median {ref['median_ms']:.3f} ms, "
             f"p99 {ref['p99_ms']:.3f} ms, failures {s.get('reference_failures')}"),
            (f"  fast {fast['name']:>19}: median {fast['median_ms']:.4f} ms, "
             f"p99 {fast['p99_ms']:.4f} ms, failures {s['fast_failures']}"),
            (f"  speedup (median) {s['speedup_median']:.1f}x, max relative cost gap "
             f"{s['max_rel_cost_gap']:.2e}"),
        ]
    p = result.get("physics")
    if p:
        lines.append(f"physics step (mj_step inside {p['scenario']}'s loop, median of "
                     f"{p['probes']} runs of {p['probe_duration']:g} s): {1e3 * p['step_ms']:.1f} "
                     f"us: the unit of the 'physics steps' and ratios below")
    for key in ("regeneration", "regeneration_sole"):
        r = result.get(key)
        if r:
            lines.append(_format_regeneration(r))
    c = result.get("closed_loop")
    if c:
        lines.append(f"closed loop {c['scenario']} ({c['sim_time']:.1f} s simulated, {c['loop']} "
                     f"ticks, median of {c['repeats']}): "
                     f"{c['realtime_factor']:.1f}x real time; its physics alone "
                     f"{c['physics_realtime_factor']:.1f}x; overhead ratio "
                     f"{c['overhead_ratio']:.2f}"
                     + (f", summary-only {c['summary_only_overhead_ratio']:.2f}"
                        if "summary_only_overhead_ratio" in c else "")
                     + (f" (set-up {c['setup_time']:.2f} s; after it {c['ticks_only_overhead_ratio']:.2f})"
                        if "setup_time" in c else ""))
    a = result.get("actuators")
    if a:
        lines.append(f"actuators {a['scenario']} (springs {a['springs']}, {a['repeats']} "
                     f"servo/motor pairs): closed loop {a['realtime_factor_servo']:.1f}x -> "
                     f"{a['realtime_factor_motor']:.1f}x real time, motor/servo "
                     f"{a['ratio']:.2f} (goal >= 0.7); physics alone "
                     f"{a['physics_realtime_factor_servo']:.1f}x -> "
                     f"{a['physics_realtime_factor_motor']:.1f}x ({a['physics_ratio']:.2f}; "
                     f"nv {a['nv']['servo']} -> {a['nv']['motor']})"
                     + (f"; each over its own physics {a['overhead_ratio_servo']:.2f} (servo), "
                        f"{a['overhead_ratio_motor']:.2f} (motor)"
                        if "overhead_ratio_motor" in a else ""))
    n = result.get("noise")
    if n:
        lines.append(f"sensor noise {n['scenario']} ({n['sim_time']:.0f} s simulated, {n['repeats']} "
                     f"off/on pairs, from the first tick): {n['realtime_factor_off']:.1f}x -> "
                     f"{n['realtime_factor_on']:.1f}x real time, cost {100 * n['cost']:.1f} %; "
                     f"CPU time {n['cpu_realtime_factor_off']:.1f}x -> "
                     f"{n['cpu_realtime_factor_on']:.1f}x, cost {100 * n['cpu_cost']:.1f} % "
                     f"(medians of the pairs' ratios)")
    e = result.get("estimator")
    if e:
        lines.append(f"estimator {e['scenario']} ({e['sim_time']:.0f} s simulated, noise on, "
                     f"{e['repeats']} pairs, from the first tick): kryczka2015 "
                     f"{e['realtime_factor_kryczka2015']:.1f}x -> kalman "
                     f"{e['realtime_factor_kalman']:.1f}x real time, cost {100 * e['cost']:.1f} %; "
                     f"CPU time {e['cpu_realtime_factor_kryczka2015']:.1f}x -> "
                     f"{e['cpu_realtime_factor_kalman']:.1f}x, cost {100 * e['cpu_cost']:.1f} % "
                     f"(medians of the pairs' ratios)")
    if result.get("sweep"):
        lines.append(format_sweep(result["sweep"]))
    u = result.get("startup")
    if u:
        each = ", ".join(f"{t:.2f}" for t in u["times_s"])
        lines.append(f"startup {u['scenario']} (command to first tick, fresh process, median of "
                     f"{u['repeats']}): {u['median_s']:.2f} s ({each}); CPU time by then "
                     f"{u['cpu_median_s']:.2f} s"
                     + (f"; a process only importing numpy, mujoco, pinocchio: "
                        f"{u['floor_s']:.2f} s" if "floor_s" in u else ""))
    return "\n".join(lines)


# --- sweep: per-cell overhead and scaling of gaitregen sweep (gaitregen/sweep/) ------------

SWEEP_FORCES = (40, 45, 50, 55, 60, 65)   # [N] push_stepping's first push, all survived
SWEEP_SETS = ("duration=14",              # [s] a 14 s scenario
              'push=[{step=4, phase=0.1, force=40.0, duration=0.1, direction="stance"}]')


def bench_sweep(forces=SWEEP_FORCES) -> dict:
    """The same cells (push_stepping, 14 s, one push at each of ``forces``) three ways: one
    after another with ``run_experiment`` in this (warm) process, summary-only as a sweep's
    cells are; ``gaitregen sweep`` with 1 worker; with 2. ``cell_physics_ratio``: a cell's wall
    in its worker over its physics (the time its ticks spent in ``mj_step``). ``overhead`` = sweep wall per cell (1 worker, after the workers are up) /
    the warm run's wall per cell - 1 (target: <= 0.10); ``scaling`` = 1-worker wall / 2-worker
    wall (target: >= 1.7 on 2 cores). Worker start-up (spawn, import, model) is reported apart:
    it is paid once per sweep, not per cell."""
    from gaitregen import sweep

    name = EXPERIMENTS / "push_stepping.toml"
    grid = f"push.0.force={','.join(str(f) for f in forces)}"
    warm, warm_cpu = [], []
    run_experiment(load_scenario(name, list(SWEEP_SETS)), None)   # warm-up
    for force in forces:   # summary-only, as a sweep's cells
        started, cpu_started = time.perf_counter(), time.process_time()
        run_experiment(load_scenario(name, [*SWEEP_SETS, f"push.0.force={force}"]), None)
        warm.append(time.perf_counter() - started)
        warm_cpu.append(time.process_time() - cpu_started)
    sweeps, in_worker = {}, {}   # in_worker: the cells' own wall (load + run) in the worker
    for jobs in (1, 2):
        with tempfile.TemporaryDirectory() as out:
            plan = sweep.prepare(name, [grid], [], list(SWEEP_SETS), Path(out) / "sweep")
            report = sweep.run_sweep(plan, jobs=jobs, envelope=False)
            if report.failed or report.ran != len(forces):
                raise RuntimeError(f"bench sweep with {jobs} job(s): {report.failed}")
            table, _ = sweep.read_results(Path(out) / "sweep")
            sweeps[jobs] = report
            in_worker[jobs] = float(np.mean(table.column("wall_time").to_pylist()))
    per_cell = sweeps[1].run_time / len(forces)
    warm_per_cell = float(np.mean(warm))
    physics = float(np.mean(sweeps[1].physics_times))   # each cell's own ticks in mj_step
    return {"scenario": "push_stepping", "sim_time": 14.0, "cells": len(forces),
            "warm_run_wall_per_cell": round(warm_per_cell, 4),
            "sweep_wall_per_cell_1_job": round(per_cell, 4),
            "overhead": round(per_cell / warm_per_cell - 1.0, 4),
            "cell_wall_in_worker_1_job": round(in_worker[1], 4),
            # a cell in its worker (load and run, summary-only) against its own physics (its
            # ticks' time in mj_step), means over the cells
            "physics_wall_per_cell": round(physics, 4),
            "cell_physics_ratio": round(in_worker[1] / physics, 4),
            "sweep_cell_physics_ratio": round(per_cell / physics, 4),
            # CPU time per cell, worker vs warm process: the same comparison, less load-bound
            "cpu_overhead": round(float(np.mean(sweeps[1].cpu_times) / np.mean(warm_cpu)) - 1.0,
                                  4),
            "dispatch_overhead": round(per_cell / in_worker[1] - 1.0, 4),
            "sweep_wall_1_job": round(sweeps[1].run_time, 3),
            "sweep_wall_2_jobs": round(sweeps[2].run_time, 3),
            "scaling_2_jobs": round(sweeps[1].run_time / sweeps[2].run_time, 3),
            "worker_startup_1_job": round(sweeps[1].startup_time, 3),
            "worker_startup_2_jobs": round(sweeps[2].startup_time, 3),
            "cpus": os.cpu_count()}


def format_sweep(s: dict) -> str:
    return (f"sweep ({s['cells']} cells of {s['scenario']}, {s['sim_time']:g} s simulated): "
            + (f"a cell in its worker {s['cell_physics_ratio']:.2f}x its own physics "
               f"({s['physics_wall_per_cell']:.3f} s); " if "cell_physics_ratio" in s else "")
            + f"{s['sweep_wall_per_cell_1_job']:.3f} s per cell in 1 worker vs "
            f"{s['warm_run_wall_per_cell']:.3f} s warm in-process, overhead "
            f"{100 * s['overhead']:+.1f} % (of which outside the cell's own load and run "
            f"{100 * s['dispatch_overhead']:+.1f} %; CPU time per cell {100 * s['cpu_overhead']:+.1f} %)"
            f"; 2 jobs {s['scaling_2_jobs']:.2f}x 1 job "
            f"({s['cpus']} CPUs); worker start-up {s['worker_startup_1_job']:.1f} s once")
