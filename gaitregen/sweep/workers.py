"""Running a sweep's cells: one cell (:func:`run_cell`), persistent local worker processes, Ray
tasks."""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import queue
import signal
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from gaitregen.errors import GaitregenError
from gaitregen.sweep.grid import SweepError

log = logging.getLogger("gaitregen")

_WORKER_POLL = 1.0           # [s] how often an idle worker checks that its parent is alive


# --- running one cell ----------------------------------------------------------------------

_MASS: list[float] = []   # this process's robot mass [kg], loaded once


def robot_mass() -> float:
    """Total mass of the robot model [kg] (gaitregen.model.Robot.total_mass), once a process."""
    if not _MASS:
        from gaitregen.model import Robot
        _MASS.append(Robot.load().total_mass)
    return _MASS[0]


def planned_width(record: dict) -> float:
    """[m] the narrowest lateral distance between consecutive footsteps of a regeneration's new
    plan (``planned_footsteps_in_world``), from its stance foot on (``state``'s ``stance_y``, the
    pivot: the stance ankle unless ``regeneration.pivot = "cop"``), signed: each foot on its own
    side of the one before it is positive."""
    state = record["state"]
    side = -int(state["stance_side"])   # the first planned foot is on the other side
    previous = float(state["stance_y"])
    narrowest = float("inf")
    for _, y in record["planned_footsteps_in_world"]:
        narrowest = min(narrowest, side * (float(y) - previous))
        previous, side = float(y), -side
    return narrowest


def run_cell(task: dict) -> dict:
    """One cell: load the scenario with the cell's overrides, run it, return its results row.

    ``task``: ``path`` (the scenario file as given), ``text`` (its text: where the path does not
    hold that text, e.g. on a Ray cluster's other node, it is written to a temporary file),
    ``overrides``, ``keep`` (directory for the trace and summary, or None: a summary-only run,
    which writes nothing and encodes no trace; its summary is the traced run's).
    """
    from gaitregen.experiment import run_experiment
    from gaitregen.regeneration import FAULT_KINDS
    from gaitregen.scenario import load_scenario

    started, cpu_started = time.perf_counter(), time.process_time()
    with tempfile.TemporaryDirectory(prefix="gaitregen-cell-") as tmp:
        path = Path(task["path"])
        try:
            same = path.read_text(encoding="utf-8") == task["text"]
        except OSError:
            same = False
        if not same:
            path = Path(tmp) / path.name
            path.write_text(task["text"], encoding="utf-8")
        scenario = load_scenario(path, task["overrides"])
        timing = {}
        summary = run_experiment(scenario, Path(task["keep"]) if task.get("keep") else None,
                                 timing=timing)
    impulse = sum(p.get("impulse") or 0.0 for p in summary["pushes"])
    regenerations = summary["regenerations"]
    return {
        "fell": bool(summary["fell"]), "fall_time": summary["fall_time"],
        "fall_reason": summary["fall_reason"], "impulse": float(impulse),
        "delta_v": float(impulse) / robot_mass(), "steps": len(summary["steps"]),
        "regenerations": sum(str(r.get("status", "")).startswith("ok") for r in regenerations),
        "failed_regenerations": sum(f["kind"] in FAULT_KINDS for f in summary["faults"]),
        "max_com_error": float(summary["max_com_error"]),
        "narrowest_step": min((planned_width(r) for r in regenerations
                               if r.get("planned_footsteps_in_world")), default=None),
        "wall_time": round(time.perf_counter() - started, 4),
        "cpu_time": time.process_time() - cpu_started,   # [s] for the bench; not a column
        "physics_time": timing["physics"],   # [s] its ticks' mj_step: the bench's; not a column
    }


def _quiet_worker(debug: bool) -> None:
    logger = logging.getLogger("gaitregen")
    logger.setLevel(logging.DEBUG if debug else logging.ERROR)   # falls are in the results
    if not logger.handlers:
        handler = logging.StreamHandler()
        handler.setFormatter(logging.Formatter("gaitregen worker: %(levelname)s: %(message)s"))
        logger.addHandler(handler)


def _worker_main(tasks, results, parent: int, debug: bool) -> None:
    """A persistent local worker: set up once, then cells from ``tasks`` until a None."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the parent handles Ctrl-C and stops us
    _quiet_worker(debug)
    import gaitregen.experiment  # noqa: F401 - the imports and compiled libraries, once
    robot_mass()
    results.put(("ready", os.getpid(), None))
    while True:
        try:
            item = tasks.get(timeout=_WORKER_POLL)
        except queue.Empty:
            if os.getppid() != parent:   # the sweep was killed: do not run on as an orphan
                return
            continue
        if item is None:
            return
        cell_id, task = item
        results.put(("start", os.getpid(), cell_id))
        try:
            row = run_cell(task)
        except Exception as error:   # noqa: BLE001 - reported by the parent, the sweep goes on
            results.put(("error", os.getpid(), (cell_id, f"{type(error).__name__}: {error}")))
        else:
            results.put(("done", os.getpid(), (cell_id, row)))
        if os.getppid() != parent:
            return


def run_local(tasks: list[tuple[str, dict]], jobs: int, debug: bool,
               on_ready: Callable[[], None]) -> Iterator[tuple[str, str, Any]]:
    """Yields ("done", cell id, row) or ("error", cell id, message) as cells finish."""
    ctx = multiprocessing.get_context("spawn")
    task_queue, result_queue = ctx.Queue(), ctx.Queue()
    for item in tasks:
        task_queue.put(item)
    count = max(1, min(jobs, len(tasks)))
    for _ in range(count):
        task_queue.put(None)
    workers = [ctx.Process(target=_worker_main, daemon=True, name=f"gaitregen-sweep-{i}",
                           args=(task_queue, result_queue, os.getpid(), debug))
               for i in range(count)]
    with _one_blas_thread():
        for w in workers:
            w.start()
    running: dict[int, str] = {}
    ready, left = 0, len(tasks)
    try:
        while left:
            try:
                kind, pid, payload = result_queue.get(timeout=1.0)
            except queue.Empty:
                alive = {w.pid for w in workers if w.is_alive()}
                for pid in [p for p in running if p not in alive]:
                    left -= 1
                    yield "error", running.pop(pid), "the worker process died"
                if not alive and left:
                    raise GaitregenError(f"all sweep workers stopped with {left} cells not run")
                continue
            if kind == "ready":
                ready += 1
                if ready == count:
                    on_ready()
            elif kind == "start":
                running[pid] = payload
            else:
                running.pop(pid, None)
                left -= 1
                yield kind, *payload
    finally:
        for w in workers:
            if w.is_alive() and left:
                w.terminate()
        for w in workers:
            w.join(timeout=5.0)
        task_queue.cancel_join_thread()
        result_queue.cancel_join_thread()


# One BLAS/OpenMP thread per worker process: numpy's OpenBLAS otherwise runs helper threads
# (a 14 s cell used 1.13 CPU-seconds per wall second), which steal the other workers' cores.
# Traces are byte-identical either way (benchmarks/trace_hashes.py with and without).
_THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def _one_blas_thread():
    """The spawned workers inherit the environment at start: one thread unless the user set
    a count; this process's environment is restored after."""
    saved = {name: os.environ.get(name) for name in _THREAD_VARIABLES}
    for name, value in saved.items():
        if value is None:
            os.environ[name] = "1"
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)


SYSTEM_RETRIES = 3
"""Times Ray runs a cell again after a system failure (its worker process or its node died;
Ray's ``max_retries``); a cell's own exception is not retried (``retry_exceptions`` off)."""


@contextlib.contextmanager
def loopback_ray():
    """A Ray started in this block binds to the loopback address (node IP 127.0.0.1), not the
    machine's network address: Ray's own switch for single-machine use, the
    ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER`` variable (read by the processes Ray starts) and its
    constant in ``ray._private.ray_constants`` (read by this one). Both restored after."""
    from ray._private import ray_constants

    name, saved_env = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", os.environ.get(
        "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER")
    saved = ray_constants.ENABLE_RAY_CLUSTER
    os.environ[name] = "0"
    ray_constants.ENABLE_RAY_CLUSTER = False
    try:
        yield
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = saved
        if saved_env is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = saved_env


@contextlib.contextmanager
def _quiet_ray_console(ray, debug: bool):
    """Without ``--debug``, Ray prints nothing to this process's console: not its workers' output
    (``log_to_driver``) and not the error messages its raylets publish (a node that died, a task
    it retries), which its driver prints through ``ray._private.worker``'s switch for worker
    logs (the one Ray's debugger turns off while it holds the console)."""
    from ray._private import worker

    saved = worker._worker_logs_enabled
    worker._worker_logs_enabled = debug
    try:
        yield
    finally:
        worker._worker_logs_enabled = saved


def run_ray(tasks: list[tuple[str, dict]], jobs: int, address: str | None, debug: bool,
             on_ready: Callable[[], None]) -> Iterator[tuple[str, str, Any]]:
    """The cells as Ray tasks: on the cluster at ``address``, or on a Ray started here on the
    loopback address with ``jobs`` CPUs. A cell lost to a system failure (a dead worker or
    node) runs again elsewhere, up to :data:`SYSTEM_RETRIES` times."""
    ray = import_ray()
    started_here = not ray.is_initialized()
    level = logging.WARNING if debug else logging.ERROR
    with contextlib.ExitStack() as stack:
        stack.enter_context(_quiet_ray_console(ray, debug))
        if started_here:
            if address:
                ray.init(address=address, logging_level=level, log_to_driver=debug)
            else:
                with loopback_ray():
                    ray.init(num_cpus=jobs, include_dashboard=False, logging_level=level,
                             log_to_driver=debug, _node_ip_address="127.0.0.1")
        try:
            remote = ray.remote(num_cpus=1, max_retries=SYSTEM_RETRIES,
                                retry_exceptions=False)(_ray_cell)
            pending = {remote.remote(task, debug): cell_id for cell_id, task in tasks}
            on_ready()
            while pending:
                finished, _ = ray.wait(list(pending), num_returns=1)
                for ref in finished:
                    cell_id = pending.pop(ref)
                    try:
                        row = ray.get(ref)
                    except Exception as error:   # noqa: BLE001 - a task's error, reported
                        yield ("error", cell_id,
                               f"{type(error).__name__}: {str(error).splitlines()[0]}")
                    else:
                        yield "done", cell_id, row
        finally:
            if started_here:
                ray.shutdown()


def _ray_cell(task: dict, debug: bool) -> dict:
    _quiet_worker(debug)
    return run_cell(task)


def import_ray():
    """The ``ray`` module, or a SweepError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise SweepError("--backend ray: ray is not installed; pip install 'gaitregen[cluster]'"
                         ) from None
    return ray
