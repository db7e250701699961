"""The estimator interface (``estimator.method``): the Kalman filter on a simulated LIP against the
paper's moving average, its leg odometry's rolling contact, plug-ins (the Python loop, one log
line; bad names: one line, nothing written), ``summary.json``'s estimate error, and the
covariances' derivation from the sensor model."""

from __future__ import annotations

import dataclasses
import logging
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from gaitregen.estimator import (
    ComEstimator,
    Estimator,
    EstimatorSetup,
    KalmanEstimator,
    build_estimator,
    kalman_noise,
)
from gaitregen.scenario import (
    EstimatorConfig,
    ScenarioError,
    SensorsConfig,
    check_estimator,
    load_scenario,
)

ROOT = Path(__file__).resolve().parent.parent
COM_HEIGHT = 0.524   # [m] the stepping pattern's LIP height (about; any positive height works)
DT = 0.001           # [s]


def _setup(robot, **config) -> EstimatorSetup:
    return EstimatorSetup(robot, DT, EstimatorConfig(**config), SensorsConfig(), COM_HEIGHT, 1.0)


def _lip_run(seconds: float, noise: float, seed: int = 0):
    """A LIP balanced by a capture-point ZMP law, pushed at 1 s (a velocity step of 0.2 m/s):
    per tick the true COM (x, y) [m], its velocity [m/s], the ZMP [m] and the COM measured with
    white noise of ``noise`` [m]. Integrated finely (10 substeps a tick)."""
    rng = np.random.default_rng(seed)
    omega = math.sqrt(9.81 / COM_HEIGHT)
    c, v = np.array([0.0, 0.01]), np.zeros(2)
    out = []
    for k in range(round(seconds / DT)):
        if k == round(1.0 / DT):
            v = v + np.array([0.05, 0.2])
        p = c + 1.5 * (v / omega) + 0.02 * np.array([0.0, math.sin(2 * math.pi * k * DT)])
        for _ in range(10):
            a = omega ** 2 * (c - p)
            c, v = c + v * DT / 10 + 0.5 * a * (DT / 10) ** 2, v + a * DT / 10
        out.append((c.copy(), v.copy(), p.copy(), c + rng.normal(0.0, noise, 2)))
    return out


def _drive(estimator: Estimator, run) -> np.ndarray:
    """The estimator's filter on the run's measured COM (ankles fixed at the pelvis's feet, one
    foot loaded, level): its velocity estimates (n, 2)."""
    estimator.ankles_from_pelvis = [[0.0, 0.07, -0.43], [0.0, -0.07, -0.43]]
    assert estimator.ankle_rotations == [[1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0]] * 2   # none computed
    estimator.cops = [(0.0, 0.0), None]
    estimator._weights = (1.0, 0.0)
    velocities = []
    for _, _, zmp, measured in run:
        position = (float(measured[0]), float(measured[1]), 0.5)
        estimator.com_from_pelvis = [position[0], position[1], 0.0]
        _, velocity = estimator.filter(position, (float(zmp[0]), float(zmp[1])))
        velocities.append(velocity[:2])
    return np.array(velocities)


def test_the_kalman_filter_tracks_a_pushed_lip_far_better_than_the_moving_average(robot):
    """Same measured COM (0.3 mm white noise, the sensor model's kinematic figure), same ZMP:
    the LIP filter's velocity error rms is about half the 30-sample average's away from the
    push, and smaller through it; without noise it lags little behind the push."""
    setup = _setup(robot, method="kalman")
    sigma = math.sqrt(kalman_noise(setup).kinematic)
    assert 2e-4 < sigma < 5e-4
    run = _lip_run(3.0, sigma)
    truth = np.array([v for _, v, _, _ in run])
    steady, overall = {}, {}
    for name in ("kalman", "kryczka2015"):
        estimator = build_estimator(_setup(robot, method=name))
        error = np.sum((_drive(estimator, run) - truth) ** 2, axis=1)
        steady[name] = float(np.sqrt(np.mean(error[round(1.5 / DT):])))
        overall[name] = float(np.sqrt(np.mean(error[200:])))
    assert steady["kalman"] < 0.6 * steady["kryczka2015"], steady
    assert overall["kalman"] < 0.75 * overall["kryczka2015"], overall
    assert steady["kryczka2015"] > 0.01, steady   # the average's noise: ~2 cm/s at 0.3 mm
    clean = _lip_run(3.0, 0.0)
    kalman = _drive(build_estimator(_setup(robot, method="kalman")), clean)
    after_push = slice(round(1.05 / DT), round(1.3 / DT))
    lag = np.abs(kalman[after_push] - np.array([v for _, v, _, _ in clean])[after_push]).max()
    assert lag < 0.02, lag


def test_the_odometry_carries_a_foot_rolling_about_its_edge(robot):
    """A stance foot that rolls by a small angle about its centre of pressure (the outer edge)
    moves its ankle by R k - k, k the ankle seen from that point: the odometry's increment."""
    estimator = KalmanEstimator.from_setup(_setup(robot, method="kalman"))
    relative = ((0.0, -0.07, 0.43), (0.0, 0.07, 0.43))
    identity = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0]
    angle = -0.01   # [rad] about x
    c, s = math.cos(angle), math.sin(angle)
    rolled = [1.0, 0, 0, 0, c, -s, 0, s, c]
    estimator._relative, estimator._rotations = relative, [identity, identity]
    estimator._weights = (1.0, 0.0)
    estimator.cops = [(0.01, 0.05), None]
    step = estimator._increment(relative, [rolled, identity])
    k = np.array([-0.01, -0.05, robot.description.ankle_height])
    expected = (np.array(rolled).reshape(3, 3) - np.eye(3)) @ k
    np.testing.assert_allclose(step, expected, atol=1e-15)
    assert step[1] > 0.0   # rolling outward (-x rotation of the left foot) carries it to +y
    estimator.cops = [None, None]   # no load measured on the foot: no roll counted
    assert estimator._increment(relative, [rolled, identity]) == (0.0, 0.0, 0.0)


def test_the_covariances_follow_the_sensor_model(robot):
    """kalman_noise's figures scale with the sensor figures they are derived from, and a
    quieter sensor model gives smaller ones (the derivation, not constants)."""
    base = kalman_noise(_setup(robot, method="kalman"))
    quiet = dataclasses.replace(_setup(robot, method="kalman"), sensors=SensorsConfig(
        imu_orientation_noise=0.0, encoder_quantum=0.0, encoder_noise=1e-4, gyro_bias_walk=0.0,
        gyro_noise_density=1e-4))
    low = kalman_noise(quiet)
    h = COM_HEIGHT - robot.description.ankle_height
    assert low.kinematic < base.kinematic
    assert low.tilt == pytest.approx((h * 1e-4) ** 2)
    assert base.landing == pytest.approx(0.005 ** 2) and base.landing_time == 1.0
    assert base.model == EstimatorConfig().kalman_model_noise


class Frozen(Estimator):
    """A plug-in: the kinematic COM, velocity zero (counts its calls)."""

    name = "frozen"
    calls = 0

    def filter(self, position, zmp):
        Frozen.calls += 1
        return tuple(position), (0.0, 0.0, 0.0)


class NoFilter(Estimator):
    """A subclass that implements neither filter nor update_floats."""


def test_a_plug_in_runs_on_the_python_loop_and_says_so_once(tmp_path, caplog):
    from gaitregen.experiment import run_experiment

    scenario = load_scenario(ROOT / "experiments" / "com_feedback.toml",
                             [f'estimator.method="{__name__}:Frozen"', "duration=0.5"])
    Frozen.calls = 0
    with caplog.at_level(logging.INFO, logger="gaitregen"):
        summary = run_experiment(scenario, tmp_path / "run")
    said = [r for r in caplog.records if "not a built-in: running the Python loop" in r.message]
    assert len(said) == 1, [r.message for r in caplog.records]
    assert summary["loop"] == "python" and summary["estimator"] == "frozen"
    assert Frozen.calls == round(0.5 / DT)   # every tick, never silently skipped


@pytest.mark.parametrize("spec,problem", [
    ("no_such_package.mod:Cls", "cannot import"),
    (f"{__name__}:Missing", "has no"),
    ("gaitregen.model:Robot", "not a subclass"),
    (f"{__name__}:NoFilter", "implements neither"),
])
def test_an_estimator_that_does_not_load_is_one_line_when_the_run_is_built(tmp_path, spec,
                                                                            problem):
    from gaitregen.experiment import run_experiment

    scenario = load_scenario(ROOT / "experiments" / "com_feedback.toml",
                             [f'estimator.method="{spec}"'])   # the form is right: loads
    assert "no_such_package" not in sys.modules
    with pytest.raises(ScenarioError, match=problem) as info:
        check_estimator(scenario)
    assert str(info.value).count("estimator.method") == 1 and "\n" not in str(info.value)
    out = tmp_path / "run"
    with pytest.raises(ScenarioError, match=problem):
        run_experiment(scenario, out)
    assert not out.exists()


@pytest.mark.parametrize("spec", ["nonsense", "a b:C", "module:", ":Class", "pkg.mod:Cls.attr"])
def test_a_malformed_estimator_name_fails_at_load(spec):
    with pytest.raises(ScenarioError, match="estimator.method") as info:
        load_scenario(ROOT / "experiments" / "com_feedback.toml", [f'estimator.method="{spec}"'])
    assert "package.module:Class" in str(info.value)


def test_the_summary_gives_each_estimators_error_against_the_true_com(tmp_path):
    """Both built-ins on the same noisy run: the error is recorded (rms <= max), the Kalman
    filter's velocity error well below the paper's average's, its position (the paper's
    kinematic COM, both anchor at the reference ankles) as good."""
    from gaitregen.experiment import run_experiment

    errors = {}
    for name in ("kryczka2015", "kalman"):
        scenario = load_scenario(ROOT / "experiments" / "com_feedback.toml",
                                 [f'estimator.method="{name}"', "duration=6.0",
                                  "sensors.noise=true", "seed=3"])
        summary = run_experiment(scenario, tmp_path / name)
        assert summary["estimator"] == name
        e = errors[name] = summary["estimate_error"]
        assert e["samples"] == 600
        assert 0.0 < e["position_rms"] <= e["position_max"] < 0.02
        assert 0.0 < e["velocity_rms"] <= e["velocity_max"]
    assert errors["kalman"]["velocity_rms"] < 0.6 * errors["kryczka2015"]["velocity_rms"], errors
    assert errors["kalman"]["position_rms"] < 2 * errors["kryczka2015"]["position_rms"], errors


def test_the_paper_estimator_is_the_default_and_keeps_its_window(robot):
    estimator = build_estimator(_setup(robot))
    assert type(estimator) is ComEstimator and estimator.name == "kryczka2015"
    assert build_estimator(_setup(robot, velocity_window=7)).velocity_window == 7
    kalman = build_estimator(_setup(robot, method="kalman", tilt_correction="kinematic"))
    assert type(kalman) is KalmanEstimator and kalman.tilt_gain > 0.0


@pytest.mark.slow
def test_same_seed_same_trace_with_the_kalman_filter(tmp_path):
    from gaitregen.experiment import run_experiment

    scenario = load_scenario(ROOT / "experiments" / "com_feedback.toml",
                             ['estimator.method="kalman"', "duration=3.0", "sensors.noise=true"])
    a, b = tmp_path / "a", tmp_path / "b"
    run_experiment(scenario, a)
    run_experiment(scenario, b)
    assert (a / "trace.mcap").read_bytes() == (b / "trace.mcap").read_bytes()
