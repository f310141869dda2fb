"""``crest estimate``."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from ._app import app
from ._common import EXIT_FAILED, err, user_errors
from ._options import Force, Jobs, Out, Quiet, Scheduler, Verbose, engine_options, finish


def _n_loads(value: Optional[str]):
    if value is None or value == "auto":
        return value
    try:
        k = int(value)
    except ValueError:
        raise typer.BadParameter(f"must be a non-negative integer or auto, got {value!r}") from None
    if k < 0:
        raise typer.BadParameter(f"must be a non-negative integer or auto, got {value!r}")
    return k


@app.command(no_args_is_help=True)
def estimate(
    dataset: Path = typer.Argument(..., help="Dataset folder (kind rod-image: crest.toml, images/)."),
    out: Out = None,
    method: Optional[str] = typer.Option(None, "--method", "-m", help="fourier | dirac | gaussian (default: crest.toml \\[estimate] method, else dirac)."),
    n_loads: Optional[str] = typer.Option(None, "--n-loads", "-k", help="Number of loads K, or auto (BIC). Default: cases.csv n_loads, else crest.toml."),
    solver: Optional[str] = typer.Option(None, "--solver", help="lm (Levenberg-Marquardt) | ekf (iterated EKF, eq. 4.2). Default: lm for rods, ekf for tendon robots."),
    fourier_terms: Optional[int] = typer.Option(None, "--fourier-terms", min=1, help="Fourier series terms N (default 21)."),
    force: Force = False,
    jobs: Jobs = 1,
    scheduler: Scheduler = None,
    quiet: Quiet = False,
    verbose: Verbose = False,
):
    """Estimate the loads that bent each rod from its shape, with 1-sigma uncertainty.

    Fits the Cosserat rod model to DIR/shapes.parquet (running crest segment first
    if needed) and writes DIR/estimates.parquet (one row per load plus load 0, the
    resultant at the base), DIR/fits.parquet (fitted centreline) and, for fourier
    and gaussian, DIR/distribution.parquet. Cases that fail or do not converge go
    to DIR/failures.parquet (exit 1); the others are still written.

    A rerun recomputes only the cases whose shape, K or settings changed.

    Example: crest estimate sample_data/rod-200 --method dirac --n-loads auto --jobs 2
    """
    from ..pipeline._io import output_dir
    from ..pipeline.estimate import estimate as run

    k = _n_loads(n_loads)
    opts = engine_options(force, jobs, scheduler, quiet, verbose)
    with user_errors():
        result = run(dataset, out, method=method, n_loads=k, solver=solver, fourier_terms=fourier_terms, log=lambda m: typer.echo(m, err=True), **opts)
    if isinstance(result, tuple):  # kinds whose estimate is not on the engine return (table, failures)
        _, failures = result
        typer.echo(f"wrote {output_dir(dataset, out) / 'estimates.parquet'}")
        if failures:
            err(f"{len(failures)} case(s) failed or did not converge (see failures.parquet)")
            raise typer.Exit(EXIT_FAILED)
        return
    if not quiet:
        est = result.read("estimates")
        typer.echo(f"wrote {result.outputs['estimates']} ({est['case'].nunique()} case(s))")
    finish(result)
