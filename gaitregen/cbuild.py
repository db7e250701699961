"""Compile a C source to a shared library once, cached by the hash of what went into it.

Used by the optimizer (CasADi-generated C) and by the compiled closed loop (``_loop.c``).
Libraries live under ``$GAITREGEN_CACHE_DIR``, else ``$XDG_CACHE_HOME/gaitregen``, else
``~/.cache/gaitregen``; a library is written to a scratch file and renamed into place, so
concurrent builders never load half a file.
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
from collections.abc import Sequence
from pathlib import Path
from typing import Any

log = logging.getLogger("gaitregen")

COMPILE_TIMEOUT = 120.0  # [s]

# the project's own C (_loop.c, _multibody.c, _preview.c): C11, no fused multiply-add, so each
# source gives the floats of the Python reference it follows, in the same order of operations
C_FLAGS = ("-std=c11", "-ffp-contract=off", "-shared", "-fPIC")


def cache_directory() -> Path:
    configured = os.environ.get("GAITREGEN_CACHE_DIR")
    if configured:
        return Path(configured)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "gaitregen"


def compiler() -> str | None:
    """The C compiler to use ($CC, else gcc, else cc), or None."""
    found = os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")
    return found if found is not None and shutil.which(found) is not None else None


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
                  key_extra: str = "", after: Sequence[str] = ("-lm",)) -> Path:
    """The shared library of ``source``, built with ``flags`` (before the source) and ``after``
    (after it: libraries), or the one built before. The cache key covers compiler, flags and
    ``key`` (default: the source and ``key_extra``); a caller that passes ``key`` promises that
    it determines the source.

    Raises OSError (no compiler) or subprocess.SubprocessError (the build failed).
    """
    cc = compiler()
    if cc is None:
        raise OSError("no C compiler found (set CC, or install gcc)")
    library = _library_path(name, key if key is not None else source + "\n" + key_extra,
                            flags, after)
    directory = library.parent
    if library.exists():
        return library
    started = time.perf_counter()
    directory.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=directory) as scratch:
        c_file = Path(scratch) / f"{name}.c"
        c_file.write_text(source)
        built = Path(scratch) / f"{name}.so"
        subprocess.run([cc, *flags, str(c_file), "-o", str(built), *after],
                       check=True, capture_output=True, timeout=COMPILE_TIMEOUT)
        os.replace(built, library)
    log.info("compiled %s in %.2f s", library, time.perf_counter() - started)
    return library


def load_library(name: str, source: Path, optimisation: str,
                 signatures: dict[str, tuple[Any, Sequence[Any]]], *, flags: Sequence[str] = (),
                 after: Sequence[str] = ("-lm",), key_extra: str = "") -> ctypes.CDLL:
    """``source`` built with ``optimisation`` (e.g. "-O2"), :data:`C_FLAGS` and ``flags``, loaded,
    its functions typed from ``signatures`` (name -> (restype, argtypes)).

    Raises OSError or subprocess.SubprocessError as :func:`build_library`.
    """
    path = build_library(name, source.read_text(), (optimisation, *C_FLAGS, *flags),
                         after=after, key_extra=key_extra)
    library = ctypes.CDLL(str(path))
    for function, (restype, argtypes) in signatures.items():
        entry = getattr(library, function)
        entry.restype = restype
        entry.argtypes = list(argtypes)
    return library
