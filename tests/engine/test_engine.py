"""The batch engine (crest.engine) on a tiny deterministic stage: caching, resume,
determinism across backends, crash safety, failures, hostile ids, progress."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pyarrow.parquet as pq
import pytest

from _support import engine_stage as es
from crest.engine import (
    CACHE_DIR,
    MANIFEST,
    QUIET,
    VERBOSE,
    Case,
    CaseOutput,
    digest_bytes,
    read_manifest,
    run_stage,
)
from crest.schemas import CrestInputError
from crest.schemas._errors import printable

TESTS = Path(__file__).resolve().parents[1]


def outputs(d: Path) -> dict:
    return {name: (d / f"{name}.parquet").read_bytes() for name in es.TABLES}


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    d = tmp_path_factory.mktemp("serial")
    res = es.run(d, 12, fail=("c004",), verbosity=QUIET)
    return d, res


def test_outputs_in_case_order_with_failures(serial):
    d, res = serial
    assert res.exit_code == 1 and res.failures == [("c004", "bad parameter w = 1.4")]
    summary = pd.read_parquet(d / "summary.parquet")
    assert list(summary["case"]) == [f"c{i:03d}" for i in range(12) if i != 4]
    traj = pd.read_parquet(d / "traj.parquet")
    assert traj["case"].dtype == "string" and traj["k"].dtype == "int64"
    assert len(traj) == 11 * 201
    # the worker really ran: undamped-ish oscillator, x(t=10) = exp(-zeta w t) cos(w_d t) + ...; check
    # case c000 (w = 1, zeta = 0.05) against the closed form to RK4 accuracy (h = 0.05: error ~1e-6)
    import numpy as np

    w, z, t = 1.0, 0.05, 10.0
    wd = w * np.sqrt(1 - z * z)
    exact = np.exp(-z * w * t) * (np.cos(wd * t) + z * w / wd * np.sin(wd * t))
    assert summary.set_index("case").loc["c000", "x_end"] == pytest.approx(exact, abs=1e-5)
    f = pd.read_parquet(d / "failures.parquet")
    assert list(zip(f["case"], f["stage"])) == [("c004", "osc")]


def test_manifest_records_inputs_settings_version_timings(serial):
    d, _ = serial
    m = read_manifest(d)["stages"]["osc"]
    assert m["crest_version"] and m["settings"] == {"steps": 200}
    assert m["counts"] == {"cases": 12, "computed": 12, "reused": 0, "failed": 1}
    c0 = m["cases"]["c000"]
    assert c0["status"] == "ok" and c0["elapsed_s"] >= 0 and len(c0["input"]) == 64
    assert m["cases"]["c004"]["status"] == "failed"
    assert m["outputs"]["summary"]["rows"] == 11


def test_bitwise_equal_serial_jobs2(serial, tmp_path):
    d, _ = serial
    res = es.run(tmp_path, 12, fail=("c004",), jobs=2, verbosity=QUIET)
    assert res.failures == [("c004", "bad parameter w = 1.4")]
    assert outputs(tmp_path) == outputs(d)


def test_bitwise_equal_serial_dask(serial, tmp_path):
    distributed = pytest.importorskip("distributed")
    d, _ = serial
    with distributed.LocalCluster(processes=False, n_workers=1, threads_per_worker=2, dashboard_address=None) as cluster:
        res = es.run(tmp_path, 12, fail=("c004",), scheduler=cluster.scheduler_address, verbosity=QUIET)
    assert res.failures == [("c004", "bad parameter w = 1.4")] and len(res.computed) == 12
    assert outputs(tmp_path) == outputs(d)


def test_no_work_second_run(serial, tmp_path):
    es.run(tmp_path, 12, verbosity=QUIET)
    before = {p: p.stat().st_mtime_ns for p in tmp_path.glob("*.parquet")}
    t = time.perf_counter()
    res = es.run(tmp_path, 12, verbosity=QUIET)
    dt = time.perf_counter() - t
    assert res.computed == [] and len(res.reused) == 12
    assert dt < 1.0
    assert read_manifest(tmp_path)["stages"]["osc"]["last_run"]["computed"] == 0
    assert {p: p.stat().st_mtime_ns for p in tmp_path.glob("*.parquet")} == before  # nothing rewritten


def test_rerun_recomputes_only_changed_cases(tmp_path):
    es.run(tmp_path, 6, verbosity=QUIET)
    cases = es.make_cases(6)
    cases["c002"] = Case(digest_bytes("other"), (9.0, 0.05, 200, 0.0, False))
    res = run_stage("osc", tmp_path, cases, es.oscillator, tables=es.TABLES, settings={"steps": 200}, verbosity=QUIET)
    assert res.computed == ["c002"] and len(res.reused) == 5
    assert pd.read_parquet(tmp_path / "summary.parquet").set_index("case").loc["c002", "energy"] != pytest.approx(0.5, abs=1e-3)
    # changed settings recompute every case; force too
    res = run_stage("osc", tmp_path, cases, es.oscillator, tables=es.TABLES, settings={"steps": 200, "x": 1}, verbosity=QUIET)
    assert len(res.computed) == 6
    res = run_stage("osc", tmp_path, cases, es.oscillator, tables=es.TABLES, settings={"steps": 200, "x": 1}, force=True, verbosity=QUIET)
    assert len(res.computed) == 6
    # a removed case leaves the outputs; a damaged output file is rebuilt from the cache without recomputing
    (tmp_path / "traj.parquet").write_bytes(b"garbage")
    del cases["c005"]
    res = run_stage("osc", tmp_path, cases, es.oscillator, tables=es.TABLES, settings={"steps": 200, "x": 1}, verbosity=QUIET)
    assert res.computed == [] and pd.read_parquet(tmp_path / "traj.parquet")["case"].nunique() == 5


def test_failed_case_is_cached_but_internal_error_is_retried(tmp_path):
    calls = tmp_path / "calls"

    res = es.run(tmp_path / "o", 3, fail=("c001",), verbosity=QUIET)
    res2 = es.run(tmp_path / "o", 3, fail=("c001",), verbosity=QUIET)
    assert res2.failures == res.failures and res2.computed == [] and res2.exit_code == 1
    cases = {"good": Case("1", (1.0, 0.05, 20, 0.0, False)), "bug": Case("2", str(calls))}
    res = run_stage("mixed", tmp_path / "m", cases, _buggy, tables=es.TABLES, verbosity=QUIET)
    assert res.failures[0][0] == "bug" and res.failures[0][1].startswith("internal error: ZeroDivisionError")
    res = run_stage("mixed", tmp_path / "m", cases, _buggy, tables=es.TABLES, verbosity=QUIET)
    assert res.computed == ["bug"]  # not cached: retried
    assert calls.read_text() == "xx"


def _buggy(payload):
    if isinstance(payload, str):
        with open(payload, "a") as f:
            f.write("x")
        return 1 / 0
    return es.oscillator(payload)


def test_side_files_and_case_output(tmp_path):
    def cases():
        return {"a": Case("1", "a"), "b": Case("2", "b")}

    res = run_stage("side", tmp_path, cases(), _with_file, tables={"t": {"case": "string", "v": "int64"}}, files={"pic": "side/{case}.bin"}, verbosity=QUIET)
    assert (tmp_path / "side" / "a.bin").read_bytes() == b"A"
    assert res.failures == [("b", "not converged")]  # kept rows + a failure row
    assert list(pd.read_parquet(tmp_path / "t.parquet")["case"]) == ["a", "b"]
    (tmp_path / "side" / "a.bin").unlink()
    res = run_stage("side", tmp_path, cases(), _with_file, tables={"t": {"case": "string", "v": "int64"}}, files={"pic": "side/{case}.bin"}, verbosity=QUIET)
    assert res.computed == [] and (tmp_path / "side" / "a.bin").read_bytes() == b"A"  # restored from the cache


def _with_file(payload):
    out = CaseOutput(tables={"t": pd.DataFrame({"v": [len(payload)]})}, files={"pic": payload.upper().encode()})
    if payload == "b":
        out.failure = "not converged"
    return out


@pytest.mark.parametrize("bad", ["../../x", "a/b", "..", "bell\x07", "tab\tid", "newline\n", "<script>alert(1)</script>", "", "/abs", "c:\\x"])
def test_hostile_ids_never_name_a_path(tmp_path, bad):
    root = tmp_path / "root"
    out = root / "deep" / "DIR"
    cases = {"ok": Case("1", (1.0, 0.05, 20, 0.0, False)), bad: Case("2", (1.0, 0.05, 20, 0.0, False))}
    err = io.StringIO()
    res = run_stage("osc", out, cases, es.oscillator, tables=es.TABLES, verbosity=QUIET, stream=err)
    assert res.failures[0][0] == printable(bad, collapse=False) and "case id" in res.failures[0][1]
    everything = [p for p in tmp_path.rglob("*")]
    assert all(out in p.parents or p == out or p in out.parents for p in everything), everything
    # printed escaped, on one line
    line = err.getvalue().strip()
    assert "\n" not in line and "\x07" not in line and "\t" not in line


def test_progress_lines_quiet_and_verbose(tmp_path):
    err = io.StringIO()
    es.run(tmp_path / "n", 3, fail=("c001",), stream=err)
    text = err.getvalue()
    assert "osc: c001: bad parameter" in text and "3/3 cases" in text and "cases/s" in text
    err = io.StringIO()
    es.run(tmp_path / "q", 3, fail=("c001",), verbosity=QUIET, stream=err)
    assert err.getvalue().strip().splitlines() == ["osc: c001: bad parameter w = 1.1"]
    err = io.StringIO()
    es.run(tmp_path / "v", 3, verbosity=VERBOSE, stream=err)
    assert sum("done in" in line for line in err.getvalue().splitlines()) == 3


def test_rich_bar_on_a_terminal(tmp_path):
    class Tty(io.StringIO):
        def isatty(self):
            return True

    err = Tty()
    es.run(tmp_path, 4, fail=("c002",), stream=err)
    text = err.getvalue()
    assert "4/4" in text and "cases/s" in text and "c002: bad parameter" in text


def test_dir_blocked_by_a_file(tmp_path):
    (tmp_path / "DIR").write_text("x")
    with pytest.raises(CrestInputError, match="a file is in the way"):
        es.run(tmp_path / "DIR", 2, verbosity=QUIET)
    (tmp_path / "D2").mkdir()
    (tmp_path / "D2" / CACHE_DIR).write_text("x")
    with pytest.raises(CrestInputError, match="a file is in the way"):
        es.run(tmp_path / "D2", 2, verbosity=QUIET)


def test_cache_holds_no_pickles(serial):
    d, _ = serial
    kinds = {p.suffix for p in (d / CACHE_DIR).rglob("*") if p.is_file()}
    assert kinds <= {".parquet", ".json", ".bin", ".lock", ""}
    json.loads((d / MANIFEST).read_text())


def _committed(d: Path) -> int:
    stage = d / CACHE_DIR / "osc"
    return sum(1 for p in stage.iterdir() if not p.name.startswith(".")) if stage.is_dir() else 0


@pytest.mark.parametrize("jobs", [1, 2])
def test_kill_minus_9_then_resume(serial, tmp_path, jobs):
    d_ref, _ = serial
    out = tmp_path / "DIR"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.Popen(
        [sys.executable, str(TESTS / "_support" / "engine_stage.py"), str(out), "12", "0.15", str(jobs)],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )
    t0 = time.time()
    while _committed(out) < 3 and time.time() - t0 < 60 and proc.poll() is None:
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)  # the run and its worker processes, mid-stage
    proc.wait()
    n = _committed(out)
    assert 3 <= n < 12, n
    # only complete files: no combined output yet, every committed case entry readable
    assert not (out / "traj.parquet").exists() and not (out / "summary.parquet").exists()
    for case_dir in (out / CACHE_DIR / "osc").iterdir():
        if case_dir.name.startswith("."):
            continue  # a staging folder: never read, removed by the next run
        marker = json.loads((case_dir / "case.json").read_text())
        for t in marker.get("tables", []):
            pq.read_table(case_dir / f"{t}.parquet")
    res = es.run(out, 12, fail=("c004",), sleep=0.0, verbosity=QUIET)
    assert len(res.reused) == n and len(res.computed) == 12 - n
    assert outputs(out) == outputs(d_ref)
    assert not [p for p in (out / CACHE_DIR / "osc").iterdir() if p.name.startswith(".") and p.name != ".lock"]


def test_optional_table_is_removed_when_empty(tmp_path):
    tables = {"t": {"case": "string", "v": "int64"}, "extra": {"case": "string", "v": "int64"}}
    res = run_stage("opt", tmp_path, {"a": Case("1", 1)}, _maybe_extra, tables=tables, optional=("extra",), verbosity=QUIET)
    assert (tmp_path / "extra.parquet").exists()
    res = run_stage("opt", tmp_path, {"a": Case("1", 0)}, _maybe_extra, tables=tables, optional=("extra",), settings={"x": 1}, verbosity=QUIET)
    assert not (tmp_path / "extra.parquet").exists() and res.computed == ["a"]
    res = run_stage("opt", tmp_path, {"a": Case("1", 0)}, _maybe_extra, tables=tables, optional=("extra",), settings={"x": 1}, verbosity=QUIET)
    assert res.computed == [] and not (tmp_path / "extra.parquet").exists()


def _maybe_extra(payload):
    out = {"t": pd.DataFrame({"v": [1]})}
    if payload:
        out["extra"] = pd.DataFrame({"v": [2]})
    return out


def test_no_input_is_ever_evaluated_or_unpickled():
    """A source scan: crest never unpickles, evals or execs anything (inputs are data)."""
    import re

    src = Path(__file__).resolve().parents[2] / "src" / "crest"
    bad = re.compile(r"\b(pickle\.loads?|read_pickle|cloudpickle\.loads?|marshal\.loads?|shelve\.open|eval|exec)\s*\(|allow_pickle\s*=\s*True|yaml\.load\(")
    hits = [f"{p.relative_to(src)}:{i}" for p in src.rglob("*.py") for i, line in enumerate(p.read_text().splitlines(), 1) if bad.search(line)]
    assert hits == []


def test_damaged_cache_entry_is_recomputed(serial, tmp_path):
    d_ref, _ = serial
    es.run(tmp_path, 12, fail=("c004",), verbosity=QUIET)
    (tmp_path / CACHE_DIR / "osc" / "c007" / "traj.parquet").write_bytes(b"PAR1 damaged")
    (tmp_path / "summary.parquet").unlink()  # forces assembly (the manifest alone no longer says current)
    res = es.run(tmp_path, 12, fail=("c004",), verbosity=QUIET)
    assert res.computed == ["c007"]
    assert outputs(tmp_path) == outputs(d_ref)


CTRL_C_SCRIPT = """
import signal, sys
signal.signal(signal.SIGINT, signal.default_int_handler)  # as in a terminal (a test runner may ignore SIGINT)
import typer
from _support import engine_stage as es
from crest.cli._common import user_errors
try:
    with user_errors():
        es.run(sys.argv[1], 12, sleep=0.15, jobs=int(sys.argv[2]), fail=("c004",))
except typer.Exit as e:
    sys.exit(e.exit_code)
"""


@pytest.mark.parametrize("jobs", [1, 2])
def test_ctrl_c_then_resume(serial, tmp_path, jobs):
    d_ref, _ = serial
    out = tmp_path / "DIR"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.Popen([sys.executable, "-c", CTRL_C_SCRIPT, str(out), str(jobs)], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    t0 = time.time()
    while _committed(out) < 3 and time.time() - t0 < 60 and proc.poll() is None:
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C reaches the whole foreground process group
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err, err
    n = _committed(out)
    res = es.run(out, 12, fail=("c004",), verbosity=QUIET)
    assert len(res.reused) == n and outputs(out) == outputs(d_ref)


def test_serial_run_restores_blas_threads(tmp_path):
    from crest._blas import blas_controls as _blas_controls, one_blas_thread as _one_blas_thread

    controls = _blas_controls()
    before = [get() for _, get in controls]
    with _one_blas_thread():
        assert all(get() == 1 for _, get in controls)
    es.run(tmp_path, 2, verbosity=QUIET)
    assert [get() for _, get in controls] == before


def test_estimation_one_blas_thread_uses_the_same_control():
    """crest.estimation's decorator (nested fits share one setting) sets and restores through crest._blas."""
    import sys

    import numpy  # noqa: F401  (loads the BLAS library)

    from crest._blas import blas_controls
    from crest.estimation._threads import one_blas_thread

    controls = blas_controls()
    if sys.platform.startswith("linux"):
        assert controls, "numpy's BLAS not found in /proc/self/maps"
    before = [get() for _, get in controls]

    @one_blas_thread
    def inner():
        return [get() for _, get in controls]

    @one_blas_thread
    def outer():
        return inner() + [get() for _, get in controls]

    assert all(n == 1 for n in outer())
    assert [get() for _, get in controls] == before
