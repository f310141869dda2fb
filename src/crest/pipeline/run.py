"""``crest run``: every stage that applies to a dataset's kind, in order.

Each kind's plan is its ``RobotKind.stages`` (:mod:`crest.kinds`; :data:`STAGES` lists
them all).  An entry names its stage function by module path, so a stage that is not
(yet) part of this installation is simply skipped, and a stage module is imported only
when it runs.  Each stage reads what the previous ones wrote to DIR; stages built on
the engine (:mod:`crest.engine`) recompute only cases whose inputs or
settings changed, so a second ``crest run`` does no work.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

from .. import __version__
from ..kinds import KINDS, Stage, get_kind
from ..schemas import CrestInputError, load_config
from ._cases import has_calibration_cases
from ..engine import output_dir
from ..engine import LOG_LEVELS, NORMAL, QUIET, VERBOSE, digest_bytes, digest_paths, file_digest_memo, memo_current, memo_record, memo_touch


def _catalogue() -> tuple:
    """Every kind's ``crest run`` entries, each once, with the kinds whose plan lists it."""
    entries: dict = {}
    for kind in KINDS.values():
        for st in kind.stages:
            entries.setdefault(id(st), (st, []))[1].append(kind.name)
    return tuple(dataclasses.replace(st, kinds=tuple(names)) for st, names in entries.values())


#: every stage entry of every kind (each kind's plan, in its run order, is ``RobotKind.stages``)
STAGES: tuple = _catalogue()


def _expand(base: Path, pattern: str) -> list:
    if not any(ch in pattern for ch in "*?["):
        return [base / pattern]
    return sorted(p for p in base.glob(pattern) if p.is_file() and not p.name.startswith("."))


def _paths(st: Stage, which: str, dataset: Path, out_dir: Path) -> dict:
    """``{"DATASET/x" | "DIR/x": path}`` of a stage's inputs or outputs (names independent of where they are)."""
    out = {}
    for pat in getattr(st, which):
        if which == "outputs":
            pat = "DIR/" + pat
        base = dataset if pat.startswith("DATASET/") else out_dir
        prefix, rest = pat.split("/", 1)
        for p in _expand(base, rest):
            out[f"{prefix}/{p.relative_to(base).as_posix()}"] = p
    return out


def _accepted(st: Stage, options: dict) -> dict:
    """The given options that ``st`` takes (its memo key; engine options never change results)."""
    return {k: v for k, v in sorted(options.items()) if v is not None and k in st.options}


@dataclass
class StageRun:
    name: str
    failures: list
    elapsed: float
    computed: int | None = None  # None: the stage does not report it (not on the engine)


def stages_for(kind: str, dataset=None, cfg=None, *, upto: str | None = None) -> list:
    """The :class:`Stage` entries that apply to ``kind`` and are installed, in order (stopping before ``upto``).

    Modules are not imported here: a stage found up to date never pays for its imports.
    """
    out = []
    for st in get_kind(kind).stages:
        if st.name == upto:
            break
        if not st.available():
            continue
        if dataset is not None and not st.applies(Path(dataset), cfg):
            continue
        out.append(st)
    return out


def call_stage(fn, dataset, out, options: dict, *, log=print):
    """Call a stage function with the options its signature accepts; ``(failures, computed)``."""
    params = inspect.signature(fn).parameters
    takes_all = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    kw = {k: v for k, v in options.items() if v is not None and (takes_all or k in params)}
    if "log" in params or takes_all:
        kw["log"] = log
    res = fn(dataset, out, **kw)
    if hasattr(res, "failures"):
        return list(res.failures), len(res.computed)
    if isinstance(res, tuple) and len(res) == 2 and isinstance(res[1], list):
        res = res[1]
    if isinstance(res, tuple) and res and all(hasattr(r, "failures") for r in res):
        return [f for r in res for f in r.failures], sum(len(r.computed) for r in res)
    if isinstance(res, list):
        return res, None
    return [], None  # e.g. report: it shows the earlier stages' failures, it adds none


def run(dataset, out=None, *, verbosity: int = NORMAL, echo=print, upto: str | None = None, **options) -> list:
    """Run every applicable stage of ``dataset`` in order; returns ``[StageRun]``.

    ``options`` go to the stages that accept them (``method``, ``n_loads``, ``force``,
    ``jobs``, ``scheduler`` ...; None means the stage's default).  A stage that fails as
    a whole (bad input: CrestInputError) stops the chain, since later stages need its
    output.  ``upto``: stop before the stage of that name (used by a stage to bring
    its inputs up to date).

    Messages: the stages' lines and ``run: <stage>`` lines go to ``echo`` as far as
    ``verbosity`` allows (the module of each stage only at VERBOSE), and every one of
    them, whatever the verbosity, to the :mod:`logging` logger ``crest.run`` or
    ``crest.<stage>`` (failures at WARNING, the rest at INFO, details at DEBUG).
    crest installs only a ``NullHandler``: configure logging to see them.
    """
    dataset = Path(dataset)
    cfg = load_config(dataset / "crest.toml")
    plan = stages_for(cfg.kind, dataset, cfg, upto=upto)
    if not plan and upto is None:
        raise CrestInputError(dataset / "crest.toml", f"no stage of this crest installation processes kind {cfg.kind!r}", field="[dataset] kind")
    def say(msg, level=NORMAL, stage="run"):
        """``echo`` ``msg`` when ``verbosity`` reaches ``level``; always log it (logger ``crest.<stage>``)."""
        logging.getLogger(f"crest.{stage}").log(LOG_LEVELS[level], msg)
        if verbosity >= level:
            echo(msg)

    out_dir = output_dir(dataset, out)
    runs = []
    for st in plan:
        t = time.perf_counter()
        memo = None
        if st.inputs or st.outputs:
            opts = _accepted(st, options)
            digest_memo = file_digest_memo(out_dir)
            inputs = digest_paths(_paths(st, "inputs", dataset, out_dir), digest_memo)
            key = digest_bytes(json.dumps([st.name, st.module, st.function, __version__, opts, inputs], sort_keys=True, default=str))
            entry = None if options.get("force") else memo_current(out_dir, st.name, key, _paths(st, "outputs", dataset, out_dir))
            if entry is not None:
                failures = [tuple(f) for f in entry.get("failures", [])]
                memo_touch(out_dir, st.name, time.perf_counter() - t)
                say(f"run: {st.name}: up to date, nothing to do")
                for case, reason in failures:
                    say(f"{st.name}: {case}: {reason}", QUIET, st.name)
                runs.append(StageRun(st.name, failures, time.perf_counter() - t, 0))
                continue
            memo = (key, inputs, opts, digest_memo)
        fn = st.load()
        if fn is None:
            say(f"run: {st.name}: not installed; skipped" + (f" ({st.module}.{st.function} not found)" if verbosity >= VERBOSE else ""))
            continue
        say(f"run: {st.name}" + (f" ({st.module}.{st.function})" if verbosity >= VERBOSE else ""))
        failures, computed = call_stage(fn, dataset, out, dict(options, verbosity=verbosity), log=lambda msg, stage=st.name: say(msg, NORMAL, stage))
        elapsed = time.perf_counter() - t
        if memo is not None:
            key, inputs, opts, digest_memo = memo
            memo_record(out_dir, st.name, key, inputs=inputs, outputs=_paths(st, "outputs", dataset, out_dir), settings=opts, failures=failures, elapsed=elapsed, digest_memo=digest_memo)
        runs.append(StageRun(st.name, failures, elapsed, computed))
        if verbosity < NORMAL and computed is None:  # a stage off the engine logs its failures via `log` (logged there)
            for case, reason in failures:
                echo(f"{st.name}: {case}: {reason}")
    return runs


def run_upstream(stage: str, dataset, out=None, **options) -> list:
    """Bring the inputs of ``stage`` up to date: run the stages before it (cheap when current)."""
    return run(dataset, out, upto=stage, **options)


__all__ = ["QUIET", "STAGES", "Stage", "StageRun", "call_stage", "has_calibration_cases", "run", "run_upstream", "stages_for"]
