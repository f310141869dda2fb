"""The ``crest`` command.  Each command lives in its own module and registers here."""

from __future__ import annotations

import typer

from .. import __version__

app = typer.Typer(
    name="crest",
    help=(
        "crest: find the forces that bent a continuum robot from its shape.\n\n"
        "Datasets are folders with a crest.toml (see README). Every stage writes Parquet "
        "files to DIR (default DATASET/crest-out) and never touches anything else."
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _version(value: bool):
    if value:
        typer.echo(f"crest {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version and exit."),
):
    """crest: model-based force estimation for continuum robots."""


# Command modules register themselves on import; add new ones here, in help order.
_COMMANDS = ("segment", "ingest", "calibrate", "estimate", "report", "run", "simulate", "stiffness", "reproduce")
for _name in _COMMANDS:
    __import__(f"{__package__}.{_name}")


def main():  # console-script entry point
    app()
