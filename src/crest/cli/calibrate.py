"""``crest calibrate``."""

from __future__ import annotations

from pathlib import Path
import typer

from ._app import app
from ._common import EXIT_FAILED, err, user_errors
from ._options import Out


@app.command(no_args_is_help=True)
def calibrate(
    dataset: Path = typer.Argument(..., help="Dataset folder: role = calibration cases in cases.csv (tendon-tracker), calibration.csv (pcr) or a real camera's chessboards (rod-image, contract 2)."),
    out: Out = None,
):
    """Fit the model parameters a kind needs from its calibration cases.

    Kind tendon-tracker: the backbone's linear density rho (eq. 4.9), fitted to
    all role = calibration (gravity-only) poses at once, with its 1-sigma error.
    Writes DIR/calibration.parquet (parameter, value, std, unit); crest estimate
    uses it when crest.toml gives no linear_density_kg_per_m.

    Kind pcr: Young's modulus E of the rods from calibration.csv (known loads
    on the plate, measured deflections), by bounded scalar minimisation like
    fminbnd, with its 1-sigma error (see docs/pcr.md); crest stiffness
    --use-calibration uses it.

    Kind rod-image with a real camera (contract 2: \\[camera] intrinsics or
    calibration_images, \\[camera.plane]): the lens (cv2.calibrateCamera on the
    chessboard views) and the homography to mm in the rod's plane; writes
    DIR/calibration.parquet, DIR/camera.yml and DIR/calibrate/camera.png (see
    docs/own-data.md); crest segment and crest run use it.

    Example: crest calibrate sample_data/tendon-1dof
             crest calibrate my-pcr-data --out results/
    """
    from ..engine import output_dir
    from ..pipeline.calibrate import calibrate as run

    with user_errors():
        _, failures = run(dataset, out, log=lambda m: typer.echo(m, err=True))
    typer.echo(f"wrote {output_dir(dataset, out) / 'calibration.parquet'}")
    if failures:
        err(f"{len(failures)} problem(s) (see failures.parquet)")
        raise typer.Exit(EXIT_FAILED)
