"""Serial executor: the cases one after the other in this process, with one BLAS thread."""

from __future__ import annotations

from ..._blas import one_blas_thread
from ._base import Executor, execute


class SerialExecutor(Executor):
    """Each case in this process; BLAS at one thread meanwhile, then restored.

    Cases are the unit of parallelism: threaded OpenBLAS on the small matrices of a
    per-case fit costs more than it gains (the rod bench runs 2x faster serially with one
    thread), oversubscribes the cores under ``--jobs``, and one thread everywhere keeps
    serial and parallel runs on the same arithmetic.
    """

    def results(self, worker, todo, cases, spec):
        with one_blas_thread() as blas:
            for i, case in enumerate(todo):
                result = execute(worker, cases[case].payload, case, spec)
                if i == 0:
                    blas.refresh()  # BLAS libraries the first case's imports loaded
                yield case, result
