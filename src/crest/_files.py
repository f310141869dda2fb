"""Crest's file primitives: atomic writes, staged folders, locks and the output-folder jail.

Atomic output: every file is written to a temporary sibling, then renamed into place.

DIR is a jail: :func:`jail` (called by ``crest.engine.output_dir`` and the engine) registers an output
folder; every writer here checks that the path it writes, resolved (symbolic links followed),
lies inside the resolved folder it was built on (:func:`check_inside`).  A DIR that is itself
a symbolic link is refused.  An OS error while writing names the file it was writing (not
its temporary sibling), so that ``crest.cli._common.user_errors`` prints one line.
"""

from __future__ import annotations

import errno
import os
import shutil
import tempfile
import time
import uuid
from contextlib import contextmanager
from pathlib import Path

import pandas as pd

from .schemas import CrestInputError

#: output folders registered by :func:`jail`: (the folder as built on, its resolved form)
_ROOTS: dict = {}
#: lock fds held by this process (closed in forked pool workers, see ``crest.engine.executors.pool``)
HELD_FDS: set = set()


def jail(out_dir) -> Path:
    """Register ``out_dir`` (DIR) as a folder crest writes into; refuse a DIR that is a symbolic link.

    Returns ``out_dir`` as a Path.  From then on every writer of this module refuses a path
    built on DIR (``DIR / ...``) that resolves outside it (a symbolic link or ``..`` inside DIR).
    """
    d = Path(out_dir)
    if d.is_symlink():
        raise CrestInputError(d, f"is a symbolic link (to {os.readlink(d)}); crest writes only into a real folder: remove the link, or pass its target as --out")
    _ROOTS[Path(os.path.abspath(d))] = Path(os.path.realpath(d))
    return d


def check_inside(path) -> Path:
    """``path`` if it does not lead out of the registered folder it is built on, else a one-line error."""
    p = Path(path)
    parts = p.absolute().parts
    real = None
    for root, root_real in _ROOTS.items():
        n = len(root.parts)
        if parts[:n] != root.parts or len(parts) == n:
            continue
        real = real or Path(os.path.realpath(p))
        if not (real == root_real or real.is_relative_to(root_real)):
            raise CrestInputError(p, f"refused: resolves to {real.as_posix()}, outside the output folder {root.as_posix()} (a symbolic link or '..' inside it)")
    return p


def _named(e: OSError, path) -> OSError:
    """``e`` naming ``path`` (the file being written, not its temporary sibling)."""
    return OSError(e.errno, e.strerror or str(e), str(path)) if isinstance(e, OSError) and e.errno else e


def _mkdirs(path: Path) -> None:
    try:
        path.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise OSError(errno.ENOTDIR, "a file is in the way of the folder", str(path)) from None
    except OSError as e:
        raise _named(e, path) from None


#: a temporary sibling (``.NAME.XXXX.tmp``) older than this process may be left by a killed run
PROCESS_START = time.time()


def remove_stale_temps(path, *, before: float | None = None) -> None:
    """Remove ``.NAME.*.tmp`` files beside ``path`` that a killed run left (crest's own pattern only).

    Only regular files whose modification time is before ``before`` (default: this
    process's start), so a concurrent writer's live temporary file is never touched.
    """
    path = Path(path)
    cutoff = PROCESS_START if before is None else before
    try:
        hits = list(path.parent.glob(f".{_glob_escape(path.name)}.*.tmp"))
    except OSError:
        return
    for p in hits:
        try:
            st = p.lstat()
            if p.is_file() and not p.is_symlink() and st.st_mtime < cutoff:
                p.unlink()
        except OSError:
            pass


def _glob_escape(name: str) -> str:
    return "".join(f"[{c}]" if c in "*?[" else c for c in name)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _tmp_sibling(path: Path) -> Path:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the usual file mode
    return Path(tmp)


def _prepare(path) -> Path:
    path = check_inside(path)
    _mkdirs(path.parent)
    if path.is_dir() and not path.is_symlink():
        raise OSError(errno.EISDIR, "is a directory", str(path))
    return path


@contextmanager
def _via_temp(path):
    """Yield a temporary sibling of ``path`` to write; it replaces ``path`` when the block ends
    without error, else it is removed (an OS error then names ``path``, not the sibling)."""
    path = _prepare(path)
    try:
        tmp = _tmp_sibling(path)
    except OSError as e:
        raise _named(e, path) from None
    try:
        yield tmp
        os.replace(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise _named(e, path) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (flushed to disk before the rename)."""
    with _via_temp(path) as tmp, open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def atomic_write_text(path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_parquet(df: pd.DataFrame, path, *, inputs_digest: str, metadata=None) -> None:
    """Write ``df`` (no index) to ``path`` atomically, with the contract-2 key-value metadata.

    ``inputs_digest``: SHA-256 of the inputs and settings that made it
    (:func:`crest.schemas._provenance.parquet_metadata`); ``metadata``: further keys.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    from .schemas._provenance import parquet_metadata

    with _via_temp(path) as tmp:
        table = pa.Table.from_pandas(df, preserve_index=False)
        md = dict(table.schema.metadata or {})  # keeps pandas' own (dtypes round-trip)
        md.update({k.encode(): v.encode() for k, v in parquet_metadata(df.columns, inputs_digest=inputs_digest, extra=metadata).items()})
        pq.write_table(table.replace_schema_metadata(md), tmp)


def atomic_write_csv(df: pd.DataFrame, path) -> None:
    atomic_write_text(path, df.to_csv(index=False, lineterminator="\n"))


#: POSIX flock available (not on Windows: staging folders are then not locked, and not cleaned)
_HAS_FLOCK = __import__("importlib.util").util.find_spec("fcntl") is not None


def _flock(fd: int, blocking: bool = True) -> bool:
    """An exclusive ``flock`` on ``fd`` (True), or False when another process holds it (non-blocking)."""
    try:
        import fcntl
    except ImportError:  # not POSIX: no locks
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
    except BlockingIOError:
        return False
    return True


@contextmanager
def _dir_locked(folder: Path):
    """Hold an exclusive lock on ``folder`` itself (no lock file is left anywhere; POSIX only)."""
    if not _HAS_FLOCK:
        yield
        return
    fd = os.open(folder, os.O_RDONLY)
    HELD_FDS.add(fd)
    try:
        _flock(fd)
        yield
    finally:
        HELD_FDS.discard(fd)
        os.close(fd)


@contextmanager
def locked_file(path, *, wait: bool = True):
    """Hold an exclusive ``flock`` on the file ``path`` (created when missing) while the block runs.

    Yields True; False when ``wait`` is False and another process holds it (nothing is held
    then).  Off POSIX there are no locks (yields True).  The descriptor is in :data:`HELD_FDS`
    while held, so forked workers close their copy.
    """
    if not _HAS_FLOCK:
        yield True
        return
    import fcntl

    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
            held = True
        except OSError:
            if wait:
                raise
            held = False
        if not held:
            yield False
            return
        HELD_FDS.add(fd)
        try:
            yield True
        finally:
            HELD_FDS.discard(fd)
    finally:
        os.close(fd)  # closing releases the flock


def _remove_dead_stages(target: Path) -> None:
    """Remove what a killed :func:`staged_directory` left beside ``target``: ``.NAME.*.partial``
    folders no live run holds (each live one is locked by its run) and ``.NAME.*.old`` folders
    (only ever present between two renames made under the parent's lock, which the caller holds)."""
    pat = _glob_escape(target.name)
    for p in list(target.parent.glob(f".{pat}.*.partial")) + list(target.parent.glob(f".{pat}.*.old")) + list(target.parent.glob(f".{pat}.old-*")):
        if p.is_symlink() or not p.is_dir():
            continue
        if p.name.endswith(".partial"):
            if not _HAS_FLOCK:
                continue  # no way to tell a live one: left alone
            try:
                fd = os.open(p, os.O_RDONLY)
            except OSError:
                continue
            try:
                if not _flock(fd, blocking=False):
                    continue  # a live run is building it
            finally:
                os.close(fd)
        shutil.rmtree(p, ignore_errors=True)


@contextmanager
def staged_directory(target, *, overwrite: bool = False):
    """Build a whole folder in a temporary sibling; it replaces ``target`` only on success.

    Safe under concurrency and after a kill: the staging folder is locked while it is built;
    the swap (``target`` -> ``.NAME.<id>.old``, staging -> ``target``) is made under an exclusive
    lock on the parent folder, so two runs replace ``target`` one after the other; staging
    folders of killed runs are removed by the next one.  ``target`` must be a real folder (or
    absent): a file or a symbolic link there is refused, never replaced.
    """
    target = check_inside(Path(target))
    if target.is_symlink():
        raise CrestInputError(target, f"is a symbolic link (to {os.readlink(target)}); crest replaces only a real folder: remove the link")
    if target.exists() and not target.is_dir():
        raise CrestInputError(target, "exists and is not a folder; crest replaces only a folder (remove it or choose another path)")
    _mkdirs(target.parent)
    try:
        with _dir_locked(target.parent):  # made and locked under the parent's lock: no cleaner sees it unlocked
            _remove_dead_stages(target)
            stage = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".partial", dir=target.parent))
            fd = os.open(stage, os.O_RDONLY) if _HAS_FLOCK else None
            if fd is not None:
                HELD_FDS.add(fd)
                _flock(fd)
    except OSError as e:
        raise _named(e, target) from None
    root = Path(os.path.abspath(stage))
    _ROOTS[root] = Path(os.path.realpath(stage))
    try:
        try:
            os.chmod(stage, 0o777 & ~_umask())
            yield stage
        except BaseException:
            shutil.rmtree(stage, ignore_errors=True)
            raise
        old = None
        try:
            with _dir_locked(target.parent):
                if target.is_symlink() or (target.exists() and not target.is_dir()):
                    raise CrestInputError(target, "was replaced by a file or a symbolic link while crest built it; not replaced")
                if target.exists():
                    if not overwrite:
                        raise FileExistsError(target)
                    old = target.with_name(f".{target.name}.{uuid.uuid4().hex[:12]}.old")
                    os.replace(target, old)
                try:
                    os.replace(stage, target)
                except BaseException:
                    if old is not None:  # put the previous folder back: never left without one
                        os.replace(old, target)
                        old = None
                    raise
        except BaseException as e:
            shutil.rmtree(stage, ignore_errors=True)
            if isinstance(e, OSError) and not isinstance(e, FileExistsError):
                raise _named(e, target) from None
            raise
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    finally:
        _ROOTS.pop(root, None)
        if fd is not None:
            HELD_FDS.discard(fd)
            os.close(fd)
