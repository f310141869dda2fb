"""One BLAS thread while a fit runs.

A rod or tendon fit works on matrices of a few hundred rows: threaded OpenBLAS gains nothing
there and, on a loaded machine, its spinning threads cost more than the arithmetic (the
300 mm / 134-point Fourier fit took 4.3 s with the default threads and 1.8 s with one, same
run, 2 cores shared by four jobs; issue 15).  :func:`one_blas_thread` sets every loaded BLAS
library to one thread for the outermost fit of this process and puts the previous counts back
when it returns; nested and concurrent fits share that one setting (a counter under a lock).
The engine's workers already run with one thread (``crest.engine.executors``); this covers the
Python API and the benchmarks.  Finding and setting the libraries is :mod:`crest._blas`.
"""

from __future__ import annotations

import functools
import threading

from .._blas import one_blas_thread as _one_thread

_lock = threading.Lock()
_depth = 0
_held = None


def one_blas_thread(fn):
    """Decorator: run ``fn`` with one BLAS thread (see the module's doc)."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        global _depth, _held
        with _lock:
            if _depth == 0:
                _held = _one_thread().__enter__()
            _depth += 1
        try:
            return fn(*args, **kwargs)
        finally:
            with _lock:
                _depth -= 1
                if _depth == 0:
                    _held.__exit__(None, None, None)
                    _held = None

    return wrapper
