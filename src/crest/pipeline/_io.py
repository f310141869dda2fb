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


def atomic_write_parquet(df: pd.DataFrame, path, *, inputs_digest: str, metadata=None) -> None:
    """Write ``df`` (no index) to ``path`` atomically, with the contract-2 key-value metadata.

    ``inputs_digest``: SHA-256 of the inputs and settings that made it
    (:func:`crest.schemas._provenance.parquet_metadata`); ``metadata``: further keys.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    from ..schemas._provenance import parquet_metadata

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_sibling(path)
    try:
        table = pa.Table.from_pandas(df, preserve_index=False)
        md = dict(table.schema.metadata or {})  # keeps pandas' own (dtypes round-trip)
        md.update({k.encode(): v.encode() for k, v in parquet_metadata(df.columns, inputs_digest=inputs_digest, extra=metadata).items()})
        pq.write_table(table.replace_schema_metadata(md), tmp)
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


def record_failures(out_dir, stage: str, failures, *, inputs_digest: str) -> pd.DataFrame:
    """Replace ``stage``'s rows of ``DIR/failures.parquet`` with ``failures`` [(case, reason)].

    Other stages' rows are kept; the file is removed when no failure is left. ``inputs_digest``:
    what made ``stage``'s rows; the file's metadata keeps one per stage (``stage_digests``) and
    their digest as its ``inputs_digest``.
    """
    import hashlib
    import json

    import pyarrow.parquet as pq

    from ..schemas import FAILURES_COLUMNS, typed_frame

    path = Path(out_dir) / "failures.parquet"
    old = pd.read_parquet(path) if path.exists() else pd.DataFrame(columns=list(FAILURES_COLUMNS))
    try:
        stages = json.loads((pq.read_schema(path).metadata or {}).get(b"stage_digests", b"{}")) if path.exists() else {}
    except (OSError, ValueError):
        stages = {}
    old = old[old["stage"] != stage]
    new = pd.DataFrame([(str(c), stage, " ".join(str(r).split())) for c, r in failures], columns=list(FAILURES_COLUMNS))
    df = typed_frame(pd.concat([old, new], ignore_index=True) if len(old) else new, FAILURES_COLUMNS)
    stages = {s: d for s, d in (stages if isinstance(stages, dict) else {}).items() if s in set(df["stage"])}
    if len(new):
        stages[stage] = inputs_digest
    if len(df):
        digest = hashlib.sha256(json.dumps(stages, sort_keys=True).encode()).hexdigest()
        atomic_write_parquet(df, path, inputs_digest=digest, metadata={"stage_digests": stages})
    elif path.exists():
        path.unlink()
    return df
