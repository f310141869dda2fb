"""Progress and messages of a stage run: the verbosity levels, :class:`Reporter`, case lines.

Every line is printed on stderr (a rich bar on a terminal, plain lines otherwise) when the
verbosity asks for it, and always logged to ``crest.<stage>`` at :data:`LOG_LEVELS`.
"""

from __future__ import annotations

import logging
import os
import sys
import time

from ..schemas import CrestInputError, check_case_id
from ..schemas._errors import printable

#: verbosity: errors only, progress/failures/summary, a line per case
QUIET, NORMAL, VERBOSE = 0, 1, 2

#: the :mod:`logging` level of a line shown from verbosity QUIET (failures), NORMAL, VERBOSE (details) on
LOG_LEVELS = {QUIET: logging.WARNING, NORMAL: logging.INFO, VERBOSE: logging.DEBUG}
# a library's logger: silent until the application configures logging (the CLI prints instead)
logging.getLogger("crest").addHandler(logging.NullHandler())


class Reporter:
    """Progress on stderr: a rich bar on a terminal, plain lines otherwise.

    Every line, whatever the verbosity, also goes to the logger ``crest.<stage>`` at
    :data:`LOG_LEVELS` of its verbosity, for Python users (``logging.basicConfig(level=logging.INFO)``).
    """

    def __init__(self, stage: str, total: int, verbosity: int, stream=None):
        self.stage, self.total, self.verbosity = stage, total, verbosity
        self.logger = logging.getLogger(f"crest.{stage}")
        self.stream = stream if stream is not None else sys.stderr
        self.done = 0
        self.t0 = time.perf_counter()
        self._last = self.t0
        self._bar = None
        tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        if tty and verbosity >= NORMAL and total > 0 and os.environ.get("TERM") != "dumb":
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeRemainingColumn,
            )

            self._bar = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[rate]}"),
                TextColumn("ETA"),
                TimeRemainingColumn(),
                console=Console(file=self.stream),
                transient=False,
            )
            self._task = self._bar.add_task(stage, total=total, rate="")
            self._bar.start()

    def line(self, msg: str, level: int = NORMAL) -> None:
        """Log ``msg``; print it when the verbosity is at least ``level``."""
        self.logger.log(LOG_LEVELS.get(level, logging.DEBUG), msg)
        if self.verbosity < level:
            return
        if self._bar is not None:
            self._bar.console.print(msg, markup=False, highlight=False, emoji=False)
        else:
            print(msg, file=self.stream, flush=True)

    def case(self, case: str, msg: str, level: int = NORMAL) -> None:
        """A line about one case: ``stage: case: msg``."""
        self.line(f"{self.stage}: {show_case(case)}: {msg}", level)

    def advance(self) -> None:
        """One more case done: the bar, or a plain line every 2 s and at the end."""
        self.done += 1
        now = time.perf_counter()
        rate = self.done / max(now - self.t0, 1e-9)
        if self._bar is not None:
            self._bar.update(self._task, advance=1, rate=f"{rate:.2f} cases/s")
        elif self.verbosity >= NORMAL and (now - self._last > 2.0 or self.done == self.total):
            self._last = now
            eta = (self.total - self.done) / rate
            self.line(f"{self.stage}: {self.done}/{self.total} cases ({rate:.2f} cases/s, ETA {eta:.0f} s)")

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()
            self._bar = None


def show_case(case: str) -> str:
    """A case id for a terminal line: as is when it is a safe id, else escaped."""
    try:
        return check_case_id(case, None)
    except CrestInputError:
        return f"'{printable(case, collapse=False)}'"  # the same for a raw id and one already escaped


def one_line(x) -> str:
    """A message on one line, control characters escaped (it is printed and stored)."""
    return printable(x) or type(x).__name__


def normal_failures(failures) -> list:
    """``[(case, reason)]`` as stored: the case escaped but not collapsed, the reason on one line."""
    return [(printable(c, collapse=False), printable(r)) for c, r in failures]


def describe_backend(jobs: int, scheduler) -> str:
    """How the cases run, for the progress line and the manifest (``serial``, ``2 processes``, ``dask ADDR``)."""
    if scheduler:
        return f"dask {scheduler}"
    return f"{jobs} processes" if jobs > 1 else "serial"
