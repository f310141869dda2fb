"""crest simulate (kind tendon-tracker) and crest ingest: layout, truth, bad input per case."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from crest.cli._app import app
from crest.mechanics import PointLoads, solve_tendon
from crest.pipeline.ingest import ingest
from crest.pipeline.simulate import simulate
from crest.benches.tendon import write_bench_inputs
from crest.schemas import load_config
from _support.sample import copy_sample

SAMPLE = Path(__file__).resolve().parents[2] / "sample_data" / "tendon-1dof"
runner = CliRunner()


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    root = tmp_path_factory.mktemp("tendon-sim")
    loads = write_bench_inputs(root / "in", "1dof", only=["single-in-04", "double-in-01"], calibration=False)
    failures = simulate(loads, loads.with_name("crest.toml"), root / "ds", seed=3, tracker_noise_mm=0.2, tension_noise_N=0.05, log=lambda m: None)
    assert failures == []
    return root


def test_simulate_layout_and_truth(simulated):
    ds = simulated / "ds"
    assert {p.name for p in ds.iterdir()} == {"crest.toml", "cases.csv", "truth.csv", "tracker.csv", "tensions.csv", "true_shapes.parquet"}
    tr = pd.read_csv(ds / "tracker.csv")
    assert list(tr.columns) == ["case", "marker", "x_mm", "y_mm", "z_mm"]
    assert sorted(tr.marker.unique()) == list(range(1, 10))
    truth = pd.read_csv(ds / "truth.csv")
    t = truth[truth.case == "double-in-01"].sort_values("load")
    assert t.s_mm.tolist()[1:] == [200.0, 300.0] and t.magnitude_N.tolist()[1:] == [3.3, 1.9]
    cases = pd.read_csv(ds / "cases.csv")
    assert cases.set_index("case").loc["double-in-01", "n_loads"] == 2
    shapes = pd.read_parquet(ds / "true_shapes.parquet")
    g = shapes[shapes.case == "single-in-04"]
    assert np.max(np.diff(g.s_mm)) <= 0.5  # contract: at most 0.5 mm apart


def test_simulated_markers_are_the_model_plus_noise(simulated):
    # re-solve a case independently: the tracker markers differ from the model's disks by
    # the seeded noise only (sigma 0.2 mm: |mean| < 4 sigma/sqrt(27), std within 50 %)
    ds = simulated / "ds"
    cfg = load_config(ds / "crest.toml")
    robot = cfg.robot.robot()
    loads = pd.read_csv(simulated / "in" / "LOADS.csv")
    row = loads[loads.case == "single-in-04"].iloc[0]
    pl = PointLoads(s=np.array([row.s_mm * 1e-3]), F=np.array([[row.fx_N, row.fy_N, 0.0]]), frame="local")
    tau = pd.read_csv(simulated / "in" / "tensions.csv").set_index("case").loc["single-in-04", "tension_N"]
    sol = solve_tendon(robot, [tau], cfg.robot.linear_density, [(pl, np.zeros(0))], steps=32).solution
    tr = pd.read_csv(ds / "tracker.csv")
    m = tr[tr.case == "single-in-04"].sort_values("marker")[["x_mm", "y_mm", "z_mm"]].to_numpy()
    d = (m - sol.disk_positions()[0] * 1e3).ravel()
    assert abs(d.mean()) < 4 * 0.2 / np.sqrt(27)
    assert 0.1 < d.std() < 0.3
    t_meas = pd.read_csv(ds / "tensions.csv").set_index("case").loc["single-in-04", "tension_N"]
    assert abs(t_meas - tau) < 5 * 0.05


def test_ingest_sample(tmp_path):
    ds = tmp_path / "ds"
    copy_sample(SAMPLE, ds)
    r = runner.invoke(app, ["ingest", str(ds)])
    assert r.exit_code == 0, r.output
    sh = pd.read_parquet(ds / "crest-out" / "shapes.parquet")
    assert list(sh.columns)[:6] == ["case", "point", "s_mm", "x_mm", "y_mm", "z_mm"]
    cfg = load_config(ds / "crest.toml")
    g = sh[sh.case == "single-in-04"]
    np.testing.assert_allclose(g.s_mm, np.array(cfg.robot.disks) * 1e3)
    assert g.point.tolist() == list(range(9))
    te = pd.read_parquet(ds / "crest-out" / "tensions.parquet")
    assert list(te.columns) == ["case", "tendon", "tension_N"]
    assert set(te.case) == set(pd.read_csv(ds / "cases.csv").case)


def _corrupt(ds, case, what):
    tr = pd.read_csv(ds / "tracker.csv", dtype=str, keep_default_na=False)
    te = pd.read_csv(ds / "tensions.csv", dtype=str, keep_default_na=False)
    rows = tr.index[tr.case == case]
    if what == "missing-marker":
        tr = tr.drop(rows[3])
    elif what == "marker-beyond":
        tr.loc[rows[8], "marker"] = "10"
    elif what == "duplicate-marker":
        tr.loc[rows[8], "marker"] = "8"
    elif what == "nan":
        tr.loc[rows[2], "y_mm"] = "nan"
    elif what == "far-frame":
        tr.loc[rows, "z_mm"] = (tr.loc[rows, "z_mm"].astype(float) + 80.0).astype(str)
    elif what == "units-m":
        for c in ("x_mm", "y_mm", "z_mm"):
            tr.loc[rows, c] = (tr.loc[rows, c].astype(float) / 1000).astype(str)
    elif what == "negative-tension":
        te.loc[te.case == case, "tension_N"] = "-1.0"
    elif what == "unknown-tendon":
        te.loc[te.case == case, "tendon"] = "t9"
    elif what == "missing-tension":
        te = te[te.case != case]
    tr.to_csv(ds / "tracker.csv", index=False)
    te.to_csv(ds / "tensions.csv", index=False)


@pytest.mark.parametrize(
    "what, words",
    [
        ("marker-beyond", "beyond the 9 disks"),
        ("duplicate-marker", "listed twice"),
        ("nan", "not a finite number"),
        ("far-frame", "far from the base frame"),
        ("units-m", "units must be mm"),
        ("negative-tension", "must not be negative"),
        ("unknown-tendon", "unknown tendon"),
        ("missing-tension", "no tension"),
    ],
)
def test_bad_case_is_recorded_others_processed(tmp_path, what, words):
    ds = tmp_path / "ds"
    copy_sample(SAMPLE, ds)
    _corrupt(ds, "single-out-07", what)
    r = runner.invoke(app, ["ingest", str(ds)])
    assert r.exit_code == 1
    assert "single-out-07" in r.output and words in r.output
    f = pd.read_parquet(ds / "crest-out" / "failures.parquet")
    assert f.case.tolist() == ["single-out-07"] and f.stage.tolist() == ["ingest"] and words in f.reason.iloc[0]
    sh = pd.read_parquet(ds / "crest-out" / "shapes.parquet")
    assert "single-out-07" not in set(sh.case) and "single-in-04" in set(sh.case)


def test_whole_file_errors_are_one_line(tmp_path):
    ds = tmp_path / "ds"
    copy_sample(SAMPLE, ds)
    (ds / "tensions.csv").unlink()
    r = runner.invoke(app, ["ingest", str(ds)])
    assert r.exit_code == 1
    err = r.output.strip().splitlines()
    assert len(err) == 1 and "tensions.csv" in err[0] and "not found" in err[0]
    assert not (ds / "crest-out" / "shapes.parquet").exists()


def test_ingest_leaves_dataset_untouched(tmp_path):
    ds = tmp_path / "ds"
    copy_sample(SAMPLE, ds)
    before = {p.name: p.read_bytes() for p in ds.iterdir() if p.is_file()}
    ingest(ds, tmp_path / "out", log=lambda m: None)
    after = {p.name: p.read_bytes() for p in ds.iterdir() if p.is_file()}
    assert before == after and not (ds / "crest-out").exists()
