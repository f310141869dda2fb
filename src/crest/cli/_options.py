"""Options shared by the stage commands, and the runner's result as an exit code.

Use them as ``Annotated`` parameter types so every stage spells and documents them the same way::

    from ._options import Force, Jobs, Out, Quiet, Scheduler, Verbose, engine_options, finish

    @app.command(no_args_is_help=True)
    def segment(dataset: Path = typer.Argument(...), out: Out = None, force: Force = False,
                jobs: Jobs = 1, scheduler: Scheduler = None, quiet: Quiet = False, verbose: Verbose = False):
        with user_errors():
            result = run(dataset, out, **engine_options(force, jobs, scheduler, quiet, verbose))
        finish(result)
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated, Optional

import typer

from ._common import EXIT_FAILED, EXIT_OK, err

Out = Annotated[Optional[Path], typer.Option("--out", "-o", help="Output folder DIR (default DATASET/crest-out).", show_default=False)]
Force = Annotated[bool, typer.Option("--force", help="Recompute every case, ignoring the results cached in DIR.")]
Jobs = Annotated[
    int,
    typer.Option("--jobs", "-j", help="Worker processes for the cases (0 = one per CPU). Results are identical to a serial run.", min=0),
]
Scheduler = Annotated[
    Optional[str],
    typer.Option(
        "--scheduler",
        help="Send the cases to a running dask.distributed cluster at this address (tcp://host:8786); needs crest\\[dask].",
        show_default=False,
    ),
]
Quiet = Annotated[bool, typer.Option("--quiet", "-q", help="Print only failures and errors.")]
Verbose = Annotated[bool, typer.Option("--verbose", "-v", help="Print a line for every case.")]


def engine_options(force: bool = False, jobs: int = 1, scheduler: Optional[str] = None, quiet: bool = False, verbose: bool = False) -> dict:
    """The shared flags as keyword arguments of a stage function / :func:`crest.pipeline._runner.run_stage`.

    Raises a usage error (exit 2) for contradictory flags.
    """
    from ..pipeline._runner import NORMAL, QUIET, VERBOSE

    if quiet and verbose:
        raise typer.BadParameter("--quiet and --verbose exclude each other", param_hint="--quiet/--verbose")
    if scheduler is not None and jobs not in (0, 1):
        raise typer.BadParameter("give --jobs or --scheduler, not both (the cluster decides the parallelism)", param_hint="--scheduler")
    if jobs == 0:
        jobs = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    verbosity = QUIET if quiet else VERBOSE if verbose else NORMAL
    return {"force": force, "jobs": jobs, "scheduler": scheduler, "verbosity": verbosity}


def exit_code(results) -> int:
    """0 when every case of every result succeeded, else 1.

    ``results``: a :class:`~crest.pipeline._runner.StageResult`, a list of ``(case, reason)``
    failures, or a list/tuple of StageResults.
    """
    if results is None:
        return EXIT_OK
    if hasattr(results, "exit_code"):
        return results.exit_code
    results = list(results)
    if results and all(hasattr(r, "exit_code") for r in results):
        return max(r.exit_code for r in results)
    return EXIT_FAILED if results else EXIT_OK


def finish(results, *, what: str = "case(s) failed (see DIR/failures.parquet)") -> None:
    """End a command: exit 1 with a summary line when anything failed, else return."""
    code = exit_code(results)
    if code != EXIT_OK:
        n = _n_failures(results)
        err(f"{n} {what}" if n else "some cases failed")
        raise typer.Exit(code)


def _n_failures(results) -> int:
    if hasattr(results, "failures"):
        return len(results.failures)
    results = list(results)
    if results and all(hasattr(r, "failures") for r in results):
        return sum(len(r.failures) for r in results)
    return len(results)
