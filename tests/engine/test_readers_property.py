"""Property tests of the input readers: any input either parses or raises CrestInputError
with a one-line message naming the file -- never another exception."""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from crest.schemas import CrestInputError, load_config, parse_config, read_csv

COLUMNS = {"case": "str", "load": "int", "s_mm": "float?", "fx_N": "float"}
HEADERS = ["case", "load", "s_mm", "fx_N", "fy_N", "extra", " case ", "", "load"]
CELLS = ["a", "b-1", "1", "0", "-3", "2.5", "1e3", "nan", "NaN", "inf", "-inf", "", " ", "x", '"q,uoted"', "1,2", "\u00e9", "1.0e-400", "9" * 400, "\x00", "1_000"]
SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
TMP = Path(tempfile.mkdtemp(prefix="crest-prop-"))


def check_error(e: CrestInputError, path: Path):
    msg = str(e)
    assert "\n" not in msg and "\r" not in msg, msg
    assert path.name in msg or (e.file and Path(e.file).name == path.name), msg


@st.composite
def csv_text(draw):
    header = draw(st.lists(st.sampled_from(HEADERS), min_size=0, max_size=6))
    rows = draw(st.lists(st.lists(st.sampled_from(CELLS), min_size=0, max_size=7), max_size=6))
    sep = draw(st.sampled_from([",", ";", "\t"]))
    end = draw(st.sampled_from(["\n", "\r\n", ""]))
    return sep.join(header) + "\n" + "\n".join(sep.join(r) for r in rows) + end


def _read(path):
    try:
        df = read_csv(path, COLUMNS, what="loads file")
    except CrestInputError as e:
        check_error(e, path)
        return None
    assert df["load"].dtype == np.int64
    assert all(math.isfinite(v) for v in df["fx_N"])
    assert all(math.isfinite(v) or math.isnan(v) for v in df["s_mm"])
    assert all(isinstance(v, str) and v for v in df["case"])
    return df


@SETTINGS
@given(csv_text())
def test_read_csv_structured(text):
    path = TMP / "loads.csv"
    path.write_text(text, encoding="utf-8")
    _read(path)


@SETTINGS
@given(st.binary(max_size=300))
def test_read_csv_any_bytes(data):
    path = TMP / "bytes.csv"
    path.write_bytes(b"case,load,s_mm,fx_N\n" + data)
    _read(path)


def test_read_csv_good_file_parses():
    path = TMP / "good.csv"
    path.write_text("case,load,s_mm,fx_N\na,1,92,1.5\nb,0,,0\n")
    df = _read(path)
    assert list(df["case"]) == ["a", "b"] and list(df["load"]) == [1, 0] and math.isnan(df["s_mm"][1])


# ---------------------------------------------------------------- crest.toml

KEYS = ["contract", "dataset", "kind", "name", "rod", "camera", "segment", "estimate", "robot", "tendons", "length_mm", "diameter_mm",
        "second_moment_mm4", "youngs_modulus_gpa", "shear_modulus_gpa", "mm_per_px", "base_px", "base_direction_deg", "hsv_low", "hsv_high",
        "method", "n_loads", "fourier_terms", "disks_mm", "offset_mm", "angle_deg", "end_mm", "gravity_m_per_s2", "linear_density_kg_per_m", "x"]
KINDS = ["rod-image", "tendon-tracker", "pcr", "ROD-IMAGE", ""]
leaf = st.one_of(
    st.integers(-10**20, 10**20), st.floats(allow_nan=True, allow_infinity=True), st.booleans(),
    st.sampled_from(KINDS + ["dirac", "fourier", "auto", "t1"]), st.text(max_size=8),
)
value = st.recursive(leaf, lambda kids: st.one_of(st.lists(kids, max_size=4), st.dictionaries(st.sampled_from(KEYS), kids, max_size=5)), max_leaves=25)


@st.composite
def config_dict(draw):
    d = draw(st.dictionaries(st.sampled_from(KEYS), value, max_size=6))
    if draw(st.booleans()):
        d["contract"] = draw(st.sampled_from([1, 1, 2, "1", 1.0]))
    if draw(st.booleans()):
        d["dataset"] = {"kind": draw(st.sampled_from(KINDS))}
    if draw(st.booleans()):
        d["rod"] = draw(st.dictionaries(st.sampled_from(KEYS), leaf, max_size=6))
    if draw(st.booleans()):
        d["robot"] = draw(st.dictionaries(st.sampled_from(KEYS), value, max_size=8))
    return d


@SETTINGS
@given(config_dict())
def test_parse_config_dicts(data):
    path = TMP / "crest.toml"
    try:
        parse_config(data, path)
    except CrestInputError as e:
        check_error(e, path)


@SETTINGS
@given(st.text(alphabet=st.sampled_from(list("[]=\"'.,#\n 0123456789abcdekmnorstuy_-+infa")), max_size=200))
def test_load_config_any_text(text):
    path = TMP / "crest.toml"
    path.write_text(text, encoding="utf-8")
    try:
        load_config(path)
    except CrestInputError as e:
        check_error(e, path)


@SETTINGS
@given(st.binary(max_size=200))
def test_load_config_any_bytes(data):
    path = TMP / "crest.toml"
    path.write_bytes(b'contract = 1\n[dataset]\nkind = "rod-image"\n' + data)
    try:
        load_config(path)
    except CrestInputError as e:
        check_error(e, path)


@SETTINGS
@given(st.text(max_size=140))
def test_check_case_id_accepts_only_safe_file_stems(case):
    from crest.schemas import check_case_id

    try:
        ok = check_case_id(case, "cases.csv", row=2)
    except CrestInputError as e:
        assert "\n" not in str(e) and "cases.csv" in str(e) and "row 2" in str(e)
        return
    assert ok == case and 1 <= len(case) <= 128
    assert "/" not in case and "\\" not in case and case not in (".", "..") and not case.startswith(".")
    assert all(ch.isascii() and (ch.isalnum() or ch in "_.-") for ch in case)
    assert (TMP / "ids" / case).resolve().parent == (TMP / "ids").resolve()  # names a file inside its folder
