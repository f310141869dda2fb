"""dask.distributed executor (``--scheduler ADDR``): each case a task on the cluster."""

from __future__ import annotations

import re
import time

from ...schemas import CrestInputError
from .._digest import digest_bytes
from .._progress import one_line
from ._base import Executor, execute

#: what ``--scheduler`` accepts: ``[tcp|tls|ws|wss|ucx://]HOST:PORT`` (IPv6 in brackets) or ``inproc://...``
_SCHEDULER_RE = re.compile(r"^(?:(?:tcp|tls|ws|wss|ucx)://)?(?:\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.\-]+):\d{1,5}$|^inproc://\S+$")


def check_scheduler(address: str) -> str:
    """``address`` if it is a dask.distributed scheduler address, else ``ValueError`` (a malformed
    one, e.g. ``garbage://::``, would otherwise make dask hang 20 s and print an ignored error)."""
    if not isinstance(address, str) or not _SCHEDULER_RE.match(address.strip()):
        raise ValueError(f"not a scheduler address (tcp://HOST:PORT, e.g. tcp://10.0.0.5:8786), got {address!r}")
    return address.strip()


class DaskExecutor(Executor):
    """The cases as tasks of the dask.distributed scheduler at ``scheduler``; ``stage`` names them."""

    def __init__(self, scheduler: str, stage: str):
        self.scheduler, self.stage = scheduler, stage

    def results(self, worker, todo, cases, spec):
        try:
            scheduler = check_scheduler(self.scheduler)
        except ValueError as e:
            raise CrestInputError(None, f"--scheduler: {e}") from None
        try:
            from distributed import Client, as_completed
        except ImportError:
            raise CrestInputError(None, "--scheduler needs dask.distributed: pip install 'crest-continuum[dask]'") from None
        try:
            client = Client(scheduler, timeout="10s", set_as_default=False)
        except (OSError, TimeoutError, ValueError) as e:
            raise CrestInputError(None, f"--scheduler {scheduler}: cannot connect: {one_line(e)}") from None
        ctx = client.as_current()  # as_completed looks the client up
        ctx.__enter__()
        try:
            futures = {}
            for c in todo:
                f = client.submit(execute, worker, cases[c].payload, c, spec, key=f"crest-{self.stage}-{digest_bytes(c)[:16]}-{time.time_ns()}", pure=False)
                futures[f] = c
            for fut in as_completed(list(futures)):
                c = futures[fut]
                try:
                    yield c, fut.result()
                except Exception as e:  # the worker died or the cluster lost the task
                    yield c, ("error", f"internal error: dask: {type(e).__name__}: {one_line(e)}", None, 0.0)
        finally:
            ctx.__exit__(None, None, None)
            client.close()
