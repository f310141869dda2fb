"""Grey images (contract 2, `[segment] mode = "grey"`, `polarity`): a rod darker or lighter than the
board, segmented as accurately as in colour; a wrong polarity is one line naming the base pixel."""

from __future__ import annotations

import cv2
import numpy as np
import pandas as pd
import pytest
from _support.sample import SAMPLE_DATA
from typer.testing import CliRunner

from crest.cli import app

runner = CliRunner()
LOADS = "case,load,s_mm,fx_N,fy_N\ndouble-02,1,92,6.30,0\ndouble-02,2,168,-1.50,0\n"


@pytest.fixture(scope="module")
def colour(tmp_path_factory):
    root = tmp_path_factory.mktemp("grey")
    (root / "loads.csv").write_text(LOADS)
    r = runner.invoke(app, ["simulate", str(root / "loads.csv"), "--config", str(SAMPLE_DATA / "rod-200" / "crest.toml"), "--out", str(root / "ds")])
    assert r.exit_code == 0, r.output
    return root / "ds"


def _grey_dataset(colour, dst, polarity, invert):
    """The colour dataset with its image re-rendered on a plain board (no pegboard holes, no pegs:
    a grey rod's contrast with them reverses) and turned grey, inverted for a light rod."""
    import shutil

    from crest.schemas import load_config
    from crest.synth import RenderOptions, render_rod_image

    shutil.copytree(colour, dst)
    t = pd.read_parquet(dst / "true_shapes.parquet")
    s = np.linspace(0.0, t["s_mm"].iloc[-1], 10001)
    centre = np.stack([np.interp(s, t["s_mm"], t[c]) for c in ("x_mm", "y_mm", "z_mm")], axis=1) * 1e-3
    cfg = load_config(dst / "crest.toml")
    bgr = render_rod_image(cfg.camera, cfg.rod.diameter, centre, [], RenderOptions(hole_radius_mm=0.001), seed=4)
    g = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    cv2.imwrite(str(dst / "images" / "double-02.png"), 255 - g if invert else g)  # an 8-bit grey PNG
    toml = (dst / "crest.toml").read_text().replace("contract = 1", "contract = 2")
    (dst / "crest.toml").write_text(toml + f'\n[segment]\nmode = "grey"\npolarity = "{polarity}"\n')
    return dst


def _error(ds):
    s = pd.read_parquet(ds / "crest-out" / "shapes.parquet")
    t = pd.read_parquet(ds / "true_shapes.parquet")
    d = np.hypot(s["x_mm"] - np.interp(s["s_mm"], t["s_mm"], t["x_mm"]), s["z_mm"] - np.interp(s["s_mm"], t["s_mm"], t["z_mm"]))
    return d.mean(), d.max(), s["s_mm"].iloc[-1]


@pytest.mark.parametrize("polarity, invert", [("dark", False), ("light", True)])
def test_grey_rod_segmented_like_the_colour_one(colour, tmp_path, polarity, invert):
    ds = _grey_dataset(colour, tmp_path / "ds", polarity, invert)
    r = runner.invoke(app, ["segment", str(ds), "--no-overlays"])
    assert r.exit_code == 0, r.output
    mean, worst, length = _error(ds)
    # measured: mean 0.0035-0.0039 mm, max 0.03-0.08 mm (colour: 0.003 / 0.012 mm)
    assert mean < 0.01 and worst < 0.12 and abs(length - 200.0) < 0.05, (mean, worst, length)


def test_wrong_polarity_is_one_line(colour, tmp_path):
    ds = _grey_dataset(colour, tmp_path / "ds", "light", False)
    r = runner.invoke(app, ["segment", str(ds), "--no-overlays"])
    assert r.exit_code == 1
    assert "the rod is not lighter than the board" in r.output and "[segment] polarity" in r.output
