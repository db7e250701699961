"""The COMAN model: MuJoCo scene, Pinocchio model from the same MJCF, and name lookups.

All ids and addresses are resolved by name once, here; the rest of the package never indexes
``qpos`` or ``sensordata`` with bare numbers.
"""

from __future__ import annotations

import copy
import hashlib
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin

from gaitregen import setupcache
from gaitregen.errors import ModelError

MODEL_DIR = Path(__file__).resolve().parent.parent / "models" / "coman_mjcf"
ROBOT_XML = MODEL_DIR / "coman.xml"
SCENE_XML = MODEL_DIR / "scene.xml"

SIDES = ("left", "right")
# MuJoCo body a scenario push acts on ([[push]] body, at its COM): the pelvis link and the torso.
PUSH_BODY_NAMES = {"pelvis": "Waist", "torso": "DWYTorso"}
_PREFIX = {"left": "L", "right": "R"}
LEG_JOINT_SUFFIXES = ("HipSag", "HipLat", "HipYaw", "KneeSag", "AnkLat", "AnkSag")

# Ankle axis above the sole [m]: URDF l_sole / r_sole frame at z = -0.09 in the foot
# (models/coman_mjcf/README.md, as the rest of this block).
ANKLE_HEIGHT = 0.09
# Hip centre in the pelvis (Waist) frame [m]: HipSag origin (0, +-0.023, 0) + HipLat (0, +-0.0496, 0);
# the three hip axes intersect there.
HIP_OFFSET_Y = 0.0726
THIGH_LENGTH = 0.2258   # hip centre to knee [m], 0.1024 + 0.1234 (URDF joint origins)
SHANK_LENGTH = 0.201    # knee to ankle [m] (URDF joint origin)

# Standing / walking posture of public ADVR/XBot test code [rad].
STANDING_POSTURE = {"HipSag": np.deg2rad(-25.0), "KneeSag": np.deg2rad(50.0),
                    "AnkSag": np.deg2rad(-25.0)}


def apply_model_error(robot: Robot, error) -> None:
    """Make the simulated robot differ from the controller's model (scenario ``[model_error]``,
    a gaitregen.scenario.ModelErrorConfig): changes ``robot.mj_model`` only (the run's own
    copy); Pinocchio's model, which the estimator and the pattern use, stays the MJCF's.

    In this order: every body's mass and inertia times ``mass_scale``; the torso's mass plus
    ``torso_mass_offset`` [kg] (its inertia scaled with it) and its centre of mass moved by
    ``torso_com_offset`` [m] (body frame); the springs' stiffness times ``stiffness_scale``
    (the servo model's position actuators' kp; the motor model's spring tendons, locked ones
    included: gaitregen.actuation); the floor's and soles' sliding friction set to
    ``friction``. Then MuJoCo's derived constants are recomputed (mj_setConst). Nothing is
    touched when ``error`` is the default. Raises ModelError if the torso's mass would not be
    positive."""
    if error.nominal:
        return
    m = robot.mj_model
    if error.mass_scale != 1.0:
        m.body_mass[1:] *= error.mass_scale
        m.body_inertia[1:] *= error.mass_scale
    torso = robot.torso_body_id
    if error.torso_mass_offset != 0.0:
        mass = float(m.body_mass[torso])
        new = mass + error.torso_mass_offset
        if not new > 0.0:
            raise ModelError(f"model_error.torso_mass_offset {error.torso_mass_offset} kg leaves "
                             f"the torso ({mass:.3f} kg) without mass")
        m.body_inertia[torso] *= new / mass
        m.body_mass[torso] = new
    m.body_ipos[torso] += np.asarray(error.torso_com_offset, dtype=float)
    if error.stiffness_scale != 1.0:
        position = m.actuator_biastype == mujoco.mjtBias.mjBIAS_AFFINE
        m.actuator_gainprm[position, 0] *= error.stiffness_scale    # kp
        m.actuator_biasprm[position, 1] *= error.stiffness_scale    # -kp
        m.tendon_stiffness[:] *= error.stiffness_scale              # the rotors' springs
    if error.friction != float(m.geom_friction[robot.floor_geom_id, 0]) or any(
            error.friction != float(m.geom_friction[robot.sole_geom_id[s], 0]) for s in SIDES):
        for geom in (robot.floor_geom_id, *robot.sole_geom_id.values()):
            m.geom_friction[geom, 0] = error.friction
    mujoco.mj_setConst(m, mujoco.MjData(m))


LUMPED_GROUPS = (("HipSag", "HipLat", "HipYaw"), ("KneeSag",), ("AnkLat", "AnkSag"))
"""Each leg's lumped masses (thigh, shank, foot), the joints whose bodies each holds; the last
joint's body carries it. Everything else (pelvis, waist, torso, arms) is the trunk's mass, on the
pelvis (the free flyer): 7 masses, as the paper's Fig. 1 (the grouping assumed: the figure
was not at hand)."""


def lumped_robot(robot: Robot) -> Robot:
    """``robot`` with a 7-mass Pinocchio model (``estimator.model = "lumped"``): the same tree
    and the same MuJoCo model (the same object), but each group's mass (:data:`LUMPED_GROUPS`,
    the trunk) a point mass at the group's centre of mass in the standing posture
    (:data:`STANDING_POSTURE`, arms and waist at 0), fixed to its carrier body; every other
    body massless. What the estimator, the pattern's multi-body stage and the compiled tick read
    from ``pin_model`` is then the lumped model."""
    import dataclasses

    nominal = robot.pin_model
    model = pin.Model(nominal)
    data = model.createData()
    q = pin.neutral(model)
    for side in SIDES:
        for suffix, angle in STANDING_POSTURE.items():
            q[nominal.joints[nominal.getJointId(_PREFIX[side] + suffix)].idx_q] = angle
    pin.forwardKinematics(model, data, q)
    carriers = {}
    for side in SIDES:
        for group in LUMPED_GROUPS:
            ids = [nominal.getJointId(_PREFIX[side] + j) for j in group]
            for i in ids:
                carriers[i] = ids[-1]
    root = 1   # the free flyer: the pelvis
    groups: dict[int, list[int]] = {}
    for j in range(1, model.njoints):
        groups.setdefault(carriers.get(j, root), []).append(j)
    for j in range(1, model.njoints):
        model.inertias[j] = pin.Inertia.Zero()
    for carrier, members in groups.items():
        mass = sum(nominal.inertias[j].mass for j in members)
        com = sum(nominal.inertias[j].mass * data.oMi[j].act(nominal.inertias[j].lever)
                  for j in members) / mass
        lever = data.oMi[carrier].actInv(com)
        model.inertias[carrier] = pin.Inertia(mass, lever, np.zeros((3, 3)))
    return dataclasses.replace(robot, pin_model=model)


def model_hash() -> str:
    """SHA-256 of the robot and scene MJCF files, so a trace names the model it ran on (the
    actuator variant it ran with is the scenario's ``[robot]``, in the trace's metadata)."""
    digest = hashlib.sha256()
    for path in (ROBOT_XML, SCENE_XML):
        digest.update(path.read_bytes())
    return digest.hexdigest()


def leg_joint_names(side: str) -> tuple[str, ...]:
    """The six joints of one leg, pelvis to foot: hip pitch, roll, yaw, knee, ankle roll, pitch."""
    return tuple(_PREFIX[side] + s for s in LEG_JOINT_SUFFIXES)


def _sensor_slice(m: mujoco.MjModel, name: str) -> slice:
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, name)
    if sid < 0:
        raise ModelError(f"sensor {name!r} not in the model")
    adr = m.sensor_adr[sid]
    return slice(adr, adr + m.sensor_dim[sid])


def _id(m: mujoco.MjModel, kind: mujoco.mjtObj, name: str) -> int:
    i = mujoco.mj_name2id(m, kind, name)
    if i < 0:
        raise ModelError(f"{kind.name[6:].lower()} {name!r} not in the model")
    return i


_SCENES: dict[tuple, mujoco.MjModel] = {}   # (path, files' mtime and size, variant) -> model


def _compiled_scene(scene: Path, actuator: str, springs: str) -> mujoco.MjModel:
    """A copy of the scene's compiled MjModel with the actuator variant (gaitregen.actuation),
    compiled once a process per version of the files in its folder (a sweep's worker runs many
    cells: the MJCF compile is ~0.06 s, the copy ~0.01 s). Each caller gets its own copy, so
    changing one changes no other run."""
    from gaitregen import actuation

    scene = scene.resolve()
    stats = ((f.name, f.stat()) for f in scene.parent.iterdir() if f.is_file())
    key = (str(scene), tuple(sorted((name, st.st_mtime_ns, st.st_size) for name, st in stats)),
           actuator, springs)
    if key not in _SCENES:
        if len(_SCENES) >= 4:   # the variants of one version of the files
            _SCENES.clear()
        # from an MJB memo on disk if any
        _SCENES[key] = setupcache.compiled_scene(
            scene, f"{actuator} {springs}".encode(), Path(actuation.__file__),
            lambda: actuation.build_spec(scene, actuator, springs).compile())
    return copy.deepcopy(_SCENES[key])


@dataclass(frozen=True)
class Robot:
    """The MuJoCo scene and the Pinocchio robot model with every index the stack needs.

    Index arrays are in actuator order (``actuator_names``): one series-elastic actuator per
    actuated joint, named as its (link-side) joint. ``actuator`` and ``springs`` are the MuJoCo
    model's variant (scenario ``[robot]``, gaitregen.actuation); the Pinocchio model is the
    link-side robot of ``coman.xml`` whatever they are.
    """

    mj_model: mujoco.MjModel
    pin_model: pin.Model
    actuator: str = "servo"
    springs: str = "free"

    @classmethod
    def load(cls, scene: Path = SCENE_XML, robot: Path = ROBOT_XML, config=None) -> Robot:
        """The scene and the robot model; ``config``: the scenario's ``[robot]``
        (gaitregen.scenario.RobotConfig), its defaults if None."""
        if config is None:
            from gaitregen.scenario import RobotConfig

            config = RobotConfig()
        return cls(_compiled_scene(Path(scene), config.actuator, config.springs),
                   pin.buildModelFromMJCF(str(robot)), config.actuator, config.springs)

    # ---- MuJoCo lookups ----------------------------------------------------------------------
    @cached_property
    def actuator_names(self) -> tuple[str, ...]:
        m = self.mj_model
        return tuple(m.actuator(i).name for i in range(m.nu))

    @cached_property
    def link_qpos_adr(self) -> np.ndarray:
        """qpos address of each actuator's (link-side) joint."""
        m = self.mj_model
        return np.array([m.jnt_qposadr[_id(m, mujoco.mjtObj.mjOBJ_JOINT, j)]
                         for j in self.actuator_names])

    @cached_property
    def link_dof_adr(self) -> np.ndarray:
        m = self.mj_model
        return np.array([m.jnt_dofadr[_id(m, mujoco.mjtObj.mjOBJ_JOINT, j)]
                         for j in self.actuator_names])

    @cached_property
    def motor_qpos_adr(self) -> np.ndarray | None:
        """qpos address of the joint each actuator drives: the rotor's of a joint with a spring
        in the motor model, else the link's; None in the servo model, whose motor position is
        its activation (``mjData.act``)."""
        m = self.mj_model
        if self.actuator == "servo":
            return None
        return np.array([m.jnt_qposadr[m.actuator_trnid[i, 0]] for i in range(m.nu)])

    @cached_property
    def spring_stiffness(self) -> np.ndarray:
        """[N m/rad] each actuator's spring between motor and link (the servo model's kp, the
        motor model's tendon); 0 for a joint with the gearbox only in the motor model."""
        m = self.mj_model
        if self.actuator == "servo":
            return np.array(m.actuator_gainprm[:, 0])
        stiffness = np.zeros(m.nu)
        for i, joint in enumerate(self.actuator_names):
            tendon = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_TENDON, f"{joint}_spring")
            if tendon >= 0:
                stiffness[i] = m.tendon_stiffness[tendon]
        return stiffness

    @cached_property
    def motor_encoder_adr(self) -> np.ndarray | None:
        """sensordata addresses of the motor side's encoders, actuator order: the rotors'
        (``<joint>_motor``) in the motor model, the link's for a joint with the gearbox only;
        None in the servo model (no motor encoder: its motor position is the activation)."""
        if self.actuator == "servo":
            return None
        m = self.mj_model
        return np.array([_sensor_slice(m, f"{j}_motor").start
                         if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, f"{j}_motor") >= 0
                         else _sensor_slice(m, f"{j}_link").start for j in self.actuator_names])

    def joint_readings(self, d: mujoco.MjData) -> tuple[np.ndarray, ...]:
        """(link position [rad], motor position [rad], spring torque [N m], motor torque [N m])
        of every joint, actuator order, all at the instant of ``d.sensordata`` (the start of the
        last physics step): the link encoders; the motor side (the rotors' encoders; in the servo
        model its activation then, ``ctrl - timeconst act_dot``, which its exact first-order
        filter makes the activation the step started from); the springs' torques on the links,
        ``K (motor - link)``, a joint with the gearbox only (the motor model's rigid joints)
        with its motor's torque; and the actuators' torques (``actuator_force``)."""
        s = d.sensordata
        link = s[self.link_encoder_adr]
        if self.motor_encoder_adr is not None:
            motor = s[self.motor_encoder_adr]
        else:
            motor = d.ctrl - self.mj_model.actuator_dynprm[:, 0] * d.act_dot
        torque = np.array(d.actuator_force)
        stiffness = self.spring_stiffness
        spring = np.where(stiffness > 0.0, stiffness * (motor - link), torque)
        return link, motor, spring, torque

    def set_joint_positions(self, d: mujoco.MjData, q: np.ndarray) -> None:
        """Put every joint, motor side and link side, at ``q`` [rad] (actuator order), springs
        relaxed, and the commands there too (``ctrl``; the servo model's activation)."""
        d.qpos[self.link_qpos_adr] = q
        if self.motor_qpos_adr is not None:
            d.qpos[self.motor_qpos_adr] = q
        d.ctrl[:] = q
        if self.mj_model.na:
            d.act[:] = q

    @cached_property
    def robot_body_count(self) -> int:
        """The robot's bodies are 1 .. this (MuJoCo ids): the motor model's rotors come after
        them (gaitregen.actuation)."""
        m = self.mj_model
        return int(np.count_nonzero(m.body_rootid[1:] == self.pelvis_body_id))

    def actuator_index(self, joint: str) -> int:
        return self.actuator_names.index(joint)

    @cached_property
    def leg_actuator_index(self) -> dict[str, np.ndarray]:
        """Actuator indices of each leg's six joints, pelvis to foot."""
        return {s: np.array([self.actuator_index(j) for j in leg_joint_names(s)]) for s in SIDES}

    @cached_property
    def link_encoder_adr(self) -> np.ndarray:
        """sensordata addresses of the link-side encoders, actuator order."""
        return np.array([_sensor_slice(self.mj_model, f"{j}_link").start for j in self.actuator_names])

    @cached_property
    def imu_quat_slice(self) -> slice:
        return _sensor_slice(self.mj_model, "imu_quat")

    @cached_property
    def imu_gyro_slice(self) -> slice:
        return _sensor_slice(self.mj_model, "imu_gyro")

    @cached_property
    def foot_wrench_slice(self) -> dict[str, slice]:
        """Contact sensor per foot: [found, force(3), torque(3), centre of pressure(3)], MuJoCo's
        world."""
        return {s: _sensor_slice(self.mj_model, f"{s[0]}_foot_wrench") for s in SIDES}

    @cached_property
    def pelvis_body_id(self) -> int:
        return _id(self.mj_model, mujoco.mjtObj.mjOBJ_BODY, "Waist")

    @cached_property
    def torso_body_id(self) -> int:
        return _id(self.mj_model, mujoco.mjtObj.mjOBJ_BODY, "DWYTorso")

    @cached_property
    def push_body_id(self) -> dict[str, int]:
        """MuJoCo body id of each push body ([[push]] body: "pelvis", "torso")."""
        return {body: _id(self.mj_model, mujoco.mjtObj.mjOBJ_BODY, name)
                for body, name in PUSH_BODY_NAMES.items()}

    @cached_property
    def foot_body_id(self) -> dict[str, int]:
        return {s: _id(self.mj_model, mujoco.mjtObj.mjOBJ_BODY, f"{_PREFIX[s]}Foot") for s in SIDES}

    @cached_property
    def sole_geom_id(self) -> dict[str, int]:
        return {s: _id(self.mj_model, mujoco.mjtObj.mjOBJ_GEOM, f"{s[0]}_sole") for s in SIDES}

    @cached_property
    def floor_geom_id(self) -> int:
        return _id(self.mj_model, mujoco.mjtObj.mjOBJ_GEOM, "floor")

    @cached_property
    def imu_site_id(self) -> int:
        return _id(self.mj_model, mujoco.mjtObj.mjOBJ_SITE, "imu")

    @cached_property
    def imu_in_pelvis(self) -> np.ndarray:
        """Rotation of the IMU site frame in the pelvis frame (fixed by the MJCF)."""
        m = self.mj_model
        quat = m.site_quat[self.imu_site_id]
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, quat)
        return rot.reshape(3, 3)

    @cached_property
    def total_mass(self) -> float:
        return float(self.mj_model.body_subtreemass[self.pelvis_body_id])

    # ---- Pinocchio lookups -------------------------------------------------------------------
    @cached_property
    def pin_ankle_frame(self) -> dict[str, int]:
        """Pinocchio frame of each foot body (origin on the ankle axes)."""
        return {s: self.pin_model.getFrameId(f"{_PREFIX[s]}Foot") for s in SIDES}

    @cached_property
    def pin_joint_qidx(self) -> np.ndarray:
        """Pinocchio q index of each actuated joint, actuator order."""
        pm = self.pin_model
        return np.array([pm.joints[pm.getJointId(j)].idx_q for j in self.actuator_names])

    def mj_to_pin_q(self, qpos: np.ndarray) -> np.ndarray:
        """MuJoCo qpos [x y z, qw qx qy qz, joints, (the motor model's rotors)] -> Pinocchio q
        [x y z, qx qy qz qw, joints]: the link-side robot's, the rotors left out."""
        q = np.array(qpos[:self.pin_model.nq], dtype=float)
        q[3:7] = qpos[[4, 5, 6, 3]]
        return q

    # ---- configurations ----------------------------------------------------------------------
    def standing_qpos(self, posture: dict[str, float] = STANDING_POSTURE) -> np.ndarray:
        """qpos with the given leg posture (both legs), feet flat and soles touching z = 0.

        The pelvis is placed above the midpoint of the ankles.
        """
        m = self.mj_model
        d = mujoco.MjData(m)
        qpos = m.qpos0.copy()
        for side in SIDES:
            for suffix, angle in posture.items():
                qpos[self.link_qpos_adr[self.actuator_index(_PREFIX[side] + suffix)]] = angle
        if self.motor_qpos_adr is not None:   # the rotors with their links: springs relaxed
            qpos[self.motor_qpos_adr] = qpos[self.link_qpos_adr]
        d.qpos[:] = qpos
        mujoco.mj_kinematics(m, d)
        soles = [d.site(f"{s[0]}_sole").xpos for s in SIDES]
        qpos[0] -= np.mean([p[0] for p in soles])
        qpos[2] -= min(p[2] for p in soles)
        return qpos
