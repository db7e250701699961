"""Batched box-constrained least squares of a few variables: ``min ||M z + c||^2`` over
``lo <= z <= hi`` for N independent rows, by enumerating the faces of the box (each variable
free, at its lower or at its upper bound; the lowest face minimiser inside the box is the
minimum of the convex problem). The always-feasible regeneration's inner problem
(gaitregen/methods/kryczka2015_sole.py) solves one per candidate timing; :func:`sole_rows`
builds that problem's rows in the same C (its numpy arithmetic operation for operation), and
:func:`sole_evaluate` does all of one grid of timings in one call: rows, boxes, both box
problems and the costs (the method's ``_evaluate_numpy``, operation for operation).

:func:`box_least_squares` runs the C of ``_boxlsq.c`` (built at install time, else at first
use; ~1 us a row for n = 3, m = 5), else :func:`box_least_squares_numpy`, the reference it
mirrors step for step (``GAITREGEN_BACKEND=python`` selects it). tests/test_boxlsq.py checks
the two agree and both against a brute-force minimum.
"""

from __future__ import annotations

import ctypes
import itertools
import logging
import subprocess
from pathlib import Path

import numpy as np

from gaitregen import backend, cbuild

log = logging.getLogger("gaitregen")

SOURCE = Path(__file__).with_name("_boxlsq.c")
MAX_VARIABLES = 4    # GR_BOX_MAX_N in _boxlsq.c
MAX_RESIDUALS = 16   # GR_BOX_MAX_M in _boxlsq.c

_kernel = None   # the loaded _boxlsq.c, False when it cannot be built


def _load_kernel():
    global _kernel
    if _kernel is None:
        p, i = ctypes.c_void_p, ctypes.c_int
        try:
            _kernel = cbuild.load_library("gaitregen_boxlsq", SOURCE, "-O2",
                                          {"gr_box_lsq": (i, [i, i, i, p, p, p, p, p, p]),
                                           "gr_sole_rows": (i, [i, p, p, p, p, i, p, p, p]),
                                           "gr_sole_evaluate": (i, [i, p, p, p, p, p, p, i, i,
                                                                    p, p, p])})
        except (OSError, subprocess.SubprocessError) as error:
            log.warning("compiled box least squares unavailable (%s); using numpy", error)
            _kernel = False
    return _kernel or None


def least_squares(M: np.ndarray, r: np.ndarray) -> np.ndarray:
    """``argmin_z ||M z + r||`` for a batch of full-rank M (N, m, n), n <= 3, r (N, m): modified
    Gram-Schmidt QR with r swept along (Bjorck's form) and back substitution, vectorised
    (batched LAPACK calls cost ~100x more here and spawn BLAS threads; the normal equations
    square a condition number of up to ~1e9)."""
    n = M.shape[2]
    Q = np.array(M, dtype=float)
    R = np.zeros((M.shape[0], n, n))
    for j in range(n):
        for i in range(j):
            R[:, i, j] = np.einsum("nm,nm->n", Q[:, :, i], Q[:, :, j])
            Q[:, :, j] -= R[:, i, j, None] * Q[:, :, i]
        R[:, j, j] = np.sqrt(np.einsum("nm,nm->n", Q[:, :, j], Q[:, :, j]))
        Q[:, :, j] /= R[:, j, j, None]
    # Q^T r by the same sweep (Bjorck's modified Gram-Schmidt for least squares): projecting r on
    # the final Q at once loses accuracy with the condition number squared (the lateral rows of
    # kryczka2015_sole reach ~1e9: their costs were up to 1000x the minimum's)
    r = np.array(r, dtype=float)
    b = np.zeros((M.shape[0], n))
    for j in range(n):
        b[:, j] = -np.einsum("nm,nm->n", Q[:, :, j], r)
        r += b[:, j, None] * Q[:, :, j]
    z = np.zeros((M.shape[0], n))
    for j in reversed(range(n)):
        z[:, j] = (b[:, j] - np.einsum("ni,ni->n", R[:, j, j + 1:], z[:, j + 1:])) / R[:, j, j]
    return z


def box_least_squares_numpy(M, c, lo, hi, shortcuts: bool = True):
    """min ||M z + c||^2 over lo <= z <= hi, batched: M (N, m, n), c (N, m), lo, hi (N, n).

    Every face (each variable free, at its lower or at its upper bound) is solved; the lowest
    feasible one is the minimum (the first of them on a tie). Two shortcuts
    (``shortcuts=False`` leaves them out, for tests): a variable with equal bounds is held at
    them, its free and upper faces, which leave the box or repeat the lower one, not counted;
    and where the first face counted (every other variable free) has its minimiser in the box,
    no other face is, that minimiser being the convex problem's (the right-hand side swept
    with the columns keeps it accurate, :func:`least_squares`). Returns z (N, n) and the cost
    (N,). Mirrored in _boxlsq.c."""
    N, _, n = M.shape
    best = np.full(N, np.inf)
    best_z = np.zeros((N, n))
    pinned = (lo == hi) & shortcuts   # (N, n): held at its bounds, only the lower face counts
    done = np.zeros(N, dtype=bool)      # the first face tried was in the box: no more faces
    started = np.zeros(N, dtype=bool)   # a face was tried
    for face in itertools.product((0, 1, 2), repeat=n):
        tried = ~np.any(pinned & (np.array(face) != 1), axis=1)
        z = np.where(np.array(face) == 1, lo, np.where(np.array(face) == 2, hi, 0.0))
        free = [i for i in range(n) if face[i] == 0]
        if free:
            fixed = [i for i in range(n) if face[i] != 0]
            r = c + (np.einsum("nmk,nk->nm", M[:, :, fixed], z[:, fixed]) if fixed else 0.0)
            z[:, free] = least_squares(M[:, :, free], r)
            inside = np.all((z >= lo - 1e-12) & (z <= hi + 1e-12), axis=1)
        else:
            inside = np.ones(N, dtype=bool)
        residual = np.einsum("nmk,nk->nm", M, z) + c
        cost = np.where(inside, np.sum(residual**2, axis=1), np.inf)
        better = (cost < best) & tried & ~done
        best = np.where(better, cost, best)
        best_z = np.where(better[:, None], z, best_z)
        if shortcuts:   # the first face tried (every unpinned variable free) in the box is the
            done |= inside & tried & ~started   # minimum, the cost being convex
            started |= tried
    return best_z, best


def box_least_squares(M, c, lo, hi):
    """:func:`box_least_squares_numpy`'s result, from the C kernel where it is built (module
    docstring)."""
    N, m, n = np.shape(M)
    kernel = _load_kernel() if backend.compiled("boxlsq") else None
    if kernel is None or n > MAX_VARIABLES or m > MAX_RESIDUALS:
        return box_least_squares_numpy(M, c, lo, hi)
    M, c, lo, hi = (a if type(a) is np.ndarray and a.dtype == np.float64
                    and a.flags.c_contiguous else np.ascontiguousarray(a, dtype=float)
                    for a in (M, c, lo, hi))
    if c.shape != (N, m) or lo.shape != (N, n) or hi.shape != (N, n):
        raise ValueError(f"box_least_squares: c {c.shape}, lo {lo.shape}, hi {hi.shape} for "
                         f"M {M.shape}")
    z = np.empty((N, n))
    cost = np.empty(N)
    status = kernel.gr_box_lsq(N, m, n, M.ctypes.data, c.ctypes.data, lo.ctypes.data,
                               hi.ctypes.data, z.ctypes.data, cost.ctypes.data)
    if status != 0:   # sizes checked above: not reached
        raise ValueError(f"gr_box_lsq: sizes N={N}, m={m}, n={n} refused")
    return z, cost


SOLE_PARAMETERS = ("S", "y0", "yd0", "root", "root_k", "dy3", "yd3_ref", "w0", "y1_ref", "w1",
                   "y2_ref", "cop", "x0", "xd0", "w2", "step_length_ref", "w5", "xd2_ref")
"""gr_sole_rows' scalars, in its order (_boxlsq.c SOLE_*)."""


def sole_rows(A, B, C, parameters: dict, sagittal: bool):
    """kryczka2015_sole's residual rows from the C of ``_boxlsq.c`` (``gr_sole_rows``, the
    method's numpy arithmetic operation for operation), or None without the kernel: (rows
    (N, 5, 4), y3w - y1w (N, 4), sagittal rows (N, 3, 3) or None). ``A``, ``B``, ``C`` (N, 3):
    cosh, k sinh and sinh / k of the times; ``parameters``: :data:`SOLE_PARAMETERS` by name."""
    kernel = _load_kernel() if backend.compiled("boxlsq") else None
    if kernel is None:
        return None
    A, B, C = (np.ascontiguousarray(a, dtype=float) for a in (A, B, C))
    N = A.shape[0]
    scalars = np.array([float(parameters[name]) for name in SOLE_PARAMETERS])
    rows, diff = np.empty((N, 5, 4)), np.empty((N, 4))
    srows = np.empty((N, 3, 3)) if sagittal else np.empty((1, 3, 3))
    if kernel.gr_sole_rows(N, A.ctypes.data, B.ctypes.data, C.ctypes.data, scalars.ctypes.data,
                           int(sagittal), rows.ctypes.data, diff.ctypes.data,
                           srows.ctypes.data) != 0:
        raise ValueError(f"gr_sole_rows: N={N} refused")
    return rows, diff, (srows if sagittal else None)


SOLE_EVALUATE_PARAMETERS = (
    "p_lo", "p_hi", "f1_lo", "f1_hi", "d2_lo", "d2_hi", "planned", "inside", "accel", "peak",
    "time", "half_ds", "earliest", "lift", "min_swing", "land_need", "h_x", "length_lo",
    "length_hi", "w3", "w4", "t_ref")
"""gr_sole_evaluate's scalars besides :data:`SOLE_PARAMETERS`, in its order (_boxlsq.c EVAL_*)."""


def sole_scalars(parameters: dict, bounds: dict) -> tuple[np.ndarray, np.ndarray]:
    """:func:`sole_evaluate`'s scalars packed in gr_sole_evaluate's order: ``parameters`` by
    :data:`SOLE_PARAMETERS`, ``bounds`` by :data:`SOLE_EVALUATE_PARAMETERS`, every one of them
    (those of the landing limit and the sagittal problem too, whatever they are when unused).
    Raises ValueError naming a missing one."""
    missing = [name for name in SOLE_PARAMETERS if name not in parameters] + [
        name for name in SOLE_EVALUATE_PARAMETERS if name not in bounds]
    if missing:
        raise ValueError(f"sole_scalars: missing {', '.join(missing)}")
    return (np.array([float(parameters[name]) for name in SOLE_PARAMETERS]),
            np.array([float(bounds[name]) for name in SOLE_EVALUATE_PARAMETERS]))


def sole_evaluate(times, A, B, C, scalars: tuple[np.ndarray, np.ndarray], sagittal: bool,
                  limit: bool):
    """kryczka2015_sole's ``_evaluate`` of N rows of ``times`` (N, 3) in one call of the C of
    ``_boxlsq.c`` (``gr_sole_evaluate``: the method's numpy arithmetic operation for operation,
    the rows, boxes and box problems of :func:`sole_rows` and :func:`box_least_squares`), or
    None without the kernel: (cost (N,), extra (6, N): p_y, f1, f2, p_x, x_SL and the limit
    cycle's miss, lands (N,) bool or None without ``limit``). ``A``, ``B``, ``C`` (N, 3): cosh,
    k sinh and sinh / k of the times; ``scalars``: :func:`sole_scalars`'."""
    kernel = _load_kernel() if backend.compiled("boxlsq") else None
    if kernel is None:
        return None
    times, A, B, C = (a if type(a) is np.ndarray and a.dtype == np.float64
                      and a.flags.c_contiguous else np.ascontiguousarray(a, dtype=float)
                      for a in (times, A, B, C))
    N = times.shape[0]
    if times.shape != (N, 3) or A.shape != (N, 3) or B.shape != (N, 3) or C.shape != (N, 3):
        raise ValueError(f"sole_evaluate: times {times.shape}, A {A.shape}, B {B.shape}, "
                         f"C {C.shape}")
    parameters, box = scalars
    if parameters.shape != (len(SOLE_PARAMETERS),) or box.shape != (
            len(SOLE_EVALUATE_PARAMETERS),) or parameters.dtype != np.float64 \
            or box.dtype != np.float64:
        raise ValueError("sole_evaluate: scalars not made by sole_scalars")
    cost, extra = np.empty(N), np.empty((6, N))
    lands = np.empty(N, dtype=np.uint8)
    if kernel.gr_sole_evaluate(N, times.ctypes.data, A.ctypes.data, B.ctypes.data,
                               C.ctypes.data, parameters.ctypes.data, box.ctypes.data,
                               int(sagittal), int(limit), cost.ctypes.data, extra.ctypes.data,
                               lands.ctypes.data) != 0:
        raise ValueError(f"gr_sole_evaluate: N={N} refused")
    return cost, extra, (lands.view(bool) if limit else None)
