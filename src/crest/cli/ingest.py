"""``crest ingest``."""

from __future__ import annotations

from pathlib import Path
import typer

from ._app import app
from ._common import EXIT_FAILED, err, user_errors
from ._options import Out


@app.command(no_args_is_help=True)
def ingest(
    dataset: Path = typer.Argument(..., help="Dataset folder (kind tendon-tracker: crest.toml, tracker.csv or tracker/<case>.csv, tensions.csv)."),
    out: Out = None,
):
    """Read tracked disk markers and tendon tensions into shapes.parquet and tensions.parquet.

    Marker k (1-based) is the disk at disks_mm[k-1] (a disk may sit at 0.0, on the base).
    Markers may be in the tracker's own frame when \\[tracker] base_markers_mm names markers
    fixed to the base (registered onto the base frame, DIR/registration.parquet: one common
    registration for the cases whose base did not move, \\[tracker] base_fixed = true by default);
    [tracker] format = "motive" reads one OptiTrack Motive export per case, tracker/<case>.csv.
    A case missing some disk markers is fitted with the ones it has (DIR/markers.parquet says
    which); a bad row fails only its case. Bad cases go to DIR/failures.parquet (exit 1); the
    others are written. docs/tendon.md, "Your own tracker data", has the details.

    Example: crest ingest sample_data/tendon-1dof
    """
    from ..engine import output_dir
    from ..pipeline.ingest import ingest as run

    with user_errors():
        failures = run(dataset, out, log=lambda m: typer.echo(m, err=True))
    typer.echo(f"wrote {output_dir(dataset, out) / 'shapes.parquet'}")
    if failures:
        err(f"{len(failures)} case(s) failed (see failures.parquet)")
        raise typer.Exit(EXIT_FAILED)
