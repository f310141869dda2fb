"""crest calibrate / crest estimate for kind tendon-tracker on a small virtual bench.

The full bench (all cases of Tables 4.2-4.4) is benchmarks/bench_tendon.py; here a
few cases of each kind keep the run short.  Data: crest simulate with tracker
noise 0.2 mm and tension noise 0.05 N (seed 0), as in the issue's acceptance.
"""

import shutil

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from crest.cli._app import app
from crest.estimation._tendon import TendonProblem, estimate_case, track
from crest.pipeline.simulate import simulate
from crest.benches.tendon import write_bench_inputs
from crest.schemas import load_config

runner = CliRunner()


def _dataset(root, robot, only):
    loads = write_bench_inputs(root / "in", robot, only=only)
    ds = root / "ds"
    assert simulate(loads, loads.with_name("crest.toml"), ds, log=lambda m: None) == []
    # the dataset's crest.toml leaves the density to crest calibrate
    text = (ds / "crest.toml").read_text().replace("linear_density_kg_per_m", "# linear_density_kg_per_m")
    (ds / "crest.toml").write_text(text)
    return ds


@pytest.fixture(scope="module")
def bench1(tmp_path_factory):
    ds = _dataset(tmp_path_factory.mktemp("t1"), "1dof", ["single-in-04", "single-in-06", "single-out-09", "single-out-10"])
    r = runner.invoke(app, ["calibrate", str(ds)])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["estimate", str(ds)])
    assert r.exit_code == 0, r.output
    return ds


@pytest.fixture(scope="module")
def bench2(tmp_path_factory):
    ds = _dataset(tmp_path_factory.mktemp("t2"), "2dof", ["dof2-01"])
    r = runner.invoke(app, ["calibrate", str(ds)])
    assert r.exit_code == 0, r.output
    return ds


@pytest.mark.parametrize("which, rho_true", [("bench1", 0.144), ("bench2", 0.252)])
def test_density_recovered(which, rho_true, request):
    ds = request.getfixturevalue(which)
    cal = pd.read_parquet(ds / "crest-out" / "calibration.parquet")
    assert list(cal.columns) == ["parameter", "value", "std", "unit"]
    row = cal.set_index("parameter").loc["linear_density"]
    assert row.unit == "kg/m"
    # acceptance: within 1 %; and the reported sigma must cover the error (3 sigma)
    assert abs(row.value / rho_true - 1) < 0.01
    assert abs(row.value - rho_true) < 3 * row["std"]
    # measured sigma: 0.8 % (1-DoF), 1.1 % (2-DoF, stiffer 2.5 mm backbone: less sag);
    # the registration rotation of the tracker trades against the sag
    assert 0 < row["std"] < 0.015 * rho_true


def test_estimates_table_and_accuracy(bench1):
    est = pd.read_parquet(bench1 / "crest-out" / "estimates.parquet")
    cols = ["case", "method", "load", "s_mm", "magnitude_N", "fx_N", "fy_N", "fz_N", "s_std_mm", "magnitude_std_N", "rms_mm", "converged"]
    assert list(est.columns)[: len(cols)] == cols
    assert est.converged.all()
    truth = pd.read_csv(bench1 / "truth.csv")
    e = est[est.load > 0].merge(truth[truth.load > 0], on=["case", "load"], suffixes=("", "_true"))
    assert len(e) == 4
    dm = np.abs(e.magnitude_N - e.magnitude_N_true)
    ds = np.abs(e.s_mm - e.s_mm_true)
    # every error within 3 reported sigma (+ 2 % / 2 mm for the model-grid and
    # Gaussian-vs-point-load difference): the uncertainty is honest
    assert np.all(dm <= 3 * e.magnitude_std_N + 0.02 * e.magnitude_N_true)
    assert np.all(ds <= 3 * e.s_std_mm + 2.0)
    # the 1-DoF single-load bounds, mean magnitude / location error <= 0.15 N / 1.5 cm,
    # on these four Table 4.2 cases (two loads at 10 cm, two at 30 cm); measured ~0.05 N / 0.3 cm
    assert dm.mean() <= 0.15 and ds.mean() <= 15.0
    # the fit explains the markers to the noise level (sigma 0.2 mm per axis: RMS ~0.35 mm)
    assert np.all(est.rms_mm < 0.6)
    # load 0 is the resultant of the estimated loads
    r0 = est[est.load == 0].set_index("case")
    t0 = truth[truth.load == 0].set_index("case")
    for case in r0.index:
        assert abs(r0.loc[case, "magnitude_N"] - t0.loc[case, "magnitude_N"]) <= 3 * r0.loc[case, "magnitude_std_N"] + 0.05


def _problems(ds, cases):
    cfg = load_config(ds / "crest.toml")
    from crest.pipeline.ingest import read_ingested

    shapes, tensions = read_ingested(ds / "crest-out")
    rho = float(pd.read_parquet(ds / "crest-out" / "calibration.parquet")["value"].iloc[0])
    return [TendonProblem(cfg.robot.robot(), tensions[c], rho, shapes[c], n_loads=1) for c in cases]


def test_lm_agrees_with_ekf(bench1):
    # the two solvers minimize the same problem: same answer well within one sigma
    (pb,) = _problems(bench1, ["single-in-04"])
    a = estimate_case(pb, solver="ekf")
    (pb,) = _problems(bench1, ["single-in-04"])
    b = estimate_case(pb, solver="lm")
    assert abs(a.s[0] - b.s[0]) < 0.2 * a.s_std[0]
    assert abs(a.magnitude[0] - b.magnitude[0]) < 0.2 * a.magnitude_std[0]


def test_tracking_mode_matches_cold_start(bench1):
    # a warm-started sequence of the same frame converges to the cold-start answer
    pbs = _problems(bench1, ["single-out-10"] * 3)
    ests = list(track(pbs))
    cold = ests[0]
    for e in ests[1:]:
        assert abs(e.s[0] - cold.s[0]) < 0.1 * cold.s_std[0]
        assert abs(e.magnitude[0] - cold.magnitude[0]) < 0.1 * cold.magnitude_std[0]


def test_registration_far_off_is_a_case_failure(tmp_path, bench1):
    ds = tmp_path / "ds"
    shutil.copytree(bench1, ds, ignore=shutil.ignore_patterns("crest-out"))
    shutil.copytree(bench1 / "crest-out", ds / "crest-out", ignore=shutil.ignore_patterns("shapes.parquet", "tensions.parquet", "estimates.parquet"))
    tr = pd.read_csv(ds / "tracker.csv")
    m = tr.case == "single-out-10"
    th = np.radians(10.0)  # tracker frame turned 10 degrees about the base's y axis
    x, z = tr.loc[m, "x_mm"].to_numpy(), tr.loc[m, "z_mm"].to_numpy()
    tr.loc[m, "x_mm"] = np.cos(th) * x + np.sin(th) * z
    tr.loc[m, "z_mm"] = -np.sin(th) * x + np.cos(th) * z
    tr.to_csv(ds / "tracker.csv", index=False)
    r = runner.invoke(app, ["estimate", str(ds)])
    assert r.exit_code == 1
    f = pd.read_parquet(ds / "crest-out" / "failures.parquet")
    assert f.query("stage == 'estimate'").case.tolist() == ["single-out-10"]
    est = pd.read_parquet(ds / "crest-out" / "estimates.parquet")
    assert est.set_index(["case", "load"]).loc[("single-in-04", 1), "converged"]
    assert not est.set_index(["case", "load"]).loc[("single-out-10", 1), "converged"]
    # the refused case keeps its fitted backbone too (as rod-image fits do): s = 0..400 mm, 0.5 mm apart
    fits = pd.read_parquet(ds / "crest-out" / "fits.parquet")
    assert list(dict.fromkeys(fits.case)) == list(dict.fromkeys(est.case))
    assert fits.groupby("case").size().to_dict() == {c: 801 for c in est.case.unique()}


def test_missing_density_is_one_line(tmp_path, bench1):
    """No density in crest.toml and no calibration case to find it from: one line. (With
    calibration cases, crest estimate calibrates first, as the contract has stages bring their
    missing inputs up to date: tests/pipeline/test_content_staleness.py.)"""
    ds = tmp_path / "ds"
    shutil.copytree(bench1, ds, ignore=shutil.ignore_patterns("crest-out"))
    cases = pd.read_csv(ds / "cases.csv")
    keep = set(cases.case[cases.role != "calibration"])
    for name in ("cases.csv", "tracker.csv", "tensions.csv"):
        df = pd.read_csv(ds / name)
        df[df.case.isin(keep)].to_csv(ds / name, index=False)
    r = runner.invoke(app, ["estimate", str(ds)])
    assert r.exit_code == 1
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and "linear_density_kg_per_m" in lines[0] and "crest calibrate" in lines[0]


def test_n_loads_auto_chooses_k_per_case(tmp_path, bench1):
    # crest estimate --n-loads auto for the tendon robot (the rod's rule: BIC among the fits the
    # data determine): the four single-load cases of Table 4.2 come out with one load each
    ds = tmp_path / "ds"
    shutil.copytree(bench1, ds, ignore=shutil.ignore_patterns("crest-out"))
    shutil.copytree(bench1 / "crest-out", ds / "crest-out", ignore=shutil.ignore_patterns("estimates.parquet", "fits.parquet", ".crest-cache"))
    r = runner.invoke(app, ["estimate", str(ds), "--n-loads", "auto"])
    assert r.exit_code == 0, r.output
    est = pd.read_parquet(ds / "crest-out" / "estimates.parquet")
    assert est[est.load > 0].groupby("case").size().to_dict() == {c: 1 for c in ["single-in-04", "single-in-06", "single-out-09", "single-out-10"]}
    assert est.converged.all()
