"""Process-pool executor (``--jobs N``): a pool kept for the later stages of this process.

Workers die with the parent, ignore Ctrl-C, drop the DIR locks they inherit and run BLAS
at one thread.  A worker that dies under a case breaks the pool: the cases in flight are
rerun one at a time in a rebuilt pool, so only the case that kills its worker again fails
(:data:`WORKER_DIED`).
"""

from __future__ import annotations

import os
import sys
import time

from ..._blas import single_thread_process
from ..._files import HELD_FDS
from ._base import Executor, execute

#: the failure of a case whose worker process died under it (killed, out of memory, a crash in C)
WORKER_DIED = "internal error: the worker process died while running this case (killed, out of memory, or a crash in a library); rerun to retry"

_POOL = {}  # (jobs, start method) -> a ProcessPoolExecutor kept for the next stage of this process


def _worker_init(parent: int | None = None) -> None:
    """Pool-worker initializer: die with the parent (a ``kill -9`` of crest must not leave
    workers computing for minutes), ignore Ctrl-C (the parent stops the workers; no traceback
    from each of them), drop the inherited DIR locks (a worker must never keep the next run
    out), then one BLAS thread per process."""
    import signal

    _die_with_parent(parent)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for fd in list(HELD_FDS):
        try:
            os.close(fd)  # this process's copy only: the parent keeps its lock
        except OSError:
            pass
    HELD_FDS.clear()
    single_thread_process()


def _die_with_parent(parent: int | None) -> None:
    """Linux: the kernel kills this process when its parent dies (``PR_SET_PDEATHSIG``).
    Elsewhere (or if prctl fails) a daemon thread polls the parent pid.  Either way, a
    parent already gone when this runs ends the worker at once."""
    import signal
    import threading

    armed = False
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            armed = libc.prctl(1, int(signal.SIGKILL), 0, 0, 0) == 0  # 1 = PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            armed = False
    if parent is None:
        return
    if os.getppid() != parent:  # the parent died before the signal was armed
        os._exit(1)
    if not armed:

        def watch():
            while os.getppid() == parent:
                time.sleep(1.0)
            os._exit(1)

        threading.Thread(target=watch, name="crest-parent-watch", daemon=True).start()


def _pool(jobs: int):
    """A process pool of ``jobs`` workers, reused by the later stages of this process
    (``crest run``: segment then estimate) so each worker pays its start-up once."""
    import atexit
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    method = os.environ.get("CREST_START_METHOD") or ("fork" if sys.platform.startswith("linux") else "spawn")
    key = (jobs, method)
    ex = _POOL.get(key)
    if ex is None or getattr(ex, "_broken", False) or getattr(ex, "_shutdown_thread", False):
        ex = ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context(method), initializer=_worker_init, initargs=(os.getpid(),))
        if not _POOL:
            atexit.register(_close_pools)
        _POOL[key] = ex
    return key, ex


def _close_pools(terminate: bool = False) -> None:
    """Shut down the kept pools (``terminate``: kill their workers first, e.g. after Ctrl-C)."""
    for key, ex in list(_POOL.items()):
        if terminate:
            for proc in list((getattr(ex, "_processes", None) or {}).values()):
                proc.terminate()
        ex.shutdown(wait=not terminate, cancel_futures=True)
        _POOL.pop(key, None)


def _drop_pool(key) -> None:
    ex = _POOL.pop(key, None)
    if ex is not None:
        ex.shutdown(wait=False, cancel_futures=True)


class PoolExecutor(Executor):
    """``jobs`` worker processes (at most one per case to run)."""

    def __init__(self, jobs: int):
        self.jobs = jobs

    def results(self, worker, todo, cases, spec):
        """Run ``todo`` in the process pool, yielding ``(case, result)`` as they finish.

        A worker that dies (SIGKILL, out of memory) breaks the whole pool, and every case in
        flight then fails with it.  Those cases are rerun one at a time in a rebuilt pool, so
        only the case that kills its worker again gets a failure row (:data:`WORKER_DIED`);
        the rest of the batch goes on in the rebuilt pool.
        """
        from concurrent.futures import FIRST_COMPLETED, wait
        from concurrent.futures.process import BrokenProcessPool

        if not todo:  # nothing to run: no pool
            return
        jobs = min(self.jobs, len(todo))
        key, ex = _pool(jobs)
        pending = {}
        rank = {c: i for i, c in enumerate(todo)}
        queue = list(reversed(todo))
        suspects = []  # cases in flight when a worker died: rerun alone
        window = 4 * jobs
        clean = False

        def fresh():
            _drop_pool(key)
            return _pool(jobs)

        try:
            while queue or pending or suspects:
                if suspects and not pending:
                    c = suspects.pop(0)
                    try:
                        result = ex.submit(execute, worker, cases[c].payload, c, spec).result()
                    except BrokenProcessPool:
                        result = ("error", WORKER_DIED, None, 0.0)
                        key, ex = fresh()
                    yield c, result
                    continue
                while queue and len(pending) < window and not suspects:
                    c = queue.pop()
                    try:
                        pending[ex.submit(execute, worker, cases[c].payload, c, spec)] = c
                    except (BrokenProcessPool, RuntimeError):  # broken (or shut down) since the last case
                        queue.append(c)
                        key, ex = fresh()
                        break
                if not pending:
                    continue
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                broke = False
                for fut in sorted(done, key=lambda f: rank[pending[f]]):
                    c = pending.pop(fut)
                    try:
                        result = fut.result()
                    except BrokenProcessPool:
                        suspects.append(c)
                        broke = True
                        continue
                    yield c, result
                if broke:  # every other case in flight fails with the pool: collect them, then rebuild
                    for fut in list(pending):
                        try:
                            yield pending[fut], fut.result()
                        except BrokenProcessPool:
                            suspects.append(pending[fut])
                        del pending[fut]
                    suspects.sort(key=rank.get)
                    key, ex = fresh()
            clean = True
        finally:
            if not clean:  # Ctrl-C or an error in the parent: stop the workers now (they ignore SIGINT)
                _close_pools(terminate=True)
            elif getattr(ex, "_broken", False):
                _POOL.pop(key, None)
