"""The report lists every load and the base wrench; case figures are in mm, equal-scaled, readable,
labels apart and the legend outside the data."""

import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from crest.report import ReportInputs, dataset_page, rod_case_figure, tracker_case_figure
from crest.report._figures import _rectified
from ._html_rows import parse


def _value(cell):
    return float(cell[1])


@pytest.fixture
def page(reported_dataset):
    """(estimates.parquet, truth.csv, the page's table rows, its header texts) of the reported rod-200."""
    ds, out = reported_dataset
    return pd.read_parquet(out / "estimates.parquet"), pd.read_csv(ds / "truth.csv"), *parse(out / "report" / "index.html", headers=True)


def test_rod_page_lists_every_load_beside_the_truth(page):
    est, truth, rows, headers = page
    loads = rows["loads"]
    e = est[est["load"] > 0]
    assert len(loads) == len(e) == 4  # 1 + 1 + 2 loads: every load has its row
    for r in loads:
        case, k = r["case"][3], int(r["load"][1])
        t = truth[(truth["case"] == case) & (truth["load"] > 0)].sort_values("s_mm").iloc[k - 1]
        # paired with the true load by arc length (at most 1 mm apart on this data)
        m = e[(e["case"] == case)].iloc[np.argmin(np.abs(e[e["case"] == case]["s_mm"].to_numpy() - t["s_mm"]))]
        assert _value(r["s_dirac_mm"]) == m["s_mm"] and float(r["s_dirac_mm"][2]) == m["s_std_mm"]  # exact floats
        assert _value(r["magnitude_dirac_N"]) == m["magnitude_N"] and float(r["magnitude_dirac_N"][2]) == m["magnitude_std_N"]
        assert _value(r["s_true_mm"]) == t["s_mm"] and _value(r["magnitude_true_N"]) == t["magnitude_N"]
        assert r["magnitude_dirac_N"][3] == f"{m['magnitude_N']:.3f} ± {m['magnitude_std_N']:.3f}"
    # double-02: the two loads' own magnitudes (6.3 N and 1.5 N true) are on the page, and its
    # Table 3.3 row shows the base force (4.81 N true), now labelled as such
    dbl = sorted((_value(r["s_dirac_mm"]), _value(r["magnitude_dirac_N"])) for r in loads if r["case"][3] == "double-02")
    assert abs(dbl[0][1] - 6.3) < 0.05 and abs(dbl[1][1] - 1.5) < 0.05
    multi = rows["multi_load"][0]
    assert abs(_value(multi["magnitude_dirac_N"]) - 4.81) < 0.05
    assert "Base force |n0| (N)" in headers["multi_load"] and "Base force |n0| (N)" in headers["single_load"]
    assert "Magnitude (N)" not in headers["multi_load"] and "Load magnitude (N)" in headers["loads"]


def test_rod_page_shows_the_base_wrench(page):
    est, truth, rows, headers = page
    bw = rows["base_wrench"]
    assert len(bw) == est["case"].nunique() == 3
    for r in bw:
        b = est[(est["case"] == r["case"][3]) & (est["load"] == 0)].iloc[0]
        for c in ("magnitude_N", "fx_N", "fy_N", "fz_N", "mx_Nmm", "my_Nmm", "mz_Nmm"):
            assert _value(r[c]) == b[c], c  # exactly the Parquet's
        assert float(r["magnitude_N"][2]) == b["magnitude_std_N"]
        assert _value(r["moment_Nmm"]) == pytest.approx(np.linalg.norm(b[["mx_Nmm", "my_Nmm", "mz_Nmm"]].to_numpy(float)), rel=1e-15)
        t0 = truth[(truth["case"] == r["case"][3]) & (truth["load"] == 0)]["magnitude_N"].iloc[0]
        assert _value(r["magnitude_true_N"]) == t0
        # a planar rod bent in x-z: the moment is about y, |m0| = sum of F_k times their arms,
        # ~280 N mm for single-01 (4.17 N at 67 mm, the arm shortened by the bend)
        assert abs(_value(r["my_Nmm"])) == pytest.approx(_value(r["moment_Nmm"]), rel=1e-12)
    s1 = next(r for r in bw if r["case"][3] == "single-01")
    assert 0.97 * 4.17 * 67.0 < _value(s1["moment_Nmm"]) < 4.17 * 67.0 * 1.005
    assert "Base moment |m0| (N mm)" in headers["base_wrench"] and "|m0|" in headers["base_wrench"]


def test_rod_figures_in_mm_readable_and_equal_scaled(reported_dataset):
    from crest.pipeline.report import read_inputs

    ds, out = reported_dataset
    html = (out / "report" / "index.html").read_text(encoding="utf-8")
    for case in ("single-01", "single-05", "double-02"):
        png = out / "report" / f"case-{case}.png"
        w, h = Image.open(png).size
        assert w >= 900 and h >= 300  # was 512 x 288
        assert f'src="case-{case}.png" alt=' in html and f'width="{w}" height="{h}"' in html
    inp = read_inputs(ds, out)
    _, figs = dataset_page(inp)
    fig = figs["case-double-02.png"]()
    (ax,) = fig.axes
    assert "mm" in ax.get_xlabel() and "mm" in ax.get_ylabel()
    z0, z1 = ax.get_xlim()
    # base-frame mm: the clamp at z = 0 and the 200 mm rod's tip (~196 mm along z) in view, not
    # pixel columns (the base is at column 120, the tip near 1430 at 0.15 mm/px)
    assert z0 < 0 < 196 < z1 < 260
    fig.canvas.draw()
    bb = ax.get_window_extent()
    (x0, x1) = ax.get_ylim()
    # equal scales: px per mm along z and along x agree to a pixel's rounding
    assert bb.width / (z1 - z0) == pytest.approx(bb.height / (x1 - x0), rel=0.01)
    (im,) = ax.get_images()  # the photo, resampled into the base frame
    l, r, b, t = im.get_extent()
    assert l <= z0 + 1 and r >= z1 - 1 and b <= x0 + 1 and t >= x1 - 1


def _frontal(p):
    """rod-200's camera: 0.15 mm/px, base at pixel (120, 540), z to the right, x up."""
    p = np.asarray(p, float)
    return np.stack([120.0 + p[..., 2] / 0.15, 540.0 - p[..., 0] / 0.15], axis=-1)


def _tilted():
    """A contract-2 camera: a lens with barrel distortion and a rod plane seen at an angle (homography)."""
    from crest.vision._camera import Lens, PlaneCamera

    lens = Lens(np.array([[1100.0, 0.0, 450.0], [0.0, 1100.0, 300.0], [0.0, 0.0, 1.0]]), np.array([-0.08, 0.01, 0.0, 0.0, 0.0]))
    H = np.array([[0.15, 0.01, -60.0], [0.0, -0.16, 80.0], [0.0, 2e-5, 1.0]])  # ideal px -> board mm
    cam = PlaneCamera(lens, H, (120.0, 540.0), 0.0)
    return lambda p_mm: cam.pixel_from_base(np.asarray(p_mm, float) * 1e-3)


@pytest.mark.parametrize("camera", ["frontal", "tilted"])
def test_rectified_photo_is_the_image_at_each_mm(camera):
    # a linear ramp image (value = 0.1 * column, 0.01 * row): bilinear resampling reproduces
    # it exactly, so each background pixel must hold the ramp at to_px of its mm position,
    # whatever the camera model (float32 rounding: 1e-3 of a unit)
    H, W = 600, 900
    cols, rows = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
    img = np.dstack([0.1 * cols, 0.01 * rows, np.zeros_like(cols)]).astype(np.float32)
    to_px = _frontal if camera == "frontal" else _tilted()
    bg, (left, right, bottom, top) = _rectified(img, to_px, (0.0, 40.0), (-2.0, 20.0), max_px=400)
    ny, nx = bg.shape[:2]
    step = (right - left) / nx
    assert (top - bottom) / ny == pytest.approx(step, rel=1e-9)  # square mm pixels
    checked = 0
    for i, j in ((0, 0), (ny // 2, nx // 3), (ny - 1, nx - 1), (ny // 4, 3 * nx // 4)):
        z, x = left + (j + 0.5) * step, top - (i + 0.5) * step
        c, r = to_px(np.array([[x, 0.0, z]]))[0]
        if 1 <= c <= W - 2 and 1 <= r <= H - 2:
            assert bg[i, j, 0] == pytest.approx(0.1 * c, abs=1e-3) and bg[i, j, 1] == pytest.approx(0.01 * r, abs=1e-3)
            checked += 1
    assert checked >= 3
    # beyond the photo (x < -9 mm is below row 600 for the frontal camera): white, not a smear of its edge
    out, _ = _rectified(img, _frontal, (0.0, 10.0), (-20.0, -10.0), max_px=50)
    assert (out == 255).all()


def _est(rows):
    cols = ["case", "method", "load", "s_mm", "magnitude_N", "fx_N", "fy_N", "fz_N", "s_std_mm", "magnitude_std_N", "rms_mm", "converged"]
    return pd.DataFrame([dict(zip(cols, r)) for r in rows], columns=cols)


def _sagging(L=400.0, sag=130.0, n=801):
    """A backbone sagging ``sag`` mm along -x at its tip (a quadratic, arc length ~ s)."""
    s = np.linspace(0, L, n)
    return np.column_stack([s, -sag * (s / L) ** 2, 0.02 * s, s])


def _overlaps(boxes):
    return [(i, j) for i in range(len(boxes)) for j in range(i) if boxes[i].overlaps(boxes[j])]


def _check_layout(fig, n_labels):
    """Load labels do not overlap each other or the legend; the legend lies outside every axes."""
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    labels = [t for ax in fig.axes for t in ax.texts if t.get_text().endswith(" N")]
    assert len(labels) == n_labels
    boxes = [t.get_window_extent(r) for t in labels]
    assert _overlaps(boxes) == []
    (leg,) = fig.legends
    lb = leg.get_window_extent(r)
    assert not any(lb.overlaps(b) for b in boxes)
    assert not any(lb.overlaps(ax.get_window_extent(r)) for ax in fig.axes)


def test_close_loads_get_labels_apart_rod():
    # two loads 4 mm apart pushing the same way: their labels start on top of each other
    curve = np.column_stack([np.linspace(0, 200, 401), 1e-3 * np.linspace(0, 200, 401) ** 2, np.zeros(401), np.linspace(0, 200, 401)])
    e = _est([("c", "dirac", 1, 100.0, 1.0, -1.0, 0, 0, 0.2, 0.01, 0.01, True), ("c", "dirac", 2, 104.0, 1.02, -1.02, 0, 0, 0.2, 0.01, 0.01, True)])
    fig = rod_case_figure("c", length_mm=200.0, fits={"dirac": curve}, loads={"dirac": e}, points=curve[::10, 1:4])
    _check_layout(fig, 2)
    w, h = fig.get_size_inches() * fig.dpi
    assert w >= 900


def test_tendon_figure_two_equal_scaled_projections_show_the_sag():
    # a 130 mm sag that the old fixed-angle 3-D view drew nearly straight; two loads close
    # together (labels would collide) and a third pointing out of the x-z plane
    curve = _sagging()
    e = _est([
        ("t", "gaussian", 1, 200.0, 0.50, -0.5, 0.0, 0.0, 2.0, 0.01, 0.3, True),
        ("t", "gaussian", 2, 206.0, 0.52, -0.52, 0.0, 0.0, 2.0, 0.01, 0.3, True),
        ("t", "gaussian", 3, 320.0, 0.40, 0.0, 0.4, 0.0, 2.0, 0.01, 0.3, True),
    ])
    fig = tracker_case_figure("t", length_mm=400.0, points=curve[::100, 1:4], fits={"gaussian": curve}, loads={"gaussian": e}, true_shape=curve)
    axes = fig.axes
    assert [a.get_ylabel() for a in axes] == ["x [mm]", "y [mm]"] and "z [mm]" in axes[-1].get_xlabel()
    assert all(not hasattr(a, "get_zlim") for a in axes)  # 2-D projections, no 3-D view
    fig.canvas.draw()
    scales = []
    for a in axes:
        bb = a.get_window_extent()
        (z0, z1), (v0, v1) = a.get_xlim(), a.get_ylim()
        scales += [bb.width / (z1 - z0), bb.height / (v1 - v0)]
    # equal aspect in each view and the same mm scale in both (shared z): within 1 %
    assert max(scales) / min(scales) < 1.01
    # the x-z view holds the whole sag, drawn at the same scale as the length: 130 mm of sag
    # over a 400 mm robot spans a third of the width in height
    v0, v1 = axes[0].get_ylim()
    assert v0 < -130 and v1 > 0 and (v1 - v0) * scales[1] >= 130 * scales[0]
    _check_layout(fig, 3)
    w, _ = fig.get_size_inches() * fig.dpi
    assert w >= 900


def test_old_estimates_without_moment_still_report(tmp_path):
    # an estimates.parquet from before contract 2: the base wrench table says so, nothing fails
    e = _est([("a", "gaussian", 0, np.nan, 1.0, -1.0, 0, 0, np.nan, 0.05, 0.3, True), ("a", "gaussian", 1, 200.0, 1.0, -1.0, 0, 0, 2.0, 0.05, 0.3, True)])
    page, _ = dataset_page(ReportInputs(kind="tendon-tracker", name="t", length_mm=400.0, estimates=e))
    from crest.report import iter_tables

    bw = {t.name: t for t in iter_tables(page)}["base_wrench"]
    assert bw.df["moment_Nmm"].isna().all() and bw.df["magnitude_N"].tolist() == [1.0]
    assert "no base moment" in bw.caption


def test_report_does_not_import_the_pipeline(tmp_path):
    code = (
        "import sys; import crest.report; from crest.report import save_png, rod_case_figure; "
        "import numpy as np; c = np.column_stack([np.linspace(0, 100, 11), np.zeros(11), np.zeros(11), np.linspace(0, 100, 11)]); "
        f"print(save_png(rod_case_figure('c', length_mm=100.0, fits={{'dirac': c}}), r'{tmp_path / 'c.png'}')); "
        "print(sorted(m for m in sys.modules if m.startswith('crest.pipeline')))"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    size, mods = r.stdout.strip().splitlines()
    assert mods == "[]"
    assert eval(size)[0] >= 900 and (tmp_path / "c.png").stat().st_size > 1000
