"""Simulated rod-image datasets for the segment tests (built with ``crest simulate``'s renderer).

``make_dataset`` renders each case once (about 1 s per image); tests share
them through session-scoped fixtures.  ``polyline_distance`` is the accuracy
metric of issue 3: distance of each extracted point to the true centreline.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

TOML = """contract = 1

[dataset]
kind = "rod-image"

[rod]
length_mm = {length}
diameter_mm = 1.4
youngs_modulus_gpa = 207.0
shear_modulus_gpa = 79.0

[camera]
mm_per_px = 0.15
base_px = [{bx}, {by}]
base_direction_deg = {deg}
"""

#: loads for a 200 mm rod: straight, one load, two opposite loads (an inflection)
LOADS_200 = """case,load,s_mm,fx_N,fy_N
straight,0,,0,0
one,1,120,1.5,0
two,1,90,2.0,0
two,2,180,-0.8,0
"""
#: a 150 mm rod fits vertically in 1080 rows at 0.15 mm/px
LOADS_150 = """case,load,s_mm,fx_N,fy_N
one,1,100,2.0,0
two,1,60,2.5,0
two,2,140,-1.5,0
"""


def make_dataset(root: Path, options, *, loads=LOADS_200, length=200.0, base=(120.0, 540.3), deg=0.0, seed=0) -> Path:
    """A dataset folder under ``root`` with images rendered with ``options`` (a ``RenderOptions``).

    The default base row is 540.3, not a whole pixel: the renderer's 3x3
    supersampling puts a straight rod's edges exactly on sub-sample rows when
    the centreline sits on a pixel row, which biases its coverage by up to 1/9.
    """
    from crest.pipeline.simulate import simulate

    root.mkdir(parents=True, exist_ok=True)
    (root / "crest.toml").write_text(TOML.format(length=length, bx=base[0], by=base[1], deg=deg))
    (root / "loads.csv").write_text(loads)
    out = root / "ds"
    simulate(root / "loads.csv", root / "crest.toml", out, options=options, seed=seed, overwrite=True, log=lambda m: None)
    return out


def polyline_distance(p: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance (M,) from each point ``p`` (M, 2) to the polyline ``poly`` (K, 2)."""
    a, b = poly[:-1], poly[1:]
    ab = b - a
    ap = p[:, None, :] - a[None]
    t = np.clip((ap * ab[None]).sum(-1) / (ab * ab).sum(-1)[None], 0.0, 1.0)
    return np.linalg.norm(ap - t[..., None] * ab[None], axis=-1).min(axis=1)


def true_centreline(dataset: Path, case: str) -> np.ndarray:
    """(K, 2) true (x_mm, z_mm) of ``case`` from ``true_shapes.parquet`` (0.25 mm spacing)."""
    g = pd.read_parquet(dataset / "true_shapes.parquet")
    g = g[g["case"] == case].sort_values("s_mm")
    return g[["x_mm", "z_mm"]].to_numpy()


def accuracy(shape_xz: np.ndarray, length_mm: float, truth_xz: np.ndarray, true_length_mm: float) -> dict:
    """The issue's metrics of one extracted shape (mm)."""
    d = polyline_distance(shape_xz, truth_xz)
    return {
        "mean": float(d.mean()),
        "max": float(d.max()),
        "length_rel": abs(length_mm / true_length_mm - 1.0),
        "tip": float(np.linalg.norm(shape_xz[-1] - truth_xz[-1])),
        "base": float(np.linalg.norm(shape_xz[0] - truth_xz[0])),
    }
