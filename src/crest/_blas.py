"""BLAS thread counts: find the BLAS libraries loaded in this process and set their threads.

Crest's fits work on matrices of a few hundred rows: threaded OpenBLAS gains nothing there
and, on a loaded machine, its spinning threads cost more than the arithmetic.  The engine's
workers (:mod:`crest.engine.executors`) and :func:`crest.estimation._threads.one_blas_thread`
both use this module; it imports nothing from crest.
"""

from __future__ import annotations

import ctypes
import os
import sys

#: (set, get) thread-count entry points of the BLAS builds numpy/scipy ship or link
BLAS_API = (
    ("scipy_openblas_set_num_threads64_", "scipy_openblas_get_num_threads64_"),
    ("scipy_openblas_set_num_threads", "scipy_openblas_get_num_threads"),
    ("openblas_set_num_threads64_", "openblas_get_num_threads64_"),
    ("openblas_set_num_threads", "openblas_get_num_threads"),
    ("MKL_Set_Num_Threads", "MKL_Get_Max_Threads"),
)


#: (number of modules imported, controls) of the last scan: a BLAS library is only mapped by an
#: import, so while ``sys.modules`` has not grown the scan is not repeated (it reads
#: /proc/self/maps, ~1.5-3 ms with numba's LLVM mapped: 10 % of a tracking frame; issue 13)
_last_scan: tuple = (-1, [])


def blas_controls() -> list:
    """``[(set, get)]`` for every BLAS library mapped into this process (Linux; [] elsewhere)."""
    global _last_scan
    n_modules = len(sys.modules)
    if _last_scan[0] == n_modules:
        return list(_last_scan[1])
    out = _scan()
    _last_scan = (n_modules, out)
    return list(out)


def _scan() -> list:
    try:
        with open("/proc/self/maps") as f:
            libs = {line.split()[-1] for line in f if ("blas" in line.lower() or "mkl" in line.lower()) and "/" in line}
    except OSError:
        return []
    out = []
    for lib in sorted(libs):
        try:
            dll = ctypes.CDLL(lib)
        except OSError:
            continue
        for set_name, get_name in BLAS_API:
            setter, getter = getattr(dll, set_name, None), getattr(dll, get_name, None)
            if setter is not None and getter is not None:
                out.append((setter, getter))
                break
    return out


def address(fn) -> int:
    """The address of a ctypes function (one key per library entry point)."""
    return ctypes.cast(fn, ctypes.c_void_p).value or id(fn)


class one_blas_thread:
    """Run the enclosed block with one BLAS thread, then restore the previous counts.

    :meth:`refresh` also limits libraries loaded since the block began (e.g. by the first
    case's imports).  Not reentrant by itself: nested or concurrent users share one setting
    through :func:`crest.estimation._threads.one_blas_thread`.
    """

    def __enter__(self):
        self.saved = {}
        self.refresh()
        return self

    def refresh(self) -> None:
        for setter, getter in blas_controls():
            key = address(setter)
            if key not in self.saved:
                self.saved[key] = (setter, int(getter()))
                setter(1)

    def __exit__(self, *exc):
        for setter, n in self.saved.values():
            setter(n)


def single_thread_process() -> None:
    """One BLAS thread for the rest of this process (a worker process: nothing to restore)."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"  # for libraries loaded later in this process
    for setter, _ in blas_controls():
        setter(1)
