"""The project's C: built at install time, else compiled once at first use and cached.

Five kernels ship as C sources (:data:`KERNELS`: the closed loop ``_loop.c``, the multi-body
kernel ``_multibody.c``, the preview recursion ``_preview.c``, the batched box least squares
``_boxlsq.c``, a regenerated pattern's feet and motion ``_pattern.c``, which includes the
multi-body and preview sources). ``pip install`` (``setup.py``)
builds each into the package as ``lib<name>-<key>.so``, with the command and flags used here at
run time, so the floats are the same either way; ``<key>`` covers the source, the headers beside
it, the flags and (for the loop) MuJoCo's version, so a library built for other sources (an
editable install whose C changed since) is never loaded. :func:`load_library` loads that
library, else builds one and caches it (a one-line notice at INFO), else its OSError or
subprocess.SubprocessError tells the caller to use its Python path.

The CasADi-generated C of the fast solver depends on the optimizer's settings, so it is always
compiled at first use (:func:`generated_library`), with a one-line notice, and cached.

Cached libraries live under ``$GAITREGEN_CACHE_DIR``, else ``$XDG_CACHE_HOME/gaitregen``, else
``~/.cache/gaitregen``; a library is written to a scratch file and renamed into place, so
concurrent builders never load half a file. :func:`compile_time` sums the wall time this process
spent generating and compiling C, which runs leave out of their ``wall_time``.

This module imports only the standard library: ``setup.py`` loads it by path at install time.
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

log = logging.getLogger("gaitregen")

COMPILE_TIMEOUT = 120.0  # [s]

# the project's own C (_loop.c, _multibody.c, _preview.c): C11, no fused multiply-add, so each
# source gives the floats of the Python reference it follows, in the same order of operations
C_FLAGS = ("-std=c11", "-ffp-contract=off", "-shared", "-fPIC")

# CasADi's generated C (optimizer.py): -O1: 1 s compile, -O2: 2.7 s for 5 % speed
GENERATED_FLAGS = ("-O1", "-shared", "-fPIC")

PACKAGE = Path(__file__).resolve().parent


@dataclass(frozen=True)
class Kernel:
    """One of the project's C sources, as its loader builds it.

    Attributes:
        name: library name (``cbuild.load_library``'s first argument).
        source: file name in the package.
        optimisation: e.g. "-O2".
        flags: compiler flags after :data:`C_FLAGS` (besides include directories).
        mujoco: includes ``mujoco/mujoco.h`` and links libmujoco (compiled.py).
        key_files: package files whose text the loader appends to its ``key_extra`` (after
            MuJoCo's version, each after a newline), where they exist.
    """

    name: str
    source: str
    optimisation: str
    flags: tuple[str, ...] = ()
    mujoco: bool = False
    key_files: tuple[str, ...] = ()

    def key_extra(self, mujoco_version: str) -> str:
        """The ``key_extra`` its loader passes to :func:`load_library`."""
        extra = mujoco_version if self.mujoco else ""
        for name in self.key_files:
            path = PACKAGE / name
            if path.exists():
                extra += "\n" + path.read_text()
        return extra


# what compiled.py, multibody.py and preview.py pass to load_library; setup.py builds these.
# A mismatch is safe (the key differs, the loader compiles at first use) and fails
# tests/test_cbuild.py::test_the_installed_kernels_are_the_ones_loaded
KERNELS = (
    # the layout header (loop_layout.py generates it) and the kinematics fragment
    Kernel("gaitregen_loop", "_loop.c", "-O2", ("-D_DEFAULT_SOURCE",), mujoco=True,
           key_files=("_loop_layout.h", "_loop_legs.h")),
    # sqrt as the (vector) instruction and speculative lanes: neither changes a float
    Kernel("gaitregen_multibody", "_multibody.c", "-O3", ("-fno-math-errno", "-fno-trapping-math")),
    Kernel("gaitregen_preview", "_preview.c", "-O3"),
    Kernel("gaitregen_boxlsq", "_boxlsq.c", "-O2"),   # boxlsq.py, the sole method's inner QP
    # pattern_kernel.py: a regenerated pattern's feet and motion, on the two kernels it includes
    Kernel("gaitregen_pattern", "_pattern.c", "-O3", ("-fno-math-errno", "-fno-trapping-math"),
           key_files=("_multibody.c", "_preview.c")),
)

_compile_seconds = 0.0   # wall time this process spent generating and compiling C [s]
_loaded_from: dict[str, str] = {}   # library name -> "installed" / "cache" (diagnostics, tests)


def compile_time() -> float:
    """Wall time [s] this process has spent generating and compiling C so far."""
    return _compile_seconds


def loaded_from(name: str) -> str | None:
    """Where :func:`load_library` found library ``name``: "installed", "cache", or None."""
    return _loaded_from.get(name)


def cache_directory() -> Path:
    configured = os.environ.get("GAITREGEN_CACHE_DIR")
    if configured:
        return Path(configured)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "gaitregen"


def write_atomically(path: Path, write: Callable[[Path], None]) -> bool:
    """``write(scratch)`` a file beside ``path`` under ``path``'s name, then rename it into place,
    so concurrent runs never read half a file; True if written. A cache that cannot be written
    (read-only, full) only costs the time: the OSError is logged at DEBUG, not raised."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=path.parent) as scratch:
            scratch_file = Path(scratch) / path.name
            write(scratch_file)
            os.replace(scratch_file, path)
        return True
    except OSError as error:
        log.debug("cache: could not write %s (%s)", path, error)
        return False


def compiler() -> str | None:
    """The C compiler to use ($CC, else gcc, else cc), or None."""
    found = os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")
    return found if found is not None and shutil.which(found) is not None else None


def compile_command(cc: str, source: Path, output: Path, flags: Sequence[str],
                    after: Sequence[str]) -> list[str]:
    """The one compiler command line, at install time and at first use."""
    return [cc, *flags, str(source), "-o", str(output), *after]


def _library_path(name: str, key: str, flags: Sequence[str], after: Sequence[str]) -> Path:
    digest = hashlib.sha256("\n".join([key, compiler() or "", *flags, *after]).encode())
    return cache_directory() / f"{name}_{digest.hexdigest()[:20]}.so"


def cached_library(name: str, key: str, flags: Sequence[str],
                   after: Sequence[str] = ("-lm",)) -> Path | None:
    """The library ``build_library`` made before under ``key`` (and the same compiler and
    flags), or None."""
    path = _library_path(name, key, flags, after)
    return path if path.exists() else None


def build_library(name: str, source: str, flags: Sequence[str], *, key: str | None = None,
                  key_extra: str = "", after: Sequence[str] = ("-lm",),
                  notice: str | None = None) -> Path:
    """The shared library of ``source``, built with ``flags`` (before the source) and ``after``
    (after it: libraries), or the one built before. The cache key covers compiler, flags and
    ``key`` (default: the source and ``key_extra``); a caller that passes ``key`` promises that
    it determines the source. ``notice``: what is compiled, for the one-line INFO notice.

    Raises OSError (no compiler) or subprocess.SubprocessError (the build failed).
    """
    global _compile_seconds
    cc = compiler()
    if cc is None:
        raise OSError("no C compiler found (set CC, or install gcc)")
    library = _library_path(name, key if key is not None else source + "\n" + key_extra,
                            flags, after)
    directory = library.parent
    if library.exists():
        return library
    log.info("compiling %s; cached in %s", notice or f"{name} (once)", directory)
    started = time.perf_counter()
    try:
        directory.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=directory) as scratch:
            c_file = Path(scratch) / f"{name}.c"
            c_file.write_text(source)
            built = Path(scratch) / f"{name}.so"
            subprocess.run(compile_command(cc, c_file, built, flags, after),
                           check=True, capture_output=True, timeout=COMPILE_TIMEOUT)
            os.replace(built, library)
    finally:
        _compile_seconds += time.perf_counter() - started
    log.debug("compiled %s in %.2f s", library, time.perf_counter() - started)
    return library


# -- the project's kernels: installed, else cached ---------------------------------------------

def headers(source: Path) -> list[Path]:
    """The headers beside ``source`` (its ``#include "..."`` files live there)."""
    return sorted(source.parent.glob("*.h"))


def installed_key(name: str, source: Path, optimisation: str, flags: Sequence[str],
                  key_extra: str = "") -> str:
    """What an installed library of ``source`` must have been built from: its text, the headers
    beside it, the flags (include and library directories aside: their content is covered by
    the headers and ``key_extra``, e.g. MuJoCo's version) and ``key_extra``."""
    parts = [name, source.read_text()]
    for header in headers(source):
        parts += [header.name, header.read_text()]
    portable = [f for f in flags if not f.startswith(("-I", "-L"))]
    parts += [optimisation, *C_FLAGS, *portable, key_extra]
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:20]


def installed_name(name: str, key: str) -> str:
    """File name of the installed library (in the package directory)."""
    return f"lib{name}-{key}.so"


def installed_library(directory: Path, name: str, key: str) -> Path | None:
    """The library of ``name`` that ``pip install`` built in ``directory`` under ``key``, or
    None (tests replace this to see the paths taken without one)."""
    path = directory / installed_name(name, key)
    return path if path.exists() else None


def load_library(name: str, source: Path, optimisation: str,
                 signatures: dict[str, tuple[Any, Sequence[Any]]], *, flags: Sequence[str] = (),
                 after: Sequence[str] = ("-lm",), key_extra: str = "") -> ctypes.CDLL:
    """``source`` built with ``optimisation`` (e.g. "-O2"), :data:`C_FLAGS` and ``flags``
    (the source's directory is on the include path), loaded, its functions typed from
    ``signatures`` (name -> (restype, argtypes)): the library ``pip install`` built for exactly
    this source and these flags if there is one, else one built now or before (cached).

    Raises OSError or subprocess.SubprocessError as :func:`build_library`.
    """
    flags = (f"-I{source.parent}", *flags)
    installed = installed_library(
        source.parent, name, installed_key(name, source, optimisation, flags, key_extra))
    library = None
    if installed is not None:
        try:
            library = ctypes.CDLL(str(installed))
            _loaded_from[name] = "installed"
        except OSError as error:   # e.g. libmujoco not loaded under the name it was built for
            log.debug("installed %s unusable (%s); building it", installed, error)
    if library is None:
        header_text = "".join(h.read_text() for h in headers(source))
        path = build_library(name, source.read_text(), (optimisation, *C_FLAGS, *flags),
                             after=after, key_extra=key_extra + header_text,
                             notice=f"{source.name} (once: not built at install time)")
        library = ctypes.CDLL(str(path))
        _loaded_from[name] = "cache"
    for function, (restype, argtypes) in signatures.items():
        entry = getattr(library, function)
        entry.restype = restype
        entry.argtypes = list(argtypes)
    return library


def mujoco_paths() -> tuple[Path, str, str] | None:
    """(MuJoCo's package directory, its libmujoco file name, its version) without importing
    mujoco (setup.py), or None when it is not installed."""
    import importlib.metadata
    import importlib.util

    spec = importlib.util.find_spec("mujoco")
    if spec is None or not spec.submodule_search_locations:
        return None
    package = Path(next(iter(spec.submodule_search_locations)))
    libraries = sorted(package.glob("libmujoco.so*"))
    if not libraries:
        return None
    return package, libraries[-1].name, importlib.metadata.version("mujoco")


# -- CasADi-generated C (optimizer.py) ---------------------------------------------------------

_Loaded = TypeVar("_Loaded")


def generated_library(name: str, key: str, make_function: Callable[[], Any],
                      load: Callable[[Path, str], _Loaded], what: str) -> _Loaded | None:
    """The CasADi function ``make_function()`` (named ``name``) as generated C, compiled with
    :data:`GENERATED_FLAGS` under ``key`` (what determines the code, e.g. the settings) and
    loaded with ``load(path, name)``. A library built before under ``key`` is loaded without
    calling ``make_function``. None (logged) without a compiler or when any step fails, so the
    caller runs the function in CasADi's virtual machine. ``what`` names it in the notice."""
    global _compile_seconds
    if compiler() is None:
        log.info("no C compiler found; %s runs in CasADi's VM", what)
        return None
    path = cached_library(name, key, GENERATED_FLAGS)
    if path is not None:
        try:
            return load(path, name)
        except (OSError, AttributeError) as error:
            log.warning("cached %s unusable (%s); building it again", path, error)
    started = time.perf_counter()
    try:
        import casadi

        generator = casadi.CodeGenerator(f"{name}.c", {"with_header": False})
        generator.add(make_function())
        source = generator.dump()
    finally:
        _compile_seconds += time.perf_counter() - started
    try:
        library = build_library(name, source, GENERATED_FLAGS, key=key,
                                notice=f"{what} (once for these settings, ~1-2 s)")
        return load(library, name)
    except (OSError, subprocess.SubprocessError, AttributeError) as error:
        log.warning("C code generation for %s failed (%s); using CasADi's VM", what, error)
        return None
