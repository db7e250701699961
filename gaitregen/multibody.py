"""The multi-body model in the pattern-generation loop (paper Sec. II-B, ref. [10]).

Given pelvis and ankle trajectories, it solves the leg IK, builds full configurations (pelvis
upright, feet flat, waist and arms at their nominal posture) and computes, with Pinocchio on the
same MJCF as the simulation, the whole-body COM and the multi-body ZMP from the rate of change of
the centroidal momentum:

    p_x = c_x - (c_z dP_x/dt + dL_y/dt) / (m g + dP_z/dt)
    p_y = c_y - (c_z dP_y/dt - dL_x/dt) / (m g + dP_z/dt)

with P the linear momentum and L the angular momentum about the COM (ground at z = 0).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from gaitregen.ik import leg_ik
from gaitregen.model import SIDES, Robot

GRAVITY = 9.81  # [m/s^2]


class PinocchioMultiBody:
    """Implements gaitregen.pattern.MultiBodyModel for COMAN."""

    def __init__(self, robot: Robot, nominal_joint_positions: np.ndarray | None = None):
        """nominal_joint_positions: [rad] per actuator (actuator order) for the joints the IK does
        not set (waist, arms); default all zero."""
        self.robot = robot
        self.model = robot.pin_model
        self.data = self.model.createData()
        self.mass = pin.computeTotalMass(self.model)
        nominal = (np.zeros(len(robot.actuator_names)) if nominal_joint_positions is None
                   else np.asarray(nominal_joint_positions, dtype=float))
        self._q_template = pin.neutral(self.model)
        self._q_template[robot.pin_joint_qidx] = nominal
        self._leg_qidx = {s: robot.pin_joint_qidx[robot.leg_actuator_index[s]] for s in SIDES}

    def configurations(self, pelvis_in_world, l_ankle_in_world, r_ankle_in_world) -> np.ndarray:
        """Pinocchio configurations (N, nq) for upright pelvis and flat, forward-facing feet."""
        pelvis = np.atleast_2d(pelvis_in_world)
        n = pelvis.shape[0]
        eye = np.broadcast_to(np.eye(3), (n, 3, 3))
        q = np.tile(self._q_template, (n, 1))
        q[:, :3] = pelvis
        for side, ankle in (("left", l_ankle_in_world), ("right", r_ankle_in_world)):
            angles, _ = leg_ik(side, pelvis, eye, np.atleast_2d(ankle), eye)
            q[:, self._leg_qidx[side]] = angles
        return q

    def com_in_world(self, pelvis_in_world, l_ankle_in_world, r_ankle_in_world) -> np.ndarray:
        q = self.configurations(pelvis_in_world, l_ankle_in_world, r_ankle_in_world)
        return np.array([pin.centerOfMass(self.model, self.data, qi, False) for qi in q])

    def zmp_in_world(self, dt, pelvis_in_world, l_ankle_in_world, r_ankle_in_world) -> np.ndarray:
        q = self.configurations(pelvis_in_world, l_ankle_in_world, r_ankle_in_world)
        n = q.shape[0]
        v = np.zeros((n, self.model.nv))
        for i in range(n):
            a, b = max(i - 1, 0), min(i + 1, n - 1)
            if b > a:
                v[i] = pin.difference(self.model, q[a], q[b]) / ((b - a) * dt)
        com = np.empty((n, 3))
        momentum = np.empty((n, 6))   # [P (linear), L (angular about the COM)]
        for i in range(n):
            h = pin.computeCentroidalMomentum(self.model, self.data, q[i], v[i])
            momentum[i, :3] = h.linear
            momentum[i, 3:] = h.angular
            com[i] = self.data.com[0]
        rate = np.gradient(momentum, dt, axis=0) if n > 1 else np.zeros_like(momentum)
        denominator = self.mass * GRAVITY + rate[:, 2]
        zmp = np.empty((n, 2))
        zmp[:, 0] = com[:, 0] - (com[:, 2] * rate[:, 0] + rate[:, 4]) / denominator
        zmp[:, 1] = com[:, 1] - (com[:, 2] * rate[:, 1] - rate[:, 3]) / denominator
        return zmp
