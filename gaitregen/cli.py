"""The ``gaitregen`` command line (README.md, "Quick tour").

Exit status: 0 the run completed (fallen or not); 1 internal error; 2 bad input (one line on
stderr naming the file, the key and the problem; nothing written); 130 interrupted by Ctrl-C.

``run --out DIR`` refuses a DIR that exists and is not empty (exit 2) rather than mixing two
runs' files or picking another directory behind a script's back; an existing empty DIR is used.
The default DIR, ``runs/<name>-<UTC time>``, gets a ``-2``, ``-3``, ... suffix if two runs start
in the same second.
"""

from __future__ import annotations

import argparse
import datetime
import importlib
import logging
import math
import os
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn

from gaitregen import __version__, cbuild
from gaitregen.errors import ScenarioError
from gaitregen.scenario import Scenario, load_scenario

EXIT_OK = 0
EXIT_INTERNAL_ERROR = 1
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130  # 128 + SIGINT, the shell convention

RUNS_DIR = Path("runs")
"""Parent of the default output directories, relative to the working directory."""

logger = logging.getLogger("gaitregen")


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status (the console script exits with it)."""
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exit_:  # --help, --version (0) or a usage error (2), already printed
        return exit_.code if isinstance(exit_.code, int) else EXIT_BAD_INPUT
    _configure_logging(args.debug)
    return args.handler(args)


class _Parser(argparse.ArgumentParser):
    """Usage errors in one line, like every other bad input."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--debug", action="store_true",
                        help="show the traceback of internal errors and debug logs")
    parser = _Parser(prog="gaitregen", description="Humanoid push recovery by online gait "
                     "regeneration (Kryczka et al., IROS 2015) on MuJoCo.")
    parser.add_argument("--version", action="version", version=f"gaitregen {__version__}")
    commands = parser.add_subparsers(metavar="COMMAND", required=True)

    run = commands.add_parser("run", parents=[common], help="run one experiment headless",
                              description="Run one experiment; writes DIR/trace.mcap and "
                              "DIR/summary.json.")
    run.add_argument("scenario", metavar="SCENARIO.toml", help="scenario file")
    run.add_argument("--set", dest="overrides", action="append", default=[],
                     metavar="KEY=VALUE",
                     help="override a scenario key, e.g. gait.step_time=0.8 or push.0.force=90 "
                     "(repeatable)")
    run.add_argument("--out", type=Path, metavar="DIR",
                     help="output directory, new or empty (default: runs/<name>-<UTC time>)")
    run.add_argument("--seed", type=_seed, metavar="N", help="override the scenario's seed")
    run.add_argument("--viewer", action="store_true",
                     help="run in real time in MuJoCo's passive viewer; mouse pushes (Ctrl + "
                     "right-drag on a body) are recorded on /push")
    run.set_defaults(handler=_run)

    view = commands.add_parser("view", parents=[common], help="show a trace in Rerun",
                               description="Show a trace in Rerun: 3D robot, COM/ZMP/ankle "
                               "plots, step times, regeneration and push events.")
    view.add_argument("trace", metavar="TRACE.mcap", help="trace (or the run directory)")
    view.add_argument("--save", type=Path, metavar="FILE.rrd",
                      help="write the recording to FILE.rrd instead of spawning a viewer")
    view.set_defaults(handler=_view)

    plot = commands.add_parser("plot", parents=[common], help="write PNG figures of a trace",
                               description="Write paper-style PNG figures of one trace, or of "
                               "two overlaid (black, red).")
    plot.add_argument("traces", nargs="+", metavar="TRACE.mcap",
                      help="one or two traces (or run directories)")
    plot.add_argument("--out", type=Path, metavar="DIR",
                      help="output directory (default: the first trace's directory)")
    plot.add_argument("--label", dest="labels", action="append", metavar="TEXT",
                      help="legend label, once per trace (default: from the scenarios)")
    plot.set_defaults(handler=_plot)

    render = commands.add_parser("render", parents=[common], help="render a run to MP4",
                                 description="Render a trace, or a scenario after running it, "
                                 "to an MP4 video (headless MuJoCo, MUJOCO_GL=egl by default).")
    render.add_argument("source", metavar="SCENARIO.toml|TRACE.mcap")
    render.add_argument("--out", type=Path, metavar="FILE.mp4", required=True)
    render.add_argument("--fps", type=_positive(float), default=30.0,
                        help="frames per simulated second (default 30)")
    render.add_argument("--width", type=_even_pixels, default=640, help="[px], even (default 640)")
    render.add_argument("--height", type=_even_pixels, default=480,
                        help="[px], even (default 480)")
    render.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="KEY=VALUE", help="override a scenario key (scenarios only)")
    render.set_defaults(handler=_render)

    bench = commands.add_parser("bench", parents=[common], help="solver and loop benchmarks")
    bench.add_argument("--json", action="store_true", help="one JSON object on stdout")
    bench.add_argument("--only", action="append",
                       choices=("solver", "regeneration", "closed_loop", "actuators", "noise",
                                "estimator", "sweep", "startup"),
                       help="run only this part (repeatable; default all)")
    bench.set_defaults(handler=_bench)

    recover = commands.add_parser("recover", parents=[common],
                                  help="rebuild a finished trace from a killed run's trace",
                                  description="Copy every complete chunk of a trace whose run was "
                                  "killed (messages, schemas, channels, metadata) into a new, "
                                  "finished MCAP file. The input is only read.")
    recover.add_argument("trace", metavar="TRACE.mcap")
    recover.add_argument("--out", type=Path, metavar="FILE",
                         help="output file, must not exist (default: TRACE.recovered.mcap)")
    recover.set_defaults(handler=_recover)
    _add_sweep_parser(commands, common)
    return parser


def _seed(text: str) -> int:
    try:
        seed = int(text)
    except ValueError:
        seed = -1
    if seed < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text!r}")
    return seed


def _bench(args: argparse.Namespace) -> int:
    """``bench [--json] [--only PART]``: a table, or one JSON object on stdout."""
    import json

    bench = importlib.import_module("gaitregen.bench")
    parts = (tuple(args.only) if args.only
             else ("solver", "regeneration", "closed_loop", "actuators", "noise", "estimator",
                   "sweep", "startup"))
    say = None if args.json else (lambda text: print(f"gaitregen bench: {text} ...",
                                                     file=sys.stderr))

    def work() -> int:
        result = bench.run_bench(parts, progress=say)
        print(json.dumps(result, indent=2) if args.json else bench.format_table(result))
        return EXIT_OK

    return _guarded(args, work)


def _import_mujoco_headless() -> None:
    """Import MuJoCo without its OpenGL backend (glfw and its library search, 25-80 ms of a
    run's start-up) for a run that draws nothing, unless ``MUJOCO_GL`` is set or
    MuJoCo is already imported. ``MUJOCO_GL`` is restored at once: only ``mujoco.Renderer``
    reads it at import, which gaitregen does not use (``render`` and the live viewer open
    their own contexts), so later drawing in this process is unaffected."""
    if "mujoco" in sys.modules or "MUJOCO_GL" in os.environ:
        return
    os.environ["MUJOCO_GL"] = "disable"
    try:
        importlib.import_module("mujoco")
    finally:
        del os.environ["MUJOCO_GL"]


def _run(args: argparse.Namespace) -> int:
    overrides = [*args.overrides, *([f"seed={args.seed}"] if args.seed is not None else [])]
    try:
        scenario = load_scenario(args.scenario, overrides)
    except ScenarioError as error:
        return _bad_input(str(error))
    out_dir = args.out if args.out is not None else _default_out_dir(scenario.name)
    if args.out is not None and out_dir.exists():
        if not out_dir.is_dir():
            return _bad_input(f"--out {out_dir}: exists and is not a directory")
        if any(out_dir.iterdir()):
            return _bad_input(f"--out {out_dir}: directory is not empty; remove it or choose "
                              "another (runs are never overwritten)")

    if getattr(args, "viewer", False) and sys.platform.startswith("linux") and not (
            os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return _bad_input("--viewer: no display (DISPLAY is not set); run without --viewer "
                          "and look at the trace with gaitregen view / render")

    progress = _Progress(enabled=sys.stderr.isatty())
    wall_start = time.monotonic()
    try:
        try:
            live = None
            if getattr(args, "viewer", False):
                live = importlib.import_module("gaitregen.live").LiveViewer()
            else:
                _import_mujoco_headless()
            run_experiment = importlib.import_module("gaitregen.experiment").run_experiment
            # run_experiment creates out_dir after its checks of the gait plan (exit 2 there
            # leaves nothing written)
            if live is None:
                summary = run_experiment(scenario, out_dir, progress=progress)
            else:
                summary = run_experiment(scenario, out_dir, progress=progress, state_hook=live)
        finally:
            progress.finish()
            if live is not None:
                live.close()
    except KeyboardInterrupt:
        trace = out_dir / "trace.mcap"
        kept = f"the trace of what was simulated is in {trace}" if trace.exists() else \
            "nothing was simulated"
        print(f"gaitregen: interrupted; {kept}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except ScenarioError as error:  # bad input only the experiment can see (the real plan)
        return _bad_input(str(error))
    except Exception as error:  # noqa: BLE001 - the CLI's last resort: report, exit 1
        if args.debug:
            traceback.print_exc()
        first_line = (str(error).splitlines() or [""])[0]
        hint = "" if args.debug else " (run with --debug for the traceback)"
        print(f"gaitregen: internal error: {type(error).__name__}: {first_line}{hint}",
              file=sys.stderr)
        return EXIT_INTERNAL_ERROR
    print(_summary_text(scenario, summary, out_dir, time.monotonic() - wall_start,
                        progress.setup_time(wall_start)))
    return EXIT_OK


def _recover(args: argparse.Namespace) -> int:
    """``recover TRACE [--out FILE]``: one line on stdout saying what was kept."""
    recover = importlib.import_module("gaitregen.trace.recover")
    try:
        result = recover.recover_trace(args.trace, args.out)
    except recover.RecoveryError as error:
        return _bad_input(str(error))
    except KeyboardInterrupt:  # the partial output is removed
        print("gaitregen: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as error:  # noqa: BLE001 - the CLI's last resort: report, exit 1
        return _internal_error(args, error)
    if result.messages == 0:
        kept = "no complete chunk: 0 messages"
    else:
        kept = (f"{result.messages} messages in {result.chunks} chunks, simulated time "
                f"{result.start_time:.3f} to {result.end_time:.3f} s")
    state = "was already finished" if result.finished else \
        f"torn tail of {result.dropped_bytes} bytes dropped"
    print(f"{result.output}: {kept} ({args.trace} {state})")
    return EXIT_OK


def _bad_input(message: str) -> int:
    print(f"gaitregen: error: {message}", file=sys.stderr)
    return EXIT_BAD_INPUT


def _guarded(args: argparse.Namespace, work: Callable[[], int]) -> int:
    """Run a command's work: Ctrl-C exits 130, any other exception is reported (exit 1)."""
    try:
        return work()
    except KeyboardInterrupt:
        print("gaitregen: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as error:  # noqa: BLE001 - the CLI's last resort: report, exit 1
        return _internal_error(args, error)


def _internal_error(args: argparse.Namespace, error: Exception) -> int:
    if args.debug:
        traceback.print_exc()
    first_line = (str(error).splitlines() or [""])[0]
    hint = "" if args.debug else " (run with --debug for the traceback)"
    print(f"gaitregen: internal error: {type(error).__name__}: {first_line}{hint}",
          file=sys.stderr)
    return EXIT_INTERNAL_ERROR


def _positive(kind: Callable[[str], float]) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            value = kind(text)
        except ValueError:
            value = float("nan")
        if not (math.isfinite(value) and value > 0):
            raise argparse.ArgumentTypeError(f"must be a number > 0, got {text!r}")
        return value

    return parse


def _even_pixels(text: str) -> int:
    try:
        pixels = int(text)
    except ValueError:
        pixels = -1
    if not (16 <= pixels <= 4096 and pixels % 2 == 0):
        raise argparse.ArgumentTypeError(f"must be an even number of pixels in [16, 4096], "
                                         f"got {text!r}")
    return pixels


def _view(args: argparse.Namespace) -> int:
    """``view TRACE [--save FILE.rrd]``: exit 2 for a missing or unreadable trace."""
    if args.save is not None and args.save.is_dir():
        return _bad_input(f"--save {args.save}: is a directory; give a FILE.rrd")

    def work() -> int:
        trace = importlib.import_module("gaitregen.trace")
        view = importlib.import_module("gaitregen.view")
        try:
            if args.save is not None:
                print(view.save(args.trace, args.save))
            else:
                view.show(args.trace)
        except trace.TraceError as error:
            return _bad_input(str(error))
        except view.ViewerError as error:
            print(f"gaitregen: error: {error}", file=sys.stderr)
            return EXIT_INTERNAL_ERROR
        return EXIT_OK

    return _guarded(args, work)


def _plot(args: argparse.Namespace) -> int:
    """``plot TRACE [TRACE2] [--out DIR] [--label A --label B]``: prints the written paths."""
    if len(args.traces) > 2:
        return _bad_input(f"at most two traces to overlay, got {len(args.traces)}")
    if args.labels is not None and len(args.labels) != len(args.traces):
        return _bad_input(f"--label given {len(args.labels)} time(s) for {len(args.traces)} "
                          "trace(s); give one per trace or none")
    if args.out is not None and args.out.exists() and not args.out.is_dir():
        return _bad_input(f"--out {args.out}: exists and is not a directory")

    def work() -> int:
        trace = importlib.import_module("gaitregen.trace")
        plot = importlib.import_module("gaitregen.plot")
        try:
            traces = [plot.TraceData.load(path) for path in args.traces]
        except trace.TraceError as error:
            return _bad_input(str(error))
        out_dir = args.out if args.out is not None else traces[0].path.parent
        for path in plot.write_figures(traces, out_dir, args.labels):
            print(path)
        return EXIT_OK

    return _guarded(args, work)


def _render(args: argparse.Namespace) -> int:
    """``render SCENARIO.toml|TRACE.mcap --out FILE.mp4``: a scenario is run first."""
    source = Path(args.source)
    is_scenario = source.suffix == ".toml"
    if args.out.suffix.lower() != ".mp4":
        return _bad_input(f"--out {args.out}: must end in .mp4")
    if args.overrides and not is_scenario:
        return _bad_input(f"--set: only applies to a scenario (.toml), not to the trace {source}")
    progress = _Progress(enabled=sys.stderr.isatty())

    def work() -> int:
        trace = importlib.import_module("gaitregen.trace")
        render = importlib.import_module("gaitregen.render")
        try:
            settings = render.VideoSettings(fps=args.fps, width=args.width, height=args.height)
        except ValueError as error:
            return _bad_input(str(error))
        try:
            if is_scenario:
                try:
                    frames = render.render_scenario(source, args.out, args.overrides, settings,
                                                    progress=progress)
                finally:
                    progress.finish()
            else:
                frames = render.render_trace(source, args.out, settings)
        except (ScenarioError, trace.TraceError) as error:
            return _bad_input(str(error))
        except render.RenderError as error:
            print(f"gaitregen: error: {error}", file=sys.stderr)
            return EXIT_INTERNAL_ERROR
        print(f"{args.out} ({frames} frames at {args.fps:g} fps)")
        return EXIT_OK

    return _guarded(args, work)


def _default_out_dir(name: str) -> Path:
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%SZ")
    out_dir = RUNS_DIR / f"{name}-{stamp}"
    suffix = 2
    while out_dir.exists():
        out_dir = RUNS_DIR / f"{name}-{stamp}-{suffix}"
        suffix += 1
    return out_dir


def _summary_text(scenario: Scenario, summary: dict[str, Any], out_dir: Path,
                  wall_s: float, setup: tuple[float, float] | None = None) -> str:
    """A few lines for a human: outcome, steps, COM error, speed, where the files are.

    ``setup``: (set-up [s] from the start of ``run``'s work (importing the experiment code) to
    the first tick, first-use compilation left out; that compilation [s]), see
    :meth:`_Progress.setup_time`."""
    if summary.get("fell"):
        outcome = f"FELL at {_number(summary.get('fall_time'))} s ({summary.get('fall_reason')})"
    else:
        outcome = "did not fall"
    sim_s = summary.get("sim_time", scenario.duration)
    wall_s = summary.get("wall_time") or wall_s
    speed = f"{sim_s / wall_s:.1f}x real time" if sim_s and wall_s else ""
    if setup is not None:
        speed += f"; set-up {setup[0]:.2f} s" + (
            f"; compiling C {setup[1]:.1f} s, once" if setup[1] >= 0.05 else "")
    speed = f" ({speed.lstrip('; ')})" if speed else ""
    steps = len(summary.get("steps", []))
    com_error = _number(summary.get("max_com_error"))
    regenerations = summary.get("regenerations") or []
    used = sum(1 for r in regenerations if str(r.get("status", "")).startswith("ok"))
    faults = [f for f in summary.get("faults") or [] if f.get("kind") != "fall"]
    extra = (f", regenerations: {used} used of {len(regenerations)}" if regenerations else "") \
        + (f", faults: {len(faults)}" if faults else "")
    return "\n".join([
        f"{scenario.name} (seed {scenario.seed}): {outcome}",
        f"  steps: {steps}, max COM error: {com_error} m{extra}",
        f"  simulated {_number(sim_s)} s in {_number(wall_s)} s{speed}",
        f"  output: {out_dir}",
    ])


def _number(value: Any) -> str:
    return f"{value:.3g}" if isinstance(value, (int, float)) else "?"


class _Progress:
    """``progress(sim_time_s, total_s)`` callback: one updating line on a terminal."""

    def __init__(self, *, enabled: bool):
        self._enabled = enabled
        self._origin: tuple[float, float] | None = None  # (wall [s], sim [s]) at the first call
        self._compiled_s = cbuild.compile_time()   # [s] by the first call: set-up's compilation
        self._shown = False

    def __call__(self, sim_time_s: float, total_s: float) -> None:
        now = time.monotonic()
        if self._origin is None:   # the first call comes right after the first tick
            self._origin = (now, sim_time_s)
            self._compiled_s = cbuild.compile_time() - self._compiled_s
            # gaitregen bench's startup entry waits for this line
            logger.debug("first tick (process CPU time %.3f s)", time.process_time())
        if not self._enabled:
            return
        wall_s, sim_s = now - self._origin[0], sim_time_s - self._origin[1]
        speed = f"  {sim_s / wall_s:5.1f}x real time" if wall_s > 0.0 else ""
        sys.stderr.write(f"\r  sim {sim_time_s:7.2f} / {total_s:.2f} s{speed}\033[K")
        sys.stderr.flush()
        self._shown = True

    def setup_time(self, start: float) -> tuple[float, float] | None:
        """(wall [s] from ``start`` (time.monotonic()) to the first tick, less the first-use
        compilation in it; that compilation [s]), or None before the first tick."""
        if self._origin is None:
            return None
        return self._origin[0] - start - self._compiled_s, self._compiled_s

    def finish(self) -> None:
        """End the progress line so the next output starts on a fresh line."""
        if self._shown:
            sys.stderr.write("\n")
            sys.stderr.flush()
            self._shown = False


# --- gaitregen sweep (gaitregen/sweep/) --------------------------------------------------


def _add_sweep_parser(commands: Any, common: argparse.ArgumentParser) -> None:
    sweep = commands.add_parser(
        "sweep", parents=[common], help="run a scenario over a grid of overrides",
        description="Run SCENARIO.toml for every cell of the cartesian product of the grids, "
        "times the variants, in persistent worker processes (or Ray tasks); one row per cell in "
        "DIR/results.parquet, written as cells finish (the same command resumes), and "
        "DIR/envelope.png + envelope.md (largest survived push force).")
    sweep.add_argument("scenario", metavar="SCENARIO.toml", nargs="?", help="scenario file")
    sweep.add_argument("--grid", dest="grids", action="append", default=[],
                       metavar="KEY=VALUES", help="a grid axis: KEY=a,b,c or KEY=start:stop:step "
                       "(inclusive), e.g. push.0.force=40:160:10 (repeatable)")
    sweep.add_argument("--variant", dest="variants", action="append", default=[],
                       metavar="NAME=KEY=V[,KEY=V...]", help="a named override set, e.g. "
                       "off=controller.regeneration=false (repeatable; default one unnamed)")
    sweep.add_argument("--set", dest="overrides", action="append", default=[],
                       metavar="KEY=VALUE", help="override a scenario key in every cell "
                       "(repeatable), e.g. duration=11")
    sweep.add_argument("--jobs", type=_positive(int), default=os.cpu_count() or 1,
                       help="worker processes, or the CPUs of a local Ray (default: all cores)")
    sweep.add_argument("--backend", choices=("local", "ray"), default="local",
                       help="local worker processes, or Ray tasks (needs gaitregen[cluster])")
    sweep.add_argument("--address", metavar="ADDR",
                       help="address of an existing Ray cluster (default: start a local Ray)")
    sweep.add_argument("--keep-runs", action="store_true",
                       help="keep each cell's trace and summary under DIR/runs/<cell>/ "
                            "(without it a cell encodes no trace)")
    sweep.add_argument("--out", type=Path, metavar="DIR", required=True,
                       help="output directory: new, empty, or a sweep's to resume")
    sweep.add_argument("--envelope-only", action="store_true",
                       help="only redraw DIR/envelope.png and envelope.md from DIR's results")
    sweep.set_defaults(handler=_sweep)


def _sweep(args: argparse.Namespace) -> int:
    """``sweep``: exit 2 for a bad grid, variant, key, value or DIR before anything is written."""
    sweep = importlib.import_module("gaitregen.sweep")
    if args.envelope_only:
        if args.scenario or args.grids or args.variants or args.overrides:
            return _bad_input("--envelope-only: takes only --out DIR (no scenario, grid, "
                              "variant or --set)")
        try:
            paths = sweep.write_envelope(args.out)
        except sweep.SweepError as error:
            return _bad_input(str(error))
        print("\n".join(str(p) for p in paths))
        return EXIT_OK
    if not args.scenario:
        return _bad_input("sweep: SCENARIO.toml is required (or --envelope-only)")
    if args.address and args.backend != "ray":
        return _bad_input("--address: only with --backend ray")
    try:
        plan = sweep.prepare(args.scenario, args.grids, args.variants, args.overrides, args.out)
        if args.backend == "ray":
            sweep.import_ray()
    except (sweep.SweepError, ScenarioError) as error:
        return _bad_input(str(error))

    tty = sys.stderr.isatty()
    shown = [False]

    def progress(done: int, total: int, fell: int, left: float | None) -> None:
        if tty:
            width = 24
            bar = "#" * (width * done // max(total, 1))
            sys.stderr.write(f"\r  [{bar:<{width}}] {done}/{total} cells, {fell} fell, "
                             f"{sweep.seconds_text(left)} left\033[K")
            sys.stderr.flush()
            shown[0] = True

    def work() -> int:
        try:
            report = sweep.run_sweep(plan, jobs=args.jobs, backend=args.backend,
                                     address=args.address, keep_runs=args.keep_runs,
                                     progress=progress, debug=args.debug)
        finally:
            if shown[0]:
                sys.stderr.write("\n")
        print(sweep.format_report(report))
        if report.failed:
            cell, message = report.failed[0]
            print(f"gaitregen: error: {len(report.failed)} cell(s) failed (not in the results; "
                  f"the same command retries them), first {cell}: {message}", file=sys.stderr)
            return EXIT_INTERNAL_ERROR
        return EXIT_OK

    return _guarded(args, work)


class _StderrHandler(logging.StreamHandler):  # type: ignore[type-arg]
    """Logs to whatever ``sys.stderr`` is at the time (tests swap it)."""

    @property  # type: ignore[override]
    def stream(self) -> Any:
        return sys.stderr

    @stream.setter
    def stream(self, value: Any) -> None:
        pass


_LOG_HANDLER = _StderrHandler()


class _Formatter(logging.Formatter):
    """``gaitregen: LEVEL: message``; notices (INFO, e.g. "compiling the fast solver ...")
    without the level."""

    def format(self, record: logging.LogRecord) -> str:
        if record.levelno == logging.INFO:
            return f"gaitregen: {record.getMessage()}"
        return super().format(record)


_LOG_HANDLER.setFormatter(_Formatter("gaitregen: %(levelname)s: %(message)s"))


def _configure_logging(debug: bool) -> None:
    if _LOG_HANDLER not in logger.handlers:
        logger.addHandler(_LOG_HANDLER)
    logger.setLevel(logging.DEBUG if debug else logging.INFO)


if __name__ == "__main__":  # python -m gaitregen.cli, same as the gaitregen console script
    sys.exit(main())
