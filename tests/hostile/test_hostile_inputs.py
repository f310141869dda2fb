"""Hostile datasets (issue 18), through the CLI, in the style of tests/engine/test_bad_input.py.

Each row: a good dataset, one hostile thing done to it, the command, and what must happen: the
exit code, one line on stderr with all the needles (no traceback, no raw control character),
for a bad *case* the other cases' outputs still written, nothing changed in the dataset
outside DIR, and nothing written in the folder beside the dataset (``outside/``, where the
hostile symbolic links lead).
"""

from __future__ import annotations

import os
import shutil
import struct
import zlib
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from _support.mutations import both, edit, remove, snapshot, write
from crest.cli import app

ROD = {"single-01", "single-05", "double-02"}


# ------------------------------------------------------------------ hostile mutations


def link(rel, target):
    """``rel`` in the dataset becomes a symbolic link to ``target`` (``outside/...`` is the test's
    folder beside the dataset, created with a file in it; anything else is an absolute path)."""

    def f(ds: Path):
        p = ds / rel
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        elif p.exists() or p.is_symlink():
            p.unlink()
        p.parent.mkdir(parents=True, exist_ok=True)
        dest = ds.parent / target if target.startswith("outside") else Path(target)
        if target.startswith("outside"):
            dest.mkdir(parents=True, exist_ok=True)
        os.symlink(dest, p)

    return f


def png_header(w: int, h: int) -> bytes:
    """A small, valid-looking PNG that claims ``w`` x ``h`` pixels (a decompression bomb's header)."""

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)) + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b"")


def jpeg_header(w: int, h: int) -> bytes:
    """A JPEG whose frame header (SOF0) claims ``w`` x ``h`` pixels."""
    sof = b"\xff\xc0" + struct.pack(">HBHHB", 17, 8, h, w, 3) + b"\x01\x22\x00\x02\x11\x01\x03\x11\x01"
    return b"\xff\xd8" + sof + b"\x00" * 32 + b"\xff\xd9"


def replace_old(rel, src):
    """``rel`` gets ``src``'s bytes and a modification time in the year 2001 (older than any output)."""

    def f(ds: Path):
        (ds / rel).write_bytes((ds / src).read_bytes())
        os.utime(ds / rel, (1e9, 1e9))

    return f


def table(name, fn):
    """Change DIR/<name>.parquet (crest's own output, read back) with ``fn(df) -> df``."""

    def f(ds: Path):
        p = ds / "crest-out" / f"{name}.parquet"
        pd.read_parquet(p).pipe(fn).to_parquet(p, index=False)

    return f


def _rename_case(old, new):
    def fn(df):
        df["case"] = df["case"].astype(str).replace(old, new)
        return df

    return fn


SEG = ["segment", "{ds}", "--no-overlays"]
EST = ["estimate", "{ds}"]
ING = ["ingest", "{ds}"]
REP = ["report", "{ds}"]
SIM = ["simulate", "{ds}/loads.csv", "--config", "{ds}/crest.toml", "--out", "{ds}/new"]
SMALL_CSV = {"crest.schemas._tables.CSV_MAX_BYTES": 1 << 20}

# id, base, command, mutation, exit code, needles of the one line, good output (table, cases) or None, patches
ROWS = [
    ("toml-is-dev-zero", "rod", SEG, link("crest.toml", "/dev/zero"), 1, ["crest.toml", "larger than 1 MiB"], None, {}),
    ("toml-length-1e308", "rod", SEG, edit("crest.toml", "length_mm = 200.0", "length_mm = 1e308"), 1, ["crest.toml", "[rod] length_mm", "between", "1e+308"], None, {}),
    ("toml-mm-per-px-1e-300", "rod", SEG, edit("crest.toml", "mm_per_px = 0.15", "mm_per_px = 1e-300"), 1, ["crest.toml", "[camera] mm_per_px", "between 0.0001 and 1000"], None, {}),
    ("toml-modulus-1e30", "rod", SEG, edit("crest.toml", "youngs_modulus_gpa = 207.0", "youngs_modulus_gpa = 1e30"), 1, ["[rod] youngs_modulus_gpa", "between"], None, {}),
    ("toml-kind-is-a-list", "rod", SEG, edit("crest.toml", 'kind = "rod-image"', 'kind = ["rod-image"]'), 1, ["crest.toml", "[dataset] kind", "['rod-image']"], None, {}),
    ("toml-fourier-terms-1e8", "rod", EST, edit("crest.toml", "fourier_terms = 21", "fourier_terms = 100000000"), 1, ["[estimate] fourier_terms", "from 1 to 101"], None, {}),
    ("toml-fourier-terms-float", "rod", EST, edit("crest.toml", "fourier_terms = 21", "fourier_terms = 1e8"), 1, ["[estimate] fourier_terms", "100000000.0"], None, {}),
    ("toml-n-loads-100", "rod", EST, edit("crest.toml", "n_loads = 1", "n_loads = 100"), 1, ["[estimate] n_loads", "from 1 to 10"], None, {}),
    ("image-png-bomb", "rod", SEG, both(remove("images/single-05.jpg"), write("images/single-05.png", png_header(40000, 40000))), 1, ["single-05", "40000 x 40000", "limit of 100 Mpx"], ("shapes.parquet", {"single-01", "double-02"}), {}),
    ("image-jpeg-bomb", "rod", SEG, write("images/single-01.jpg", jpeg_header(60000, 30000)), 1, ["single-01", "60000 x 30000", "Mpx"], ("shapes.parquet", {"single-05", "double-02"}), {}),
    ("image-is-dev-zero", "rod", SEG, link("images/single-05.jpg", "/dev/zero"), 1, ["single-05", "not a regular file"], ("shapes.parquet", {"single-01", "double-02"}), {}),
    ("image-name-terminal-escape", "rod", SEG, write("images/esc\x1b[2Jx.png", b"\x89PNG"), 1, ["case id", "\\x1b[2Jx"], ("shapes.parquet", ROD), {}),
    ("image-name-bidi-override", "rod", SEG, write("images/a\u202eb.png", b"\x89PNG"), 1, ["case id", "\\u202e"], ("shapes.parquet", ROD), {}),
    ("cases-n-loads-fraction", "rod", EST, edit("cases.csv", "single-05,test,1", "single-05,test,1.5"), 1, ["cases.csv", "single-05", "n_loads", "'1.5'"], ("estimates.parquet", {"single-01", "double-02"}), {}),
    ("cases-n-loads-inf", "rod", EST, edit("cases.csv", "single-05,test,1", "single-05,test,inf"), 1, ["single-05", "n_loads", "'inf'"], ("estimates.parquet", {"single-01", "double-02"}), {}),
    ("cases-n-loads-too-many", "rod", EST, edit("cases.csv", "single-01,test,1", "single-01,test,11"), 1, ["single-01", "n_loads", "from 0 to 10"], ("estimates.parquet", {"single-05", "double-02"}), {}),
    ("cases-is-dev-zero", "rod", EST, link("cases.csv", "/dev/zero"), 1, ["cases.csv", "larger than 1 MiB"], None, SMALL_CSV),
    ("cases-too-many-rows", "rod", EST, None, 1, ["cases.csv", "3 rows", "more than 2"], None, {"crest.schemas._tables.CSV_MAX_ROWS": 2}),
    ("shapes-hostile-id", "rod", EST, table("shapes", _rename_case("double-02", "../x")), 1, ["case id", "'../x'"], ("estimates.parquet", {"single-01", "single-05"}), {}),
    ("stale-image-deleted", "rod", EST, remove("images/single-05.jpg"), 0, ["stale", "running crest segment first"], ("estimates.parquet", {"single-01", "double-02"}), {}),
    ("stale-image-replaced-older-mtime", "rod", EST, replace_old("images/single-01.jpg", "images/double-02.jpg"), 1, ["single-01", "rms", "above the limit"], ("estimates.parquet", ROD), {}),  # the new image, fitted (two loads in it, n_loads 1)
    ("run-n-loads-100", "rod", ["run", "{ds}", "--n-loads", "100"], None, 2, ["--n-loads", "from 0 to 10"], None, {}),
    ("estimate-fourier-terms-1000", "rod", ["estimate", "{ds}", "--fourier-terms", "1000"], None, 2, ["--fourier-terms", "101"], None, {}),
    ("scheduler-garbage", "rod", ["segment", "{ds}", "--scheduler", "garbage://::"], None, 2, ["--scheduler", "not a scheduler address", "garbage://::"], None, {}),
    ("dir-is-a-symlink", "rod", SEG, link("crest-out", "outside/elsewhere"), 1, ["crest-out", "symbolic link", "remove the link"], None, {}),
    ("dir-subfolder-symlink", "rod", ["segment", "{ds}"], link("crest-out/segment", "outside/overlays"), 1, ["crest-out/segment", "refused", "outside the output folder"], None, {}),
    ("dir-cache-symlink", "rod", SEG, link("crest-out/.crest-cache", "outside/cache"), 1, [".crest-cache", "refused", "outside the output folder"], None, {}),
    ("report-folder-symlink", "rod-est", REP, link("crest-out/report", "outside/report"), 1, ["crest-out/report", "symbolic link"], None, {}),
    ("report-id-escapes-dir", "rod-est", REP, table("estimates", _rename_case("single-01", "../../../../ESCAPED")), 1, ["estimates.parquet", "case id", "ESCAPED"], None, {}),
    ("manifest-is-a-folder", "rod", SEG, write("crest-out/manifest.json/x", "x"), 1, ["manifest.json", "a folder is in the way"], ("shapes.parquet", ROD), {}),
    ("failures-is-a-folder", "rod", SEG, write("crest-out/failures.parquet/x", "x"), 1, ["failures.parquet", "a folder is in the way"], ("shapes.parquet", ROD), {}),
    ("simulate-out-is-a-file", "loads", SIM, write("new", "precious"), 1, ["new", "in the way"], None, {}),
    ("tendon-n-loads-zero-and-inf", "tendon", EST, write("cases.csv", "case,role,n_loads\np1,test,1\np2,test,0\np3,test,inf\n"), 1, ["p2", "at least 1 load"], ("estimates.parquet", {"p1"}), {}),
    ("tendon-flag-n-loads-zero", "tendon", ["estimate", "{ds}", "--n-loads", "0"], None, 1, ["--n-loads 0", "at least 1 load"], None, {}),
    ("tendon-toml-n-loads-20", "tendon", ING, edit("crest.toml", "disks_mm", "disks_mm = [100.0, 200.0, 300.0, 400.0]\n[estimate]\nn_loads = 20\n#"), 1, ["[estimate] n_loads", "from 1 to 10"], None, {}),
    ("tracker-is-dev-zero", "tendon", ING, link("tracker.csv", "/dev/zero"), 1, ["tracker.csv", "larger than 1 MiB"], None, SMALL_CSV),
    ("tracker-too-many-rows", "tendon", ING, None, 1, ["tracker.csv", "12 rows", "more than 7"], None, {"crest.schemas._tables.CSV_MAX_ROWS": 7}),
]


def test_suite_is_distinct():
    assert len(ROWS) >= 30 and len({r[0] for r in ROWS}) == len(ROWS)


@pytest.mark.parametrize("row", ROWS, ids=[r[0] for r in ROWS])
def test_hostile_input(bases, tmp_path, monkeypatch, row):
    name, base, argv, mutate, code, needles, good, patches = row
    ds = tmp_path / "ds"
    shutil.copytree(bases[base], ds, symlinks=True)
    if base.startswith("rod-"):  # a DIR made by earlier stages: the dataset plus its crest-out
        shutil.rmtree(ds)
        shutil.copytree(bases["rod"], ds, symlinks=True)
        shutil.copytree(bases[base], ds / "crest-out")
    elif base == "rod" and argv[0] == "estimate":
        shutil.copytree(bases["rod-out"], ds / "crest-out")
    (tmp_path / "outside").mkdir()
    (tmp_path / "outside" / "keep.png").write_bytes(b"not crest's")
    if mutate is not None:
        mutate(ds)
    for target, value in patches.items():
        monkeypatch.setattr(target, value)
    before, outside = snapshot(ds), snapshot(tmp_path / "outside")
    r = CliRunner().invoke(app, [a.format(ds=ds) for a in argv])
    assert r.exit_code == code, r.output
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    assert "Traceback" not in r.output
    assert not any(ord(ch) < 32 and ch != "\n" or ch == "\u202e" for ch in r.stderr), repr(r.stderr)
    lines = r.stderr.splitlines()
    if code == 2:  # click's usage box wraps long lines: one message, read across the box
        lines = [" ".join(line.strip("│ ").strip() for line in lines)]
    assert [line for line in lines if all(n in line for n in needles)], f"no stderr line with all of {needles}:\n{r.stderr}"
    if good is not None:
        t, cases = good
        assert set(pd.read_parquet(ds / "crest-out" / t)["case"]) == cases
    after = snapshot(ds)
    assert {k: v for k, v in after.items() if not _in_dir(k)} == {k: v for k, v in before.items() if not _in_dir(k)}
    assert snapshot(tmp_path / "outside") == outside  # nothing written through a link
    assert not list(tmp_path.rglob("ESCAPED*")) and not list(tmp_path.parent.glob("ESCAPED*"))


def _in_dir(rel: str) -> bool:
    return rel == "crest-out" or rel.startswith("crest-out/")
