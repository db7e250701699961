"""The loop kernel's library (``_loop.c``), built or found and loaded once per process.

:mod:`gaitregen.compiled` drives its ticks and :mod:`gaitregen.sensors` uses its
``gr_first_order_filter``; both import this module, which imports neither (nor the closed loop).
The sizes of the arrays the library was built with are checked against
:mod:`gaitregen.loop_layout`'s tables when it is loaded.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import mujoco
import numpy as np

from gaitregen import cbuild
from gaitregen.loop_layout import DOUBLES, HEADER, INTS, OUT, ROW, STATS

SOURCE = Path(__file__).with_name("_loop.c")

_library = None   # loaded once per process


def load():
    global _library
    if _library is None:
        package = Path(mujoco.__file__).parent
        libraries = sorted(package.glob("libmujoco.so*"))
        if not libraries:
            raise OSError(f"no libmujoco.so in {package}")
        p, i, d = ctypes.c_void_p, ctypes.c_int, ctypes.c_double
        _library = cbuild.load_library(
            "gaitregen_loop", SOURCE, "-O2", {
                "gr_new": (p, []), "gr_free": (None, [p]),
                "gr_out": (ctypes.POINTER(ctypes.c_double), [p]),
                "gr_layout": (None, [p]),
                "gr_setup": (i, [p] * 8), "gr_set_pattern": (i, [p, i, p, p, i, d, d, d, d]),
                "gr_set_checks": (None, [p, i, i, i, i]), "gr_stats": (None, [p, p]),
                "gr_set_run_checks": (None, [p, i, i, i, i, i, d, d]),
                "gr_set_wake": (None, [p, i, d, d]),
                "gr_advance": (i, [p, i, d, p]), "gr_error": (ctypes.c_char_p, []),
                "gr_set_noise": (None, [p, p, ctypes.c_long, ctypes.c_long]),
                "gr_set_capture": (i, [p, p, i, p, i]), "gr_capture_count": (i, [p]), "gr_clear_capture": (None, [p]),
                "gr_capture_now": (i, [p]), "gr_set_capture_deadline": (None, [p, d]),
                "gr_first_order_filter": (None, [p, ctypes.c_long, ctypes.c_long, d, p, p]),
                "gr_fw_new": (p, [ctypes.c_long] * 6 + [p] * 5),
                "gr_fw_free": (None, [p]),
                "gr_fw_template": (i, [p, ctypes.c_long, ctypes.c_long, ctypes.c_long, p,
                                       ctypes.c_long, p, p, ctypes.c_long, p, ctypes.c_long,
                                       p, p, p, ctypes.c_long, p, ctypes.c_long]),
                "gr_fw_staged": (p, [p]), "gr_fw_packed": (p, [p]),
                "gr_fw_index_capacity": (ctypes.c_long, [p]),
                "gr_fw_capacity": (ctypes.c_long, [p]), "gr_fw_io_size": (ctypes.c_long, []),
                "gr_fw_write": (i, [p, p, ctypes.c_long, ctypes.c_long, p]),
                "gr_test_failing_control": (None, [i])},
            flags=("-D_DEFAULT_SOURCE", f"-I{package / 'include'}", f"-I{HEADER.parent}"),
            after=(f"-L{package}", f"-l:{libraries[-1].name}", f"-Wl,-rpath,{package}", "-lm"),
            key_extra=(mujoco.__version__ + "\n" + HEADER.read_text() + "\n"
                       + HEADER.with_name("_loop_legs.h").read_text()))
        sizes = np.zeros(5, dtype=np.intc)
        _library.gr_layout(sizes.ctypes.data)
        expected = [INTS.count, DOUBLES.count, ROW.count, OUT.count, STATS.count]
        if sizes.tolist() != expected:
            _library = None
            raise OSError(f"_loop.c was built with array sizes {sizes.tolist()}, "
                          f"gaitregen/loop_layout.py has {expected}")
    return _library
