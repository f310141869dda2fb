"""Shared good datasets for the hostile suite (built once per session)."""

from __future__ import annotations

import shutil

import pytest
from typer.testing import CliRunner

from _support.engine_data import tendon_dataset
from _support.sample import copy_sample
from crest.cli import app

LOADS = "case,load,s_mm,fx_N,fy_N\na,1,92,1.71,0\nb,1,67,4.0,0\n"


@pytest.fixture(scope="session")
def bases(tmp_path_factory):
    """rod (rod-200), rod-out (its DIR after segment), rod-est (after segment and estimate),
    tendon (a small tendon-tracker dataset), loads (a LOADS.csv and a crest.toml for simulate)."""
    tmp = tmp_path_factory.mktemp("hostile-bases")
    rod = copy_sample("rod-200", tmp / "rod")
    r = CliRunner().invoke(app, ["segment", str(rod), "--out", str(tmp / "rod-out"), "--no-overlays"])
    assert r.exit_code == 0, r.output
    shutil.copytree(tmp / "rod-out", tmp / "rod-est")
    r = CliRunner().invoke(app, ["estimate", str(rod), "--out", str(tmp / "rod-est")])
    assert r.exit_code == 0, r.output
    loads = tmp / "loads"
    loads.mkdir()
    (loads / "loads.csv").write_text(LOADS)
    shutil.copyfile(rod / "crest.toml", loads / "crest.toml")
    return {"rod": rod, "rod-out": tmp / "rod-out", "rod-est": tmp / "rod-est", "tendon": tendon_dataset(tmp / "tendon"), "loads": loads}


