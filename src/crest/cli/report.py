"""``crest report``."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

import typer

from ._app import app
from ._common import EXIT_FAILED, err, user_errors


@app.command(no_args_is_help=True)
def report(
    dataset: Path = typer.Argument(..., help="Dataset folder (with crest.toml)."),
    out: Path = typer.Option(None, "--out", "-o", help="DIR with the intermediates (default DATASET/crest-out); the report goes to DIR/report/."),
    jobs: int = typer.Option(1, "--jobs", "-j", min=1, help="Processes rendering the figures."),
):
    """Write an HTML report of whatever results exist: tables, per-case figures, failures.

    Reads DIR/estimates.parquet (and shapes, fits, distribution, calibration and failures where present; truth.csv and cases.csv from the dataset) and writes DIR/report/index.html with PNG figures and a CSV of every table beside it. The page opens offline from disk. Exits 1 if the dataset has failed cases (they are listed in the report).

    Example: crest report sample_data/rod-200
    """
    from ..pipeline.report import report as run

    with user_errors():
        res = run(dataset, out, jobs=jobs, command=shlex.join(["crest", *sys.argv[1:]]))  # the footer names the command
    typer.echo(f"wrote {res.index} ({res.n_cases} case(s))")
    if res.n_failures:
        err(f"{res.n_failures} failure(s) listed in the report")
        raise typer.Exit(EXIT_FAILED)
