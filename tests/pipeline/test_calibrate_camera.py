"""A real camera end to end (issue 14): crest simulate with [simulate.camera], crest calibrate on a
rod-image dataset, crest run through the camera, bad calibration input, the contract-1 warnings."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
from _support.sample import SAMPLE_DATA, copy_sample
from typer.testing import CliRunner

from crest.cli import app

runner = CliRunner()
LOADS = "case,load,s_mm,fx_N,fy_N\nsingle-01,1,67,4.17,0\n"


def _cli(*args):
    return runner.invoke(app, [*map(str, args)])


def _simulate(root: Path, camera: str, name="ds") -> Path:
    (root / "loads.csv").write_text(LOADS)
    toml = (SAMPLE_DATA / "rod-200" / "crest.toml").read_text() + "\n[simulate.camera]\n" + camera
    (root / "sim.toml").write_text(toml)
    r = _cli("simulate", root / "loads.csv", "--config", root / "sim.toml", "--out", root / name)
    assert r.exit_code == 0, r.output
    return root / name


@pytest.fixture(scope="module")
def camera_ds(tmp_path_factory):
    """A tilted (2 deg, 5 deg), barrel-distorted (k1 = -0.1) camera, six views and the plane board."""
    return _simulate(tmp_path_factory.mktemp("cam"), "distance_mm = 400.0\ntilt_deg = [2.0, 5.0]\nk1 = -0.1\nviews = 6\n")


def _copy(ds, tmp_path, name="ds") -> Path:
    dst = tmp_path / name
    shutil.copytree(ds, dst, ignore=shutil.ignore_patterns("crest-out"))
    return dst


def _nothing_written(ds: Path):
    out = ds / "crest-out"
    assert not (out / "calibration.parquet").exists() and not (out / "camera.yml").exists()


def test_simulated_dataset_is_contract_2_with_chessboards(camera_ds):
    from crest.schemas import load_config

    cfg = load_config(camera_ds / "crest.toml")
    assert cfg.raw["contract"] == 2 and cfg.camera.mm_per_px is None and cfg.camera.plane.inner_corners == (9, 6)
    assert "simulate" not in cfg.raw
    assert len(list((camera_ds / "calibration" / "views").glob("*.png"))) == 6
    assert cv2.imread(str(camera_ds / "calibration" / "plane.png"), cv2.IMREAD_UNCHANGED).ndim == 2  # grey


def test_calibrate_writes_the_camera(camera_ds, tmp_path):
    ds = _copy(camera_ds, tmp_path)
    r = _cli("calibrate", ds)
    assert r.exit_code == 0, r.output
    out = ds / "crest-out"
    t = pd.read_parquet(out / "calibration.parquet").set_index("parameter")
    assert list(t.columns) == ["value", "std", "unit"]
    assert t.loc["reprojection_rms_px", "value"] < 0.1 and t.loc["plane_reprojection_rms_px", "value"] < 0.1
    assert t.loc["views", "value"] == 6 and t.loc["plane_corners", "value"] == 54
    assert t.loc["k1", "value"] == pytest.approx(-0.1, abs=0.01)
    assert t.loc["plane_tilt_deg", "value"] == pytest.approx(np.degrees(np.arccos(np.cos(np.radians(2)) * np.cos(np.radians(5)))), abs=0.3)
    assert t.loc["mm_per_px_at_base", "value"] == pytest.approx(0.15, rel=0.1)
    fs = cv2.FileStorage(str(out / "camera.yml"), cv2.FILE_STORAGE_READ)
    assert fs.getNode("camera_matrix").mat().shape == (3, 3) and fs.getNode("distortion_coefficients").mat().size == 5
    fs.release()
    assert cv2.imread(str(out / "calibrate" / "camera.png")) is not None
    # camera.yml is reusable as [camera] intrinsics: the same camera without the views
    ds2 = _copy(camera_ds, tmp_path, "ds2")
    shutil.rmtree(ds2 / "calibration" / "views")
    shutil.copyfile(out / "camera.yml", ds2 / "calibration" / "camera.yml")
    toml = (ds2 / "crest.toml").read_text().replace('calibration_images = "calibration/views/*.png"', 'intrinsics = "calibration/camera.yml"')
    (ds2 / "crest.toml").write_text(toml)
    assert _cli("segment", ds, "--no-overlays").exit_code == 0
    assert _cli("segment", ds2, "--no-overlays").exit_code == 0
    a, b = (pd.read_parquet(d / "crest-out" / "shapes.parquet") for d in (ds, ds2))
    np.testing.assert_allclose(a[["x_mm", "z_mm"]], b[["x_mm", "z_mm"]], atol=1e-6)


def test_run_calibrates_then_segments_through_the_camera(camera_ds, tmp_path):
    ds = _copy(camera_ds, tmp_path)
    r = _cli("run", ds)
    assert r.exit_code == 0, r.output
    assert "run: calibrate" in r.output
    shapes = pd.read_parquet(ds / "crest-out" / "shapes.parquet")
    true = pd.read_parquet(ds / "true_shapes.parquet")
    x = np.interp(shapes["s_mm"], true["s_mm"], true["x_mm"])
    z = np.interp(shapes["s_mm"], true["s_mm"], true["z_mm"])
    assert np.hypot(shapes["x_mm"] - x, shapes["z_mm"] - z).max() < 0.1
    assert abs(shapes["s_mm"].iloc[-1] - 200.0) < 0.2
    est = pd.read_parquet(ds / "crest-out" / "estimates.parquet")
    load = est[est["load"] == 1].iloc[0]
    assert load["s_mm"] == pytest.approx(67.0, abs=1.0) and load["magnitude_N"] == pytest.approx(4.17, rel=0.02)
    r = _cli("run", ds)
    assert r.exit_code == 0 and "camera up to date" in r.output


def _edit(ds: Path, old: str, new: str):
    text = (ds / "crest.toml").read_text()
    assert old in text
    (ds / "crest.toml").write_text(text.replace(old, new))


def _blur_view(ds, name, sigma=24.0):
    """A view blurred (Gaussian, ``sigma`` px): at 24 px no chessboard is found in it, at 12 px one is,
    its corners off by up to 14 px."""
    p = ds / "calibration" / "views" / name
    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(p), cv2.GaussianBlur(img, (0, 0), sigma))


def _bad_boards(ds):
    _blur_view(ds, "view-03.png")
    cv2.imwrite(str(ds / "calibration" / "views" / "view-05.png"), np.full((1080, 1920), 128, np.uint8))
    return ("view-03.png, calibration/views/view-05.png", "[camera] calibration_images", "only 4 of 6 chessboard views have a board with 9x6 inner corners")


def _too_few(ds):
    for p in sorted((ds / "calibration" / "views").glob("*.png"))[3:]:
        p.unlink()
    return ("crest.toml", "[camera] calibration_images", "at least 5")


def _yaml_nodes(ds):
    (ds / "calibration" / "cam.yml").write_text("%YAML:1.0\n---\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 2600., 0., 960., 0., 2600., 540., 0., 0., 1. ]\n")
    _edit(ds, 'calibration_images = "calibration/views/*.png"', 'intrinsics = "calibration/cam.yml"')
    return ("cam.yml", "distortion_coefficients", "node missing")


def _corner_count(ds):
    _edit(ds, 'calibration_images = "calibration/views/*.png"\n', "")
    _edit(ds, "inner_corners = [9, 6]", "inner_corners = [8, 6]")
    return ("plane.png", "[camera.plane] image", "does not match")


def _base_outside(ds):
    text = (ds / "crest.toml").read_text()
    start = text.index("base_px = [")
    end = text.index("]", start)
    (ds / "crest.toml").write_text(text[:start] + "base_px = [5000.0, 100.0" + text[end:])
    return ("crest.toml", "[camera] base_px", "outside the 1920x1080 image")


@pytest.mark.parametrize("make", [_bad_boards, _too_few, _yaml_nodes, _corner_count, _base_outside], ids=lambda f: f.__name__[1:])
def test_bad_calibration_input_is_one_line_and_writes_nothing(camera_ds, tmp_path, make):
    ds = _copy(camera_ds, tmp_path)
    file, field, words = make(ds)
    r = _cli("calibrate", ds)
    assert r.exit_code == 1, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in r.output, r.output
    assert file in lines[0] and repr(field) in lines[0] and words in lines[0], lines[0]
    _nothing_written(ds)
    r = _cli("segment", ds)  # segment calibrates first: the same line, nothing written
    assert r.exit_code == 1 and words in r.output
    assert not (ds / "crest-out" / "shapes.parquet").exists()
    _nothing_written(ds)


@pytest.mark.parametrize("sigma, words", [(24.0, "no chessboard with 9x6 inner corners found"), (12.0, "px RMS off the lens fit")], ids=["not-found", "found-off"])
def test_a_blurred_view_is_left_out_with_a_warning(camera_ds, tmp_path, sigma, words):
    ds = _copy(camera_ds, tmp_path)
    _blur_view(ds, "view-02.png", sigma)
    r = _cli("calibrate", ds)
    assert r.exit_code == 0, r.output
    warned = [ln for ln in r.output.splitlines() if "warning:" in ln]
    assert len(warned) == 1 and f"calibration/views/view-02.png: {'its corners are' if sigma < 20 else ''}" in warned[0], r.output
    assert words in warned[0] and "5 of 6 views used" in warned[0], warned[0]
    t = pd.read_parquet(ds / "crest-out" / "calibration.parquet").set_index("parameter")["value"]
    assert t["views"] == 5 and t["views_skipped"] == 1 and t["view_corners"] == 5 * 54
    assert t["reprojection_rms_px"] < 0.1 and t["k1"] == pytest.approx(-0.1, abs=0.01)


@pytest.mark.parametrize("du, words", [(20.0, "px inside the rod"), (-12.0, "px before the rod's end (in the clamp)")], ids=["inside-the-rod", "in-the-clamp"])
def test_calibrate_proposes_the_base_pixel_at_the_clamp(camera_ds, tmp_path, du, words):
    """base_px moved along the rod (into it, or back into the clamp): calibrate names where the rod
    leaves the clamp in the first image, within 2 px of the true base (the simulated base pixel)."""
    import re

    from crest.schemas import load_config

    ds = _copy(camera_ds, tmp_path)
    cam = load_config(ds / "crest.toml").camera
    b = np.asarray(cam.base_px)
    th = np.radians(cam.base_direction_deg)
    moved = b + du * np.array([np.cos(th), -np.sin(th)])
    text = (ds / "crest.toml").read_text()
    start = text.index("base_px = [")
    (ds / "crest.toml").write_text(text[:start] + f"base_px = [{float(moved[0])!r}, {float(moved[1])!r}" + text[text.index("]", start) :])
    r = _cli("calibrate", ds)
    assert r.exit_code == 0, r.output
    warned = [ln for ln in r.output.splitlines() if "leaves the clamp" in ln]
    assert len(warned) == 1 and "in images/single-01.png" in warned[0] and words in warned[0], r.output
    x, y = map(float, re.search(r"clamp at \(([-\d.]+), ([-\d.]+)\) px", warned[0]).groups())
    assert np.hypot(x - b[0], y - b[1]) < 2.0, (x, y, b)
    # at the true base pixel: no such warning (test_calibrate_writes_the_camera's output)
    r = _cli("calibrate", _copy(camera_ds, tmp_path, "exact"))
    assert r.exit_code == 0 and "leaves the clamp" not in r.output, r.output


def test_a_tilted_camera_on_a_contract_1_dataset_is_named_as_the_likely_cause(tmp_path):
    ds = _simulate(tmp_path, "distance_mm = 400.0\ntilt_deg = [0.0, 3.0]\ncalibration = false\n")
    assert "mm_per_px" in (ds / "crest.toml").read_text() and not (ds / "calibration").exists()
    r = _cli("segment", ds, "--no-overlays")
    assert r.exit_code == 0, r.output
    assert "warning: the rod's apparent width changes by" in r.output
    assert "the camera is probably tilted relative to the rod's plane" in r.output


def test_base_pixel_inside_the_rod_is_reported(tmp_path):
    ds = copy_sample("rod-200", tmp_path / "ds")
    _edit(ds, "base_px = [120.0, 540.0]", "base_px = [145.0, 540.0]")
    r = _cli("segment", ds, "--no-overlays")
    assert "the rod continues 25 px behind [camera] base_px" in r.output


def test_contract_1_sample_shapes_unchanged(tmp_path):
    """sample_data/rod-200 segmented exactly as before the camera work (reference written then)."""
    ds = copy_sample("rod-200", tmp_path / "ds")
    r = _cli("segment", ds, "--no-overlays")
    assert r.exit_code == 0, r.output
    new = pd.read_parquet(ds / "crest-out" / "shapes.parquet")
    ref = pd.read_csv(Path(__file__).parent / "data" / "rod200_shapes_before_camera.csv")
    assert list(new["case"]) == list(ref["case"]) and list(new["point"]) == list(ref["point"])
    cols = ["s_mm", "x_mm", "y_mm", "z_mm"]
    assert np.abs(new[cols].to_numpy() - ref[cols].to_numpy()).max() <= 1e-12


def test_calibrate_on_a_frontal_rod_dataset_says_there_is_nothing_to_calibrate(tmp_path):
    ds = copy_sample("rod-200", tmp_path / "ds")
    r = _cli("calibrate", ds)
    assert r.exit_code == 1 and "nothing to calibrate: this camera is frontal" in r.output
    assert not (ds / "crest-out").exists()


@pytest.mark.parametrize("line, field", [("tilt = 3.0", "[simulate.camera] tilt"), ("tilt_deg = [70.0, 0.0]", "[simulate.camera] tilt_deg"), ("views = -1", "[simulate.camera] views")])
def test_bad_simulate_camera_is_one_line(tmp_path, line, field):
    (tmp_path / "loads.csv").write_text(LOADS)
    (tmp_path / "sim.toml").write_text((SAMPLE_DATA / "rod-200" / "crest.toml").read_text() + "\n[simulate.camera]\n" + line + "\n")
    r = _cli("simulate", tmp_path / "loads.csv", "--config", tmp_path / "sim.toml", "--out", tmp_path / "ds")
    assert r.exit_code == 1 and repr(field) in r.output and len(r.output.strip().splitlines()) == 1, r.output
    assert not (tmp_path / "ds").exists()
