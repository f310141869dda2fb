"""The README's main job on the bundled sample data, and that the data is what its README says."""

from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from crest.cli import app
from _support.sample import copy_sample

SAMPLE = Path(__file__).resolve().parents[2] / "sample_data"
runner = CliRunner()


def test_sample_rod_data_regenerates(tmp_path):
    """`crest simulate` remakes sample_data/rod-200 (sample_data/README.md), on any CPU.

    The compiled kernel rounds differently on Intel and AMD (the 12th significant digit of a
    load magnitude differs), so numbers are compared to 1e-9 relative, not as text. A round-off
    change of the shape moves a pixel's anti-aliased coverage by ~1e-12, which can flip one
    8-bit level, and JPEG spreads that over its 8x8 block: images are compared as decoded
    pixels, at most 3 levels apart on at most 0.1 % of the pixels (bit-identical in practice).
    """
    import cv2
    import numpy as np

    ds = SAMPLE / "rod-200"
    new = tmp_path / "ds"
    res = runner.invoke(app, ["simulate", str(ds / "loads.csv"), "--config", str(ds / "crest.toml"), "--out", str(new), "--jpeg-quality", "95", "--seed", "1"])
    assert res.exit_code == 0, res.output
    imgs = sorted(p.name for p in (ds / "images").iterdir())
    assert sorted(p.name for p in (new / "images").iterdir()) == imgs
    for name in imgs:
        a = cv2.imread(str(new / "images" / name)).astype(int)
        b = cv2.imread(str(ds / "images" / name)).astype(int)
        assert a.shape == b.shape, name
        d = np.abs(a - b)
        assert d.max() <= 3 and (d > 0).mean() <= 1e-3, name
    for table, key in (("truth.csv", ["case", "load"]), ("cases.csv", ["case"])):
        got, want = (pd.read_csv(d / table).sort_values(key).reset_index(drop=True) for d in (new, ds))
        pd.testing.assert_frame_equal(got, want, check_exact=False, rtol=1e-9, atol=1e-9)
    got, want = (pd.read_parquet(d / "true_shapes.parquet") for d in (new, ds))
    pd.testing.assert_frame_equal(got, want, check_exact=False, rtol=1e-9, atol=1e-9)


def test_readme_main_job_recovers_the_truth(tmp_path):
    ds = tmp_path / "rod-200"
    copy_sample(SAMPLE / "rod-200", ds)
    res = runner.invoke(app, ["run", str(ds)])
    assert res.exit_code == 0, res.output
    out = ds / "crest-out"
    assert (out / "report" / "index.html").exists()
    est = pd.read_parquet(out / "estimates.parquet")
    truth = pd.read_csv(ds / "truth.csv")
    assert est["converged"].all()
    for case, t in truth[truth.load > 0].groupby("case"):
        e = est[(est.case == case) & (est.load > 0)].sort_values("s_mm")
        t = t.sort_values("s_mm")
        assert len(e) == len(t)
        # images at 0.15 mm/px: segmentation ~0.01 mm, so the fit is good to ~1 mm and a few
        # hundredths of a newton (the bench in benchmarks/README.md: 0.3 mm, 0.007-0.016 N)
        assert (e.s_mm.to_numpy() - t.s_mm.to_numpy()) == pytest.approx(0, abs=2.0)
        assert (e.magnitude_N.to_numpy() - t.magnitude_N.to_numpy()) == pytest.approx(0, abs=0.1)
