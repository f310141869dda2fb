"""``crest segment``."""

from __future__ import annotations

from pathlib import Path

import typer

from ._app import app
from ._common import EXIT_FAILED, err, user_errors


@app.command(no_args_is_help=True)
def segment(
    dataset: Path = typer.Argument(..., help="Dataset folder (kind rod-image): crest.toml and images/<case>.png|jpg|tif|bmp."),
    out: Path = typer.Option(None, "--out", "-o", help="Output folder DIR (default DATASET/crest-out)."),
    spacing_mm: float = typer.Option(
        None,
        "--spacing-mm",
        help="Arc-length spacing of the points in mm (default: 13.75 px in the image, the dissertation's window step: "
        "98 points on a 200 mm rod at 0.15 mm/px).",
    ),
    overlays: bool = typer.Option(True, "--overlays/--no-overlays", help="Write the QA pictures DIR/segment/<case>.png."),
):
    r"""Find the rod's centreline in each image: sub-pixel points with arc lengths, in mm in the base frame.

    Thresholds the paint in HSV (\[segment] hsv_low/hsv_high in crest.toml), follows the rod with a
    sliding window from \[camera] base_px along base_direction_deg to the tip, refines every point
    across the rod to a fraction of a pixel, and writes DIR/shapes.parquet (case, point, s_mm, x_mm,
    y_mm, z_mm; the first point at the base, the last at the tip) and DIR/segment/<case>.png.
    Images that cannot be segmented are listed in DIR/failures.parquet; the others are still done.

    Example: crest segment bench/ --spacing-mm 2
    """
    from ..pipeline._io import output_dir
    from ..pipeline.segment import segment as run

    if spacing_mm is not None and not spacing_mm > 0:
        raise typer.BadParameter("must be a positive number of millimetres", param_hint="--spacing-mm")
    with user_errors():
        shapes, failures = run(dataset, out, spacing_mm=spacing_mm, overlays=overlays, log=lambda m: typer.echo(m, err=True))
    n = shapes["case"].nunique()
    typer.echo(f"wrote {output_dir(dataset, out) / 'shapes.parquet'} ({n} case(s), {len(shapes)} points)")
    if failures:
        err(f"{len(failures)} case(s) failed; see {output_dir(dataset, out) / 'failures.parquet'}")
        raise typer.Exit(EXIT_FAILED)
