"""Dataset-level output helpers (the file primitives moved to :mod:`crest._files`; this module
goes once its importers use :mod:`crest.engine`)."""

from __future__ import annotations

import errno
import os
from pathlib import Path

import pandas as pd

from .._files import (  # noqa: F401  (re-exported while importers move)
    _HAS_FLOCK,
    _ROOTS,
    HELD_FDS,
    PROCESS_START,
    _dir_locked,
    _flock,
    _glob_escape,
    _mkdirs,
    _named,
    _prepare,
    _remove_dead_stages,
    _tmp_sibling,
    _umask,
    atomic_write_bytes,
    atomic_write_csv,
    atomic_write_parquet,
    atomic_write_text,
    check_inside,
    jail,
    remove_stale_temps,
    staged_directory,
)
from ..schemas import CrestInputError


def parquet_inputs_digest(path) -> str | None:
    """The ``inputs_digest`` a Parquet file crest wrote carries (None: missing, unreadable or
    not crest's) -- what tells whether an output is current by content, not by mtime."""
    import pyarrow.parquet as pq

    try:
        md = pq.read_schema(path).metadata or {}
    except Exception:  # missing, a folder, garbage: not current
        return None
    d = md.get(b"inputs_digest")
    return d.decode() if d else None


#: resolved DIR -> identity of the dataset whose outputs it holds (recorded in manifest.json)
_IDENTITY: dict = {}


def dataset_identity(dataset) -> dict | None:
    """``{"kind", "name"}`` of a dataset (``name`` None when crest.toml gives none: a copied
    folder keeps its identity); None when its crest.toml cannot be read (the stage says why)."""
    from ..schemas import load_config

    try:
        cfg = load_config(Path(dataset) / "crest.toml")
    except CrestInputError:
        return None
    ds = cfg.raw.get("dataset", {}) if isinstance(getattr(cfg, "raw", None), dict) else {}
    return {"kind": cfg.kind, "name": ds.get("name") if isinstance(ds, dict) else None}


def _same_dataset(a: dict, b: dict) -> bool:
    return a.get("kind") == b.get("kind") and (a.get("name") is None or b.get("name") is None or a.get("name") == b.get("name"))


def claim(out_dir, dataset) -> None:
    """Refuse a DIR whose manifest says it holds another dataset's outputs (one ``--out`` shared
    by two datasets would mix them); remember the identity for the manifest writers."""
    import json

    ident = dataset_identity(dataset)
    if ident is None:
        return
    try:
        have = json.loads((Path(out_dir) / "manifest.json").read_text(encoding="utf-8")).get("dataset")
    except (OSError, ValueError, AttributeError):
        have = None
    if isinstance(have, dict) and not _same_dataset(have, ident):
        who = f"{have.get('kind')} dataset" + (f" {have['name']!r}" if have.get("name") else "")
        raise CrestInputError(out_dir, f"holds the outputs of another {who}; give this dataset its own --out (or remove the folder)")
    _IDENTITY[Path(os.path.realpath(out_dir))] = ident


def claimed_identity(out_dir) -> dict | None:
    """The identity :func:`claim` registered for ``out_dir`` (None when none was)."""
    return _IDENTITY.get(Path(os.path.realpath(out_dir)))


def output_dir(dataset, out=None) -> Path:
    """``DIR``: ``out`` if given, else ``DATASET/crest-out`` (registered with :func:`jail`; a DIR
    holding another dataset's outputs is refused, :func:`claim`)."""
    d = jail(Path(out) if out is not None else Path(dataset) / "crest-out")
    if dataset is not None:
        claim(d, dataset)
    return d


def _read_own_failures(path: Path):
    """``(rows, stage_digests)`` of crest's own failures.parquet; a damaged or foreign file
    (not Parquet, other columns) is not trusted: it reads as empty and is rebuilt."""
    import json

    import pyarrow.parquet as pq

    from ..schemas import FAILURES_COLUMNS

    empty = pd.DataFrame(columns=list(FAILURES_COLUMNS))
    if not path.exists():
        return empty, {}
    try:
        df = pd.read_parquet(path)
        stages = json.loads((pq.read_schema(path).metadata or {}).get(b"stage_digests", b"{}"))
    except IsADirectoryError:
        raise OSError(errno.EISDIR, "is a directory", str(path)) from None
    except Exception:  # garbage, truncated, foreign: rebuilt from what the stages record
        return empty, {}
    if not set(FAILURES_COLUMNS) <= set(df.columns):
        return empty, {}
    return df[list(FAILURES_COLUMNS)].astype(str), stages if isinstance(stages, dict) else {}


def record_failures(out_dir, stage: str, failures, *, inputs_digest: str) -> pd.DataFrame:
    """Replace ``stage``'s rows of ``DIR/failures.parquet`` with ``failures`` [(case, reason)].

    Other stages' rows are kept; the file is removed when no failure is left. ``inputs_digest``:
    what made ``stage``'s rows; the file's metadata keeps one per stage (``stage_digests``) and
    their digest as its ``inputs_digest``.
    """
    import hashlib
    import json

    from ..schemas import FAILURES_COLUMNS, typed_frame
    from ..schemas._errors import printable

    path = Path(out_dir) / "failures.parquet"
    old, stages = _read_own_failures(path)
    old = old[old["stage"] != stage]
    new = pd.DataFrame([(printable(c, collapse=False), stage, printable(r)) for c, r in failures], columns=list(FAILURES_COLUMNS))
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
