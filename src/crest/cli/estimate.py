"""``crest estimate``."""

from __future__ import annotations

from pathlib import Path

import typer

from ._app import app
from ._common import EXIT_FAILED, err, user_errors
from ._options import FourierTerms, Force, Jobs, Method, NLoads, Out, Quiet, Scheduler, Solver, Verbose, engine_options, finish, value


@app.command(no_args_is_help=True)
def estimate(
    dataset: Path = typer.Argument(..., help="Dataset folder (kind rod-image: crest.toml, images/)."),
    out: Out = None,
    method: Method = None,
    n_loads: NLoads = None,
    solver: Solver = None,
    fourier_terms: FourierTerms = None,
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
    from ..engine import output_dir
    from ..pipeline.estimate import estimate as run

    opts = engine_options(force, jobs, scheduler, quiet, verbose)
    with user_errors():
        result = run(dataset, out, method=value(method), n_loads=n_loads, solver=value(solver), fourier_terms=fourier_terms, log=lambda m: typer.echo(m, err=True), **opts)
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
