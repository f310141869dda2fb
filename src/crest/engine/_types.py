"""What a stage gives the engine and what it gets back: :class:`Case`, :class:`CaseOutput`,
:class:`CaseFailed`, :class:`StageResult`."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd


class CaseFailed(Exception):
    """Raise in a worker: this case cannot be processed (the message is the reason).

    Like :class:`~crest.schemas.CrestInputError`, it is deterministic: the failure
    is cached and not retried until the case's inputs or settings change.
    """


@dataclass(frozen=True)
class Case:
    """One unit of work: ``fingerprint`` is a content hash of everything the case reads
    (see :func:`~crest.engine.digest_bytes`, :func:`~crest.engine.digest_file`,
    :func:`~crest.engine.digest_frame`); ``payload`` is what the worker gets (picklable,
    small: paths and numbers rather than images)."""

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
    """What :func:`~crest.engine.run_stage` did.  ``outputs`` maps table names to the files in DIR."""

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
