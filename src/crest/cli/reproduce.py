"""``crest reproduce``."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

import typer

from ._app import app
from ._common import user_errors
from ._options import number


def _parts(text: str) -> tuple:
    """``--only``: comma-separated part names, at least one."""
    from ..benches.reproduce import PARTS

    parts = tuple(p.strip() for p in text.split(",") if p.strip())
    bad = [p for p in parts if p not in PARTS]
    if bad or not parts:
        raise typer.BadParameter(f"unknown part {bad[0]!r} (choose from {', '.join(PARTS)})" if bad else "name at least one part")
    return parts


@app.command()
def reproduce(
    out: Path = typer.Option(Path("reports"), "--out", "-o", help="Report folder (replaced atomically)."),
    only: str = typer.Option("mechanics,rod,tendon,stiffness", callback=_parts, help="Comma-separated parts: mechanics (Figs. 3.2-3.6), rod (Tables 3.2/3.3), tendon (Tables 4.2-4.4), stiffness (Fig. 2.6)."),
    jobs: int = typer.Option(2, "--jobs", "-j", min=1, help="Worker processes for the bench parts."),
    work: Path = typer.Option(None, "--work", help="Keep the bench datasets here (default: a temporary folder, removed afterwards)."),
    budget: float = typer.Option(600.0, callback=number(0.0), help="Seconds after which bench parts still running are stopped and left out (the page says so, the exit code is 1); 0 = no limit. The default only stops a hung part: the bench parts take ~3 min on 2 cores, longer when the machine is busy."),
):
    """Regenerate the dissertation's figures and tables and compare them with the published numbers.

    Builds the virtual benches with crest simulate from the dissertation's tables, runs the whole pipeline on them, and writes OUT/index.html (PNGs and a CSV per table beside it) setting every reproducible result beside the published one with the difference. Bench numbers come from synthetic data; the page says what that does and does not show. Takes about 4 minutes on 2 cores (bench parts ~3 min, then the figures ~1 min), longer on a busy machine.

    Example: crest reproduce --out reports/
    """
    from ..benches.reproduce import reproduce as run

    with user_errors():
        times = run(out, only=only, jobs=jobs, work=work, budget=budget or None, command=shlex.join(["crest", *sys.argv[1:]]), log=lambda m: typer.echo(m, err=True))
    typer.echo(f"wrote {out / 'index.html'} in {times['total (wall)']:.0f} s")
    left = _left_out(out)
    if left:
        # the page is written and says so; the run did not reproduce everything asked for
        typer.echo(f"crest: {len(left)} part(s) left out ({'; '.join(left)}): the page lacks them (see OUT/run_time.csv)", err=True)
        raise typer.Exit(1)


def _left_out(out: Path) -> list:
    """``["part: reason", ...]`` of the bench parts OUT/run_time.csv records as not done."""
    import pandas as pd

    run = pd.read_csv(Path(out) / "run_time.csv")
    run = run[~run["part"].isin(["figures", "total (wall)"]) & (run["status"].astype(str) != "ok")]
    return [f"{p}: {s}" for p, s in zip(run["part"], run["status"])]
