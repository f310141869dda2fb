"""``crest simulate``."""

from __future__ import annotations

from pathlib import Path

import typer

from ._app import app
from ._common import EXIT_FAILED, err, user_errors
from ._options import number

_SIGMA = number(0.0)  # a noise level, blur or gradient: finite, >= 0


@app.command(no_args_is_help=True)
def simulate(
    loads: Path = typer.Argument(..., help="LOADS.csv: columns case, load, s_mm, fx_N, fy_N (local normal-plane components)."),
    config: Path = typer.Option(..., "--config", "-c", help="crest.toml describing the rod and camera (kind rod-image) or the tendon robot (kind tendon-tracker; reads tensions.csv beside LOADS.csv)."),
    out: Path = typer.Option(..., "--out", "-o", help="Dataset folder to create."),
    noise: float = typer.Option(3.0, callback=_SIGMA, help="Sensor noise, grey levels (1 sigma)."),
    blur_px: float = typer.Option(0.0, "--blur-px", callback=_SIGMA, help="Gaussian blur sigma in pixels (defocus)."),
    light_gradient: float = typer.Option(0.35, "--light-gradient", callback=_SIGMA, help="Relative illumination change across the frame."),
    jpeg_quality: int = typer.Option(0, "--jpeg-quality", min=0, max=100, help="Write JPEG at this quality (1-100) instead of PNG; 0 = PNG."),
    distractor: bool = typer.Option(False, help="Add a green object away from the rod."),
    seed: int = typer.Option(0, min=0, help="Seed of the image noise (results are reproducible)."),
    tracker_noise_mm: float = typer.Option(0.2, "--tracker-noise-mm", callback=_SIGMA, help="Kind tendon-tracker: marker noise, mm (1 sigma)."),
    tension_noise_n: float = typer.Option(0.05, "--tension-noise-N", callback=_SIGMA, help="Kind tendon-tracker: tension noise, N (1 sigma)."),
    overwrite: bool = typer.Option(False, help="Replace OUT if it exists."),
):
    """Make a synthetic dataset with known truth: solve each case, render camera images.

    Writes OUT/crest.toml, cases.csv, truth.csv, true_shapes.parquet and
    images/<case>.png (1920x1080, placed by the camera convention of the contract).
    With a \\[simulate.camera] section (docs/own-data.md): through a tilted,
    distorting camera, with the chessboard views and plane board to calibrate it.

    Example: crest simulate loads.csv --config crest.toml --out bench/
    """
    from ..pipeline.simulate import simulate as run
    from ..synth import RenderOptions

    opts = RenderOptions(noise=noise, blur_px=blur_px, light_gradient=light_gradient, distractor=distractor, jpeg_quality=jpeg_quality or None)
    with user_errors():
        failures = run(loads, config, out, options=opts, seed=seed, overwrite=overwrite, log=lambda m: typer.echo(m, err=True), tracker_noise_mm=tracker_noise_mm, tension_noise_N=tension_noise_n)
    typer.echo(f"wrote {out}")
    if failures:
        err(f"{len(failures)} case(s) failed")
        raise typer.Exit(EXIT_FAILED)
