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
from crest.benches.tendon import write_bench_inputs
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


# --- contract 2: a marker on the base, tracker-frame data, base markers, Motive ----------

BASE_MARKERS = "base_markers_mm = { b1 = [30.0, 0.0, -5.0], b2 = [-15.0, 26.0, -5.0], b3 = [-15.0, -26.0, -5.0], b4 = [0.0, 40.0, -12.0] }"


def _sim(root, tracker="", *, base0=True, drops=None, noise=0.0, **kw):
    """The three small cases simulated with a config edited to contract 2 (``tracker``: [tracker] lines)."""
    from crest.pipeline.simulate_tendon import simulate_tendon
    from crest.schemas import load_config

    loads = write_bench_inputs(root / "in", "1dof", only=CASES, calibration=False)
    toml = loads.with_name("crest.toml")
    t = toml.read_text().replace("contract = 1", "contract = 2")
    if base0:
        t = t.replace("disks_mm = [", "disks_mm = [0, ")
    toml.write_text(t + (f"\n[tracker]\n{tracker}\n" if tracker else ""))
    if drops:
        c = pd.read_csv(loads.with_name("cases.csv"))
        c["drop_markers"] = c.case.map(drops).fillna("")
        c.to_csv(loads.with_name("cases.csv"), index=False)
    f = simulate_tendon(load_config(toml), loads, toml, root / "ds", seed=3, tracker_noise_mm=noise, **kw, **quiet)
    assert f == []
    return root / "ds"


def _ingested(ds):
    assert ingest(ds, **quiet) == []
    return read_ingested(ds / "crest-out")[0]


def test_kabsch_recovers_a_known_rotation():
    from crest.estimation._registration import kabsch, registration_sigma, rotation_angle
    from crest.pipeline.simulate_tendon import rotation_from_vector_deg

    rng = np.random.default_rng(0)
    Q = rng.normal(0.0, 0.05, (5, 3))
    R = rotation_from_vector_deg([20.0, -35.0, 80.0])
    t = np.array([0.9, 1.2, -0.4])
    P = (Q - t) @ R  # tracker frame: Q = R P + t
    fit = kabsch(P, Q)
    np.testing.assert_allclose(fit.R, R, atol=1e-12)
    np.testing.assert_allclose(fit.t, t, atol=1e-12)
    assert np.linalg.det(fit.R) == pytest.approx(1.0) and fit.rms < 1e-12
    assert rotation_angle(fit.R) == pytest.approx(np.radians(np.linalg.norm([20.0, -35.0, 80.0])), abs=1e-9)
    # a mirrored set is fitted by a proper rotation (det +1), with a residual, not by a reflection
    fit_m = kabsch(P * [1, 1, -1], Q)
    assert np.linalg.det(fit_m.R) == pytest.approx(1.0) and fit_m.rms > 1e-3
    # collinear points do not determine the rotation
    with pytest.raises(ValueError, match="line"):
        kabsch(np.outer(np.arange(4.0), [1, 2, 3]), np.outer(np.arange(4.0), [3, 2, 1]))
    rot, tr = registration_sigma(Q, 1e-4)
    assert np.all(rot > 0) and np.all(tr > 0)


def test_tracker_frame_with_base_markers_equals_base_frame(tmp_path):
    base = _ingested(_sim(tmp_path / "a"))
    moved = _sim(tmp_path / "b", BASE_MARKERS)
    tr = pd.read_csv(moved / "tracker.csv")
    assert {"b1", "b2", "b3", "b4"} <= set(tr.marker.astype(str))
    assert np.abs(tr[["x_mm", "y_mm", "z_mm"]].to_numpy()).max() > 500  # far from the base frame
    reg = _ingested(moved)
    for case in CASES:
        assert base[case].shape == (10, 3) and np.all(np.abs(base[case][0]) < 1e-12)  # the marker on the base
        np.testing.assert_allclose(reg[case] * 1e3, base[case] * 1e3, rtol=0, atol=1e-9)
    r = pd.read_parquet(moved / "crest-out" / "registration.parquet")
    assert list(r.columns) == [
        "case", "n_markers", "rms_mm", "max_mm", "worst_marker", "rotation_deg", "translation_mm",
        "registration", "n_pooled", "deviation_deg", "deviation_mm", "statistic", "bound", "noise_mm",
    ]
    assert r.rms_mm.max() < 1e-9 and (r.n_markers == 4).all() and np.allclose(r.translation_mm, np.linalg.norm([850, 1100, -420]), rtol=0.05)
    # one base pose for the whole dataset: every case pooled, no deviation beyond roundoff
    assert (r.registration == "pooled").all() and (r.n_pooled == 3).all() and r.deviation_mm.max() < 1e-9


def test_units_m(tmp_path):
    base = _ingested(_sim(tmp_path / "a", noise=0.2))
    ds = _sim(tmp_path / "b", 'units = "m"', noise=0.2)
    assert pd.read_csv(ds / "tracker.csv").z_mm.abs().max() < 1.0
    m = _ingested(ds)
    for case in CASES:
        np.testing.assert_allclose(m[case], base[case], rtol=0, atol=1e-12)


def test_motive_round_trip_equals_crest_format(tmp_path):
    crest_fmt = _ingested(_sim(tmp_path / "a", BASE_MARKERS, noise=0.2))
    ds = _sim(tmp_path / "b", BASE_MARKERS + '\nformat = "motive"', noise=0.2)
    assert not (ds / "tracker.csv").exists() and sorted(p.stem for p in (ds / "tracker").iterdir()) == sorted(CASES)
    text = (ds / "tracker" / "single-in-04.csv").read_text().splitlines()
    assert text[0].startswith("Format Version,1.23,") and "Length Units,Meters" in text[0] and text[1] == ""
    assert text[6].startswith("Frame,Time (Seconds),X,Y,Z")
    motive = _ingested(ds)
    for case in CASES:
        np.testing.assert_allclose(motive[case] * 1e3, crest_fmt[case] * 1e3, rtol=0, atol=1e-9)
    mk = pd.read_parquet(ds / "crest-out" / "markers.parquet")
    assert mk.seen.all() and (mk.n_frames >= 1).all() and (mk.spread_mm < 1.0).all()


def test_motive_millimetres_and_a_moving_marker_warns(tmp_path):
    ds = _sim(tmp_path / "b", 'format = "motive"', motive_units="Millimeters")
    p = ds / "tracker" / "double-in-01.csv"
    rows = p.read_text().splitlines()
    assert "Length Units,Millimeters" in rows[0]
    names = rows[3].split(",")
    j = names.index("Subject:disk5")  # its X column
    for i in range(7, len(rows), 2):  # every other frame 3 mm off
        cells = rows[i].split(",")
        if cells[j]:
            cells[j] = repr(float(cells[j]) + 3.0)
        rows[i] = ",".join(cells)
    p.write_text("\n".join(rows) + "\n")
    logs = []
    assert ingest(ds, log=logs.append) == []
    assert any("double-in-01: warning:" in m and "'disk5' moves during the take" in m for m in logs), logs


def test_missing_markers_are_fitted_with_what_is_left(tmp_path):
    ds = _sim(tmp_path / "b", BASE_MARKERS, drops={"single-in-04": "4 b2", "single-out-09": "1 2 3 4 5 6 7 8"}, noise=0.2)
    r = runner.invoke(app, ["run", str(ds)])
    assert r.exit_code == 1 and "Traceback" not in r.output
    assert "single-in-04: warning:" in r.output and "disk marker(s) 4 missing" in r.output and "base marker(s) b2 missing" in r.output
    f = pd.read_parquet(ds / "crest-out" / "failures.parquet").set_index("case")
    assert list(f.index) == ["single-out-09"] and "only 2 of the 10 disk markers seen" in f.loc["single-out-09", "reason"]
    assert "need at least 4" in f.loc["single-out-09", "reason"]
    sh = pd.read_parquet(ds / "crest-out" / "shapes.parquet")
    assert sorted(sh[sh.case == "single-in-04"].point) == [0, 1, 2, 4, 5, 6, 7, 8, 9]
    mk = pd.read_parquet(ds / "crest-out" / "markers.parquet").set_index(["case", "marker"])
    assert not mk.loc[("single-in-04", "4"), "seen"] and not mk.loc[("single-in-04", "b2"), "seen"]
    est = pd.read_parquet(ds / "crest-out" / "estimates.parquet")
    e = est[(est.case == "single-in-04") & (est.load == 1)].iloc[0]
    truth = pd.read_csv(ds / "truth.csv").set_index(["case", "load"]).loc[("single-in-04", 1)]
    assert e.converged and abs(e.magnitude_N - truth.magnitude_N) < 3 * e.magnitude_std_N + 0.05
    assert abs(e.s_mm - truth.s_mm) < 3 * e.s_std_mm + 5


def test_registration_residual_above_the_bound_names_the_marker(tmp_path):
    ds = _sim(tmp_path / "b", BASE_MARKERS)
    tr = pd.read_csv(ds / "tracker.csv", dtype=str, keep_default_na=False)
    i = tr.index[(tr.case == "double-in-01") & (tr.marker == "b3")][0]
    tr.loc[i, "x_mm"] = repr(float(tr.loc[i, "x_mm"]) + 4.0)
    tr.to_csv(ds / "tracker.csv", index=False)
    logs = []
    f = dict(ingest(ds, log=logs.append))
    assert list(f) == ["double-in-01"] and "registration residual above" in f["double-in-01"] and "b3 (" in f["double-in-01"]
    r = pd.read_parquet(ds / "crest-out" / "registration.parquet").set_index("case")
    assert r.loc["double-in-01", "worst_marker"] == "b3" and r.loc["double-in-01", "max_mm"] > 1.0


def test_contract_2_keys_need_contract_2(tmp_path):
    from crest.schemas import CrestInputError, load_config

    ds = _sim(tmp_path / "b", BASE_MARKERS)
    _set_toml(ds, "contract = 2", "contract = 1")
    with pytest.raises(CrestInputError, match="contract-2 key"):
        load_config(ds / "crest.toml")


@pytest.mark.parametrize(
    "tracker, words",
    [
        ("base_markers_mm = { b1 = [30.0, 0.0, 0.0], b2 = [-15.0, 26.0, 0.0] }", "three or more markers"),
        ("base_markers_mm = { b1 = [0.0, 0.0, 0.0], b2 = [10.0, 0.0, 0.0], b3 = [20.0, 0.0, 0.0] }", "lie on one line"),
        ("base_markers_mm = { disk3 = [30.0, 0.0, 0.0], b2 = [-15.0, 26.0, 0.0], b3 = [-15.0, -26.0, 0.0] }", "not read as a disk marker"),
        ('format = "motive"\nunits = "m"', "Motive export states its length unit"),
        ('format = "c3d"', "must be \"crest\""),
        ('units = "cm"', "must be \"mm\" or \"m\""),
    ],
)
def test_tracker_config_errors_name_the_field(tmp_path, tracker, words):
    from crest.schemas import CrestInputError, parse_config
    from crest.benches.tendon import config_text
    from crest.schemas._config import tomllib

    text = config_text("1dof").replace("contract = 1", "contract = 2") + f"\n[tracker]\n{tracker}\n"
    with pytest.raises(CrestInputError, match="tracker") as e:
        parse_config(tomllib.loads(text))
    assert words in str(e.value)


def test_base_markers_set_the_registration_prior():
    from crest.schemas import parse_config
    from crest.benches.tendon import config_text
    from crest.schemas._config import tomllib

    text = config_text("1dof").replace("contract = 1", "contract = 2") + f"\n[tracker]\n{BASE_MARKERS}\n"
    tr = parse_config(tomllib.loads(text)).tracker
    assert 0.05e-3 <= tr.registration < 0.3e-3 and np.radians(0.1) < tr.registration_angle < np.radians(0.5)
    tr2 = parse_config(tomllib.loads(text + "registration_mm = 2.0\n")).tracker
    assert tr2.registration == pytest.approx(2e-3) and tr2.registration_angle == tr.registration_angle


def _move_base(ds, case, rv_deg, t_mm):
    """Move the robot's base (its disk and base markers) in ``case`` by the rigid motion
    ``(rotation vector [deg], translation [mm])`` of the base frame, as if it was knocked."""
    from crest.pipeline.simulate_tendon import TRACKER_POSE, rotation_from_vector_deg

    R, t = rotation_from_vector_deg(TRACKER_POSE[0]), np.array(TRACKER_POSE[1], dtype=float)
    Rm = rotation_from_vector_deg(rv_deg)
    tr = pd.read_csv(ds / "tracker.csv")
    i = tr.case == case
    p = tr.loc[i, ["x_mm", "y_mm", "z_mm"]].to_numpy(float)
    base = (p - t) @ R  # base frame
    tr.loc[i, ["x_mm", "y_mm", "z_mm"]] = (base @ Rm.T + np.asarray(t_mm)) @ R.T + t
    tr.to_csv(ds / "tracker.csv", index=False)


def test_a_case_whose_base_moved_keeps_its_own_registration(tmp_path):
    """One base pose for the dataset: the three cases share the registration through all their
    base markers.  The base of double-in-01 knocked by 1 deg and 3 mm: detected (F statistic
    far above its bound), warned with the deviation, registered on its own base markers --
    its shape then equals base_fixed = false's; the two others stay pooled."""
    ds = _sim(tmp_path / "b", BASE_MARKERS, noise=0.2)
    _move_base(ds, "double-in-01", [0.6, 0.0, 0.8], [0.0, 3.0, 0.0])  # 1 deg about (0.6, 0, 0.8)
    logs = []
    assert ingest(ds, log=logs.append) == []
    r = pd.read_parquet(ds / "crest-out" / "registration.parquet").set_index("case")
    assert r.loc["double-in-01", "registration"] == "own" and (r.drop("double-in-01").registration == "pooled").all()
    assert (r.n_pooled == 2).all() and r.loc["double-in-01", "statistic"] > 5 * r.loc["double-in-01", "bound"]
    # the deviation is the knock undone: 1 deg; at the base origin 3 mm (to a few Kabsch sigmas:
    # ~0.3 deg / 0.1 mm for these 4 markers, x sqrt(1.5) against a fit over 2 cases)
    assert r.loc["double-in-01", "deviation_deg"] == pytest.approx(1.0, abs=0.5)
    assert r.loc["double-in-01", "deviation_mm"] == pytest.approx(3.0, abs=0.5)
    warn = [m for m in logs if m.startswith("ingest: double-in-01: warning:") and "base moved" in m]
    assert len(warn) == 1 and " mm / " in warn[0] and " deg " in warn[0], logs
    knocked = read_ingested(ds / "crest-out")[0]
    _set_toml(ds, "[tracker]\n", "[tracker]\nbase_fixed = false\n")
    logs = []
    assert ingest(ds, log=logs.append) == [] and not any("base moved" in m for m in logs)
    own = read_ingested(ds / "crest-out")[0]
    assert (pd.read_parquet(ds / "crest-out" / "registration.parquet").registration == "own").all()
    np.testing.assert_allclose(knocked["double-in-01"], own["double-in-01"], rtol=0, atol=1e-12)
    # a pooled case's shape differs from its own registration's by that fit's error against the
    # pooled one (over two cases: half the difference of two fits' errors, 1/sqrt 2 of one's sigma):
    # within 4 sigma of one case's Kabsch error at the disk furthest from the base
    from crest.estimation import registration_sigma
    from crest.schemas import load_config

    cfg = load_config(ds / "crest.toml")
    rot, trn = registration_sigma([p for _, p in cfg.tracker.base_markers], 0.2e-3)
    reach = np.linalg.norm(own["single-in-04"], axis=1).max()
    bound = 4 * np.hypot(rot.max() * reach, trn.max())
    assert 0 < np.nanmax(np.linalg.norm(knocked["single-in-04"] - own["single-in-04"], axis=1)) < bound


def test_a_single_case_is_registered_on_its_own(tmp_path):
    """One case: nothing to pool; the same registration and shapes as base_fixed = false."""
    ds = _sim(tmp_path / "b", BASE_MARKERS, noise=0.2)
    c = pd.read_csv(ds / "cases.csv")
    c[c.case == "single-in-04"].to_csv(ds / "cases.csv", index=False)
    for name in ("tracker.csv", "tensions.csv"):
        t = pd.read_csv(ds / name)
        t[t.case == "single-in-04"].to_csv(ds / name, index=False)
    single = _ingested(ds)
    r = pd.read_parquet(ds / "crest-out" / "registration.parquet")
    assert r.registration.tolist() == ["own"] and r.n_pooled.tolist() == [0]
    _set_toml(ds, "[tracker]\n", "[tracker]\nbase_fixed = false\n")
    np.testing.assert_allclose(_ingested(ds)["single-in-04"], single["single-in-04"], rtol=0, atol=0)


def test_base_fixed_must_be_a_boolean():
    from crest.schemas import CrestInputError, parse_config
    from crest.benches.tendon import config_text
    from crest.schemas._config import tomllib

    text = config_text("1dof").replace("contract = 1", "contract = 2") + f"\n[tracker]\n{BASE_MARKERS}\nbase_fixed = \"yes\"\n"
    with pytest.raises(CrestInputError, match=r"\[tracker\] base_fixed.*must be true or false"):
        parse_config(tomllib.loads(text))


def test_two_cases_that_disagree_are_each_registered_on_their_own(tmp_path):
    """Two cases, one knocked by 1 deg / 3 mm: no common registration (neither is the odd one
    out), both keep their own fits and both are warned."""
    ds = _sim(tmp_path / "b", BASE_MARKERS, noise=0.2)
    keep = ["single-in-04", "double-in-01"]
    for name in ("cases.csv", "tracker.csv", "tensions.csv"):
        t = pd.read_csv(ds / name)
        t[t.case.isin(keep)].to_csv(ds / name, index=False)
    _move_base(ds, "double-in-01", [0.6, 0.0, 0.8], [0.0, 3.0, 0.0])
    logs = []
    assert ingest(ds, log=logs.append) == []
    r = pd.read_parquet(ds / "crest-out" / "registration.parquet")
    assert (r.registration == "own").all() and (r.n_pooled == 0).all() and (r.statistic > r.bound).all()
    for case in keep:
        assert any(m.startswith(f"ingest: {case}: warning:") and "do not agree on one common registration" in m for m in logs), logs
