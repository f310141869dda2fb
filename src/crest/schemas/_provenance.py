"""What every Parquet file crest writes says about itself (contract 2, "Outputs").

Key-value metadata on the file's schema, readable without crest::

    import pyarrow.parquet as pq
    md = pq.read_schema("DIR/estimates.parquet").metadata
    md[b"crest_version"], md[b"contract"], md[b"units"], md[b"frame"], md[b"inputs_digest"]

* ``crest_version`` -- the package version that wrote the file;
* ``contract`` -- the dataset contract its columns follow (``docs/datasets.md``);
* ``units`` -- JSON ``{column: unit}`` for every column with a unit, read off the contract's
  column suffixes (``_mm``, ``_N``, ``_Nmm``, ``_N_per_mm``, ...);
* ``frame`` -- the frame positions and forces are expressed in;
* ``inputs_digest`` -- SHA-256 of the inputs and settings that made the file (for a stage on
  the engine: of its per-case cache keys in output order, each of which digests the case's
  input, the stage's settings and the crest version; see ``DIR/manifest.json``).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping

#: column-name suffix -> unit, longest suffix first (contract "Units and frames")
_SUFFIX_UNITS = (
    ("_N_per_mm", "N/mm"),
    ("_N_per_m", "N/m"),
    ("_kg_per_m", "kg/m"),
    ("_m_per_s2", "m/s^2"),
    ("_Nmm", "N mm"),
    ("_gpa", "GPa"),
    ("_deg", "deg"),
    ("_mm", "mm"),
    ("_px", "px"),
    ("_percent", "%"),
    ("_kg", "kg"),
    ("_N", "N"),
    ("_s", "s"),
)

#: the frame every position and force crest writes is in, unless a column name says otherwise
BASE_FRAME = (
    "base: origin at the clamped (proximal) end, z along the undeformed tangent at the base, "
    "right-handed; for images x is z turned 90 deg counter-clockwise on screen and y points out of "
    "the screen (docs/datasets.md, Units and frames)"
)


def column_units(columns: Iterable[str]) -> dict:
    """``{column: unit}`` of the columns whose name carries a unit suffix (others are left out).

    >>> column_units(["case", "s_mm", "magnitude_std_N", "mx_Nmm", "fx_N_per_mm"])
    {'s_mm': 'mm', 'magnitude_std_N': 'N', 'mx_Nmm': 'N mm', 'fx_N_per_mm': 'N/mm'}
    """
    out = {}
    for c in map(str, columns):
        for suffix, unit in _SUFFIX_UNITS:
            if c.endswith(suffix) and len(c) > len(suffix):
                out[c] = unit
                break
    return out


def parquet_metadata(columns: Iterable[str], *, inputs_digest: str, extra: Mapping | None = None) -> dict:
    """The contract-2 key-value metadata (``{str: str}``) of a Parquet file with ``columns``.

    ``extra``: further keys (values JSON-encoded unless they are strings).
    """
    from .. import __version__
    from ._config import CONTRACT

    md = {
        "crest_version": __version__,
        "contract": str(CONTRACT),
        "units": json.dumps(column_units(columns), sort_keys=True),
        "frame": BASE_FRAME,
        "inputs_digest": str(inputs_digest),
    }
    for k, v in (extra or {}).items():
        md[str(k)] = v if isinstance(v, str) else json.dumps(v, sort_keys=True, default=str)
    return md
