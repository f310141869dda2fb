"""The batch engine: one per-case runner for every stage (see docs/engine.md).

A stage hands :func:`run_stage` its cases -- ``{case id: Case(fingerprint, payload)}``,
in the order the outputs should list them -- the effective settings and a
top-level worker ``payload -> {table: DataFrame}``.  The runner

* skips every case whose key (stage, crest version, settings, input fingerprint)
  matches a committed result in ``DIR/.crest-cache/<stage>/<case>/``;
* runs the others serially, in a process pool (``jobs``) or on a dask.distributed
  cluster (``scheduler``), committing each finished case atomically (a staged
  folder renamed into place), so a run killed at any instant resumes where it
  stopped;
* assembles the stage's tables (``DIR/<table>.parquet``) in case order, writes
  them atomically, merges failures into ``DIR/failures.parquet`` and records
  the run in ``DIR/manifest.json``.

Nothing read from disk is ever unpickled or evaluated: the cache holds Parquet
tables, raw bytes of declared side files and JSON markers.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import sys
import tempfile
import time
import traceback
from collections.abc import Callable, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from .. import __version__
from ..schemas import CrestInputError, check_case_id, typed_frame
from ..schemas._errors import printable
from ._io import HELD_FDS, _read_own_failures, atomic_write_bytes, atomic_write_parquet, check_inside, jail, record_failures, remove_stale_temps

#: cache folder inside DIR
CACHE_DIR = ".crest-cache"
MANIFEST = "manifest.json"
#: bump when the cache layout or key recipe changes (old entries are then recomputed)
ENGINE_FORMAT = 1
_MARKER = "case.json"

QUIET, NORMAL, VERBOSE = 0, 1, 2


class CaseFailed(Exception):
    """Raise in a worker: this case cannot be processed (the message is the reason).

    Like :class:`~crest.schemas.CrestInputError`, it is deterministic: the failure
    is cached and not retried until the case's inputs or settings change.
    """


@dataclass(frozen=True)
class Case:
    """One unit of work: ``fingerprint`` is a content hash of everything the case reads
    (see :func:`digest_bytes`, :func:`digest_file`, :func:`digest_frame`); ``payload`` is
    what the worker gets (picklable, small: paths and numbers rather than images)."""

    fingerprint: str
    payload: object


@dataclass
class CaseOutput:
    """A worker's full answer (a plain ``{table: DataFrame}`` dict is also accepted).

    ``files``: raw bytes of declared side files (``run_stage(files=...)``);
    ``failure``: a reason recorded in ``failures.parquet`` although the tables are kept
    (e.g. a fit that did not converge); ``note``: a line shown when the case is computed
    (not with ``--quiet``).
    """

    tables: dict = field(default_factory=dict)
    files: dict = field(default_factory=dict)
    failure: str | None = None
    note: str | None = None


@dataclass
class StageResult:
    """What :func:`run_stage` did.  ``outputs`` maps table names to the files in DIR."""

    stage: str
    out_dir: Path
    outputs: dict
    failures: list
    computed: list
    reused: list
    elapsed: float

    @property
    def ok(self) -> bool:
        return not self.failures

    @property
    def exit_code(self) -> int:
        return 0 if not self.failures else 1

    def read(self, table: str) -> pd.DataFrame:
        """One combined output table as a DataFrame."""
        return pd.read_parquet(self.outputs[table])


# --------------------------------------------------------------------------- digests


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


def _case_key(stage: str, settings_digest: str, fingerprint: str) -> str:
    return digest_bytes(str(ENGINE_FORMAT), stage, __version__, settings_digest, fingerprint)


# --------------------------------------------------------------------------- worker side


def _execute(worker, payload):
    """Run one case; never raises (except for interrupts).  Top level so it pickles."""
    t0 = time.perf_counter()
    try:
        out = worker(payload)
    except (CrestInputError, CaseFailed) as e:
        return ("failed", _one_line(e), None, time.perf_counter() - t0)
    except Exception as e:  # a bug or an unexpected library error: recorded, never cached
        return ("error", f"internal error: {type(e).__name__}: {_one_line(e)}", traceback.format_exc(), time.perf_counter() - t0)
    dt = time.perf_counter() - t0
    if isinstance(out, str):
        return ("failed", _one_line(out), None, dt)
    if isinstance(out, Mapping):
        out = CaseOutput(tables=dict(out))
    if not isinstance(out, CaseOutput):
        return ("error", f"internal error: worker returned {type(out).__name__}, not a dict of DataFrames", None, dt)
    return ("ok", out, None, dt)


def _one_line(x) -> str:
    """A message on one line, control characters escaped (it is printed and stored)."""
    return printable(x) or type(x).__name__


# --------------------------------------------------------------------------- progress


#: the :mod:`logging` level of a line shown from verbosity QUIET (failures), NORMAL, VERBOSE (details) on
LOG_LEVELS = {QUIET: logging.WARNING, NORMAL: logging.INFO, VERBOSE: logging.DEBUG}
# a library's logger: silent until the application configures logging (the CLI prints instead)
logging.getLogger("crest").addHandler(logging.NullHandler())


class _Reporter:
    """Progress on stderr: a rich bar on a terminal, plain lines otherwise.

    Every line, whatever the verbosity, also goes to the logger ``crest.<stage>`` at
    :data:`LOG_LEVELS` of its verbosity, for Python users (``logging.basicConfig(level=logging.INFO)``).
    """

    def __init__(self, stage: str, total: int, verbosity: int, stream=None):
        self.stage, self.total, self.verbosity = stage, total, verbosity
        self.logger = logging.getLogger(f"crest.{stage}")
        self.stream = stream if stream is not None else sys.stderr
        self.done = 0
        self.t0 = time.perf_counter()
        self._last = self.t0
        self._bar = None
        tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        if tty and verbosity >= NORMAL and total > 0 and os.environ.get("TERM") != "dumb":
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

            self._bar = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[rate]}"),
                TextColumn("ETA"),
                TimeRemainingColumn(),
                console=Console(file=self.stream),
                transient=False,
            )
            self._task = self._bar.add_task(stage, total=total, rate="")
            self._bar.start()

    def line(self, msg: str, level: int = NORMAL) -> None:
        self.logger.log(LOG_LEVELS.get(level, logging.DEBUG), msg)
        if self.verbosity < level:
            return
        if self._bar is not None:
            self._bar.console.print(msg, markup=False, highlight=False, emoji=False)
        else:
            print(msg, file=self.stream, flush=True)

    def advance(self) -> None:
        self.done += 1
        now = time.perf_counter()
        rate = self.done / max(now - self.t0, 1e-9)
        if self._bar is not None:
            self._bar.update(self._task, advance=1, rate=f"{rate:.2f} cases/s")
        elif self.verbosity >= NORMAL and (now - self._last > 2.0 or self.done == self.total):
            self._last = now
            eta = (self.total - self.done) / rate
            self.line(f"{self.stage}: {self.done}/{self.total} cases ({rate:.2f} cases/s, ETA {eta:.0f} s)")

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()
            self._bar = None


def _show(case: str) -> str:
    """A case id for a terminal line: as is when it is a safe id, else escaped."""
    try:
        return check_case_id(case, None)
    except CrestInputError:
        return f"'{printable(case, collapse=False)}'"  # the same for a raw id and one already escaped


# --------------------------------------------------------------------------- cache


def _mkdir(path: Path) -> Path:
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


_LOCK_FDS: set = set()  # held by this process; closed in forked pool workers (see _worker_init)


class _Lock:
    """An exclusive lock on a stage's cache, so two runs never write the same DIR at once."""

    def __init__(self, path: Path):
        self.path = path
        self.fd = None

    def __enter__(self):
        try:
            import fcntl
        except ImportError:  # not POSIX: no lock
            return self
        self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(self.fd)
            self.fd = None
            raise CrestInputError(self.path.parent.parent.parent, "another crest run is writing this stage here; wait for it or use another --out") from None
        _LOCK_FDS.add(self.fd)
        return self

    def __exit__(self, *exc):
        if self.fd is not None:
            _LOCK_FDS.discard(self.fd)
            os.close(self.fd)  # closing releases the flock


def _read_marker(case_dir: Path):
    try:
        with open(case_dir / _MARKER, "rb") as f:
            m = json.loads(f.read())
    except (OSError, ValueError):
        return None
    return m if isinstance(m, dict) else None


_ARROW_TYPES = {"string": pa.string(), "int64": pa.int64(), "float64": pa.float64(), "bool": pa.bool_()}


def _to_table(case: str, df: pd.DataFrame, cols) -> pa.Table:
    """One case's rows as an Arrow table with the declared column types (declared columns
    first, a missing ``case`` column filled in, other columns after with inferred types)."""
    cols = dict(cols or {})
    if any(t not in _ARROW_TYPES for t in cols.values()) or any(c not in df.columns for c in cols if c != "case"):
        if "case" in cols and "case" not in df.columns:
            df = df.assign(case=case)
        df = typed_frame(df, cols) if cols else df
        return pa.Table.from_pandas(df.reset_index(drop=True), preserve_index=False).replace_schema_metadata(None)
    names, arrays = [], []
    for c, t in cols.items():
        names.append(c)
        if c == "case" and "case" not in df.columns:
            arrays.append(pa.array([case] * len(df), type=pa.string()))
        else:
            arrays.append(pa.array(df[c], type=_ARROW_TYPES[t], from_pandas=True))
    for c in df.columns:
        if c not in cols:
            names.append(str(c))
            arrays.append(pa.array(df[c], from_pandas=True))
    return pa.Table.from_arrays(arrays, names=names)


def _commit_case(stage_dir: Path, case: str, marker: dict, tables: dict, files: dict) -> None:
    """Write one case's results to a staged folder and rename it into place."""
    tmp = Path(tempfile.mkdtemp(prefix=f".{case}.", suffix=".tmp", dir=stage_dir))
    try:
        for name, tbl in tables.items():
            pq.write_table(tbl, tmp / f"{name}.parquet")
        for name, data in files.items():
            with open(tmp / f"{name}.bin", "wb") as f:
                f.write(data)
        with open(tmp / _MARKER, "w", encoding="utf-8") as f:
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


def _clean_stale_temps(stage_dir: Path) -> None:
    for p in stage_dir.iterdir():
        if p.name.startswith(".") and (p.name.endswith(".tmp") or p.name.endswith(".old")):
            shutil.rmtree(p, ignore_errors=True)


# --------------------------------------------------------------------------- manifest


def read_manifest(out_dir) -> dict:
    """``DIR/manifest.json`` as a dict (empty when missing or unreadable)."""
    try:
        m = json.loads((Path(out_dir) / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return m if isinstance(m, dict) else {}


@contextmanager
def _manifest_lock(out_dir: Path):
    """Serialize read-modify-write of DIR/manifest.json between concurrent stages (POSIX)."""
    try:
        import fcntl
    except ImportError:
        yield
        return
    path = _mkdir(out_dir / CACHE_DIR) / ".manifest.lock"
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def _write_manifest_entry(out_dir: Path, stage: str, entry: dict) -> None:
    with _manifest_lock(out_dir):
        _write_manifest_entry_locked(out_dir, stage, entry)


def _stamp_identity(m: dict, out_dir) -> None:
    """Record which dataset DIR belongs to (pipeline._io.claim checks it on the next run)."""
    from ._io import claimed_identity

    ident = claimed_identity(out_dir)
    if ident is not None and not isinstance(m.get("dataset"), dict):
        m["dataset"] = ident


def _write_manifest_entry_locked(out_dir: Path, stage: str, entry: dict) -> None:
    m = read_manifest(out_dir)
    m["format"] = ENGINE_FORMAT
    _stamp_identity(m, out_dir)
    m.setdefault("stages", {})
    if not isinstance(m["stages"], dict):
        m["stages"] = {}
    m["stages"][stage] = entry
    atomic_write_bytes(out_dir / MANIFEST, (json.dumps(m, indent=1, sort_keys=False, default=_jsonable) + "\n").encode("utf-8"))


def _failures_on_disk(out_dir: Path, stage: str):
    path = out_dir / "failures.parquet"
    if not path.exists():
        return []
    df, _ = _read_own_failures(path)
    if not len(df):
        return None  # crest never leaves an empty failures.parquet: damaged or foreign, rewritten
    df = df[df["stage"] == stage]
    return [(str(c), str(r)) for c, r in zip(df["case"], df["reason"])]


def _normal_failures(failures):
    return [(printable(c, collapse=False), printable(r)) for c, r in failures]


# --------------------------------------------------------------------------- the runner


def _backend(jobs: int, scheduler):
    if scheduler:
        return "dask"
    return "pool" if jobs > 1 else "serial"


def _iter_serial(worker, todo, cases):
    with _one_blas_thread() as blas:
        for i, case in enumerate(todo):
            result = _execute(worker, cases[case].payload)
            if i == 0:
                blas.refresh()  # BLAS libraries the first case's imports loaded
            yield case, result


#: (set, get) thread-count entry points of the BLAS builds numpy/scipy ship or link
_BLAS_API = (
    ("scipy_openblas_set_num_threads64_", "scipy_openblas_get_num_threads64_"),
    ("scipy_openblas_set_num_threads", "scipy_openblas_get_num_threads"),
    ("openblas_set_num_threads64_", "openblas_get_num_threads64_"),
    ("openblas_set_num_threads", "openblas_get_num_threads"),
    ("MKL_Set_Num_Threads", "MKL_Get_Max_Threads"),
)


def _blas_controls() -> list:
    """``[(set, get)]`` for every BLAS library loaded in this process (Linux; [] elsewhere)."""
    try:
        import ctypes

        with open("/proc/self/maps") as f:
            libs = {line.split()[-1] for line in f if "blas" in line.lower() or "mkl" in line.lower()}
    except OSError:
        return []
    out = []
    for lib in sorted(libs):
        try:
            dll = ctypes.CDLL(lib)
        except OSError:
            continue
        for set_name, get_name in _BLAS_API:
            setter, getter = getattr(dll, set_name, None), getattr(dll, get_name, None)
            if setter is not None and getter is not None:
                out.append((setter, getter))
                break
    return out


class _one_blas_thread:
    """Run the enclosed cases with one BLAS thread, then restore the previous counts.

    Cases are the unit of parallelism: threaded OpenBLAS on the small matrices of a
    per-case fit costs more than it gains (the rod bench runs 2x faster serially with one
    thread), oversubscribes the cores under ``--jobs``, and one thread everywhere keeps
    serial and parallel runs on the same arithmetic.  :meth:`refresh` also limits
    libraries loaded since (e.g. by the first case's imports).
    """

    def __enter__(self):
        self.saved = {}
        self.refresh()
        return self

    def refresh(self) -> None:
        for setter, getter in _blas_controls():
            key = ctypes_address(setter)
            if key not in self.saved:
                self.saved[key] = (setter, getter())
                setter(1)

    def __exit__(self, *exc):
        for setter, n in self.saved.values():
            setter(n)


def ctypes_address(fn) -> int:
    import ctypes

    return ctypes.cast(fn, ctypes.c_void_p).value or id(fn)


def _worker_init(parent: int | None = None) -> None:
    """Pool-worker initializer: die with the parent (a ``kill -9`` of crest must not leave
    workers computing for minutes), ignore Ctrl-C (the parent stops the workers; no traceback
    from each of them), drop the inherited DIR locks (a worker must never keep the next run
    out), then one BLAS thread per process."""
    import signal

    _die_with_parent(parent)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for fds in (_LOCK_FDS, HELD_FDS):
        for fd in list(fds):
            try:
                os.close(fd)  # this process's copy only: the parent keeps its lock
            except OSError:
                pass
        fds.clear()
    _single_thread_blas()


def _die_with_parent(parent: int | None) -> None:
    """Linux: the kernel kills this process when its parent dies (``PR_SET_PDEATHSIG``).
    Elsewhere (or if prctl fails) a daemon thread polls the parent pid.  Either way, a
    parent already gone when this runs ends the worker at once."""
    import signal
    import threading

    armed = False
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            armed = libc.prctl(1, int(signal.SIGKILL), 0, 0, 0) == 0  # 1 = PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            armed = False
    if parent is None:
        return
    if os.getppid() != parent:  # the parent died before the signal was armed
        os._exit(1)
    if not armed:

        def watch():
            while os.getppid() == parent:
                time.sleep(1.0)
            os._exit(1)

        threading.Thread(target=watch, name="crest-parent-watch", daemon=True).start()


def _single_thread_blas() -> None:
    """One BLAS thread in this worker process (see :func:`_one_blas_thread`)."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"  # for libraries loaded later in this process
    for setter, _ in _blas_controls():
        setter(1)


_POOL = {}  # (jobs, start method) -> a ProcessPoolExecutor kept for the next stage of this process


def _pool(jobs: int):
    """A process pool of ``jobs`` workers, reused by the later stages of this process
    (``crest run``: segment then estimate) so each worker pays its start-up once."""
    import atexit
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    method = os.environ.get("CREST_START_METHOD") or ("fork" if sys.platform.startswith("linux") else "spawn")
    key = (jobs, method)
    ex = _POOL.get(key)
    if ex is None or getattr(ex, "_broken", False) or getattr(ex, "_shutdown_thread", False):
        ex = ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context(method), initializer=_worker_init, initargs=(os.getpid(),))
        if not _POOL:
            atexit.register(_close_pools)
        _POOL[key] = ex
    return key, ex


def _close_pools(terminate: bool = False) -> None:
    for key, ex in list(_POOL.items()):
        if terminate:
            for proc in list((getattr(ex, "_processes", None) or {}).values()):
                proc.terminate()
        ex.shutdown(wait=not terminate, cancel_futures=True)
        _POOL.pop(key, None)


#: the failure of a case whose worker process died under it (killed, out of memory, a crash in C)
WORKER_DIED = "internal error: the worker process died while running this case (killed, out of memory, or a crash in a library); rerun to retry"


def _drop_pool(key) -> None:
    ex = _POOL.pop(key, None)
    if ex is not None:
        ex.shutdown(wait=False, cancel_futures=True)


def _iter_pool(worker, todo, cases, jobs):
    """Run ``todo`` in the process pool, yielding ``(case, result)`` as they finish.

    A worker that dies (SIGKILL, out of memory) breaks the whole pool, and every case in
    flight then fails with it.  Those cases are rerun one at a time in a rebuilt pool, so
    only the case that kills its worker again gets a failure row (:data:`WORKER_DIED`);
    the rest of the batch goes on in the rebuilt pool.
    """
    from concurrent.futures import FIRST_COMPLETED, wait
    from concurrent.futures.process import BrokenProcessPool

    key, ex = _pool(jobs)
    pending = {}
    rank = {c: i for i, c in enumerate(todo)}
    queue = list(reversed(todo))
    suspects = []  # cases in flight when a worker died: rerun alone
    window = 4 * jobs
    clean = False

    def fresh():
        _drop_pool(key)
        return _pool(jobs)

    try:
        while queue or pending or suspects:
            if suspects and not pending:
                c = suspects.pop(0)
                try:
                    result = ex.submit(_execute, worker, cases[c].payload).result()
                except BrokenProcessPool:
                    result = ("error", WORKER_DIED, None, 0.0)
                    key, ex = fresh()
                yield c, result
                continue
            while queue and len(pending) < window and not suspects:
                c = queue.pop()
                try:
                    pending[ex.submit(_execute, worker, cases[c].payload)] = c
                except (BrokenProcessPool, RuntimeError):  # broken (or shut down) since the last case
                    queue.append(c)
                    key, ex = fresh()
                    break
            if not pending:
                continue
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            broke = False
            for fut in sorted(done, key=lambda f: rank[pending[f]]):
                c = pending.pop(fut)
                try:
                    result = fut.result()
                except BrokenProcessPool:
                    suspects.append(c)
                    broke = True
                    continue
                yield c, result
            if broke:  # every other case in flight fails with the pool: collect them, then rebuild
                for fut in list(pending):
                    try:
                        yield pending[fut], fut.result()
                    except BrokenProcessPool:
                        suspects.append(pending[fut])
                    del pending[fut]
                suspects.sort(key=rank.get)
                key, ex = fresh()
        clean = True
    finally:
        if not clean:  # Ctrl-C or an error in the parent: stop the workers now (they ignore SIGINT)
            _close_pools(terminate=True)
        elif getattr(ex, "_broken", False):
            _POOL.pop(key, None)


#: what ``--scheduler`` accepts: ``[tcp|tls|ws|wss|ucx://]HOST:PORT`` (IPv6 in brackets) or ``inproc://...``
_SCHEDULER_RE = __import__("re").compile(r"^(?:(?:tcp|tls|ws|wss|ucx)://)?(?:\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.\-]+):\d{1,5}$|^inproc://\S+$")


def check_scheduler(address: str) -> str:
    """``address`` if it is a dask.distributed scheduler address, else ``ValueError`` (a malformed
    one, e.g. ``garbage://::``, would otherwise make dask hang 20 s and print an ignored error)."""
    if not isinstance(address, str) or not _SCHEDULER_RE.match(address.strip()):
        raise ValueError(f"not a scheduler address (tcp://HOST:PORT, e.g. tcp://10.0.0.5:8786), got {address!r}")
    return address.strip()


def _iter_dask(worker, todo, cases, scheduler, stage):
    try:
        scheduler = check_scheduler(scheduler)
    except ValueError as e:
        raise CrestInputError(None, f"--scheduler: {e}") from None
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise CrestInputError(None, "--scheduler needs dask.distributed: pip install 'crest-continuum[dask]'") from None
    try:
        client = Client(scheduler, timeout="10s", set_as_default=False)
    except (OSError, TimeoutError, ValueError) as e:
        raise CrestInputError(None, f"--scheduler {scheduler}: cannot connect: {_one_line(e)}") from None
    ctx = client.as_current()  # as_completed looks the client up
    ctx.__enter__()
    try:
        futures = {}
        for c in todo:
            f = client.submit(_execute, worker, cases[c].payload, key=f"crest-{stage}-{digest_bytes(c)[:16]}-{time.time_ns()}", pure=False)
            futures[f] = c
        for fut in as_completed(list(futures)):
            c = futures[fut]
            try:
                yield c, fut.result()
            except Exception as e:  # the worker died or the cluster lost the task
                yield c, ("error", f"internal error: dask: {type(e).__name__}: {_one_line(e)}", None, 0.0)
    finally:
        ctx.__exit__(None, None, None)
        client.close()


def run_stage(
    stage: str,
    out_dir,
    cases: Mapping,
    worker: Callable,
    *,
    tables: Mapping,
    settings: Mapping | None = None,
    inputs: Mapping | None = None,
    files: Mapping | None = None,
    optional: tuple = (),
    failures: list | None = None,
    force: bool = False,
    jobs: int = 1,
    scheduler: str | None = None,
    verbosity: int = NORMAL,
    stream=None,
) -> StageResult:
    """Run ``worker`` over ``cases`` with caching, atomic commits, failures, progress, parallelism.

    Parameters
    ----------
    stage : name (``"segment"``); names the cache folder, the manifest entry and failure rows.
    out_dir : DIR.
    cases : ``{case id: Case | (fingerprint, payload)}`` in output order.  Ids are checked
        with :func:`crest.schemas.check_case_id` before they name anything; a bad id is a
        failed case, never a path.
    worker : a *top-level* function ``payload -> {table: DataFrame}`` (or :class:`CaseOutput`,
        or a ``str`` reason); it may raise :class:`CaseFailed` / ``CrestInputError`` for a
        failed case.  Any other exception is recorded as an internal error and retried next run.
    tables : ``{table: columns}`` it produces (``columns`` as for :func:`crest.schemas.typed_frame`,
        or None); each is written to ``DIR/<table>.parquet``, rows in case order.  A ``case``
        column in ``columns`` is filled with the case id when the worker leaves it out.
    settings : the effective settings (JSON-able); any change recomputes every case.
    inputs : ``{name: digest}`` of whole-dataset inputs, recorded in the manifest.
    files : ``{name: "template/{case}.png"}`` side files (paths relative to DIR) the worker
        may return as bytes in ``CaseOutput.files``.
    optional : tables written only when they have rows (an empty one's file is removed).
    failures : ``[(case, reason)]`` found before the run (e.g. unreadable names), merged in.
    force : recompute every case.
    jobs : worker processes (1 = serial, in this process).
    scheduler : a dask.distributed scheduler address (``tcp://host:8786``); overrides ``jobs``.
    verbosity : 0 quiet (errors only), 1 normal (progress, failures, summary), 2 verbose (a line per case).

    Returns a :class:`StageResult`; its ``exit_code`` is 1 when any case failed.
    """
    t_start = time.perf_counter()
    _wall_start = time.time()
    started = datetime.now(timezone.utc).isoformat(timespec="seconds")
    out_dir = Path(out_dir)
    settings = dict(settings or {})
    inputs = dict(inputs or {})
    files = dict(files or {})
    tables = dict(tables)
    if jobs < 1:
        raise CrestInputError(None, f"--jobs must be at least 1, got {jobs}")
    sdig = digest_settings(settings)
    pre_failures = _normal_failures(failures or [])
    bad_ids = []
    keys = {}
    norm = {}
    for cid, c in cases.items():
        if not isinstance(c, Case):
            c = Case(*c)
        try:
            check_case_id(cid, None)
        except CrestInputError as e:
            bad_ids.append((str(cid), _one_line(e)))
            continue
        norm[cid] = c
        keys[cid] = _case_key(stage, sdig, str(c.fingerprint))
    cases = norm
    order = list(cases)
    jail(out_dir)
    _mkdir(out_dir)
    outputs = {name: out_dir / f"{name}.parquet" for name in tables}
    # ---- fast path: the manifest says everything is current and the outputs are intact
    entry = read_manifest(out_dir).get("stages", {}).get(stage) if not force else None
    if isinstance(entry, dict) and _entry_current(entry, order, keys, outputs, out_dir, files, pre_failures + bad_ids):
        report = _Reporter(stage, 0, verbosity, stream)
        fails = [tuple(f) for f in entry.get("failures", [])]
        if _failures_on_disk(out_dir, stage) != fails:
            record_failures(out_dir, stage, fails, inputs_digest=_outputs_digest(stage, order, keys))
        for c, r in fails:
            report.line(f"{stage}: {_show(c)}: {r}", QUIET)
        entry["last_run"] = {"started_utc": started, "computed": 0, "reused": len(order), "elapsed_s": round(time.perf_counter() - t_start, 4)}
        _write_manifest_entry(out_dir, stage, entry)
        report.line(f"{stage}: {len(order)} case(s) up to date, nothing to do")
        report.close()
        return StageResult(stage, out_dir, outputs, fails, [], list(order), time.perf_counter() - t_start)

    stage_dir = _mkdir(out_dir / CACHE_DIR / stage)
    with _Lock(stage_dir / ".lock"):
        _clean_stale_temps(stage_dir)
        for path in [*outputs.values(), out_dir / "failures.parquet", out_dir / MANIFEST]:
            remove_stale_temps(path, before=_wall_start)  # temporary siblings of a killed run
        report = _Reporter(stage, len(order), verbosity, stream)
        results = {}  # case -> (marker, {table: Arrow table} | None until loaded)
        todo = []
        for c in order:
            m = None if force else _read_marker(stage_dir / c)
            if m is not None and m.get("key") == keys[c] and m.get("status") in ("ok", "failed") and _cached_complete(stage_dir / c, m):
                results[c] = (m, None)
            else:
                todo.append(c)
        reused = [c for c in order if c in results]
        reused_set = set(reused)
        n_reused = len(reused)
        report.line(f"{stage}: {len(order)} case(s): {n_reused} up to date, {len(todo)} to compute ({_describe(jobs, scheduler)})", VERBOSE if not todo else NORMAL)
        for _ in range(n_reused):
            report.advance()
        backend = _backend(jobs, scheduler)
        if backend == "serial":
            stream_results = _iter_serial(worker, todo, cases)
        elif backend == "pool":
            stream_results = _iter_pool(worker, todo, cases, min(jobs, max(len(todo), 1)))
        else:
            stream_results = _iter_dask(worker, todo, cases, scheduler, stage)

        def take(c, result):
            """Commit one finished case and print its lines."""
            status, out, tb, dt = result
            marker = {"key": keys[c], "case": c, "input": cases[c].fingerprint, "status": status, "elapsed_s": round(dt, 6)}
            arrow = None
            if status == "ok":
                try:
                    arrow, blobs = _normalize(c, out, tables, files)
                except CaseFailed as e:
                    status, marker["status"], out = "error", "error", f"internal error: {e}"
            if status == "ok":
                if out.failure:
                    marker["reason"] = _one_line(out.failure)
                marker["tables"] = sorted(arrow)
                marker["files"] = sorted(blobs)
                _commit_case(stage_dir, c, marker, arrow, blobs)
                if out.note:
                    report.line(f"{stage}: {_show(c)}: {_one_line(out.note)}" + (f" ({dt:.3f} s)" if verbosity >= VERBOSE else ""), NORMAL)
                else:
                    report.line(f"{stage}: {_show(c)}: done in {dt:.3f} s", VERBOSE)
            else:
                marker["reason"] = out
                if status == "failed":
                    _commit_case(stage_dir, c, marker, {}, {})
                elif tb and verbosity >= VERBOSE:
                    report.line(tb.rstrip(), VERBOSE)
            if marker.get("reason"):
                report.line(f"{stage}: {_show(c)}: {marker['reason']}", QUIET)
            results[c] = (marker, arrow)

        try:
            for c, result in stream_results:
                take(c, result)
                report.advance()
        finally:
            stream_results.close()
            report.close()

        # ---- load the reused cases' tables; a damaged cache entry is recomputed here, serially
        broken = []
        for c in reused:
            marker, _ = results[c]
            if marker["status"] != "ok":
                continue
            try:
                results[c] = (marker, {t: pq.read_table(stage_dir / c / f"{t}.parquet") for t in marker.get("tables", []) if t in tables})
            except (OSError, pa.ArrowException):
                broken.append(c)
        for c, result in _iter_serial(worker, broken, cases):
            report.line(f"{stage}: {_show(c)}: cache entry damaged; recomputed", VERBOSE)
            take(c, result)
            reused_set.discard(c)
        reused = [c for c in reused if c in reused_set]

        # ---- assemble the stage's tables in case order
        frames = {name: [] for name in tables}
        all_failures = list(pre_failures) + bad_ids
        case_entries = {}
        for c in order:
            marker, arrow = results[c]
            case_entries[c] = {
                "input": cases[c].fingerprint,
                "key": keys[c],
                "status": marker["status"],
                "elapsed_s": marker.get("elapsed_s"),
                "computed": c not in reused_set,
                "files": marker.get("files", []),
            }
            if marker.get("reason"):
                all_failures.append((c, marker["reason"]))
                case_entries[c]["reason"] = marker["reason"]
            if marker["status"] != "ok":
                continue
            for name in tables:
                tbl = (arrow or {}).get(name)
                if tbl is not None:
                    frames[name].append(tbl)
        for c, r in pre_failures + bad_ids:
            report.line(f"{stage}: {_show(c)}: {r}", QUIET)
        out_digests = {}
        made_by = _outputs_digest(stage, order, keys)
        for name, parts in frames.items():
            df = _combine(parts, tables[name])
            try:
                if len(df) or name not in optional:
                    atomic_write_parquet(df, outputs[name], inputs_digest=made_by, metadata={"stage": stage})
                elif outputs[name].is_file():
                    outputs[name].unlink()  # an earlier run's rows would describe other results
            except IsADirectoryError:
                raise CrestInputError(outputs[name], "cannot write: a folder is in the way") from None
            out_digests[name] = {"file": outputs[name].name, "rows": len(df), "sha256": digest_file(outputs[name])}
        for name, template in files.items():
            _place_files(out_dir, stage_dir, name, template, order, results)
        all_failures = _normal_failures(all_failures)
        counts = _account(stage, order, results, pre_failures + bad_ids, all_failures)
        record_failures(out_dir, stage, all_failures, inputs_digest=made_by)
        elapsed = time.perf_counter() - t_start
        computed = [c for c in order if c not in reused_set]
        cacheable = all(case_entries[c]["status"] in ("ok", "failed") for c in order)
        entry = {
            "crest_version": __version__,
            "engine_format": ENGINE_FORMAT,
            "settings": json.loads(json.dumps(settings, default=_jsonable)),
            "settings_digest": sdig,
            "inputs": inputs,
            "started_utc": started,
            "elapsed_s": round(elapsed, 4),
            "backend": _describe(jobs, scheduler),
            "counts": {"cases": len(order), "computed": len(computed), "reused": len(reused), "failed": len(all_failures)},
            "accounted": counts,
            "complete": cacheable,
            "pre_failures": pre_failures + bad_ids,
            "failures": all_failures,
            "outputs": out_digests,
            "files": {name: template for name, template in files.items()},
            "cases": case_entries,
            "last_run": {"started_utc": started, "computed": len(computed), "reused": len(reused), "elapsed_s": round(elapsed, 4)},
        }
        _write_manifest_entry(out_dir, stage, entry)
    n_fail = len(all_failures)
    extra = f" (+{counts['listed'] - len(order)} not run: bad id or input)" if counts["listed"] > len(order) else ""
    report.line(f"{stage}: {len(order)} case(s){extra}: {len(computed)} computed, {len(reused)} reused, {n_fail} failed, {elapsed:.2f} s")
    return StageResult(stage, out_dir, outputs, all_failures, computed, reused, elapsed)


def _account(stage: str, order, results, not_run, failures) -> dict:
    """Every case the stage was given ends with rows (status ok) or a failure row: check it.

    Returns ``{"listed", "ok", "failed_cases"}`` for the manifest's counts; a case in neither
    (which the engine never makes) is an internal error, not a silently dropped case.
    """
    failed = {c for c, _ in failures}
    ok = {c for c in order if results[c][0]["status"] == "ok"}
    listed = set(order) | {printable(c, collapse=False) for c, _ in not_run}
    lost = sorted(c for c in order if c not in ok and printable(c, collapse=False) not in failed)
    if lost:
        raise RuntimeError(f"{stage}: internal error: case(s) {', '.join(lost[:5])} ended with neither rows nor a failure row")
    return {"listed": len(listed), "ok": len(ok), "failed_cases": len(listed - ok)}


def _outputs_digest(stage: str, order, keys) -> str:
    """What made a stage's combined outputs: its cases' keys in output order (each digests the
    case's input, the stage's settings and the crest version)."""
    return digest_bytes(stage, *(keys[c] for c in order))


def _describe(jobs, scheduler) -> str:
    if scheduler:
        return f"dask {scheduler}"
    return f"{jobs} processes" if jobs > 1 else "serial"


def _cached_complete(case_dir: Path, marker: dict) -> bool:
    return all((case_dir / f"{t}.parquet").is_file() for t in marker.get("tables", [])) and all(
        (case_dir / f"{f}.bin").is_file() for f in marker.get("files", [])
    )


def _entry_current(entry, order, keys, outputs, out_dir, files, pre_failures) -> bool:
    cases = entry.get("cases")
    if not entry.get("complete") or not isinstance(cases, dict) or list(cases) != order:
        return False
    if any(not isinstance(cases[c], dict) or cases[c].get("key") != keys[c] for c in order):
        return False
    if [tuple(f) for f in entry.get("pre_failures", [])] != _normal_failures(pre_failures):
        return False
    if entry.get("files", {}) != dict(files):
        return False
    outs = entry.get("outputs", {})
    if set(outs) != set(outputs):
        return False
    for name, path in outputs.items():
        if digest_file(path) != outs[name].get("sha256"):
            return False
    for name, template in files.items():
        for c in order:
            if cases[c].get("status") == "ok" and not (out_dir / template.format(case=c)).exists() and name in cases[c].get("files", []):
                return False
    return True


def _normalize(case: str, out: CaseOutput, tables: Mapping, files: Mapping):
    unknown = set(out.tables) - set(tables)
    if unknown:
        raise CaseFailed(f"worker returned undeclared table(s) {', '.join(sorted(unknown))}")
    unknown = set(out.files) - set(files)
    if unknown:
        raise CaseFailed(f"worker returned undeclared file(s) {', '.join(sorted(unknown))}")
    arrow = {}
    for name, df in out.tables.items():
        if not isinstance(df, pd.DataFrame):
            raise CaseFailed(f"table {name} is a {type(df).__name__}, not a DataFrame")
        try:
            arrow[name] = _to_table(case, df, tables[name])
        except (pa.ArrowException, ValueError, TypeError) as e:
            raise CaseFailed(f"table {name}: {_one_line(e)}") from None
    blobs = {}
    for name, data in out.files.items():
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise CaseFailed(f"file {name} is a {type(data).__name__}, not bytes")
        blobs[name] = bytes(data)
    return arrow, blobs


def _combine(parts, cols) -> pd.DataFrame:
    if parts:
        df = pa.concat_tables(parts, promote_options="permissive").to_pandas()
    else:
        df = pd.DataFrame(columns=list(cols or []))
    return typed_frame(df, cols) if cols else df


def _place_files(out_dir, stage_dir, name, template, order, results) -> None:
    """Copy each case's side file from its cache entry to ``DIR/template``; remove stale ones
    (and the temporary files a killed run left in the side files' folders)."""
    for folder in {(out_dir / template.format(case=c)).parent for c in order}:
        check_inside(folder)
        if folder.is_dir() and not folder.is_symlink():
            for p in folder.glob(".*.tmp"):  # written only under this stage's lock, which we hold: dead
                if p.is_file() and not p.is_symlink():
                    p.unlink(missing_ok=True)
    for c in order:
        marker, _ = results[c]
        target = check_inside(out_dir / template.format(case=c))  # never write or delete outside DIR
        src = stage_dir / c / f"{name}.bin"
        if marker["status"] == "ok" and name in marker.get("files", []):
            data = src.read_bytes()
            try:
                if target.is_file() and target.stat().st_size == len(data) and target.read_bytes() == data:
                    continue
            except OSError:
                pass
            try:
                atomic_write_bytes(target, data)
            except (IsADirectoryError, NotADirectoryError, FileExistsError):
                raise CrestInputError(target, "cannot write: a file or folder is in the way") from None
        elif target.is_file():
            target.unlink()


# --------------------------------------------------------------------------- whole-stage memo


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


def memo_current(out_dir, stage: str, key: str, outputs) -> dict | None:
    """The manifest entry of a whole-stage run with this ``key`` whose ``outputs`` are unchanged, else None."""
    m = read_manifest(out_dir)
    entry = m.get("stages", {}).get(stage)
    run = _run_memo(entry)
    if run is None or run.get("memo_key") != key:
        return None
    memo = m.get("file_digests", {})
    if not isinstance(memo, dict) or digest_paths(outputs, memo) != run.get("outputs"):
        return None
    return entry


def _run_memo(entry) -> dict | None:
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
    with _manifest_lock(Path(out_dir)):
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
                "failures": _normal_failures(failures),
                "elapsed_s": round(elapsed, 4),
                "last_run": {"computed": "all", "elapsed_s": round(elapsed, 4)},
            }
            del entry["options"]
        m["file_digests"] = memo
        m["stages"][stage] = entry
        m["format"] = ENGINE_FORMAT
        _stamp_identity(m, out_dir)
        _mkdir(out_dir)
        atomic_write_bytes(out_dir / MANIFEST, (json.dumps(m, indent=1, default=_jsonable) + "\n").encode("utf-8"))


def memo_touch(out_dir, stage: str, elapsed: float) -> None:
    """Note in the manifest that a whole-stage run was skipped (nothing changed)."""
    with _manifest_lock(Path(out_dir)):
        m = read_manifest(out_dir)
        entry = m.get("stages", {}).get(stage)
        if isinstance(entry, dict):
            entry["last_run"] = {"computed": 0, "skipped": True, "elapsed_s": round(elapsed, 4), "started_utc": datetime.now(timezone.utc).isoformat(timespec="seconds")}
            atomic_write_bytes(Path(out_dir) / MANIFEST, (json.dumps(m, indent=1, default=_jsonable) + "\n").encode("utf-8"))


def file_digest_memo(out_dir) -> dict:
    m = read_manifest(out_dir).get("file_digests", {})
    return m if isinstance(m, dict) else {}


def engine_kwargs(force: bool = False, jobs: int = 1, scheduler: str | None = None, verbosity: int = NORMAL) -> dict:
    """The engine options as keyword arguments of :func:`run_stage` (for stage functions)."""
    return {"force": force, "jobs": jobs, "scheduler": scheduler, "verbosity": verbosity}


__all__ = [
    "CACHE_DIR",
    "MANIFEST",
    "NORMAL",
    "QUIET",
    "VERBOSE",
    "Case",
    "CaseFailed",
    "CaseOutput",
    "StageResult",
    "digest_bytes",
    "digest_file",
    "digest_frame",
    "digest_inputs",
    "digest_paths",
    "memo_current",
    "memo_record",
    "digest_settings",
    "engine_kwargs",
    "read_manifest",
    "run_stage",
]
