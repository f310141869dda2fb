"""One BLAS thread while a fit runs.

A rod or tendon fit works on matrices of a few hundred rows: threaded OpenBLAS gains nothing
there and, on a loaded machine, its spinning threads cost more than the arithmetic (the
300 mm / 134-point Fourier fit took 4.3 s with the default threads and 1.8 s with one, same
run, 2 cores shared by four jobs; issue 15).  :func:`one_blas_thread` sets every loaded BLAS
library to one thread for the outermost fit of this process and puts the previous counts back
when it returns; nested and concurrent fits share that one setting (a counter under a lock).
The pipeline's workers already run with one thread (``crest.pipeline._runner``); this covers the
Python API and the benchmarks.
"""

from __future__ import annotations

import ctypes
import functools
import threading

#: thread-count (set, get) entry points of the BLAS builds numpy and scipy ship or link
_NAMES = [(f"{p}set_num_threads{x}", f"{p}get_num_threads{x}") for p in ("scipy_openblas_", "openblas_") for x in ("64_", "")]
_NAMES.append(("MKL_Set_Num_Threads", "MKL_Get_Max_Threads"))

_lock = threading.Lock()
_depth = 0
_saved: list = []


def _libraries():
    """``[(set, get)]`` of each BLAS library mapped into this process (Linux; none elsewhere)."""
    try:
        with open("/proc/self/maps") as f:
            paths = sorted({ln.split()[-1] for ln in f if ("blas" in ln.lower() or "mkl" in ln.lower()) and "/" in ln})
    except OSError:
        return []
    found = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        pair = next(((getattr(lib, a), getattr(lib, b)) for a, b in _NAMES if hasattr(lib, a) and hasattr(lib, b)), None)
        if pair is not None:
            found.append(pair)
    return found


def one_blas_thread(fn):
    """Decorator: run ``fn`` with one BLAS thread (see the module's doc)."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        global _depth, _saved
        with _lock:
            if _depth == 0:
                _saved = []
                for setter, getter in _libraries():
                    _saved.append((setter, int(getter())))
                    setter(1)
            _depth += 1
        try:
            return fn(*args, **kwargs)
        finally:
            with _lock:
                _depth -= 1
                if _depth == 0:
                    for setter, n in _saved:
                        setter(n)
                    _saved = []

    return wrapper
