"""Unpushed stepping in place (experiments/com_feedback.toml), closed loop: the COM estimate
against the simulator's true COM, and an unpushed run with regeneration on left alone.

The true COM is MuJoCo's ``d.subtree_com[pelvis]``; the run compares it with the pattern's
quantities directly (experiment.py: ``com_true[:2] - ref.com_in_world[:2]``, the pattern's world
frame being the simulator's at the start), and so do these tests.
"""

from __future__ import annotations

import numpy as np
import pytest

from gaitregen.estimator import MIN_SUPPORT_FORCE
from gaitregen.experiment import run_experiment
from gaitregen.model import SIDES
from gaitregen.scenario import load_scenario

from conftest import EXPERIMENTS

pytestmark = pytest.mark.slow

BIAS_RUN = 5.0   # [s] 1 s standing, the weight shift, then about three steps


@pytest.fixture(scope="module")
def estimate_and_truth(tmp_path_factory):
    """Every reference period (10 ms) of BIAS_RUN s of com_feedback: time [s], the support
    ("double" / "single", from the vertical forces as the estimator classes them), estimate
    - true COM (3,) [m], and the part of it the reference feet explain: the load-weighted
    (reference ankle - true ankle) (3,) [m], the estimator's blend."""
    robot_ids = {}
    rows = []

    def hook(state, loop):
        d = loop.d
        if not robot_ids:
            robot = loop.config.robot
            robot_ids.update(pelvis=robot.pelvis_body_id, feet=robot.foot_body_id)
        true_com = d.subtree_com[robot_ids["pelvis"]]
        forces = np.maximum(state.foot_force, 0.0)
        loaded = forces > MIN_SUPPORT_FORCE
        if not loaded.any():
            return None
        shares = loaded * forces / (loaded * forces).sum()
        reference = np.array([state.reference.l_ankle_in_world, state.reference.r_ankle_in_world])
        true_ankles = np.array([d.xpos[robot_ids["feet"][s]] for s in SIDES])
        rows.append((state.time, "double" if loaded.all() else "single",
                     state.estimate.position_in_world - true_com,
                     shares @ (reference - true_ankles)))
        return None

    scenario = load_scenario(EXPERIMENTS / "com_feedback.toml", [f"duration={BIAS_RUN}"])
    summary = run_experiment(scenario, tmp_path_factory.mktemp("bias"), state_hook=hook)
    assert not summary["fell"]
    return rows


def _errors(rows, support, corrected=False):
    return np.array([error - feet if corrected else error
                     for _, phase, error, feet in rows if phase == support])


# [m] per axis (x, y, z). Measured in this run (seed 0, the default robot: motor model, springs
# locked): |mean| (0.28, 1.69, 0.85) mm in single support, (0.16, 1.77, 0.57) mm in double; max
# |error| (1.01, 3.66, 0.88) mm and (1.40, 4.05, 0.82) mm. Bounds: 1.5 times the measured value,
# at least 0.5 mm, rounded up to 0.1 mm.
MEAN_BOUND = {"single": [0.0005, 0.0026, 0.0013], "double": [0.0005, 0.0027, 0.0009]}
MAX_BOUND = {"single": [0.0016, 0.0055, 0.0014], "double": [0.0021, 0.0061, 0.0013]}
# [m] the error less the reference feet's offset: measured max (0.005, 0.24, 0.014) mm single,
# (0.011, 0.27, 0.010) mm double; bound 0.5 mm (about twice the largest).
RESIDUAL_BOUND = 0.0005


@pytest.mark.parametrize("support", ["single", "double"])
def test_com_estimate_bias_against_the_true_com(estimate_and_truth, support):
    """The estimate minus MuJoCo's COM, per support phase, over BIAS_RUN s: its mean (the bias)
    and its largest value within MEAN_BOUND / MAX_BOUND (measured values beside them). Most of it
    is lateral (y): the feet land off their references, and the estimator, which places the COM
    from the *reference* ankles (paper Sec. III-A), cannot see it (next test)."""
    errors = _errors(estimate_and_truth, support)
    assert len(errors) > 100, "too few samples in this support phase"
    mean, worst = errors.mean(axis=0), np.abs(errors).max(axis=0)
    assert np.all(np.abs(mean) <= MEAN_BOUND[support]), mean
    assert np.all(worst <= MAX_BOUND[support]), worst


@pytest.mark.parametrize("support", ["single", "double"])
def test_com_estimate_error_is_where_the_reference_feet_are_not(estimate_and_truth, support):
    """Less the reference feet's offset from the true ones (blended by load, as the estimator
    does), the estimate is the true COM to RESIDUAL_BOUND: the kinematics, the IMU and the load
    blending add almost nothing; the bias above is the feet's."""
    residual = np.abs(_errors(estimate_and_truth, support, corrected=True)).max(axis=0)
    assert np.all(residual <= RESIDUAL_BOUND), residual


UNPUSHED_RUN = 15.0   # [s] about thirteen steps


def _unpushed(tmp_path_factory, overrides=()):
    scenario = load_scenario(EXPERIMENTS / "com_feedback.toml",
                             [f"duration={UNPUSHED_RUN}", "controller.regeneration=true",
                              *overrides])
    assert not scenario.pushes
    return scenario, run_experiment(scenario, tmp_path_factory.mktemp("unpushed"))


def _check_left_alone(scenario, summary):
    """No com_error regeneration switched the pattern (a successful one always does,
    experiment.py), every step planned and measured as commanded, no fall."""
    commanded = scenario.gait.step_time
    switched = [(r["time"], r["T"]) for r in summary["regenerations"]
                if r["reason"] == "com_error" and r["status"] == "ok"]
    assert switched == []
    steps = summary["steps"]
    assert len(steps) == summary["planned_steps"] >= 10   # every planned step taken
    assert [s["planned_duration"] for s in steps] == [commanded] * len(steps)
    # measured step durations: foot exchanges as the force sensors see them (contacts.py);
    # measured spread 0.941-1.031 s with this seed; bound 0.08 s
    durations = [s["duration"] for s in steps]
    assert max(abs(d - commanded) for d in durations) <= 0.08, durations
    assert not summary["fell"], (summary["fall_time"], summary["fall_reason"])


def test_unpushed_stepping_with_regeneration_is_left_alone(tmp_path_factory):
    """com_feedback with regeneration on and no push, sagittal re-planning on (the default):
    no step re-timed, no com_error regeneration switching the pattern, every step as commanded.

    The sagittal error the trigger sees is the DCM deviation beyond what the stance sole holds
    (``regeneration.sagittal_deviation = "sole"``, the default); measured: no regeneration at
    all in 30 s. With ``"raw"`` (the paper's position error) this failed as a strict xfail: the
    ordinary +-13 mm sagittal error passed the 0.01 m trigger at 3.66 s, 14 com_error
    regenerations switched the pattern (steps 3-11 re-planned to 0.31-1.19 s) and the robot fell
    at 9.16 s (measured on the servo model with free springs)."""
    scenario, summary = _unpushed(tmp_path_factory)
    assert scenario.regeneration.sagittal and scenario.regeneration.sagittal_deviation == "sole"
    _check_left_alone(scenario, summary)


def test_unpushed_stepping_with_lateral_regeneration_is_left_alone(tmp_path_factory):
    """The same with push_stepping.toml's setting, sagittal references kept (paper IV-B): the
    COM error the trigger sees is the lateral one, and nothing is re-timed (measured: no
    regeneration at all in 15 s)."""
    _check_left_alone(*_unpushed(tmp_path_factory, ["regeneration.sagittal=false"]))
