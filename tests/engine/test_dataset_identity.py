"""One DIR per dataset: a DIR holding another dataset's outputs is refused with one line
(sharing one --out between two datasets mixed them: the rod report showed the tendon's
calibration), while a dataset copied to another folder keeps using its own outputs."""

import json
import shutil

from typer.testing import CliRunner

from crest.cli import app
from _support.sample import copy_sample

runner = CliRunner()


def _files(d):
    return {p.relative_to(d).as_posix(): p.read_bytes() for p in d.rglob("*") if p.is_file()}


def test_a_dir_of_another_dataset_is_refused(tmp_path):
    rod = copy_sample("rod-200", tmp_path / "rod")
    tendon = copy_sample("tendon-1dof", tmp_path / "tendon")
    out = tmp_path / "shared"
    r = runner.invoke(app, ["segment", str(rod), "--out", str(out), "--no-overlays"])
    assert r.exit_code == 0, r.output
    assert json.loads((out / "manifest.json").read_text())["dataset"]["kind"] == "rod-image"
    before = _files(out)
    for argv in (["ingest", str(tendon), "--out", str(out)], ["run", str(tendon), "--out", str(out)], ["estimate", str(tendon), "--out", str(out)]):
        r = runner.invoke(app, argv)
        assert r.exit_code == 1, (argv, r.output)
        lines = [ln for ln in r.output.splitlines() if ln.strip()]
        assert len(lines) == 1 and "another rod-image dataset" in lines[0] and str(out) in lines[0], (argv, r.output)
        assert "Traceback" not in r.output
    assert _files(out) == before  # nothing of the tendon robot's written into the rod's DIR


def test_a_copied_dataset_keeps_its_outputs(tmp_path):
    rod = copy_sample("rod-200", tmp_path / "rod")
    r = runner.invoke(app, ["segment", str(rod), "--no-overlays"])
    assert r.exit_code == 0, r.output
    moved = tmp_path / "elsewhere" / "renamed"
    shutil.copytree(rod, moved)
    r = runner.invoke(app, ["segment", str(moved), "--no-overlays"])
    assert r.exit_code == 0 and "up to date" in r.output, r.output
