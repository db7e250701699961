"""One switch for the compiled kernels and their reference implementations.

``GAITREGEN_BACKEND=compiled`` (the default) or ``python``, read by every kernel through
:func:`compiled` when it is built (or, for the preview, called) without an explicit choice:

* loop: ``_loop.c`` (:mod:`gaitregen.compiled`); python: the Python ticks (ClosedLoop.tick);
* multibody: ``_multibody.c`` (:mod:`gaitregen.multibody`); python: its numpy path;
* preview: ``_preview.c`` (:mod:`gaitregen.preview`); python: the plain-float recursion;
* solver: CasADi-generated C (:mod:`gaitregen.optimizer`); python: CasADi's virtual machine;
* boxlsq: ``_boxlsq.c`` (:mod:`gaitregen.boxlsq`); python: its numpy path;
* pattern: ``_pattern.c`` (:mod:`gaitregen.pattern_kernel`), a regenerated pattern's feet
  and motion in two calls; python: numpy and the multibody and preview kernels one call at
  a time.

Each "python" side is the reference its compiled side is tested against.
"compiled" falls back, with a warning, to what runs without a C compiler (the Python ticks, the
numpy path, the preview's modal form, the VM). The older ``GAITREGEN_LOOP=compiled|python``
still chooses the loop alone when it is set. An explicit argument (``compiled=``, ``recursion=``,
``compile=``, ``vectorized=False``) overrides the switch, so tests can run a reference directly.
What each kernel of a run actually ran goes to ``summary.json`` as ``"backends"``
(:func:`ran`).
"""

from __future__ import annotations

import os

from gaitregen.errors import GaitregenError

ENVIRONMENT = "GAITREGEN_BACKEND"
LOOP_ENVIRONMENT = "GAITREGEN_LOOP"   # the loop's own switch, kept for scripts that set it
CHOICES = ("compiled", "python")
KERNELS = ("loop", "multibody", "preview", "solver", "boxlsq", "pattern")


def requested(kernel: str) -> str:
    """"compiled" or "python": what the environment asks of ``kernel`` (one of KERNELS).

    Raises GaitregenError naming the variable for any other value."""
    if kernel not in KERNELS:
        raise ValueError(f"unknown kernel {kernel!r}, expected one of {KERNELS}")
    if kernel == "loop" and os.environ.get(LOOP_ENVIRONMENT) is not None:
        return _checked(LOOP_ENVIRONMENT, os.environ[LOOP_ENVIRONMENT])
    return _checked(ENVIRONMENT, os.environ.get(ENVIRONMENT, "compiled"))


def compiled(kernel: str) -> bool:
    """Whether ``kernel`` should run its C (where it builds)."""
    return requested(kernel) == "compiled"


def _checked(variable: str, value: str) -> str:
    if value not in CHOICES:
        raise GaitregenError(f"{variable}={value!r}: expected 'compiled' or 'python'")
    return value


def ran(ticks, multibody, preview, regenerator=None) -> dict[str, str]:
    """What each kernel of a run ran: ``{"loop", "multibody", "preview"[, "solver"]}`` ->
    "compiled", "python", or the fall-back's name ("modal" for the preview without C,
    "pinocchio" for the per-sample multi-body loop, "casadi-vm" for the solver without C);
    "solver" only with a regenerator, "preview" "none" if it never tracked."""
    backends = {"loop": ticks.backend, "multibody": multibody.backend,
                "preview": preview.backend}
    if regenerator is not None:
        # StepOptimizer.fast_backend: "generated C" or "CasADi VM"
        generated = regenerator.optimizer.fast_backend == "generated C"
        backends["solver"] = "compiled" if generated else "casadi-vm"
    return backends
