"""``crest segment`` end to end through the CLI: outputs, contract columns, bad input."""

from __future__ import annotations

import hashlib
import re
import shutil

import cv2
import numpy as np
import pandas as pd
import pytest
from _support.rod_images import accuracy, make_dataset, true_centreline
from typer.testing import CliRunner

from crest.cli import app
from crest.synth import RenderOptions


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("segment"), RenderOptions())


def _run(*args):
    return CliRunner().invoke(app, ["segment", *map(str, args)])


def _tree(root):
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(root.rglob("*")) if p.is_file()}


def test_writes_contract_shapes_and_overlays(dataset, tmp_path):
    ds = tmp_path / "ds"
    shutil.copytree(dataset, ds)
    before = _tree(ds)
    r = _run(ds)
    assert r.exit_code == 0, r.output
    out = ds / "crest-out"
    shapes = pd.read_parquet(out / "shapes.parquet")
    assert list(shapes.columns) == ["case", "point", "s_mm", "x_mm", "y_mm", "z_mm"]
    assert [str(t) for t in shapes.dtypes] == ["string", "int64", "float64", "float64", "float64", "float64"]
    assert sorted(shapes["case"].unique()) == ["one", "straight", "two"]
    for case, g in shapes.groupby("case"):
        assert list(g["point"]) == list(range(len(g)))
        assert g["s_mm"].iloc[0] == 0.0 and np.all(np.diff(g["s_mm"]) > 0)
        assert np.all(g["y_mm"] == 0.0)
        m = accuracy(g[["x_mm", "z_mm"]].to_numpy(), g["s_mm"].iloc[-1], true_centreline(ds, case), 200.0)
        assert m["mean"] <= 0.03 and m["length_rel"] <= 0.005 and m["tip"] <= 1.0, (case, m)
        assert (out / "segment" / f"{case}.png").stat().st_size > 0
    assert not (out / "failures.parquet").exists()
    # per-case report lines on stderr: points, length vs configured, width
    assert re.search(r"segment: two: 98 points, length (199|200)\.\d\d mm \([+-]\d\.\d\d % of 200 mm\), width 9\.\d\d px", r.stderr), r.stderr
    # nothing in the dataset changed outside DIR
    after = {k: v for k, v in _tree(ds).items() if not k.startswith("crest-out/")}
    assert after == before


def test_spacing_option_and_out_dir(dataset, tmp_path):
    out = tmp_path / "elsewhere"
    r = _run(dataset, "--out", out, "--spacing-mm", "5", "--no-overlays")
    assert r.exit_code == 0, r.output
    shapes = pd.read_parquet(out / "shapes.parquet")
    g = shapes[shapes["case"] == "two"]
    assert len(g) == round(g["s_mm"].iloc[-1] / 5.0) + 1  # 200 mm / 5 mm -> 41 points
    np.testing.assert_allclose(np.diff(g["s_mm"]), g["s_mm"].iloc[-1] / (len(g) - 1), rtol=1e-12)
    assert not (out / "segment").exists()
    assert not (dataset / "crest-out").exists()


def test_rerun_is_identical(dataset, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    assert _run(dataset, "--out", a, "--no-overlays").exit_code == 0
    assert _run(dataset, "--out", b, "--no-overlays").exit_code == 0
    pd.testing.assert_frame_equal(pd.read_parquet(a / "shapes.parquet"), pd.read_parquet(b / "shapes.parquet"))


def test_length_warning(dataset, tmp_path):
    ds = tmp_path / "ds"
    shutil.copytree(dataset, ds)
    toml = (ds / "crest.toml").read_text().replace("length_mm = 200.0", "length_mm = 210.0")
    (ds / "crest.toml").write_text(toml)
    r = _run(ds, "--no-overlays")
    assert r.exit_code == 0, r.output
    assert "(-4.7" in r.stderr and "warning: length differs" in r.stderr


def _bad_dataset(dataset, tmp_path):
    """The good dataset plus one image of each kind of bad input the issue lists."""
    ds = tmp_path / "bad"
    shutil.copytree(dataset, ds)
    img = ds / "images"
    good = (img / "two.png").read_bytes()
    (img / "truncated.png").write_bytes(good[: len(good) // 3])
    (img / "corrupt.png").write_bytes(good[:1000] + bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8)) + good[-12:])
    (img / "text.jpg").write_text("this is not an image\n")
    board = np.full((1080, 1920, 3), (110, 150, 190), np.uint8)
    cv2.imwrite(str(img / "norod.png"), board)
    blob = board.copy()
    cv2.rectangle(blob, (120, 500), (200, 580), (45, 165, 60), -1)  # green, but 80 px wide: not a rod
    cv2.imwrite(str(img / "blob.png"), blob)
    (img / "notes.txt").write_text("ignored: not an image extension")
    (img / "dup.png").write_bytes(good)
    (img / "dup.JPG").write_bytes(good)
    (img / "bad name.png").write_bytes(good)
    (img / "gone.png").symlink_to(tmp_path / "moved-away.png")  # a broken symbolic link
    # a rod bent so far that its tip leaves the top of the frame (same camera as the dataset)
    off = make_dataset(tmp_path / "off", RenderOptions(), loads="case,load,s_mm,fx_N,fy_N\noffframe,1,150,4.0,0\n")
    shutil.copy(off / "images" / "offframe.png", img / "offframe.png")
    return ds


EXPECTED = {
    "truncated": "truncated PNG",
    "corrupt": "cannot decode",
    "text": "cannot decode",
    "norod": "no rod at the base pixel",
    "blob": "cannot follow the rod",
    "offframe": "the tip is not visible",
    "dup": "more than one image",
    "bad name": "must be 1-128 letters",
    "gone": "broken symbolic link",
}


def test_bad_images_are_reported_and_the_rest_processed(dataset, tmp_path):
    ds = _bad_dataset(dataset, tmp_path)
    r = _run(ds)
    assert r.exit_code == 1, r.output
    assert "Traceback" not in r.output and "Traceback" not in r.stderr
    fail = pd.read_parquet(ds / "crest-out" / "failures.parquet")
    assert set(fail["case"]) == set(EXPECTED)
    assert set(fail["stage"]) == {"segment"}
    for case, needle in EXPECTED.items():
        reason = fail.loc[fail["case"] == case, "reason"].iloc[0]
        assert needle in reason and "\n" not in reason, (case, reason)
        assert f"images/{case}" in reason or f"images: case {case!r}" in reason  # names the file
        lines = [ln for ln in r.stderr.splitlines() if ln.startswith((f"segment: {case}:", f"segment: {case!r}:"))]
        assert len(lines) == 1 and needle in lines[0], (case, r.stderr)
    shapes = pd.read_parquet(ds / "crest-out" / "shapes.parquet")
    assert sorted(shapes["case"].unique()) == ["one", "straight", "two"]
    assert not any((ds / "crest-out" / "segment" / f"{c}.png").exists() for c in EXPECTED)
    # fixing the input and rerunning clears the stage's failures
    for c in EXPECTED:
        next((ds / "images").glob(f"{c}.*")).unlink()
    assert _run(ds, "--no-overlays").exit_code == 0
    assert not (ds / "crest-out" / "failures.parquet").exists()


def test_base_pixel_outside_the_image(dataset, tmp_path):
    ds = tmp_path / "ds"
    shutil.copytree(dataset, ds)
    (ds / "crest.toml").write_text((ds / "crest.toml").read_text().replace("base_px = [120.0, 540.3]", "base_px = [2500.0, 540.3]"))
    r = _run(ds)
    assert r.exit_code == 1
    fail = pd.read_parquet(ds / "crest-out" / "failures.parquet")
    assert len(fail) == 3
    assert all("[camera] base_px" in x and "outside the 1920x1080 image" in x for x in fail["reason"])
    assert "Traceback" not in r.stderr


def test_wrong_kind_and_missing_images(tmp_path):
    ds = tmp_path / "ds"
    ds.mkdir()
    r = _run(ds)
    assert r.exit_code == 1 and "crest.toml" in r.stderr and "Traceback" not in r.stderr
    (ds / "crest.toml").write_text(
        'contract = 1\n[dataset]\nkind = "rod-image"\n[rod]\nlength_mm = 200.0\ndiameter_mm = 1.4\n'
        "youngs_modulus_gpa = 207.0\nshear_modulus_gpa = 79.0\n[camera]\nmm_per_px = 0.15\nbase_px = [120.0, 540.0]\n"
    )
    r = _run(ds)
    assert r.exit_code == 1 and "images" in r.stderr and "folder not found" in r.stderr
    (ds / "images").mkdir()
    r = _run(ds)
    assert r.exit_code == 1 and "no images" in r.stderr
    r = _run(ds, "--spacing-mm", "-1")
    assert r.exit_code == 2


def test_rerun_reuses_the_cache_and_jobs_give_identical_files(dataset, tmp_path):
    from crest.engine import QUIET
    from crest.pipeline.segment import segment

    a, b = tmp_path / "a", tmp_path / "b"
    r1 = segment(dataset, a, verbosity=QUIET)
    assert sorted(r1.computed) == ["one", "straight", "two"]
    r2 = segment(dataset, a, verbosity=QUIET)
    assert r2.computed == [] and sorted(r2.reused) == ["one", "straight", "two"]
    segment(dataset, b, jobs=2, verbosity=QUIET)
    for rel in ["shapes.parquet", "segment/one.png", "segment/two.png"]:
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel
    # a changed setting recomputes every case
    r3 = segment(dataset, a, spacing_mm=3.0, verbosity=QUIET)
    assert sorted(r3.computed) == ["one", "straight", "two"]
