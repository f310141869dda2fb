"""``crest run``."""

from __future__ import annotations

from pathlib import Path

import typer

from ._app import app
from ._common import EXIT_FAILED, err, user_errors
from ._options import FourierTerms, Force, Jobs, Method, NLoads, Out, Overlays, Quiet, Scheduler, Solver, SpacingMm, Verbose, engine_options, in_panel, value

# every stage's own options (see crest.pipeline.run.STAGES: Stage.options), grouped by stage in --help;
# tests/cli checks that each stage command's options are here
_SEG, _EST = "segment options", "estimate options"
SegSpacing, SegOverlays = in_panel(SpacingMm, _SEG), in_panel(Overlays, _SEG)
EstMethod, EstNLoads, EstSolver, EstTerms = (in_panel(o, _EST) for o in (Method, NLoads, Solver, FourierTerms))


@app.command(no_args_is_help=True)
def run(
    dataset: Path = typer.Argument(..., help="Dataset folder with a crest.toml."),
    out: Out = None,
    spacing_mm: SegSpacing = None,
    overlays: SegOverlays = None,
    method: EstMethod = None,
    n_loads: EstNLoads = None,
    solver: EstSolver = None,
    fourier_terms: EstTerms = None,
    force: Force = False,
    jobs: Jobs = 1,
    scheduler: Scheduler = None,
    quiet: Quiet = False,
    verbose: Verbose = False,
):
    """Run every stage that applies to the dataset, in order, reusing what is up to date.

    rod-image: segment, estimate, report. tendon-tracker: ingest, calibrate (when cases.csv has calibration cases), estimate, report. Every stage's options are accepted and go to the stages that take them (--jobs also to the report's figures). Each stage reads the previous stages' outputs from DIR; cases whose inputs and settings did not change are not recomputed (DIR/manifest.json records what each stage did). Failed cases are listed in DIR/failures.parquet (exit 1); the others are still processed. The last line is the report's path (not with --quiet).

    Example: crest run sample_data/rod-200 --method fourier --jobs 2
    """
    from ..engine import output_dir
    from ..pipeline.run import run as run_all

    eng = engine_options(force, jobs, scheduler, quiet, verbose)
    stage_options = {"spacing_mm": spacing_mm, "overlays": overlays, "method": value(method), "n_loads": n_loads, "solver": value(solver), "fourier_terms": fourier_terms}
    with user_errors():
        runs = run_all(dataset, out, echo=lambda m: typer.echo(m, err=True), **stage_options, **eng)
    n = sum(len(r.failures) for r in runs)
    if not quiet:
        parts = [f"{r.name} {r.elapsed:.2f} s" + ("" if r.computed is None else f" ({r.computed} computed)") for r in runs]
        typer.echo("ran " + ", ".join(parts))
    if n:
        err(f"{n} case failure(s) (see failures.parquet)")
    index = output_dir(dataset, out) / "report" / "index.html"
    if not quiet and any(r.name == "report" for r in runs) and index.is_file():
        typer.echo(f"report: {index}")
    if n:
        raise typer.Exit(EXIT_FAILED)
