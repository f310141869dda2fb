"""Helpers shared by the command modules: error reporting and exit codes."""

from __future__ import annotations

import errno
import sys
from contextlib import contextmanager

import typer

from ..schemas import CrestInputError

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


def err(msg: str) -> None:
    """``crest: <msg>`` on stderr, one line, control characters escaped."""
    from ..schemas._errors import printable

    typer.echo(f"crest: {printable(msg)}", err=True)


#: what an OS error while writing means for the user (errno -> reason); others print their strerror
_OS_REASONS = {
    errno.EROFS: "read-only file system",
    errno.ENOSPC: "no space left on device",
    errno.EDQUOT: "disk quota exceeded",
    errno.EISDIR: "a folder is in the way (expected a file)",
    errno.ENOTDIR: "a file is in the way of a folder crest needs",
    errno.EACCES: "permission denied",
    errno.EPERM: "operation not permitted",
    errno.ENAMETOOLONG: "file name too long",
    errno.EMFILE: "too many open files",
}


def os_error_line(e: OSError) -> str:
    """``<path>: <reason>`` for an OS error (the file it names, else its message)."""
    reason = _OS_REASONS.get(e.errno) or e.strerror or type(e).__name__
    name = e.filename if e.filename is not None else None
    return f"{name}: {reason}" if name is not None else reason


@contextmanager
def user_errors():
    """Turn bad input into one line on stderr and exit 1 (never a traceback)."""
    try:
        yield
    except CrestInputError as e:
        err(f"error: {e}")
        raise typer.Exit(EXIT_FAILED) from None
    except FileExistsError as e:
        err(f"error: {e.filename if e.filename is not None else e}: already exists")
        raise typer.Exit(EXIT_FAILED) from None
    except OSError as e:  # EROFS, ENOSPC, EISDIR, ENOTDIR, EACCES ... while reading or writing
        err(f"error: {os_error_line(e)}")
        raise typer.Exit(EXIT_FAILED) from None
    except KeyboardInterrupt:
        err("interrupted; no partial output was left")
        raise typer.Exit(130) from None


def log_err(msg: str) -> None:
    print(msg, file=sys.stderr)
