"""The multi-body model in the pattern-generation loop (paper Sec. II-B, ref. [10]).

Given pelvis and ankle trajectories, it solves the leg IK, builds full configurations (pelvis
upright, feet flat, waist and arms at their nominal posture) and computes, with Pinocchio on the
same MJCF as the simulation, the whole-body COM and the multi-body ZMP from the rate of change of
the centroidal momentum:

    p_x = c_x - (c_z dP_x/dt + dL_y/dt) / (m g + dP_z/dt)
    p_y = c_y - (c_z dP_y/dt - dL_x/dt) / (m g + dP_z/dt)

with P the linear momentum and L the angular momentum about the COM (ground at z = 0).

Two implementations of the same computation:

* :class:`VectorizedMultiBody` (the default): all samples at once in numpy. The pelvis is
  upright and the waist and arms keep their nominal posture, so the pelvis, waist, torso and
  arms move as one rigid body translating with the pelvis (no angular velocity); only the two
  six-joint leg chains are computed, both legs and all samples together: forward kinematics from
  the joint placements, axes, masses, COM levers and inertias read once from
  ``robot.pin_model``, velocities propagated down the chains (``w_child = w_parent + axis * qd``,
  origin velocity ``v_child = v_parent + w_parent x (p_child - p_parent)``), then the COM and the
  centroidal momentum ``h = A(q) v``. It agrees with Pinocchio to floating-point round-off
  (tests/test_multibody.py).
  Its per-sample kernel (leg IK, chains, COM, momentum) runs in C (``_multibody.c``, compiled at
  first use by :mod:`gaitregen.cbuild`, called through ctypes); the kernel's IK takes the
  joints' cosines and sines from the IK's intermediate quantities, with no cos/sin calls, and
  the joint rates from the angle between neighbouring samples' (cos, sin), a short series for
  the small angles, with no atan2 calls for them. Without a C compiler, or if the build fails,
  the numpy path (the kernel's reference, ``compiled=False``) runs instead.
* the per-sample Pinocchio loop (``PinocchioMultiBody(..., vectorized=False)``), the reference:
  ``pin.centerOfMass`` and ``pin.computeCentroidalMomentum`` for every sample, about 15 us each.

Velocities in both: ``v`` from central differences of ``q`` (one-sided at the ends), i.e.
``pin.difference(q_a, q_b) / ((b - a) dt)``; with an upright pelvis that is the pelvis
translation difference and, for the revolute joints, the angle difference.
"""

from __future__ import annotations

import ctypes
import logging
import subprocess
from pathlib import Path

import numpy as np
import pinocchio as pin

from gaitregen import backend, cbuild
from gaitregen.errors import ModelError
from gaitregen.ik import leg_ik, legs_ik_upright_flat
from gaitregen.model import SIDES, Robot, leg_joint_names

log = logging.getLogger("gaitregen")

GRAVITY = 9.81  # [m/s^2]

SOURCE = Path(__file__).with_name("_multibody.c")
_P, _INT, _DBL = ctypes.c_void_p, ctypes.c_int, ctypes.c_double
_SIGNATURES = {"gr_mb_com": (None, [_INT, *[_P] * 6]),
               "gr_mb_momentum": (None, [_INT, _DBL, *[_P] * 7]),
               "gr_mb_ik": (None, [_INT, *[_P] * 7]),
               "gr_mb_com_ik": (None, [_INT, *[_P] * 7]),
               "gr_mb_momentum_ik": (None, [_INT, _DBL, *[_P] * 10]),
               "gr_mb_zmp": (None, [_INT, _DBL, _DBL, *[_P] * 3]),
               "gr_mb_match_com": (_INT, [_INT, *[_P] * 5, _DBL, _INT, *[_P] * 4])}

# sqrt as the (vector) instruction and speculative lanes: neither changes a float
KERNEL_FLAGS = ("-fno-math-errno", "-fno-trapping-math")
_kernel = None   # the loaded _multibody.c (once per process); False: unavailable


def _load_kernel():
    """The compiled ``_multibody.c`` (ctypes.CDLL), built at first use (-O3: the same floats as
    -O2, the momentum pass 25 % faster), or None if there is no C compiler or the build fails
    (logged once)."""
    global _kernel
    if _kernel is None:
        try:
            _kernel = cbuild.load_library("gaitregen_multibody", SOURCE, "-O3", _SIGNATURES,
                                          flags=KERNEL_FLAGS)
        except (OSError, subprocess.SubprocessError) as error:
            log.warning("compiled multi-body kernel unavailable (%s); using numpy", error)
            _kernel = False
    return _kernel or None


class PinocchioMultiBody:
    """Implements gaitregen.pattern.MultiBodyModel for COMAN.

    Args:
        robot: the model (its Pinocchio model is read).
        nominal_joint_positions: [rad] per actuator (actuator order) for the joints the IK does
            not set (waist, arms); default all zero.
        vectorized: True (default): :class:`VectorizedMultiBody` computes ``com_in_world`` and
            ``zmp_in_world`` (its C kernel or numpy path as :mod:`gaitregen.backend` says);
            False: the per-sample Pinocchio loop, the reference it is tested against.
    """

    def __init__(self, robot: Robot, nominal_joint_positions: np.ndarray | None = None,
                 vectorized: bool = True):
        self.robot = robot
        self.model = robot.pin_model
        self.data = self.model.createData()
        self.mass = pin.computeTotalMass(self.model)
        nominal = (np.zeros(len(robot.actuator_names)) if nominal_joint_positions is None
                   else np.asarray(nominal_joint_positions, dtype=float))
        self._q_template = pin.neutral(self.model)
        self._q_template[robot.pin_joint_qidx] = nominal
        self._leg_qidx = {s: robot.pin_joint_qidx[robot.leg_actuator_index[s]] for s in SIDES}
        self.vectorized = (VectorizedMultiBody(robot, nominal_joint_positions) if vectorized
                           else None)

    @property
    def backend(self) -> str:
        """What computes the model: "compiled" (C kernel), "python" (numpy) or "pinocchio"."""
        return "pinocchio" if self.vectorized is None else self.vectorized.backend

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
        if self.vectorized is not None:
            return self.vectorized.com_in_world(pelvis_in_world, l_ankle_in_world,
                                                r_ankle_in_world)
        q = self.configurations(pelvis_in_world, l_ankle_in_world, r_ankle_in_world)
        return np.array([pin.centerOfMass(self.model, self.data, qi, False) for qi in q])

    def com_and_zmp_in_world(self, dt, pelvis_in_world, l_ankle_in_world, r_ankle_in_world):
        """``(com_in_world(...), zmp_in_world(dt, ...))`` (one pass where the model has one)."""
        if self.vectorized is not None:
            return self.vectorized.com_and_zmp_in_world(dt, pelvis_in_world, l_ankle_in_world,
                                                        r_ankle_in_world)
        return (self.com_in_world(pelvis_in_world, l_ankle_in_world, r_ankle_in_world),
                self.zmp_in_world(dt, pelvis_in_world, l_ankle_in_world, r_ankle_in_world))

    def match_com(self, *args, **kwargs):
        """:meth:`VectorizedMultiBody.match_com`, or None (the caller's loop) without it."""
        return None if self.vectorized is None else self.vectorized.match_com(*args, **kwargs)

    def zmp_in_world(self, dt, pelvis_in_world, l_ankle_in_world, r_ankle_in_world) -> np.ndarray:
        if self.vectorized is not None:
            return self.vectorized.zmp_in_world(dt, pelvis_in_world, l_ankle_in_world,
                                                r_ankle_in_world)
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
        return _zmp(dt, com, momentum, self.mass)


def _zmp(dt: float, com: np.ndarray, momentum: np.ndarray, mass: float) -> np.ndarray:
    """The module docstring's ZMP (N, 2) [m] from COM (N, 3) [m] and ``[P, L]`` (N, 6)."""
    rate = np.gradient(momentum, dt, axis=0) if com.shape[0] > 1 else np.zeros_like(momentum)
    denominator = mass * GRAVITY + rate[:, 2]
    zmp = np.empty((com.shape[0], 2))
    zmp[:, 0] = com[:, 0] - (com[:, 2] * rate[:, 0] + rate[:, 4]) / denominator
    zmp[:, 1] = com[:, 1] - (com[:, 2] * rate[:, 1] - rate[:, 3]) / denominator
    return zmp


_AXIS_OF_JOINT = {"JointModelRX": 0, "JointModelRY": 1, "JointModelRZ": 2}


def _rotated(rotation: np.ndarray, axis: int, cos: np.ndarray, sin: np.ndarray) -> np.ndarray:
    """``rotation @ R_axis(angle)`` for rotations (3, 3, ...) and cos, sin of the angle (...)."""
    i, j = (axis + 1) % 3, (axis + 2) % 3
    out = rotation.copy()
    out[:, i] = cos * rotation[:, i] + sin * rotation[:, j]
    out[:, j] = cos * rotation[:, j] - sin * rotation[:, i]
    return out


def _sparse(vector: np.ndarray) -> tuple:
    """A constant vector (3, ...) as its nonzero components ((index, component), ...)."""
    return tuple((k, vector[k]) for k in range(3) if np.any(vector[k] != 0.0))


def _apply(rotation: np.ndarray, vector: tuple) -> np.ndarray:
    """``rotation @ vector`` for rotations (3, 3, ...) and a constant vector from _sparse, the
    products by exact zeros left out."""
    terms = [rotation[:, k] * component for k, component in vector]
    return sum(terms[1:], terms[0]) if terms else np.zeros(rotation.shape[1:])


def _rotated_vector(vector: list, axis: int, cos: np.ndarray, sin: np.ndarray) -> list:
    """``R_axis(angle) @ vector`` for a vector given as its 3 components."""
    i, j = (axis + 1) % 3, (axis + 2) % 3
    out = list(vector)
    out[i] = cos * vector[i] - sin * vector[j]
    out[j] = sin * vector[i] + cos * vector[j]
    return out


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` along the first axis of (3, ...) arrays."""
    return np.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


class VectorizedMultiBody:
    """Implements gaitregen.pattern.MultiBodyModel for COMAN over all samples at once.

    What :class:`PinocchioMultiBody`'s per-sample loop computes (module docstring), in numpy:
    the leg IK by :func:`gaitregen.ik.legs_ik_upright_flat`, the rest of the robot as one rigid
    body on the pelvis, the two leg chains by forward kinematics and velocity propagation.

    Args:
        robot: the model; the tree is read from ``robot.pin_model`` once. Each leg must be a
            chain of six revolute joints about the x, y or z axis of placements without rotation,
            the same axes on both sides, with nothing attached below the leg joints (COMAN's);
            otherwise ``ModelError``.
        nominal_joint_positions: [rad] per actuator (actuator order) for the joints the IK does
            not set (waist, arms); default all zero.
        compiled: True: the per-sample kernel in C (``_multibody.c``) if it builds here, else
            numpy; False: numpy (the reference); None (default): as :mod:`gaitregen.backend`
            says (``GAITREGEN_BACKEND``). ``backend`` says which runs: "compiled" or "python".
    """

    def __init__(self, robot: Robot, nominal_joint_positions: np.ndarray | None = None,
                 compiled: bool | None = None):
        if compiled is None:
            compiled = backend.compiled("multibody")
        model = robot.pin_model
        self.mass = pin.computeTotalMass(model)
        nominal = (np.zeros(len(robot.actuator_names)) if nominal_joint_positions is None
                   else np.asarray(nominal_joint_positions, dtype=float))
        q = pin.neutral(model)   # pelvis at the origin, upright
        q[robot.pin_joint_qidx] = nominal
        data = model.createData()
        pin.forwardKinematics(model, data, q)
        if model.joints[1].shortname() != "JointModelFreeFlyer":
            raise ModelError("multi-body model: joint 1 must be the free flyer (pelvis)")
        chains = [[model.getJointId(name) for name in leg_joint_names(side)] for side in SIDES]
        legs = {joint for chain in chains for joint in chain}
        axes = []
        for position, joints in enumerate(zip(*chains)):
            kinds = {model.joints[joint].shortname() for joint in joints}
            parents = {int(model.parents[joint]) for joint in joints}
            expected = {1} if position == 0 else None
            if len(kinds) != 1 or next(iter(kinds)) not in _AXIS_OF_JOINT:
                raise ModelError(f"multi-body model: leg joint {position} is {kinds}, expected "
                                 "the same revolute x, y or z joint on both legs")
            if expected is not None and parents != expected:
                raise ModelError("multi-body model: the hip joints must hang on the pelvis")
            for side, joint in enumerate(joints):
                if position > 0 and model.parents[joint] != chains[side][position - 1]:
                    raise ModelError(f"multi-body model: {model.names[joint]} does not follow "
                                     f"{model.names[chains[side][position - 1]]}")
                if not np.array_equal(model.jointPlacements[joint].rotation, np.eye(3)):
                    raise ModelError(f"multi-body model: {model.names[joint]}'s placement "
                                     "is rotated")
            axes.append(_AXIS_OF_JOINT[next(iter(kinds))])
        for joint in range(2, model.njoints):
            if joint not in legs and int(model.parents[joint]) in legs:
                raise ModelError(f"multi-body model: {model.names[joint]} hangs on a leg")
        self._axes = tuple(axes)
        # per chain position: constants (3, 2, 1) / (2, 1) / (3, 3, 2, 1), legs (left, right)
        def stacked(value):
            return np.stack([value(joint) for joint in joints], axis=-1)[..., None]
        self._placements, self._masses, self._levers, self._inertias = [], [], [], []
        for joints in zip(*chains):
            self._placements.append(stacked(lambda j: model.jointPlacements[j].translation))
            self._masses.append(stacked(lambda j: model.inertias[j].mass))
            self._levers.append(stacked(lambda j: model.inertias[j].lever))
            self._inertias.append(stacked(lambda j: model.inertias[j].inertia))
        self._sparse_placements = [_sparse(t) for t in self._placements]
        self._sparse_levers = [_sparse(lever) for lever in self._levers]
        # mass (2, 1) [kg] at and below each chain position
        self._below = [sum(self._masses[k:]) for k in range(len(self._masses))]
        # pelvis, waist, torso, arms: one rigid body, its COM (3,) [m] in the pelvis frame
        rigid = [j for j in range(1, model.njoints) if j not in legs]
        self._rigid_mass = sum(model.inertias[j].mass for j in rigid)
        self._rigid_com = sum(model.inertias[j].mass * data.oMi[j].act(model.inertias[j].lever)
                              for j in rigid) / self._rigid_mass
        self._kernel = _load_kernel() if compiled else None
        self.backend = "python" if self._kernel is None else "compiled"
        if self._kernel is not None:
            # _multibody.c's constants: masses, rigid COM, then per leg and joint: placement (3),
            # mass, lever (3), inertia (9)
            per_body = [np.concatenate([self._placements[k][:, leg, 0],
                                        self._masses[k][leg], self._levers[k][:, leg, 0],
                                        self._inertias[k][:, :, leg, 0].ravel()])
                        for leg in range(2) for k in range(len(self._axes))]
            self._constants = np.ascontiguousarray(np.concatenate(
                [[self.mass, self._rigid_mass], self._rigid_com, *per_body]), dtype=float)
            self._axes_c = np.ascontiguousarray(self._axes, dtype=np.intc)
            body = robot.description   # the IK's leg (Robot.load: gaitregen.ik's)
            self._ik_constants = np.array([body.hip_offset, body.thigh, body.shank])

    def _compiled(self, dt, pelvis_in_world, l_ankle_in_world, r_ankle_in_world, zmp=False):
        """COM (N, 3) [m], and for ``dt`` [s] not None also ``[P, L]`` (N, 6), or with ``zmp``
        the ZMP (N, 2) [m] (``_zmp``'s floats), from the C kernel, the leg IK included
        (``_multibody.c``'s ``leg_ik``: legs_ik_upright_flat's formulas, the joints' cosines and
        sines from its intermediate quantities)."""
        inputs = (pelvis_in_world, l_ankle_in_world, r_ankle_in_world)
        if all(type(a) is np.ndarray and a.ndim == 2 and a.shape[1] == 3
               and a.dtype == np.float64 and a.flags.c_contiguous for a in inputs) and (
                pelvis_in_world.shape == l_ankle_in_world.shape == r_ankle_in_world.shape):
            pelvis, left, right = inputs   # the patterns' own arrays: as they are (read only)
        else:   # the kernel walks the samples of the pelvis: all three inputs at one length
            pelvis, left, right = (np.ascontiguousarray(a, dtype=float) for a in
                                   np.broadcast_arrays(*(np.atleast_2d(a) for a in inputs)))
            if pelvis.ndim != 2 or pelvis.shape[1] != 3:
                raise ValueError(f"multi-body model: positions must be (N, 3) [m], got "
                                 f"{pelvis.shape}")
        n = pelvis.shape[0]
        com = np.empty((n, 3))
        axes, constants = self._axes_c.ctypes.data, self._constants.ctypes.data
        ik = self._ik_constants.ctypes.data
        if dt is None:
            self._kernel.gr_mb_com_ik(n, axes, constants, ik, pelvis.ctypes.data,
                                      left.ctypes.data, right.ctypes.data, com.ctypes.data)
            return com
        momentum = np.empty((n, 6))
        scratch = np.empty((2, 6, 2, n))   # cosines, sines (joint, leg, sample)
        self._kernel.gr_mb_momentum_ik(n, float(dt), axes, constants, ik, pelvis.ctypes.data,
                                       left.ctypes.data, right.ctypes.data,
                                       scratch[0].ctypes.data, scratch[1].ctypes.data,
                                       com.ctypes.data, momentum.ctypes.data)
        if not zmp:
            return com, momentum
        out = np.empty((n, 2))
        self._kernel.gr_mb_zmp(n, float(dt), self.mass * GRAVITY, com.ctypes.data,
                               momentum.ctypes.data, out.ctypes.data)
        return com, out

    def compiled_model(self):
        """``(axes, constants, IK constants, weight m g [N])``: the model as ``_multibody.c``'s
        kernels take it (arrays: intc, doubles), for a C kernel built on them
        (:mod:`gaitregen.pattern_kernel`); None without the compiled kernel."""
        if self._kernel is None:
            return None
        return self._axes_c, self._constants, self._ik_constants, self.mass * GRAVITY

    def match_com(self, com_target_xy, pelvis, l_ankle, r_ankle, com, sensitivity,
                  tolerance: float, max_iterations: int):
        """Stage 2's chord iteration (:func:`gaitregen.pattern._match_multibody_com`'s loop,
        the same floats) in one kernel call, or None without the kernel: ``pelvis`` (N, 3) [m]
        and its ``com`` (N, 3) [m] updated in place, True when the COM reached the target
        (N, 2) [m] to ``tolerance`` [m] within ``max_iterations``."""
        if self._kernel is None:
            return None
        target = np.ascontiguousarray(com_target_xy, dtype=float)
        sensitivity = np.ascontiguousarray(sensitivity, dtype=float)
        left, right = (np.ascontiguousarray(a, dtype=float) for a in (l_ankle, r_ankle))
        n = pelvis.shape[0]
        written = all(type(a) is np.ndarray and a.dtype == np.float64 and a.flags.c_contiguous
                      and a.flags.writeable and a.flags.aligned for a in (pelvis, com))
        if not (written and pelvis.shape == com.shape == left.shape == right.shape == (n, 3)
                and target.shape == (n, 2) and sensitivity.shape == (2,)):
            return None   # not arrays the kernel can update in place: the caller's loop
        return bool(self._kernel.gr_mb_match_com(
            n, self._axes_c.ctypes.data, self._constants.ctypes.data,
            self._ik_constants.ctypes.data, target.ctypes.data, sensitivity.ctypes.data,
            float(tolerance), int(max_iterations), pelvis.ctypes.data, left.ctypes.data,
            right.ctypes.data, com.ctypes.data))

    def _chains(self, pelvis: np.ndarray, angles: np.ndarray, pelvis_velocity=None,
                rates=None):
        """Leg bodies in chain order for pelvis positions (3, N) [m] and leg angles (6, 2, N)
        [rad] (joint, leg, sample): (mass (2, 1) [kg], COM (3, 2, N) [m]), and with the pelvis
        velocity (3, N) [m/s] and joint ``rates`` (6, 2, N) [rad/s] also the body's COM
        velocity (3, 2, N) [m/s], rotation (3, 3, 2, N) and angular velocity (3, 2, N) [rad/s],
        all in the world frame."""
        cos, sin = np.cos(angles), np.sin(angles)
        rotation = np.broadcast_to(np.eye(3)[:, :, None, None], (3, 3) + angles.shape[1:])
        position = pelvis[:, None, :]                     # (3, 1, N), broadcast to both legs
        velocity = angular = None
        if rates is not None:
            velocity = pelvis_velocity[:, None, :]
            angular = np.zeros((3,) + angles.shape[1:])
        bodies = []
        for k, axis in enumerate(self._axes):
            offset = (self._placements[k] if k == 0
                      else _apply(rotation, self._sparse_placements[k]))
            position = position + offset
            if rates is not None and k > 0:
                velocity = velocity + _cross(angular, offset)
            rotation = _rotated(rotation, axis, cos[k], sin[k])
            lever = _apply(rotation, self._sparse_levers[k])
            com = position + lever
            if rates is None:
                bodies.append((self._masses[k], com))
                continue
            angular = angular + rotation[:, axis] * rates[k]
            com_velocity = velocity + _cross(angular, lever)
            bodies.append((self._masses[k], com, com_velocity, rotation, angular))
        return bodies

    def com_in_world(self, pelvis_in_world, l_ankle_in_world, r_ankle_in_world) -> np.ndarray:
        """Whole-body COM (N, 3) [m]: the legs' first moment by the backward recursion
        ``f_k = m_k l_k + M_k+1 t_k+1 + R_k+1(q_k+1) f_k+1`` (``f_k`` in joint k's frame, ``M``
        the mass below a joint, ``t`` the placements), which needs no rotation matrices (numpy
        path; the C kernel runs the forward kinematics)."""
        if self._kernel is not None:
            return self._compiled(None, pelvis_in_world, l_ankle_in_world, r_ankle_in_world)
        pelvis = np.atleast_2d(np.asarray(pelvis_in_world, dtype=float))
        angles, _ = legs_ik_upright_flat(pelvis, np.atleast_2d(l_ankle_in_world),
                                         np.atleast_2d(r_ankle_in_world))
        cos, sin = np.cos(angles), np.sin(angles)
        last = len(self._axes) - 1
        moment = list(self._masses[last] * self._levers[last])       # 3 x (2, 1), frame 5
        for k in range(last, -1, -1):
            moment = _rotated_vector(moment, self._axes[k], cos[k], sin[k])   # joint k-1's
            constant = (self._below[k] * self._placements[k]
                        + (self._masses[k - 1] * self._levers[k - 1] if k > 0 else 0.0))
            moment = [moment[i] + constant[i] for i in range(3)]
        # both legs' first moment (about the pelvis origin) and the rigid body's
        first = (np.stack(moment).sum(axis=1) + self._rigid_mass * self._rigid_com[:, None]
                 + self.mass * pelvis.T)
        return (first / self.mass).T

    def com_and_zmp_in_world(self, dt, pelvis_in_world, l_ankle_in_world, r_ankle_in_world):
        """``(com_in_world(...), zmp_in_world(dt, ...))``, the same floats: from one pass of the
        C kernel (its momentum pass computes the COM as its COM pass does), else two calls."""
        if self._kernel is not None:
            return self._compiled(dt, pelvis_in_world, l_ankle_in_world, r_ankle_in_world,
                                  zmp=True)
        return (self.com_in_world(pelvis_in_world, l_ankle_in_world, r_ankle_in_world),
                self.zmp_in_world(dt, pelvis_in_world, l_ankle_in_world, r_ankle_in_world))

    def zmp_in_world(self, dt, pelvis_in_world, l_ankle_in_world, r_ankle_in_world) -> np.ndarray:
        if self._kernel is not None:
            return self._compiled(dt, pelvis_in_world, l_ankle_in_world, r_ankle_in_world,
                                  zmp=True)[1]
        pelvis = np.atleast_2d(np.asarray(pelvis_in_world, dtype=float))
        angles, _ = legs_ik_upright_flat(pelvis, np.atleast_2d(l_ankle_in_world),
                                         np.atleast_2d(r_ankle_in_world))
        pelvis = pelvis.T                                  # (3, N)
        pelvis_velocity = _central_difference(pelvis, dt)
        bodies = self._chains(pelvis, angles, pelvis_velocity, _central_difference(angles, dt))
        rigid_com = pelvis + self._rigid_com[:, None]
        first = self._rigid_mass * rigid_com
        linear = self._rigid_mass * pelvis_velocity
        for mass, com, com_velocity, _, _ in bodies:
            first = first + (mass * com).sum(axis=1)
            linear = linear + (mass * com_velocity).sum(axis=1)
        com = first / self.mass                            # (3, N)
        angular = self._rigid_mass * _cross(rigid_com - com, pelvis_velocity)
        for (mass, body_com, com_velocity, rotation, omega), inertia in zip(bodies,
                                                                           self._inertias):
            local = (rotation * omega[:, None]).sum(axis=0)          # R^T w
            spin = (inertia * local[None, :]).sum(axis=1)           # I R^T w
            angular = angular + (mass * _cross(body_com - com[:, None], com_velocity)
                                 + (rotation * spin[None, :]).sum(axis=1)).sum(axis=1)
        momentum = np.concatenate([linear, angular]).T     # (N, 6): [P, L about the COM]
        return _zmp(dt, com.T, momentum, self.mass)


def _central_difference(values: np.ndarray, dt: float) -> np.ndarray:
    """Rates [1/s] of samples along the last axis spaced ``dt`` [s]: central differences,
    one-sided at the ends, zero for a single sample (the reference loop's ``v``)."""
    rates = np.zeros_like(values)
    if values.shape[-1] > 1:
        rates[..., 1:-1] = (values[..., 2:] - values[..., :-2]) / (2 * dt)
        rates[..., 0] = (values[..., 1] - values[..., 0]) / dt
        rates[..., -1] = (values[..., -1] - values[..., -2]) / dt
    return rates
