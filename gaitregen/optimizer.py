"""Regeneration optimizer: step timing and placement, Kryczka et al., IROS 2015, eqs. (1)-(14).

The problem
-----------
LIP with ``k = sqrt(com_height / g)`` (:mod:`gaitregen.lip`); for step ``i`` of duration ``T_i``
``A_i = cosh(T_i/k)``, ``B_i = k sinh(T_i/k)``, ``C_i = sinh(T_i/k)/k``. Step 0 is the present step
(``T0`` is its *remaining* time), steps 1 and 2 follow; foot exchanges are instantaneous. The
decision vector is eq. (3), ``v = [T0, T1, T2, x_SL]`` [s, s, s, m], inside the box of eq. (4).

*Lateral* (coronal plane, world-aligned axes, positions relative to the support ankle unless
``_w``):

- eqs. (8), (9): the world COM and the velocity at the first exchange,
  ``1y_w = stance_y + y0 A0 + yd0 B0``, ``1yd = y0 C0 + yd0 A0``;
- eq. (7): ``1y``, ``2y`` (COM relative to the new support foot right after exchanges 1 and 2) solve

      [[C1 B2 + A1 - 1, A2 - 1], [C1 A2, C2]] [1y, 2y]^T = [dy3 - 1yd (B1 + A1 B2), 3yd - 1yd A1 A2]^T

  where ``dy3 = 3y_w - 1y_w`` is the desired lateral COM displacement over the two steps (the
  paper's experiments: 0) and ``3yd`` the desired velocity at the start of step 3. Row 1 is the
  world position after two steps, row 2 the velocity. Cramer's rule, with ``a = T1/k``,
  ``b = T2/k``, ``q = k * velocity`` and the half-angle identities, gives the closed form used here
  (exactly Cramer's rule; at T1 = T2 = 1 s the literal determinant subtracts two terms of ~3e5
  to get ~2e4, and the numerators cancel likewise, losing digits the optimizer needs):

      det  = [sinh a (cosh b - 1) + (cosh a - 1) sinh b] / k
           = 4 sinh(a/2) sinh(b/2) sinh((a+b)/2) / k                      (> 0 for a, b > 0)
      1y = [cosh(b/2) dy3 - sinh(b/2) q3 - sinh(a + b/2) q1] / [2 sinh(a/2) sinh((a+b)/2)]
      2y = [q3 (cosh(a/2) sinh b + sinh(a/2)) - dy3 cosh(a/2) cosh b + q1 sinh(a/2) cosh b]
           / [2 sinh(b/2) sinh((a+b)/2)]

- footsteps: ``foot1_y = 1y_w - 1y``; ``foot2_y = foot1_y + 1y A1 + 1yd B1 - 2y``.

*Sagittal*, eqs. (10)-(13): ``0x(T0) = x0 A0 + xd0 B0``, ``1xd = x0 C0 + xd0 A0``,
``1x = 0x(T0) - x_SL``, ``2xd = 1x C1 + 1xd A1``.

*Cost*, eqs. (5), (6), (14): ``w . [(1y - 1y_ref)^2, (2y - 2y_ref)^2, (x_SL - x_SL_ref)^2,
(T1 - T_ref)^2, (T2 - T_ref)^2, (2xd - 2xd_ref)^2]``.

*Extension* (ours: feet must never cross or collide), with ``s = stance_side`` (+1: the
present stance foot is the left one, so foot 1 lands to its right):

    min_width <= s (stance_y - foot1_y) <= max_width,   min_width <= s (foot2_y - foot1_y) <= max_width

With ``min_width = -inf`` and ``max_width = +inf`` (:meth:`OptimizerSettings.paper`) the problem is
exactly the paper's. The extension can make the problem infeasible: after a push toward the stance
foot early in a step, no timing in the bounds of eq. (4) brings the COM back to the limit cycle in
two steps without foot 1 landing on or across the stance foot. The solvers then report failure.

Solvers
-------
Both are built once, in :class:`StepOptimizer`'s constructor, from the one CasADi SX expression of
the cost and constraints:

- ``"ipopt"``, the reference (the paper's solver): IPOPT on the full problem in ``v``.
- ``"fast"``: CasADi ``sqpmethod`` + ``qrqp`` on the same problem with ``x_SL`` eliminated. The
  cost is a convex quadratic in ``x_SL`` (``2xd`` is affine in it) and ``x_SL`` appears in no
  constraint, so for given times the optimal ``x_SL`` is the clipped 1-D minimiser, in closed form;
  substituting it into the same expression leaves a problem in ``[T0, T1, T2]`` with the same
  optimum and without the narrow valley that ``x_SL`` and the exponential ``2xd`` make (measured:
  median 17 SQP iterations and 7 % failures on the full problem from the default guess; median 5,
  no failures on the reduced one from the start below). The
  start is the best (cost + 1e6 * squared constraint violation) of the warm start and a grid over
  ``T0`` x ``T1`` (``T2 = T_ref``), evaluated inside the same function. The whole thing (start,
  SQP, KKT check) is generated as C and compiled once when a C compiler is present (cached under
  ``$GAITREGEN_CACHE_DIR`` or ``~/.cache/gaitregen``), else run by CasADi's virtual machine. The
  generated SQP cannot report its status, so success is decided by a first-order (KKT) check of
  the returned point and multipliers, the same for both back-ends: see ``_KKT_TOLERANCE``. A
  failed fast solve is restarted once from its end point clipped to the bounds (no grid);
  ``solve_time_s`` covers both calls.

``solve`` never raises for solver failures or non-finite input; it returns ``success=False`` with a
status. A solution whose numbers are not finite is a failure (``status="non-finite"``).
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from gaitregen import backend, cbuild
from gaitregen.errors import GaitregenError
from gaitregen.problem import (
    N_PARAMETERS,
    REPORT_FIELDS,
    STATE_FIELDS,
    build_expressions,
    kkt_function,
    start_function,
)
from gaitregen.scenario import RegenerationConfig

logger = logging.getLogger("gaitregen")

SOLVERS = ("fast", "ipopt")

_KKT_TOLERANCE = 1e-6
"""Fast-path acceptance: stationarity and complementarity residuals <= this times
``1 + |grad f|_inf`` (the gradient scale reaches ~1e4 here), primal violation <= ``_FEASIBILITY``."""
_FEASIBILITY = 1e-8  # [s] / [m] allowed violation of bounds and width constraints (both solvers)


_IPOPT_OPTIONS = {
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "print_time": False,
    "error_on_fail": False,
    "show_eval_warnings": False,  # library code does not print; failures surface in the status
    "ipopt.tol": 1e-9,  # measured: 1e-10 and tighter end in "acceptable" / stalls on some states
    "ipopt.mu_strategy": "adaptive",  # measured: fewer iterations, agrees with the SQP to 1e-9
    "ipopt.bound_relax_factor": 0.0,  # solve on the bounds of eq. (4) exactly, not relaxed by 1e-8
    "ipopt.constr_viol_tol": _FEASIBILITY,
    "ipopt.acceptable_tol": 1e-7,
    "ipopt.acceptable_constr_viol_tol": _FEASIBILITY,
}
_SQP_OPTIONS = {
    "qpsol": "qrqp",
    "qpsol_options": {
        "print_iter": False, "print_header": False, "error_on_fail": False,
        "max_iter": 50,  # default 1000; a cycling (degenerate) QP then costs ~0.05 ms, not ~1
    },
    "print_header": False,
    "print_iteration": False,
    "print_status": False,
    "print_time": False,
    "error_on_fail": False,
    "show_eval_warnings": False,
    # measured on 600 sampled states: without convexification the indefinite Hessian breaks qrqp
    # (iterates leave the bounds); "regularize" converges linearly; eigen-reflect/-clip are best;
    # a margin of 0.1 (default 1e-7) avoids near-singular QPs that make qrqp cycle
    "convexify_strategy": "eigen-reflect",
    "convexify_margin": 0.1,
    # bounds the worst-case time (~4 us per iteration in generated C); measured on 2000 states:
    # median 5, 99th percentile 15 iterations on the paper's problem; the cap is hit on infeasible
    # ones (30 instead of 50 took the constrained problem's p99 from 0.71 to 0.43 ms, same results)
    "max_iter": 30,
    "max_iter_ls": 10,  # default 3 accepts failed line searches and can cycle
    "min_step_size": 1e-16,
    "tol_pr": 1e-10,
    "tol_du": 1e-9,
}


@dataclass(frozen=True)
class RegenerationState:
    """The state a regeneration starts from and the references it aims at (world-aligned axes).

    Attributes:
        com_height: COM height above the ground, the LIP length [m], > 0.
        y0: lateral COM position relative to the present stance ankle [m].
        yd0: lateral COM velocity [m/s].
        x0: sagittal COM position relative to the present stance ankle [m].
        xd0: sagittal COM velocity [m/s].
        stance_y: world lateral position of the present stance ankle [m].
        stance_side: +1 if the present stance foot is the left one, -1 if the right one.
        y1_ref: reference ``1y(0)``: COM relative to foot 1 right after the first exchange [m].
        y2_ref: reference ``2y(0)``: COM relative to foot 2 right after the second exchange [m].
        step_length_ref: reference present step length ``x_SL`` (stance ankle to foot 1) [m].
        xd2_ref: reference sagittal COM velocity at the start of step 2 [m/s].
        yd3_ref: desired lateral COM velocity at the start of step 3, ``3yd(0)`` [m/s].
        dy3: desired lateral COM displacement over steps 1 and 2, ``3y_w(0) - 1y_w(0)`` [m]
            (the paper's experiments: 0).
        planned_remaining_time: remaining time of the present step in the running pattern [s];
            only used for the default initial guess (``None``: ``T_ref / 2``).
        inner_width_offset, next_width_offset: added to the two width-constraint values [m]
            (0: the footsteps are eq. (7)'s). The regenerator places the footsteps at eq. (7)'s
            plus a correction for its pattern's LIP-model error; these offsets make the width
            limits apply to the footsteps it really plans.
        t0_lower_bound: lower bound of ``T0`` for this solve [s], used only when > 0 and below
            eq. (4)'s ``T0`` bound (0: eq. (4)'s). The regenerator sets the remaining time of the
            running plan when that is below eq. (4)'s bound, late in a step: eq. (4) bounds
            ``T0`` from below only, so the step may still be kept or lengthened.

    Non-finite numbers are accepted here and make :meth:`StepOptimizer.solve` return a failure.
    """

    com_height: float
    y0: float
    yd0: float
    x0: float
    xd0: float
    stance_y: float
    stance_side: int
    y1_ref: float
    y2_ref: float
    step_length_ref: float
    xd2_ref: float
    yd3_ref: float
    dy3: float = 0.0
    planned_remaining_time: float | None = None
    inner_width_offset: float = 0.0
    next_width_offset: float = 0.0
    t0_lower_bound: float = 0.0

    def __post_init__(self):
        if self.stance_side not in (1, -1):
            raise GaitregenError(
                f"RegenerationState.stance_side must be +1 (left) or -1 (right), "
                f"got {self.stance_side!r}"
            )

    def parameters(self) -> tuple[float, ...]:
        """The state as the optimizer's parameter vector (order of ``STATE_FIELDS``)."""
        return tuple(float(getattr(self, name)) for name in STATE_FIELDS)


@dataclass(frozen=True)
class OptimizerSettings:
    """Bounds, weights and limits of the problem (paper eqs. 4, 6, 14; width limits are ours).

    Attributes:
        lower_bounds: ``v^L`` of ``v = [T0, T1, T2, x_SL]`` [s, s, s, m] (paper eq. 4).
        upper_bounds: ``v^U`` [s, s, s, m] (paper eq. 4).
        weights: ``w`` of eq. (6)'s six terms [-] (paper eq. 14).
        t_ref: reference step time ``T_ref`` [s] (paper Sec. II-B).
        min_width: least lateral distance between consecutive footsteps [m]; ``-inf``: no limit.
        max_width: largest lateral distance between consecutive footsteps [m]; ``+inf``: no
            limit.

    No defaults here: :meth:`from_config` takes them from the scenario's ``[regeneration]``
    table, whose schema (:class:`gaitregen.scenario.RegenerationConfig`) holds the defaults and
    their sources (``min_width``, ``max_width`` are its ``min_step_width``, ``max_step_width``).
    """

    lower_bounds: tuple[float, float, float, float]
    upper_bounds: tuple[float, float, float, float]
    weights: tuple[float, float, float, float, float, float]
    t_ref: float
    min_width: float
    max_width: float

    def __post_init__(self):
        for name, length in (("lower_bounds", 4), ("upper_bounds", 4), ("weights", 6)):
            values = tuple(float(x) for x in getattr(self, name))
            if len(values) != length:
                raise GaitregenError(
                    f"OptimizerSettings.{name} must have {length} elements, got {len(values)}"
                )
            if not all(math.isfinite(x) for x in values):
                raise GaitregenError(f"OptimizerSettings.{name} must be finite, got {values!r}")
            object.__setattr__(self, name, values)
        for i, (lower, upper) in enumerate(zip(self.lower_bounds, self.upper_bounds)):
            if lower > upper:
                raise GaitregenError(
                    f"OptimizerSettings.upper_bounds[{i}] must be >= lower_bounds[{i}] "
                    f"({lower!r}), got {upper!r}"
                )
        if not min(self.lower_bounds[:3]) > 0.0:
            raise GaitregenError(
                f"OptimizerSettings.lower_bounds of T0, T1, T2 must be > 0 s, "
                f"got {self.lower_bounds[:3]!r}"
            )
        if min(self.weights) < 0.0 or not any(self.weights):
            raise GaitregenError(
                f"OptimizerSettings.weights must be >= 0, at least one > 0, got {self.weights!r}"
            )
        if not (math.isfinite(self.t_ref) and self.t_ref > 0.0):
            raise GaitregenError(f"OptimizerSettings.t_ref must be > 0 s, got {self.t_ref!r}")
        if math.isnan(self.min_width) or math.isnan(self.max_width) or (
            self.min_width > self.max_width
        ):
            raise GaitregenError(
                f"OptimizerSettings.min_width ({self.min_width!r} m) must be <= max_width "
                f"({self.max_width!r} m)"
            )

    @classmethod
    def from_config(cls, cfg: RegenerationConfig, *, width_limits: bool = True
                    ) -> OptimizerSettings:
        """Settings from a :class:`gaitregen.scenario.RegenerationConfig`; ``width_limits``
        False drops its ``min_step_width`` / ``max_step_width`` (the paper's problem)."""
        return cls(lower_bounds=cfg.lower_bounds, upper_bounds=cfg.upper_bounds,
                   weights=cfg.weights, t_ref=cfg.t_ref,
                   min_width=cfg.min_step_width if width_limits else -math.inf,
                   max_width=cfg.max_step_width if width_limits else math.inf)

    @classmethod
    def paper(cls, cfg: RegenerationConfig | None = None) -> OptimizerSettings:
        """Exactly the paper's problem (eqs. 1-14): no footstep-width constraints; bounds,
        weights and ``T_ref`` from ``cfg`` (default: the schema's defaults)."""
        return cls.from_config(RegenerationConfig() if cfg is None else cfg, width_limits=False)


@dataclass(frozen=True)
class Solution:
    """Result of one :meth:`StepOptimizer.solve`.

    Attributes:
        T: ``(T0, T1, T2)``: remaining time of the present step and the next two step times [s].
        step_length: present step length ``x_SL`` [m].
        y1, y2: ``1y(0)``, ``2y(0)`` of eq. (7) [m].
        foot1_y, foot2_y: world lateral positions of the next two footsteps [m].
        xd2: sagittal COM velocity at the start of step 2, eq. (13) [m/s].
        cost: ``f_opt(v)``, eq. (5) [-].
        status: ``"ok"``, or why the solve failed (the solver's text, ``"non-finite"``, ...).
        success: whether the solution may be used.
        iterations: solver iterations (``None`` where the solver cannot report them).
        solve_time_s: wall time of the solver call [s].
        solver: ``"ipopt"`` or the fast solver's name.
    """

    T: tuple[float, float, float]
    step_length: float
    y1: float
    y2: float
    foot1_y: float
    foot2_y: float
    xd2: float
    cost: float
    status: str
    success: bool
    iterations: int | None
    solve_time_s: float
    solver: str

    @property
    def v(self) -> tuple[float, float, float, float]:
        """The decision vector ``[T0, T1, T2, x_SL]`` [s, s, s, m]."""
        return (*self.T, self.step_length)


class _VirtualMachineFunction:
    """A one-input, one-output CasADi Function called with numpy (CasADi's VM)."""

    backend = "CasADi VM"

    def __init__(self, function: ca.Function):
        self._function = function

    def __call__(self, values: Sequence[float]) -> np.ndarray:
        """Raises RuntimeError when the evaluation fails (as CasADi does)."""
        return np.asarray(self._function(ca.DM(list(values))), dtype=float).ravel()


def _generated_nnz(library: ctypes.CDLL, name: str, which: str) -> int:
    """Non-zeros of argument/result 0 of generated function ``name``, from its sparsity in
    CasADi's compact form: (nrow, ncol, 1) when dense, else (nrow, ncol, colind[ncol + 1],
    row...) with colind[0] = 0 and nnz = colind[ncol]."""
    sparsity = getattr(library, f"{name}_sparsity_{which}")
    sparsity.restype = ctypes.POINTER(ctypes.c_longlong)
    sparsity.argtypes = [ctypes.c_longlong]
    pattern = sparsity(0)
    if not pattern:
        raise OSError(f"{name}: no sparsity for {which}put 0")
    rows, columns = pattern[0], pattern[1]
    return int(rows * columns if pattern[2] == 1 else pattern[2 + columns])


class _CompiledFunction:
    """A one-input, one-output CasADi Function compiled from generated C and called through
    ``ctypes`` with buffers allocated once (the CasADi Python call costs ~30 us of conversions,
    this ~3 us). Not reentrant: one call at a time per instance."""

    backend = "generated C"

    def __init__(self, library_path: Path, name: str):
        self._library = library = ctypes.CDLL(str(library_path))
        int_size = getattr(library, f"{name}_casadi_int_size")
        int_size.restype = ctypes.c_int
        if int_size() != 8 or getattr(library, f"{name}_casadi_real_size")() != 8:
            raise OSError(f"{library_path}: unexpected casadi_int/casadi_real size")
        sizes = [ctypes.c_longlong() for _ in range(4)]
        if getattr(library, f"{name}_work")(*(ctypes.byref(size) for size in sizes)):
            raise OSError(f"{library_path}: {name}_work failed")
        n_arg, n_res, n_iw, n_w = (size.value for size in sizes)
        self._input = np.zeros(_generated_nnz(library, name, "in"))
        self._output = np.zeros(_generated_nnz(library, name, "out"))
        self._iw = np.zeros(max(n_iw, 1), dtype=np.int64)
        self._w = np.zeros(max(n_w, 1))
        self._arg = (ctypes.c_void_p * max(n_arg, 1))(self._input.ctypes.data)
        self._res = (ctypes.c_void_p * max(n_res, 1))(self._output.ctypes.data)
        getattr(library, f"{name}_incref")()
        checkout = getattr(library, f"{name}_checkout")
        checkout.restype = ctypes.c_int
        self._memory = checkout()
        self._entry = getattr(library, name)
        self._entry.restype = ctypes.c_int
        self._call_arguments = (
            self._arg, self._res, self._iw.ctypes.data_as(ctypes.c_void_p),
            self._w.ctypes.data_as(ctypes.c_void_p), ctypes.c_int(self._memory),
        )

    def __call__(self, values: Sequence[float]) -> np.ndarray:
        """Raises RuntimeError when the generated code reports a failed evaluation."""
        self._input[:] = values
        if self._entry(*self._call_arguments):
            raise RuntimeError("Evaluation failed (generated code)")
        return self._output.copy()


def _fast_key(settings: OptimizerSettings) -> str:
    """What the fast solver's generated C depends on: this module's and lip.py's source, the
    settings, CasADi's version (the library cache key, with compiler and flags)."""
    from gaitregen import lip

    sources = [Path(__file__).read_text(), Path(lip.__file__).read_text()]
    return hashlib.sha256("\n".join([*sources, repr(settings), ca.__version__]).encode()
                          ).hexdigest()[:20]


class StepOptimizer:
    """The regeneration problem, built once; :meth:`solve` only sets parameters and solves.

    Args:
        settings: bounds, weights and limits (default: from the schema's
            :class:`gaitregen.scenario.RegenerationConfig` defaults).
        compile: generate and compile C for the fast solver when a compiler is present (~1.6 s
            the first time for given settings, then loaded from the cache); None (default): as
            :mod:`gaitregen.backend` says.

    Start of a solve without ``x0``, the same for both solvers: a candidate, which is the solver's
    own previous successful solution (primal only) if it was for the same stance side, else the
    default guess ``[clip(planned_remaining_time), T_ref, T_ref]`` (``T_ref / 2`` without a
    planned time), compared with the grid of the module docstring; the best of them (cost plus
    squared width violation) is the start, ``x_SL`` at its optimum for those times. See
    :meth:`initial_guess`. The fast solver computes this inside its generated function.

    Not thread-safe: one solve at a time per instance (the compiled solver's work buffers).
    """

    def __init__(self, settings: OptimizerSettings | None = None, *, compile: bool | None = None):
        if compile is None:   # gaitregen.backend: GAITREGEN_BACKEND
            compile = backend.compiled("solver")
        self.settings = (settings if settings is not None
                         else OptimizerSettings.from_config(RegenerationConfig()))
        s = self.settings
        self._expressions = e = build_expressions(s)
        self._ubx = ca.DM(s.upper_bounds)
        self._lbg = ca.DM([s.min_width] * 2)
        self._ubg = ca.DM([s.max_width] * 2)
        self._zero_lam_x = ca.DM.zeros(4)
        self._zero_lam_g = ca.DM.zeros(2)
        self._report = ca.Function("gaitregen_report", [e.v, e.p], [e.report])
        self._cost = ca.Function("gaitregen_cost", [e.v, e.p], [e.cost])
        self._step_length = ca.Function(
            "gaitregen_step_length", [e.times, e.p], [e.optimal_step_length]
        )
        self._fast = self._build_fast(compile)
        self._evaluate = self._build_evaluate(compile)
        self._warm: dict[str, tuple[int, tuple[float, float, float]]] = {}

    @functools.cached_property
    def _start(self) -> ca.Function:
        """The start of a solve (class docstring), built on first use (~70 ms)."""
        return start_function(self._expressions, self.settings)

    @functools.cached_property
    def _ipopt(self) -> ca.Function:
        """The reference solver, built on first use."""
        e = self._expressions
        return ca.nlpsol("gaitregen_ipopt", "ipopt",
                         {"x": e.v, "p": e.p, "f": e.cost, "g": e.constraints}, _IPOPT_OPTIONS)

    def _build_fast(self, compile_c: bool) -> _CompiledFunction | _VirtualMachineFunction:
        # cbuild: a library built before for the same code and settings is loaded without
        # building the CasADi function again (~100 ms a run)
        function = functools.cache(self._fast_function)
        compiled = (cbuild.generated_library("gaitregen_fast", _fast_key(self.settings), function,
                                             _CompiledFunction, "the fast solver")
                    if compile_c else None)
        return self._use_fast(compiled if compiled is not None
                              else _VirtualMachineFunction(function()))

    def _build_evaluate(self, compile_c: bool):
        """``evaluate``'s function of ``[v, p]`` packed: the report as generated C when a
        compiler is present (~3 us a call; CasADi's Python call costs ~200 us), else the VM."""
        e = self._expressions
        function = functools.cache(
            lambda: ca.Function("gaitregen_evaluate", [ca.vertcat(e.v, e.p)], [e.report]))
        compiled = (cbuild.generated_library("gaitregen_evaluate", _fast_key(self.settings),
                                             function, _CompiledFunction, "the solution report")
                    if compile_c else None)
        return compiled if compiled is not None else _VirtualMachineFunction(function())

    def _use_fast(self, fast):
        self.fast_backend = fast.backend
        self.fast_name = f"sqpmethod+qrqp ({self.fast_backend})"
        return fast

    def _fast_function(self) -> ca.Function:
        """The fast solver as one CasADi function: start, SQP, KKT check and report."""
        e, s = self._expressions, self.settings
        sqp = ca.nlpsol(
            "gaitregen_sqp", "sqpmethod",
            {"x": e.times, "p": e.p, "f": e.reduced_cost, "g": e.reduced_constraints},
            _SQP_OPTIONS,
        )
        packed = ca.MX.sym("input", N_PARAMETERS + 4)  # p, candidate times, use_grid
        p, candidate, use_grid = packed[:N_PARAMETERS], packed[N_PARAMETERS:-1], packed[-1]
        start = self._start(p, candidate, use_grid)
        lower = ca.Function("gaitregen_time_lower_bounds", [e.p], [e.time_lower_bounds])(p)
        result = sqp(
            x0=start, p=p, lbx=lower, ubx=self._ubx[:3], lbg=self._lbg, ubg=self._ubg,
        )
        times = result["x"]
        kkt = kkt_function(e, s)(times, p, result["lam_x"], result["lam_g"])
        step_length = self._step_length(times, p)
        report = self._report(ca.vertcat(times, step_length), p)
        return ca.Function("gaitregen_fast", [packed], [ca.vertcat(times, report, kkt)])

    # -- public API ---------------------------------------------------------------------------

    def reset(self) -> None:
        """Forget the warm starts."""
        self._warm.clear()

    def cost(self, state: RegenerationState, v: Sequence[float]) -> float:
        """``f_opt(v)`` (eq. 5) for ``v = [T0, T1, T2, x_SL]`` [s, s, s, m]."""
        return float(self._cost(ca.DM(list(map(float, v))), ca.DM(state.parameters())))

    def evaluate(self, state: RegenerationState, v: Sequence[float]) -> dict[str, float]:
        """Every derived quantity at ``v``: ``step_length``, ``cost``, ``y1``, ``y2``, ``foot1_y``,
        ``foot2_y`` [m], ``xd2`` [m/s], and the constraint values ``inner_width`` =
        ``s (stance_y - foot1_y)``, ``next_width`` = ``s (foot2_y - foot1_y)`` [m]."""
        values = self._evaluate((*map(float, v), *state.parameters()))
        return dict(zip(REPORT_FIELDS, values.tolist()))

    def initial_guess(
        self, state: RegenerationState, solver: str = "fast", warm_start: bool = True
    ) -> tuple[float, float, float, float]:
        """The start :meth:`solve` uses without ``x0`` (class docstring): ``[T0, T1, T2, x_SL]``."""
        params = ca.DM(state.parameters())
        times = self._start(params, ca.DM(self._candidate(state, solver, warm_start)), 1.0)
        step_length = self._step_length(times, params)
        return tuple(np.asarray(ca.vertcat(times, step_length), dtype=float).ravel().tolist())

    def solve(
        self,
        state: RegenerationState,
        solver: str = "fast",
        x0: Sequence[float] | None = None,
        warm_start: bool = True,
    ) -> Solution:
        """Solve for ``state``.

        Args:
            state: start state and references.
            solver: ``"fast"`` or ``"ipopt"``.
            x0: start ``[T0, T1, T2]`` or ``[T0, T1, T2, x_SL]`` used as given (no grid; IPOPT
                starts ``x_SL`` at its optimum for those times unless given); ``None``: see the
                class docstring.
            warm_start: consider the previous successful solution (ignored when ``x0`` is given).

        Returns:
            The solution; ``success`` is False (with ``status``) on failure, never an exception.
        """
        if solver not in SOLVERS:
            raise GaitregenError(f"solver must be one of {SOLVERS}, got {solver!r}")
        name = "ipopt" if solver == "ipopt" else self.fast_name
        params = state.parameters()
        problem = _input_problem(state, x0)
        if problem:
            return _failure(name, problem)
        if x0 is not None:
            candidate, use_grid = tuple(float(x) for x in x0[:3]), 0.0
        else:
            candidate, use_grid = self._candidate(state, solver, warm_start), 1.0
        if solver == "ipopt":
            solution = self._solve_ipopt(params, candidate, use_grid, x0)
        else:
            solution = self._solve_fast(params, candidate, use_grid)
        if solution.success:
            self._warm[solver] = (state.stance_side, solution.T)
        return solution

    # -- internals ----------------------------------------------------------------------------

    def _candidate(self, state: RegenerationState, solver: str, warm_start: bool):
        previous = self._warm.get(solver) if warm_start else None
        if previous is not None and previous[0] == state.stance_side:
            return previous[1]
        s = self.settings
        planned = state.planned_remaining_time
        remaining = planned if planned is not None and math.isfinite(planned) else s.t_ref / 2
        lower, upper = s.lower_bounds, s.upper_bounds
        return (
            min(max(remaining, lower[0]), upper[0]),
            min(max(s.t_ref, lower[1]), upper[1]),
            min(max(s.t_ref, lower[2]), upper[2]),
        )

    def _solve_fast(self, params, candidate, use_grid) -> Solution:
        started = time.perf_counter()
        values, status = self._call_fast(params, candidate, use_grid)
        if status != "ok" and np.all(np.isfinite(values[:3])):
            # measured: ~1 % of the width-constrained states end with a bound-violating step from
            # a degenerate QP; one restart from the clipped point (no grid) rescues most of them
            lower, upper = _time_lower_bounds(self.settings, params), self.settings.upper_bounds[:3]
            restart = np.clip(values[:3], lower, upper).tolist()
            values, status = self._call_fast(params, restart, 0.0)
        elapsed = time.perf_counter() - started
        times, report = values[:3], values[3:3 + len(REPORT_FIELDS)]
        return _solution(times, report, status, None, elapsed, self.fast_name)

    def _call_fast(self, params, candidate, use_grid) -> tuple[np.ndarray, str]:
        """One evaluation of the fast function: its outputs and the status they mean."""
        try:
            values = self._fast((*params, *candidate, use_grid))
        except RuntimeError as error:  # the SQP's own evaluation failed (NaN/inf iterates)
            message = str(error).strip().splitlines()[-1]
            return np.full(3 + len(REPORT_FIELDS) + 3, np.nan), f"solver error: {message}"
        stationarity, complementarity, violation = values[-3:]
        if not np.all(np.isfinite(values)):
            status = "non-finite"
        elif violation > _FEASIBILITY:
            status = f"not converged: bound or width violation {violation:.2e} s or m"
        elif stationarity > _KKT_TOLERANCE or complementarity > _KKT_TOLERANCE:
            status = (
                f"not converged: KKT residuals {stationarity:.1e} (stationarity), "
                f"{complementarity:.1e} (complementarity)"
            )
        else:
            status = "ok"
        return values, status

    def _solve_ipopt(self, params, candidate, use_grid, x0) -> Solution:
        p = ca.DM(params)
        times = self._start(p, ca.DM(candidate), use_grid)
        if x0 is not None and len(x0) >= 4:
            step_length = ca.DM(float(x0[3]))
        else:
            step_length = self._step_length(times, p)
        start = ca.vertcat(times, step_length)
        started = time.perf_counter()
        lbx = ca.DM([*_time_lower_bounds(self.settings, params), self.settings.lower_bounds[3]])
        result = self._ipopt(
            start, p, lbx, self._ubx, self._lbg, self._ubg, self._zero_lam_x, self._zero_lam_g
        )
        elapsed = time.perf_counter() - started
        stats = self._ipopt.stats()
        v = result[0]
        values = np.asarray(v, dtype=float).ravel()
        report = np.asarray(self._report(v, p), dtype=float).ravel()
        if not (np.all(np.isfinite(values)) and np.all(np.isfinite(report))):
            status = "non-finite"
        elif stats["success"]:
            status = "ok"
        else:
            status = str(stats["return_status"])
        return _solution(values[:3], report, status, int(stats["iter_count"]), elapsed, "ipopt")


def _time_lower_bounds(settings: OptimizerSettings, params) -> list[float]:
    """Lower bounds of ``[T0, T1, T2]`` for a solve of ``params`` [s]: eq. (4)'s, ``T0``'s
    lowered to the state's ``t0_lower_bound`` when that is > 0 and below it (as
    ``Expressions.time_lower_bounds``)."""
    t0_lower = float(params[STATE_FIELDS.index("t0_lower_bound")])
    bound0 = settings.lower_bounds[0]
    return [min(t0_lower, bound0) if t0_lower > 0.0 else bound0, *settings.lower_bounds[1:3]]


def _input_problem(state: RegenerationState, x0) -> str:
    """Why the input cannot be solved ('' if it can)."""
    for name in STATE_FIELDS:
        if not math.isfinite(float(getattr(state, name))):
            return f"non-finite input: {name} = {getattr(state, name)!r}"
    if not state.com_height > 0.0:
        return f"invalid input: com_height must be > 0 m, got {state.com_height!r}"
    if x0 is not None:
        values = [float(x) for x in x0]
        if len(values) not in (3, 4):
            return f"invalid input: x0 must have 3 or 4 elements, got {len(values)}"
        if not all(math.isfinite(x) for x in values):
            return f"non-finite input: x0 = {values!r}"
    return ""


def _solution(times, report, status, iterations, elapsed, solver) -> Solution:
    values = dict(zip(REPORT_FIELDS, (float(x) for x in report)))
    return Solution(
        T=tuple(float(t) for t in times),
        step_length=values["step_length"],
        y1=values["y1"],
        y2=values["y2"],
        foot1_y=values["foot1_y"],
        foot2_y=values["foot2_y"],
        xd2=values["xd2"],
        cost=values["cost"],
        status=status,
        success=status == "ok",
        iterations=iterations,
        solve_time_s=elapsed,
        solver=solver,
    )


def _failure(solver: str, status: str) -> Solution:
    nan = math.nan
    return Solution(
        T=(nan, nan, nan), step_length=nan, y1=nan, y2=nan, foot1_y=nan, foot2_y=nan, xd2=nan,
        cost=nan, status=status, success=False, iterations=None, solve_time_s=0.0, solver=solver,
    )
