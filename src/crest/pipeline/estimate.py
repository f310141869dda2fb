"""``crest estimate``: the loads of every case of a dataset, whatever its robot kind.

What a kind reads and fits is its own (:mod:`crest.kinds`; rod-image:
:mod:`crest.pipeline.estimate_rod`, tendon-tracker: :mod:`crest.pipeline.estimate_tendon`).
Every kind writes the same contract tables (:mod:`crest.pipeline._tables`):
``DIR/estimates.parquet`` (load rows ``1..K`` and the base wrench, ``load = 0``),
``DIR/fits.parquet`` (the fitted centreline or backbone) and, for distributed loads,
``DIR/distribution.parquet``; a case that cannot be fitted gets a row in
``DIR/failures.parquet`` (stage ``estimate``).
"""

from __future__ import annotations

from pathlib import Path

from ..kinds import get_kind, kinds_with
from ..schemas import CrestInputError, load_config
from ._tables import DISTRIBUTION_COLUMNS, ESTIMATES_COLUMNS, FITS_COLUMNS  # noqa: F401  (the stage's tables)

STAGE = "estimate"


def estimate(dataset, out=None, *, method=None, n_loads=None, solver=None, fourier_terms=None, force=False, jobs=1, scheduler=None, verbosity=None, log=print):
    """Run the stage of the dataset's kind on the batch engine; returns its
    :class:`~crest.engine.StageResult`.

    ``method`` and ``fourier_terms`` go to the kinds whose estimator takes them (rod-image).
    Cached per case and per setting: a rerun recomputes only what changed; ``jobs``
    worker processes or a dask ``scheduler`` give identical results.
    """
    from ..engine import NORMAL

    verbosity = NORMAL if verbosity is None else verbosity
    dataset = Path(dataset)
    cfg = load_config(dataset / "crest.toml")
    kind = get_kind(cfg.kind)
    if kind.estimate is None:
        raise CrestInputError(cfg.path, f"crest estimate needs kind {' or '.join(kinds_with('estimate'))}, got {cfg.kind!r}", field="[dataset] kind")
    return kind.estimate(cfg, dataset, out, method=method, n_loads=n_loads, solver=solver, fourier_terms=fourier_terms, force=force, jobs=jobs, scheduler=scheduler, verbosity=verbosity, log=log)
