"""The per-case cache: ``DIR/.crest-cache/<stage>/<case>/`` holds one committed case.

A case folder has its tables (``<table>.parquet``), its side files (``<name>.bin``) and a
JSON marker (``case.json``: key, status, reason, tables, files).  A case is committed by
renaming a fully written temporary folder into place, so a kill leaves either the old entry
or the new one.  Nothing is ever unpickled: tables, raw bytes and JSON only.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from .. import __version__
from .._files import check_inside, locked_file
from ..schemas import CrestInputError
from ._digest import digest_bytes

#: cache folder inside DIR
CACHE_DIR = ".crest-cache"
#: bump when the cache layout or key recipe changes (old entries are then recomputed)
ENGINE_FORMAT = 1
MARKER = "case.json"


def case_key(stage: str, settings_digest: str, fingerprint: str) -> str:
    """The key of one case's result: engine format, stage, crest version, settings, input."""
    return digest_bytes(str(ENGINE_FORMAT), stage, __version__, settings_digest, fingerprint)


def make_dir(path: Path) -> Path:
    """``mkdir -p`` whose failures are one-line input errors naming the path."""
    check_inside(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise CrestInputError(path, "cannot create the output folder: a file is in the way") from None
    except NotADirectoryError:
        raise CrestInputError(path, "cannot create the output folder: a file is in the way of one of its parents") from None
    except PermissionError:
        raise CrestInputError(path, "cannot create the output folder: permission denied") from None
    except OSError as e:
        raise CrestInputError(path, f"cannot create the output folder: {e.strerror or e}") from None
    if not path.is_dir():
        raise CrestInputError(path, "is not a folder")
    return path


@contextmanager
def stage_lock(stage_dir: Path):
    """An exclusive lock on a stage's cache, so two runs never write the same DIR at once."""
    with locked_file(stage_dir / ".lock", wait=False) as held:
        if not held:
            raise CrestInputError(stage_dir.parent.parent, "another crest run is writing this stage here; wait for it or use another --out")
        yield


def read_marker(case_dir: Path):
    """A case folder's marker (a dict), or None when missing or unreadable."""
    try:
        with open(case_dir / MARKER, "rb") as f:
            m = json.loads(f.read())
    except (OSError, ValueError):
        return None
    return m if isinstance(m, dict) else None


def cached_complete(case_dir: Path, marker: dict) -> bool:
    """Every table and side file the marker lists is in the case folder."""
    return all((case_dir / f"{t}.parquet").is_file() for t in marker.get("tables", [])) and all(
        (case_dir / f"{f}.bin").is_file() for f in marker.get("files", [])
    )


def load_tables(case_dir: Path, marker: dict, tables) -> dict:
    """``{table: Arrow table}`` of a committed case (only the ``tables`` the stage declares)."""
    return {t: pq.read_table(case_dir / f"{t}.parquet") for t in marker.get("tables", []) if t in tables}


def commit_case(stage_dir: Path, case: str, marker: dict, parquet: dict, files: dict) -> None:
    """Write one case's results (``parquet``: each table's file, encoded by the worker; ``files``:
    side files) to a staged folder and rename it into place."""
    tmp = Path(tempfile.mkdtemp(prefix=f".{case}.", suffix=".tmp", dir=stage_dir))
    try:
        for name, data in [*((f"{t}.parquet", b) for t, b in parquet.items()), *((f"{n}.bin", b) for n, b in files.items())]:
            with open(tmp / name, "wb") as f:
                f.write(data)
        with open(tmp / MARKER, "w", encoding="utf-8") as f:
            json.dump(marker, f)
        final = stage_dir / case
        if final.exists():
            old = stage_dir / f".{case}.{os.getpid()}.old"
            os.replace(final, old)
            os.replace(tmp, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def clean_stale_temps(stage_dir: Path) -> None:
    """Remove the temporary and old case folders a killed run left (under the stage lock)."""
    for p in stage_dir.iterdir():
        if p.name.startswith(".") and (p.name.endswith(".tmp") or p.name.endswith(".old")):
            shutil.rmtree(p, ignore_errors=True)


#: errors reading a cache entry that mean "damaged: recompute it"
DAMAGED = (OSError, pa.ArrowException)
