"""The stage runner: :func:`run_stage` runs a stage's cases with caching, atomic commits,
failures, progress and parallelism, on the cache (:mod:`._cache`), the manifest
(:mod:`._manifest`), the dataset outputs (:mod:`._catalog`) and an executor
(:mod:`.executors`).  See docs/engine.md.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from .. import __version__
from .._files import (
    atomic_write_bytes,
    atomic_write_parquet,
    check_inside,
    jail,
    remove_stale_temps,
)
from ..schemas import CrestInputError, check_case_id
from ..schemas._errors import printable
from ._cache import (
    CACHE_DIR,
    DAMAGED,
    ENGINE_FORMAT,
    cached_complete,
    case_key,
    clean_stale_temps,
    commit_case,
    load_tables,
    make_dir,
    read_marker,
    stage_lock,
)
from ._catalog import failures_on_disk, record_failures
from ._digest import _jsonable, digest_bytes, digest_file, digest_settings
from ._manifest import MANIFEST, read_manifest, write_manifest_entry
from ._progress import (
    NORMAL,
    QUIET,
    VERBOSE,
    Reporter,
    describe_backend,
    normal_failures,
    one_line,
)
from ._tables import combine
from ._types import Case, StageResult
from .executors import SerialExecutor, executor_for


def run_stage(
    stage: str,
    out_dir,
    cases: Mapping,
    worker: Callable,
    *,
    tables: Mapping,
    settings: Mapping | None = None,
    inputs: Mapping | None = None,
    files: Mapping | None = None,
    optional: tuple = (),
    failures: list | None = None,
    force: bool = False,
    jobs: int = 1,
    scheduler: str | None = None,
    verbosity: int = NORMAL,
    stream=None,
) -> StageResult:
    """Run ``worker`` over ``cases`` with caching, atomic commits, failures, progress, parallelism.

    Parameters
    ----------
    stage : name (``"segment"``); names the cache folder, the manifest entry and failure rows.
    out_dir : DIR.
    cases : ``{case id: Case | (fingerprint, payload)}`` in output order.  Ids are checked
        with :func:`crest.schemas.check_case_id` before they name anything; a bad id is a
        failed case, never a path.
    worker : a *top-level* function ``payload -> {table: DataFrame}`` (or :class:`CaseOutput`,
        or a ``str`` reason); it may raise :class:`CaseFailed` / ``CrestInputError`` for a
        failed case.  Any other exception is recorded as an internal error and retried next run.
    tables : ``{table: columns}`` it produces (``columns`` as for :func:`crest.schemas.typed_frame`,
        or None); each is written to ``DIR/<table>.parquet``, rows in case order.  A ``case``
        column in ``columns`` is filled with the case id when the worker leaves it out.
    settings : the effective settings (JSON-able); any change recomputes every case.
    inputs : ``{name: digest}`` of whole-dataset inputs, recorded in the manifest.
    files : ``{name: "template/{case}.png"}`` side files (paths relative to DIR) the worker
        may return as bytes in ``CaseOutput.files``.
    optional : tables written only when they have rows (an empty one's file is removed).
    failures : ``[(case, reason)]`` found before the run (e.g. unreadable names), merged in.
    force : recompute every case.
    jobs : worker processes (1 = serial, in this process).
    scheduler : a dask.distributed scheduler address (``tcp://host:8786``); overrides ``jobs``.
    verbosity : 0 quiet (errors only), 1 normal (progress, failures, summary), 2 verbose (a line per case).

    Returns a :class:`StageResult`; its ``exit_code`` is 1 when any case failed.
    """
    t_start = time.perf_counter()
    wall_start = time.time()
    started = datetime.now(timezone.utc).isoformat(timespec="seconds")
    out_dir = Path(out_dir)
    settings = dict(settings or {})
    inputs = dict(inputs or {})
    files = dict(files or {})
    tables = dict(tables)
    if jobs < 1:
        raise CrestInputError(None, f"--jobs must be at least 1, got {jobs}")
    sdig = digest_settings(settings)
    cases, keys, bad_ids = _checked_cases(stage, sdig, cases)
    not_run = normal_failures(failures or []) + bad_ids  # failed before the run: never given to the worker
    order = list(cases)
    jail(out_dir)
    make_dir(out_dir)
    outputs = {name: out_dir / f"{name}.parquet" for name in tables}
    if not force:
        done = _up_to_date(stage, out_dir, order, keys, outputs, files, not_run, started, t_start, verbosity, stream)
        if done is not None:
            return done

    stage_dir = make_dir(out_dir / CACHE_DIR / stage)
    with stage_lock(stage_dir):
        clean_stale_temps(stage_dir)
        for path in [*outputs.values(), out_dir / "failures.parquet", out_dir / MANIFEST]:
            remove_stale_temps(path, before=wall_start)  # temporary siblings of a killed run
        run = _Run(stage, stage_dir, cases, keys, tables, files, verbosity, Reporter(stage, len(order), verbosity, stream))
        todo = run.plan(order, force)
        reused = [c for c in order if c in run.results]
        run.report.line(f"{stage}: {len(order)} case(s): {len(reused)} up to date, {len(todo)} to compute ({describe_backend(jobs, scheduler)})", VERBOSE if not todo else NORMAL)
        for _ in reused:
            run.report.advance()
        run.compute(executor_for(jobs, scheduler, stage), worker, todo)
        reused_set = set(reused) - run.load_reused(worker, reused)
        reused = [c for c in reused if c in reused_set]

        case_entries, all_failures = run.case_entries(order, reused_set)
        all_failures = not_run + all_failures
        for c, r in not_run:
            run.report.case(c, r, QUIET)
        made_by = _outputs_digest(stage, order, keys)
        out_digests = _write_tables(stage, run.frames(order), tables, outputs, optional, made_by)
        for name, template in files.items():
            _place_files(out_dir, stage_dir, name, template, order, run.results)
        all_failures = normal_failures(all_failures)
        counts = _account(stage, order, run.results, not_run, all_failures)
        record_failures(out_dir, stage, all_failures, inputs_digest=made_by)
        elapsed = time.perf_counter() - t_start
        computed = [c for c in order if c not in reused_set]
        last_run = {"started_utc": started, "computed": len(computed), "reused": len(reused), "elapsed_s": round(elapsed, 4)}
        entry = {
            "crest_version": __version__,
            "engine_format": ENGINE_FORMAT,
            "settings": json.loads(json.dumps(settings, default=_jsonable)),
            "settings_digest": sdig,
            "inputs": inputs,
            "started_utc": started,
            "elapsed_s": round(elapsed, 4),
            "backend": describe_backend(jobs, scheduler),
            "counts": {"cases": len(order), "computed": len(computed), "reused": len(reused), "failed": len(all_failures)},
            "accounted": counts,
            "complete": all(case_entries[c]["status"] in ("ok", "failed") for c in order),
            "pre_failures": not_run,
            "failures": all_failures,
            "outputs": out_digests,
            "files": dict(files),
            "cases": case_entries,
            "last_run": last_run,
        }
        write_manifest_entry(out_dir, stage, entry)
    extra = f" (+{counts['listed'] - len(order)} not run: bad id or input)" if counts["listed"] > len(order) else ""
    run.report.line(f"{stage}: {len(order)} case(s){extra}: {len(computed)} computed, {len(reused)} reused, {len(all_failures)} failed, {elapsed:.2f} s")
    return StageResult(stage, out_dir, outputs, all_failures, computed, reused, elapsed)


def engine_kwargs(force: bool = False, jobs: int = 1, scheduler: str | None = None, verbosity: int = NORMAL) -> dict:
    """The engine options as keyword arguments of :func:`run_stage` (for stage functions)."""
    return {"force": force, "jobs": jobs, "scheduler": scheduler, "verbosity": verbosity}


# --------------------------------------------------------------------------- before the run


def _checked_cases(stage: str, settings_digest: str, cases: Mapping):
    """``(cases, keys, bad_ids)``: the cases with a safe id as :class:`Case`, their keys, and
    ``[(id, reason)]`` of those whose id cannot name a file (failed, never run)."""
    bad_ids, keys, norm = [], {}, {}
    for cid, c in cases.items():
        if not isinstance(c, Case):
            c = Case(*c)
        try:
            check_case_id(cid, None)
        except CrestInputError as e:
            bad_ids.append((str(cid), one_line(e)))
            continue
        norm[cid] = c
        keys[cid] = case_key(stage, settings_digest, str(c.fingerprint))
    return norm, keys, bad_ids


def _up_to_date(stage, out_dir, order, keys, outputs, files, not_run, started, t_start, verbosity, stream) -> StageResult | None:
    """The fast path: the manifest says every case is current and the outputs are intact --
    nothing is computed or read; the failure rows are rewritten only when they were lost."""
    entry = read_manifest(out_dir).get("stages", {}).get(stage)
    if not (isinstance(entry, dict) and _entry_current(entry, order, keys, outputs, out_dir, files, not_run)):
        return None
    report = Reporter(stage, 0, verbosity, stream)
    fails = [tuple(f) for f in entry.get("failures", [])]
    if failures_on_disk(out_dir, stage) != fails:
        record_failures(out_dir, stage, fails, inputs_digest=_outputs_digest(stage, order, keys))
    for c, r in fails:
        report.case(c, r, QUIET)
    entry["last_run"] = {"started_utc": started, "computed": 0, "reused": len(order), "elapsed_s": round(time.perf_counter() - t_start, 4)}
    write_manifest_entry(out_dir, stage, entry)
    report.line(f"{stage}: {len(order)} case(s) up to date, nothing to do")
    report.close()
    return StageResult(stage, out_dir, outputs, fails, [], list(order), time.perf_counter() - t_start)


def _entry_current(entry, order, keys, outputs, out_dir, files, pre_failures) -> bool:
    """A manifest entry that lists exactly these cases with these keys, complete, whose
    outputs on disk are the ones it recorded."""
    cases = entry.get("cases")
    if not entry.get("complete") or not isinstance(cases, dict) or list(cases) != order:
        return False
    if any(not isinstance(cases[c], dict) or cases[c].get("key") != keys[c] for c in order):
        return False
    if [tuple(f) for f in entry.get("pre_failures", [])] != normal_failures(pre_failures):
        return False
    if entry.get("files", {}) != dict(files):
        return False
    outs = entry.get("outputs", {})
    if set(outs) != set(outputs):
        return False
    for name, path in outputs.items():
        if digest_file(path) != outs[name].get("sha256"):
            return False
    for name, template in files.items():
        for c in order:
            if cases[c].get("status") == "ok" and not (out_dir / template.format(case=c)).exists() and name in cases[c].get("files", []):
                return False
    return True


# --------------------------------------------------------------------------- the cases


@dataclass
class _Run:
    """One run of a stage under its lock: the cases, their keys, their results so far."""

    stage: str
    stage_dir: Path
    cases: dict
    keys: dict
    tables: dict
    files: dict
    verbosity: int
    report: Reporter
    #: case -> (marker, {table: Arrow table} | None until loaded)
    results: dict = field(default_factory=dict)

    def plan(self, order, force: bool) -> list:
        """The cases to compute; the others (a committed, complete entry with the same key)
        are noted in :attr:`results` as reused."""
        todo = []
        for c in order:
            m = None if force else read_marker(self.stage_dir / c)
            if m is not None and m.get("key") == self.keys[c] and m.get("status") in ("ok", "failed") and cached_complete(self.stage_dir / c, m):
                self.results[c] = (m, None)
            else:
                todo.append(c)
        return todo

    def compute(self, executor, worker, todo) -> None:
        """Run ``todo`` on ``executor``, committing each case as it ends."""
        results = executor.results(worker, todo, self.cases, (self.tables, self.files))
        try:
            for c, result in results:
                self.take(c, result)
                self.report.advance()
        finally:
            results.close()
            self.report.close()

    def load_reused(self, worker, reused) -> set:
        """Load the reused cases' tables; a damaged cache entry is recomputed here, serially.
        Returns the cases so recomputed."""
        broken = []
        for c in reused:
            marker, _ = self.results[c]
            if marker["status"] != "ok":
                continue
            try:
                self.results[c] = (marker, load_tables(self.stage_dir / c, marker, self.tables))
            except DAMAGED:
                broken.append(c)
        for c, result in SerialExecutor().results(worker, broken, self.cases, (self.tables, self.files)):
            self.report.case(c, "cache entry damaged; recomputed", VERBOSE)
            self.take(c, result)
        return set(broken)

    def take(self, c, result) -> None:
        """Commit one finished case and print its lines (its tables came packed: typed Arrow
        tables and their cache files' bytes, made where the case ran)."""
        status, out, tb, dt = result
        marker = {"key": self.keys[c], "case": c, "input": self.cases[c].fingerprint, "status": status, "elapsed_s": round(dt, 6)}
        arrow = None
        if status == "ok":
            arrow = out.tables
            if out.failure:
                marker["reason"] = one_line(out.failure)
            marker["tables"] = sorted(arrow)
            marker["files"] = sorted(out.files)
            commit_case(self.stage_dir, c, marker, out.parquet, out.files)
            if out.note:
                self.report.case(c, one_line(out.note) + (f" ({dt:.3f} s)" if self.verbosity >= VERBOSE else ""), NORMAL)
            else:
                self.report.case(c, f"done in {dt:.3f} s", VERBOSE)
        else:
            marker["reason"] = out
            if status == "failed":
                commit_case(self.stage_dir, c, marker, {}, {})
            elif tb and self.verbosity >= VERBOSE:
                self.report.line(tb.rstrip(), VERBOSE)
        if marker.get("reason"):
            self.report.case(c, marker["reason"], QUIET)
        self.results[c] = (marker, arrow)

    def case_entries(self, order, reused: set):
        """``({case: manifest record}, [(case, reason)])`` in case order."""
        entries, failures = {}, []
        for c in order:
            marker, _ = self.results[c]
            entries[c] = {
                "input": self.cases[c].fingerprint,
                "key": self.keys[c],
                "status": marker["status"],
                "elapsed_s": marker.get("elapsed_s"),
                "computed": c not in reused,
                "files": marker.get("files", []),
            }
            if marker.get("reason"):
                failures.append((c, marker["reason"]))
                entries[c]["reason"] = marker["reason"]
        return entries, failures

    def frames(self, order) -> dict:
        """``{table: [Arrow table of each ok case, in case order]}``."""
        frames = {name: [] for name in self.tables}
        for c in order:
            marker, arrow = self.results[c]
            if marker["status"] != "ok":
                continue
            for name in self.tables:
                tbl = (arrow or {}).get(name)
                if tbl is not None:
                    frames[name].append(tbl)
        return frames


# --------------------------------------------------------------------------- the stage's outputs


def _write_tables(stage, frames, tables, outputs, optional, made_by) -> dict:
    """Write each combined table to ``DIR/<table>.parquet`` (an empty optional one is removed);
    returns their ``{table: {file, rows, sha256}}`` for the manifest."""
    out_digests = {}
    for name, parts in frames.items():
        df = combine(parts, tables[name])
        try:
            if len(df) or name not in optional:
                atomic_write_parquet(df, outputs[name], inputs_digest=made_by, metadata={"stage": stage})
            elif outputs[name].is_file():
                outputs[name].unlink()  # an earlier run's rows would describe other results
        except IsADirectoryError:
            raise CrestInputError(outputs[name], "cannot write: a folder is in the way") from None
        out_digests[name] = {"file": outputs[name].name, "rows": len(df), "sha256": digest_file(outputs[name])}
    return out_digests


def _place_files(out_dir, stage_dir, name, template, order, results) -> None:
    """Copy each case's side file from its cache entry to ``DIR/template``; remove stale ones
    (and the temporary files a killed run left in the side files' folders)."""
    for folder in {(out_dir / template.format(case=c)).parent for c in order}:
        check_inside(folder)
        if folder.is_dir() and not folder.is_symlink():
            for p in folder.glob(".*.tmp"):  # written only under this stage's lock, which we hold: dead
                if p.is_file() and not p.is_symlink():
                    p.unlink(missing_ok=True)
    for c in order:
        marker, _ = results[c]
        target = check_inside(out_dir / template.format(case=c))  # never write or delete outside DIR
        src = stage_dir / c / f"{name}.bin"
        if marker["status"] == "ok" and name in marker.get("files", []):
            data = src.read_bytes()
            try:
                if target.is_file() and target.stat().st_size == len(data) and target.read_bytes() == data:
                    continue
            except OSError:
                pass
            try:
                atomic_write_bytes(target, data)
            except (IsADirectoryError, NotADirectoryError, FileExistsError):
                raise CrestInputError(target, "cannot write: a file or folder is in the way") from None
        elif target.is_file():
            target.unlink()


def _account(stage: str, order, results, not_run, failures) -> dict:
    """Every case the stage was given ends with rows (status ok) or a failure row: check it.

    Returns ``{"listed", "ok", "failed_cases"}`` for the manifest's counts; a case in neither
    (which the engine never makes) is an internal error, not a silently dropped case.
    """
    failed = {c for c, _ in failures}
    ok = {c for c in order if results[c][0]["status"] == "ok"}
    listed = set(order) | {printable(c, collapse=False) for c, _ in not_run}
    lost = sorted(c for c in order if c not in ok and printable(c, collapse=False) not in failed)
    if lost:
        raise RuntimeError(f"{stage}: internal error: case(s) {', '.join(lost[:5])} ended with neither rows nor a failure row")
    return {"listed": len(listed), "ok": len(ok), "failed_cases": len(listed - ok)}


def _outputs_digest(stage: str, order, keys) -> str:
    """What made a stage's combined outputs: its cases' keys in output order (each digests the
    case's input, the stage's settings and the crest version)."""
    return digest_bytes(stage, *(keys[c] for c in order))
