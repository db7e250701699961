"""The bad-input corpus, run through the real command line (exit status 2, README.md "Quick tour").

Every case must give: exit status 2, exactly one line on stderr that names the file, the key
(where there is one) and the problem, no traceback, nothing on stdout and nothing written: a new
``--out`` directory is not created, a given one keeps its files untouched, and the default
``runs/`` does not appear. The experiment is replaced by a fake that records calls, so a case
that wrongly passes validation fails here instead of simulating. A few cases also run as
``python -m gaitregen.cli`` in a subprocess, to see the real stderr of the real process.
"""

import subprocess
import sys
import types
from dataclasses import dataclass

import pytest

from gaitregen.cli import main
from conftest import scenario_text

SCENARIO = "scenario.toml"

# All required keys plus one key in every optional table, so that a case can add a line to
# any table; one step-triggered push in step 4 of a 10 s run (about 8 steps fit).
BASE = scenario_text(name="corpus", duration=10.0, regeneration={"solver": "fast"},
                     sim={"timestep": 0.001}, fall={"max_tilt_deg": 45.0},
                     push=[{"step": 4, "phase": 0.3, "force": 80.0, "duration": 0.1, "direction": "stance"}])

SECOND_PUSH = '\n[[push]]\ntime = 8.0\nforce = 50.0\nduration = 0.1\ndirection = "swing"\n'

DIRECTORY = object()  # Case.content: make a directory at the file's path


def replace(old, new, text=BASE):
    assert text.count(old) == 1, old
    return text.replace(old, new)


def add(table, line):
    """BASE with ``line`` added at the top of ``table`` ('' = top level, 'push' = [[push]])."""
    if not table:
        return f"{line}\n{BASE}"
    header = "[[push]]" if table == "push" else f"[{table}]"
    return replace(f"{header}\n", f"{header}\n{line}\n")


def line_of(text, fragment):
    """1-based line number of the line holding ``fragment``."""
    (number,) = [i for i, line in enumerate(text.splitlines(), 1) if fragment in line]
    return number


@dataclass(frozen=True)
class Case:
    content: object  # str (text), bytes, None (no file) or DIRECTORY
    key: str | None  # the key the message must name after the file, None: no key
    problem: tuple[str, ...]  # fragments the problem text must contain
    args: tuple[str, ...] = ()  # extra arguments after the scenario path
    file: str = SCENARIO


GAIT_TABLE = "[gait]\nvelocity = 0.0\nstep_time = 1.0\nstep_width = 0.145\n\n"
BROKEN_HEADER = replace("[gait]\n", "[gait\n")
UNTERMINATED = replace('name = "corpus"', 'name = "corpus')

CASES = {
    # unknown keys: top level, every table, [[push]]
    "unknown top-level key": Case(add("", "speed = 3"), "speed", ("unknown key",)),
    "unknown key in [gait]": Case(add("gait", "bogus = 1"), "gait.bogus", ("unknown key",)),
    "unknown key in [controller]": Case(add("controller", "bogus = 1"), "controller.bogus",
                                        ("unknown key",)),
    "unknown key in [regeneration]": Case(add("regeneration", "bogus = 1"),
                                          "regeneration.bogus", ("unknown key",)),
    "unknown key in [sim]": Case(add("sim", "bogus = 1"), "sim.bogus", ("unknown key",)),
    "unknown key in [fall]": Case(add("fall", "bogus = 1"), "fall.bogus", ("unknown key",)),
    "misspelt key": Case(add("gait", "step_tme = 1.0"), "gait.step_tme",
                         ("unknown key (did you mean 'step_time'?)",)),
    "unknown table": Case(BASE + "\n[walk]\nspeed = 1\n", "walk", ("unknown key",)),
    "unknown key in [[push]]": Case(add("push", "forse = 3.0"), "push.0.forse",
                                    ("unknown key (did you mean 'force'?)",)),
    "unknown key in the second [[push]]": Case(BASE + SECOND_PUSH + "colour = 1\n",
                                               "push.1.colour", ("unknown key",)),
    "quoted key with a newline": Case(add("", '"a\\nb" = 1'), '"a\\nb"', ("unknown key",)),
    "quoted key with a dot": Case(add("", '"gait.step_time" = 1.0'), '"gait.step_time"',
                                  ("unknown key",)),
    # wrong types
    "string for float": Case(replace("duration = 10.0", 'duration = "10"'), "duration",
                             ("must be a number, got string '10'",)),
    "string for float in a table": Case(replace("step_time = 1.0", 'step_time = "1.0"'),
                                        "gait.step_time", ("must be a number, got string",)),
    "float for int": Case(replace("seed = 0", "seed = 1.5"), "seed",
                          ("must be an integer, got float 1.5",)),
    "float for int in a table": Case(add("controller", "delay_ticks = 3.0"),
                                     "controller.delay_ticks",
                                     ("must be an integer, got float 3.0",)),
    "float for bool": Case(replace("feedback = true", "feedback = 1.0"), "controller.feedback",
                           ("must be true or false, got float 1.0",)),
    "int for bool": Case(add("regeneration", "fallback_to_ipopt = 1"),
                         "regeneration.fallback_to_ipopt", ("must be true or false, got integer 1",)),
    "string for bool": Case(replace("regeneration = true", 'regeneration = "true"'),
                            "controller.regeneration", ("must be true or false, got string",)),
    "table for scalar": Case(replace("step_time = 1.0", "step_time = { value = 1.0 }"),
                             "gait.step_time", ("must be a number, got a table",)),
    "array for scalar": Case(replace("duration = 10.0", "duration = [10.0]"), "duration",
                             ("must be a number, got array [10.0]",)),
    "date for float": Case(replace("duration = 10.0", "duration = 1979-05-27"), "duration",
                           ("must be a number, got date 1979-05-27",)),
    "scalar for table": Case(replace("seed = 0", "seed = 0\ngait = 1", replace(GAIT_TABLE, "")),
                             "gait", ("must be a table, got integer 1",)),
    "table for an array of tables": Case(replace("[[push]]", "[push]"), "push",
                                         ("must be an array, got a table",)),
    "array too short": Case(add("regeneration", "weights = [950, 5, 450, 0.1, 0.1]"),
                            "regeneration.weights", ("must have 6 elements, got 5",)),
    "array too long": Case(add("regeneration", "lower_bounds = [0.3, 0.6, 0.6, 0, 0]"),
                           "regeneration.lower_bounds", ("must have 4 elements, got 5",)),
    "direction of strings": Case(replace('"stance"', '["a", 1]'), "push.0.direction",
                                 ("[x, y] (two numbers)",)),
    # NaN and infinities, in the file and by --set
    "nan": Case(replace("duration = 10.0", "duration = nan"), "duration",
                ("must be a finite number, got float nan",)),
    "inf": Case(replace("step_time = 1.0", "step_time = inf"), "gait.step_time",
                ("must be a finite number, got float inf",)),
    "-inf in a push": Case(replace("force = 80.0", "force = -inf"), "push.0.force",
                           ("must be a finite number, got float -inf",)),
    "inf in an array": Case(add("regeneration", "weights = [950, 5, inf, 0.1, 0.1, 4.4]"),
                            "regeneration.weights", ("element 2 must be a finite number",)),
    "integer beyond the float range": Case(replace("duration = 10.0", "duration = 1" + "0" * 400),
                                           "duration", ("must be a finite number",)),
    "--set nan": Case(BASE, "gait.step_time", ("must be a finite number, got float nan",
                                               "(after --set gait.step_time=nan)"),
                      ("--set", "gait.step_time=nan")),
    "--set inf": Case(BASE, "push.0.force", ("finite", "(after --set push.0.force=inf)"),
                      ("--set", "push.0.force=inf")),
    "--set -inf": Case(BASE, "duration", ("finite",), ("--set", "duration=-inf")),
    # out of range
    "negative duration": Case(replace("duration = 10.0", "duration = -1.0"), "duration",
                              ("must be > 0.0", "got -1.0 s")),
    "zero duration": Case(replace("duration = 10.0", "duration = 0"), "duration",
                          ("must be > 0.0", "got 0.0 s")),
    "--set zero duration": Case(BASE, "duration", ("must be > 0.0", "(after --set duration=0)"),
                                ("--set", "duration=0")),
    "zero step time": Case(replace("step_time = 1.0", "step_time = 0.0"), "gait.step_time",
                           ("must be >= 0.3", "got 0.0 s")),
    "--set zero step time": Case(BASE, "gait.step_time", (">= 0.3",), ("--set", "gait.step_time=0")),
    "negative velocity": Case(replace("velocity = 0.0", "velocity = -0.1"), "gait.velocity",
                              (">= 0.0",)),
    "negative seed": Case(replace("seed = 0", "seed = -1"), "seed", (">= 0",)),
    "freeze time covers the swing": Case(add("regeneration", "freeze_time = 0.95"),
                                         "regeneration.freeze_time", ("swing time",)),
    "step widths crossed": Case(add("regeneration", "min_step_width = 0.2\nmax_step_width = 0.15"),
                                "regeneration.max_step_width",
                                ("must be > regeneration.min_step_width",)),
    "zero iteration limit": Case(add("regeneration", "max_iterations = 0"),
                                 "regeneration.max_iterations", (">= 1",)),
    # pushes that cannot happen or are ambiguous
    "push in a step that never comes": Case(replace("step = 4", "step = 50"), "push.0.step",
                                            ("push never happens", "step 50")),
    "--set push in a step that never comes": Case(BASE, "push.0.step", ("push never happens",),
                                                  ("--set", "push.0.step=50")),
    "push time after the end": Case(replace("step = 4\nphase = 0.3", "time = 12.0"),
                                    "push.0.time", ("push never happens", "duration 10.0 s")),
    "push time at the end": Case(replace("step = 4\nphase = 0.3", "time = 10.0"), "push.0.time",
                                 ("push never happens",)),
    "push longer than the run": Case(replace("duration = 0.1", "duration = 1e9"),
                                     "push.0.duration", ("longer than the run", "10.0 s")),
    "--set push longer than the run": Case(BASE, "push.0.duration", (
        "longer than the run", "(after --set push.0.duration=1e9)"),
        ("--set", "push.0.duration=1e9")),
    "push by time that extends past the end": Case(
        replace("step = 4\nphase = 0.3", "time = 9.95"), "push.0.duration",
        ("extends past the end of the run", "10.05")),
    "push shorter than a control tick": Case(replace("duration = 0.1", "duration = 1e-6"),
                                             "push.0.duration", ("sim.control_period",)),
    "push force beyond the robot": Case(replace("force = 80.0", "force = 1e9"), "push.0.force",
                                        ("<= 3000.0 N",)),
    # the robot's actuator variant
    "unknown actuator model": Case(BASE + '\n[robot]\nactuator = "hydraulic"\n', "robot.actuator",
                                   ("must be one of", "'motor'", "'servo'", "'hydraulic'")),
    "--set unknown springs": Case(BASE, "robot.springs", ("must be one of", "'locked'"),
                                  ("--set", "robot.springs=welded")),
    # values that make the run pointless or unbounded
    "duration in ms by mistake": Case(replace("duration = 10.0", "duration = 10000.0"),
                                      "duration", ("<= 3600.0 s",)),
    "standing time in ms by mistake": Case(add("gait", "standing_time = 1000000.0"),
                                           "gait.standing_time", ("<= 3600.0 s",)),
    "latency longer than a step": Case(add("regeneration", "latency = 1.5"),
                                       "regeneration.latency", ("< gait.step_time",)),
    "latency longer than the run": Case(add("regeneration", "latency = 1e9"),
                                        "regeneration.latency", ("<",)),
    "regeneration period longer than the run": Case(add("regeneration", "min_period = 20.0"),
                                                    "regeneration.min_period",
                                                    ("longer than the run", "10.0 s")),
    "blend longer than a step": Case(add("regeneration", "blend_time = 2.0"),
                                     "regeneration.blend_time", ("gait.step_time",)),
    "iteration limit unbounded": Case(add("regeneration", "max_iterations = 1000000000000"),
                                      "regeneration.max_iterations", ("<= 3000",)),
    "reference step time T_ref huge": Case(add("regeneration", "t_ref = 1e9"),
                                           "regeneration.t_ref", ("<= 3.0 s",)),
    "upper time bound huge": Case(add("regeneration", "upper_bounds = [1.5, 1e9, 1.5, 0.15]"),
                                  "regeneration.upper_bounds", ("element 1", "<= 3.0 s")),
    "velocity window longer than a step": Case(
        replace("[controller]\n", "[estimator]\nvelocity_window = 10000000\n\n[controller]\n"),
        "estimator.velocity_window",
                                               ("gait.step_time",)),
    "fall threshold above the standing pelvis": Case(add("fall", "pelvis_min_height = 0.5"),
                                                     "fall.pelvis_min_height", ("< 0.47 m",)),
    "push with both step and time": Case(replace("phase = 0.3", "phase = 0.3\ntime = 5.0"),
                                         "push.0", ("either step and phase or time, not both",)),
    "push with neither step nor time": Case(replace("step = 4\nphase = 0.3\n", ""), "push.0",
                                            ("give either step and phase or time",)),
    # files that are not scenario files
    "missing file": Case(None, None, ("no such file",), file="missing.toml"),
    "a directory as the file": Case(DIRECTORY, None, ("is a directory",), file="experiments"),
    "syntax error": Case(BROKEN_HEADER, None, (
        "invalid TOML: Expected ']' at the end of a table declaration",
        f"(at line {line_of(BROKEN_HEADER, '[gait')}, column 6)")),
    "unterminated string": Case(UNTERMINATED, None, ("invalid TOML", "(at line 1,")),
    "table declared twice": Case(BASE + "\n[gait]\nswing_height = 0.05\n", None,
                                 ("invalid TOML", "twice")),
    "non-UTF-8 byte": Case(replace("seed = 0", "seed = 0  # caf\xe9").encode("latin-1"), None,
                           ("not UTF-8 text: byte 0xe9 at line 3, column 16",)),
    "UTF-16 file": Case(BASE.encode("utf-16"), None, ("not UTF-8 text: byte 0xff at line 1",)),
    "NUL bytes": Case(b"\0" * 64, None, ("invalid TOML",)),
    "empty file": Case("", None, ("no keys (empty file?)",)),
    "comments only": Case("# name = 'x'\n\n", None, ("no keys (empty file?)",)),
    "huge file": Case(BASE + "#" * (1 << 20), None, ("larger than 1048576 bytes",)),
    "integer too long to parse": Case(replace("seed = 0", "seed = 1" + "0" * 5000), None,
                                      ("invalid TOML: Exceeds the limit (4300 digits)",)),
    "nesting too deep": Case(replace("seed = 0", "seed = " + "[" * 600 + "]" * 600), None,
                             ("nested too deeply",)),
    # bad --set
    "--set without =": Case(BASE, "--set", ("expected KEY=VALUE, got 'gait.step_time'",),
                            ("--set", "gait.step_time")),
    "--set without a key": Case(BASE, "--set", ("expected KEY=VALUE",), ("--set", "=3")),
    "--set with an empty key part": Case(BASE, "--set", ("malformed dotted key 'gait.'",),
                                         ("--set", "gait.=1")),
    "--set unknown dotted key": Case(BASE, "gait.stepsize", (
        "unknown key", "in --set gait.stepsize=1"), ("--set", "gait.stepsize=1")),
    "--set unknown table": Case(BASE, "walk", ("unknown key",), ("--set", "walk.speed=1")),
    "--set push index out of range": Case(BASE, "push.5", (
        "no such entry (the file has 1 [[push]] table(s), indexed from 0)",),
        ("--set", "push.5.force=90")),
    "--set push index not a number": Case(BASE, "push.x", ("no such entry",),
                                          ("--set", "push.x.force=90")),
    "--set negative push index": Case(BASE, "push.-1", ("no such entry",),
                                      ("--set", "push.-1.force=90")),
    "--set an array element": Case(BASE, "regeneration.weights", ("set it whole",),
                                   ("--set", "regeneration.weights.0=1")),
    "--set below a value": Case(BASE, "duration", ("is a value, not a table",),
                                ("--set", "duration.x=1")),
    "--set bad value": Case(BASE, "gait.step_time", (
        "must be a number, got string 'fast'", "(after --set gait.step_time=fast)"),
        ("--set", "gait.step_time=fast")),
    "--set number for bool": Case(BASE, "controller.feedback", ("true or false",),
                                  ("--set", "controller.feedback=1")),
    "--set value with a newline": Case(BASE, "gait.step_time", ("'1\\n2'",),
                                       ("--set", "gait.step_time=1\n2")),
    "--set after a good --set": Case(BASE, "gait.step_time", ("(after --set gait.step_time=0)",),
                                     ("--set", "gait.velocity=0.04", "--set", "gait.step_time=0")),
}

OUT_MODES = ["default-out", "new-out", "existing-out"]


class FakeExperiment:
    """Stands in for gaitregen.experiment; no case may reach it."""

    def __init__(self):
        self.calls = []

    def run_experiment(self, scenario, out_dir, progress=None):
        self.calls.append((scenario, out_dir))
        return {"fell": False, "steps": [], "sim_time": scenario.duration, "wall_time": 1.0}


@pytest.fixture
def experiment(monkeypatch):
    fake = FakeExperiment()
    module = types.ModuleType("gaitregen.experiment")
    module.run_experiment = fake.run_experiment
    monkeypatch.setitem(sys.modules, "gaitregen.experiment", module)
    return fake


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    """Working directory with an earlier run's directory ``keep/`` holding one file."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "keep").mkdir()
    (tmp_path / "keep" / "notes.txt").write_text("earlier run\n")
    return tmp_path


def prepare(workdir, case):
    """Create the case's scenario file; return the command line after ``gaitregen``."""
    path = workdir / case.file
    if isinstance(case.content, str):
        path.write_text(case.content, encoding="utf-8")
    elif isinstance(case.content, bytes):
        path.write_bytes(case.content)
    elif case.content is DIRECTORY:
        path.mkdir()
    return ["run", case.file, *case.args]


def snapshot(root):
    """Every path under root with the bytes of each file."""
    return {str(p.relative_to(root)): p.read_bytes() if p.is_file() else None
            for p in sorted(root.rglob("*"))}


def check_error_line(err, case):
    assert "Traceback" not in err, err
    assert err.endswith("\n") and err.count("\n") == 1 and len(err.splitlines()) == 1, repr(err)
    prefix = f"gaitregen: error: {case.file}: "
    assert err.startswith(prefix), err
    rest = err[len(prefix):].rstrip("\n")
    if case.key is not None:
        assert rest.startswith(f"{case.key}: "), err
        rest = rest[len(case.key) + 2:]
    for fragment in case.problem:
        assert fragment in rest, err


def test_the_base_scenario_is_accepted(workdir, experiment, capsys):
    """Control: BASE itself passes, so each case fails because of its own change."""
    (workdir / SCENARIO).write_text(BASE)
    (workdir / "second.toml").write_text(BASE + SECOND_PUSH)
    assert main(["run", SCENARIO, "--out", "out/a"]) == 0, capsys.readouterr().err
    assert main(["run", "second.toml", "--out", "out/b", "--set", "push.1.force=60",
                 "--set", "gait.step_time=0.9"]) == 0, capsys.readouterr().err
    assert [str(out_dir) for _, out_dir in experiment.calls] == ["out/a", "out/b"]
    assert experiment.calls[1][0].pushes[1].force == 60.0


@pytest.mark.parametrize("out_mode", OUT_MODES)
@pytest.mark.parametrize("name", CASES)
def test_bad_input(workdir, experiment, capsys, name, out_mode):
    case = CASES[name]
    argv = prepare(workdir, case)
    argv += {"default-out": [], "new-out": ["--out", "out/run1"], "existing-out": ["--out", "keep"]
             }[out_mode]
    before = snapshot(workdir)
    code = main(argv)
    out, err = capsys.readouterr()
    assert code == 2, err
    check_error_line(err, case)
    assert out == ""
    assert snapshot(workdir) == before  # no runs/, no out/, keep/notes.txt untouched
    assert experiment.calls == []


SUBPROCESS_CASES = ["syntax error", "non-UTF-8 byte", "--set nan", "unknown key in [[push]]",
                    "missing file", "a directory as the file", "integer beyond the float range",
                    "nesting too deep", "--set push index out of range"]


@pytest.mark.parametrize("name", SUBPROCESS_CASES)
def test_bad_input_in_a_real_process(workdir, name):
    case = CASES[name]
    argv = prepare(workdir, case) + ["--out", "out/run1"]
    before = snapshot(workdir)
    result = subprocess.run([sys.executable, "-m", "gaitregen.cli", *argv], cwd=workdir,
                            capture_output=True, text=True, timeout=120, check=False)
    assert result.returncode == 2, result.stderr
    check_error_line(result.stderr, case)
    assert result.stdout == ""
    assert snapshot(workdir) == before


# Bad input only the gait plan shows (gaitregen.scenario.plan, checked by the real experiment
# after planning, before anything is written). BASE's 10 s run plans 7 steps, step 1 lifting off
# at 1.5 s (gaitregen.pattern's timeline); the load-time estimate max_step_index allows 8.
PLAN_CASES = {
    "push in the step after the last planned one": Case(
        replace("step = 4", "step = 8"), "push.0.step", ("push never happens", "7 steps")),
    "push by step that extends past the end": Case(
        replace("step = 4\nphase = 0.3\nforce = 80.0\nduration = 0.1",
                "step = 7\nphase = 0.9\nforce = 80.0\nduration = 1.7"),
        "push.0.duration", ("extends past the end of the run", "step 7", "10.1")),
}


@pytest.mark.parametrize("out_mode", ["default-out", "new-out"])  # keep/ is refused earlier
@pytest.mark.parametrize("name", PLAN_CASES)
def test_bad_input_seen_by_the_plan(workdir, capsys, name, out_mode):
    """The real experiment (no fake): refused after planning, with nothing written."""
    case = PLAN_CASES[name]
    argv = prepare(workdir, case) + {"default-out": [], "new-out": ["--out", "out/run1"]
                                     }[out_mode]
    before = snapshot(workdir)
    code = main(argv)
    out, err = capsys.readouterr()
    assert code == 2, err
    check_error_line(err, case)
    assert out == ""
    assert snapshot(workdir) == before
