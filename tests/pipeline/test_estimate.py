"""``crest estimate`` end to end: images -> segment -> estimate (sample data), outputs, bad input."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from crest.cli import app
from crest.mechanics import PointLoads, solve_cantilever
from crest.benches.rod import rod_for
from _support.sample import copy_sample

SAMPLE = Path(__file__).resolve().parents[2] / "sample_data" / "rod-200"


def _run(*args):
    return CliRunner().invoke(app, ["estimate", *map(str, args)])


@pytest.fixture(scope="module")
def sample(tmp_path_factory):
    """The 200 mm sample dataset, segmented once (images -> shapes.parquet)."""
    ds = tmp_path_factory.mktemp("est") / "rod-200"
    copy_sample(SAMPLE, ds)
    r = CliRunner().invoke(app, ["segment", str(ds)])
    assert r.exit_code == 0, r.output
    return ds


def test_images_to_estimates_end_to_end(sample, tmp_path):
    ds = tmp_path / "ds"
    copy_sample(sample, ds)
    r = _run(ds, "--n-loads", "auto")
    assert r.exit_code == 0, r.output
    out = ds / "crest-out"
    est = pd.read_parquet(out / "estimates.parquet")
    assert list(est.columns) == ["case", "method", "load", "s_mm", "magnitude_N", "fx_N", "fy_N", "fz_N", "s_std_mm", "magnitude_std_N", "rms_mm", "converged", "mx_Nmm", "my_Nmm", "mz_Nmm"]
    assert est["converged"].all()
    truth = pd.read_csv(ds / "truth.csv")
    for case, t in truth.groupby("case"):
        e = est[est["case"] == case]
        tl, el = t[t["load"] > 0].sort_values("s_mm"), e[e["load"] > 0].sort_values("s_mm")
        assert len(el) == len(tl), case  # auto K found the true number of loads
        # segmented images: errors well below the bench means (2-3 mm, 0.05-0.1 N)
        np.testing.assert_allclose(el["s_mm"], tl["s_mm"], atol=2.0)
        np.testing.assert_allclose(el["magnitude_N"], tl["magnitude_N"], atol=0.1)
        r0 = e[e["load"] == 0].iloc[0]
        assert r0["magnitude_N"] == pytest.approx(np.hypot(np.hypot(r0["fx_N"], r0["fy_N"]), r0["fz_N"]))
        assert abs(r0["magnitude_N"] - t[t["load"] == 0]["magnitude_N"].iloc[0]) < 0.1
        assert (e["rms_mm"] < 0.05).all()
    fits = pd.read_parquet(out / "fits.parquet")
    assert list(fits.columns) == ["case", "s_mm", "x_mm", "y_mm", "z_mm"]
    true = pd.read_parquet(ds / "true_shapes.parquet")
    for case, f in fits.groupby("case"):
        t = true[true["case"] == case]
        # the fitted curve lies on the true centreline to ~the segmentation error
        dx = np.interp(t["s_mm"], f["s_mm"], f["x_mm"]) - t["x_mm"]
        assert np.sqrt(np.mean(dx**2)) < 0.05
    assert not (out / "distribution.parquet").exists()  # dirac: no distribution
    assert not (out / "failures.parquet").exists()


def test_fourier_writes_distribution(sample, tmp_path):
    ds = tmp_path / "ds"
    copy_sample(sample, ds)
    r = _run(ds, "--method", "fourier", "--n-loads", "1")
    assert r.exit_code in (0, 1), r.output
    dist = pd.read_parquet(ds / "crest-out" / "distribution.parquet")
    assert list(dist.columns) == ["case", "s_mm", "fx_N_per_mm", "fy_N_per_mm", "fz_N_per_mm"]
    est = pd.read_parquet(ds / "crest-out" / "estimates.parquet")
    for case, d in dist.groupby("case"):
        assert np.allclose(np.diff(d["s_mm"]), 1.0)
        # the distribution's integral is the base resultant (n0 = int f ds; trapezoid on 1 mm)
        F = np.array([np.trapezoid(d[c], d["s_mm"]) for c in ("fx_N_per_mm", "fy_N_per_mm", "fz_N_per_mm")])
        r0 = est[(est["case"] == case) & (est["load"] == 0)].iloc[0]
        np.testing.assert_allclose(F, r0[["fx_N", "fy_N", "fz_N"]].to_numpy(float), atol=0.02 * r0["magnitude_N"] + 0.01)


def _shapes_dataset(tmp_path, cases):
    """A dataset with crest.toml and a ready DIR/shapes.parquet (no images)."""
    ds = tmp_path / "ds"
    ds.mkdir()
    shutil.copyfile(SAMPLE / "crest.toml", ds / "crest.toml")
    rows = []
    for case, (s, q) in cases.items():
        for i, (si, qi) in enumerate(zip(s, q)):
            rows.append((case, i, si * 1e3, qi[0] * 1e3, qi[1] * 1e3, qi[2] * 1e3))
    df = pd.DataFrame(rows, columns=["case", "point", "s_mm", "x_mm", "y_mm", "z_mm"])
    (ds / "crest-out").mkdir()
    df.to_parquet(ds / "crest-out" / "shapes.parquet", index=False)
    return ds


def test_bad_cases_are_recorded_and_others_processed(tmp_path):
    rod = rod_for(200)
    res = solve_cantilever(rod, [(PointLoads(s=np.array([0.12]), F=np.array([[1.0, 0, 0]])), np.zeros(0))], steps=192)
    s = np.linspace(0, rod.L, 98)
    good = res.solution.positions_at(s)[0]
    good[:, 1] = 0
    nan = good.copy()
    nan[40, 0] = np.nan
    ds = _shapes_dataset(
        tmp_path,
        {
            "good": (s, good),
            "few": (s[:5], good[:5]),
            "nan": (s, nan),
            "long": (s * 1.2, good * 1.2),
            "wrong": (s, good + np.c_[0.01 * np.sin(np.linspace(0, 12, 98)), np.zeros(98), np.zeros(98)]),
        },
    )
    r = _run(ds, "--n-loads", "1")
    assert r.exit_code == 1, r.output
    fails = pd.read_parquet(ds / "crest-out" / "failures.parquet").set_index("case")
    assert set(fails.index) == {"few", "nan", "long", "wrong"}
    assert (fails["stage"] == "estimate").all()
    assert "too few" in fails.loc["few", "reason"]
    assert "non-finite" in fails.loc["nan", "reason"]
    assert "longer than the 200 mm rod" in fails.loc["long", "reason"]
    est = pd.read_parquet(ds / "crest-out" / "estimates.parquet")
    assert est[est["case"] == "good"]["converged"].all()
    # a shape the model cannot explain keeps its rows, flagged
    assert not est[est["case"] == "wrong"]["converged"].any()
    assert "traceback" not in r.output.lower()


def test_usage_errors(tmp_path):
    r = _run(tmp_path / "missing")
    assert r.exit_code == 1 and "crest.toml" in r.output and "Traceback" not in r.output
    ds = _shapes_dataset(tmp_path, {})
    r = _run(ds, "--n-loads", "two")
    assert r.exit_code == 2
    r = _run(ds, "--method", "spline")
    assert r.exit_code == 2 and "--method" in r.output  # a usage error
