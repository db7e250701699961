"""LIP closed form against ODE integration, and the steady-gait states against one LIP step."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from gaitregen.errors import GaitregenError
from gaitregen.lip import (
    GRAVITY,
    lateral_limit_cycle,
    lip_coefficients,
    propagate,
    sagittal_steady_state,
    time_constant,
)

COM_HEIGHT = 0.5  # [m] close to COMAN's (models/coman_mjcf/README.md: 0.506 m bent-knee)


def test_time_constant():
    assert time_constant(COM_HEIGHT) == pytest.approx(np.sqrt(COM_HEIGHT / GRAVITY))
    with pytest.raises(GaitregenError, match="com_height"):
        time_constant(0.0)


@pytest.mark.parametrize("position, velocity", [(0.03, -0.2), (-0.07, 0.31), (0.0, 0.05)])
def test_propagate_matches_ode(position, velocity):
    k = time_constant(COM_HEIGHT)
    times = np.linspace(0.0, 1.2, 25)
    solution = solve_ivp(lambda t, s: [s[1], s[0] / k**2], (0.0, times[-1]), [position, velocity],
                         t_eval=times, method="DOP853", rtol=1e-12, atol=1e-14)
    closed_position, closed_velocity = propagate(position, velocity, times, COM_HEIGHT)
    np.testing.assert_allclose(closed_position, solution.y[0], atol=1e-8)
    np.testing.assert_allclose(closed_velocity, solution.y[1], atol=1e-8)


def test_propagate_broadcasts_and_coefficients_compose():
    a, b, c = lip_coefficients(np.array([0.3, 0.7]), COM_HEIGHT)
    assert a.shape == (2,)
    # A^2 - B C = cosh^2 - sinh^2 = 1 (the state transition matrix has unit determinant)
    np.testing.assert_allclose(a * a - b * c, 1.0)
    position, velocity = propagate(np.array([0.01, 0.02]), np.array([0.1, -0.1]), 0.4, COM_HEIGHT)
    assert position.shape == velocity.shape == (2,)
    # two propagations equal one of the summed duration
    p1, v1 = propagate(0.02, 0.1, 0.25, COM_HEIGHT)
    p2, v2 = propagate(p1, v1, 0.45, COM_HEIGHT)
    p3, v3 = propagate(0.02, 0.1, 0.7, COM_HEIGHT)
    assert (p2, v2) == pytest.approx((p3, v3), abs=1e-12)


@pytest.mark.parametrize("step_time", [0.5, 1.0, 1.4])
@pytest.mark.parametrize("stance_foot", ["left", "right"])
def test_lateral_limit_cycle_is_periodic(step_time, stance_foot):
    step_width = 0.145  # [m] paper Sec. IV
    sign = 1.0 if stance_foot == "left" else -1.0
    y0, v0 = lateral_limit_cycle(step_time, step_width, COM_HEIGHT, stance_foot)
    assert y0 == pytest.approx(-sign * step_width / 2)
    assert sign * v0 > 0.0  # moving toward the stance foot
    y_end, v_end = propagate(y0, v0, step_time, COM_HEIGHT)
    # foot exchange: the new stance foot is step_width away on the other side
    y_new = y_end + sign * step_width
    # mirrored about the midline, the state relative to the new foot equals the start
    assert (-y_new, -v_end) == pytest.approx((y0, v0), abs=1e-12)
    # and the next step with the other foot is the mirror image
    other = "right" if stance_foot == "left" else "left"
    assert lateral_limit_cycle(step_time, step_width, COM_HEIGHT, other) == pytest.approx(
        (y_new, v_end), abs=1e-12)


@pytest.mark.parametrize("step_length", [0.0, 0.04, 0.12, -0.05])
def test_sagittal_steady_state_is_periodic(step_length):
    step_time = 1.0  # [s] paper T_ref
    x0, v0 = sagittal_steady_state(step_time, step_length, COM_HEIGHT)
    x_end, v_end = propagate(x0, v0, step_time, COM_HEIGHT)
    assert x_end == pytest.approx(step_length / 2, abs=1e-12)  # symmetric about the foot
    assert (x_end - step_length, v_end) == pytest.approx((x0, v0), abs=1e-12)


def test_bad_arguments():
    with pytest.raises(GaitregenError, match="stance_foot"):
        lateral_limit_cycle(1.0, 0.145, COM_HEIGHT, "middle")
    with pytest.raises(GaitregenError, match="step_time"):
        sagittal_steady_state(0.0, 0.1, COM_HEIGHT)
