"""The bench's 200 mm single-07 (0.32 N at 167 mm), seed 0, from ``crest simulate`` to the fit.

Its last 5.6 mm lie over a dark pegboard hole whose rim is ~1.3 px past the tip, and the hole's
rim crosses the background zones of the sections 23-26 px before the tip obliquely.  Before the
fix those two sections were kept (widths 7.5 and 8.5 px for 6.8: one edge pulled outward, their
centres 0.05/0.1 mm off) and held the spline's end, which swung 0.13 mm off; the tip, unmixed
against the board past the rim, was 0.6 px (0.12 mm) too far.  ``crest estimate`` then refused
the fit: residual noise 4.4x the data's own ("the model does not explain the shape").
"""

from __future__ import annotations

import cv2
import numpy as np
import pandas as pd
import pytest
from scipy.interpolate import CubicSpline

from crest.estimation import estimate_rod
from crest.benches.rod import rod_for, write_bench
from crest.pipeline.segment import segment_case
from crest.pipeline.simulate import simulate
from crest.schemas import base_from_pixel, load_config

CASE = "single-07"


@pytest.fixture(scope="module")
def bench_case(tmp_path_factory):
    root = tmp_path_factory.mktemp("bench07")
    inputs = write_bench(root / "inputs")[200]
    loads = inputs / "LOADS.csv"
    df = pd.read_csv(loads)
    df[df["case"] == CASE].to_csv(loads, index=False)
    ds = root / "ds"
    simulate(loads, inputs / "crest.toml", ds, seed=0, log=lambda *a: None)
    cfg = load_config(ds / "crest.toml")
    shape = segment_case(cv2.imread(str(ds / "images" / f"{CASE}.png")), cfg)
    truth = pd.read_parquet(ds / "true_shapes.parquet")
    return cfg, shape, truth[truth["case"] == CASE]


def test_tip_over_the_hole_is_extracted(bench_case):
    cfg, shape, truth = bench_case
    q = base_from_pixel(cfg.camera, shape.points) * 1e3  # (N, 3) [mm]
    true = CubicSpline(truth["s_mm"].to_numpy(), truth[["x_mm", "y_mm", "z_mm"]].to_numpy())
    s = np.linspace(0.0, 200.0, 200001)
    dense = true(s)
    d = np.min(np.linalg.norm(q[-5:, None, [0, 2]] - dense[None, :, [0, 2]], axis=2), axis=1)
    # length: the bench's other 200 mm cases are within 0.03 mm; measured +0.004 mm (before +0.127)
    assert abs(shape.length * cfg.camera.mm_per_px - 200.0) < 0.04
    # tip: 0.05 mm = 0.25 px, the worst tip error of the accuracy table's default-noise row
    # (0.046 mm); measured 0.020 mm (before 0.175 mm)
    assert np.linalg.norm(q[-1] - dense[-1]) < 0.05, q[-1] - dense[-1]
    # last 11 mm (5 points) across the rod: the degraded-image bound 0.06 mm (measured
    # <= 0.022 mm, the renderer's ~0.02 mm offset of every point; before 0.13 mm); the truth's
    # 0.001 mm grid adds < 0.0001 mm
    assert d.max() < 0.06, d


@pytest.mark.parametrize("method", ["dirac", "fourier"])
def test_the_fit_is_accepted_and_finds_the_load(bench_case, method):
    cfg, shape, _ = bench_case
    q = base_from_pixel(cfg.camera, shape.points)
    q[:, 1] = 0.0
    fit = estimate_rod(rod_for(200), q, shape.s * cfg.camera.mm_per_px * 1e-3, method=method, n_loads=1)
    # the estimator's own acceptance (residual noise within 3x the data's); measured 1.7x (before 4.4x / 3.8x)
    assert fit.converged, fit.message
    (ld,) = fit.loads
    # Table 3.2 test 7: 0.32 N at 167 mm; measured dirac 0.319 N at 167.1 mm, fourier 0.324 N at
    # 165.6 mm: within the dissertation's bench errors (~5 % of the load, ~3 mm)
    assert abs(ld.magnitude - 0.32) < 0.05 * 0.32, ld.magnitude
    assert abs(ld.s * 1e3 - 167.0) < 3.0, ld.s
