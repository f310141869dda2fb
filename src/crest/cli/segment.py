"""``crest segment``."""

from __future__ import annotations

from pathlib import Path

import typer

from ._app import app
from ._common import user_errors
from ._options import Force, Jobs, Out, Overlays, Quiet, Scheduler, SpacingMm, Verbose, engine_options, finish


@app.command(no_args_is_help=True)
def segment(
    dataset: Path = typer.Argument(..., help="Dataset folder (kind rod-image): crest.toml and images/<case>.png|jpg|tif|bmp."),
    out: Out = None,
    spacing_mm: SpacingMm = None,
    overlays: Overlays = True,
    force: Force = False,
    jobs: Jobs = 1,
    scheduler: Scheduler = None,
    quiet: Quiet = False,
    verbose: Verbose = False,
):
    r"""Find the rod's centreline in each image: sub-pixel points with arc lengths, in mm in the base frame.

    Thresholds the paint in HSV (\[segment] hsv_low/hsv_high in crest.toml), follows the rod with a
    sliding window from \[camera] base_px along base_direction_deg to the tip, refines every point
    across the rod to a fraction of a pixel, and writes DIR/shapes.parquet (case, point, s_mm, x_mm,
    y_mm, z_mm; the first point at the base, the last at the tip) and DIR/segment/<case>.png.
    Images that cannot be segmented are listed in DIR/failures.parquet; the others are still done.
    A rerun recomputes only the images or settings that changed.

    Example: crest segment bench/ --spacing-mm 2 --jobs 2
    """
    from ..pipeline.segment import segment as run

    opts = engine_options(force, jobs, scheduler, quiet, verbose)
    with user_errors():
        result = run(dataset, out, spacing_mm=spacing_mm, overlays=overlays, **opts)
    if not quiet:
        shapes = result.read("shapes")
        typer.echo(f"wrote {result.outputs['shapes']} ({shapes['case'].nunique()} case(s), {len(shapes)} points)")
    finish(result)
