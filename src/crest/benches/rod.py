"""The dissertation's virtual bench: the 24 rod cases of Tables 3.2 and 3.3.

:func:`write_bench` writes, for the 200 mm and the 300 mm rod (1.4 mm spring
steel, E = 207 GPa, G = 79 GPa), a ``crest.toml`` and a ``LOADS.csv`` ready
for ``crest simulate``.  Table 3.2's 18 single loads are used as listed.  For
Table 3.3 only the base-force magnitude of each double load was measured, so
the individual magnitudes are chosen here: a fixed ratio between the two pegs
(opposite sides for an S-like shape, or the same side), scaled so that the
simulated base resultant ``|n0|`` equals the table's value.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..mechanics import PointLoads, Rod, solve_cantilever
from .._files import atomic_write_csv, atomic_write_text

#: Table 3.2: (rod length mm, test, location mm, magnitude N)
TABLE_3_2 = [
    (200, 1, 67, 4.17), (200, 2, 92, 1.71), (200, 3, 99, 4.29), (200, 4, 117, 0.89), (200, 5, 123, 2.32),
    (200, 6, 133, 3.15), (200, 7, 167, 0.32), (200, 8, 171, 0.88), (200, 9, 180, 1.34),
    (300, 10, 68, 4.96), (300, 11, 93, 2.24), (300, 12, 100, 4.43), (300, 13, 169, 0.40), (300, 14, 173, 0.99),
    (300, 15, 182, 1.35), (300, 16, 270, 0.11), (300, 17, 272, 0.27), (300, 18, 278, 0.40),
]  # fmt: skip
#: Table 3.3: (rod length mm, test, (s1, s2) mm, base force magnitude N, chosen ratio F2/F1)
TABLE_3_3 = [
    (200, 1, (67, 194), 8.60, -0.3),
    (200, 2, (92, 168), 5.16, -0.25),
    (200, 3, (108, 193), 3.62, 0.3),
    (300, 4, (94, 272), 4.01, -0.2),
    (300, 5, (169, 300), 1.89, -0.3),
    (300, 6, (173, 275), 2.67, -0.2),
]
#: (mm_per_px, base_px): every case's rod stays inside the 1920 x 1080 frame (the largest
#: excursions are -80/+111 mm across the 200 mm rod, -40/+160 mm across the 300 mm rod)
CAMERA = {200: (0.2, (100.0, 640.0)), 300: (0.21, (100.0, 850.0))}

TOML = """contract = 1

[dataset]
kind = "rod-image"
name = "bench-{L}"

[rod]
length_mm = {L:.1f}
diameter_mm = 1.4
youngs_modulus_gpa = 207.0
shear_modulus_gpa = 79.0

[camera]
mm_per_px = {mmpp}
base_px = [{bx:.1f}, {by:.1f}]
base_direction_deg = 0.0

[estimate]
method = "dirac"
n_loads = 1
fourier_terms = 21
"""


def rod_for(L_mm: float) -> Rod:
    return Rod.circular(L=L_mm * 1e-3, diameter=1.4e-3, E=207e9, G=79e9)


def double_magnitudes(L_mm, s_mm, resultant, ratio):
    """``(F1, F2)`` [N] with ``F2 = ratio F1`` whose base resultant is ``resultant`` (secant on the scale)."""
    rod = rod_for(L_mm)
    s = np.asarray(s_mm, dtype=float) * 1e-3

    def n0(F1):
        F = np.array([[F1, 0, 0], [ratio * F1, 0, 0]])
        res = solve_cantilever(rod, [(PointLoads(s=s, F=F), np.zeros(0))])
        return float(np.linalg.norm(res.n0[0]))

    a = resultant / abs(1 + ratio)
    fa = n0(a) - resultant
    b = a * 1.05
    fb = n0(b) - resultant
    for _ in range(30):
        if abs(fb) < 1e-9:
            break
        a, b, fa = b, b - fb * (b - a) / (fb - fa), fb
        fb = n0(b) - resultant
    return b, ratio * b


def bench_loads(L_mm: int) -> pd.DataFrame:
    """``LOADS.csv`` rows (``case, load, s_mm, fx_N, fy_N``) of one rod's bench cases."""
    rows = []
    for L, test, s, F in TABLE_3_2:
        if L == L_mm:
            rows.append((f"single-{test:02d}", 1, float(s), float(F), 0.0))
    for L, test, (s1, s2), R, ratio in TABLE_3_3:
        if L == L_mm:
            F1, F2 = double_magnitudes(L, (s1, s2), R, ratio)
            rows.append((f"double-{test:02d}", 1, float(s1), round(F1, 4), 0.0))
            rows.append((f"double-{test:02d}", 2, float(s2), round(F2, 4), 0.0))
    return pd.DataFrame(rows, columns=["case", "load", "s_mm", "fx_N", "fy_N"])


def write_bench(folder) -> dict:
    """Write ``folder/rod-200/{crest.toml, LOADS.csv}`` and ``rod-300/...``; returns ``{L: folder}``."""
    folder = Path(folder)
    out = {}
    for L_mm in (200, 300):
        d = folder / f"rod-{L_mm}"
        mmpp, (bx, by) = CAMERA[L_mm]
        atomic_write_text(d / "crest.toml", TOML.format(L=float(L_mm), mmpp=mmpp, bx=bx, by=by))
        atomic_write_csv(bench_loads(L_mm), d / "LOADS.csv")
        out[L_mm] = d
    return out
