"""Scenario loading: defaults, overrides, and one clear error per kind of bad input."""

import dataclasses
import textwrap

import pytest

from gaitregen.errors import ScenarioError
from gaitregen.scenario import (
    ControllerConfig,
    GaitConfig,
    PushConfig,
    RegenerationConfig,
    Scenario,
    load_scenario,
    max_step_index,
)

MINIMAL = """\
name = "demo"
duration = 20.0
seed = 0

[controller]
feedback = true
regeneration = true
"""

WITH_PUSH = MINIMAL + """
[[push]]
step = 4
phase = 0.3
force = 80.0
duration = 0.1
direction = "stance"
"""


def write(tmp_path, text, name="scenario.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def load_error(tmp_path, text, overrides=()):
    path = write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path, overrides)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"{path}: ")
    return info.value


def test_minimal_file_takes_code_defaults(tmp_path):
    scenario = load_scenario(write(tmp_path, MINIMAL))
    assert (scenario.name, scenario.duration, scenario.seed) == ("demo", 20.0, 0)
    assert scenario.gait == GaitConfig()
    assert scenario.regeneration == RegenerationConfig()
    assert scenario.controller == ControllerConfig(feedback=True, regeneration=True)
    assert scenario.controller.com_kp == 3.0 and scenario.controller.zmp_ki == 0.003
    assert scenario.pushes == ()


def test_provenance_is_kept(tmp_path):
    path = write(tmp_path, MINIMAL)
    scenario = load_scenario(str(path))
    assert scenario.source_path == str(path)
    assert scenario.source_text == MINIMAL


def test_int_accepted_for_float_and_converted(tmp_path):
    scenario = load_scenario(write(tmp_path, MINIMAL.replace("20.0", "20")))
    assert scenario.duration == 20.0 and isinstance(scenario.duration, float)


def test_push_fields_and_direction_vector(tmp_path):
    text = WITH_PUSH + '\n[[push]]\ntime = 7.5\nforce = 50\nduration = 0.2\n' \
        'direction = [1, -1]\nbody = "torso"\n'
    first, second = load_scenario(write(tmp_path, text)).pushes
    assert first == PushConfig(step=4, phase=0.3, force=80.0, duration=0.1, direction="stance")
    assert first.body == "pelvis"
    assert second.time == 7.5 and second.step is None
    assert second.direction == (1.0, -1.0) and second.body == "torso"


def test_overrides_are_applied_and_validated(tmp_path):
    path = write(tmp_path, WITH_PUSH)
    scenario = load_scenario(path, [
        "controller.feedback=false",
        "gait.step_time=0.8",
        "push.0.force=90",
        "push.0.direction=[1,0]",
        "regeneration.solver=ipopt",  # not TOML: taken as a plain string
        "seed = 7",
    ])
    assert scenario.controller.feedback is False
    assert scenario.gait.step_time == 0.8
    assert scenario.pushes[0].force == 90.0
    assert scenario.pushes[0].direction == (1.0, 0.0)
    assert scenario.regeneration.solver == "ipopt"
    assert scenario.seed == 7
    assert scenario.source_text == WITH_PUSH  # the file as written; to_toml() has the overrides


def test_override_creates_missing_table(tmp_path):
    scenario = load_scenario(write(tmp_path, MINIMAL), ["sim.reference_period=0.02"])
    assert scenario.sim.reference_period == 0.02


def test_override_can_replace_the_push_list(tmp_path):
    scenario = load_scenario(write(tmp_path, WITH_PUSH), ["push=[]"])
    assert scenario.pushes == ()


def test_to_toml_round_trips_with_overrides(tmp_path):
    scenario = load_scenario(write(tmp_path, WITH_PUSH), ["gait.velocity=0.04",
                                                          "push.0.direction=[0, -1]"])
    again = load_scenario(write(tmp_path, scenario.to_toml(), "effective.toml"))
    assert again == scenario
    assert "velocity = 0.04" in scenario.to_toml()


def test_max_step_index_estimate(tmp_path):
    scenario = load_scenario(write(tmp_path, MINIMAL))
    assert max_step_index(scenario) == 18  # floor((20 - 1 - 1) / 1)
    shorter = dataclasses.replace(scenario, gait=GaitConfig(step_time=0.8, standing_time=2.0))
    assert max_step_index(shorter) == 21  # floor(17 / 0.8)


def test_step_at_the_estimate_is_accepted(tmp_path):
    load_scenario(write(tmp_path, WITH_PUSH), ["push.0.step=18"])


def test_scenario_classes_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        GaitConfig().step_time = 2.0  # type: ignore[misc]
    assert Scenario.__dataclass_params__.frozen


# Every bad input: (file text, overrides, key the message must name, words it must contain).
BAD_INPUTS = {
    "unknown top-level key": ("durration = 3\n" + MINIMAL, [], "durration", "unknown key"),
    "unknown nested key": (MINIMAL + "[gait]\nstep_tme = 1.0\n", [], "gait.step_tme",
                           "did you mean 'step_time'"),
    "unknown push key": (WITH_PUSH + "forse = 3\n", [], "push.0.forse", "unknown key"),
    "missing name": (MINIMAL.replace('name = "demo"\n', ""), [], "name", "required"),
    "missing controller table": (MINIMAL.split("[controller]")[0], [], "controller",
                                 "required"),
    "missing controller.feedback": (MINIMAL.replace("feedback = true\n", ""), [],
                                    "controller.feedback", "required"),
    "bool as int": (MINIMAL.replace("feedback = true", "feedback = 1"), [],
                    "controller.feedback", "true or false"),
    "string for float": (MINIMAL.replace("20.0", '"20"'), [], "duration", "must be a number"),
    "bool for float": (MINIMAL.replace("20.0", "true"), [], "duration", "must be a number"),
    "float for int": (MINIMAL.replace("seed = 0", "seed = 1.5"), [], "seed", "integer"),
    "bool for int": (MINIMAL.replace("seed = 0", "seed = true"), [], "seed", "integer"),
    "table for value": (MINIMAL + "[gait]\nstep_time = {a = 1}\n", [], "gait.step_time",
                        "must be a number"),
    "value for table": (MINIMAL.replace("seed = 0", "seed = 0\ngait = 1"), [], "gait",
                        "must be a table"),
    "nan": (MINIMAL.replace("20.0", "nan"), [], "duration", "finite"),
    "inf in array": (MINIMAL + "[regeneration]\nweights = [950, 5, inf, 0.1, 0.1, 4.4]\n", [],
                     "regeneration.weights", "finite"),
    "negative duration": (MINIMAL.replace("20.0", "-1.0"), [], "duration", "> 0.0 s"),
    "negative seed": (MINIMAL.replace("seed = 0", "seed = -1"), [], "seed", ">= 0"),
    "bad name": (MINIMAL.replace('"demo"', '"../x"'), [], "name", "must match"),
    "velocity too high": (MINIMAL + "[gait]\nvelocity = 0.5\n", [], "gait.velocity", "<= 0.3"),
    "step time too short": (MINIMAL + "[gait]\nstep_time = 0.2\n", [], "gait.step_time",
                            ">= 0.3"),
    "double support too long": (MINIMAL + "[gait]\ndouble_support_time = 1.0\n", [],
                                "gait.double_support_time", "< gait.step_time"),
    "bad foot": (MINIMAL + '[gait]\nfirst_swing_foot = "up"\n', [], "gait.first_swing_foot",
                 "one of 'left', 'right'"),
    "zero window": (MINIMAL + "velocity_window = 0\n", [], "controller.velocity_window", ">= 1"),
    "bounds wrong length": (MINIMAL + "[regeneration]\nlower_bounds = [0.3, 0.6]\n", [],
                            "regeneration.lower_bounds", "4 elements"),
    "bounds crossed": (MINIMAL + "[regeneration]\nupper_bounds = [1.5, 0.5, 1.5, 0.15]\n", [],
                       "regeneration.upper_bounds", "element 1"),
    "zero time bound": (MINIMAL + "[regeneration]\nlower_bounds = [0, 0.6, 0.6, 0]\n", [],
                        "regeneration.lower_bounds", "> 0 s"),
    "negative weight": (MINIMAL + "[regeneration]\nweights = [950, 5, -1, 0.1, 0.1, 4.4]\n", [],
                        "regeneration.weights", ">= 0.0"),
    "bad solver": (MINIMAL + '[regeneration]\nsolver = "snopt"\n', [], "regeneration.solver",
                   "'fast', 'ipopt'"),
    "control period not a multiple": (MINIMAL + "[sim]\ncontrol_period = 0.0025\n", [],
                                      "sim.control_period", "whole multiple"),
    "reference period not a multiple": (MINIMAL + "[sim]\ncontrol_period = 0.002\n"
                                        "reference_period = 0.005\n", [],
                                        "sim.reference_period", "sim.control_period"),
    "tilt above 180": (MINIMAL + "[fall]\nmax_tilt_deg = 200\n", [], "fall.max_tilt_deg",
                       "<= 180.0 deg"),
    "push step never comes": (WITH_PUSH.replace("step = 4", "step = 30"), [], "push.0.step",
                              "never happens"),
    "push time after the end": (WITH_PUSH.replace("step = 4\nphase = 0.3", "time = 20.0"), [],
                                "push.0.time", "never happens"),
    "push with step and time": (WITH_PUSH.replace("phase = 0.3", "phase = 0.3\ntime = 5.0"), [],
                                "push.0", "not both"),
    "push with neither": (WITH_PUSH.replace("step = 4\nphase = 0.3\n", ""), [], "push.0",
                          "either"),
    "push step without phase": (WITH_PUSH.replace("phase = 0.3\n", ""), [], "push.0.phase",
                                "required with step"),
    "push phase of 1": (WITH_PUSH.replace("phase = 0.3", "phase = 1.0"), [], "push.0.phase",
                        "< 1.0"),
    "push step 0": (WITH_PUSH.replace("step = 4", "step = 0"), [], "push.0.step", ">= 1"),
    "push zero force": (WITH_PUSH.replace("force = 80.0", "force = 0.0"), [], "push.0.force",
                        "> 0.0 N"),
    "push missing duration": (WITH_PUSH.replace("duration = 0.1\n", ""), [], "push.0.duration",
                              "required"),
    "push bad direction word": (WITH_PUSH.replace('"stance"', '"inward"'), [],
                                "push.0.direction", "'stance'"),
    "push zero direction": (WITH_PUSH.replace('"stance"', "[0, 0.0]"), [], "push.0.direction",
                            "[0, 0]"),
    "push direction of 3": (WITH_PUSH.replace('"stance"', "[1, 0, 0]"), [], "push.0.direction",
                            "two numbers"),
    "push nan direction": (WITH_PUSH.replace('"stance"', "[nan, 1]"), [], "push.0.direction",
                           "finite"),
    "push bad body": (WITH_PUSH + 'body = "head"\n', [], "push.0.body", "'pelvis', 'torso'"),
    "push not a table": (MINIMAL.replace("seed = 0", "seed = 0\npush = [1]"), [], "push.0",
                         "must be a table"),
    "--set without =": (MINIMAL, ["gait.step_time"], "--set", "KEY=VALUE"),
    "--set empty key": (MINIMAL, ["=3"], "--set", "KEY=VALUE"),
    "--set unknown key": (MINIMAL, ["gait.stepsize=3"], "gait.stepsize", "unknown key"),
    "--set unknown table": (MINIMAL, ["walk.speed=3"], "walk", "unknown key"),
    "--set push out of range": (WITH_PUSH, ["push.5.force=90"], "push.5", "no such entry"),
    "--set push index not a number": (WITH_PUSH, ["push.first.force=90"], "push.first",
                                      "no such entry"),
    "--set below a value": (MINIMAL, ["duration.x=3"], "duration", "not a table"),
    "--set bad value": (MINIMAL, ["gait.step_time=fast"], "gait.step_time",
                        "after --set gait.step_time=fast"),
    "--set nan": (MINIMAL, ["duration=nan"], "duration", "finite"),
}


@pytest.mark.parametrize("case", BAD_INPUTS)
def test_bad_input_names_key_and_problem(tmp_path, case):
    text, overrides, key, words = BAD_INPUTS[case]
    error = load_error(tmp_path, text, overrides)
    assert error.key == key, str(error)
    assert words in error.problem, str(error)


def test_missing_file(tmp_path):
    path = tmp_path / "nope.toml"
    with pytest.raises(ScenarioError, match="nope.toml: no such file"):
        load_scenario(path)


def test_file_name_as_given(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    write(tmp_path, MINIMAL.replace("20.0", "-1.0"))
    with pytest.raises(ScenarioError) as info:
        load_scenario("scenario.toml")
    assert str(info.value).startswith("scenario.toml: duration: ")


def test_toml_syntax_error_gives_line(tmp_path):
    error = load_error(tmp_path, MINIMAL + "[gait\nvelocity = 0.1\n")
    assert "invalid TOML" in str(error) and "line 8" in str(error)


def test_not_utf8(tmp_path):
    path = tmp_path / "binary.toml"
    path.write_bytes(b'name = "\xff"\n')
    with pytest.raises(ScenarioError, match="not UTF-8"):
        load_scenario(path)


def test_directory_is_unreadable(tmp_path):
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path)
