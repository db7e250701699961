"""The closed loop's ticks in C (``_loop.c``), and the same interface over the Python loop.

:func:`make_ticker` gives what :func:`gaitregen.experiment.run_experiment` drives: an object that
runs ticks of a :class:`gaitregen.simulation.ClosedLoop` (sensor guard, tick, physics) until the
next tick the Python loop must see, and hands over that tick's :class:`TickState`.

* :class:`CompiledTicks` runs them in C: the pattern sample and its blends, the COM estimator
  (its forward kinematics written out for the model's tree, in place of Pinocchio's, and its
  tilt correction, ``estimator.tilt_correction``), the measured
  ZMP, the two-stage feedback, the leg IK, the swing-foot placement, ``mj_step`` (MuJoCo's own
  library, the one the Python bindings load), :class:`gaitregen.simulation.SensorGuard`, and the
  run's COM-error maxima. It returns after ``count`` ticks, before a tick starting at a push
  time, or after a tick with an *event*: a sensor held, a MuJoCo warning, a non-finite estimate
  (or the first finite one after it), or a foot force crossing a threshold of the step detector
  (:mod:`gaitregen.contacts`). Every tick the Python loop acts on is therefore a tick it sees;
  in between, nothing it computes would change (the step detector only changes state on a
  crossing). For a traced run they gather the trace's state topics at the reference ticks they
  run through (:meth:`CompiledTicks.set_capture`), which the trace's compiled row writer
  (:class:`gaitregen.trace.writer.RowWriter`) writes as frames, a chunk per call.
* :class:`PythonTicks` runs one Python tick per call: the reference implementation, used when
  there is no C compiler or :mod:`gaitregen.backend` asks for it (``GAITREGEN_BACKEND=python``,
  or the loop's own ``GAITREGEN_LOOP=python``).

Realism (gaitregen.simulation's module docstring): with ``sensors.noise`` on,
:meth:`CompiledTicks.advance` hands the C side the rows of gaitregen.sensors.SensorNoise for the
ticks it may run (drawn in Python, in the same 1000-tick chunks the Python loop reads, so both
add the same floats), through ``gr_set_noise``; the command delay's FIFO lives in the C side
from the loop's first tick on.

The C side is configured from public interfaces only: :attr:`ClosedLoop.config` (a
:class:`gaitregen.simulation.LoopConfig`), the robot's ids, the pattern's ``columns`` and
``RunningPattern.followed``. The arrays crossing the boundary (gr_setup's ints and doubles, the
pattern row, ``out[]``, gr_stats) are laid out once, by name, in :mod:`gaitregen.loop_layout`;
``_loop.c`` reads them through the generated ``_loop_layout.h``, and the sizes it was built with
are checked when it is loaded.

The two give the same commands to rounding: 1e-15 rad typically, below 1e-11 over the 4000
ticks of tests/test_compiled.py. The formulas and their order are the same, except the
estimator's kinematics (Pinocchio's vs ``_loop.c``'s, which round differently) and OpenBLAS's 3x3
products. Over a run the two trajectories therefore part like any two runs whose floats differ
in the last bit. On the three paper experiments at seed 0 they gave the same step records and
fall times; tests/test_compiled.py compares a stepping run and a pushed walking run of both.
"""

from __future__ import annotations

import ctypes
import itertools
import logging
import math
import subprocess

import mujoco
import numpy as np

from gaitregen import backend, loop_library
from gaitregen.contacts import LIFTOFF_FORCE, TOUCHDOWN_FORCE
from gaitregen.estimator import (
    MIN_SUPPORT_FORCE,
    TILT_SUPPORT_FORCE,
    ComEstimate,
    ComEstimator,
    KalmanEstimator,
    is_builtin,
)
from gaitregen.feedback import FeedbackOutput
from gaitregen.loop_layout import DOUBLES, INTS, MAX_JOINTS, OUT, ROW, STATS
from gaitregen.model import SIDES
from gaitregen.pattern import GaitPattern, PatternSample
from gaitregen.sensors import row_width
from gaitregen.simulation import ClosedLoop, LoopConfig, SensorReadings, TickState

log = logging.getLogger("gaitregen")

SOURCE = loop_library.SOURCE   # the loop kernel's C source

# _loop.c's events (bits of gr_advance's result)
EVENT_COUNT, EVENT_PUSH, EVENT_HELD, EVENT_WARNING, EVENT_ESTIMATE, EVENT_CONTACT = (
    1, 2, 4, 8, 16, 32)
EVENT_FATAL = 64   # MuJoCo raised a fatal error: advance raises mujoco.FatalError
EVENT_REFERENCE = 128   # a reference tick the Python loop must see (set_wake)
EVENT_CAPTURE = 256     # alone: the captured rows want writing out, the last tick nothing else
REFERENCE_FALL, REFERENCE_TRIGGER = 1, 2   # CompiledTicks.reference_flags' bits
# the arrays CompiledTicks.set_capture gathers from (_loop.c's CAPTURE_*, in order): out[],
# MjData's fields of these names (flat), and a zero
CAPTURE_SOURCES = ("out", "sensordata", "ctrl", "act_dot", "actuator_force", "xpos", "xquat",
                   "subtree_com", "subtree_linvel", "zero")   # "zero": 0.0 (index 0)

_JOINT_TYPES = {"JointModelRX": 0, "JointModelRY": 1, "JointModelRZ": 2,
                "JointModelRevoluteUnaligned": 3}

def make_ticker(loop: ClosedLoop, guard):
    """CompiledTicks for ``loop`` if the C loop builds here and :mod:`gaitregen.backend` asks
    for it (``GAITREGEN_BACKEND``, or ``GAITREGEN_LOOP`` where set), else PythonTicks.
    ``guard``: the run's SensorGuard (used by PythonTicks)."""
    if backend.compiled("loop") and not is_builtin(loop.estimator):
        log.info("estimator %r is not a built-in: running the Python loop",
                 getattr(loop.estimator, "name", "") or type(loop.estimator).__name__)
    elif backend.compiled("loop"):
        try:
            return CompiledTicks(loop, guard)
        except (OSError, subprocess.SubprocessError, ValueError, AttributeError) as error:
            # no compiler, a failed build, or a model _loop.c does not describe
            log.warning("compiled loop unavailable (%s); running the Python loop", error)
    return PythonTicks(loop, guard)


class _PackedReadings(SensorReadings):
    """SensorReadings whose fields are views of one array, ``_packed`` (set after
    construction): :meth:`packed` hands it over instead of concatenating (the recorder's
    ``/sensors``: one copy a frame instead of six)."""

    def packed(self) -> np.ndarray:
        return self._packed


class PythonTicks:
    """One Python tick per :meth:`advance` (the reference; see the module docstring)."""

    backend = "python"

    def __init__(self, loop: ClosedLoop, guard):
        self.loop, self.guard = loop, guard
        self.state: TickState | None = None
        self.held: tuple[str, ...] = ()

    def set_pattern(self, running, time: float) -> None:
        """The loop samples ``running`` itself."""

    def set_checks(self, in_contact, track_max: bool, nan_active: bool) -> None:
        """Every tick is seen: nothing to check here."""

    def advance(self, count: int, next_push: float) -> int:
        """Run one tick unless a push is due first (then none); returns the ticks run."""
        if count < 1 or self.loop.d.time >= next_push - 1e-9:
            return 0
        self.held = self.guard.filter()
        self.state = self.loop.tick()
        return 1

    @property
    def maxima(self) -> tuple[float, float]:
        return 0.0, 0.0

    # the COM-error maxima of the last tick are the caller's to take (CompiledTicks: C's)
    last_tick_tracked = False
    # the physics' own wall time is timed by the compiled ticks only
    physics_time = (math.nan, 0)
    # every tick is the caller's: no reference-tick checks here (CompiledTicks.set_run_checks)
    estimate_error = None
    reference_flags = None

    def set_run_checks(self, *_) -> None:
        pass

    def set_wake(self, *_) -> None:
        pass

    @property
    def ik_unreachable_ticks(self) -> int:
        return self.loop.ik_unreachable_ticks


class CompiledTicks:
    """The ticks of ``loop`` in C (module docstring). ``loop`` must be settled; from then on its
    estimator, feedback and swing state live here (the Python objects are not updated)."""

    backend = "compiled"

    def __init__(self, loop: ClosedLoop, guard):
        self._lib = lib = loop_library.load()
        self.loop = loop
        self._guard = guard
        self._handle = lib.gr_new()
        if not self._handle:
            raise MemoryError("gr_new")
        m, d = loop.m, loop.d
        self._nominal = np.ascontiguousarray(loop.nominal_joints, dtype=float)
        self._sensor_last = np.zeros(m.nsensordata)
        self._held = np.zeros(max(m.nsensor, 1), dtype=np.intc)
        ints, doubles = self._configuration(loop.config)
        self._ints = INTS.pack(ints, np.intc)
        self._doubles = DOUBLES.pack(doubles, float)
        code = lib.gr_setup(self._handle, m._address, d._address, self._ints.ctypes.data,
                            self._doubles.ctypes.data, self._nominal.ctypes.data,
                            self._sensor_last.ctypes.data, self._held.ctypes.data)
        if code != 0:
            raise OSError(f"compiled loop: model does not fit _loop.c's limits (code {code})")
        out = lib.gr_out(self._handle)
        self._out = np.ctypeslib.as_array(out, shape=(OUT.count,))
        self._ran = ctypes.c_int()
        self._ran_ref = ctypes.byref(self._ran)
        self._stats = np.zeros(STATS.count)   # gr_stats
        self._patterns = []      # the patterns whose arrays the C side reads: kept alive
        self._sensor_names = [m.sensor(i).name or f"sensor {i}" for i in range(m.nsensor)]
        self.events = 0
        self._noise = loop.config.sensor_noise          # gaitregen.sensors.SensorNoise or None
        self._tick = loop.tick_count                    # the index of the next tick
        self._noise_rows = None                         # the rows the C side reads: kept alive
        self._noise_first = 0                           # the tick index of its first row
        self._n_enc = len(loop.robot.link_encoder_adr)
        self._out_slices = {name: OUT[name] for name in OUT.fields}
        self._flags_at = OUT.at("reference_flags")
        # out[]'s readings in SensorReadings' order (the encoders' first n_enc of MAX_JOINTS)
        n = self._n_enc
        parts = [OUT["imu_quat_true"], OUT["imu_quat_measured"],
                 slice(OUT["encoders_true"].start, OUT["encoders_true"].start + n),
                 slice(OUT["encoders_measured"].start, OUT["encoders_measured"].start + n),
                 OUT["foot_force_true"], OUT["foot_force"]]
        self._readings_index = np.concatenate([np.arange(p.start, p.stop) for p in parts])
        ends = np.cumsum([0] + [p.stop - p.start for p in parts]).tolist()
        self._readings_slices = [slice(a, b) for a, b in itertools.pairwise(ends)]
        self._row_slices = [ROW[name] for name in ROW.fields]
        self.set_pattern(loop.pattern, d.time)

    def __del__(self):
        handle = getattr(self, "_handle", None)
        if handle:
            self._lib.gr_free(handle)
            self._handle = None

    @staticmethod
    def _configuration(config: LoopConfig) -> tuple[dict, dict]:
        """gr_setup's ints and doubles by name (loop_layout.py INTS, DOUBLES), from the loop's
        public configuration and its robot. Raises OSError for a model _loop.c cannot hold."""
        robot = config.robot
        model = robot.pin_model
        if model.joints[1].shortname() != "JointModelFreeFlyer" or not np.allclose(
                model.jointPlacements[1].homogeneous, np.eye(4), atol=0.0):
            raise OSError("compiled loop: the root is not a free flyer at the origin")
        if model.njoints > MAX_JOINTS or len(robot.link_encoder_adr) > MAX_JOINTS:
            raise OSError(f"compiled loop: more than {MAX_JOINTS} joints")
        wrench = [robot.foot_wrench_slice[s] for s in SIDES]
        qidx = [int(i) for i in robot.pin_joint_qidx]
        ankle_frames = [model.frames[robot.pin_ankle_frame[s]] for s in SIDES]
        if not all(np.array_equal(f.placement.homogeneous, np.eye(4)) for f in ankle_frames):
            raise OSError("compiled loop: an ankle frame is not at its joint")
        gains = config.gains
        estimator = config.estimator
        if not is_builtin(estimator):
            raise ValueError(f"compiled loop: estimator {type(estimator).__name__} is a plug-in")
        ints = {"substeps": config.substeps, "quat_adr": int(robot.imu_quat_slice.start),
                "force_adr": [int(w.start) + 3 for w in wrench],   # vertical force [N]
                "cop_adr": [int(w.start) + 7 for w in wrench],     # centre of pressure [m]
                "foot_body": [int(robot.foot_body_id[s]) for s in SIDES],
                "pelvis_body": int(robot.pelvis_body_id),
                "window_len": (estimator.velocity_window
                               if isinstance(estimator, ComEstimator) else 1),
                "estimator_kind": 1 if isinstance(estimator, KalmanEstimator) else 0,
                "feedback_enabled": int(config.feedback_enabled),
                "swing_feedback": int(config.swing_foot_feedback),
                "ankle_joint": [int(f.parentJoint) for f in ankle_frames],
                "leg_act": [int(a) for s in SIDES for a in robot.leg_actuator_index[s]],
                "n_enc": len(robot.link_encoder_adr),
                "enc_adr": [int(a) for a in robot.link_encoder_adr], "nj": model.njoints,
                "noise_on": int(config.sensor_noise is not None),
                "noise_width": row_width(len(robot.link_encoder_adr)),
                "delay_ticks": config.delay_ticks, "tick_index": config.tick_count}
        if config.delay_ticks and config.tick_count:
            raise ValueError("compiled loop: a delayed loop must be handed over before its "
                             "first tick (its command queue stays in Python)")
        doubles = {"dt": config.timing.control_period, "kp": gains.com_kp, "kd": gains.com_kd,
                   "ki": gains.zmp_ki, "shift_limit": gains.pelvis_shift_limit,
                   "swing_blend_time": config.swing_blend_time,
                   "min_support_force": MIN_SUPPORT_FORCE, "liftoff_force": LIFTOFF_FORCE,
                   "touchdown_force": TOUCHDOWN_FORCE,
                   "hip_offset": robot.description.hip_offset,
                   "thigh_length": robot.description.thigh, "shank_length": robot.description.shank,
                   "imu_to_pelvis_q": config.imu_to_pelvis_quaternion,
                   "imu_to_pelvis_r": config.imu_to_pelvis_rotation,
                   "encoder_quantum": (config.sensor_noise.quantum
                                       if config.sensor_noise is not None else 0.0),
                   "tilt_gain": estimator.tilt_gain, "tilt_support_force": TILT_SUPPORT_FORCE,
                   "tilt_offset": estimator.tilt_offset}
        kalman = (estimator.parameters() if isinstance(estimator, KalmanEstimator)
                  else KalmanEstimator.UNUSED)
        doubles.update({f"kalman_{key}": value for key, value in kalman.items()})
        joints = {name: [] for name in ("joint_parent", "joint_type", "joint_encoder",
                                        "joint_axis", "joint_place_r", "joint_place_p",
                                        "joint_mass", "joint_lever")}
        for j in range(model.njoints):
            joint = model.joints[j]
            name = joint.shortname()
            if j >= 2:
                if name not in _JOINT_TYPES or joint.nq != 1:
                    raise OSError(f"compiled loop: joint {model.names[j]} is a {name}")
                kind, encoder = _JOINT_TYPES[name], qidx.index(joint.idx_q)
                axis = (np.asarray(joint.extract().axis, dtype=float).tolist()
                        if kind == 3 else [0.0, 0.0, 0.0])
            else:
                kind, encoder, axis = 0, 0, [0.0, 0.0, 0.0]
            placement, inertia = model.jointPlacements[j], model.inertias[j]
            for key, value in (("joint_parent", [int(model.parents[j])]), ("joint_type", [kind]),
                               ("joint_encoder", [encoder]), ("joint_axis", axis),
                               ("joint_place_r", placement.rotation.ravel().tolist()),
                               ("joint_place_p", placement.translation.tolist()),
                               ("joint_mass", [float(inertia.mass)]),
                               ("joint_lever", inertia.lever.tolist())):
                joints[key] += value
        for key, values in joints.items():
            (ints if key in INTS.fields else doubles)[key] = values
        return ints, doubles

    # ---- what the Python loop changes --------------------------------------------------------
    def set_pattern(self, running, time: float) -> None:
        """Follow ``running`` (a RunningPattern, or a GaitPattern) from ``time`` [s] on: its
        chain of blends (any depth), without the levels a blend that ended by ``time`` has made
        unreachable."""
        levels = []
        node = running if isinstance(running, GaitPattern) else running.followed
        while not isinstance(node, GaitPattern):   # a blend (RunningPattern.followed)
            if time >= node.start + node.duration:   # this blend is over: nothing below matters
                levels.append((node.new, None))
                break
            levels.append((node.new, node))
            node = node.old
        else:
            levels.append((node, None))
        levels.reverse()
        self._patterns = [pattern for pattern, _ in levels]
        for level, (pattern, blend) in enumerate(levels):
            if pattern.columns.shape[1] != ROW.count or not pattern.columns.flags.c_contiguous:
                raise OSError("compiled loop: the pattern's columns are not loop_layout.ROW's")
            code = self._lib.gr_set_pattern(
                self._handle, level, pattern.columns.ctypes.data, pattern.support.ctypes.data,
                pattern.columns.shape[0], pattern.start_time, pattern.samples_per_second,
                blend.start if blend is not None else 0.0,
                blend.duration if blend is not None else 0.0)
            if code != 0:
                raise OSError("compiled loop: bad pattern")

    def set_checks(self, in_contact, track_max: bool, nan_active: bool) -> None:
        """The step detector's contact states (left, right), whether the COM-error maxima are
        tracked (not after a fall), and whether a non-finite-estimate run is open."""
        self._lib.gr_set_checks(self._handle, int(in_contact[0]), int(in_contact[1]),
                                int(track_max), int(nan_active))

    # ---- running -----------------------------------------------------------------------------
    def advance(self, count: int, next_push: float) -> int:
        """Run up to ``count`` ticks (module docstring); returns the ticks run (0: a push is due).

        Raises mujoco.FatalError when MuJoCo raises one inside a tick (as ``mujoco.mj_step``
        does for the Python loop); the data are then not a simulation state any more."""
        if self._noise is not None and count > 0:   # the noise rows of these ticks
            rows, first = self._noise.rows(self._tick, count)
            # only a new block (a ctypes call each advance cost ~0.8 ms per simulated second)
            if rows is not self._noise_rows or first != self._noise_first:
                self._noise_rows, self._noise_first = rows, first
                self._lib.gr_set_noise(self._handle, rows.ctypes.data, first, len(rows))
        self.events = self._lib.gr_advance(self._handle, count, next_push, self._ran_ref)
        self._tick += self._ran.value
        if self.events & EVENT_FATAL:
            raise mujoco.FatalError(self._lib.gr_error().decode(errors="replace"))
        return self._ran.value

    def set_capture(self, sources, capacity: int) -> None:
        """At each reference tick :meth:`advance` runs through without returning (set_wake's
        ``skip_reference``), gather one row: element j is ``sources[j]`` = (array, index), an
        array of :data:`CAPTURE_SOURCES` (flat) read after the tick, as the Python loop would at
        a reference tick it sees. When the last of ``capacity`` rows is filled, or a row is from
        :meth:`set_capture_deadline`'s time on, it returns after that tick with
        :data:`EVENT_CAPTURE` alone (the rows want writing out; :meth:`captured` hands them
        over), so none is lost. Raises ValueError for an index out of its array."""
        pairs = np.array([(CAPTURE_SOURCES.index(name), index) for name, index in sources],
                         dtype=np.intc).reshape(-1, 2)
        rows = np.zeros((capacity, len(pairs)))
        if self._lib.gr_set_capture(self._handle, pairs.ctypes.data, len(pairs),
                                    rows.ctypes.data, capacity) != 0:
            raise ValueError("compiled loop: a capture index is out of its array")
        self._capture = (pairs, rows)   # the C side reads and writes them: kept alive

    def set_capture_deadline(self, log_time_ns: float) -> None:
        """From a reference tick at ``log_time_ns`` (its time x 1e9, rounded) on, :meth:`advance`
        returns after capturing it (:data:`EVENT_CAPTURE`; ``-math.inf``: at every one; the
        default)."""
        self._lib.gr_set_capture_deadline(self._handle, float(log_time_ns))

    def capture_now(self) -> bool:
        """Gather a row of the present state (a tick the Python loop sees) after those waiting;
        False if ``capacity`` rows are waiting (none gathered)."""
        return self._lib.gr_capture_now(self._handle) == 0

    @property
    def library(self):
        """The compiled loop's library these ticks run on (``loop_library.load()``)."""
        return self._lib

    def captured(self) -> np.ndarray:
        """The rows waiting, in tick order (a view; they stay until :meth:`clear_capture`)."""
        return self._capture[1][:self._lib.gr_capture_count(self._handle)]

    def clear_capture(self) -> None:
        """Drop the rows waiting (written): the next one captured is the first."""
        self._lib.gr_clear_capture(self._handle)

    @property
    def readings_out_index(self) -> np.ndarray:
        """Where out[] holds the sensor readings, in SensorReadings' order (its ``packed``)."""
        return self._readings_index

    @property
    def last_tick_tracked(self) -> bool:
        """Whether the last tick's COM errors are in :attr:`maxima` (every tick's, but one that
        moved a MuJoCo warning counter: the Python loop judges that tick first)."""
        return not self.events & EVENT_WARNING

    @property
    def held(self) -> tuple[str, ...]:
        """Names of the sensors the last tick held (SensorGuard.filter's result)."""
        if not self.events & EVENT_HELD:
            return ()
        count = int(self._read_stats()[STATS.at("n_held")])
        return tuple(self._sensor_names[i] for i in self._held[:count].tolist())

    @property
    def state(self) -> TickState:
        """The last tick's TickState (fresh arrays), read from out[] by loop_layout.OUT."""
        o = self._out.copy()
        at = self._out_slices   # OUT's fields: slices, looked up once
        row = o[at["reference"]]
        ref = PatternSample(float(o[at["time"]][0]), *(row[where] for where in self._row_slices),
                            int(o[at["support"]][0]))
        feedback = (FeedbackOutput(o[at["zmp_modified"]], o[at["pelvis_shift"]],
                                   o[at["com_error"]].copy())
                    if o[at["feedback_valid"]][0] else None)
        valid = bool(o[at["zmp_valid"]][0])
        readings = None
        if o[at["readings_valid"]][0]:   # gathered in one, SensorReadings' fields its views
            packed = o[self._readings_index]
            a, b, c, d, e, f = self._readings_slices
            readings = tuple.__new__(_PackedReadings, (packed[a], packed[b], packed[c],
                                                       packed[d], packed[e], packed[f]))
            readings._packed = packed
        return TickState(ref.time, ref, ComEstimate(o[at["position"]], o[at["velocity"]]),
                         feedback, o[at["zmp_measured_in_world"]] if valid else None,
                         o[at["zmp_in_sim"]] if valid else None, o[at["foot_force"]],
                         o[at["pelvis_command_in_world"]], o[at["com_error"]], readings)

    def _read_stats(self) -> np.ndarray:
        self._lib.gr_stats(self._handle, self._stats.ctypes.data)
        return self._stats

    @property
    def maxima(self) -> tuple[float, float]:
        """The largest COM error (estimate, true) [m] over the ticks tracked."""
        stats = self._read_stats()
        return float(stats[STATS.at("max_err")]), float(stats[STATS.at("max_true_err")])

    @property
    def ik_unreachable_ticks(self) -> int:
        return int(self._read_stats()[STATS.at("ik_unreachable_ticks")])

    def set_run_checks(self, ref_every: int, falls) -> None:
        """The run's reference ticks, every ``ref_every`` ticks from tick 0, and its fall
        detector (contacts.py FallDetector): from then on the C ticks sum the estimate's error
        at each (:attr:`estimate_error`) and judge falls for :meth:`set_wake`."""
        robot = falls.robot
        self._lib.gr_set_run_checks(self._handle, int(ref_every), int(robot.torso_body_id),
                                    int(robot.floor_geom_id), int(robot.sole_geom_id["left"]),
                                    int(robot.sole_geom_id["right"]),
                                    float(falls.pelvis_min_height), float(falls.min_cos_tilt))

    def set_wake(self, skip_reference: bool, threshold: float = math.inf,
                 omega: float = 1.0) -> None:
        """With ``skip_reference``, :meth:`advance` runs through the reference ticks at which
        nothing needs the Python loop and stops (EVENT_REFERENCE) at those that may: a fall
        candidate, or a COM-error measure (:meth:`Regenerator.due`'s, bounded above) at
        ``threshold`` [m] or more (inf: no regeneration); ``omega`` [1/s] the LIP's."""
        self._lib.gr_set_wake(self._handle, int(skip_reference), float(threshold), float(omega))

    @property
    def reference_flags(self) -> int | None:
        """At a reference tick (:meth:`set_run_checks`), what the caller may have to do there:
        ``REFERENCE_FALL`` (a fall candidate) and ``REFERENCE_TRIGGER`` (a COM-error measure at
        :meth:`set_wake`'s threshold or above) bits; None when the last tick was not judged
        (a MuJoCo warning ended it: the caller checks everything)."""
        if not self.last_tick_tracked:
            return None
        return int(self._out[self._flags_at])

    @property
    def estimate_error(self) -> tuple[float, float, float, float, int]:
        """The estimate's errors summed at the reference ticks before a fall (set_run_checks;
        experiment.py Experiment._estimate_error): position sum of squares [m^2] and max [m],
        velocity sum of squares [m^2/s^2] and max [m/s], samples."""
        stats = self._read_stats()
        sums = stats[STATS["estimate_error"]].tolist()
        return (*sums, int(stats[STATS.at("estimate_samples")]))

    @property
    def physics_time(self) -> tuple[float, int]:
        """([s] wall time the ticks spent in ``mj_step``, the number of those steps): the bare
        physics of this very run, the unit of ``gaitregen bench``'s ratios."""
        stats = self._read_stats()
        return float(stats[STATS.at("physics_time")]), int(stats[STATS.at("physics_steps")])

    @property
    def tilt_offset(self) -> tuple[float, float]:
        """The estimator's tilt-correction offset (x, y) [rad] (ComEstimator.tilt_offset)."""
        x, y = self._read_stats()[STATS["tilt_offset"]].tolist()
        return x, y
