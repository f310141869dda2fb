"""Command-line interface: a thin typer layer over :mod:`crest.pipeline`."""

from ._app import app, main

__all__ = ["app", "main"]
