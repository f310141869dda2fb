"""Tendon datasets: `crest estimate` decides what is up to date by content, not modification
times -- an ingest is current when its outputs' inputs_digest matches the dataset's files, a
calibration when it was made from the current calibration cases."""

import os

import pandas as pd
import pytest
from typer.testing import CliRunner

from crest.cli import app
from crest.engine import parquet_inputs_digest
from _support.sample import copy_sample

runner = CliRunner()


@pytest.fixture(scope="module")
def estimated(tmp_path_factory):
    ds = copy_sample("tendon-1dof", tmp_path_factory.mktemp("stale") / "ds")
    r = runner.invoke(app, ["run", str(ds), "--quiet"])
    assert r.exit_code == 0, r.output
    return ds


def _copy(estimated, tmp_path):
    import shutil

    ds = copy_sample(estimated, tmp_path / "ds")
    shutil.copytree(estimated / "crest-out", ds / "crest-out")
    return ds


def _age(path, seconds=3600):
    st = path.stat()
    os.utime(path, ns=(st.st_atime_ns - int(seconds * 1e9), st.st_mtime_ns - int(seconds * 1e9)))


def test_removed_test_case_with_an_older_mtime_is_not_reported(estimated, tmp_path):
    ds = _copy(estimated, tmp_path)
    tr = pd.read_csv(ds / "tracker.csv")
    gone = "single-in-01" if "single-in-01" in set(tr.case) else sorted(set(tr.case) - {c for c in tr.case if c.startswith("cal")})[0]
    tr[tr.case != gone].to_csv(ds / "tracker.csv", index=False)
    _age(ds / "tracker.csv")  # older than the outputs: an mtime rule would keep the old ingest
    r = runner.invoke(app, ["estimate", str(ds), "--quiet"])
    est = pd.read_parquet(ds / "crest-out" / "estimates.parquet")
    assert gone not in set(est.case)
    fails = pd.read_parquet(ds / "crest-out" / "failures.parquet")
    assert gone in set(fails.case), r.output  # accounted for: it is in cases.csv but has no markers


def test_calibration_remade_when_a_calibration_case_is_removed(estimated, tmp_path):
    ds = _copy(estimated, tmp_path)
    out = ds / "crest-out"
    before = parquet_inputs_digest(out / "calibration.parquet")
    rho0 = pd.read_parquet(out / "calibration.parquet").set_index("parameter").loc["linear_density", "value"]
    cases = pd.read_csv(ds / "cases.csv")
    cal = cases[cases.role == "calibration"].case.tolist()
    assert len(cal) >= 3
    cases[cases.case != cal[0]].to_csv(ds / "cases.csv", index=False)
    _age(ds / "cases.csv")
    r = runner.invoke(app, ["estimate", str(ds)])
    assert "calibrating" in r.output
    after = parquet_inputs_digest(out / "calibration.parquet")
    assert after != before
    rho1 = pd.read_parquet(out / "calibration.parquet").set_index("parameter").loc["linear_density", "value"]
    assert rho1 != rho0  # one pose fewer: a (slightly) different fit
    # and it is then current: a second estimate does not calibrate again
    r2 = runner.invoke(app, ["estimate", str(ds)])
    assert "calibrating" not in r2.output


def test_editing_a_test_case_keeps_the_calibration(estimated, tmp_path):
    ds = _copy(estimated, tmp_path)
    out = ds / "crest-out"
    before = parquet_inputs_digest(out / "calibration.parquet")
    ten = pd.read_csv(ds / "tensions.csv")
    test_case = pd.read_csv(ds / "cases.csv").query("role == 'test'").case.iloc[0]
    ten.loc[ten.case == test_case, "tension_N"] += 0.01
    ten.to_csv(ds / "tensions.csv", index=False)
    r = runner.invoke(app, ["estimate", str(ds)])
    assert "calibrating" not in r.output
    assert parquet_inputs_digest(out / "calibration.parquet") == before
    assert parquet_inputs_digest(out / "shapes.parquet") != parquet_inputs_digest(estimated / "crest-out" / "shapes.parquet")
