"""The executor interface: run a worker over cases, yielding each case's result as it ends.

A result is ``(status, out, traceback, seconds)``: status ``"ok"`` (``out`` a
:class:`~crest.engine._tables.Packed`: the case's tables already typed as Arrow and encoded as
their cache files, in the process that ran the case), ``"failed"`` (a deterministic failure: ``out`` is the
reason, cached) or ``"error"`` (a bug, a dead worker: ``out`` is the reason, never cached).
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Iterator, Mapping

from ...schemas import CrestInputError
from .._progress import one_line
from .._tables import pack
from .._types import CaseFailed, CaseOutput


def execute(worker, payload, case: str, spec: tuple):
    """Run one case and :func:`~crest.engine._tables.pack` its answer (``spec``: the stage's
    ``(tables, files)``); never raises (except for interrupts).  Top level so it pickles.
    ``seconds`` is the worker's own time, without the packing."""
    t0 = time.perf_counter()
    try:
        out = worker(payload)
    except (CrestInputError, CaseFailed) as e:
        return ("failed", one_line(e), None, time.perf_counter() - t0)
    except Exception as e:  # a bug or an unexpected library error: recorded, never cached
        return ("error", f"internal error: {type(e).__name__}: {one_line(e)}", traceback.format_exc(), time.perf_counter() - t0)
    dt = time.perf_counter() - t0
    if isinstance(out, str):
        return ("failed", one_line(out), None, dt)
    if isinstance(out, Mapping):
        out = CaseOutput(tables=dict(out))
    if not isinstance(out, CaseOutput):
        return ("error", f"internal error: worker returned {type(out).__name__}, not a dict of DataFrames", None, dt)
    try:
        return ("ok", pack(case, out, *spec), None, dt)
    except CaseFailed as e:
        return ("error", f"internal error: {e}", None, dt)


class Executor:
    """Runs ``worker`` over the cases ``todo`` (ids into ``cases``: ``{id: Case}``); ``spec``
    is the stage's ``(tables, files)``, for :func:`execute`.

    :meth:`results` is a generator of ``(case, result)`` in the order cases end; closing it
    early (an error or Ctrl-C in the parent) stops the work it started.
    """

    def results(self, worker, todo: list, cases: Mapping, spec: tuple) -> Iterator[tuple]:
        raise NotImplementedError
