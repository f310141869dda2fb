"""When --jobs starts a pool: not for a batch with nothing to compute; a one-case batch still
runs in a worker process (a case that kills its process is a failure row, not a dead crest)."""

from __future__ import annotations

import os

from crest.engine import MANIFEST, QUIET, run_stage
from crest.engine.executors import pool
from engine import _pid_worker

TABLES = {"t": None}


def test_no_pool_when_every_case_is_cached(no_pool, tmp_path):
    out = tmp_path / "out"
    run_stage("p", out, _pid_worker.cases(3), _pid_worker.pid, tables=TABLES, jobs=2, verbosity=QUIET)
    first = (out / "t.parquet").read_bytes()
    pool._close_pools()
    (out / MANIFEST).unlink()  # past the manifest fast path: every case planned as cached
    res = run_stage("p", out, _pid_worker.cases(3), _pid_worker.pid, tables=TABLES, jobs=2, verbosity=QUIET)
    assert res.computed == [] and len(res.reused) == 3
    assert pool._POOL == {}  # no pool (nor its atexit hook) for nothing to run
    assert (out / "t.parquet").read_bytes() == first


def test_a_one_case_batch_runs_in_a_worker(no_pool, tmp_path):
    res = run_stage("p", tmp_path / "jobs2", _pid_worker.cases(1), _pid_worker.pid, tables=TABLES, jobs=2, verbosity=QUIET)
    assert res.read("t")["pid"].tolist() != [os.getpid()]
    assert [k[0] for k in pool._POOL] == [1]  # one worker for one case
