"""``crest stiffness``."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from ._app import app
from ._common import EXIT_FAILED, err, user_errors
from ._options import number

_POSITIVE = number(0.0, strict=True)


@app.command()
def stiffness(
    dataset: Optional[Path] = typer.Argument(None, help="A kind pcr dataset (its crest.toml gives the robot); omit for the dissertation's robot."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Output folder DIR (default DATASET/crest-out; required without DATASET)."),
    kd: List[str] = typer.Option(["500", "200", "166.7"], "--kd", help="Desired stiffness N/m; repeat for several; 500:200:1000 is diag(500, 200, 1000)."),
    beta: float = typer.Option(1.0, callback=_POSITIVE, help="Integral gain beta (eq. 2.2)."),
    alpha: float = typer.Option(1.0, callback=_POSITIVE, help="Damping alpha of the inverse kinetostatics (eq. 2.8)."),
    true_e_gpa: Optional[float] = typer.Option(None, "--true-e-gpa", callback=_POSITIVE, help="Young's modulus of the simulated true robot (default: crest.toml's)."),
    model_e_gpa: Optional[float] = typer.Option(None, "--model-e-gpa", callback=_POSITIVE, help="Young's modulus of the controller's model (default: crest.toml's)."),
    use_calibration: bool = typer.Option(False, "--use-calibration", help="Model E from DIR/calibration.parquet (crest calibrate)."),
    noise: bool = typer.Option(True, "--noise/--no-noise", help="Sensor noise of crest.toml [sensors] (dissertation: 0.5 N, 0.3 mm, 0.2 mm)."),
    seed: int = typer.Option(0, min=0, help="Seed of the sensor noise."),
    settle: int = typer.Option(8, min=1, help="Control cycles to settle after each added weight."),
    average: Optional[int] = typer.Option(None, min=1, help="Cycles whose tracker readings are averaged per weight (default 20 with noise, 1 without)."),
    quick: bool = typer.Option(False, help="Masses 0, 0.3, 0.6 kg only (a fast check)."),
):
    """Run the stiffness-control experiment of §2.3 in closed-loop simulation.

    K_d = 500, 200, 166.7 N/m; axial loads (0-0.6 kg) in the nominal and the
    4 cm-translated pose, transverse loads (0-0.6 kg, 195 deg) in those and a
    bent pose; beta = 1.  Writes DIR/stiffness.parquet (force-displacement),
    DIR/stiffness_fit.parquet (fitted stiffness and error per series) and
    DIR/stiffness.png (Fig. 2.6 style).

    Example: crest stiffness --out results/          (the dissertation's robot)
             crest stiffness my-pcr --true-e-gpa 186 --no-noise
    """
    from ..engine import output_dir
    from ..pipeline.stiffness import StiffnessOptions, parse_kd, stiffness_experiment

    if dataset is None and out is None:
        raise typer.BadParameter("required when DATASET is not given", param_hint="'--out'")
    for k in kd:
        try:
            parse_kd(k)
        except ValueError as e:
            raise typer.BadParameter(str(e), param_hint="'--kd'") from None
    if use_calibration and model_e_gpa is not None:
        raise typer.BadParameter("give --model-e-gpa or --use-calibration, not both", param_hint="'--model-e-gpa' / '--use-calibration'")
    opts = StiffnessOptions(
        kd=tuple(kd), beta=beta, alpha=alpha, true_e_gpa=true_e_gpa, model_e_gpa=model_e_gpa, use_calibration=use_calibration,
        noise=noise, seed=seed, settle=settle, average=average, quick=quick,
    )
    with user_errors():
        _, fits, failures = stiffness_experiment(dataset, out, opts, log=lambda m: typer.echo(m, err=True))
    d = output_dir(dataset, out)
    typer.echo(f"wrote {d / 'stiffness.parquet'}, {d / 'stiffness_fit.parquet'}, {d / 'stiffness.png'}")
    if len(fits):
        worst = fits.loc[fits["error_percent"].abs().idxmax()]
        typer.echo(f"{len(fits)} series; largest stiffness error {worst['error_percent']:+.2f} % ({worst['case']})")
    if failures:
        err(f"{len(failures)} series failed (see failures.parquet)")
        raise typer.Exit(EXIT_FAILED)
