"""_pattern.c: a regenerated pattern's feet and motion in two calls, the floats of numpy and the
kernels called one at a time (gaitregen/pattern_kernel.py)."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest

from gaitregen import pattern_kernel
from gaitregen.errors import GaitregenError
from gaitregen.experiment import build_planner, build_regenerator
from gaitregen.pattern import (
    Footstep,
    _correct_multibody_zmp,
    _match_multibody_com,
    ankle_trajectories,
    support_phases,
)
from gaitregen.scenario import load_scenario
from conftest import EXPERIMENTS

pytestmark = pytest.mark.skipif(pattern_kernel._load_kernel() is None,
                                reason="no C compiler for _pattern.c")

FIELDS = ("time", "com_in_world", "com_velocity_in_world", "zmp_reference_in_world",
          "pelvis_in_world", "l_ankle_in_world", "r_ankle_in_world", "support")


def _numpy_pow_is_libm() -> bool:
    """Whether numpy's x**3 is libm's pow here (not SVML's, as on some AVX-512 machines)."""
    x = np.random.default_rng(0).uniform(0.0, 1.0, 4096)
    return all(float(a) == math.pow(float(b), 3.0) for a, b in zip(x**3, x))


def _same(a, b):
    """Equal floats, or where numpy's pow is not libm's within a few units in the last place."""
    if _numpy_pow_is_libm():
        np.testing.assert_array_equal(a, b)
    else:
        np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-15)


@pytest.fixture(scope="module")
def planner(robot):
    scenario = load_scenario(EXPERIMENTS / "push_stepping.toml")
    return scenario, *build_planner(robot, scenario)


def _pushed_regenerations(planner):
    """(regenerator, new pattern) for pushes at many times and phases (mid-swing too)."""
    scenario, pattern, multibody, preview = planner
    out = []
    for k, t in enumerate(np.arange(2.55, 9.0, 0.11)):
        regenerator = build_regenerator(scenario, pattern, multibody, preview)
        s = pattern.sample(float(t))
        velocity = np.array(s.com_velocity_in_world)
        velocity[:2] += (0.04 * math.cos(k), 0.08 * (-1) ** k)
        outcome = regenerator.regenerate(float(t), pattern, np.array(s.com_in_world), velocity)
        out.append(None if outcome is None else outcome.pattern)
    return out


def test_regenerated_patterns_are_those_of_the_stages_called_one_at_a_time(planner,
                                                                          monkeypatch):
    calls = {"feet": [], "motion": []}
    for name in ("feet_and_support", "motion"):
        real = getattr(pattern_kernel, name)

        def recorded(*args, real=real, name=name):
            result = real(*args)
            calls["feet" if name == "feet_and_support" else "motion"].append(result is not None)
            return result
        monkeypatch.setattr(pattern_kernel, name, recorded)
    compiled = _pushed_regenerations(planner)
    assert calls["feet"] and all(calls["feet"]) and all(calls["motion"])
    monkeypatch.setattr(pattern_kernel, "_kernel_if_compiled", lambda: None)
    reference = _pushed_regenerations(planner)
    built = [(a, b) for a, b in zip(compiled, reference) if a is not None or b is not None]
    assert len(built) >= 12
    mid_swing = 0
    for a, b in built:
        assert a is not None and b is not None
        assert a.footsteps == b.footsteps
        mid_swing += a.footsteps[0].start_time < a.time[0] if a.footsteps else 0
        for name in FIELDS:
            _same(getattr(a, name), getattr(b, name))
        # the deferred multi-body COM and ZMP of the final motion, when asked
        np.testing.assert_array_equal(a.multibody_zmp_in_world, b.multibody_zmp_in_world)
    assert mid_swing >= 3


def _steps(*rows):
    return [Footstep(i + 1, foot, start, swing + 0.1, swing, landing)
            for i, (foot, start, swing, landing) in enumerate(rows)]


@pytest.mark.parametrize("case", ["walk", "in_air", "overlap", "negative", "none", "late"])
def test_feet_and_support_are_numpys(planner, case):
    params = planner[1].parameters
    time = 1.0 + np.arange(301) * 0.01
    ankles = {"left": np.array([0.0, 0.08, params.ankle_height]),
              "right": np.array([0.02, -0.07, params.ankle_height + 0.01])}
    steps = {
        "walk": _steps(("left", 1.2, 0.6, (0.1, 0.09)), ("right", 1.9, 0.6, (0.2, -0.08)),
                       ("left", 2.6, 0.7, (0.25, 0.1))),
        "in_air": _steps(("right", 0.7, 0.6, (0.1, -0.09)), ("left", 1.5, 0.6, (0.2, 0.08))),
        "overlap": _steps(("left", 1.2, 0.6, (0.1, 0.09)), ("left", 1.5, 0.6, (0.3, 0.12))),
        "negative": _steps(("left", 1.5, -0.2, (0.1, 0.09)), ("right", 2.0, 0.5, (0.1, -0.1))),
        "none": [],
        "late": _steps(("left", 1.2, 0.6, (0.1, 0.09)), ("right", 4.5, 0.5, (0.1, -0.1))),
    }[case]
    result = pattern_kernel.feet_and_support(params, steps, time, ankles, 0.35)
    if case == "late":   # a lift-off after the last sample: numpy's path raises, so it runs
        assert result is None
        with pytest.raises(IndexError):
            ankle_trajectories(params, steps, time, ankles, 0.35)
        return
    left, right, support = result
    expected = ankle_trajectories(params, steps, time, ankles, 0.35)
    _same(left, expected[0])
    _same(right, expected[1])
    np.testing.assert_array_equal(support, support_phases(steps, time))
    assert support.dtype == np.int8


def _motion_inputs(planner):
    """A regeneration's inputs to the motion: the pattern's ZMP reference and ankles from 4 s on,
    a pushed COM state."""
    _, pattern, multibody, preview = planner
    start = round((4.0 - pattern.time[0]) / pattern.dt)
    zmp = np.ascontiguousarray(pattern.zmp_reference_in_world[start:])
    left = np.ascontiguousarray(pattern.l_ankle_in_world[start:])
    right = np.ascontiguousarray(pattern.r_ankle_in_world[start:])
    s = pattern.sample(float(pattern.time[start]))
    position = np.array(s.com_in_world[:2])
    velocity = np.array(s.com_velocity_in_world[:2]) + (0.02, 0.12)
    accel = (position - zmp[0]) * 9.81 / pattern.parameters.com_height
    offset = np.array(s.pelvis_in_world[:2]) - np.array(s.com_in_world[:2])
    return multibody, preview, zmp, np.stack([position, velocity, accel], axis=1), offset, left, right


def _stages(multibody, preview, zmp, initial, offset, left, right, params, passes, iterations):
    cart = preview.track(zmp, initial_position=initial[:, 0], initial_velocity=initial[:, 1],
                         initial_acceleration=initial[:, 2])
    pelvis = np.empty((zmp.shape[0], 3))
    pelvis[:, :2] = cart.position + offset
    pelvis[:, 2] = params.pelvis_height
    pelvis, sensitivity = _match_multibody_com(multibody, cart.position, pelvis, left, right,
                                               max_iterations=iterations)
    pelvis, _ = _correct_multibody_zmp(multibody, preview, zmp, pelvis, left, right,
                                       sensitivity, passes, defer_final=True)
    return cart, pelvis


@pytest.mark.parametrize("passes, iterations", [(1, 10), (2, 10), (3, 10), (2, 1)])
def test_motion_is_the_stages_one_call_at_a_time(planner, monkeypatch, caplog, passes,
                                                 iterations):
    params = planner[1].parameters
    multibody, preview, zmp, initial, offset, left, right = _motion_inputs(planner)
    monkeypatch.setattr(pattern_kernel, "MATCH_ITERATIONS", iterations)
    with caplog.at_level(logging.WARNING, logger="gaitregen"):
        com, com_velocity, pelvis = pattern_kernel.motion(
            multibody, preview, zmp, initial, offset, params.pelvis_height, params.com_height,
            left, right, passes)
        compiled_log = [r.getMessage() for r in caplog.records]
        caplog.clear()
        cart, expected = _stages(multibody, preview, zmp, initial, offset, left, right, params,
                                 passes, iterations)
        numpy_log = [r.getMessage() for r in caplog.records]
    np.testing.assert_array_equal(com[:, :2], cart.position)
    np.testing.assert_array_equal(com[:, 2], params.com_height)
    np.testing.assert_array_equal(com_velocity[:, :2], cart.velocity)
    np.testing.assert_array_equal(com_velocity[:, 2], 0.0)
    np.testing.assert_array_equal(pelvis, expected)
    assert compiled_log == numpy_log
    assert bool(numpy_log) == (iterations == 1)   # one chord iteration does not reach 1 um


def test_motion_raises_as_the_stages_do(planner):
    params = planner[1].parameters
    multibody, preview, zmp, initial, offset, left, right = _motion_inputs(planner)
    zmp = zmp.copy()
    zmp[7, 1] = np.nan
    with pytest.raises(GaitregenError, match="zmp_reference contains non-finite values"):
        pattern_kernel.motion(multibody, preview, zmp, initial, offset, params.pelvis_height,
                              params.com_height, left, right, 2)
    with pytest.raises(GaitregenError, match="zmp_reference contains non-finite values"):
        preview.track(zmp)
    # an ankle that is not finite: the COM is not, nor the sensitivity of stage 2
    zmp = np.ascontiguousarray(_motion_inputs(planner)[2])
    left = left.copy()
    left[50:60, 2] = np.nan
    with pytest.raises(GaitregenError, match="barely follows") as compiled:
        pattern_kernel.motion(multibody, preview, zmp, initial, offset, params.pelvis_height,
                              params.com_height, left, right, 2)
    with pytest.raises(GaitregenError, match="barely follows") as stages:
        _stages(multibody, preview, zmp, initial, offset, left, right, params, 2, 10)
    assert str(compiled.value) == str(stages.value)


def test_without_the_kernel_the_numpy_path_runs(planner, monkeypatch):
    params = planner[1].parameters
    multibody, preview, zmp, initial, offset, left, right = _motion_inputs(planner)
    args = (multibody, preview, zmp, initial, offset, params.pelvis_height, params.com_height,
            left, right)
    assert pattern_kernel.motion(*args, 0) is None   # no stage 3: nothing to defer
    monkeypatch.setenv("GAITREGEN_BACKEND", "python")
    assert pattern_kernel.motion(*args, 2) is None
    assert pattern_kernel.feet_and_support(params, [], np.arange(5) * 0.01,
                                           {"left": left[0], "right": right[0]}) is None
