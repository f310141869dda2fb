"""Tendon calibration that the data cannot support is one line and writes nothing -- never a
confident density (straight calibration poses gave 0.44 +- 0.17 kg/m at 48 mm marker RMS, exit 0)."""

import pandas as pd
from typer.testing import CliRunner

from crest.cli import app
from _support.sample import copy_sample


def test_calibration_poses_the_model_cannot_explain(tmp_path):
    ds = copy_sample("tendon-1dof", tmp_path / "ds")
    cases = pd.read_csv(ds / "cases.csv")
    cal = set(cases.case[cases.role == "calibration"])
    tr = pd.read_csv(ds / "tracker.csv")
    m = tr.case.isin(cal)  # every calibration pose straight along z, though its tension bends it
    tr.loc[m, "x_mm"], tr.loc[m, "y_mm"] = 0.0, 0.0
    tr.loc[m, "z_mm"] = tr.loc[m, "marker"] * 400.0 / 9
    tr.to_csv(ds / "tracker.csv", index=False)
    r = CliRunner().invoke(app, ["calibrate", str(ds)])
    assert r.exit_code == 1
    lines = [ln for ln in r.output.splitlines() if ln.startswith("crest: error")]
    assert len(lines) == 1 and "cannot explain the 7 calibration pose(s)" in lines[0] and "cases.csv" in lines[0]
    assert "Traceback" not in r.output
    assert not (ds / "crest-out" / "calibration.parquet").exists()


def test_good_calibration_still_passes(tmp_path):
    ds = copy_sample("tendon-1dof", tmp_path / "ds")
    r = CliRunner().invoke(app, ["calibrate", str(ds)])
    assert r.exit_code == 0, r.output
    rho = pd.read_parquet(ds / "crest-out" / "calibration.parquet").set_index("parameter").loc["linear_density", "value"]
    assert abs(rho - 0.144) < 0.03 * 0.144  # simulated with 0.144 kg/m (sample_data/tendon-1dof/crest.toml)
