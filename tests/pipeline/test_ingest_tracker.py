"""crest ingest on real-tracker data (contract 2): per-case isolation, a marker on the base,
tracker-frame data with base markers, missing markers, Motive exports."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from crest.cli._app import app
from crest.pipeline.ingest import ingest, read_ingested
from crest.pipeline.simulate import simulate
from crest.pipeline.tendon_bench import write_bench_inputs
from _support.sample import copy_sample

SAMPLE = Path(__file__).resolve().parents[2] / "sample_data" / "tendon-1dof"
CASES = ["single-in-04", "single-out-09", "double-in-01"]
runner = CliRunner()
quiet = dict(log=lambda m: None)


def _set_toml(ds, text_from, text_to):
    p = Path(ds) / "crest.toml"
    t = p.read_text()
    assert text_from in t
    p.write_text(t.replace(text_from, text_to))


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """Three 1-DoF bench cases (the config's density, no calibration), base frame, seed 3."""
    root = tmp_path_factory.mktemp("tracker-small")
    loads = write_bench_inputs(root / "in", "1dof", only=CASES, calibration=False)
    assert simulate(loads, loads.with_name("crest.toml"), root / "ds", seed=3, **quiet) == []
    return root


def _bad_cell(ds, case, col, value, k=2):
    tr = pd.read_csv(ds / "tracker.csv", dtype=str, keep_default_na=False)
    i = tr.index[tr.case == case][k]
    tr.loc[i, col] = value
    tr.to_csv(ds / "tracker.csv", index=False)
    return int(i) + 2  # spreadsheet row


@pytest.mark.parametrize(
    "col, value, words",
    [
        ("y_mm", "", "field 'y_mm': empty value"),
        ("x_mm", "nan", "field 'x_mm': not a finite number"),
        ("z_mm", "12,5mm", "field 'z_mm': not a number"),
        ("marker", "b7", "field 'marker': unknown marker 'b7'"),
        ("marker", "2", "field 'marker': marker '2' listed twice"),
    ],
)
def test_bad_tracker_row_fails_its_case_only(tmp_path, col, value, words):
    ds = copy_sample(SAMPLE, tmp_path / "ds")
    row = _bad_cell(ds, "single-in-04", col, value)
    r = runner.invoke(app, ["ingest", str(ds)])
    assert r.exit_code == 1
    assert "Traceback" not in r.output
    line = [ln for ln in r.output.splitlines() if "single-in-04" in ln]
    assert len(line) == 1 and f"tracker.csv: row {row}: {words}" in line[0], r.output
    f = pd.read_parquet(ds / "crest-out" / "failures.parquet")
    assert f.case.tolist() == ["single-in-04"] and f"row {row}" in f.reason.iloc[0]
    sh = pd.read_parquet(ds / "crest-out" / "shapes.parquet")
    assert set(sh.case) == set(pd.read_csv(ds / "cases.csv").case) - {"single-in-04"}


@pytest.mark.parametrize(
    "edit, words",
    [
        (("tension_N", ""), "field 'tension_N': empty value"),
        (("tension_N", "inf"), "field 'tension_N': not a finite number"),
        (("tension_N", "abc"), "field 'tension_N': not a number"),
        (("tendon", "t9"), "field 'tendon': unknown tendon 't9'"),
    ],
)
def test_bad_tensions_row_fails_its_case_only(tmp_path, edit, words):
    ds = copy_sample(SAMPLE, tmp_path / "ds")
    te = pd.read_csv(ds / "tensions.csv", dtype=str, keep_default_na=False)
    i = te.index[te.case == "double-in-01"][0]
    te.loc[i, edit[0]] = edit[1]
    te.to_csv(ds / "tensions.csv", index=False)
    r = runner.invoke(app, ["ingest", str(ds)])
    assert r.exit_code == 1 and "Traceback" not in r.output
    assert f"double-in-01: tensions.csv: row {i + 2}: {words}" in r.output
    te_out = pd.read_parquet(ds / "crest-out" / "tensions.parquet")
    assert "double-in-01" not in set(te_out.case) and len(set(te_out.case)) == len(pd.read_csv(ds / "cases.csv")) - 1


def test_duplicate_tension_and_row_without_case(tmp_path):
    ds = copy_sample(SAMPLE, tmp_path / "ds")
    te = pd.read_csv(ds / "tensions.csv", dtype=str, keep_default_na=False)
    te = pd.concat([te, te[te.case == "single-out-07"]], ignore_index=True)
    te.to_csv(ds / "tensions.csv", index=False)
    row = _bad_cell(ds, "single-in-04", "case", "")
    r = runner.invoke(app, ["ingest", str(ds)])
    assert r.exit_code == 1 and "Traceback" not in r.output
    f = pd.read_parquet(ds / "crest-out" / "failures.parquet").set_index("case")
    assert "listed twice" in f.loc["single-out-07", "reason"]
    assert f"tracker.csv: row {row}: field 'case': empty value" in f.loc["*", "reason"]
    # the row without a case is dropped; single-in-04 then misses one marker and is kept
    assert "single-in-04" not in f.index


def test_missing_column_fails_the_whole_input_in_one_line(tmp_path):
    ds = copy_sample(SAMPLE, tmp_path / "ds")
    tr = pd.read_csv(ds / "tracker.csv").drop(columns=["z_mm"])
    tr.to_csv(ds / "tracker.csv", index=False)
    r = runner.invoke(app, ["ingest", str(ds)])
    lines = r.output.strip().splitlines()
    assert r.exit_code == 1 and len(lines) == 1 and "tracker.csv" in lines[0] and "z_mm" in lines[0]


def test_one_bad_row_the_others_are_estimated(small, tmp_path):
    ds = tmp_path / "ds"
    copy_sample(small / "ds", ds)
    row = _bad_cell(ds, "single-out-09", "y_mm", "")
    r = runner.invoke(app, ["run", str(ds)])
    assert r.exit_code == 1, r.output
    assert "Traceback" not in r.output and f"tracker.csv: row {row}: field 'y_mm': empty value" in r.output
    est = pd.read_parquet(ds / "crest-out" / "estimates.parquet")
    assert set(est.case) == {"single-in-04", "double-in-01"} and est.converged.all()
    f = pd.read_parquet(ds / "crest-out" / "failures.parquet")
    assert f.case.tolist() == ["single-out-09"] and f.stage.tolist() == ["ingest"]
