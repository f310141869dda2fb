"""`crest simulate` for kind rod-image: dataset contents, model agreement, camera placement, bad input."""

import textwrap

import cv2
import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from crest.cli import app
from crest.mechanics import PointLoads, solve_cantilever
from crest.schemas import load_config, pixel_from_base

runner = CliRunner()

TOML = """\
contract = 1

[dataset]
kind = "rod-image"
name = "rod-200"

[rod]
length_mm = 200.0
diameter_mm = 1.4
youngs_modulus_gpa = 207.0
shear_modulus_gpa = 79.0

[camera]
mm_per_px = {scale}
base_px = [{col}, {row}]
base_direction_deg = {deg}
"""

LOADS = """\
case,load,s_mm,fx_N,fy_N
single,1,92,1.71,0
double,1,67,4.0,0
double,2,194,-2.0,0
free,0,,0,0
"""


def write(tmp, name, text):
    p = tmp / name
    p.write_text(textwrap.dedent(text))
    return p


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sim")
    cfg = write(tmp, "crest.toml", TOML.format(col=120.0, row=540.0, deg=0.0, scale=0.15))
    loads = write(tmp, "loads.csv", LOADS)
    res = runner.invoke(app, ["simulate", str(loads), "--config", str(cfg), "--out", str(tmp / "ds")])
    assert res.exit_code == 0, res.output
    return tmp / "ds"


def test_dataset_layout(dataset):
    assert sorted(p.name for p in dataset.iterdir()) == ["cases.csv", "crest.toml", "images", "true_shapes.parquet", "truth.csv"]
    assert sorted(p.name for p in (dataset / "images").iterdir()) == ["double.png", "free.png", "single.png"]
    cases = pd.read_csv(dataset / "cases.csv")
    assert list(cases["case"]) == ["single", "double", "free"]
    assert list(cases["n_loads"]) == [1, 2, 0]
    cfg = load_config(dataset / "crest.toml")
    assert cfg.kind == "rod-image" and cfg.rod.length == pytest.approx(0.2)


def test_truth(dataset):
    t = pd.read_csv(dataset / "truth.csv")
    assert list(t.columns) == ["case", "load", "s_mm", "magnitude_N"]
    single = t[t.case == "single"].set_index("load")
    assert single.loc[1, "s_mm"] == 92 and single.loc[1, "magnitude_N"] == pytest.approx(1.71)
    # a single normal load: the base force magnitude equals the load (global equilibrium)
    assert single.loc[0, "magnitude_N"] == pytest.approx(1.71, rel=1e-9)
    assert np.isnan(single.loc[0, "s_mm"])
    double = t[t.case == "double"].set_index("load")
    assert double.loc[0, "magnitude_N"] < 4.0 - 2.0 + 0.5  # opposing loads partly cancel
    assert t[(t.case == "free") & (t.load == 0)].magnitude_N.iloc[0] == 0.0


def test_true_shapes_agree_with_model(dataset):
    shapes = pd.read_parquet(dataset / "true_shapes.parquet")
    assert list(shapes.columns) == ["case", "s_mm", "x_mm", "y_mm", "z_mm"]
    assert str(shapes["case"].dtype) == "string"
    cfg = load_config(dataset / "crest.toml")
    rod = cfg.rod.rod()
    sh = shapes[shapes.case == "double"]
    assert np.diff(sh.s_mm).max() <= 0.5
    assert sh.s_mm.iloc[0] == 0 and sh.s_mm.iloc[-1] == pytest.approx(200)
    res = solve_cantilever(rod, [(PointLoads(s=np.array([0.067, 0.194]), F=np.array([[4.0, 0, 0], [-2.0, 0, 0]])), np.zeros(0))], steps=48)
    p = res.solution.positions_at(sh.s_mm.to_numpy() * 1e-3)[0] * 1e3
    # simulate uses 4x finer steps; at 48 steps the model is within ~1e-7 L = 0.02 um
    np.testing.assert_allclose(sh[["x_mm", "y_mm", "z_mm"]].to_numpy(), p, atol=1e-4)
    free = shapes[shapes.case == "free"]
    np.testing.assert_allclose(free.x_mm, 0, atol=1e-12)
    np.testing.assert_allclose(free.z_mm, free.s_mm, atol=1e-9)


def _is_paint(bgr):
    hsv = cv2.cvtColor(np.uint8([[bgr]]), cv2.COLOR_BGR2HSV)[0, 0]
    return 35 <= hsv[0] <= 90 and hsv[1] >= 60 and hsv[2] >= 40


def _check_rod_pixels(ds, case, cam):
    img = cv2.imread(str(ds / "images" / f"{case}.png"))
    assert img.shape == (1080, 1920, 3)
    sh = pd.read_parquet(ds / "true_shapes.parquet")
    sh = sh[sh.case == case]
    p = sh[["x_mm", "y_mm", "z_mm"]].to_numpy() * 1e-3
    px = pixel_from_base(cam, p)
    t = np.gradient(px, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    nrm = np.stack([-t[:, 1], t[:, 0]], axis=1)
    k = 0
    for i in range(20, len(px) - 20, 40):
        c, r = np.round(px[i]).astype(int)
        assert 0 <= c < 1920 and 0 <= r < 1080
        assert _is_paint(img[r, c]), (case, i, img[r, c])
        # 12 px off the centreline (rod radius 4.7 px) is not paint
        for side in (-1, 1):
            c2, r2 = np.round(px[i] + side * 12 * nrm[i]).astype(int)
            assert not _is_paint(img[r2, c2])
        k += 1
    assert k >= 15


def test_images_follow_camera_convention(dataset):
    cam = load_config(dataset / "crest.toml").camera
    for case in ("single", "double", "free"):
        _check_rod_pixels(dataset, case, cam)
    # base direction 0 deg: +z is +column, +x (z turned CCW on screen) is up
    sh = pd.read_parquet(dataset / "true_shapes.parquet")
    tipx = sh[sh.case == "single"].x_mm.iloc[-1]
    assert tipx > 5  # the load pushes toward +x ...
    assert pixel_from_base(cam, [tipx * 1e-3, 0, 0.1])[1] < 540  # ... which is up on screen


@pytest.mark.parametrize("deg,col,row", [(90.0, 960.0, 1040.0), (180.0, 1800.0, 540.0), (-90.0, 960.0, 40.0)])
def test_images_other_directions(tmp_path, deg, col, row):
    cfg = write(tmp_path, "crest.toml", TOML.format(col=col, row=row, deg=deg, scale=0.2))
    loads = write(tmp_path, "loads.csv", "case,load,s_mm,fx_N,fy_N\nc1,1,150,0.8,0\n")
    res = runner.invoke(app, ["simulate", str(loads), "--config", str(cfg), "--out", str(tmp_path / "ds")])
    assert res.exit_code == 0, res.output
    _check_rod_pixels(tmp_path / "ds", "c1", load_config(cfg).camera)


BAD = [
    ("missing column", "case,load,s_mm,fx_N\nc,1,50,1\n", None, ["loads.csv", "fy_N", "missing column"]),
    ("s beyond L", "case,load,s_mm,fx_N,fy_N\nc,1,250,1,0\n", None, ["loads.csv", "row 2", "s_mm", "outside the rod"]),
    ("negative s", "case,load,s_mm,fx_N,fy_N\nc,1,-1,1,0\n", None, ["row 2", "s_mm"]),
    ("nan", "case,load,s_mm,fx_N,fy_N\nc,1,50,1,0\nc,2,60,nan,0\n", None, ["row 3", "fx_N", "finite"]),
    ("text", "case,load,s_mm,fx_N,fy_N\nc,1,50,abc,0\n", None, ["row 2", "fx_N", "not a number"]),
    ("hostile id", "case,load,s_mm,fx_N,fy_N\n../x,1,50,1,0\n", None, ["row 2", "case"]),
    ("negative stiffness", None, ("youngs_modulus_gpa = 207.0", "youngs_modulus_gpa = -207.0"), ["crest.toml", "youngs_modulus_gpa", "positive"]),
    ("missing field", None, ("length_mm = 200.0\n", ""), ["crest.toml", "[rod] length_mm", "required"]),
    ("bad toml", None, ("[rod]", "[rod"), ["crest.toml", "malformed TOML"]),
    ("inf field", None, ("mm_per_px = 0.15", "mm_per_px = inf"), ["crest.toml", "mm_per_px", "finite"]),
]


@pytest.mark.parametrize("name,loads_text,toml_edit,expect", BAD, ids=[b[0] for b in BAD])
def test_bad_input_one_line_nothing_written(tmp_path, name, loads_text, toml_edit, expect):
    toml = TOML.format(col=120.0, row=540.0, deg=0.0, scale=0.15)
    if toml_edit:
        toml = toml.replace(*toml_edit)
    cfg = write(tmp_path, "crest.toml", toml)
    loads = write(tmp_path, "loads.csv", loads_text or "case,load,s_mm,fx_N,fy_N\nc,1,50,1,0\n")
    out = tmp_path / "ds"
    res = runner.invoke(app, ["simulate", str(loads), "--config", str(cfg), "--out", str(out)])
    assert res.exit_code == 1
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert "Traceback" not in res.output
    for e in expect:
        assert e in lines[0], (e, lines[0])
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["crest.toml", "loads.csv"]
