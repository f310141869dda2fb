"""Faults (issue 18): a killed worker, a killed parent, a full or read-only disk, leftovers of a
killed run, concurrent swaps, corrupt own outputs, and the jail around DIR.

A read-only folder cannot be tested as root (root writes anyway), and filling a real disk is
slow: EROFS and ENOSPC are injected by monkeypatching the OS calls crest's writers make.
"""

from __future__ import annotations

import errno
import fcntl
import io
import multiprocessing as mp
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from _support.sample import copy_sample
from crest.cli import app
from crest import _files
from crest._files import atomic_write_bytes, jail, staged_directory
from crest.engine import run_stage
from crest.engine.executors.pool import WORKER_DIED
from crest.schemas import CrestInputError

TESTS = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(TESTS))
from hostile import workers  # noqa: E402  (a module: pool workers unpickle its functions)

ROD = {"single-01", "single-05", "double-02"}


@pytest.fixture()
def rod(bases):
    return bases["rod"]  # read only: every test writes its DIR in its own tmp_path


def _segment(ds, out, *extra):
    return CliRunner().invoke(app, ["segment", str(ds), "--out", str(out), "--no-overlays", *extra])


def _one_error_line(r, *needles):
    assert r.exit_code == 1, r.output
    assert "Traceback" not in r.output and (r.exception is None or isinstance(r.exception, SystemExit)), repr(r.exception)
    errs = [line for line in r.stderr.splitlines() if line.startswith("crest: error:")]
    assert len(errs) == 1 and all(n in errs[0] for n in needles), r.stderr
    return errs[0]


def _leftovers(folder: Path):
    return sorted(p.name for p in folder.rglob("*") if p.name.endswith((".tmp", ".partial", ".old")))


# ------------------------------------------------------------------ workers


def test_a_killed_worker_is_a_failure_row_and_the_pool_is_rebuilt(tmp_path):
    err = io.StringIO()
    res = run_stage("k", tmp_path / "out", workers.cases(10, die=("c03",)), workers.maybe_die, tables=workers.TABLES, jobs=2, stream=err)
    assert res.failures == [("c03", WORKER_DIED)]
    assert "worker process died" in err.getvalue() and "Traceback" not in err.getvalue()
    assert sorted(res.read("t")["case"]) == [f"c{i:02d}" for i in range(10) if i != 3]  # every other case
    fails = pd.read_parquet(tmp_path / "out" / "failures.parquet")
    assert list(fails["case"]) == ["c03"] and "worker process died" in fails["reason"].iloc[0]
    # not cached (an internal error): the next run retries only that case, in a fresh pool
    res = run_stage("k", tmp_path / "out", workers.cases(10), workers.maybe_die, tables=workers.TABLES, jobs=2, stream=err)
    assert res.failures == [] and res.computed == ["c03"] and len(res.read("t")) == 10


def test_two_killed_workers_in_one_batch(tmp_path):
    res = run_stage("k", tmp_path / "out", workers.cases(8, die=("c01", "c06")), workers.maybe_die, tables=workers.TABLES, jobs=2, stream=io.StringIO())
    assert [c for c, _ in res.failures] == ["c01", "c06"]
    assert len(res.read("t")) == 6


def test_pool_workers_die_with_their_parent(tmp_path):
    pid_file = tmp_path / "pid"
    code = (
        f"import sys; sys.path.insert(0, {str(TESTS)!r})\n"
        "from hostile import workers\n"
        "from crest.engine import Case, run_stage\n"
        f"run_stage('p', {str(tmp_path / 'out')!r}, {{'a': Case('1', ({str(pid_file)!r}, 600))}}, workers.report_pid, tables=workers.TABLES, jobs=2)\n"
    )
    parent = subprocess.Popen([sys.executable, "-c", code], stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    while not (pid_file.exists() and pid_file.read_text()) and time.time() < deadline:
        time.sleep(0.05)
    worker = int(pid_file.read_text())
    os.kill(parent.pid, signal.SIGKILL)
    parent.wait()
    for _ in range(100):
        if not _alive(worker):
            break
        time.sleep(0.05)
    else:
        os.kill(worker, signal.SIGKILL)
        pytest.fail("the pool worker outlived its killed parent")


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


# ------------------------------------------------------------------ full and read-only disks (mocked)


def _failing(real, errnum, when):
    def fake(*args, **kwargs):
        if when(*args):
            raise OSError(errnum, os.strerror(errnum))
        return real(*args, **kwargs)

    return fake


def test_disk_full_while_writing_an_output_is_one_line_and_resumes(rod, tmp_path, monkeypatch):
    out = tmp_path / "DIR"
    monkeypatch.setattr(_files.os, "replace", _failing(os.replace, errno.ENOSPC, lambda src, dst: str(dst).endswith("shapes.parquet")))
    line = _one_error_line(_segment(rod, out), "shapes.parquet", "no space left on device")
    assert ".tmp" not in line  # names the file being written, not its temporary sibling
    assert _leftovers(out) == []
    monkeypatch.undo()  # space freed: the cases committed before the fault are reused
    r = _segment(rod, out)
    assert r.exit_code == 0, r.output
    assert set(pd.read_parquet(out / "shapes.parquet")["case"]) == ROD and "3 reused" in r.stderr


def test_disk_full_while_flushing_the_manifest(rod, tmp_path, monkeypatch):
    monkeypatch.setattr(_files.os, "fsync", _failing(os.fsync, errno.ENOSPC, lambda fd: True))
    _one_error_line(_segment(rod, tmp_path / "DIR"), "manifest.json", "no space left on device")
    assert _leftovers(tmp_path / "DIR") == []


def test_read_only_output_folder(rod, tmp_path, monkeypatch):
    out = tmp_path / "ro" / "DIR"
    real = Path.mkdir
    monkeypatch.setattr(Path, "mkdir", lambda self, *a, **k: (_ for _ in ()).throw(OSError(errno.EROFS, "Read-only file system", str(self))) if "ro" in self.parts else real(self, *a, **k))
    _one_error_line(_segment(rod, out), "ro/DIR", "Read-only file system")


def test_read_only_while_swapping_the_report_keeps_the_old_one(bases, rod, tmp_path, monkeypatch):
    out = tmp_path / "DIR"
    shutil.copytree(bases["rod-est"], out)
    assert CliRunner().invoke(app, ["report", str(rod), "--out", str(out)]).exit_code == 0
    old = (out / "report" / "index.html").read_bytes()
    monkeypatch.setattr(_files.os, "replace", _failing(os.replace, errno.EROFS, lambda src, dst: Path(dst).name == "report" and str(src).endswith(".partial")))
    _one_error_line(CliRunner().invoke(app, ["report", str(rod), "--out", str(out)]), "report", "read-only file system")
    assert (out / "report" / "index.html").read_bytes() == old
    assert _leftovers(out) == []


# ------------------------------------------------------------------ leftovers of killed runs


def test_leftovers_of_a_killed_run_are_removed_by_the_next(rod, tmp_path):
    out = tmp_path / "DIR"
    assert _segment(rod, out).exit_code == 0
    past = time.time() - 3600
    made = [
        out / ".shapes.parquet.k1ll3d.tmp",
        out / ".manifest.json.k1ll3d.tmp",
        out / ".crest-cache" / "segment" / ".single-01.k1ll3d.tmp",
        out / ".crest-cache" / "segment" / ".single-05.4242.old",
    ]
    for p in made:
        p.write_bytes(b"half") if p.suffix == ".tmp" and "cache" not in str(p) else p.mkdir()
        os.utime(p, (past, past))
    r = _segment(rod, out, "--force")
    assert r.exit_code == 0, r.output
    assert _leftovers(out) == []


def test_staging_folders_of_killed_runs_are_removed_but_a_live_one_is_kept(tmp_path):
    target = tmp_path / "DATASET"  # as beside `crest simulate --out DATASET`, or DIR/report
    dead = tmp_path / ".DATASET.abc123.partial"
    dead.mkdir()
    (dead / "half.png").write_bytes(b"x")
    (tmp_path / ".DATASET.0f0f.old").mkdir()
    live = tmp_path / ".DATASET.live00.partial"
    live.mkdir()
    fd = os.open(live, os.O_RDONLY)
    fcntl.flock(fd, fcntl.LOCK_EX)  # another run is building it right now
    try:
        with staged_directory(target, overwrite=True) as stage:
            (stage / "index.html").write_text("new")
        assert sorted(p.name for p in tmp_path.iterdir()) == [".DATASET.live00.partial", "DATASET"]
    finally:
        os.close(fd)


def _swap_many(target: str, tag: str, n: int) -> None:
    for i in range(n):
        with staged_directory(Path(target), overwrite=True) as stage:
            for k in range(5):
                (stage / f"f{k}").write_text(f"{tag}{i}")


def test_concurrent_staged_swaps_never_fail_nor_mix(tmp_path):
    target = tmp_path / "report"
    ctx = mp.get_context("fork")
    procs = [ctx.Process(target=_swap_many, args=(str(target), tag, 15)) for tag in "ab"]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
    assert [p.exitcode for p in procs] == [0, 0]
    contents = {(target / f"f{k}").read_text() for k in range(5)}
    assert len(contents) == 1  # one run's folder, whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report"]


def test_staged_directory_refuses_to_replace_a_file(tmp_path):
    (tmp_path / "DATASET").write_text("precious")
    with pytest.raises(CrestInputError, match="not a folder"):
        with staged_directory(tmp_path / "DATASET", overwrite=True):
            pass
    assert (tmp_path / "DATASET").read_text() == "precious" and len(list(tmp_path.iterdir())) == 1


# ------------------------------------------------------------------ corrupt own outputs are rebuilt


@pytest.mark.parametrize("name, junk", [("failures.parquet", b"PAR1 not parquet at all"), ("manifest.json", b"{not json"), ("manifest.json", b"[1, 2]")])
def test_corrupt_own_output_is_rebuilt_not_trusted(rod, tmp_path, name, junk):
    out = tmp_path / "DIR"
    assert _segment(rod, out).exit_code == 0
    (out / name).write_bytes(junk)
    r = _segment(rod, out)
    assert r.exit_code == 0 and "Traceback" not in r.output, r.output
    assert set(pd.read_parquet(out / "shapes.parquet")["case"]) == ROD
    if name == "failures.parquet":
        assert not (out / name).exists()  # no failure: crest's rule is no file
    else:
        assert "segment" in __import__("json").loads((out / name).read_text())["stages"]


def test_garbage_failures_parquet_is_rebuilt_with_the_failures(rod, tmp_path):
    ds = tmp_path / "ds"
    copy_sample(rod, ds)
    (ds / "images" / "single-05.jpg").write_bytes(b"\xff\xd8 junk \xff\xd9")
    out = tmp_path / "DIR"
    (out).mkdir()
    (out / "failures.parquet").write_bytes(b"garbage")
    assert _segment(ds, out).exit_code == 1
    fails = pd.read_parquet(out / "failures.parquet")
    assert list(fails["case"]) == ["single-05"]


# ------------------------------------------------------------------ the jail


def test_writers_refuse_paths_leading_out_of_dir(tmp_path):
    d = jail(tmp_path / "DIR")
    (tmp_path / "elsewhere").mkdir()
    with pytest.raises(CrestInputError, match="outside the output folder"):
        atomic_write_bytes(d / "report" / ".." / ".." / "ESCAPED.png", b"x")
    d.mkdir(exist_ok=True)
    os.symlink(tmp_path / "elsewhere", d / "segment")
    with pytest.raises(CrestInputError, match="outside the output folder"):
        atomic_write_bytes(d / "segment" / "a.png", b"x")
    assert list((tmp_path / "elsewhere").iterdir()) == [] and not (tmp_path / "ESCAPED.png").exists()
    atomic_write_bytes(d / "segment-ok" / "a.png", b"x")  # inside: fine


def test_control_characters_never_reach_failures_parquet(rod, tmp_path):
    ds = tmp_path / "ds"
    copy_sample(rod, ds)
    (ds / "images" / "x\x1b]0;pwned\x07.png").write_bytes(b"\x89PNG")
    out = tmp_path / "DIR"
    assert _segment(ds, out).exit_code == 1
    fails = pd.read_parquet(out / "failures.parquet")
    text = "".join(fails["case"]) + "".join(fails["reason"])
    assert "\\x1b" in text and not any(ord(ch) < 32 for ch in text)
    manifest = (out / "manifest.json").read_text()
    assert "\x1b" not in manifest


def test_matplotlib_cache_is_not_in_home(monkeypatch, tmp_path):
    import crest

    monkeypatch.delenv("MPLCONFIGDIR", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    crest._private_matplotlib_dir()
    where = Path(os.environ["MPLCONFIGDIR"])
    assert where.is_dir() and not where.is_relative_to(tmp_path / "home")
    monkeypatch.setenv("MPLCONFIGDIR", str(tmp_path / "mine"))
    crest._private_matplotlib_dir()
    assert os.environ["MPLCONFIGDIR"] == str(tmp_path / "mine")  # the user's choice is kept


def test_report_footer_runs_no_version_control(monkeypatch):
    from crest.pipeline.report import provenance

    def refuse(*a, **k):
        raise AssertionError(f"a subprocess was started: {a}")

    monkeypatch.setattr(subprocess, "Popen", refuse)
    monkeypatch.setattr(subprocess, "run", refuse)
    assert "crest" in provenance(None, command="crest report x")
