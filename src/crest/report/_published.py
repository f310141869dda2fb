"""The dissertation's published numbers, transcribed into ``published/*.csv``.

Every file's first line names its source (table, section); nothing here is a
result of crest.  Units are as printed (mm, cm, N); :func:`published` returns
them as DataFrames.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import pandas as pd

_DIR = Path(__file__).with_name("published")
TABLES = ("table_3_2", "table_3_3", "table_4_2", "table_4_3", "table_4_4", "quoted_means", "fig_2_6", "tendon_density")


@lru_cache(maxsize=None)
def _read(name: str) -> pd.DataFrame:
    return pd.read_csv(_DIR / f"{name}.csv", comment="#")


def published(name: str) -> pd.DataFrame:
    """One transcribed table (a copy): ``name`` is one of :data:`TABLES`."""
    if name not in TABLES:
        raise KeyError(f"no published table {name!r} (have {', '.join(TABLES)})")
    return _read(name).copy()


def source(name: str) -> str:
    """The citation line of a transcribed table."""
    with open(_DIR / f"{name}.csv", encoding="utf-8") as f:
        return f.readline().lstrip("# ").strip().removeprefix("source: ")


def quoted_mean(table: str, method: str, quantity: str) -> float:
    """A mean error quoted in the text (mm for location, N for magnitude); NaN if none."""
    q = _read("quoted_means")
    hit = q[(q["table"].astype(str) == table) & (q["method"] == method) & (q["quantity"] == quantity)]
    return float(hit["value"].iloc[0]) if len(hit) else float("nan")
