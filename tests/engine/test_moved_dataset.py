"""A finished dataset folder copied elsewhere, with its crest-out, is up to date there: no
cache key records where the dataset is, so the rerun computes nothing (stage by stage, not
only through ``crest run``'s whole-stage memo), whether the dataset is named by an absolute
or a relative path."""

from __future__ import annotations

import shutil

from typer.testing import CliRunner

from _support.sample import copy_sample
from crest.cli import app
from crest.engine import QUIET, read_manifest
from crest.pipeline.estimate import estimate
from crest.pipeline.run import run
from crest.pipeline.segment import segment


def _outputs(out) -> dict:
    return {p.name: p.read_bytes() for p in sorted(out.glob("*.parquet"))}


def test_copied_dataset_reruns_nothing(tmp_path, monkeypatch):
    ds = copy_sample("rod-200", tmp_path / "first" / "rod-200")
    r = CliRunner().invoke(app, ["run", str(ds), "-q"])
    assert r.exit_code == 0, r.output
    moved = tmp_path / "second" / "elsewhere"
    shutil.copytree(ds, moved)
    before = _outputs(moved / "crest-out")
    assert {"shapes.parquet", "estimates.parquet"} <= set(before)

    seg = segment(moved, verbosity=QUIET)
    assert seg.computed == [] and len(seg.reused) == 3
    assert read_manifest(moved / "crest-out")["stages"]["segment"]["last_run"]["computed"] == 0
    est = estimate(moved, verbosity=QUIET)
    assert est.computed == [] and len(est.reused) == 3
    monkeypatch.chdir(moved.parent)  # the same folder named relative to the working directory
    assert segment(moved.name, verbosity=QUIET).computed == []
    runs = run(moved.name, echo=lambda m: None)
    assert runs and [st.computed for st in runs] == [0] * len(runs)
    assert _outputs(moved / "crest-out") == before
