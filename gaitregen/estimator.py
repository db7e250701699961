"""COM state estimator (paper Sec. III-A), run every 1 kHz tick.

From the link-side encoders (after the springs) and the pelvis IMU orientation, the kinematic
model gives the COM relative to each ankle. The COM in the world is that relative position added to
the *reference* position of the stance ankle (the robot does not know where its foot really is).
In double support the two feet's estimates are blended by their share of the measured vertical
ground reaction (a smooth version of "the stance ankle"; with one foot loaded it is exactly the
paper's rule). Velocity: backward difference of the position, then a moving average over
``velocity_window`` samples (paper: 30 samples at 1 kHz).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from gaitregen.model import SIDES, Robot

# Vertical force [N] below which a foot does not count as supporting (assumed: ~5 % of body weight,
# above contact-solver noise, below any real load).
MIN_SUPPORT_FORCE = 15.0


@dataclass(frozen=True)
class ComEstimate:
    position_in_world: np.ndarray   # [m] (3,)
    velocity_in_world: np.ndarray   # [m/s] (3,)


class ComEstimator:
    def __init__(self, robot: Robot, control_period: float, velocity_window: int = 30):
        """control_period: estimator sample time [s] (1 ms); velocity_window: samples (paper: 30)."""
        self.robot = robot
        self.model = robot.pin_model
        self.data = self.model.createData()
        self.dt = control_period
        self._q = pin.neutral(self.model)
        self._qidx = robot.pin_joint_qidx
        self._imu_in_pelvis_T = robot.imu_in_pelvis.T.copy()
        self._ankle_frames = [robot.pin_ankle_frame[s] for s in SIDES]
        self._window = np.zeros((velocity_window, 3))
        self._window_sum = np.zeros(3)
        self._window_index = 0
        self._window_fill = 0
        self._previous_position: np.ndarray | None = None
        self._weights = np.array([0.5, 0.5])

    def kinematics(self, imu_quat_wxyz: np.ndarray, link_positions: np.ndarray):
        """COM and both ankles [m] relative to the pelvis origin, axes aligned with the world.

        imu_quat_wxyz: IMU orientation in the world; link_positions: joint angles [rad], actuator order.
        """
        w, x, y, z = imu_quat_wxyz
        # Rotation matrix of the unit quaternion (world <- imu), then world <- pelvis.
        rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        pelvis_rot = rot @ self._imu_in_pelvis_T
        q = self._q
        q[:3] = 0.0
        q[3:7] = pin.Quaternion(pelvis_rot).coeffs()
        q[self._qidx] = link_positions
        pin.forwardKinematics(self.model, self.data, q)
        com = pin.centerOfMass(self.model, self.data, q, False)
        ankles = [pin.updateFramePlacement(self.model, self.data, f).translation for f in self._ankle_frames]
        return com, ankles

    def update(self, imu_quat_wxyz: np.ndarray, link_positions: np.ndarray,
               foot_vertical_force: np.ndarray, reference_ankles_in_world: np.ndarray) -> ComEstimate:
        """One tick.

        foot_vertical_force: measured vertical ground reaction [N], (left, right).
        reference_ankles_in_world: pattern ankle positions [m], shape (2, 3), (left, right).
        """
        com, ankles = self.kinematics(imu_quat_wxyz, link_positions)
        forces = np.maximum(foot_vertical_force, 0.0)
        loaded = forces > MIN_SUPPORT_FORCE
        if loaded.any():
            self._weights = np.where(loaded, forces, 0.0) / np.sum(forces[loaded])
        position = np.zeros(3)
        for i in range(2):
            if self._weights[i] > 0.0:
                position += self._weights[i] * (reference_ankles_in_world[i] + com - ankles[i])

        if self._previous_position is None:
            self._previous_position = position
        derivative = (position - self._previous_position) / self.dt
        self._previous_position = position
        slot = self._window_index
        self._window_sum += derivative - self._window[slot]
        self._window[slot] = derivative
        self._window_index = (slot + 1) % len(self._window)
        self._window_fill = min(self._window_fill + 1, len(self._window))
        velocity = self._window_sum / self._window_fill
        return ComEstimate(position.copy(), velocity)
