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

One concept per module: ``_types`` (what stages give and get), ``_digest`` (content
hashes), ``_cache`` (the per-case cache), ``_manifest`` (manifest.json and the whole-stage
memo), ``_catalog`` (DIR, its dataset, failures.parquet), ``_progress`` (verbosity and
lines), ``_tables`` (Arrow conversion), ``executors`` (serial, pool, dask) and ``_stage``
(:func:`run_stage` on top of them).  The engine imports no stage, CLI, estimator or
mechanics: only :mod:`crest.schemas`, :mod:`crest._files` and :mod:`crest._blas`.
"""

from __future__ import annotations

from ._cache import CACHE_DIR, ENGINE_FORMAT
from ._catalog import (
    claim,
    dataset_identity,
    output_dir,
    parquet_inputs_digest,
    record_failures,
)
from ._digest import (
    digest_bytes,
    digest_file,
    digest_frame,
    digest_inputs,
    digest_paths,
    digest_settings,
)
from ._manifest import (
    MANIFEST,
    claimed_identity,
    file_digest_memo,
    memo_current,
    memo_record,
    memo_touch,
    read_manifest,
)
from ._progress import LOG_LEVELS, NORMAL, QUIET, VERBOSE
from ._stage import engine_kwargs, run_stage
from ._types import Case, CaseFailed, CaseOutput, StageResult
from .executors import check_scheduler

__all__ = [
    "CACHE_DIR",
    "ENGINE_FORMAT",
    "LOG_LEVELS",
    "MANIFEST",
    "NORMAL",
    "QUIET",
    "VERBOSE",
    "Case",
    "CaseFailed",
    "CaseOutput",
    "StageResult",
    "check_scheduler",
    "claim",
    "claimed_identity",
    "dataset_identity",
    "digest_bytes",
    "digest_file",
    "digest_frame",
    "digest_inputs",
    "digest_paths",
    "digest_settings",
    "engine_kwargs",
    "file_digest_memo",
    "memo_current",
    "memo_record",
    "memo_touch",
    "output_dir",
    "parquet_inputs_digest",
    "read_manifest",
    "record_failures",
    "run_stage",
]
