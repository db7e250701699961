"""A regenerated pattern's feet and motion in two compiled calls (``_pattern.c``).

:mod:`gaitregen.regeneration` builds a new pattern from its footsteps and ZMP reference: the
ankles and support phases (:func:`gaitregen.pattern.ankle_trajectories`, ``support_phases``),
the COM by preview control from the estimated state, and the pelvis of Kajita's stages 2 and 3
(``_match_multibody_com``, ``_correct_multibody_zmp``). With numpy and the kernels of
``_multibody.c`` and ``_preview.c`` called one at a time that is some 60 calls, each with its
Python overhead; here it is two, the same operations in the same order, so the same floats
(tests/test_pattern_kernel.py compares them on recorded regenerations).

The power ``u**3`` of the swing profiles is libm's ``pow`` here and numpy's there, which is
libm's too except where numpy uses SVML's on AVX-512 machines (within one unit in the last place).

Each function returns None where the kernel does not apply (``GAITREGEN_BACKEND=python`` or
``pattern`` not compiled, no C compiler, a multi-body model without the compiled kernel, no
stage 3, inputs not float64), and the caller runs the numpy path; otherwise the numpy path's
results, or the error it raises.
"""

from __future__ import annotations

import ctypes
import logging
import subprocess
from pathlib import Path

import numpy as np

from gaitregen import backend, cbuild
from gaitregen.errors import GaitregenError
from gaitregen.multibody import KERNEL_FLAGS
from gaitregen.pattern import (
    MATCH_ITERATIONS,
    MATCH_PROBE,
    MATCH_TOLERANCE,
    SUPPORT_DOUBLE,
    SUPPORT_LEFT,
    SUPPORT_RIGHT,
)
from gaitregen.preview import PreviewController

log = logging.getLogger("gaitregen")

SOURCE = Path(__file__).with_name("_pattern.c")
_P, _INT, _DBL = ctypes.c_void_p, ctypes.c_int, ctypes.c_double
_SIGNATURES = {
    "gr_pattern_feet": (_INT, [_INT, _P, _INT, *[_P] * 6, _DBL, _DBL, _DBL, *[_P] * 4]),
    "gr_pattern_motion": (_INT, [_INT, _DBL, _P, _P, _P, _DBL, _INT, *[_P] * 5, _DBL, _DBL,
                                 _P, _P, _DBL, _DBL, _INT, _INT, *[_P] * 4]),
}
# gr_pattern_motion's return codes
MOTION_OK, MOTION_NO_MEMORY, MOTION_REFERENCE, MOTION_SENSITIVITY, MOTION_ERROR = 0, -1, -2, -3, -4
_CODES = np.array([SUPPORT_DOUBLE, SUPPORT_LEFT, SUPPORT_RIGHT], dtype=np.int8)
_kernel = None   # the loaded library (once per process); False: unavailable


def _load_kernel():
    """The compiled ``_pattern.c`` (ctypes.CDLL), or None without a compiler (logged once)."""
    global _kernel
    if _kernel is None:
        entry = next(k for k in cbuild.KERNELS if k.name == "gaitregen_pattern")
        try:
            _kernel = cbuild.load_library("gaitregen_pattern", SOURCE, entry.optimisation,
                                          _SIGNATURES, flags=KERNEL_FLAGS,
                                          key_extra=entry.key_extra(""))
        except (OSError, subprocess.SubprocessError) as error:
            log.warning("compiled pattern kernel unavailable (%s); using numpy", error)
            _kernel = False
    return _kernel or None


def _kernel_if_compiled():
    return _load_kernel() if backend.compiled("pattern") else None


def prepare() -> None:
    """Loads the kernel now (building it, ~10 s, where ``pip install`` has not), so that no
    regeneration's wall time pays for it (gaitregen.regeneration.Regenerator builds it)."""
    _kernel_if_compiled()


def _doubles(array) -> bool:
    return (type(array) is np.ndarray and array.dtype == np.float64
            and array.flags.c_contiguous)


def feet_and_support(params, footsteps, time: np.ndarray, ankles_at_start,
                     swing_phase_at_start: float = 0.0):
    """``(left ankle (N, 3), right ankle (N, 3), support (N,) int8)``: what
    ``ankle_trajectories(params, footsteps, time, ankles_at_start, swing_phase_at_start)`` and
    ``support_phases(footsteps, time)`` return, or None (the module docstring)."""
    kernel = _kernel_if_compiled()
    starts = [np.asarray(ankles_at_start[side]) for side in ("left", "right")]
    if kernel is None or not _doubles(time) or time.ndim != 1 or not all(
            a.dtype == np.float64 and a.shape == (3,) for a in starts):
        return None
    steps = list(footsteps)
    n, m = time.shape[0], len(steps)
    foot = np.array([0 if s.foot == "left" else 1 for s in steps], dtype=np.intc)
    timing = np.array([(s.start_time, s.touchdown_time, s.single_support_time) for s in steps],
                      dtype=float).reshape(m, 3).T.copy()
    landing = np.array([s.landing_in_world for s in steps], dtype=float).reshape(m, 2)
    start = np.ascontiguousarray(np.stack(starts))
    left, right = np.empty((n, 3)), np.empty((n, 3))
    support = np.empty(n, dtype=np.int8)
    if kernel.gr_pattern_feet(
            n, time.ctypes.data, m, foot.ctypes.data, timing[0].ctypes.data,
            timing[1].ctypes.data, timing[2].ctypes.data, landing.ctypes.data,
            start.ctypes.data, float(swing_phase_at_start), float(params.ankle_height),
            float(params.swing_height), _CODES.ctypes.data, left.ctypes.data, right.ctypes.data,
            support.ctypes.data) != 0:
        return None   # a swing the numpy path raises for: let it raise
    return left, right, support


def motion(multibody, preview: PreviewController, zmp_reference: np.ndarray, initial,
           pelvis_offset, pelvis_height: float, com_height: float, l_ankle: np.ndarray,
           r_ankle: np.ndarray, passes: int):
    """``(com (N, 3), com velocity (N, 3), pelvis (N, 3))`` of a regenerated pattern, or None.

    The COM: ``preview.track(zmp_reference, *initial)``, ``initial`` (2, 3) the x and y
    position [m], velocity [m/s] and acceleration [m/s^2] at sample 0, at ``com_height`` [m];
    the pelvis: the COM plus ``pelvis_offset`` (2,) [m] at ``pelvis_height`` [m], matched to it
    on the multi-body model (stage 2) and corrected ``passes`` (>= 1) times for the multi-body
    ZMP (stage 3, the final motion's COM and ZMP not computed)."""
    kernel = _kernel_if_compiled()
    model = getattr(multibody, "vectorized", multibody)
    compiled = getattr(model, "compiled_model", None)
    arguments = compiled() if compiled is not None else None
    inputs = (zmp_reference, l_ankle, r_ankle)
    if (kernel is None or arguments is None or passes < 1 or preview.kernel_arguments() is None
            or not all(_doubles(a) for a in inputs)):
        return None
    n = zmp_reference.shape[0]
    if zmp_reference.shape != (n, 2) or l_ankle.shape != (n, 3) or r_ankle.shape != (n, 3):
        return None
    axes, constants, ik, weight = arguments
    steps, gains, recursion = preview.kernel_arguments()
    initial = np.ascontiguousarray(initial, dtype=float)
    offset = np.ascontiguousarray(pelvis_offset, dtype=float)
    com, com_velocity, pelvis = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    report = np.empty(4)
    code = kernel.gr_pattern_motion(
        n, preview.dt, axes.ctypes.data, constants.ctypes.data, ik.ctypes.data, weight, steps,
        gains.ctypes.data, recursion.ctypes.data, zmp_reference.ctypes.data, initial.ctypes.data,
        offset.ctypes.data, float(pelvis_height), float(com_height), l_ankle.ctypes.data,
        r_ankle.ctypes.data, MATCH_PROBE, MATCH_TOLERANCE, MATCH_ITERATIONS, int(passes),
        com.ctypes.data, com_velocity.ctypes.data, pelvis.ctypes.data, report.ctypes.data)
    preview.backend = "compiled"
    if code == MOTION_NO_MEMORY:
        raise MemoryError("regenerated pattern: no memory for the motion")
    if code in (MOTION_REFERENCE, MOTION_ERROR):   # as PreviewController.track raises
        raise GaitregenError("zmp_reference contains non-finite values")
    if code == MOTION_SENSITIVITY:   # as _match_multibody_com raises
        raise GaitregenError(f"multi-body COM barely follows the pelvis (d com / d pelvis = "
                             f"{report[:2]}); is com_in_world using the pelvis?")
    if report[2] == 0.0:   # as _match_multibody_com warns
        log.warning("multi-body COM matched to %.2e m only after %d iterations", report[3],
                    MATCH_ITERATIONS)
    return com, com_velocity, pelvis
