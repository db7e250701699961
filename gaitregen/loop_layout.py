"""The one layout of the arrays that cross the C boundary of the compiled loop (``_loop.c``).

:mod:`gaitregen.compiled` fills two configuration arrays (:data:`INTS`, :data:`DOUBLES`) for
``gr_setup`` and reads the last tick's state from ``out[]`` (:data:`OUT`); ``_loop.c`` reads the
same arrays through the offsets of ``_loop_layout.h``, which is generated from the tables here::

    python -m gaitregen.loop_layout      # rewrites gaitregen/_loop_layout.h

tests/test_compiled.py checks that the checked-in header is what the tables give, and
:mod:`gaitregen.compiled` checks the array sizes the library was built with at load time.
Per-joint blocks have :data:`MAX_JOINTS` slots (joint ``j`` at ``offset + j * width``), so every
offset is a constant.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np

from gaitregen.pattern import SAMPLED_COLUMNS

HEADER = Path(__file__).with_name("_loop_layout.h")

MAX_JOINTS = 64      # Pinocchio joints (universe, free flyer, revolute joints) _loop.c holds
MAX_WINDOW = 4096    # [samples] the estimator's velocity window _loop.c holds (paper: 30)


class Field(NamedTuple):
    name: str
    offset: int
    size: int
    doc: str


class Layout:
    """Named blocks of one flat array, in order: ``name -> slice``."""

    def __init__(self, prefix: str, blocks: tuple[tuple[str, int, str], ...]):
        self.prefix = prefix
        self.fields: dict[str, Field] = {}
        offset = 0
        for name, size, doc in blocks:
            self.fields[name] = Field(name, offset, size, doc)
            offset += size
        self.count = offset

    def __getitem__(self, name: str) -> slice:
        field = self.fields[name]
        return slice(field.offset, field.offset + field.size)

    def at(self, name: str) -> int:
        """The offset of a one-value field."""
        field = self.fields[name]
        if field.size != 1:
            raise KeyError(f"{self.prefix} layout: {name} has {field.size} values")
        return field.offset

    def pack(self, values: dict, dtype) -> np.ndarray:
        """The array with every field from ``values`` (name -> scalar or sequence); a per-joint
        block may be given shorter than its slots (the rest stay 0). Every field must be given."""
        missing = self.fields.keys() - values.keys()
        unknown = values.keys() - self.fields.keys()
        if missing or unknown:
            raise ValueError(f"{self.prefix} layout: missing {sorted(missing)}, "
                             f"unknown {sorted(unknown)}")
        array = np.zeros(self.count, dtype=dtype)
        for name, value in values.items():
            flat = np.ravel(np.asarray(value, dtype=dtype))
            field = self.fields[name]
            if flat.size > field.size:
                raise ValueError(f"{self.prefix} layout: {name} has {flat.size} values, "
                                 f"room for {field.size}")
            array[field.offset:field.offset + flat.size] = flat
        return array

    def c_lines(self) -> list[str]:
        lines = []
        for field in self.fields.values():
            macro = f"{self.prefix}_{field.name.upper()}"
            lines.append(f"#define {macro} {field.offset}   /* {field.size}: {field.doc} */")
        lines.append(f"#define {self.prefix}_COUNT {self.count}")
        return lines


_J = MAX_JOINTS

# the pattern row gr_set_pattern's columns hold (GaitPattern.columns), PatternSample's order
ROW = Layout("GR_ROW", tuple((name, width, f"PatternSample.{name}") for name, width in
                             SAMPLED_COLUMNS))

INTS = Layout("GR_I", (
    ("substeps", 1, "physics steps per control tick"),
    ("quat_adr", 1, "sensordata address of the IMU quaternion (w, x, y, z)"),
    ("force_adr", 2, "sensordata address of each foot's vertical force, (left, right)"),
    ("cop_adr", 2, "sensordata address of each foot's centre of pressure (x, y, z)"),
    ("foot_body", 2, "MuJoCo body id of each foot"),
    ("pelvis_body", 1, "MuJoCo body id of the pelvis"),
    ("window_len", 1, "estimator velocity window [samples]"),
    ("feedback_enabled", 1, "0/1: the two-stage COM feedback"),
    ("swing_feedback", 1, "0/1: the swing-foot placement"),
    ("ankle_joint", 2, "Pinocchio joint of each ankle frame"),
    ("leg_act", 12, "actuator index of each leg joint, left 6 then right 6"),
    ("n_enc", 1, "link encoders"),
    ("enc_adr", _J, "sensordata address of each link encoder"),
    ("nj", 1, "Pinocchio joints"),
    ("joint_parent", _J, "per joint: parent joint"),
    ("joint_type", _J, "per joint: 0 RX, 1 RY, 2 RZ, 3 revolute about joint_axis"),
    ("joint_encoder", _J, "per joint: index of its encoder"),
    ("noise_on", 1, "0/1: sensor noise rows (gaitregen.sensors) are added to the readings"),
    ("noise_width", 1, "values per noise row (gaitregen.sensors.row_width)"),
    ("delay_ticks", 1, "[ticks] sensor-to-command delay (controller.delay_ticks)"),
    ("tick_index", 1, "the index of the next tick (ClosedLoop.tick_count)"),
    ("estimator_kind", 1, "0: kryczka2015 (moving average), 1: kalman (estimator.py)"),
))

DOUBLES = Layout("GR_D", (
    ("dt", 1, "[s] control period"),
    ("kp", 1, "[-] feedback K_p^COM"),
    ("kd", 1, "[s] feedback K_d^COM"),
    ("ki", 1, "[-] feedback K_i^ZMP per tick"),
    ("shift_limit", 1, "[m] pelvis shift limit"),
    ("swing_blend_time", 1, "[s] swing-foot placement ramp"),
    ("min_support_force", 1, "[N] estimator's support threshold"),
    ("liftoff_force", 1, "[N] step detector's lift-off threshold"),
    ("touchdown_force", 1, "[N] step detector's touchdown threshold"),
    ("hip_offset", 1, "[m] IK hip offset"),
    ("thigh_length", 1, "[m] IK thigh"),
    ("shank_length", 1, "[m] IK shank"),
    ("imu_to_pelvis_q", 4, "IMU-to-pelvis quaternion (w, x, y, z)"),
    ("imu_to_pelvis_r", 9, "IMU-to-pelvis rotation, row-major"),
    ("joint_axis", 3 * _J, "per joint: revolute axis (3)"),
    ("joint_place_r", 9 * _J, "per joint: placement rotation, row-major (9)"),
    ("joint_place_p", 3 * _J, "per joint: placement translation [m] (3)"),
    ("joint_mass", _J, "per joint: body mass [kg]"),
    ("joint_lever", 3 * _J, "per joint: body COM in the joint frame [m] (3)"),
    ("encoder_quantum", 1, "[rad] link-encoder quantisation step (0: none)"),
    ("tilt_gain", 1, "[-] per-tick gain of the estimator's tilt correction (0: none)"),
    ("tilt_support_force", 1, "[N] the tilt correction's per-foot load threshold"),
    ("tilt_offset", 2, "[rad] the tilt correction's offset (x, y) the loop starts with"),
    ("kalman_a", 25, "the Kalman filter's transition A, row-major (5 x 5; estimator.py)"),
    ("kalman_b", 5, "its input column B (the ZMP's)"),
    ("kalman_h", 10, "its measurement matrix H, row-major (2 x 5)"),
    ("kalman_q", 25, "its process noise per tick Q, row-major (5 x 5) [SI]"),
    ("kalman_r", 2, "[m^2] its measurement variances (y_ref, y_odo)"),
    ("kalman_p", 25, "its first covariance P, row-major (5 x 5) [SI]"),
    ("kalman_z_gain", 1, "[-] per-tick gain of the vertical velocity's low-pass"),
    ("kalman_ankle_height", 1, "[m] the ankle axis above the sole (the odometry's roll lever)"),
    ("kalman_flat", 3, "[m] the centre of pressure's flat-foot bounds: toe, heel (x), half width"),
))

OUT = Layout("GR_O", (
    ("time", 1, "[s] tick start"),
    ("reference", ROW.count, "pattern row (GR_ROW_*)"),
    ("support", 1, "pattern support (0 double, 1 left, 2 right)"),
    ("position", 3, "[m] COM estimate, pattern's world"),
    ("velocity", 3, "[m/s] COM velocity estimate, pattern's world"),
    ("com_error", 2, "[m] COM estimate - reference, x y (every tick)"),
    ("feedback_valid", 1, "0/1: the feedback ran"),
    ("zmp_modified", 2, "[m] modified ZMP reference, pattern's world"),
    ("pelvis_shift", 2, "[m] integrated pelvis shift"),
    ("zmp_valid", 1, "0/1: a foot was loaded"),
    ("zmp_measured_in_world", 2, "[m] measured ZMP, pattern's world (the estimator's frame)"),
    ("zmp_in_sim", 2, "[m] measured ZMP, MuJoCo's world"),
    ("foot_force", 2, "[N] vertical, (left, right)"),
    ("pelvis_command_in_world", 3, "[m] pelvis position the IK was given, pattern's world"),
    ("reference_flags", 1, ("at a reference tick (set_run_checks): 1 a fall candidate, 2 the "
                            "trigger's COM-error measure at its threshold or above")),
    ("readings_valid", 1, "0/1: the readings below were filled (sensor noise on)"),
    ("imu_quat_true", 4, "IMU orientation read (w, x, y, z), MuJoCo's world"),
    ("imu_quat_measured", 4, "the same with the sensor noise"),
    ("encoders_true", _J, "[rad] link encoders read, actuator order"),
    ("encoders_measured", _J, "[rad] the same with the sensor noise"),
    ("foot_force_true", 2, "[N] vertical force read (left, right); foot_force: measured"),
))

# gr_stats' array
STATS = Layout("GR_S", (
    ("max_err", 1, "[m] largest COM error, estimate"),
    ("max_true_err", 1, "[m] largest COM error, true COM"),
    ("ik_unreachable_ticks", 1, "ticks with an unreachable leg"),
    ("n_held", 1, "sensors held in the last tick"),
    ("tilt_offset", 2, "[rad] the estimator's tilt-correction offset (x, y), world frame"),
    ("physics_time", 1, "[s] wall time spent in mj_step by the ticks (machine-dependent)"),
    ("physics_steps", 1, "mj_step calls by the ticks"),
    ("estimate_error", 4, ("estimate vs true COM at the reference ticks before a fall: sum "
                           "of squares [m^2] and max [m] of the position, then the velocity's")),
    ("estimate_samples", 1, "reference ticks in estimate_error"),
))

LAYOUTS = (ROW, INTS, DOUBLES, OUT, STATS)


def header_text() -> str:
    """The text of ``_loop_layout.h``."""
    lines = ["/* Generated by `python -m gaitregen.loop_layout` from gaitregen/loop_layout.py: do "
             "not edit.", " * The offsets of the arrays gaitregen/compiled.py and _loop.c share "
             "(tests/test_compiled.py", " * checks this file against the tables). */",
             "#ifndef GAITREGEN_LOOP_LAYOUT_H", "#define GAITREGEN_LOOP_LAYOUT_H", "",
             f"#define GR_MAX_JOINTS {MAX_JOINTS}", f"#define GR_MAX_WINDOW {MAX_WINDOW}"]
    for layout in LAYOUTS:
        lines += ["", *layout.c_lines()]
    lines += ["", "#endif", ""]
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    path = Path(argv[0]) if argv else HEADER
    path.write_text(header_text())
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
