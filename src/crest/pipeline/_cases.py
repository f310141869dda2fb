"""``DATASET/cases.csv`` as the stages read it: each case's role and its number of loads.

The file is optional (columns ``case`` and, optionally, ``role`` -- ``test`` or
``calibration`` -- and ``n_loads``).  A bad ``n_loads`` value fails only its own case
(:func:`crest.schemas.n_loads_column`), never the stage.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from ..schemas import CrestInputError, n_loads_column, read_csv


def cases_table(dataset) -> pd.DataFrame:
    """``cases.csv`` with its ``role`` column filled (``test`` by default) and checked."""
    path = Path(dataset) / "cases.csv"
    if not path.exists():
        return pd.DataFrame({"case": pd.Series(dtype="string"), "role": pd.Series(dtype="string")})
    df = read_csv(path, {"case": "str"}, what="cases file")
    if "role" not in df:
        df["role"] = "test"
    df["role"] = df["role"].fillna("test").replace("", "test")
    bad = df[~df["role"].isin(["test", "calibration"])]
    if len(bad):
        raise CrestInputError(path, f"role must be test or calibration, got {bad['role'].iloc[0]!r}", case=str(bad["case"].iloc[0]), field="role")
    return df


def case_roles(dataset) -> tuple[dict, dict]:
    """``({case: role}, {case: n_loads})`` from DATASET/cases.csv (either may be empty)."""
    cases = cases_table(dataset)
    role = dict(zip(cases["case"].astype(str), cases["role"].astype(str)))
    per_case_k, _ = n_loads_column(cases, Path(dataset) / "cases.csv", auto=False)  # bad ones: bad_n_loads
    return role, per_case_k


def bad_n_loads(dataset) -> dict:
    """``{case: reason}`` for the cases.csv ``n_loads`` values that are not an integer 0..10:
    each fails its own case in ``crest estimate`` (never a dropped case nor a whole-stage error)."""
    return n_loads_column(cases_table(dataset), Path(dataset) / "cases.csv", auto=False)[1]


def case_n_loads(dataset):
    """Per-case ``n_loads`` from ``cases.csv`` (optional file and column, ``"auto"`` allowed):
    ``({case: K}, {case: reason})``, a bad value failing only its case."""
    path = Path(dataset) / "cases.csv"
    if not path.exists():
        return {}, {}
    return n_loads_column(read_csv(path, {"case": "str"}, what="cases file"), path)


def has_calibration_cases(dataset: Path, cfg=None) -> bool:
    """True when ``cases.csv`` has a case with ``role = calibration``."""
    path = Path(dataset) / "cases.csv"
    if not path.exists():
        return False
    df = read_csv(path, {"case": "str"}, what="cases file")
    return "role" in df.columns and bool((df["role"].str.strip() == "calibration").any())
