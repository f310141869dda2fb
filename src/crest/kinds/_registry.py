"""The robot-kind registry: what differs per kind of robot, declared in one place.

A :class:`RobotKind` names everything the kind-agnostic stages (:mod:`crest.pipeline`)
look up: its ``crest.toml`` parser, the stage that obtains its shapes (segment /
ingest), its estimate stage and the fitter it uses (:mod:`crest.estimation`), its
simulator, its calibration and what its report figures draw on; and :class:`Stage`
entries, in order, for ``crest run``.  The kinds are listed once, in :data:`KINDS`
(:mod:`crest.kinds`); :func:`get_kind` looks one up.

Everything a kind points to is imported when it is called, never when the registry is:
``crest run`` and ``crest --help`` do not pay for the stages they do not run.
"""

from __future__ import annotations

import importlib
import importlib.util
from collections.abc import Callable
from dataclasses import dataclass


def _always(dataset, cfg) -> bool:
    return True


@dataclass(frozen=True)
class Stage:
    """An entry of a kind's ``crest run`` plan: ``module.function(dataset, out, **options)``.

    ``applies(dataset, cfg)`` says whether it runs for a dataset.  ``inputs``
    (``DATASET/...`` or ``DIR/...`` glob patterns) and ``outputs`` (DIR-relative patterns)
    let ``crest run`` skip a stage that is not on the per-case engine when none of its
    inputs, options or outputs changed since its last run (a whole-stage memo).
    ``kinds``: the kinds whose plan lists it (filled in by :data:`crest.pipeline.run.STAGES`).
    """

    name: str
    module: str
    function: str
    kinds: tuple = ()
    applies: Callable = _always
    inputs: tuple = ()
    outputs: tuple = ()
    options: tuple = ()  # the `crest run` options this stage takes (part of its memo key)

    def available(self) -> bool:
        """Whether the stage's module is installed (found without importing it)."""
        try:
            return importlib.util.find_spec(self.module) is not None
        except ModuleNotFoundError:
            return False

    def load(self):
        """The stage function, or None when its module or function is not installed."""
        try:
            mod = importlib.import_module(self.module)
        except ModuleNotFoundError as e:
            if e.name and (self.module == e.name or self.module.startswith(e.name + ".")):
                return None
            raise
        return getattr(mod, self.function, None)


@dataclass(frozen=True)
class RobotKind:
    """One kind of robot (``[dataset] kind`` of crest.toml) and where each of its parts lives.

    Every callable but ``parse_config`` may be None: the kind has no such step (a stage
    asked for it says so).

    name : the ``[dataset] kind`` value.
    parse_config : ``(file, data: dict, name) -> config`` (in :mod:`crest.schemas`, SI).
    shapes : the stage that writes ``DIR/shapes.parquet`` from the raw data (``"segment"``,
        ``"ingest"``), or None.
    fit : the estimator of one case (a :mod:`crest.estimation` entry point).
    estimate : ``(cfg, dataset, out, *, method, n_loads, solver, fourier_terms, force, jobs,
        scheduler, verbosity, log) -> StageResult``: ``crest estimate`` for this kind.
    simulate : ``(cfg, loads_csv, config_path, out, *, options, seed, overwrite, log,
        tracker_noise_mm, tension_noise_N) -> [(case, reason)]``: ``crest simulate``.
    calibrate : ``(dataset, out, *, log) -> (table, [(case, reason)])``: ``crest calibrate``.
    report_inputs : ``(inputs, dataset, cfg, out_dir) -> None``: adds what the kind's report
        figures draw besides DIR's tables (images, a pixel map) to a ``ReportInputs``.
    stages : the :class:`Stage` entries ``crest run`` runs, in order.
    """

    name: str
    parse_config: Callable
    shapes: str | None = None
    fit: Callable | None = None
    estimate: Callable | None = None
    simulate: Callable | None = None
    calibrate: Callable | None = None
    report_inputs: Callable | None = None
    stages: tuple = ()
