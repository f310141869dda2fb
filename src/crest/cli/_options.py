"""Options shared by the stage commands, and the runner's result as an exit code.

Use them as ``Annotated`` parameter types so every stage spells and documents them the same way::

    from ._options import Force, Jobs, Out, Quiet, Scheduler, Verbose, engine_options, finish

    @app.command(no_args_is_help=True)
    def segment(dataset: Path = typer.Argument(...), out: Out = None, force: Force = False,
                jobs: Jobs = 1, scheduler: Scheduler = None, quiet: Quiet = False, verbose: Verbose = False):
        with user_errors():
            result = run(dataset, out, **engine_options(force, jobs, scheduler, quiet, verbose))
        finish(result)

Every value is checked while the command line is parsed, so a bad one is a usage error: exit 2
with click's usage message, the same for every command.  Options with a fixed set of values are
:class:`enum.Enum` choices; numbers go through :func:`number`; ``--n-loads`` through
:func:`n_loads`.  The stage options (``Method``, ``NLoads``, ``Solver``, ``FourierTerms``,
``SpacingMm``, ``Overlays``) are used by their stage's command and by ``crest run`` alike
(``crest run`` groups them by stage with :func:`in_panel`).
"""

from __future__ import annotations

import copy
import math
import os
from enum import Enum
from pathlib import Path
from typing import Annotated, Optional, get_args

import typer

from ._common import EXIT_FAILED, EXIT_OK, err


# --------------------------------------------------------------------------- choices and checked values
# (spelled out, not imported from crest.estimation, so that `crest --help` stays light;
# tests/cli checks they equal crest.estimation.METHODS / SOLVERS)


class MethodChoice(str, Enum):
    """``--method``: the load model of the rod estimate."""

    fourier = "fourier"
    dirac = "dirac"
    gaussian = "gaussian"


class SolverChoice(str, Enum):
    """``--solver``: the estimator."""

    lm = "lm"
    ekf = "ekf"


def value(choice):
    """The plain string of an Enum choice (None stays None): what the pipeline takes."""
    return choice.value if isinstance(choice, Enum) else choice


def number(low: float | None = None, *, strict: bool = False, what: str | None = None):
    """A typer callback that accepts only finite floats (``>= low``, or ``> low`` when ``strict``).

    ``nan`` and ``inf`` are usage errors like any other bad value.  None (option not given) passes.
    """
    if what is None:
        what = "a finite number" + ("" if low is None else f" {'>' if strict else '>='} {low:g}")

    def check(x: Optional[float]):
        if x is None:
            return x
        if not math.isfinite(x) or (low is not None and (x <= low if strict else x < low)):
            raise typer.BadParameter(f"must be {what}, got {x!r}")
        return x

    return check


def n_loads(text: Optional[str]):
    """``--n-loads``: an integer from 0 to ``N_LOADS_MAX`` (10) or ``auto`` (None: not given)."""
    from ..schemas._config import N_LOADS_MAX

    if text is None or text == "auto":
        return text
    try:
        k = int(text)
    except ValueError:
        k = -1
    if not 0 <= k <= N_LOADS_MAX:
        raise typer.BadParameter(f"must be an integer from 0 to {N_LOADS_MAX} or auto, got {text!r}")
    return k


def in_panel(option, panel: str):
    """``option`` (an ``Annotated[type, typer.Option(...)]``) shown under ``panel`` in ``--help``."""
    typ, info = get_args(option)
    info = copy.copy(info)
    info.rich_help_panel = panel
    return Annotated[typ, info]

Out = Annotated[Optional[Path], typer.Option("--out", "-o", help="Output folder DIR (default DATASET/crest-out).", show_default=False)]
Force = Annotated[bool, typer.Option("--force", help="Recompute every case, ignoring the results cached in DIR.")]
Jobs = Annotated[
    int,
    typer.Option("--jobs", "-j", help="Worker processes for the cases (0 = one per CPU). Results are identical to a serial run.", min=0),
]
def scheduler_address(text: Optional[str]):
    """``--scheduler``: a dask scheduler address (a malformed one is a usage error, not a 20 s hang)."""
    if text is None:
        return text
    from ..engine import check_scheduler

    try:
        return check_scheduler(text)
    except ValueError as e:
        raise typer.BadParameter(str(e)) from None


Scheduler = Annotated[
    Optional[str],
    typer.Option(
        "--scheduler",
        help="Send the cases to a running dask.distributed cluster at this address (tcp://host:8786); needs crest\\[dask].",
        show_default=False,
        callback=scheduler_address,
    ),
]
Quiet = Annotated[bool, typer.Option("--quiet", "-q", help="Print only failures and errors.")]
Verbose = Annotated[bool, typer.Option("--verbose", "-v", help="Print a line for every case.")]

# the stage options: one spelling for the stage's command and for `crest run`
Method = Annotated[
    Optional[MethodChoice],
    typer.Option("--method", "-m", help="The load model (default: crest.toml \\[estimate] method, else dirac).", show_default=False),
]
NLoads = Annotated[
    Optional[str],
    typer.Option(
        "--n-loads", "-k", metavar="K|auto", callback=n_loads, show_default=False,
        help="Number of loads K, or auto (BIC). Default: cases.csv n_loads, else crest.toml.",
    ),
]
Solver = Annotated[
    Optional[SolverChoice],
    typer.Option(
        "--solver", show_default=False,
        help="lm (Levenberg-Marquardt) or ekf (iterated EKF, eq. 4.2). Default: lm for rods, ekf for tendon robots.",
    ),
]
FourierTerms = Annotated[Optional[int], typer.Option("--fourier-terms", min=1, max=101, help="Fourier series terms N (default 21, at most 101).", show_default=False)]
SpacingMm = Annotated[
    Optional[float],
    typer.Option(
        "--spacing-mm", callback=number(0.0, strict=True), show_default=False,
        help="Arc-length spacing of the centreline points in mm (default: 13.75 px in the image, the dissertation's "
        "window step: 98 points on a 200 mm rod at 0.15 mm/px).",
    ),
]
Overlays = Annotated[Optional[bool], typer.Option("--overlays/--no-overlays", help="Write the QA pictures DIR/segment/<case>.png (default: on).", show_default=False)]


def engine_options(force: bool = False, jobs: int = 1, scheduler: Optional[str] = None, quiet: bool = False, verbose: bool = False) -> dict:
    """The shared flags as keyword arguments of a stage function / :func:`crest.engine.run_stage`.

    Raises a usage error (exit 2) for contradictory flags.
    """
    from ..engine import NORMAL, QUIET, VERBOSE

    if quiet and verbose:
        raise typer.BadParameter("--quiet and --verbose exclude each other", param_hint="'--quiet' / '--verbose'")
    if scheduler is not None and jobs not in (0, 1):
        raise typer.BadParameter("give --jobs or --scheduler, not both (the cluster decides the parallelism)", param_hint="'--jobs' / '--scheduler'")
    if jobs == 0:
        jobs = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    verbosity = QUIET if quiet else VERBOSE if verbose else NORMAL
    return {"force": force, "jobs": jobs, "scheduler": scheduler, "verbosity": verbosity}


def exit_code(results) -> int:
    """0 when every case of every result succeeded, else 1.

    ``results``: a :class:`~crest.engine.StageResult`, a list of ``(case, reason)``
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
