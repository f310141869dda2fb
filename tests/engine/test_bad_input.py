"""The bad-input suite: distinct bad inputs across the dataset contract, through the CLI.

Each row: a good dataset (the bundled rod-200 images; a small hand-made tendon-tracker
dataset; a LOADS.csv for simulate), one thing broken, the command, and what must happen:
the exit code, one line on stderr naming the file / field / case, no traceback, and --
for a bad *case* -- the good cases' outputs still written.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from _support.engine_data import tendon_dataset
from crest.cli import app
from _support.sample import copy_sample
from _support.mutations import both, edit, remove, snapshot as _snapshot, truncate, unreadable, write

ROOT = Path(__file__).resolve().parents[2]
ROD_CASES = {"single-01", "single-05", "double-02"}

LOADS = "case,load,s_mm,fx_N,fy_N\na,1,92,1.71,0\nb,1,67,4.0,0\n"


@pytest.fixture(scope="module")
def bases(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bad-input-bases")
    rod = tmp / "rod"
    copy_sample(ROOT / "sample_data" / "rod-200", rod)
    r = CliRunner().invoke(app, ["segment", str(rod), "--out", str(tmp / "rod-out"), "--no-overlays"])
    assert r.exit_code == 0, r.output
    tendon = tendon_dataset(tmp / "tendon")
    loads = tmp / "loads"
    loads.mkdir()
    (loads / "loads.csv").write_text(LOADS)
    shutil.copyfile(rod / "crest.toml", loads / "crest.toml")
    return {"rod": rod, "rod-out": tmp / "rod-out", "tendon": tendon, "loads": loads}


# ------------------------------------------------------------------ mutations (shared: _support.mutations)


def shapes(fn):
    """Change DIR/shapes.parquet (the segment output estimate reads) with ``fn(df) -> df``."""

    def f(ds: Path):
        p = ds / "crest-out" / "shapes.parquet"
        pd.read_parquet(p).pipe(fn).to_parquet(p, index=False)

    return f


def _nan_case(df):
    df.loc[(df["case"] == "single-05") & (df["point"] == 40), "x_mm"] = np.nan
    return df


def _microns(df):
    m = df["case"] == "double-02"
    df.loc[m, ["s_mm", "x_mm", "y_mm", "z_mm"]] *= 1000.0
    return df


SEG = ["segment", "{ds}", "--no-overlays"]
EST = ["estimate", "{ds}"]
ING = ["ingest", "{ds}"]
SIM = ["simulate", "{ds}/loads.csv", "--config", "{ds}/crest.toml", "--out", "{ds}/new"]

# id, base, command, mutation, exit code, the one line must contain all of these, good output (file in DIR, cases)
ROWS = [
    ("toml-malformed", "rod", SEG, edit("crest.toml", "[rod]", "[rod"), 1, ["crest.toml", "malformed TOML"], None),
    ("toml-missing", "rod", SEG, remove("crest.toml"), 1, ["crest.toml", "not found"], None),
    ("toml-is-a-folder", "rod", SEG, both(remove("crest.toml"), write("crest.toml/x", "")), 1, ["crest.toml", "is a directory"], None),
    ("toml-not-utf8", "rod", SEG, write("crest.toml", b"contract = 1\n\xff\xfe"), 1, ["crest.toml", "cannot read"], None),
    ("toml-wrong-kind", "rod", SEG, edit("crest.toml", 'kind = "rod-image"', 'kind = "rod-imag"'), 1, ["crest.toml", "[dataset] kind", "rod-imag"], None),
    ("toml-kind-for-other-stage", "tendon", SEG, None, 1, ["crest.toml", "[dataset] kind", "tendon-tracker"], None),
    ("toml-contract-3", "rod", SEG, edit("crest.toml", "contract = 1", "contract = 3"), 1, ["crest.toml", "contract"], None),
    ("toml-negative-length", "rod", SEG, edit("crest.toml", "length_mm = 200.0", "length_mm = -200.0"), 1, ["crest.toml", "[rod] length_mm", "positive"], None),
    ("toml-length-in-metres", "rod", SEG, edit("crest.toml", "length_mm = 200.0", "length_mm = 0.2"), 1, ["crest.toml", "[rod] diameter_mm", "units"], None),
    ("toml-nan", "rod", SEG, edit("crest.toml", "mm_per_px = 0.15", "mm_per_px = nan"), 1, ["crest.toml", "[camera] mm_per_px", "finite"], None),
    ("toml-inf", "rod", SEG, edit("crest.toml", "youngs_modulus_gpa = 207.0", "youngs_modulus_gpa = inf"), 1, ["crest.toml", "[rod] youngs_modulus_gpa"], None),
    ("toml-string-for-number", "rod", SEG, edit("crest.toml", "diameter_mm = 1.4", 'diameter_mm = "1.4"'), 1, ["crest.toml", "[rod] diameter_mm", "number"], None),
    ("toml-unknown-key", "rod", SEG, edit("crest.toml", "length_mm", "lenght_mm"), 1, ["crest.toml", "[rod] lenght_mm", "unknown key"], None),
    ("toml-bad-method", "rod", EST, edit("crest.toml", 'method = "dirac"', 'method = "spline"'), 1, ["crest.toml", "[estimate] method"], None),
    ("images-missing", "rod", SEG, remove("images"), 1, ["images", "folder not found"], None),
    ("images-empty", "rod", SEG, both(remove("images"), write("images/notes.txt", "x")), 1, ["images", "no images"], None),
    ("image-corrupt", "rod", SEG, write("images/single-05.jpg", b"\xff\xd8\xff\xe0 not really a jpeg \xff\xd9"), 1, ["single-05", "images/single-05.jpg", "decode"], ("shapes.parquet", {"single-01", "double-02"})),
    ("image-truncated", "rod", SEG, truncate("images/single-01.jpg"), 1, ["single-01", "truncated JPEG"], ("shapes.parquet", {"single-05", "double-02"})),
    ("image-empty-file", "rod", SEG, write("images/double-02.jpg", b""), 1, ["double-02", "empty"], ("shapes.parquet", {"single-01", "single-05"})),
    ("image-unreadable", "rod", SEG, unreadable("images/single-05.jpg"), 1, ["single-05", "cannot read"], ("shapes.parquet", {"single-01", "double-02"})),
    ("image-two-for-one-case", "rod", SEG, write("images/single-05.png", b"\x89PNG"), 1, ["single-05", "more than one image"], ("shapes.parquet", {"single-01", "double-02"})),
    ("image-hostile-name", "rod", SEG, write("images/<img src=x onerror=alert(1)>.png", b"\x89PNG"), 1, ["<img src=x onerror=alert(1)>", "case id"], ("shapes.parquet", ROD_CASES)),
    ("image-control-char-name", "rod", SEG, write("images/bell\x07.png", b"\x89PNG"), 1, ["case id", "bell\\x07"], ("shapes.parquet", ROD_CASES)),
    ("image-newline-in-name", "rod", SEG, write("images/single-09\n.png", b"\x89PNG"), 1, ["case id", "single-09\\n"], ("shapes.parquet", ROD_CASES)),
    ("dir-is-a-file", "rod", ["segment", "{ds}", "--out", "{ds}/blocker", "--no-overlays"], write("blocker", "x"), 1, ["blocker"], None),
    ("dir-subfolder-blocked", "rod", ["segment", "{ds}"], write("crest-out/segment", "x"), 1, ["crest-out/segment"], None),
    ("cases-missing-case-column", "rod", EST, write("cases.csv", "id,n_loads\nsingle-01,1\n"), 1, ["cases.csv", "field 'case'", "missing column"], None),
    ("cases-n-loads-mistyped", "rod", EST, edit("cases.csv", "single-05,test,1", "single-05,test,two"), 1, ["cases.csv", "single-05", "n_loads"], None),
    ("cases-n-loads-negative", "rod", EST, edit("cases.csv", "single-05,test,1", "single-05,test,-1"), 1, ["cases.csv", "single-05", "n_loads"], None),
    ("shapes-corrupt", "rod", EST, write("crest-out/shapes.parquet", b"PAR1 garbage"), 1, ["shapes.parquet", "Parquet"], None),
    ("shapes-missing-column", "rod", EST, shapes(lambda df: df.drop(columns=["z_mm"])), 1, ["shapes.parquet", "z_mm", "missing column"], None),
    ("shapes-nan-in-a-case", "rod", EST, shapes(_nan_case), 1, ["single-05", "non-finite"], ("estimates.parquet", {"single-01", "double-02"})),
    ("shapes-units-off-by-1000", "rod", EST, shapes(_microns), 1, ["double-02", "longer than the 200 mm rod"], ("estimates.parquet", {"single-01", "single-05"})),
    ("loads-missing-column", "loads", SIM, edit("loads.csv", ",fy_N", ""), 1, ["loads.csv", "fy_N", "missing column"], None),
    ("loads-duplicate-column", "loads", SIM, edit("loads.csv", "fx_N,fy_N", "fx_N,fy_N,fx_N"), 1, ["loads.csv", "fx_N", "duplicate column"], None),
    ("loads-mistyped-value", "loads", SIM, edit("loads.csv", "4.0", "four"), 1, ["loads.csv", "row 3", "fx_N", "not a number"], None),
    ("loads-inf", "loads", SIM, edit("loads.csv", "1.71", "inf"), 1, ["loads.csv", "row 2", "fx_N", "finite"], None),
    ("loads-beyond-rod", "loads", SIM, edit("loads.csv", ",92,", ",920,"), 1, ["loads.csv", "row 2", "s_mm", "outside the rod"], None),
    ("loads-duplicate-load", "loads", SIM, edit("loads.csv", "b,1,67", "a,1,67"), 1, ["loads.csv", "case 'a'", "load", "listed twice"], None),
    ("loads-hostile-case", "loads", SIM, edit("loads.csv", "\nb,", "\n../../x,"), 1, ["loads.csv", "row 3", "case id", "../../x"], None),
    ("tracker-missing-column", "tendon", ING, edit("tracker.csv", ",z_mm", ""), 1, ["tracker.csv", "z_mm", "missing column"], None),
    ("tracker-not-utf8", "tendon", ING, write("tracker.csv", b"case,marker,x_mm,y_mm,z_mm\np1,1,\xff\xfe,0,100\n"), 1, ["tracker.csv", "cannot parse CSV"], None),
    ("tracker-marker-beyond-disks", "tendon", ING, edit("tracker.csv", "p2,4,", "p2,5,"), 1, ["p2", "marker 5", "beyond"], ("shapes.parquet", {"p1", "p3"})),
    ("tracker-in-metres", "tendon", ING, edit("tracker.csv", "p3,4,0.0,0.0,400.0", "p3,4,0.0,0.0,0.4"), 1, ["p3", "tracker.csv", "mm"], ("shapes.parquet", {"p1", "p2"})),
    ("tracker-nan", "tendon", ING, edit("tracker.csv", "p1,2,0.0", "p1,2,nan"), 1, ["p1", "x_mm", "finite"], ("shapes.parquet", {"p2", "p3"})),
    ("tensions-negative", "tendon", ING, edit("tensions.csv", "p2,t1,1.0", "p2,t1,-1.0"), 1, ["p2", "tension_N", "negative"], ("shapes.parquet", {"p1", "p3"})),
    ("tensions-hostile-tendon", "tendon", ING, edit("tensions.csv", "p3,t2", "p3,<script>alert(1)</script>"), 1, ["p3", "unknown tendon", "<script>"], ("shapes.parquet", {"p1", "p2"})),
    ("tensions-missing-file", "tendon", ING, remove("tensions.csv"), 1, ["tensions.csv", "not found"], None),
    ("cases-duplicate-case", "tendon", ING, edit("cases.csv", "p3,test", "p2,test"), 1, ["cases.csv", "p2", "listed twice"], None),
    ("calibrate-without-calibration-cases", "tendon", ["calibrate", "{ds}"], None, 1, ["cases.csv", "role", "calibration"], None),
    ("report-before-estimate", "rod", ["report", "{ds}"], None, 1, ["estimates.parquet", "no estimates yet"], None),
    ("run-bad-n-loads-flag", "rod", ["run", "{ds}", "--n-loads", "two"], None, 2, ["--n-loads"], None),
    ("run-quiet-and-verbose", "rod", ["run", "{ds}", "-q", "-v"], None, 2, ["--quiet"], None),
    ("run-negative-jobs", "rod", ["run", "{ds}", "--jobs", "-1"], None, 2, ["--jobs"], None),
]


def test_suite_is_large_and_distinct():
    assert len(ROWS) >= 25 and len({r[0] for r in ROWS}) == len(ROWS)


@pytest.mark.parametrize("row", ROWS, ids=[r[0] for r in ROWS])
def test_bad_input(bases, tmp_path, row):
    name, base, argv, mutate, code, needles, good = row
    ds = tmp_path / "ds"
    shutil.copytree(bases[base], ds, symlinks=True)
    if base == "rod" and argv[0] == "estimate":
        shutil.copytree(bases["rod-out"], ds / "crest-out")
    if mutate is not None:
        mutate(ds)
    before = _snapshot(ds)
    r = CliRunner().invoke(app, [a.format(ds=ds) for a in argv])
    assert r.exit_code == code, r.output
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    assert "Traceback" not in r.output
    lines = [line for line in r.stderr.splitlines() if all(n in line for n in needles)]
    assert lines, f"no stderr line with all of {needles}:\n{r.stderr}"
    if good is not None:
        table, cases = good
        df = pd.read_parquet(ds / "crest-out" / table)
        assert set(df["case"]) == cases
    # nothing in the dataset folder outside DIR changed
    after = _snapshot(ds)
    assert {k: v for k, v in after.items() if not _in_dir(k)} == {k: v for k, v in before.items() if not _in_dir(k)}


def _in_dir(rel: str) -> bool:
    return rel == "crest-out" or rel.startswith("crest-out/") or rel.startswith("new") or rel.startswith("blocker")


