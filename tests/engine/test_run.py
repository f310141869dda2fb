"""``crest run`` end to end on the bundled rod-200 images: stage chaining, a read-only
dataset never modified, a second run that does no work, hostile free text escaped in HTML,
and the Python API."""

from __future__ import annotations

import os
import shutil
import stat
import time
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from crest.cli import app
from crest.schemas import load_config
from crest.engine import read_manifest
from crest.pipeline.run import STAGES, run, stages_for
from _support.sample import copy_sample

ROOT = Path(__file__).resolve().parents[2]
HOSTILE = "<script>alert(1)</script>"


def _snapshot(d: Path) -> dict:
    out = {}
    for p in sorted(d.rglob("*")):
        st = p.stat()
        out[p.relative_to(d).as_posix()] = (p.is_dir(), st.st_mode, st.st_mtime_ns, p.read_bytes() if p.is_file() else None)
    return out


def _read_only(d: Path):
    for p in [d, *d.rglob("*")]:
        p.chmod(p.stat().st_mode & ~(stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))


def _writable(d: Path):
    for p in [d, *d.rglob("*")]:
        p.chmod(p.stat().st_mode | stat.S_IWUSR)


@pytest.fixture(scope="module")
def ran(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("run")
    ds = tmp / "rod-200"
    copy_sample(ROOT / "sample_data" / "rod-200", ds)
    cases = pd.read_csv(ds / "cases.csv")
    cases["note"] = [HOSTILE, "a\x07b", "../../x"]
    cases.to_csv(ds / "cases.csv", index=False)
    _read_only(ds)
    before = _snapshot(ds)
    out = tmp / "DIR"
    r = CliRunner().invoke(app, ["run", str(ds), "--out", str(out)])
    yield ds, out, before, r
    _writable(ds)


def test_run_chains_the_rod_stages(ran):
    ds, out, _, r = ran
    assert r.exit_code == 0, r.output
    # a frontal contract-1 camera needs no calibration: segment, then estimate
    names = [st.name for st in stages_for("rod-image", ds, load_config(ds / "crest.toml"))]
    assert names[:2] == ["segment", "estimate"]
    assert "calibrate" in [st.name for st in stages_for("rod-image")]  # a real camera is calibrated first
    for f in ("shapes.parquet", "estimates.parquet", "manifest.json"):
        assert (out / f).exists()
    est = pd.read_parquet(out / "estimates.parquet")
    assert set(est["case"]) == {"single-01", "single-05", "double-02"}
    # single-01 is Table 3.2 test 1: 4.17 N at 67 mm; the dirac fit of the rendered image is
    # within 0.1 N / 2 mm (several sigma of its reported uncertainty on these images)
    row = est[(est["case"] == "single-01") & (est["load"] == 1)].iloc[0]
    assert row["magnitude_N"] == pytest.approx(4.17, abs=0.1) and row["s_mm"] == pytest.approx(67.0, abs=2.0)
    m = read_manifest(out)["stages"]
    assert {"segment", "estimate"} <= set(m)


def test_read_only_dataset_never_modified(ran):
    ds, out, before, _ = ran
    assert _snapshot(ds) == before
    if os.geteuid() != 0:  # root ignores permissions: the default DIR inside a read-only dataset
        r = CliRunner().invoke(app, ["run", str(ds)])
        assert r.exit_code == 1 and "Traceback" not in r.output
        assert "crest-out" in r.stderr and len([line for line in r.stderr.splitlines() if line.startswith("crest: error")]) == 1
        assert _snapshot(ds) == before


def test_second_run_does_no_work(ran):
    ds, out, before, _ = ran
    t = time.perf_counter()
    runs = run(ds, out, echo=lambda m: None)
    dt = time.perf_counter() - t
    assert dt < 1.0, dt
    assert [r.computed for r in runs] == [0] * len(runs)
    for r in runs:
        assert read_manifest(out)["stages"][r.name]["last_run"]["computed"] == 0
    r = CliRunner().invoke(app, ["run", str(ds), "--out", str(out)])
    assert r.exit_code == 0 and "up to date" in r.stderr
    assert _snapshot(ds) == before


def test_changed_option_reruns_only_downstream(ran, tmp_path):
    ds, out, _, _ = ran
    out2 = tmp_path / "DIR"
    shutil.copytree(out, out2)
    runs = run(ds, out2, echo=lambda m: None, n_loads=2)
    by = {r.name: r for r in runs}
    assert by["segment"].computed == 0 and by["estimate"].computed != 0
    est = pd.read_parquet(out2 / "estimates.parquet")
    assert est.groupby("case")["load"].max().min() == 2


def test_hostile_free_text_is_escaped_in_html(ran):
    ds, out, _, _ = ran
    if not any(st.name == "report" for st in stages_for("rod-image")):
        pytest.skip("crest report is not installed")
    html = (out / "report" / "index.html").read_text(encoding="utf-8")
    assert HOSTILE not in html and "\x07" not in html
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in html and "a\\x07b" in html  # the control character shown, not passed
    # nothing named after free text anywhere
    assert not [p for p in out.rglob("*") if "script" in p.name or ".." in p.name]


def test_api_returns_dataframes(ran, tmp_path):
    import crest.api as api

    ds, out, _, _ = ran
    est = api.estimate(ds, out)
    assert isinstance(est, pd.DataFrame) and set(est["case"]) == {"single-01", "single-05", "double-02"}
    assert api.failures(ds, out).empty
    tables = api.run(ds, out)
    assert {"shapes", "estimates"} <= set(tables) and tables["estimates"].equals(est)
    # the report's footer says how it was made from Python (not the interpreter's argv)
    page = api.report(ds, out).read_text(encoding="utf-8")
    assert f"crest.api.report({str(ds)!r}, out={str(out)!r})" in page.replace("&#x27;", "'")


def test_registry_names_known_modules():
    for st in STAGES:
        assert st.module.startswith("crest.pipeline.") and st.kinds


def test_run_tendon_chain_and_no_work_rerun(tmp_path):
    from _support.engine_data import TENDON_CASES, tendon_dataset

    ds = tendon_dataset(tmp_path / "tendon")
    r = CliRunner().invoke(app, ["run", str(ds), "-q"])
    assert r.exit_code == 0, r.output
    out = ds / "crest-out"
    assert set(pd.read_parquet(out / "shapes.parquet")["case"]) == TENDON_CASES
    assert set(pd.read_parquet(out / "estimates.parquet")["case"]) == TENDON_CASES
    t = time.perf_counter()
    runs = run(ds, echo=lambda m: None)
    assert time.perf_counter() - t < 1.0 and [r.computed for r in runs] == [0] * len(runs)
    assert [r.name for r in runs][:2] == ["ingest", "estimate"]  # no calibration cases: no calibrate
