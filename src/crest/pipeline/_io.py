"""Moved to :mod:`crest._files` (file primitives) and :mod:`crest.engine` (DIR, failures);
this name goes once nothing imports it."""

from __future__ import annotations

from .._files import HELD_FDS, atomic_write_bytes, atomic_write_csv, atomic_write_parquet, atomic_write_text, check_inside, jail, remove_stale_temps, staged_directory  # noqa: F401
from ..engine._catalog import claim, dataset_identity, output_dir, parquet_inputs_digest, read_own_failures, record_failures  # noqa: F401
from ..engine._manifest import claimed_identity  # noqa: F401
