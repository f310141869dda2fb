"""A worker's tables as Arrow tables with the declared column types, and their assembly.

``columns`` of a table are as for :func:`crest.schemas.typed_frame` (``{name: type}``) or None.
:func:`pack` runs where the case ran (a pool or dask worker), so the parent only writes the
cache entry's bytes and concatenates the Arrow tables (issue 17, item 4).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from ..schemas import typed_frame
from ._progress import one_line
from ._types import CaseFailed, CaseOutput

_ARROW_TYPES = {"string": pa.string(), "int64": pa.int64(), "float64": pa.float64(), "bool": pa.bool_()}


def to_table(case: str, df: pd.DataFrame, cols) -> pa.Table:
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


def normalize(case: str, out: CaseOutput, tables: Mapping, files: Mapping):
    """``(arrow tables, side-file bytes)`` of a worker's answer; :class:`CaseFailed` when it
    returned something the stage did not declare or that is not a table / bytes."""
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
            arrow[name] = to_table(case, df, tables[name])
        except (pa.ArrowException, ValueError, TypeError) as e:
            raise CaseFailed(f"table {name}: {one_line(e)}") from None
    blobs = {}
    for name, data in out.files.items():
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise CaseFailed(f"file {name} is a {type(data).__name__}, not bytes")
        blobs[name] = bytes(data)
    return arrow, blobs


@dataclass
class Packed:
    """A worker's answer ready to commit: ``tables`` (Arrow, declared types), ``parquet`` (each
    table's cache file, the bytes ``pq.write_table`` writes), ``files`` (side-file bytes) and
    the worker's ``failure`` / ``note``."""

    tables: dict
    parquet: dict
    files: dict
    failure: str | None = None
    note: str | None = None


def pack(case: str, out: CaseOutput, tables: Mapping, files: Mapping) -> Packed:
    """:func:`normalize` a worker's answer and encode its cache files; :class:`CaseFailed` as there."""
    arrow, blobs = normalize(case, out, tables, files)
    parquet = {}
    for name, tbl in arrow.items():
        sink = pa.BufferOutputStream()
        pq.write_table(tbl, sink)
        parquet[name] = sink.getvalue().to_pybytes()
    return Packed(arrow, parquet, blobs, out.failure, out.note)


def combine(parts, cols) -> pd.DataFrame:
    """The cases' Arrow tables, in order, as one typed DataFrame (empty with ``cols`` when none).

    A table whose columns are exactly the declared ones, with their declared types, comes out
    of Arrow with the declared dtypes directly (strings as ``string``) and skips
    :func:`~crest.schemas.typed_frame` (a third of the time; the same frame, the same Parquet
    bytes); any other goes through it as before."""
    if not parts:
        df = pd.DataFrame(columns=list(cols or []))
        return typed_frame(df, cols) if cols else df
    tbl = pa.concat_tables(parts, promote_options="permissive")
    if cols and tbl.column_names == list(cols) and all(tbl.schema.field(c).type == _ARROW_TYPES.get(t) for c, t in cols.items()):
        df = tbl.to_pandas(types_mapper=_STRING_AS_DECLARED.get)
        if all(df[c].dtype == pd.api.types.pandas_dtype(t) for c, t in cols.items()):  # not when nulls changed a dtype
            return df
    df = tbl.to_pandas()
    return typed_frame(df, cols) if cols else df


#: Arrow -> pandas: strings as the contract's ``string`` dtype (what typed_frame casts them to)
_STRING_AS_DECLARED = {pa.string(): pd.StringDtype()}
