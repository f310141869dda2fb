"""Atomic output: every file is written to a temporary sibling, then renamed into place."""

from __future__ import annotations

import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

import pandas as pd


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _tmp_sibling(path: Path) -> Path:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the usual file mode
    return Path(tmp)


def atomic_write_bytes(path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_sibling(path)
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_text(path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_parquet(df: pd.DataFrame, path) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_sibling(path)
    try:
        df.to_parquet(tmp, index=False)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_csv(df: pd.DataFrame, path) -> None:
    atomic_write_text(path, df.to_csv(index=False, lineterminator="\n"))


@contextmanager
def staged_directory(target, *, overwrite: bool = False):
    """Build a whole folder in a temporary sibling; it replaces ``target`` only on success."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".partial", dir=target.parent))
    os.chmod(stage, 0o777 & ~_umask())
    try:
        yield stage
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    old = None
    if target.exists():
        if not overwrite:
            shutil.rmtree(stage, ignore_errors=True)
            raise FileExistsError(target)
        old = target.with_name(f".{target.name}.old-{os.getpid()}")
        os.replace(target, old)
    os.replace(stage, target)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def output_dir(dataset, out=None) -> Path:
    """``DIR``: ``out`` if given, else ``DATASET/crest-out``."""
    return Path(out) if out is not None else Path(dataset) / "crest-out"


def record_failures(out_dir, stage: str, failures) -> pd.DataFrame:
    """Replace ``stage``'s rows of ``DIR/failures.parquet`` with ``failures`` [(case, reason)].

    Other stages' rows are kept; the file is removed when no failure is left.
    """
    from ..schemas import FAILURES_COLUMNS, typed_frame

    path = Path(out_dir) / "failures.parquet"
    old = pd.read_parquet(path) if path.exists() else pd.DataFrame(columns=list(FAILURES_COLUMNS))
    old = old[old["stage"] != stage]
    new = pd.DataFrame([(str(c), stage, " ".join(str(r).split())) for c, r in failures], columns=list(FAILURES_COLUMNS))
    df = typed_frame(pd.concat([old, new], ignore_index=True) if len(old) else new, FAILURES_COLUMNS)
    if len(df):
        atomic_write_parquet(df, path)
    elif path.exists():
        path.unlink()
    return df
