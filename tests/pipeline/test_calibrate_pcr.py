"""``crest calibrate`` and ``crest stiffness`` for kind pcr, end to end on a small simulated dataset."""

from __future__ import annotations

import hashlib
import shutil

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from crest.cli import app
from crest.control import simulate_calibration
from crest.mechanics import PCR
from crest.pipeline.calibrate_pcr import calibration_frame
from crest.schemas import CrestInputError, parse_config

TRUE_E_GPA = 207.0
CONFIG = """contract = 1

[dataset]
kind = "pcr"
name = "pcr-sim"

[robot]
youngs_modulus_gpa = 186.3   # nominal guess, 10 % below the simulated truth
"""


def _cli(*args):
    return CliRunner().invoke(app, list(map(str, args)))


def _digest(folder):
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """12 transverse loads (0.05-0.6 kg, 195 deg) at the nominal pose, tracker readings averaged x25."""
    ds = tmp_path_factory.mktemp("pcr") / "pcr-sim"
    ds.mkdir()
    (ds / "crest.toml").write_text(CONFIG)
    q, F, d = simulate_calibration(PCR(E=TRUE_E_GPA * 1e9), readings=25, rng=np.random.default_rng(11))
    calibration_frame(q, F, d).to_csv(ds / "calibration.csv", index=False)
    return ds


@pytest.fixture(scope="module")
def calibrated(dataset, tmp_path_factory):
    ds = tmp_path_factory.mktemp("cal") / "ds"
    shutil.copytree(dataset, ds)
    before = _digest(ds)
    r = _cli("calibrate", ds)
    assert r.exit_code == 0, r.output
    return ds, before


def test_calibrate_recovers_E(calibrated):
    ds, before = calibrated
    t = pd.read_parquet(ds / "crest-out" / "calibration.parquet")
    assert list(t.columns) == ["parameter", "value", "std", "unit"]
    row = t[t["parameter"] == "youngs_modulus"].iloc[0]
    assert row["unit"] == "GPa"
    # tracker 0.2 mm / sqrt(25) per reading, deflections up to 1.4 mm: sigma ~2 % of E
    assert abs(row["value"] - TRUE_E_GPA) < 3 * row["std"]
    assert row["std"] < 0.05 * TRUE_E_GPA
    # nothing in the dataset changed outside crest-out
    after = {k: v for k, v in _digest(ds).items() if not k.startswith("crest-out/")}
    assert after == before


def test_stiffness_with_calibrated_model(calibrated):
    """The controller using the calibrated E holds K_d within 2 % on every series."""
    ds, _ = calibrated
    r = _cli("stiffness", ds, "--kd", "500", "--quick", "--no-noise", "--settle", "5", "--use-calibration", "--true-e-gpa", TRUE_E_GPA)
    assert r.exit_code == 0, r.output
    out = ds / "crest-out"
    fit = pd.read_parquet(out / "stiffness_fit.parquet")
    assert len(fit) == 5 and set(fit["series"]) == {"axial-nominal", "axial-translated", "transverse-nominal", "transverse-translated", "transverse-bent"}
    assert (fit["error_percent"].abs() < 2.0).all()
    pts = pd.read_parquet(out / "stiffness.parquet")
    assert {"case", "kd", "series", "mass_kg", "force_N", "displacement_mm", "dx_mm", "dy_mm", "dz_mm"} <= set(pts.columns)
    assert len(pts) == 15
    assert (out / "stiffness.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_stiffness_defaults_need_out(tmp_path):
    r = _cli("stiffness")
    assert r.exit_code == 2
    r = _cli("stiffness", "--out", tmp_path / "o", "--kd", "abc")
    assert r.exit_code == 2 and "--kd" in r.output


def test_stiffness_rejects_other_kinds(tmp_path):
    ds = tmp_path / "rod"
    ds.mkdir()
    (ds / "crest.toml").write_text('contract = 1\n[dataset]\nkind = "rod-image"\n[rod]\nlength_mm = 200\ndiameter_mm = 1.4\nyoungs_modulus_gpa = 207\nshear_modulus_gpa = 79\n[camera]\nmm_per_px = 0.1\nbase_px = [0, 0]\n')
    r = _cli("stiffness", ds)
    assert r.exit_code == 1 and "kind" in r.output and "Traceback" not in r.output


@pytest.mark.parametrize(
    "mutate, words",
    [
        (lambda df: df.drop(columns=["dz_mm"]), ["calibration.csv", "dz_mm", "missing column"]),
        (lambda df: df.assign(fx_N=df["fx_N"].astype(object).where(df.index != 2, "heavy")), ["calibration.csv", "row 4", "fx_N"]),
        (lambda df: df.assign(case=df["case"].where(df.index != 3, df["case"].iloc[0])), ["duplicate case", "row 5"]),
    ],
)
def test_bad_calibration_csv(dataset, tmp_path, mutate, words):
    ds = tmp_path / "ds"
    shutil.copytree(dataset, ds)
    mutate(pd.read_csv(ds / "calibration.csv")).to_csv(ds / "calibration.csv", index=False)
    r = _cli("calibrate", ds)
    assert r.exit_code == 1
    line = r.output.strip().splitlines()[-1]
    assert "Traceback" not in r.output
    for w in words:
        assert w in line
    assert not (ds / "crest-out" / "calibration.parquet").exists()


def test_unholdable_case_is_recorded_and_others_fitted(dataset, tmp_path):
    ds = tmp_path / "ds"
    shutil.copytree(dataset, ds)
    df = pd.read_csv(ds / "calibration.csv")
    df.loc[0, "fz_N"] = -400.0  # 400 N of compression buckles the rods
    df.to_csv(ds / "calibration.csv", index=False)
    r = _cli("calibrate", ds)
    assert r.exit_code == 1
    fail = pd.read_parquet(ds / "crest-out" / "failures.parquet")
    assert list(fail["case"]) == ["cal001"] and (fail["stage"] == "calibrate").all()
    assert "residual" in fail["reason"].iloc[0]
    t = pd.read_parquet(ds / "crest-out" / "calibration.parquet")
    assert abs(t.loc[t["parameter"] == "youngs_modulus", "value"].iloc[0] - TRUE_E_GPA) < 0.05 * TRUE_E_GPA


def test_pcr_config_defaults_and_errors():
    cfg = parse_config({"contract": 1, "dataset": {"kind": "pcr"}})
    assert cfg.robot.robot() == PCR()  # every default is the dissertation's robot
    assert cfg.sensors.load_cell == 0.5 and cfg.sensors.tracker == pytest.approx(0.2e-3)
    with pytest.raises(CrestInputError, match=r"\[robot\] rod_lenght_mm"):
        parse_config({"contract": 1, "dataset": {"kind": "pcr"}, "robot": {"rod_lenght_mm": 300}})
    with pytest.raises(CrestInputError, match="not smaller"):
        parse_config({"contract": 1, "dataset": {"kind": "pcr"}, "robot": {"rod_length_mm": 1.0}})
    with pytest.raises(CrestInputError, match="youngs_modulus_bounds_gpa"):
        parse_config({"contract": 1, "dataset": {"kind": "pcr"}, "calibrate": {"youngs_modulus_bounds_gpa": [300, 100]}})
