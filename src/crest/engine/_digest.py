"""Content digests (SHA-256, hex) of bytes, files, frames, settings and whole-stage inputs.

Every digest names files relative to a base, never by where the dataset is, so a moved
dataset keeps its keys.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping
from pathlib import Path

import pandas as pd

from .. import __version__


def digest_bytes(*chunks) -> str:
    """SHA-256 hex digest of byte strings (or str, encoded UTF-8), length-prefixed."""
    h = hashlib.sha256()
    for c in chunks:
        b = c.encode("utf-8") if isinstance(c, str) else bytes(c)
        h.update(len(b).to_bytes(8, "little"))
        h.update(b)
    return h.hexdigest()


def digest_file(path) -> str:
    """SHA-256 of a file's bytes (``"missing"`` when it does not exist)."""
    h = hashlib.sha256()
    try:
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    except FileNotFoundError:
        return "missing"
    return h.hexdigest()


def digest_frame(df: pd.DataFrame) -> str:
    """Content hash of a DataFrame's rows (columns, dtypes and values; not the index)."""
    h = hashlib.sha256()
    h.update(json.dumps([[str(c), str(t)] for c, t in df.dtypes.items()]).encode())
    h.update(pd.util.hash_pandas_object(df, index=False).to_numpy().tobytes())
    return h.hexdigest()


def _jsonable(obj):
    """``json.dumps(default=...)``: paths, sets, dataclasses and numpy values as JSON."""
    if isinstance(obj, Path):
        return obj.as_posix()
    if isinstance(obj, (set, frozenset)):
        return sorted(obj)
    if hasattr(obj, "__dataclass_fields__"):
        return {k: getattr(obj, k) for k in obj.__dataclass_fields__}
    if hasattr(obj, "tolist"):  # numpy scalars and arrays
        return obj.tolist()
    return repr(obj)


def digest_settings(settings: Mapping) -> str:
    """Digest of JSON-able settings (keys sorted)."""
    return digest_bytes(json.dumps(settings, sort_keys=True, default=_jsonable))


def digest_inputs(base, patterns, settings: Mapping | None = None) -> str:
    """One SHA-256 of the files under ``base`` matching ``patterns`` (by content, named
    relative to ``base``, so the digest does not depend on where the dataset is), the
    ``settings`` and the crest version: the ``inputs_digest`` of a whole-stage output."""
    base = Path(base)
    named = {}
    for pat in patterns:
        hits = sorted(p for p in base.glob(pat) if p.is_file()) if any(ch in pat for ch in "*?[") else [base / pat]
        named.update({p.relative_to(base).as_posix(): p for p in hits})
    return digest_bytes(json.dumps({"crest": __version__, "inputs": digest_paths(named), "settings": dict(settings or {})}, sort_keys=True, default=_jsonable))


def digest_paths(paths, memo: dict | None = None) -> dict:
    """``{name: sha256}`` of files (``"missing"`` for absent ones).

    ``paths``: a list of paths (named by their POSIX form) or a ``{name: path}`` dict.

    ``memo`` ``{path: [size, mtime_ns, sha256]}`` (updated in place) skips re-hashing files
    whose size and modification time did not change -- how a no-work rerun over a folder
    of large images stays well under a second.
    """
    named = paths if isinstance(paths, Mapping) else {Path(p).as_posix(): p for p in paths}
    out = {}
    for name, p in named.items():
        key = Path(p).resolve().as_posix()
        try:
            st = os.stat(p)
        except OSError:
            out[name] = "missing"
            continue
        m = memo.get(key) if memo is not None else None
        if m and m[0] == st.st_size and m[1] == st.st_mtime_ns:
            out[name] = m[2]
            continue
        out[name] = digest_file(p)
        if memo is not None:
            memo[key] = [st.st_size, st.st_mtime_ns, out[name]]
    return out
