"""Accuracy of crest.vision.segment_rod on images from ``crest simulate`` (issue 3 acceptance).

Each condition renders a small dataset once (module scope).  The metric is the
distance of every extracted point to the true centreline (0.25 mm polyline),
in mm in the base frame; thresholds are the issue's: 0.03 mm clean, 0.06 mm
degraded; recovered length within 0.5 %; tip within 1 mm.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
from _support.rod_images import LOADS_150, accuracy, make_dataset, true_centreline

from crest.schemas import base_from_pixel, load_config
from crest.synth import RenderOptions
from crest.vision import SegmentError, segment_rod

CLEAN = RenderOptions(noise=0.0, light_gradient=0.0)
DEFAULT = RenderOptions()  # noise 3, light gradient 0.35: "a decent lab photo"


def _segment(ds, case):
    cfg = load_config(ds / "crest.toml")
    cam = cfg.camera
    path = next((ds / "images").glob(f"{case}.*"))
    img = cv2.imread(str(path))
    k = 1e3 / cam.mm_per_px
    shape = segment_rod(img, cam.base_px, cam.base_direction_deg, cfg.rod.diameter * k, cfg.rod.length * k)
    xz = (base_from_pixel(cam, shape.points) * 1e3)[:, [0, 2]]
    return shape, xz, cfg


def _metrics(ds, case):
    shape, xz, cfg = _segment(ds, case)
    L = cfg.rod.length * 1e3
    return accuracy(xz, shape.length * cfg.camera.mm_per_px, true_centreline(ds, case), L), shape


CONDITIONS = {
    # name: (options, mean-distance bound [mm])
    "clean": (CLEAN, 0.03),
    "default": (DEFAULT, 0.03),
    "noise8": (dataclasses.replace(DEFAULT, noise=8.0), 0.06),
    "jpeg60": (dataclasses.replace(DEFAULT, jpeg_quality=60), 0.06),
    "blur2": (dataclasses.replace(DEFAULT, blur_px=2.0), 0.06),
    "gradient": (dataclasses.replace(DEFAULT, light_gradient=1.2), 0.06),
    "glints": (dataclasses.replace(DEFAULT, glints=4, glint_px=4.0), 0.06),
}


@pytest.fixture(scope="module", params=list(CONDITIONS))
def condition(request, tmp_path_factory):
    opts, bound = CONDITIONS[request.param]
    return request.param, make_dataset(tmp_path_factory.mktemp(request.param), opts), bound


@pytest.mark.parametrize("case", ["straight", "one", "two"])
def test_accuracy(condition, case):
    name, ds, bound = condition
    m, shape = _metrics(ds, case)
    assert m["mean"] <= bound, (name, case, m)
    assert m["length_rel"] <= 0.005, (name, case, m)
    assert m["tip"] <= 1.0, (name, case, m)
    # the base point is the clamp exit: the configured base pixel, within a pixel (0.15 mm)
    assert m["base"] <= 0.15, (name, case, m)
    # N_p and even spacing: 200 mm at the default 13.75 px step (2.0625 mm) -> 98 points, as in the dissertation
    assert len(shape.points) == 98
    assert np.allclose(np.diff(shape.s), shape.s[-1] / 97, rtol=1e-12)


@pytest.fixture(scope="module")
def directions(tmp_path_factory):
    root = tmp_path_factory.mktemp("dir")
    return {
        "right": make_dataset(root / "right", DEFAULT),
        "left": make_dataset(root / "left", DEFAULT, base=(1800.0, 540.3), deg=180.0),
        "up": make_dataset(root / "up", DEFAULT, loads=LOADS_150, length=150.0, base=(960.3, 1050.0), deg=90.0),
        "down": make_dataset(root / "down", DEFAULT, loads=LOADS_150, length=150.0, base=(960.3, 30.0), deg=270.0),
        "diagonal": make_dataset(root / "diag", DEFAULT, loads=LOADS_150, length=150.0, base=(300.0, 950.0), deg=35.0),
    }


@pytest.mark.parametrize("way", ["right", "left", "up", "down", "diagonal"])
def test_any_direction(directions, way):
    ds = directions[way]
    for case in ["one", "two"]:
        m, _ = _metrics(ds, case)
        assert m["mean"] <= 0.03, (way, case, m)  # same bound as "default" pointing right
        assert m["length_rel"] <= 0.005 and m["tip"] <= 1.0, (way, case, m)


def test_distractor_does_not_change_the_result(tmp_path_factory):
    root = tmp_path_factory.mktemp("distractor")
    a = make_dataset(root / "a", DEFAULT)
    b = make_dataset(root / "b", dataclasses.replace(DEFAULT, distractor=True))
    for case in ["straight", "two"]:
        sa, _, _ = _segment(a, case)
        sb, _, _ = _segment(b, case)
        # the green cap is far from the rod: every pixel the segmentation reads is identical
        np.testing.assert_array_equal(sa.points, sb.points)


def test_deterministic(directions):
    s1, _, _ = _segment(directions["right"], "two")
    s2, _, _ = _segment(directions["right"], "two")
    np.testing.assert_array_equal(s1.points, s2.points)
    np.testing.assert_array_equal(s1.s, s2.s)


def test_tip_leaving_the_frame_is_reported(tmp_path_factory):
    # 200 mm = 1333 px from column 700 pointing right: the tip is 100 px beyond the right border
    ds = make_dataset(tmp_path_factory.mktemp("frame"), DEFAULT, loads="case,load,s_mm,fx_N,fy_N\nout,0,,0,0\n", base=(700.0, 540.3))
    with pytest.raises(SegmentError, match="runs off the image.*tip is not visible"):
        _segment(ds, "out")
    # ... but a tip 4.7 px from the border is in the image: segmented as usual
    near = make_dataset(tmp_path_factory.mktemp("near"), DEFAULT, loads="case,load,s_mm,fx_N,fy_N\nnear,0,,0,0\n", base=(582.0, 540.3))
    m, _ = _metrics(near, "near")
    assert m["mean"] <= 0.03 and m["tip"] <= 0.1, m


def test_no_rod_at_base():
    img = np.full((1080, 1920, 3), (110, 150, 190), np.uint8)  # bare board colour
    with pytest.raises(SegmentError, match="no rod at the base pixel"):
        segment_rod(img, (120.0, 540.0), 0.0, 9.33, 1333.0)


def test_base_outside_image():
    img = np.zeros((100, 200, 3), np.uint8)
    with pytest.raises(SegmentError, match="outside the 200x100 image"):
        segment_rod(img, (250.0, 50.0), 0.0, 9.33, 1333.0)


def test_rod_along_the_image_border(tmp_path_factory):
    # centreline 6 px below the top edge: the windows stick out of the image, the rod does not
    loads = "case,load,s_mm,fx_N,fy_N\nstraight,0,,0,0\ndown,1,150,-0.3,0\n"
    ds = make_dataset(tmp_path_factory.mktemp("border"), DEFAULT, loads=loads, base=(120.0, 6.0))
    for case in ["straight", "down"]:
        m, _ = _metrics(ds, case)
        assert m["mean"] <= 0.03 and m["length_rel"] <= 0.005 and m["tip"] <= 1.0, (case, m)


def test_sub_pixel_floor_on_exact_renders(tmp_path_factory):
    # with 8x8 sub-samples per pixel the renderer's own edge quantisation (1/3 px at 3x3) is gone;
    # what is left is the method's: measured 0.005-0.006 mm (0.035 px) mean; 0.01 mm is a regression guard
    ds = make_dataset(tmp_path_factory.mktemp("exact"), dataclasses.replace(CLEAN, supersample=8))
    for case in ["straight", "one", "two"]:
        m, _ = _metrics(ds, case)
        assert m["mean"] <= 0.01 and m["tip"] <= 0.05 and m["base"] <= 0.05, (case, m)


def test_point_errors_are_nearly_independent(tmp_path_factory):
    # the estimator treats the points' errors as independent (its noise level comes from the
    # scatter about local fits): smoothing must not correlate neighbours.  Measured lag-1
    # correlation of the normal errors at noise 8: -0.09 / -0.12; |rho| < 0.35 allows for the
    # sampling error of ~97 residuals (1/sqrt(97) = 0.1) and fails for a smoother that spans points.
    ds = make_dataset(tmp_path_factory.mktemp("corr"), dataclasses.replace(DEFAULT, noise=8.0), loads="case,load,s_mm,fx_N,fy_N\none,1,120,1.5,0\ntwo,1,90,2.0,0\ntwo,2,180,-0.8,0\n")
    import pandas as pd

    tr = pd.read_parquet(ds / "true_shapes.parquet")
    for case in ["one", "two"]:
        shape, xz, cfg = _segment(ds, case)
        g = tr[tr["case"] == case]
        s = shape.s * cfg.camera.mm_per_px
        tx, tz = np.interp(s, g["s_mm"], g["x_mm"]), np.interp(s, g["s_mm"], g["z_mm"])
        dx, dz = np.gradient(tx), np.gradient(tz)
        e = ((xz[:, 0] - tx) * dz - (xz[:, 1] - tz) * dx) / np.hypot(dx, dz)
        e = e[1:-1] - e[1:-1].mean()  # end points are placed differently (base pixel, tip)
        rho = np.corrcoef(e[:-1], e[1:])[0, 1]
        assert abs(rho) < 0.35, (case, rho)
