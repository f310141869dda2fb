"""After `crest run`, what made each output is recorded: the manifest keeps per-case records and
the full settings, and every Parquet file carries the contract-2 key-value metadata."""

import json

import pandas as pd
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from crest import __version__
from crest.cli import app
from _support.sample import copy_sample

KEYS = (b"crest_version", b"contract", b"units", b"frame", b"inputs_digest")


@pytest.fixture(scope="module")
def tendon_run(tmp_path_factory):
    ds = copy_sample("tendon-1dof", tmp_path_factory.mktemp("prov") / "tendon-1dof")
    r = CliRunner().invoke(app, ["run", str(ds), "--quiet"])
    assert r.exit_code == 0, r.output
    return ds


def _metadata(path):
    md = pq.read_schema(path).metadata
    assert all(k in md for k in KEYS), (path.name, sorted(md))
    return {k.decode(): v.decode() for k, v in md.items() if k != b"pandas"}


def test_manifest_keeps_per_case_records_and_settings_after_run(tendon_run):
    out = tendon_run / "crest-out"
    m = json.loads((out / "manifest.json").read_text())
    est = m["stages"]["estimate"]
    # the settings that made the estimates, not the (empty) options given to crest run
    assert est["settings"]["solver"] == "ekf" and est["settings"]["linear_density"] > 0
    cases = pd.read_csv(tendon_run / "cases.csv")
    tests = set(cases.loc[cases.role == "test", "case"])
    assert tests <= set(est["cases"]) and all(est["cases"][c]["status"] == "ok" for c in tests)
    assert est["run_memo"]["memo_key"]  # crest run's whole-stage memo sits beside them
    # the density the estimate used is the calibrated one (the dataset does not carry it)
    cal = pd.read_parquet(out / "calibration.parquet").set_index("parameter")
    assert est["settings"]["linear_density"] == pytest.approx(cal.loc["linear_density", "value"], rel=1e-12)
    # a second run does no work and loses none of it
    r = CliRunner().invoke(app, ["run", str(tendon_run), "--quiet"])
    assert r.exit_code == 0, r.output
    m2 = json.loads((out / "manifest.json").read_text())
    assert m2["stages"]["estimate"]["settings"] == est["settings"]
    assert m2["stages"]["estimate"]["cases"].keys() == est["cases"].keys()


def test_every_parquet_file_carries_contract_2_metadata(tendon_run):
    out = tendon_run / "crest-out"
    files = sorted(out.glob("*.parquet"))
    assert {p.name for p in files} >= {"shapes.parquet", "tensions.parquet", "calibration.parquet", "estimates.parquet", "fits.parquet"}
    digests = {}
    for p in files:
        md = _metadata(p)
        assert md["crest_version"] == __version__ and md["contract"] == "2"
        assert md["frame"].startswith("base:")
        assert len(md["inputs_digest"]) == 64
        digests[p.name] = md["inputs_digest"]
    units = json.loads(_metadata(out / "estimates.parquet")["units"])
    assert units["s_mm"] == "mm" and units["magnitude_N"] == "N" and units["s_std_mm"] == "mm"
    assert "case" not in units and "converged" not in units
    assert digests["shapes.parquet"] == digests["tensions.parquet"]  # both made by ingest from the same files
    assert digests["estimates.parquet"] == digests["fits.parquet"]


def test_inputs_digest_follows_the_inputs(tendon_run, tmp_path):
    """The same dataset in another folder gives the same ingest digest; an edited tracker.csv another."""
    from crest.pipeline.ingest import ingest

    ds = copy_sample(tendon_run, tmp_path / "moved")
    ingest(ds, log=lambda m: None)
    same = _metadata(ds / "crest-out" / "shapes.parquet")["inputs_digest"]
    assert same == _metadata(tendon_run / "crest-out" / "shapes.parquet")["inputs_digest"]
    tr = ds / "tracker.csv"
    tr.write_text(tr.read_text().replace(",1,", ",1,", 1) + "\n")
    ingest(ds, log=lambda m: None)
    assert _metadata(ds / "crest-out" / "shapes.parquet")["inputs_digest"] != same


def test_column_units_from_the_contract_suffixes():
    from crest.schemas._provenance import column_units

    assert column_units(["case", "load", "s_mm", "mx_Nmm", "fx_N_per_mm", "stiffness_N_per_m", "converged"]) == {
        "s_mm": "mm", "mx_Nmm": "N mm", "fx_N_per_mm": "N/mm", "stiffness_N_per_m": "N/m"}
