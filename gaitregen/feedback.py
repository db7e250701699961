"""Two-stage COM feedback (paper Sec. III-B, Fig. 4), run every 1 kHz tick.

Stage 1 (COM -> ZMP): the COM error modifies the ZMP reference with a PD law,
    zmp_modified = zmp_ref + Kp (com_est - com_ref) + Kd (vel_est - vel_ref),
so a COM ahead of its reference puts the ZMP further ahead, which pushes the COM back (LIP).
Stage 2 (ZMP -> pelvis): the error between the measured ZMP and the modified reference is
integrated into a horizontal pelvis shift every tick,
    shift += Ki (zmp_measured - zmp_modified),
(torso position compliance, the paper's ref. [11]). The sign is the dynamic one: to bring the
ZMP forward the pelvis is moved backward, whose acceleration pushes the ZMP forward. With the LIP
(p = c - c''/w^2) and a COM that follows the pelvis with gain a, the two stages give
    (a Ki / w^2) e'' + (1 + a Ki Kd) e' + a Ki (Kp - 1) e = 0,
stable for every Ki > 0 once Kp > 1 (the COM-ZMP regulator of Choi et al., IEEE T-RO 2007, with
k_x = Ki Kp and k_zmp = Ki). The opposite sign, "move the pelvis toward where the ZMP should be",
gives a negative damping term (1 - a Ki Kd) and ran away within 0.1 s on this model.
The shift is clamped to +-pelvis_shift_limit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FeedbackGains:
    com_kp: float = 3.0                 # [-] paper Sec. III-B, K_p^COM
    com_kd: float = 0.4                 # [s] paper Sec. III-B, K_d^COM
    zmp_ki: float = 0.003               # [-] per 1 kHz tick, paper Sec. III-B, K_i^ZMP
    pelvis_shift_limit: float = 0.05    # [m] assumed: anti-windup, a third of the step width


@dataclass(frozen=True)
class FeedbackOutput:
    zmp_modified_in_world: np.ndarray   # [m] (2,)
    pelvis_shift: np.ndarray            # [m] (2,) horizontal, world axes
    com_error: np.ndarray               # [m] (2,) estimate - reference


class ComFeedback:
    def __init__(self, gains: FeedbackGains):
        self.gains = gains
        self.pelvis_shift = np.zeros(2)

    def update(self, com_reference: np.ndarray, com_velocity_reference: np.ndarray,
               com_estimate: np.ndarray, com_velocity_estimate: np.ndarray,
               zmp_reference: np.ndarray, zmp_measured: np.ndarray | None) -> FeedbackOutput:
        """All positions in the world [m], velocities [m/s], horizontal (x, y) parts used.

        zmp_measured None (no foot loaded) freezes the integrator. Plain-float arithmetic (the
        same operations, in the same order, as on numpy arrays).
        """
        g = self.gains
        kp, kd = g.com_kp, g.com_kd
        (cx, cy), (vx, vy) = _xy(com_reference), _xy(com_velocity_reference)
        (ex, ey), (evx, evy) = _xy(com_estimate), _xy(com_velocity_estimate)
        ex, ey = ex - cx, ey - cy
        zx, zy = _xy(zmp_reference)
        zx = zx + kp * ex + kd * (evx - vx)
        zy = zy + kp * ey + kd * (evy - vy)
        if zmp_measured is not None:
            mx, my = _xy(zmp_measured)
            sx, sy = self.pelvis_shift.tolist()
            limit = g.pelvis_shift_limit
            sx = _clip(sx + g.zmp_ki * (mx - zx), limit)
            sy = _clip(sy + g.zmp_ki * (my - zy), limit)
            self.pelvis_shift = np.array([sx, sy])
        return FeedbackOutput(np.array([zx, zy]), self.pelvis_shift.copy(), np.array([ex, ey]))


def _xy(vector) -> list[float]:
    """The (x, y) part of a 2- or 3-vector as plain floats."""
    return (vector.tolist() if isinstance(vector, np.ndarray) else [float(v) for v in vector])[:2]


def _clip(value: float, limit: float) -> float:
    """np.clip(value, -limit, limit) for a float (NaN passes through, as in numpy)."""
    return limit if value > limit else max(value, -limit)
