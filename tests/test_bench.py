"""The solver benchmark (gaitregen bench's "solver" object) on sampled
states of the paper's problem."""

import numpy as np
import pytest

from gaitregen.bench import COST_FLOOR, benchmark_solvers, relative_cost_gap, sample_states
from gaitregen.optimizer import OptimizerSettings, StepOptimizer


@pytest.fixture(scope="module")
def paper():
    """Exactly the paper's problem: no width constraints."""
    return StepOptimizer(OptimizerSettings.paper())


def test_benchmark_reports_specs_solver_object(paper):
    result = benchmark_solvers(paper, sample_states(30, np.random.default_rng(5)))
    assert result["states"] == 30
    assert result["reference"]["name"] == "ipopt"
    assert result["fast"]["name"] == paper.fast_name
    for key in ("reference", "fast"):
        assert 0.0 < result[key]["median_ms"] <= result[key]["p99_ms"]
    assert result["speedup_median"] == pytest.approx(
        result["reference"]["median_ms"] / result["fast"]["median_ms"])
    assert result["fast_failures"] == 0 and result["reference_failures"] == 0
    assert result["max_rel_cost_gap"] <= 1e-6
    assert result["width_limits_m"] == [None, None]


def test_relative_cost_gap_definition():
    assert relative_cost_gap(2.0, 1.0) == pytest.approx(1.0)
    assert relative_cost_gap(1.0, 2.0) == pytest.approx(-0.5)
    # near-zero optimum: measured against the floor, not against ~0
    assert relative_cost_gap(2e-15, 1e-15) == pytest.approx(1e-15 / COST_FLOOR)


def test_the_estimator_cost_bench_pairs_the_two_estimators():
    from gaitregen import bench

    result = bench.bench_estimator_cost(repeats=1, duration=0.3)
    assert result["repeats"] == 1 and len(result["ratios"]) == len(result["cpu_ratios"]) == 1
    assert result["realtime_factor_kryczka2015"] > 0.0 and result["realtime_factor_kalman"] > 0.0
    assert abs(result["cost"] - (1.0 - result["ratios"][0])) < 1e-3   # ratios kept to 4 digits
    assert "estimator com_feedback" in bench.format_table({"estimator": result})
