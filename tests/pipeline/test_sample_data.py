"""The README's main job on the bundled sample data, and that the data is what its README says."""

import shutil
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from crest.cli import app

SAMPLE = Path(__file__).resolve().parents[2] / "sample_data"
runner = CliRunner()


def test_sample_rod_data_regenerates_bit_identically(tmp_path):
    ds = SAMPLE / "rod-200"
    res = runner.invoke(app, ["simulate", str(ds / "loads.csv"), "--config", str(ds / "crest.toml"), "--out", str(tmp_path / "ds"), "--jpeg-quality", "95", "--seed", "1"])
    assert res.exit_code == 0, res.output
    for img in (ds / "images").iterdir():
        assert (tmp_path / "ds" / "images" / img.name).read_bytes() == img.read_bytes(), img.name
    assert (tmp_path / "ds" / "truth.csv").read_text() == (ds / "truth.csv").read_text()


def test_readme_main_job_recovers_the_truth(tmp_path):
    ds = tmp_path / "rod-200"
    shutil.copytree(SAMPLE / "rod-200", ds)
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
