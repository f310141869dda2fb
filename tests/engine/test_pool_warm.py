"""The process pool starts warm: the modules a worker imports in its body are imported once in
the parent before a new ``fork`` pool (the workers inherit them) or in each worker's
initializer (``spawn``), with output byte-identical to a serial run."""

from __future__ import annotations

import functools
import io
import os
import sys

import pytest

from crest.engine import QUIET, Case, run_stage
from crest.engine.executors.pool import _close_pools, body_imports
from engine import _warm_worker as ww

TABLES = {"t": None}


def _cases(n: int) -> dict:
    return {f"c{i:02d}": Case(str(i), i) for i in range(n)}


@pytest.fixture
def cold(monkeypatch):
    """No kept pool and the lazy module not imported: as at the start of a `crest estimate` call."""
    _close_pools()
    monkeypatch.delitem(sys.modules, ww.LAZY, raising=False)
    yield
    _close_pools()


def test_body_imports_reads_the_imports_in_the_body_and_in_called_functions():
    assert body_imports(ww.worker) == (("engine._warm_worker", "engine", ("_warm_lazy",), 0),)
    assert ("engine._warm_worker", "engine._warm_lazy", (), 0) in body_imports(ww.was_warm)  # via _lazy
    assert body_imports(functools.partial(ww.worker, 1)) == () and body_imports(len) == ()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="fork is the Linux start method")
def test_a_new_fork_pool_inherits_the_imports_and_matches_serial(cold, tmp_path, monkeypatch):
    monkeypatch.delenv("CREST_START_METHOD", raising=False)
    res = run_stage("w", tmp_path / "jobs2", _cases(6), ww.worker, tables=TABLES, jobs=2, verbosity=QUIET)
    assert not res.failures
    assert set(res.read("t")["imported_in"]) == {os.getpid()}  # imported here, not in each worker
    run_stage("w", tmp_path / "serial", _cases(6), ww.worker, tables=TABLES, jobs=1, verbosity=QUIET)
    assert (tmp_path / "jobs2" / "t.parquet").read_bytes() == (tmp_path / "serial" / "t.parquet").read_bytes()


def test_spawn_workers_import_in_their_initializer(cold, tmp_path, monkeypatch):
    monkeypatch.setenv("CREST_START_METHOD", "spawn")
    res = run_stage("w", tmp_path / "out", _cases(4), ww.was_warm, tables=TABLES, jobs=2, verbosity=QUIET)
    assert not res.failures and res.read("t")["warm"].all()  # every case, the first of each worker too


def test_an_import_that_fails_is_left_to_the_cases(cold, tmp_path):
    err = io.StringIO()
    res = run_stage("w", tmp_path / "out", _cases(3), ww.broken, tables=TABLES, jobs=2, stream=err)
    assert [c for c, _ in res.failures] == ["c00", "c01", "c02"]
    assert all("ImportError" in r and "_no_such_module" in r for _, r in res.failures)
