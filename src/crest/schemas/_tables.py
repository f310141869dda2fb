"""CSV inputs and Parquet outputs of the contract: columns, dtypes, unit conversion at the edge."""

from __future__ import annotations

import io
import math
import re
from pathlib import Path

import numpy as np
import pandas as pd

from ._errors import CrestInputError

#: A case id must be usable as a file stem: no path separators or control characters.
_CASE_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,127}$")

SHAPES_COLUMNS = {"case": "string", "point": "int64", "s_mm": "float64", "x_mm": "float64", "y_mm": "float64", "z_mm": "float64"}
TRUE_SHAPES_COLUMNS = {"case": "string", "s_mm": "float64", "x_mm": "float64", "y_mm": "float64", "z_mm": "float64"}
TRUTH_COLUMNS = {"case": "string", "load": "int64", "s_mm": "float64", "magnitude_N": "float64"}
FAILURES_COLUMNS = {"case": "string", "stage": "string", "reason": "string"}
#: estimates.parquet, every kind: contract 1, then the contract-2 base moment (N mm, base frame;
#: on the ``load = 0`` row only, NaN on the load rows)
ESTIMATES_COLUMNS = {
    "case": "string", "method": "string", "load": "int64", "s_mm": "float64", "magnitude_N": "float64",
    "fx_N": "float64", "fy_N": "float64", "fz_N": "float64", "s_std_mm": "float64", "magnitude_std_N": "float64",
    "rms_mm": "float64", "converged": "bool", "mx_Nmm": "float64", "my_Nmm": "float64", "mz_Nmm": "float64",
}


def check_case_id(case: str, file, row=None) -> str:
    """Return ``case`` if it is a safe id (letters, digits, ``_ . -``), else raise."""
    if not isinstance(case, str) or not _CASE_RE.fullmatch(case) or case in (".", ".."):
        raise CrestInputError(file, f"case id {case!r} must be 1-128 letters, digits, '_', '.' or '-' (it names files)", row=row, field="case")
    return case


def check_case_ids(df: pd.DataFrame, file) -> pd.DataFrame:
    """``df`` if every id in its ``case`` column is safe (:func:`check_case_id`), else a one-line error.

    For crest's own tables read back from DIR (``estimates.parquet`` ...) before their ids
    name files: a file that holds ``../../x`` was not written by crest, and is not trusted.
    """
    if "case" in df.columns:
        for c in pd.unique(df["case"].astype(str)):
            check_case_id(c, file)
    return df


#: CSV limits (docs/engine.md, "Limits"): bytes read at most, and data rows
CSV_MAX_BYTES = 128 << 20
CSV_MAX_ROWS = 1_000_000


def read_csv(path, columns: dict, *, what: str = "file") -> pd.DataFrame:
    """Read a CSV and check ``columns`` (name -> "str" | "int" | "float" | "float?").

    ``float?`` allows empty cells (NaN).  Rows are numbered as in a spreadsheet
    (header is row 1).  Extra columns are kept untouched.  At most :data:`CSV_MAX_BYTES`
    are read (a link to ``/dev/zero`` is refused, not read until memory runs out) and at
    most :data:`CSV_MAX_ROWS` data rows are accepted.
    """
    path = Path(path)
    try:
        with open(path, "rb") as f:
            data = f.read(CSV_MAX_BYTES + 1)
    except FileNotFoundError:
        raise CrestInputError(path, f"{what} not found") from None
    except IsADirectoryError:
        raise CrestInputError(path, f"is a folder, expected the {what} (CSV)") from None
    except OSError as e:
        raise CrestInputError(path, f"cannot read: {e.strerror or type(e).__name__}") from None
    if len(data) > CSV_MAX_BYTES:
        raise CrestInputError(path, f"larger than {CSV_MAX_BYTES >> 20} MiB, crest's limit for a CSV file")
    try:
        df = pd.read_csv(io.BytesIO(data), dtype=str, keep_default_na=False, skipinitialspace=True)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, OSError) as e:
        raise CrestInputError(path, f"cannot parse CSV: {str(e).splitlines()[0] if str(e) else type(e).__name__}") from None
    if len(df) > CSV_MAX_ROWS:
        raise CrestInputError(path, f"{len(df)} rows: more than {CSV_MAX_ROWS}, crest's limit for a CSV file")
    # pandas renames a repeated header "x" to "x.1"; check the header as written
    header = [str(c).strip() for c in pd.read_csv(io.BytesIO(data), header=None, nrows=1, dtype=str, keep_default_na=False).iloc[0]] if len(df.columns) else []
    df.columns = [c.strip() for c in df.columns]
    dup = [c for i, c in enumerate(header) if c in header[:i]]
    if len(dup):
        raise CrestInputError(path, "duplicate column", field=dup[0])
    for col in columns:
        if col not in df.columns:
            raise CrestInputError(path, f"missing column (needs {', '.join(columns)})", field=col)
    out = df.copy()
    for col, kind in columns.items():
        vals = df[col].str.strip()
        if kind == "str":
            for i, v in enumerate(vals):
                if v == "":
                    raise CrestInputError(path, "empty value", row=i + 2, field=col)
            out[col] = vals.astype("string")
            continue
        parsed = np.empty(len(vals))
        for i, v in enumerate(vals):
            if v == "":
                if kind == "float?":
                    parsed[i] = math.nan
                    continue
                raise CrestInputError(path, "empty value", row=i + 2, field=col)
            try:
                x = float(v)
            except ValueError:
                raise CrestInputError(path, f"not a number: {v!r}", row=i + 2, field=col) from None
            if not math.isfinite(x):
                raise CrestInputError(path, f"must be finite, got {v!r}", row=i + 2, field=col)
            if kind == "int" and x != int(x):
                raise CrestInputError(path, f"must be an integer, got {v!r}", row=i + 2, field=col)
            parsed[i] = x
        out[col] = parsed.astype("int64") if kind == "int" else parsed
    return out


def typed_frame(rows: dict | pd.DataFrame, columns: dict) -> pd.DataFrame:
    """A DataFrame with exactly the contract dtypes for ``columns`` (others kept after)."""
    df = pd.DataFrame(rows)
    for col, dt in columns.items():
        if col not in df:
            df[col] = pd.Series(dtype=dt)
        df[col] = df[col].astype(dt)
    rest = [c for c in df.columns if c not in columns]
    return df[list(columns) + rest].reset_index(drop=True)


def n_loads_value(value, *, low: int = 0, auto: bool = True):
    """A per-case ``n_loads`` (cases.csv, ``--n-loads``): an integer from ``low`` to
    :data:`~crest.schemas._config.N_LOADS_MAX`, or ``"auto"`` when ``auto``; else ``ValueError``
    whose message names the bound (``0``, ``-1``, ``1.5``, ``inf``, ``two`` all are)."""
    from ._config import N_LOADS_MAX

    v = str(value).strip()
    if auto and v == "auto":
        return "auto"
    want = f"must be an integer from {low} to {N_LOADS_MAX}" + (" or auto" if auto else "")
    try:
        x = float(v)
    except ValueError:
        raise ValueError(f"{want}, got {v!r}") from None
    if not math.isfinite(x) or x != int(x) or not low <= int(x) <= N_LOADS_MAX:
        raise ValueError(f"{want}, got {v!r}")
    return int(x)


def n_loads_column(cases: pd.DataFrame, file, *, auto: bool = True):
    """``({case: K}, {case: reason})`` from the ``n_loads`` column of a cases table (empty
    cells: not set).  A bad value (``0`` is allowed here; ``-1``, ``1.5``, ``inf``, ``two``, ``11``
    are not) fails only its case: the reason names the file, case, row, field and bound."""
    ok, bad = {}, {}
    if "n_loads" not in cases.columns:
        return ok, bad
    for i, (c, v) in enumerate(zip(cases["case"].astype(str), cases["n_loads"])):
        if v is None or (isinstance(v, float) and math.isnan(v)) or not str(v).strip():
            continue
        try:
            ok[c] = n_loads_value(v, auto=auto)
        except ValueError as e:
            bad[c] = str(CrestInputError(file, str(e), case=c, row=i + 2, field="n_loads"))
    return ok, bad


#: a text cell a spreadsheet would run as a formula starts with one of these (OWASP CSV injection)
_FORMULA_START = ("=", "+", "-", "@", "\t", "\r")


def formula_safe(df: pd.DataFrame) -> pd.DataFrame:
    """``df`` for a CSV a person may open in a spreadsheet: every *text* cell that starts like a
    formula (``=``, ``+``, ``-``, ``@``, tab, CR) is prefixed with ``'``; numbers are untouched."""
    out = None
    for col in df.columns:
        s = df[col]
        if not (pd.api.types.is_object_dtype(s) or pd.api.types.is_string_dtype(s)):
            continue
        hit = s.map(lambda v: isinstance(v, str) and v.startswith(_FORMULA_START))
        if hit.any():
            out = df.copy() if out is None else out
            out[col] = s.astype(object).where(~hit, "'" + s.astype(str))
    return df if out is None else out
