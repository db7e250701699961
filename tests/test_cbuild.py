"""gaitregen.cbuild: installed kernels, the first-use cache, headers, the generated-C cache."""

from __future__ import annotations

import ctypes
import logging
import subprocess

import numpy as np
import pytest

from gaitregen import boxlsq, cbuild, loop_library, multibody, pattern_kernel, preview

needs_compiler = pytest.mark.skipif(cbuild.compiler() is None, reason="no C compiler")

SOURCE = '#include "answer.h"\nint gr_answer(void) { return ANSWER; }\n'
SIGNATURES = {"gr_answer": (ctypes.c_int, [])}


@pytest.fixture()
def kernel_dir(tmp_path, monkeypatch):
    """A source with a header beside it, and an empty cache."""
    monkeypatch.setenv("GAITREGEN_CACHE_DIR", str(tmp_path / "cache"))
    source_dir = tmp_path / "src"
    source_dir.mkdir()
    (source_dir / "answer.c").write_text(SOURCE)
    (source_dir / "answer.h").write_text("#define ANSWER 42\n")
    return source_dir


def test_the_loaders_ask_for_the_kernels_setup_builds(monkeypatch):
    """compiled.py, multibody.py, preview.py, boxlsq.py and pattern_kernel.py look for the
    installed library under the key of cbuild.KERNELS' entry (what setup.py builds); a loader
    passing other flags fails here."""
    mujoco_version = cbuild.mujoco_paths()[2]
    asked = {}

    def installed_library(directory, name, key):
        asked[name] = key

    def no_build(*_, **__):
        raise OSError("not built in this test")

    monkeypatch.setattr(cbuild, "installed_library", installed_library)
    monkeypatch.setattr(cbuild, "build_library", no_build)
    for module, attribute in ((loop_library, "_library"), (multibody, "_kernel"),
                              (preview, "_kernel"), (boxlsq, "_kernel"),
                              (pattern_kernel, "_kernel")):
        monkeypatch.setattr(module, attribute, None)
    with pytest.raises(OSError):
        loop_library.load()
    assert multibody._load_kernel() is None and preview._load_kernel() is None
    assert boxlsq._load_kernel() is None and pattern_kernel._load_kernel() is None
    expected = {k.name: cbuild.installed_key(k.name, cbuild.PACKAGE / k.source, k.optimisation,
                                             k.flags, k.key_extra(mujoco_version))
                for k in cbuild.KERNELS}
    assert asked == expected


@needs_compiler
def test_an_installed_library_loads_without_a_compiler_and_only_for_its_sources(kernel_dir,
                                                                              monkeypatch):
    source = kernel_dir / "answer.c"
    flags = ("-O2", *cbuild.C_FLAGS, f"-I{kernel_dir}")
    key = cbuild.installed_key("gr_answer", source, "-O2", flags[len(cbuild.C_FLAGS) + 1:])
    target = kernel_dir / cbuild.installed_name("gr_answer", key)
    subprocess.run(cbuild.compile_command(cbuild.compiler(), source, target, flags, ["-lm"]),
                   check=True)
    monkeypatch.setattr(cbuild, "compiler", lambda: None)
    library = cbuild.load_library("gr_answer", source, "-O2", SIGNATURES)
    assert library.gr_answer() == 42 and cbuild.loaded_from("gr_answer") == "installed"
    (kernel_dir / "answer.h").write_text("#define ANSWER 43\n")   # the sources changed since
    with pytest.raises(OSError, match="no C compiler"):
        cbuild.load_library("gr_answer", source, "-O2", SIGNATURES)


@needs_compiler
def test_first_use_build_finds_the_headers_and_keys_on_them(kernel_dir, caplog):
    caplog.set_level(logging.INFO, logger="gaitregen")
    source = kernel_dir / "answer.c"
    before = cbuild.compile_time()
    assert cbuild.load_library("gr_answer2", source, "-O0", SIGNATURES).gr_answer() == 42
    assert cbuild.loaded_from("gr_answer2") == "cache"
    assert "compiling answer.c" in caplog.text
    assert cbuild.compile_time() > before
    (kernel_dir / "answer.h").write_text("#define ANSWER 7\n")
    assert cbuild.load_library("gr_answer2", source, "-O0", SIGNATURES).gr_answer() == 7
    counted = cbuild.compile_time()
    caplog.clear()
    assert cbuild.load_library("gr_answer2", source, "-O0", SIGNATURES).gr_answer() == 7
    assert cbuild.compile_time() == counted and "compiling" not in caplog.text   # cached


@needs_compiler
def test_generated_code_is_compiled_once_and_then_loaded_without_generating(tmp_path,
                                                                           monkeypatch, caplog):
    ca = pytest.importorskip("casadi")
    monkeypatch.setenv("GAITREGEN_CACHE_DIR", str(tmp_path))
    caplog.set_level(logging.INFO, logger="gaitregen")
    x = ca.SX.sym("x")
    made = []

    def make():
        made.append(1)
        return ca.Function("gr_square", [x], [x * x])

    loaded = cbuild.generated_library("gr_square", "k1", make, lambda path, _: path, "a square")
    assert loaded.exists() and made == [1]
    assert "compiling a square (once for these settings" in caplog.text
    again = cbuild.generated_library("gr_square", "k1", make, lambda path, _: path, "a square")
    assert again == loaded and made == [1]
    monkeypatch.setattr(cbuild, "compiler", lambda: None)
    assert cbuild.generated_library("gr_square", "k1", make, lambda path, _: path,
                                    "a square") is None
    assert "no C compiler found; a square runs in CasADi's VM" in caplog.text


def test_the_preview_riccati_solution_is_kept_and_read_back_float_for_float(tmp_path,
                                                                            monkeypatch):
    """preview.py keeps solve_discrete_are's solution (so a run need not import scipy.linalg):
    the file gives scipy's floats, and a second solve is not computed."""
    from scipy.linalg import solve_discrete_are

    monkeypatch.setenv("GAITREGEN_CACHE_DIR", str(tmp_path))
    a = np.array([[1.0, 0.01], [0.0, 1.0]])
    b, q, r = np.array([[0.0], [0.01]]), np.eye(2), np.array([[1e-3]])
    first = preview._solve_discrete_are(a, b, q, r)
    np.testing.assert_array_equal(first, solve_discrete_are(a, b, q, r))
    assert len(list(tmp_path.glob("dare_*.npy"))) == 1
    import scipy.linalg

    monkeypatch.setattr(scipy.linalg, "solve_discrete_are", None)   # not called again
    np.testing.assert_array_equal(preview._solve_discrete_are(a, b, q, r), first)
    with pytest.raises(TypeError):   # other inputs: solved, with the function now missing
        preview._solve_discrete_are(a, b, 2.0 * q, r)
