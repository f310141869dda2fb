"""The real stages on the engine: serial, --jobs 2 and dask give byte-identical Parquet."""

from __future__ import annotations

import inspect
from pathlib import Path

import pytest
from typer.testing import CliRunner

from crest.cli import app
from _support.sample import copy_sample

ROOT = Path(__file__).resolve().parents[2]


def _on_engine(module: str, function: str) -> bool:
    import importlib

    fn = getattr(importlib.import_module(module), function)
    return "jobs" in inspect.signature(fn).parameters


@pytest.fixture(scope="module")
def rod(tmp_path_factory):
    ds = tmp_path_factory.mktemp("real") / "rod-200"
    copy_sample(ROOT / "sample_data" / "rod-200", ds)
    return ds


@pytest.mark.parametrize("stage,module,table", [("segment", "crest.pipeline.segment", "shapes"), ("estimate", "crest.pipeline.estimate", "estimates")])
def test_serial_jobs_dask_identical(rod, tmp_path, stage, module, table):
    if not _on_engine(module, stage):
        pytest.skip(f"crest {stage} is not on the engine yet")
    outs = {}
    variants = {"serial": [], "jobs2": ["--jobs", "2"]}
    distributed = None
    try:
        import distributed
    except ImportError:
        pass
    cluster = distributed.LocalCluster(processes=False, n_workers=1, threads_per_worker=2, dashboard_address=None) if distributed else None
    try:
        if cluster is not None:
            variants["dask"] = ["--scheduler", cluster.scheduler_address]
        for name, extra in variants.items():
            out = tmp_path / name
            if stage == "estimate":  # the same shapes for every variant
                r = CliRunner().invoke(app, ["segment", str(rod), "--out", str(out), "-q", "--no-overlays"])
                assert r.exit_code == 0, r.output
            r = CliRunner().invoke(app, [stage, str(rod), "--out", str(out), "-q", *extra] + (["--no-overlays"] if stage == "segment" else []))
            assert r.exit_code == 0, r.output
            outs[name] = (out / f"{table}.parquet").read_bytes()
    finally:
        if cluster is not None:
            cluster.close()
    assert len(set(outs.values())) == 1, list(outs)


def test_tendon_estimate_serial_jobs_identical_and_resumable(tmp_path):
    import pandas as pd

    from _support.engine_data import TENDON_CASES, tendon_dataset

    if not _on_engine("crest.pipeline.estimate_tendon", "estimate_tendon"):
        pytest.skip("the tendon estimate is not on the engine yet")
    ds = tendon_dataset(tmp_path / "tendon")
    outs = {}
    for name, extra in {"serial": [], "jobs2": ["--jobs", "2"]}.items():
        out = tmp_path / name
        r = CliRunner().invoke(app, ["estimate", str(ds), "--out", str(out), "-q", *extra])
        assert r.exit_code == 0, r.output
        outs[name] = (out / "estimates.parquet").read_bytes()
    assert outs["serial"] == outs["jobs2"]
    assert set(pd.read_parquet(tmp_path / "serial" / "estimates.parquet")["case"]) == TENDON_CASES
    r = CliRunner().invoke(app, ["estimate", str(ds), "--out", str(tmp_path / "serial")])
    assert r.exit_code == 0 and "up to date" in r.stderr  # a rerun does no work
