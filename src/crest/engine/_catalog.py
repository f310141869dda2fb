"""The dataset-level outputs: DIR and the dataset it belongs to, ``failures.parquet``, and the
``inputs_digest`` a crest Parquet file carries.

``output_dir`` registers DIR with :func:`crest._files.jail` and refuses a DIR whose manifest
says it holds another dataset's outputs (:func:`claim`).
"""

from __future__ import annotations

import errno
from pathlib import Path

import pandas as pd

from .._files import atomic_write_parquet, jail
from ..schemas import CrestInputError
from ._manifest import read_manifest, remember_identity
from ._progress import normal_failures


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
    ident = dataset_identity(dataset)
    if ident is None:
        return
    have = read_manifest(out_dir).get("dataset")
    if isinstance(have, dict) and not _same_dataset(have, ident):
        who = f"{have.get('kind')} dataset" + (f" {have['name']!r}" if have.get("name") else "")
        raise CrestInputError(out_dir, f"holds the outputs of another {who}; give this dataset its own --out (or remove the folder)")
    remember_identity(out_dir, ident)


def output_dir(dataset, out=None) -> Path:
    """``DIR``: ``out`` if given, else ``DATASET/crest-out`` (registered with :func:`jail`; a DIR
    holding another dataset's outputs is refused, :func:`claim`)."""
    d = jail(Path(out) if out is not None else Path(dataset) / "crest-out")
    if dataset is not None:
        claim(d, dataset)
    return d


def read_own_failures(path: Path):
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

    path = Path(out_dir) / "failures.parquet"
    old, stages = read_own_failures(path)
    old = old[old["stage"] != stage]
    new = pd.DataFrame([(c, stage, r) for c, r in normal_failures(failures)], columns=list(FAILURES_COLUMNS))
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


def failures_on_disk(out_dir: Path, stage: str):
    """``stage``'s ``[(case, reason)]`` in ``DIR/failures.parquet`` ([] without the file; None
    when the file is damaged or foreign: it is then rewritten)."""
    path = out_dir / "failures.parquet"
    if not path.exists():
        return []
    df, _ = read_own_failures(path)
    if not len(df):
        return None  # crest never leaves an empty failures.parquet: damaged or foreign, rewritten
    df = df[df["stage"] == stage]
    return [(str(c), str(r)) for c, r in zip(df["case"], df["reason"])]
