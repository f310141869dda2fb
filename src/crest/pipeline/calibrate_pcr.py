"""``crest calibrate`` for kind ``pcr``: Young's modulus from ``calibration.csv`` (§2.3).

``calibration.csv`` (docs/pcr.md): one row per loaded measurement, columns
``case, q1_mm … q6_mm, fx_N, fy_N, fz_N, dx_mm, dy_mm, dz_mm`` -- the actuator
strokes, the known force hung on the plate centre (base frame) and the plate
deflection the tracker measured from the unloaded pose at the same strokes.
E is found by bounded scalar minimisation of the squared deflection error
(``fminbnd``-like, :func:`crest.control.fit_youngs_modulus`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..control import fit_youngs_modulus, model_deflections
from ..mechanics import KinetostaticsError
from ..schemas import CrestInputError, check_case_id, load_config, read_csv, typed_frame
from .._files import atomic_write_parquet
from ..engine import output_dir, record_failures
from ._tables import CALIBRATION_COLUMNS

Q_COLUMNS = tuple(f"q{i}_mm" for i in range(1, 7))
F_COLUMNS = ("fx_N", "fy_N", "fz_N")
D_COLUMNS = ("dx_mm", "dy_mm", "dz_mm")
CALIBRATION_CSV_COLUMNS = {"case": "str", **{c: "float" for c in Q_COLUMNS + F_COLUMNS + D_COLUMNS}}


def read_calibration_csv(path) -> pd.DataFrame:
    """``calibration.csv`` validated (case ids safe and unique, numbers finite)."""
    df = read_csv(path, CALIBRATION_CSV_COLUMNS, what="calibration file (kind pcr)")
    if df.empty:
        raise CrestInputError(path, "has no rows")
    seen = set()
    for i, case in enumerate(df["case"]):
        check_case_id(case, path, row=i + 2)
        if case in seen:
            raise CrestInputError(path, "duplicate case id", case=case, row=i + 2, field="case")
        seen.add(case)
    return df


def calibration_frame(q, F, d, prefix: str = "cal") -> pd.DataFrame:
    """SI arrays ``q (N, 6), F (N, 3), d (N, 3)`` -> a ``calibration.csv`` table (file units)."""
    q, F, d = (np.atleast_2d(np.asarray(a, float)) for a in (q, F, d))
    rows = {"case": [f"{prefix}{i + 1:03d}" for i in range(len(q))]}
    rows.update({c: q[:, i] * 1e3 for i, c in enumerate(Q_COLUMNS)})
    rows.update({c: F[:, i] for i, c in enumerate(F_COLUMNS)})
    rows.update({c: d[:, i] * 1e3 for i, c in enumerate(D_COLUMNS)})
    return pd.DataFrame(rows)


def calibrate_pcr(dataset, out=None, *, log=print):
    """Fit E for a ``pcr`` dataset; writes ``DIR/calibration.parquet``; returns ``(table, failures)``.

    A case the model cannot hold at the configured E is recorded as a failure
    and left out of the fit.  A fit that ends on a bound of
    ``[calibrate] youngs_modulus_bounds_gpa`` is reported as a failure too (the
    value is still written).
    """
    dataset = Path(dataset)
    cfg = load_config(dataset / "crest.toml")
    path = dataset / "calibration.csv"
    df = read_calibration_csv(path)
    out_dir = output_dir(dataset, out)
    robot = cfg.robot.robot()
    q = df[list(Q_COLUMNS)].to_numpy() * 1e-3
    F = df[list(F_COLUMNS)].to_numpy()
    d = df[list(D_COLUMNS)].to_numpy() * 1e-3
    failures = []
    keep = np.ones(len(df), dtype=bool)
    for i, case in enumerate(df["case"]):
        try:
            model_deflections(robot, q[i : i + 1], F[i : i + 1])
        except KinetostaticsError as e:
            keep[i] = False
            failures.append((case, f"{path.name}: case {case!r}: {e}"))
            log(f"crest: {path}: case {case!r}: {e}")
    if not keep.any():
        raise CrestInputError(path, "no calibration case the model can hold (see failures.parquet)")
    try:
        fit = fit_youngs_modulus(robot, q[keep], F[keep], d[keep], bounds=cfg.calibrate.E_bounds)
    except KinetostaticsError as e:
        raise CrestInputError(path, f"the model cannot hold these loads at the fitted E: {e}") from None
    lo, hi = (b / 1e9 for b in cfg.calibrate.E_bounds)
    if fit.at_bound:
        failures.append(("youngs_modulus", f"calibrated E = {fit.E / 1e9:.4g} GPa is on a bound of [calibrate] youngs_modulus_bounds_gpa = [{lo:g}, {hi:g}]"))
    log(f"E = {fit.E / 1e9:.4g} ± {fit.std / 1e9:.2g} GPa from {fit.n_cases} case(s), RMS deflection error {fit.rms * 1e3:.3g} mm ({fit.evaluations} evaluations)")
    table = typed_frame(
        {
            "parameter": ["youngs_modulus", "deflection_rms"],
            "value": [fit.E / 1e9, fit.rms * 1e3],
            "std": [fit.std / 1e9, float("nan")],
            "unit": ["GPa", "mm"],
        },
        CALIBRATION_COLUMNS,
    )
    from ..engine import digest_inputs

    made_by = digest_inputs(dataset, ("crest.toml", "calibration.csv"))
    atomic_write_parquet(table, out_dir / "calibration.parquet", inputs_digest=made_by)
    record_failures(out_dir, "calibrate", failures, inputs_digest=made_by)
    return table, failures


def calibrated_modulus(out_dir) -> float | None:
    """E [Pa] from ``DIR/calibration.parquet`` if it has a ``youngs_modulus`` row, else None."""
    path = Path(out_dir) / "calibration.parquet"
    if not path.exists():
        return None
    t = pd.read_parquet(path)
    row = t[t["parameter"] == "youngs_modulus"]
    if row.empty:
        return None
    return float(row["value"].iloc[0]) * 1e9
