"""How a stage's cases run: one :class:`Executor` interface, one module per backend."""

from __future__ import annotations

from ._base import Executor, execute
from .dask import DaskExecutor, check_scheduler
from .pool import WORKER_DIED, PoolExecutor
from .serial import SerialExecutor


def executor_for(jobs: int, scheduler: str | None, stage: str) -> Executor:
    """The executor of ``--jobs``/``--scheduler``: dask when a scheduler is given, else a
    process pool for ``jobs`` > 1, else serial."""
    if scheduler:
        return DaskExecutor(scheduler, stage)
    return PoolExecutor(jobs) if jobs > 1 else SerialExecutor()


__all__ = ["WORKER_DIED", "DaskExecutor", "Executor", "PoolExecutor", "SerialExecutor", "check_scheduler", "execute", "executor_for"]
