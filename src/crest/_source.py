"""Which source made an output, without running a version-control tool.

:func:`source_tree_id` hashes the installed ``crest`` package's files the way git hashes a tree,
so it equals ``git rev-parse <commit>:src/crest`` for the commit the package was installed from
when its files are unchanged -- a report names its source exactly, and nothing is ever run
against whatever repository happens to hold the installed package.
"""

from __future__ import annotations

import hashlib
from functools import lru_cache
from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent
#: build and interpreter leftovers that are not part of the source
_SKIP_DIRS = {"__pycache__"}
_SKIP_SUFFIXES = (".pyc", ".pyo", ".nbi", ".nbc")


def _blob(data: bytes) -> bytes:
    return hashlib.sha1(b"blob %d\0" % len(data) + data).digest()


def _tree(folder: Path) -> bytes | None:
    entries = []
    for p in folder.iterdir():
        if p.is_dir():
            if p.name in _SKIP_DIRS or p.name.startswith("."):
                continue
            sub = _tree(p)
            if sub is not None:  # git keeps no empty folders
                entries.append((p.name + "/", b"40000 " + p.name.encode() + b"\0" + sub))
        elif p.is_file() and not p.name.endswith(_SKIP_SUFFIXES):
            mode = b"100755" if p.stat().st_mode & 0o111 else b"100644"
            entries.append((p.name, mode + b" " + p.name.encode() + b"\0" + _blob(p.read_bytes())))
    if not entries:
        return None
    body = b"".join(e for _, e in sorted(entries, key=lambda x: x[0].encode()))
    return hashlib.sha1(b"tree %d\0" % len(body) + body).digest()


@lru_cache(maxsize=1)
def source_tree_id() -> str:
    """The git tree id (40 hex) of the installed ``crest`` package's files."""
    tree = _tree(_PACKAGE)
    return tree.hex() if tree is not None else ""
