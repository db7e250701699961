"""ZMP preview control on the cart-table model (Kajita et al., ICRA 2003).

The COM of each horizontal axis is a cart of state ``x = [c, c', c'']`` (position [m], velocity
[m/s], acceleration [m/s^2]) driven by its jerk ``u`` [m/s^3], sampled at ``dt``:

    x(k+1) = A x(k) + B u(k),    p(k) = C x(k) = c(k) - (com_height / g) c''(k)

with ``p`` the cart-table ZMP [m]. The controller minimises
``sum Qe e(i)^2 + R du(i)^2`` with ``e = p - p_ref``, in the integral-augmented (incremental)
form of Katayama et al. 1985 that Kajita uses: augmented state ``[e(k), x(k) - x(k-1)]``,

    A~ = [[1, C A], [0, A]],   B~ = [C B; B],   Q~ = diag(Qe, 0, 0, 0),

``P`` from the discrete algebraic Riccati equation of ``(A~, B~, Q~, R)`` and, with
``S = R + B~' P B~``,

    K  = S^-1 B~' P A~ = [G_I, G_x]
    G_p(j) = -S^-1 B~' ((A~ - B~ K)')^(j-1) P I~,   I~ = [1, 0, 0, 0]',   j = 1 .. N_L

(``G_p(1) = -G_I``). Summed over time, the control law is

    u(k) = -G_I sum_{i<=k} e(i) - G_x x(k) - sum_{j=1..N_L} G_p(j) p_ref(k+j).

The gains depend only on ``dt``, ``com_height`` and the weights, so they are built once in the
constructor; :meth:`PreviewController.track` only runs the recursion.

The recursion is linear and time-invariant in ``z(k) = [sum_{i<k} e(i), c(k), c'(k), c''(k)]``
driven by ``[p_ref(k), sum_j G_p(j) p_ref(k+j)]``: ``z(k+1) = F z(k) + G u(k)``. ``track`` runs
the feedforward sums and the plain-float recursion compiled (``_preview.c``: the same operations
in the same order as the Python reference, so the same floats on every machine; about 25 us for
600 samples and two axes) where a C compiler is present; without one, it takes the feedforward
from a numpy product (BLAS) and runs the recursion in the eigenbasis of ``F`` (four first-order
recursions ``w(k+1) = lambda w(k) + g u(k)``, one ``scipy.signal.lfilter`` call each, in
compiled code) instead of a Python loop over samples; it agrees with the plain-float recursion
(``track(..., recursion=True)``, the reference) to a few 1e-13 m for the patterns' references
(tests/test_preview.py), the eigenvector matrix of ``F`` having a condition number of about 2e4.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import importlib.util
import logging
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from gaitregen import backend, cbuild
from gaitregen.errors import GaitregenError
from gaitregen.lip import GRAVITY

log = logging.getLogger("gaitregen")

_SOURCE = Path(__file__).with_name("_preview.c")
_kernel = None   # the loaded _preview.c, False when it cannot be built


def _solve_discrete_are(*matrices: np.ndarray) -> np.ndarray:
    """``scipy.linalg.solve_discrete_are(a, b, q, r)``, kept in the cache directory under the
    inputs' bytes and scipy's version file: importing scipy.linalg costs ~0.3 s, a third of a
    run's start-up; the file holds scipy's own floats, so the gains are the same either way."""
    scipy = importlib.util.find_spec("scipy")   # found, not imported
    digest = hashlib.sha256(Path(scipy.origin).with_name("version.py").read_bytes())
    for matrix in matrices:
        digest.update(repr(matrix.shape).encode() + np.ascontiguousarray(matrix, float).tobytes())
    path = cbuild.cache_directory() / f"dare_{digest.hexdigest()[:20]}.npy"
    try:
        kept = np.load(path)
        size = matrices[0].shape[0]
        if kept.shape == (size, size) and kept.dtype == float and np.isfinite(kept).all():
            return kept
    except (OSError, ValueError, EOFError):   # not there yet, or unreadable: solve again
        pass
    from scipy.linalg import solve_discrete_are

    solution = solve_discrete_are(*matrices)
    cbuild.write_atomically(path, lambda scratch: np.save(scratch, solution))
    return solution


def _load_kernel():
    """The compiled recursion (ctypes.CDLL), built at first use; None without a compiler."""
    global _kernel
    if _kernel is None:
        p = ctypes.c_void_p
        integer = ctypes.c_int
        try:
            _kernel = cbuild.load_library(
                "gaitregen_preview", _SOURCE, "-O3",   # -O3: the feedforward's loop vectorised
                {"gr_preview_track": (integer, [integer, integer, p, integer, p, p, p, p])})
        except (OSError, subprocess.SubprocessError) as error:
            log.warning("compiled preview recursion unavailable (%s); using the modal form", error)
            _kernel = False
    return _kernel or None


@dataclass(frozen=True, eq=False)
class CartTableTrajectory:
    """Output of :meth:`PreviewController.track`, one row per reference sample.

    Every array has the shape of the ZMP reference ((N,) or (N, d) for d axes).

    Attributes:
        position: COM position [m].
        velocity: COM velocity [m/s].
        acceleration: COM acceleration [m/s^2].
        zmp: cart-table ZMP ``position - (com_height / g) acceleration`` [m].
    """

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    zmp: np.ndarray


class PreviewController:
    """Kajita's ZMP preview controller for one COM height and sampling period.

    Args:
        dt: sampling period [s] (the pattern uses 0.01 s, the paper's 10 ms reference period).
        com_height: cart height, the constant COM height [m].
        preview_time: preview horizon [s]; 1.6 s as in Kajita et al. 2003 (their Fig. 7), which
            is many LIP time constants for COMAN (k = sqrt(0.5/9.81) = 0.23 s).
        q_error: ZMP error weight ``Qe`` [1/m^2]; 1.0 as in Kajita et al. 2003.
        r_jerk: jerk increment weight ``R`` [s^6/m^2]; 1e-6 as in Kajita et al. 2003 (assumed to
            carry over: their dt is 5 ms, ours 10 ms; the tests check the tracking it gives).
    """

    def __init__(self, dt: float, com_height: float, preview_time: float = 1.6,
                 q_error: float = 1.0, r_jerk: float = 1e-6):
        for name, value in (("dt", dt), ("com_height", com_height),
                            ("preview_time", preview_time), ("q_error", q_error),
                            ("r_jerk", r_jerk)):
            if not (np.isfinite(value) and value > 0.0):
                raise GaitregenError(f"PreviewController: {name} must be > 0, got {value!r}")
        self._dt = float(dt)
        self.backend = "none"   # what the last track ran (track's ``recursion``)
        self._com_height = float(com_height)
        self._preview_steps = max(1, round(preview_time / dt))
        self._preview_time = self._preview_steps * self._dt
        self._zmp_lever = self._com_height / GRAVITY  # [s^2] c - lever * c'' is the ZMP
        # the gains: a pure function of these numbers, designed once a process (every run of a
        # sweep's worker builds the same controllers); its arrays are read-only
        self.__dict__.update(_design(self._dt, self._com_height, self._preview_steps,
                                     float(q_error), float(r_jerk)))

    @property
    def dt(self) -> float:
        """Sampling period [s]."""
        return self._dt

    @property
    def com_height(self) -> float:
        """Cart height [m]."""
        return self._com_height

    @property
    def preview_steps(self) -> int:
        """Number of preview samples ``N_L`` [-]."""
        return self._preview_steps

    @property
    def preview_time(self) -> float:
        """Preview horizon actually used, ``preview_steps * dt`` [s]."""
        return self._preview_time

    @property
    def integral_gain(self) -> float:
        """``G_I`` [1/(m s^3) per m of summed error], see the module docstring."""
        return self._integral_gain

    @property
    def state_gain(self) -> np.ndarray:
        """``G_x`` (3,), acting on ``[c, c', c'']``, read-only."""
        return self._state_gain

    @property
    def preview_gains(self) -> np.ndarray:
        """``G_p(1..N_L)`` (N_L,), read-only."""
        return self._preview_gains

    def kernel_arguments(self):
        """``(preview steps, preview gains (steps,), recursion parameters)`` for a C kernel that
        runs ``_preview.c``'s tracking (:mod:`gaitregen.pattern_kernel`), or None where track
        would not run it (``GAITREGEN_BACKEND=python``, no C compiler)."""
        if not backend.compiled("preview") or _load_kernel() is None:
            return None
        return self._preview_steps, self._preview_gains, self._recursion_parameters

    def cart_table_matrices(self):
        """Discrete cart-table model ``(A (3,3), B (3,1), C (1,3))`` at ``dt``."""
        dt = self._dt
        a = np.array([[1.0, dt, dt * dt / 2.0], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
        b = np.array([[dt**3 / 6.0], [dt * dt / 2.0], [dt]])
        c = np.array([[1.0, 0.0, -self._zmp_lever]])
        return a, b, c

    def track(self, zmp_reference, initial_position=0.0, initial_velocity=0.0,
              initial_acceleration=0.0, recursion: bool | None = None) -> CartTableTrajectory:
        """Run the controller over a whole ZMP reference.

        Args:
            zmp_reference: ZMP reference [m] at spacing ``dt``, shape (N,) for one axis or (N, d)
                for d independent axes. It is padded at the end with its last value for the
                preview window.
            initial_position: COM position at sample 0 [m], scalar or (d,).
            initial_velocity: COM velocity at sample 0 [m/s], scalar or (d,).
            initial_acceleration: COM acceleration at sample 0 [m/s^2], scalar or (d,).
            recursion: True: the per-sample recursion in plain floats (the reference); False:
                the same recursion compiled (the same floats), or without a C compiler in the
                eigenbasis (module docstring); both much faster. None (default): as
                :mod:`gaitregen.backend` says (``GAITREGEN_BACKEND``). ``backend`` records what
                ran: "compiled", "python" (the recursion) or "modal".

        Returns:
            The COM trajectory and its cart-table ZMP, sample k at time ``k * dt`` from the
            start (sample 0 is the initial state). The integral of the ZMP error starts at 0.

        The controller knows no support polygon: an initial state far from what the reference
        implies (e.g. a COM diverging from the reference ZMP) is pulled back by a ZMP transient
        that can reach far outside the feet (with the default weights, 0.03 m and 0.2 m/s of
        mismatch give about 1 m of ZMP for 30 ms). Start it from a state consistent with the
        reference, as the regenerator's LIP step planning provides.
        """
        reference = np.asarray(zmp_reference, dtype=float)
        if reference.ndim not in (1, 2) or reference.shape[0] == 0:
            raise GaitregenError(
                f"zmp_reference must have shape (N,) or (N, d) with N > 0, got {reference.shape}")
        if not np.all(np.isfinite(reference)):
            raise GaitregenError("zmp_reference contains non-finite values")
        columns = reference.reshape(reference.shape[0], -1)
        count, axes = columns.shape
        initial = np.empty((axes, 3))   # [position, velocity, acceleration] per axis
        for i, value in enumerate((initial_position, initial_velocity, initial_acceleration)):
            initial[:, i] = value

        states = np.empty((axes, 3, count))
        if recursion is None:
            recursion = not backend.compiled("preview")
        kernel = None if recursion else _load_kernel()
        self.backend = "compiled" if kernel is not None else "python" if recursion else "modal"
        if kernel is not None:
            columns = np.ascontiguousarray(columns)
            if kernel.gr_preview_track(count, axes, columns.ctypes.data, self._preview_steps,
                                       self._preview_gains.ctypes.data,
                                       self._recursion_parameters.ctypes.data,
                                       initial.ctypes.data, states.ctypes.data) != 0:
                raise MemoryError("preview control: no memory for the feedforward")
        for axis in range(axes if kernel is None else 0):
            if recursion:
                column = columns[:, axis].tolist()
                states[axis] = self._run_axis(column, self._feedforward(column), initial[axis])
            else:
                padded = np.concatenate([columns[:, axis],
                                         np.full(self._preview_steps, columns[-1, axis])])
                feedforward = (sliding_window_view(padded[1:], self._preview_steps)
                               @ self._preview_gains)
                states[axis] = self._run_axis_modal(columns[:, axis], feedforward,
                                                    initial[axis])
        position, velocity, acceleration = (states[:, i, :].T.reshape(reference.shape)
                                            for i in range(3))
        return CartTableTrajectory(position=position, velocity=velocity,
                                   acceleration=acceleration,
                                   zmp=position - self._zmp_lever * acceleration)

    def _run_axis_modal(self, reference: np.ndarray, feedforward: np.ndarray,
                        initial: np.ndarray) -> np.ndarray:
        """The closed loop of one axis in the eigenbasis of F: rows c, c', c'' (3, N)."""
        drive = self._modal_drive @ np.stack([reference, feedforward])        # (4, N)
        start = self._to_modes @ np.concatenate([[0.0], initial])
        from scipy.signal import lfilter   # here: ~0.7 s to import, for the fallback only

        modes = np.empty(drive.shape, dtype=complex)
        for m, mode in enumerate(self._modes):
            # y(k) = mode y(k-1) + drive(k-1), y(0) = start
            modes[m] = lfilter([0.0, 1.0], [1.0, -mode], drive[m], zi=[start[m]])[0]
        states = (self._eigenvectors[1:] @ modes).real
        states[:, 0] = initial   # sample 0 is the initial state itself, not its round trip
        return states

    def _feedforward(self, reference: list) -> list:
        """``sum_j G_p(j) p_ref(k + j)`` for every k in plain floats (the reference): the reference
        continued by its last value, each sum from 0 in the order of j (as ``_preview.c``)."""
        steps = self._preview_steps
        padded = reference + [reference[-1]] * steps
        gains = self._preview_gains.tolist()
        out = []
        for k in range(len(reference)):
            total = 0.0
            for gain, value in zip(gains, padded[k + 1:k + 1 + steps]):
                total += gain * value
            out.append(total)
        return out

    def _run_axis(self, reference: list, feedforward: list, initial: np.ndarray) -> np.ndarray:
        """Closed-loop recursion of one axis in plain floats (fast for ~1e3..1e4 samples)."""
        dt = self._dt
        half_dt2, sixth_dt3 = dt * dt / 2.0, dt**3 / 6.0
        lever = self._zmp_lever
        g_i = self._integral_gain
        g_c, g_v, g_a = (float(value) for value in self._state_gain)
        c, v, a = (float(value) for value in initial)
        error_sum = 0.0
        out_c, out_v, out_a = [], [], []
        for reference_k, feedforward_k in zip(reference, feedforward):
            out_c.append(c)
            out_v.append(v)
            out_a.append(a)
            error_sum += c - lever * a - reference_k
            jerk = -g_i * error_sum - g_c * c - g_v * v - g_a * a - feedforward_k
            c, v, a = (c + dt * v + half_dt2 * a + sixth_dt3 * jerk,
                       v + dt * a + half_dt2 * jerk,
                       a + dt * jerk)
        return np.array([out_c, out_v, out_a])


@functools.lru_cache(maxsize=16)
def _design(dt: float, com_height: float, preview_steps: int, q_error: float,
            r_jerk: float) -> dict:
    """:class:`PreviewController`'s gains and closed-loop matrices (its attributes by name,
    every array read-only) for sampling period ``dt`` [s], cart height ``com_height`` [m],
    ``preview_steps`` samples, weights ``q_error`` [1/m^2] and ``r_jerk`` [s^6/m^2]."""
    lever = com_height / GRAVITY  # [s^2] c - lever * c'' is the ZMP
    a = np.array([[1.0, dt, dt * dt / 2.0], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    b = np.array([[dt**3 / 6.0], [dt * dt / 2.0], [dt]])
    c = np.array([[1.0, 0.0, -lever]])

    a_aug = np.zeros((4, 4))
    a_aug[0, 0] = 1.0
    a_aug[0, 1:] = c @ a
    a_aug[1:, 1:] = a
    b_aug = np.concatenate([c @ b, b])  # (4, 1)
    q_aug = np.zeros((4, 4))
    q_aug[0, 0] = q_error
    r = np.array([[r_jerk]])
    p = _solve_discrete_are(a_aug, b_aug, q_aug, r)
    s_inv = 1.0 / (r_jerk + (b_aug.T @ p @ b_aug).item())
    gain = s_inv * (b_aug.T @ p @ a_aug).ravel()  # [G_I, G_x]
    a_closed_t = (a_aug - b_aug @ gain[None, :]).T
    preview_gains = np.empty(preview_steps)
    column = p[:, 0].copy()  # (A_c')^(j-1) P I~
    for j in range(preview_steps):
        preview_gains[j] = -s_inv * float(b_aug[:, 0] @ column)
        column = a_closed_t @ column
    integral_gain, state_gain = float(gain[0]), gain[1:].copy()
    # _preview.c's parameters, the numbers _run_axis computes (so the same floats)
    recursion_parameters = np.array(
        [dt, dt * dt / 2.0, dt**3 / 6.0, lever, integral_gain,
         *(float(value) for value in state_gain)])
    # closed loop z(k+1) = F z(k) + G [p_ref(k), feedforward(k)] (module docstring)
    jerk_of_state = np.array([-gain[0], -gain[0] - gain[1], -gain[2],
                              gain[0] * lever - gain[3]])
    jerk_of_input = np.array([gain[0], -1.0])
    closed = np.zeros((4, 4))
    closed[0] = [1.0, 1.0, 0.0, -lever]
    closed[1:, 1:] = a
    closed[1:] += b @ jerk_of_state[None, :]
    drive = np.zeros((4, 2))
    drive[0] = [-1.0, 0.0]
    drive[1:] += b @ jerk_of_input[None, :]
    modes, eigenvectors = np.linalg.eig(closed)
    to_modes = np.linalg.inv(eigenvectors)
    design = {"_integral_gain": integral_gain, "_state_gain": state_gain,
              "_preview_gains": preview_gains, "_recursion_parameters": recursion_parameters,
              "_modes": modes, "_eigenvectors": eigenvectors, "_to_modes": to_modes,
              "_modal_drive": to_modes @ drive}
    for value in design.values():
        if isinstance(value, np.ndarray):
            value.setflags(write=False)
    return design
