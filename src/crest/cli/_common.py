"""Helpers shared by the command modules: error reporting and exit codes."""

from __future__ import annotations

import sys
from contextlib import contextmanager

import typer

from ..schemas import CrestInputError

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


def err(msg: str) -> None:
    typer.echo(f"crest: {msg}", err=True)


@contextmanager
def user_errors():
    """Turn bad input into one line on stderr and exit 1 (never a traceback)."""
    try:
        yield
    except CrestInputError as e:
        err(f"error: {e}")
        raise typer.Exit(EXIT_FAILED) from None
    except FileExistsError as e:
        err(f"error: {e}: already exists")
        raise typer.Exit(EXIT_FAILED) from None
    except PermissionError as e:
        err(f"error: {e.filename or ''}: permission denied")
        raise typer.Exit(EXIT_FAILED) from None
    except KeyboardInterrupt:
        err("interrupted; no partial output was left")
        raise typer.Exit(130) from None


def log_err(msg: str) -> None:
    print(msg, file=sys.stderr)
