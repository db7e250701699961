"""Regeneration optimizer (paper eqs. 1-14): eq. (7) against LIP integration, nominal timing
without disturbance, fast solver vs IPOPT, bounds and non-crossing constraints, failure handling."""

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from gaitregen.errors import GaitregenError
from gaitregen.lip import GRAVITY, lateral_limit_cycle, propagate, sagittal_steady_state
from gaitregen.bench import relative_cost_gap, sample_states
from gaitregen.optimizer import OptimizerSettings, RegenerationState, StepOptimizer
from gaitregen.scenario import RegenerationConfig

COM_HEIGHT = 0.5  # [m] close to COMAN's (models/coman_mjcf/README.md: 0.506 m walking posture)
STEP_WIDTH = 0.145  # [m] paper Sec. IV
STEP_TIME = 1.0  # [s] T_ref, paper Sec. II-B
SOLVERS = ("fast", "ipopt")


@pytest.fixture(scope="module")
def paper():
    """Exactly the paper's problem: no width constraints."""
    return StepOptimizer(OptimizerSettings.paper())


@pytest.fixture(scope="module")
def constrained():
    """The default problem: the paper's plus the non-crossing/reach constraints."""
    return StepOptimizer()


def nominal_state(elapsed, side=1, velocity=0.0, push=0.0, dy3=0.0, com_height=COM_HEIGHT):
    """The nominal gait (LIP limit cycle) ``elapsed`` [s] into a step, refs from the cycle, plus
    a lateral velocity jump ``push`` [m/s] toward the stance foot (negative: toward the swing
    side)."""
    foot, other = ("left", "right") if side == 1 else ("right", "left")
    y, yd = propagate(*lateral_limit_cycle(STEP_TIME, STEP_WIDTH, com_height, foot), elapsed,
                      com_height)
    _, yd3 = lateral_limit_cycle(STEP_TIME, STEP_WIDTH, com_height, other)
    length = velocity * STEP_TIME
    x_start, xd_start = sagittal_steady_state(STEP_TIME, length, com_height)
    x, xd = propagate(x_start, xd_start, elapsed, com_height)
    return RegenerationState(
        com_height=com_height, y0=float(y), yd0=float(yd + side * push), x0=float(x),
        xd0=float(xd), stance_y=side * STEP_WIDTH / 2, stance_side=side,
        y1_ref=side * STEP_WIDTH / 2, y2_ref=-side * STEP_WIDTH / 2, step_length_ref=length,
        xd2_ref=float(xd_start), yd3_ref=float(yd3), dy3=dy3,
        planned_remaining_time=STEP_TIME - elapsed,
    )


def integrate_lip(position, velocity, duration, com_height):
    """COM state after ``duration`` over a fixed point foot, by ODE integration (not closed form)."""
    k2 = com_height / GRAVITY
    result = solve_ivp(lambda t, s: [s[1], s[0] / k2], (0.0, duration), [position, velocity],
                       method="DOP853", rtol=1e-12, atol=1e-14)
    return result.y[0, -1], result.y[1, -1]


def within_bounds(solution, settings, tolerance=1e-9):
    v = np.array(solution.v)
    return bool(np.all(v >= np.array(settings.lower_bounds) - tolerance)
                and np.all(v <= np.array(settings.upper_bounds) + tolerance))


# -- the model ------------------------------------------------------------------------------------


def test_eq7_closed_form_is_the_literal_linear_system(paper):
    """The half-angle closed form used in the expression equals solving eq. (7)'s matrix."""
    rng = np.random.default_rng(3)
    for state in sample_states(20, rng):
        v = (rng.uniform(0.3, 1.5), rng.uniform(0.6, 1.5), rng.uniform(0.6, 1.5), 0.05)
        k = math.sqrt(state.com_height / GRAVITY)
        a0, b0, c0 = (math.cosh(v[0] / k), k * math.sinh(v[0] / k), math.sinh(v[0] / k) / k)
        a1, b1, c1 = (math.cosh(v[1] / k), k * math.sinh(v[1] / k), math.sinh(v[1] / k) / k)
        a2, b2, c2 = (math.cosh(v[2] / k), k * math.sinh(v[2] / k), math.sinh(v[2] / k) / k)
        yd1 = state.y0 * c0 + state.yd0 * a0
        matrix = np.array([[c1 * b2 + a1 - 1, a2 - 1], [c1 * a2, c2]])
        rhs = np.array([state.dy3 - yd1 * (b1 + a1 * b2), state.yd3_ref - yd1 * a1 * a2])
        expected = np.linalg.solve(matrix, rhs)
        values = paper.evaluate(state, v)
        assert (values["y1"], values["y2"]) == pytest.approx(tuple(expected), abs=1e-9)
        # eq. (8): the world COM at the first exchange, and the footstep it implies
        y1_world = state.stance_y + state.y0 * a0 + state.yd0 * b0
        assert values["foot1_y"] == pytest.approx(y1_world - expected[0], abs=1e-9)


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("push, dy3, velocity", [
    (-0.2, 0.0, 0.0),  # toward the swing side, stepping in place
    (0.05, 0.0, 0.04),  # toward the stance foot, walking (paper IV-C: 0.04 m/s)
    (-0.1, 0.03, 0.08),  # a lateral displacement over the two steps (dy3 != 0)
])
def test_footsteps_drive_the_lip_to_the_desired_state(paper, solver, push, dy3, velocity):
    """Eq. (7)'s footsteps and the optimised timing bring an integrated LIP, from the start state
    through the two steps, to 3y_w = 1y_w + dy3 with velocity 3yd, and eqs. (10)-(13) hold."""
    state = nominal_state(0.4, side=-1, velocity=velocity, push=push, dy3=dy3)
    solution = paper.solve(state, solver, warm_start=False)
    assert solution.success, solution.status
    t0, t1, t2 = solution.T
    h = state.com_height
    # lateral: present step over the stance ankle, then foot 1, then foot 2
    y_rel, yd = integrate_lip(state.y0, state.yd0, t0, h)
    y1_world = state.stance_y + y_rel
    assert y1_world - solution.foot1_y == pytest.approx(solution.y1, abs=1e-9)
    y_rel, yd = integrate_lip(y1_world - solution.foot1_y, yd, t1, h)
    y2_world = solution.foot1_y + y_rel
    assert y2_world - solution.foot2_y == pytest.approx(solution.y2, abs=1e-9)
    y_rel, yd = integrate_lip(y2_world - solution.foot2_y, yd, t2, h)
    assert solution.foot2_y + y_rel == pytest.approx(y1_world + dy3, abs=1e-8)
    assert yd == pytest.approx(state.yd3_ref, abs=1e-8)
    # sagittal: foot 1 is x_SL ahead of the stance ankle
    x_rel, xd = integrate_lip(state.x0, state.xd0, t0, h)
    x_rel, xd = integrate_lip(x_rel - solution.step_length, xd, t1, h)
    assert xd == pytest.approx(solution.xd2, abs=1e-8)


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("elapsed, side, velocity", [
    (0.3, 1, 0.0), (0.55, -1, 0.0), (0.2, 1, 0.04), (0.45, -1, 0.1),
])
def test_no_disturbance_gives_the_nominal_timing(paper, constrained, solver, elapsed, side,
                                                 velocity):
    state = nominal_state(elapsed, side=side, velocity=velocity)
    for optimizer in (paper, constrained):
        solution = optimizer.solve(state, solver, warm_start=False)
        assert solution.success, solution.status
        assert solution.T == pytest.approx((STEP_TIME - elapsed, STEP_TIME, STEP_TIME), abs=1e-5)
        assert solution.step_length == pytest.approx(velocity * STEP_TIME, abs=1e-6)
        assert solution.foot1_y == pytest.approx(-side * STEP_WIDTH / 2, abs=1e-6)
        assert solution.foot2_y == pytest.approx(side * STEP_WIDTH / 2, abs=1e-6)
        assert solution.cost < 1e-10


# -- the two solvers ------------------------------------------------------------------------------


def test_solvers_agree_on_the_papers_problem(paper):
    """Same optimum from the same start. Both are local solvers of a non-convex problem: on about
    1 state in 3000 (measured) one of them ends in a different local minimum, either way round."""
    states = sample_states(250, np.random.default_rng(11))
    different_minimum = 0
    for state in states:
        reference = paper.solve(state, "ipopt", warm_start=False)
        fast = paper.solve(state, "fast", warm_start=False)
        assert reference.success, reference.status
        assert fast.success, fast.status
        assert within_bounds(fast, paper.settings) and within_bounds(reference, paper.settings)
        if abs(relative_cost_gap(fast.cost, reference.cost)) > 1e-6:
            different_minimum += 1
            continue
        assert fast.v == pytest.approx(reference.v, abs=1e-5)
    assert different_minimum <= 2


def test_solvers_agree_with_width_constraints(constrained):
    """Same, with the constraints (which make the problem infeasible for many inward pushes)."""
    settings = constrained.settings
    states = sample_states(250, np.random.default_rng(12))
    both, fast_only_failed, infeasible, different_minimum = 0, 0, 0, 0
    for state in states:
        reference = constrained.solve(state, "ipopt", warm_start=False)
        fast = constrained.solve(state, "fast", warm_start=False)
        for solution in (reference, fast):
            if solution.success:
                widths = constrained.evaluate(state, solution.v)
                assert settings.min_width - 1e-8 <= widths["inner_width"] <= settings.max_width + 1e-8
                assert settings.min_width - 1e-8 <= widths["next_width"] <= settings.max_width + 1e-8
                assert within_bounds(solution, settings)
        if reference.success and fast.success:
            both += 1
            different_minimum += abs(relative_cost_gap(fast.cost, reference.cost)) > 1e-6
        elif reference.success:
            fast_only_failed += 1
        elif not fast.success:
            infeasible += 1
    assert both > 100 and infeasible > 30  # both kinds of state are in the sample
    # known limitation (module docstring): a degenerate QP can defeat the SQP; measured ~0.3 %
    assert fast_only_failed <= 0.01 * both
    assert different_minimum <= 0.01 * both


def test_compiled_and_virtual_machine_back_ends_agree(paper):
    vm = StepOptimizer(paper.settings, compile=False)
    assert vm.fast_backend == "CasADi VM"
    for state in sample_states(10, np.random.default_rng(8)):
        a = paper.solve(state, "fast", warm_start=False)
        b = vm.solve(state, "fast", warm_start=False)
        assert a.success and b.success
        assert a.v == pytest.approx(b.v, abs=1e-10)


def test_compiled_evaluate_gives_the_virtual_machines_floats(constrained):
    """evaluate() runs the report as generated C: the VM's numbers, float for float."""
    vm = StepOptimizer(constrained.settings, compile=False)
    rng = np.random.default_rng(11)
    for state in sample_states(20, rng):
        v = (rng.uniform(0.3, 1.5), rng.uniform(0.6, 1.4), rng.uniform(0.6, 1.4),
             rng.uniform(-0.1, 0.1))
        assert constrained.evaluate(state, v) == vm.evaluate(state, v)


def test_deterministic_and_warm_started(constrained):
    state = nominal_state(0.5, push=0.05)
    first = StepOptimizer(constrained.settings).solve(state)
    second = StepOptimizer(constrained.settings).solve(state)
    assert first.v == second.v and first.cost == second.cost
    optimizer = StepOptimizer(constrained.settings)
    optimizer.solve(state)
    # the previous solution is the start: the same state converges to the same point
    again = optimizer.solve(state)
    assert again.v == pytest.approx(first.v, abs=1e-9)
    # explicit start, no grid: from the solution itself the SQP stays there
    explicit = optimizer.solve(state, x0=first.v[:3])
    assert explicit.success and explicit.v == pytest.approx(first.v, abs=1e-9)


def test_initial_guess(constrained):
    settings = constrained.settings
    state = nominal_state(0.3, side=-1, push=-0.1)
    guess = constrained.initial_guess(state, warm_start=False)
    assert len(guess) == 4
    assert np.all(np.array(guess) >= settings.lower_bounds)
    assert np.all(np.array(guess) <= settings.upper_bounds)
    # the start improves on the default guess [remaining, T_ref, T_ref, optimal x_SL]
    default = constrained.cost(state, (0.7, STEP_TIME, STEP_TIME, guess[3]))
    assert constrained.cost(state, guess) <= default
    assert constrained.cost(state, guess) == pytest.approx(constrained.evaluate(state, guess)["cost"])


# -- constraints, pushes --------------------------------------------------------------------------


@pytest.mark.parametrize("solver", SOLVERS)
def test_solutions_respect_the_bounds(paper, solver):
    for state in sample_states(60, np.random.default_rng(21), max_push=0.4):
        solution = paper.solve(state, solver, warm_start=False)
        assert solution.success
        assert within_bounds(solution, paper.settings)


@pytest.mark.parametrize("solver", SOLVERS)
def test_feet_never_cross_on_strong_inward_pushes(paper, constrained, solver):
    """Inward pushes: where the paper's optimum crosses the legs, the constrained problem either
    keeps foot 1 min_width away from the stance foot or reports failure, never a crossing plan;
    and it fails only where the width constraints bite (where the paper's optimum satisfies them
    it is also the constrained problem's, so a failure there would be the solver's). Measured:
    26 of the 32 cases cross, and in each of them the constrained problem has no solution at all
    (IPOPT certifies it infeasible; the fast solver gives up on the same cases)."""
    settings = constrained.settings
    crossing = failed = 0
    for elapsed in (0.1, 0.3, 0.5, 0.7):
        for push in (0.05, 0.1, 0.2, 0.4):
            for side in (1, -1):
                state = nominal_state(elapsed, side=side, push=push)
                unconstrained = paper.solve(state, solver, warm_start=False)
                assert unconstrained.success
                free = paper.evaluate(state, unconstrained.v)
                if free["inner_width"] < settings.min_width:
                    crossing += 1
                solution = constrained.solve(state, solver, warm_start=False)
                if solution.success:
                    widths = constrained.evaluate(state, solution.v)
                    assert widths["inner_width"] >= settings.min_width - 1e-8
                    assert widths["next_width"] >= settings.min_width - 1e-8
                else:
                    failed += 1
                    case = (elapsed, push, side, solution.status)
                    assert not all(settings.min_width <= free[key] <= settings.max_width
                                   for key in ("inner_width", "next_width")), case
                    if solver == "ipopt":
                        assert solution.status == "Infeasible_Problem_Detected", case
    assert crossing >= 8  # the paper's problem does cross on these pushes
    assert failed == crossing   # a failure only where it crosses, and every crossing is infeasible


def test_width_constraint_active_when_it_matters(paper, constrained):
    """States where the paper's optimum puts foot 1 closer than min_width and the constrained
    problem is feasible: the constrained optimum sits on the limit, at a higher cost."""
    settings = constrained.settings
    found = 0
    for state in sample_states(300, np.random.default_rng(31)):
        free = paper.solve(state, "fast", warm_start=False)
        if paper.evaluate(state, free.v)["inner_width"] >= settings.min_width:
            continue
        for solver in SOLVERS:
            solution = constrained.solve(state, solver, warm_start=False)
            if not solution.success:
                continue
            found += 1
            widths = constrained.evaluate(state, solution.v)
            assert min(widths["inner_width"], widths["next_width"]) == pytest.approx(
                settings.min_width, abs=1e-7)
            assert solution.cost >= free.cost - 1e-9
    assert found >= 4


@pytest.mark.parametrize("solver", SOLVERS)
def test_push_toward_the_stance_foot_changes_the_present_step_time(constrained, paper, solver):
    """The paper's point (Sec. IV-B): after a push toward the stance foot the remaining step time
    changes. Mid/late in the step the optimum extends it (and the feet stay apart); early in the
    step the paper's optimum shortens it to the bound, with foot 1 crossing the stance foot."""
    for elapsed, push in ((0.5, 0.05), (0.7, 0.1)):
        solution = constrained.solve(nominal_state(elapsed, push=push), solver, warm_start=False)
        assert solution.success, solution.status
        assert solution.T[0] - (STEP_TIME - elapsed) >= 0.15
    early = paper.solve(nominal_state(0.1, push=0.05), solver, warm_start=False)
    assert early.success and (STEP_TIME - 0.1) - early.T[0] >= 0.15
    assert not constrained.solve(nominal_state(0.1, push=0.05), solver, warm_start=False).success


# -- bad input ------------------------------------------------------------------------------------


@pytest.mark.parametrize("solver", SOLVERS)
def test_non_finite_input_fails_without_raising(constrained, solver):
    state = nominal_state(0.4)
    for bad in (dataclasses.replace(state, yd0=math.nan), dataclasses.replace(state, x0=math.inf)):
        solution = constrained.solve(bad, solver)
        assert not solution.success and solution.status.startswith("non-finite input")
    solution = constrained.solve(dataclasses.replace(state, com_height=0.0), solver)
    assert not solution.success and "com_height" in solution.status
    solution = constrained.solve(state, solver, x0=(0.5, math.nan, 1.0))
    assert not solution.success and "x0" in solution.status
    assert constrained.solve(state, solver).success  # still usable afterwards


def test_settings_from_config_and_validation(paper):
    # no defaults of their own: the schema's, and a changed config, come through field for field
    assert all(f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
               for f in dataclasses.fields(OptimizerSettings))
    for config in (RegenerationConfig(), RegenerationConfig(
            lower_bounds=(0.2, 0.5, 0.5, 0.0), upper_bounds=(1.4, 1.6, 1.6, 0.2),
            weights=(900.0, 4.0, 400.0, 0.2, 0.2, 4.0), t_ref=0.9, min_step_width=0.13,
            max_step_width=0.3)):
        settings = OptimizerSettings.from_config(config)
        assert settings.lower_bounds == tuple(config.lower_bounds)
        assert settings.upper_bounds == tuple(config.upper_bounds)
        assert settings.weights == tuple(config.weights)
        assert settings.t_ref == config.t_ref
        assert (settings.min_width, settings.max_width) == (config.min_step_width,
                                                            config.max_step_width)
        paper_settings = OptimizerSettings.paper(config)
        assert (paper_settings.min_width, paper_settings.max_width) == (-math.inf, math.inf)
        assert paper_settings.weights == settings.weights
    settings = OptimizerSettings.from_config(RegenerationConfig())
    with pytest.raises(GaitregenError, match="upper_bounds"):
        dataclasses.replace(settings, upper_bounds=(0.2, 1.5, 1.5, 0.15))
    with pytest.raises(GaitregenError, match="weights"):
        dataclasses.replace(settings, weights=(1.0, 2.0))
    with pytest.raises(GaitregenError, match="min_width"):
        dataclasses.replace(settings, min_width=0.4)
    with pytest.raises(GaitregenError, match="stance_side"):
        dataclasses.replace(nominal_state(0.4), stance_side=0)
    with pytest.raises(GaitregenError, match="solver"):
        paper.solve(nominal_state(0.4), solver="snopt")
