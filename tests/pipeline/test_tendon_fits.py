"""DIR/fits.parquet of crest estimate for kind tendon-tracker, and the report's model curve.

Data: crest simulate (tracker noise 0.2 mm, tension noise 0.05 N, seed 0) of two
Table 4.2 cases of the 1-DoF robot, whose tracker frame is then moved off the base
frame by a known rigid motion (1 deg, a few mm): the fitted backbone must come out in
that tracker frame, i.e. the estimator's registration twist zeta must be applied.
"""

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from crest.cli._app import app
from crest.pipeline.estimate import FITS_COLUMNS
from crest.pipeline.simulate import simulate
from crest.benches.tendon import write_bench_inputs

runner = CliRunner()

CASES = ["single-in-04", "single-out-10"]
L_MM = 400.0  # the 1-DoF bench robot's length (crest.benches.tendon.config_text)
# tracker frame = T base frame: rotation 1 deg about (1, 1, 0)/sqrt 2, then this shift;
# well inside the registration prior (2 deg, 5 mm one sigma), far outside the noise:
# without the registration the tip would be off by ~400 mm x 1 deg ~ 7 mm
ANGLE, AXIS, SHIFT_MM = np.radians(1.0), np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0), np.array([2.0, -3.0, 1.5])


def _rotation():
    W = np.array([[0, -AXIS[2], AXIS[1]], [AXIS[2], 0, -AXIS[0]], [-AXIS[1], AXIS[0], 0]])
    return np.eye(3) + np.sin(ANGLE) * W + (1 - np.cos(ANGLE)) * W @ W


def _moved(P_mm):
    return P_mm @ _rotation().T + SHIFT_MM


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    root = tmp_path_factory.mktemp("fits")
    loads = write_bench_inputs(root / "in", "1dof", only=CASES)
    ds = root / "ds"
    assert simulate(loads, loads.with_name("crest.toml"), ds, log=lambda m: None) == []
    # every case (the calibration poses too) seen from the moved tracker
    tr = pd.read_csv(ds / "tracker.csv")
    tr[["x_mm", "y_mm", "z_mm"]] = _moved(tr[["x_mm", "y_mm", "z_mm"]].to_numpy(float))
    tr.to_csv(ds / "tracker.csv", index=False)
    # density and registration prior from crest calibrate, as in the dissertation's workflow
    text = (ds / "crest.toml").read_text().replace("linear_density_kg_per_m", "# linear_density_kg_per_m")
    (ds / "crest.toml").write_text(text)
    r = runner.invoke(app, ["calibrate", str(ds)])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["estimate", str(ds)])
    assert r.exit_code == 0, r.output
    return ds


def _distance_to_polyline(P, q):
    """Distance [mm] from q (3,) to the polyline through P (Q, 3) (its segments, not just its points)."""
    a, d = P[:-1], np.diff(P, axis=0)
    t = np.clip(np.einsum("ij,ij->i", q - a, d) / np.einsum("ij,ij->i", d, d), 0.0, 1.0)
    return float(np.linalg.norm(a + t[:, None] * d - q, axis=1).min())


def _fits(ds):
    return pd.read_parquet(ds / "crest-out" / "fits.parquet")


def test_fits_table_layout_and_spacing(ds):
    fits = _fits(ds)
    assert list(fits.columns) == list(FITS_COLUMNS)
    assert {c: str(t) for c, t in fits.dtypes.items()} == FITS_COLUMNS
    est = pd.read_parquet(ds / "crest-out" / "estimates.parquet")
    assert list(dict.fromkeys(fits["case"])) == list(dict.fromkeys(est["case"])) == CASES
    for case, g in fits.groupby("case", sort=False):
        s = g["s_mm"].to_numpy()
        P = g[["x_mm", "y_mm", "z_mm"]].to_numpy()
        assert s[0] == 0.0 and s[-1] == pytest.approx(L_MM, abs=1e-9)
        assert np.all(np.diff(s) > 0) and np.diff(s).max() <= 0.5 + 1e-9  # contract: at most 0.5 mm apart
        # and apart in space too (an inextensible-ish backbone: chord <= arc, v ~ e3)
        assert np.linalg.norm(np.diff(P, axis=0), axis=1).max() <= 0.5 + 1e-6


def test_backbone_follows_the_true_shape_in_the_tracker_frame(ds):
    fits, true = _fits(ds), pd.read_parquet(ds / "true_shapes.parquet")
    for case in CASES:
        g, t = fits[fits.case == case], true[true.case == case]
        s = g["s_mm"].to_numpy()
        P = g[["x_mm", "y_mm", "z_mm"]].to_numpy()
        T = _moved(np.stack([np.interp(s, t["s_mm"], t[k]) for k in ("x_mm", "y_mm", "z_mm")], axis=1))
        d = np.linalg.norm(P - T, axis=1)
        # ~5 free unknowns (load 4, tension 1; zeta pinned by the calibration prior) fitted
        # to D = 9 markers of sigma 0.2 mm per axis: the curve's error at a point is about
        # sigma sqrt(5 / 9) ~ 0.15 mm per axis, 0.26 mm in 3D (1 sigma). Measured max
        # 0.23 / 0.17 mm, rms 0.16 / 0.09 mm. Bounds: max 0.6 mm (> 2 sigma at the worst
        # point), rms 0.3 mm. A curve left in the base frame is 4-10 mm off.
        assert d.max() < 0.6 and np.sqrt(np.mean(d**2)) < 0.3, (case, d.max())


def test_backbone_passes_through_the_markers(ds):
    fits = _fits(ds)
    shapes = pd.read_parquet(ds / "crest-out" / "shapes.parquet")
    est = pd.read_parquet(ds / "crest-out" / "estimates.parquet").query("load == 0").set_index("case")
    for case in CASES:
        g, m = fits[fits.case == case], shapes[shapes.case == case].sort_values("point")
        s, P = g["s_mm"].to_numpy(), g[["x_mm", "y_mm", "z_mm"]].to_numpy()
        M = m[["x_mm", "y_mm", "z_mm"]].to_numpy()
        # the curve at each marker's disk: its RMS distance to the markers IS the fit's
        # rms_mm (same model, same registration); linear interpolation between points
        # 0.5 mm apart adds at most kappa h^2 / 8 < 1e-3 mm (kappa < 10 /m here)
        at_disk = np.stack([np.interp(m["s_mm"], s, P[:, k]) for k in range(3)], axis=1)
        rms = np.sqrt(np.mean(np.sum((at_disk - M) ** 2, axis=1)))
        assert rms == pytest.approx(est.loc[case, "rms_mm"], abs=1e-3)
        # the closest point of the curve is no farther than the disk's point
        nearest = np.array([_distance_to_polyline(P, q) for q in M])
        assert np.sqrt(np.mean(nearest**2)) <= est.loc[case, "rms_mm"] + 1e-3
        # every marker within 4 sigma sqrt 3 (3D noise of 0.2 mm per axis) of the curve
        assert nearest.max() < 4 * 0.2 * np.sqrt(3)


def test_report_draws_the_model_backbone(ds):
    from crest.pipeline.report import read_inputs
    from crest.report import dataset_page

    r = runner.invoke(app, ["report", str(ds)])
    assert r.exit_code == 0, r.output
    rep = ds / "crest-out" / "report"
    html = (rep / "index.html").read_text(encoding="utf-8")
    for case in CASES:
        assert (rep / f"case-{case}.png").stat().st_size > 5000
        assert f"{case}: markers, fitted model, estimated loads, true shape, true load locations" in html
    # the figure's model lines are fits.parquet's backbone in two orthogonal projections:
    # x against z (top) and y against z (bottom), on one shared z axis
    _, figs = dataset_page(read_inputs(ds))
    fits = _fits(ds)
    for case in CASES:
        fig = figs[f"case-{case}.png"]()
        g = fits[fits.case == case]
        for ax, col in zip(fig.axes[:2], ("x_mm", "y_mm")):
            (line,) = [ln for ln in ax.lines if ln.get_label() == "gaussian model"]
            z, v = line.get_data()
            np.testing.assert_array_equal(np.stack([z, v], axis=1), g[["z_mm", col]].to_numpy())
