"""A case's tables are typed (Arrow) and encoded (its cache files) in the process that ran it,
so a --jobs parent only writes bytes and concatenates (issue 17, item 4); outputs and cache
files are the bytes the parent used to write."""

from __future__ import annotations

import os

import pyarrow.parquet as pq
import pytest

from crest.engine import CACHE_DIR, QUIET, CaseOutput, run_stage
from crest.engine._tables import normalize, pack
from crest.engine.executors import _base
from engine import _pid_worker

TABLES = {"t": {"case": "string", "x": "float64", "n": "int64", "ok": "bool", "label": "string"}}


def test_cache_file_bytes_are_those_pyarrow_writes_to_a_file(tmp_path):
    out = CaseOutput(tables=_pid_worker.rows(3))
    packed = pack("c3", out, TABLES, {})
    arrow, _ = normalize("c3", out, TABLES, {})
    pq.write_table(arrow["t"], tmp_path / "t.parquet")  # what commit_case wrote before packing moved
    assert packed.parquet["t"] == (tmp_path / "t.parquet").read_bytes()
    assert packed.tables["t"].equals(arrow["t"])
    assert packed.tables["t"].column("case").to_pylist() == ["c3", "c3"]


def test_tables_are_packed_in_the_workers_and_outputs_match_serial(no_pool, tmp_path, monkeypatch):
    log = tmp_path / "packed-by"
    real = _base.pack

    def logged(case, *args):
        with open(log, "a") as f:
            f.write(f"{os.getpid()} {case}\n")
        return real(case, *args)

    monkeypatch.setattr(_base, "pack", logged)  # the forked workers inherit it
    serial = run_stage("p", tmp_path / "serial", _pid_worker.cases(6), _pid_worker.rows, tables=TABLES, verbosity=QUIET)
    assert {line.split()[0] for line in log.read_text().splitlines()} == {str(os.getpid())}
    log.unlink()
    par = run_stage("p", tmp_path / "jobs2", _pid_worker.cases(6), _pid_worker.rows, tables=TABLES, jobs=2, verbosity=QUIET)
    packed = [line.split() for line in log.read_text().splitlines()]
    assert sorted(c for _, c in packed) == [f"c{i}" for i in range(6)]
    assert str(os.getpid()) not in {p for p, _ in packed}  # the parent typed and encoded nothing
    assert serial.ok and par.ok
    assert (tmp_path / "serial" / "t.parquet").read_bytes() == (tmp_path / "jobs2" / "t.parquet").read_bytes()
    for c in _pid_worker.cases(6):
        a = (tmp_path / "serial" / CACHE_DIR / "p" / c / "t.parquet").read_bytes()
        assert a == (tmp_path / "jobs2" / CACHE_DIR / "p" / c / "t.parquet").read_bytes()
    df = par.read("t")
    assert df["n"].tolist() == [v for i in range(6) for v in (i, i + 1)]
    assert df["x"].iloc[2] == pytest.approx(0.1) and df["x"].isna().sum() == 6


@pytest.mark.parametrize("jobs", [1, 2])
@pytest.mark.parametrize(
    "worker,reason",
    [(_pid_worker.undeclared, "internal error: worker returned undeclared table(s) other"), (_pid_worker.not_a_frame, "internal error: table t is a list, not a DataFrame")],
)
def test_a_bad_answer_is_an_internal_error_wherever_it_is_packed(no_pool, tmp_path, jobs, worker, reason):
    res = run_stage("p", tmp_path / "out", _pid_worker.cases(2), worker, tables=TABLES, jobs=jobs, verbosity=QUIET)
    assert res.failures == [("c0", reason), ("c1", reason)]
    again = run_stage("p", tmp_path / "out", _pid_worker.cases(2), worker, tables=TABLES, jobs=jobs, verbosity=QUIET)
    assert again.computed == ["c0", "c1"]  # an internal error is never cached


@pytest.mark.parametrize("extra", [None, "undeclared column", "int as float"])
def test_combined_table_is_what_typed_frame_makes(tmp_path, extra):
    import pandas as pd
    import pyarrow as pa

    from crest._files import atomic_write_parquet
    from crest.engine._tables import combine
    from crest.schemas import typed_frame

    parts = [normalize(f"c{i}", CaseOutput(tables=_pid_worker.rows(i)), TABLES, {})[0]["t"] for i in range(3)]
    if extra == "undeclared column":
        parts = [p.append_column("note", pa.array(["a", None])) for p in parts]
    elif extra == "int as float":  # a type other than the declared one (e.g. an older cache entry): cast as before
        parts = [p.set_column(1, "x", pa.array([1, 2], type=pa.int64())) for p in parts]
    fast = combine(parts, TABLES["t"])
    slow = typed_frame(pa.concat_tables(parts).to_pandas(), TABLES["t"])  # the assembly before the fast path
    pd.testing.assert_frame_equal(fast, slow)
    atomic_write_parquet(fast, tmp_path / "fast.parquet", inputs_digest="d")
    atomic_write_parquet(slow, tmp_path / "slow.parquet", inputs_digest="d")
    assert (tmp_path / "fast.parquet").read_bytes() == (tmp_path / "slow.parquet").read_bytes()
    assert str(fast["case"].dtype) == "string" and fast["x"].dtype == "float64" and fast["n"].dtype == "int64"
