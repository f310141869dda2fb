"""Acceptance on the whole virtual bench of Tables 4.2-4.4 (issue: tendon robots).

Every case of the three tables through the command line -- ``crest simulate`` (tracker
noise 0.2 mm, tension noise 0.05 N, seed 0), ``crest calibrate`` (the density), ``crest
estimate`` -- and the issue's bounds on the mean errors.  The bench's choices (stroke to
tension maps, load directions, the 2-DoF backbone) are documented in
crest.benches.tendon; benchmarks/bench_tendon.py prints the same tables.
"""

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from crest.cli._app import app
from crest.benches.tendon import simulate_bench

runner = CliRunner()


def _run(root, robot, paired=False):
    ds = simulate_bench(root / "in", robot, root / "ds", paired=paired)  # the density comes from crest calibrate
    r = runner.invoke(app, ["calibrate", str(ds)])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["estimate", str(ds)])
    out = ds / "crest-out"
    # a case may fail only as "not determined by the data" (a load within 3 sigma of zero, or a
    # location sigma above 10 % of the robot: issue 15): reported, with converged = false
    undetermined = set()
    if r.exit_code == 1:
        f = pd.read_parquet(out / "failures.parquet").query("stage == 'estimate'")
        assert f.reason.str.startswith("not determined by the data").all(), r.output
        undetermined = set(f.case)
    else:
        assert r.exit_code == 0, r.output
    est = pd.read_parquet(out / "estimates.parquet").query("load > 0")
    truth = pd.read_csv(ds / "truth.csv").query("load > 0")
    cases = pd.read_csv(ds / "cases.csv").set_index("case")
    rows = []
    for case, e in est.groupby("case"):
        t = truth[truth.case == case].sort_values("s_mm")
        e = e.sort_values("s_mm")
        assert len(e) == len(t)
        for (_, ei), (_, ti) in zip(e.iterrows(), t.iterrows()):
            rows.append(dict(
                case=case, K=len(t), plane=cases.loc[case, "plane"], converged=ei.converged, undetermined=case in undetermined,
                dm=abs(ei.magnitude_N - ti.magnitude_N), ds=abs(ei.s_mm - ti.s_mm),
                sm=ei.magnitude_std_N, ss=ei.s_std_mm,
            ))
    rho = pd.read_parquet(out / "calibration.parquet").set_index("parameter").loc["linear_density", "value"]
    return pd.DataFrame(rows), float(rho)


@pytest.fixture(scope="module")
def one_dof(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("b1"), "1dof")


@pytest.fixture(scope="module")
def two_dof(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("b2"), "2dof")


def test_density_within_one_percent(one_dof, two_dof):
    assert abs(one_dof[1] / 0.144 - 1) < 0.01
    assert abs(two_dof[1] / 0.252 - 1) < 0.01


def test_one_dof_tables_4_2_and_4_3(one_dof):
    df, _ = one_dof
    assert df.converged.all()  # every load of Tables 4.2-4.3 is determined by the markers
    single, double = df[df.K == 1], df[df.K == 2]
    assert len(single) == 10 and len(double) == 16
    # the bounds on the means: 0.15 N / 1.5 cm (single), 0.25 N / 1.5 cm (double)
    assert single.dm.mean() <= 0.15 and single.ds.mean() <= 15.0
    assert double.dm.mean() <= 0.25 and double.ds.mean() <= 15.0
    # and every load within 4 reported sigma (+ 2 mm: the Gaussian's width against a point load)
    assert np.all(df.dm <= 4 * df.sm + 0.02) and np.all(df.ds <= 4 * df.ss + 2.0)


def test_two_dof_table_4_4(two_dof):
    df, _ = two_dof
    # measured (seed 0): dof2-01's 1.2 N near the base is 2.7 sigma from zero and dof2-08's second
    # load has a 61 mm location sigma: flagged "not determined", their rows kept; the rest converge
    assert (df.converged | df.undetermined).all() and df.undetermined.groupby(df.case).first().sum() <= 2
    assert len(df) == 10  # six single and two double cases
    assert df.dm.mean() <= 0.30 and df.ds.mean() <= 20.0
    assert np.all(df.dm <= 4 * df.sm + 0.02) and np.all(df.ds <= 4 * df.ss + 2.0)


@pytest.mark.parametrize("robot", ["1dof", "2dof"])
def test_out_of_plane_as_well_as_in_plane(robot, tmp_path):
    # paired design: every single-load row of Table 4.2 (1-DoF) or 4.4 (2-DoF) pushing
    # in the plane of gravity and out of it, same location, magnitude and actuation
    df, _ = _run(tmp_path, robot, paired=True)
    assert (df.converged | df.undetermined).all()
    i, o = df[df.plane == "in"], df[df.plane == "out"]
    assert len(i) == len(o) == (10 if robot == "1dof" else 6)
    # the reported uncertainty is deterministic given the geometry: within 1.5x outright
    assert o.sm.mean() <= 1.5 * i.sm.mean() and o.ss.mean() <= 1.5 * i.ss.mean()
    # the errors of one noise draw are noisy (6-10 fits a side): 1.5x plus a floor of one
    # mean reported sigma / sqrt(n) (benchmarks/bench_tendon.py: three draws give 0.68-1.09x)
    n = len(i)
    assert o.dm.mean() <= 1.5 * i.dm.mean() + i.sm.mean() / np.sqrt(n)
    assert o.ds.mean() <= 1.5 * i.ds.mean() + i.ss.mean() / np.sqrt(n)
