"""What the simulators of every robot kind share: ``LOADS.csv`` and the digest of a
simulated dataset's inputs (``true_shapes.parquet``'s ``inputs_digest``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..schemas import CrestInputError, check_case_id, read_csv


def read_loads(path, L: float) -> dict[str, pd.DataFrame]:
    """``LOADS.csv`` grouped by case, validated against the rod length ``L`` [m]."""
    df = read_csv(path, {"case": "str", "load": "int", "s_mm": "float?", "fx_N": "float", "fy_N": "float"}, what="loads file")
    if df.empty:
        raise CrestInputError(path, "has no rows")
    out = {}
    for i, row in enumerate(df.itertuples(index=False)):
        check_case_id(row.case, path, row=i + 2)
        if row.load < 0:
            raise CrestInputError(path, f"must be 0 (no load) or a 1-based index, got {row.load}", row=i + 2, field="load")
        if row.load > 0:
            if np.isnan(row.s_mm):
                raise CrestInputError(path, "empty value", row=i + 2, field="s_mm")
            if not 0.0 <= row.s_mm <= L * 1e3:
                raise CrestInputError(path, f"{row.s_mm:g} mm is outside the rod [0, {L * 1e3:g}] mm", row=i + 2, field="s_mm")
        elif row.fx_N != 0 or row.fy_N != 0:
            raise CrestInputError(path, "a load = 0 row marks an unloaded case and must have zero components", row=i + 2, field="fx_N")
    for case, g in df.groupby("case", sort=False):
        dup = g["load"][g["load"] > 0].duplicated()
        if dup.any():
            raise CrestInputError(path, f"load {int(g['load'][dup].iloc[0])} listed twice", case=case, field="load")
        out[str(case)] = g[g["load"] > 0].sort_values("load")
    return out


def inputs_digest(loads_csv, config_path, **settings) -> str:
    """The ``inputs_digest`` of a simulated dataset's ``true_shapes.parquet``: LOADS.csv, the
    config (tensions.csv beside LOADS.csv for tendon robots) and the simulation settings."""
    from ..engine import digest_bytes, digest_file, digest_settings

    loads_csv = Path(loads_csv)
    files = [digest_file(loads_csv), digest_file(config_path), digest_file(loads_csv.with_name("tensions.csv"))]
    return digest_bytes(*files, digest_settings(settings))
