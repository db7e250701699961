"""Linear inverted pendulum (LIP), closed form.

The COM moves at a constant height ``com_height`` over a point foot (the ZMP); in each horizontal
axis, relative to the stance point, ``x'' = x / k**2`` with the time constant
``k = sqrt(com_height / g)`` [s]. Over a duration ``t`` the solution is

    x(t)  = A x(0) + B x'(0),      A = cosh(t/k),  B = k sinh(t/k)
    x'(t) = C x(0) + A x'(0),      C = sinh(t/k) / k

which is the notation of Kryczka et al., IROS 2015, Sec. II-B (``iA``, ``iB``, ``iC`` below eq. 7).

Steady gaits with an instantaneous foot exchange (the LIP idealisation of a step; the pattern
generator puts the exchange at the middle of the double support):

*Lateral limit cycle.* Feet at ``y = +-w/2``, step time ``T``. A periodic gait is symmetric in
time about mid-step, so at the end of a step ``y(T) = y(0)`` and ``y'(T) = -y'(0)`` relative to the
stance foot. After the exchange the new stance foot is ``w`` away on the other side, and the mirror
image of the state relative to it must equal the initial state: ``-(y(0) + w) = y(0)`` for a left
stance foot, so ``y(0) = -w/2`` (the COM crosses the midline at every exchange). ``y(T) = y(0)``
gives ``B y'(0) = (1 - A) y(0)``, i.e. ``y'(0) = (w/2) tanh(T/(2k)) / k`` toward the stance foot.

*Sagittal steady state.* Step length ``L`` (distance between consecutive footprints), the COM
trajectory symmetric about the stance foot: ``x(0) = -L/2``, ``x(T) = +L/2``, hence
``x'(0) = x'(T) = (L/2) / (k tanh(T/(2k)))``; the average velocity is ``L/T``.
"""

from __future__ import annotations

import numpy as np

from gaitregen.errors import GaitregenError

GRAVITY = 9.81  # [m/s^2] standard gravity, as in the simulation scene


def time_constant(com_height: float) -> float:
    """LIP time constant ``k = sqrt(com_height / g)`` [s].

    Args:
        com_height: COM height above the ground (the pendulum length) [m], > 0.
    """
    if not com_height > 0.0:
        raise GaitregenError(f"com_height must be > 0 m, got {com_height!r}")
    return float(np.sqrt(com_height / GRAVITY))


def lip_coefficients(duration, com_height: float):
    """Coefficients ``(A, B, C)`` of the LIP solution over ``duration``.

    ``A = cosh(t/k)`` [-], ``B = k sinh(t/k)`` [s], ``C = sinh(t/k)/k`` [1/s], ``k`` from
    :func:`time_constant`. ``duration`` [s] may be a scalar or an array (same-shape results).
    """
    k = time_constant(com_height)
    phase = np.asarray(duration, dtype=float) / k
    sinh = np.sinh(phase)
    return np.cosh(phase), k * sinh, sinh / k


def propagate(position_rel_foot, velocity, duration, com_height: float):
    """COM state after ``duration`` of LIP motion over a fixed stance point.

    Args:
        position_rel_foot: COM position relative to the stance point (ZMP) [m].
        velocity: COM velocity [m/s].
        duration: elapsed time [s].
        com_height: COM height [m].

    All array arguments broadcast together (one axis or many, one time or a time grid).

    Returns:
        ``(position_rel_foot, velocity)`` at ``duration`` [m], [m/s].
    """
    a, b, c = lip_coefficients(duration, com_height)
    position = np.asarray(position_rel_foot, dtype=float)
    velocity = np.asarray(velocity, dtype=float)
    return a * position + b * velocity, c * position + a * velocity


def lateral_limit_cycle(step_time: float, step_width: float, com_height: float,
                        stance_foot: str = "left"):
    """Periodic lateral COM state right after a foot exchange (see the module docstring).

    Args:
        step_time: step time ``T`` between foot exchanges [s].
        step_width: lateral distance between the feet ``w`` [m] (feet at ``+-w/2``).
        com_height: COM height [m].
        stance_foot: the new stance foot, ``"left"`` (at ``+w/2``) or ``"right"`` (at ``-w/2``).

    Returns:
        ``(y_rel_stance_foot, y_velocity)`` [m], [m/s]: for a left stance foot ``(-w/2, +v)``
        (the COM at the midline moving toward the stance foot), mirrored for a right one.
    """
    sign = _stance_sign(stance_foot)
    _check_step_time(step_time)
    k = time_constant(com_height)
    half_width = 0.5 * step_width
    return -sign * half_width, sign * half_width * np.tanh(step_time / (2.0 * k)) / k


def sagittal_steady_state(step_time: float, step_length: float, com_height: float):
    """Periodic sagittal COM state right after a foot exchange (see the module docstring).

    Args:
        step_time: step time ``T`` between foot exchanges [s].
        step_length: distance between consecutive footprints ``L`` [m] (signed, forward > 0).
        com_height: COM height [m].

    Returns:
        ``(x_rel_stance_foot, x_velocity)`` = ``(-L/2, (L/2) / (k tanh(T/2k)))`` [m], [m/s];
        the same state recurs at every exchange.
    """
    _check_step_time(step_time)
    k = time_constant(com_height)
    half_length = 0.5 * step_length
    return -half_length, half_length / (k * np.tanh(step_time / (2.0 * k)))


def _check_step_time(step_time: float) -> None:
    if not step_time > 0.0:
        raise GaitregenError(f"step_time must be > 0 s, got {step_time!r}")


def _stance_sign(stance_foot: str) -> float:
    if stance_foot == "left":
        return 1.0
    if stance_foot == "right":
        return -1.0
    raise GaitregenError(f"stance_foot must be 'left' or 'right', got {stance_foot!r}")
