"""``crest run``."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from ._app import app
from ._common import EXIT_FAILED, err, user_errors
from ._options import Force, Jobs, Out, Quiet, Scheduler, Verbose, engine_options


@app.command(no_args_is_help=True)
def run(
    dataset: Path = typer.Argument(..., help="Dataset folder with a crest.toml."),
    out: Out = None,
    method: Optional[str] = typer.Option(None, "--method", "-m", help="estimate: fourier | dirac | gaussian (default: from crest.toml)."),
    n_loads: Optional[str] = typer.Option(None, "--n-loads", "-k", help="estimate: number of loads K, or auto (default: cases.csv, else crest.toml)."),
    fourier_terms: Optional[int] = typer.Option(None, "--fourier-terms", min=1, help="estimate: Fourier series terms N."),
    spacing_mm: Optional[float] = typer.Option(None, "--spacing-mm", help="segment: arc-length spacing of the centreline points, mm."),
    force: Force = False,
    jobs: Jobs = 1,
    scheduler: Scheduler = None,
    quiet: Quiet = False,
    verbose: Verbose = False,
):
    """Run every stage that applies to the dataset, in order, reusing what is up to date.

    rod-image: segment, estimate, report. tendon-tracker: ingest, calibrate (when cases.csv has calibration cases), estimate, report. Each stage reads the previous stages' outputs from DIR; cases whose inputs and settings did not change are not recomputed (DIR/manifest.json records what each stage did). Failed cases are listed in DIR/failures.parquet (exit 1); the others are still processed.

    Example: crest run sample_data/rod-200 --method fourier --jobs 2
    """
    from ..pipeline.run import run as run_all

    if spacing_mm is not None and not spacing_mm > 0:
        raise typer.BadParameter("must be a positive number of millimetres", param_hint="--spacing-mm")
    k = n_loads
    if n_loads is not None and n_loads != "auto":
        try:
            k = int(n_loads)
        except ValueError:
            raise typer.BadParameter(f"must be a non-negative integer or auto, got {n_loads!r}", param_hint="--n-loads") from None
        if k < 0:
            raise typer.BadParameter(f"must be a non-negative integer or auto, got {n_loads!r}", param_hint="--n-loads")
    eng = engine_options(force, jobs, scheduler, quiet, verbose)
    with user_errors():
        runs = run_all(dataset, out, echo=lambda m: typer.echo(m, err=True), method=method, n_loads=k, fourier_terms=fourier_terms, spacing_mm=spacing_mm, **eng)
    n = sum(len(r.failures) for r in runs)
    if not quiet:
        parts = [f"{r.name} {r.elapsed:.2f} s" + ("" if r.computed is None else f" ({r.computed} computed)") for r in runs]
        typer.echo("ran " + ", ".join(parts))
    if n:
        err(f"{n} case failure(s) (see failures.parquet)")
        raise typer.Exit(EXIT_FAILED)
