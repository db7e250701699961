"""Closed-form leg inverse kinematics of COMAN.

Each leg is hip pitch -> hip roll -> hip yaw (a spherical hip: the three axes meet at the hip
centre), knee pitch, ankle roll -> ankle pitch (intersecting axes). With a spherical hip and a
two-axis ankle the six joint angles follow in closed form from the pelvis and ankle poses:

1. r = hip centre - ankle, expressed in the foot frame. Its length gives the knee angle.
2. In the shank frame, r lies in the x-z plane at a known angle; that fixes ankle pitch, then roll.
3. The thigh orientation R_pelvis^T R_foot (Rx(roll) Ry(pitch))^T Ry(knee)^T is Ry Rx Rz Euler
   angles, which are the hip pitch, roll and yaw.

Everything is vectorised over leading dimensions, so the pattern generator solves thousands of
samples at once. Frames: pelvis (Waist) and foot (ankle) orientations as rotation matrices, in any
common frame (usually the world).
"""

from __future__ import annotations

import numpy as np

from gaitregen.model import HIP_OFFSET_Y, SHANK_LENGTH, THIGH_LENGTH


def _rx(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    o, z = np.ones_like(c), np.zeros_like(c)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def _ry(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    o, z = np.ones_like(c), np.zeros_like(c)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def _t(r: np.ndarray) -> np.ndarray:
    return np.swapaxes(r, -1, -2)


def leg_ik(side: str, pelvis_position: np.ndarray, pelvis_rotation: np.ndarray,
           ankle_position: np.ndarray, foot_rotation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Joint angles of one leg that put its ankle at the given pose.

    Args:
        side: "left" or "right".
        pelvis_position: pelvis (Waist frame origin) position [m], shape (..., 3).
        pelvis_rotation: pelvis orientation, shape (..., 3, 3).
        ankle_position: ankle (foot frame origin, on the ankle axes) position [m], (..., 3).
        foot_rotation: foot orientation, (..., 3, 3).

    Returns:
        (angles, reachable): angles [rad] (..., 6) in the order hip pitch, hip roll, hip yaw,
        knee, ankle roll, ankle pitch; reachable (...,) bool, False where the ankle was beyond the
        straight leg and the knee was clamped to 0.
    """
    sign = 1.0 if side == "left" else -1.0
    pelvis_position = np.asarray(pelvis_position, dtype=float)
    pelvis_rotation = np.asarray(pelvis_rotation, dtype=float)
    hip = pelvis_position + pelvis_rotation @ np.array([0.0, sign * HIP_OFFSET_Y, 0.0])
    return _solve(hip, pelvis_rotation, ankle_position, foot_rotation)


_HIP_OFFSETS = np.array([[0.0, HIP_OFFSET_Y, 0.0], [0.0, -HIP_OFFSET_Y, 0.0]])   # left, right


def legs_ik(pelvis_position: np.ndarray, pelvis_rotation: np.ndarray, ankle_positions: np.ndarray,
            foot_rotations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both legs in one call: ankle_positions (2, 3) and foot_rotations (2, 3, 3) as (left, right).

    Returns angles (2, 6) [rad] and reachable (2,), same conventions as leg_ik.
    """
    pelvis_rotation = np.asarray(pelvis_rotation, dtype=float)
    hips = np.asarray(pelvis_position, dtype=float) + _HIP_OFFSETS @ pelvis_rotation.T
    return _solve(hips, pelvis_rotation, ankle_positions, foot_rotations)


def _solve(hip, pelvis_rotation, ankle_position, foot_rotation):
    foot_rotation = np.asarray(foot_rotation, dtype=float)
    r_foot = (_t(foot_rotation) @ (hip - np.asarray(ankle_position, dtype=float))[..., None])[..., 0]
    a, b = THIGH_LENGTH, SHANK_LENGTH

    length_sq = np.sum(r_foot**2, axis=-1)
    cos_knee = (length_sq - a * a - b * b) / (2.0 * a * b)
    reachable = cos_knee <= 1.0
    knee = np.arccos(np.clip(cos_knee, -1.0, 1.0))

    rx, ry, rz = r_foot[..., 0], r_foot[..., 1], r_foot[..., 2]
    rho = np.hypot(rx, rz)
    beta = np.arctan2(rz, rx)
    ankle_pitch = beta - np.arccos(np.clip(-a * np.sin(knee) / rho, -1.0, 1.0))
    ankle_pitch = np.mod(ankle_pitch + np.pi, 2.0 * np.pi) - np.pi   # wrap to [-pi, pi)
    uz = -np.sin(ankle_pitch) * rx + np.cos(ankle_pitch) * rz
    ankle_roll = np.arctan2(ry, uz)

    thigh = (_t(pelvis_rotation) @ foot_rotation @ _ry(-ankle_pitch) @ _rx(-ankle_roll)
             @ _ry(-knee))
    hip_roll = np.arcsin(np.clip(-thigh[..., 1, 2], -1.0, 1.0))
    hip_pitch = np.arctan2(thigh[..., 0, 2], thigh[..., 2, 2])
    hip_yaw = np.arctan2(thigh[..., 1, 0], thigh[..., 1, 1])
    angles = np.stack([hip_pitch, hip_roll, hip_yaw, knee, ankle_roll, ankle_pitch], axis=-1)
    return angles, reachable
