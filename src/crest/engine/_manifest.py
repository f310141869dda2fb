"""``DIR/manifest.json``: what each stage ran (per-case keys, settings, outputs, failures),
the dataset DIR belongs to, and the whole-stage memos of ``crest run``.

Read-modify-write of the manifest is serialized between concurrent stages by a lock file
in the cache folder; the manifest itself is replaced atomically.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path

from .. import __version__
from .._files import atomic_write_bytes, locked_file
from ._cache import CACHE_DIR, ENGINE_FORMAT, make_dir
from ._digest import _jsonable, digest_paths
from ._progress import normal_failures

MANIFEST = "manifest.json"

#: resolved DIR -> identity of the dataset whose outputs it holds (``crest.engine._catalog.claim``)
_IDENTITY: dict = {}


def read_manifest(out_dir) -> dict:
    """``DIR/manifest.json`` as a dict (empty when missing or unreadable)."""
    try:
        m = json.loads((Path(out_dir) / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return m if isinstance(m, dict) else {}


def remember_identity(out_dir, ident: dict) -> None:
    """Record ``ident`` (``{"kind", "name"}``) as the dataset of ``out_dir`` for the manifest writers."""
    _IDENTITY[Path(os.path.realpath(out_dir))] = ident


def claimed_identity(out_dir) -> dict | None:
    """The identity registered for ``out_dir`` (None when none was)."""
    return _IDENTITY.get(Path(os.path.realpath(out_dir)))


@contextmanager
def manifest_lock(out_dir: Path):
    """Serialize read-modify-write of DIR/manifest.json between concurrent stages (POSIX)."""
    with locked_file(make_dir(out_dir / CACHE_DIR) / ".manifest.lock"):
        yield


def _stamp_identity(m: dict, out_dir) -> None:
    """Record which dataset DIR belongs to (``claim`` checks it on the next run)."""
    ident = claimed_identity(out_dir)
    if ident is not None and not isinstance(m.get("dataset"), dict):
        m["dataset"] = ident


def _write(out_dir: Path, m: dict) -> None:
    atomic_write_bytes(out_dir / MANIFEST, (json.dumps(m, indent=1, default=_jsonable) + "\n").encode("utf-8"))


def write_manifest_entry(out_dir: Path, stage: str, entry: dict) -> None:
    """Replace ``stage``'s entry of the manifest (other stages' entries are kept)."""
    with manifest_lock(out_dir):
        m = read_manifest(out_dir)
        m["format"] = ENGINE_FORMAT
        _stamp_identity(m, out_dir)
        m.setdefault("stages", {})
        if not isinstance(m["stages"], dict):
            m["stages"] = {}
        m["stages"][stage] = entry
        _write(out_dir, m)


# --------------------------------------------------------------------------- whole-stage memo


def memo_current(out_dir, stage: str, key: str, outputs) -> dict | None:
    """The manifest entry of a whole-stage run with this ``key`` whose ``outputs`` are unchanged, else None."""
    m = read_manifest(out_dir)
    entry = m.get("stages", {}).get(stage)
    run = run_memo(entry)
    if run is None or run.get("memo_key") != key:
        return None
    memo = m.get("file_digests", {})
    if not isinstance(memo, dict) or digest_paths(outputs, memo) != run.get("outputs"):
        return None
    return entry


def run_memo(entry) -> dict | None:
    """The whole-stage memo of a manifest entry: the entry itself for a stage off the engine,
    its ``run_memo`` for an engine stage that ``crest run`` ran (:func:`memo_record`)."""
    if not isinstance(entry, dict):
        return None
    run = entry if entry.get("whole_stage") else entry.get("run_memo")
    return run if isinstance(run, dict) else None


def memo_record(out_dir, stage: str, key: str, *, inputs: dict, outputs, settings: Mapping, failures, elapsed: float, digest_memo: dict | None = None) -> None:
    """Record a whole-stage run of ``crest run`` in the manifest (its memo key: inputs and options).

    A stage on the per-case engine has just written its own entry (per-case records, the full
    settings): the memo is added to it as ``run_memo`` and nothing of it is lost. A stage off
    the engine gets a whole-stage entry, with ``settings`` the options it was given.
    """
    with manifest_lock(Path(out_dir)):
        out_dir = Path(out_dir)
        m = read_manifest(out_dir)
        memo = m.get("file_digests", {}) if isinstance(m.get("file_digests"), dict) else {}
        memo.update(digest_memo or {})
        run = {
            "memo_key": key,
            "options": json.loads(json.dumps(dict(settings), default=_jsonable)),
            "inputs": inputs,
            "outputs": digest_paths(outputs, memo),
            "finished_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        }
        if not isinstance(m.get("stages"), dict):
            m["stages"] = {}
        engine = m["stages"].get(stage)
        if isinstance(engine, dict) and not engine.get("whole_stage") and isinstance(engine.get("cases"), dict):
            entry = dict(engine, run_memo=run)
        else:
            entry = {
                "crest_version": __version__,
                "engine_format": ENGINE_FORMAT,
                "whole_stage": True,
                **run,
                "settings": run["options"],
                "failures": normal_failures(failures),
                "elapsed_s": round(elapsed, 4),
                "last_run": {"computed": "all", "elapsed_s": round(elapsed, 4)},
            }
            del entry["options"]
        m["file_digests"] = memo
        m["stages"][stage] = entry
        m["format"] = ENGINE_FORMAT
        _stamp_identity(m, out_dir)
        make_dir(out_dir)
        _write(out_dir, m)


def memo_touch(out_dir, stage: str, elapsed: float) -> None:
    """Note in the manifest that a whole-stage run was skipped (nothing changed)."""
    with manifest_lock(Path(out_dir)):
        m = read_manifest(out_dir)
        entry = m.get("stages", {}).get(stage)
        if isinstance(entry, dict):
            entry["last_run"] = {"computed": 0, "skipped": True, "elapsed_s": round(elapsed, 4), "started_utc": datetime.now(timezone.utc).isoformat(timespec="seconds")}
            _write(Path(out_dir), m)


def file_digest_memo(out_dir) -> dict:
    """The manifest's ``{path: [size, mtime_ns, sha256]}`` memo (:func:`~crest.engine.digest_paths`)."""
    m = read_manifest(out_dir).get("file_digests", {})
    return m if isinstance(m, dict) else {}
