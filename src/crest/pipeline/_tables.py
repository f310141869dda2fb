"""Output tables that the stages of several robot kinds write alike.

Column dtypes (pandas) of ``DIR/estimates.parquet`` (the contract columns, base moment
included), ``fits.parquet`` (a fitted centreline or backbone, mm), ``distribution.parquet``
(force per length, N/mm) and ``calibration.parquet`` (``parameter, value, std, unit``), and
the per-case line ``crest estimate`` prints for every kind.
"""

from __future__ import annotations

from ..schemas._tables import ESTIMATES_COLUMNS  # noqa: F401  (the contract columns, re-exported)

FITS_COLUMNS = {"case": "string", "s_mm": "float64", "x_mm": "float64", "y_mm": "float64", "z_mm": "float64"}
DISTRIBUTION_COLUMNS = {"case": "string", "s_mm": "float64", "fx_N_per_mm": "float64", "fy_N_per_mm": "float64", "fz_N_per_mm": "float64"}
CALIBRATION_COLUMNS = {"parameter": "string", "value": "float64", "std": "float64", "unit": "string"}


def case_line(method, loads, n0, n0_std, m0, rms_mm) -> str:
    """The per-case line after ``estimate: <case>: `` (the engine prints the case id).

    ``loads``: ``[(magnitude [N], its sigma, s [mm], its sigma)]``; ``n0`` [N] the base force
    (load-0 row) with its sigma, ``m0`` [N mm] the base moment's norm, ``rms_mm`` the fit's RMS.
    """
    txt = ", ".join(f"{f:.3f}±{fs:.3f} N at {s:.1f}±{ss:.1f} mm" for f, fs, s, ss in loads)
    return f"{method}: {txt or 'no loads'}; |n0| {n0:.3f}±{n0_std:.3f} N, |m0| {m0:.1f} N mm; rms {rms_mm:.3f} mm"
