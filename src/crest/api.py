"""crest from Python: one function per command, returning DataFrames (for notebooks and scripts).

Each function runs the same stage as the command of the same name -- same files in
DIR (default ``DATASET/crest-out``), same caching -- and returns its main table.
Bad input raises :class:`crest.schemas.CrestInputError` (one-line message naming the
file, case and field); cases that fail are not raised but recorded: see
:func:`failures`.  Messages are silent unless ``verbose=True``.

Example::

    import crest.api as crest

    crest.simulate("sample_data/rod-200/loads.csv", config="sample_data/rod-200/crest.toml", out="/tmp/rod-200", overwrite=True)
    shapes = crest.segment("/tmp/rod-200")             # case, point, s_mm, x_mm, y_mm, z_mm
    est = crest.estimate("/tmp/rod-200", method="dirac", n_loads="auto")
    est[est.load > 0][["case", "s_mm", "magnitude_N", "magnitude_std_N"]]
    crest.failures("/tmp/rod-200")                      # empty when every case worked
    tables = crest.run("/tmp/rod-200")                  # every stage; {"estimates": DataFrame, ...}

Engine options (``force``, ``jobs``, ``scheduler``) are passed on to stages that run on
the per-case engine and ignored by the others.

Logging: every message a stage prints on the command line also goes to the stdlib
:mod:`logging` logger ``"crest"`` -- to its children ``"crest.<stage>"`` (``crest.segment``,
``crest.estimate``, ... and ``crest.run``): failed cases at WARNING, progress and summaries at
INFO, per-case details at DEBUG -- whether or not ``verbose`` is set (only the running
progress counts need ``verbose=True``).  crest itself only adds a
``NullHandler``, so nothing shows until you configure logging::

    import logging
    logging.basicConfig(level=logging.INFO)     # or attach a handler to logging.getLogger("crest")
    crest.run("/tmp/rod-200")                   # the stage lines, through logging

(``verbose=True`` prints them as well; use one or the other.)
"""

from __future__ import annotations

import logging
from pathlib import Path

import pandas as pd

from .engine import output_dir

__all__ = ["calibrate", "estimate", "failures", "ingest", "read", "report", "run", "segment", "simulate", "stiffness", "tendon_frames", "tendon_problems"]


def _log(verbose: bool, name: str = "crest"):
    """A stage's ``log`` callback: every message to the logger ``name``, printed too when ``verbose``."""
    logger = logging.getLogger(name)

    def log(msg):
        logger.info(msg)
        if verbose:
            print(msg)

    return log


def _stage(module: str, function: str, dataset, out, options: dict, verbose: bool):
    import importlib

    from .engine import NORMAL, QUIET
    from .pipeline.run import call_stage

    fn = getattr(importlib.import_module(f"crest.pipeline.{module}"), function)
    options = dict(options, verbosity=NORMAL if verbose else QUIET)
    return call_stage(fn, dataset, out, options, log=_log(verbose, f"crest.{module}"))


def read(dataset, table: str, out=None) -> pd.DataFrame:
    """``DIR/<table>.parquet`` of ``dataset`` (e.g. ``read(ds, "fits")``)."""
    return pd.read_parquet(output_dir(dataset, out) / f"{table}.parquet")


def failures(dataset, out=None) -> pd.DataFrame:
    """Every case a stage could not process: ``case, stage, reason`` (empty when none)."""
    path = output_dir(dataset, out) / "failures.parquet"
    if not path.exists():
        from .schemas import FAILURES_COLUMNS, typed_frame

        return typed_frame(pd.DataFrame(columns=list(FAILURES_COLUMNS)), FAILURES_COLUMNS)
    return pd.read_parquet(path)


def simulate(loads, config, out, *, seed: int = 0, overwrite: bool = False, verbose: bool = False, **options) -> pd.DataFrame:
    """``crest simulate``: a synthetic dataset at ``out``; returns its ``true_shapes.parquet``.

    ``options``: kind rod-image: the fields of :class:`crest.synth.RenderOptions` (``noise``,
    ``blur_px``, ``jpeg_quality`` ...); kind tendon-tracker: ``tracker_noise_mm``, ``tension_noise_N``.
    """
    from .pipeline.simulate import simulate as run_sim
    from .synth import RenderOptions

    tendon = {k: options.pop(k) for k in ("tracker_noise_mm", "tension_noise_N") if k in options}
    run_sim(loads, config, out, options=RenderOptions(**options), seed=seed, overwrite=overwrite, log=_log(verbose, "crest.simulate"), **tendon)
    return pd.read_parquet(Path(out) / "true_shapes.parquet")


def segment(dataset, out=None, *, spacing_mm: float | None = None, overlays: bool = True, verbose: bool = False, **engine) -> pd.DataFrame:
    """``crest segment`` (kind rod-image): returns ``shapes.parquet``."""
    _stage("segment", "segment", dataset, out, dict(engine, spacing_mm=spacing_mm, overlays=overlays), verbose)
    return read(dataset, "shapes", out)


def ingest(dataset, out=None, *, verbose: bool = False, **engine) -> pd.DataFrame:
    """``crest ingest`` (kind tendon-tracker): returns ``shapes.parquet`` (``read(ds, "tensions")`` has the tensions)."""
    _stage("ingest", "ingest", dataset, out, engine, verbose)
    return read(dataset, "shapes", out)


def calibrate(dataset, out=None, *, verbose: bool = False, **engine) -> pd.DataFrame:
    """``crest calibrate``: returns ``calibration.parquet`` (``parameter, value, std, unit``)."""
    _stage("calibrate", "calibrate", dataset, out, engine, verbose)
    return read(dataset, "calibration", out)


def estimate(dataset, out=None, *, method=None, n_loads=None, solver=None, fourier_terms=None, verbose: bool = False, **engine) -> pd.DataFrame:
    """``crest estimate``: returns ``estimates.parquet`` (one row per load, ``load = 0`` the base resultant).

    ``None`` options take the dataset's defaults (crest.toml ``[estimate]``, ``cases.csv n_loads``).
    """
    opts = dict(engine, method=method, n_loads=n_loads, solver=solver, fourier_terms=fourier_terms)
    _stage("estimate", "estimate", dataset, out, opts, verbose)
    return read(dataset, "estimates", out)


def _tendon_setup(dataset, out):
    from .pipeline.calibrate_tendon import linear_density, registration_prior
    from .schemas import CrestInputError, load_config

    cfg = load_config(Path(dataset) / "crest.toml")
    if cfg.kind != "tendon-tracker":
        raise CrestInputError(cfg.path, f"needs kind tendon-tracker, got {cfg.kind!r}", field="[dataset] kind")
    d = output_dir(dataset, out)
    return cfg, linear_density(cfg, d), registration_prior(d)


def tendon_frames(dataset, out=None, *, n_loads: int = 1):
    """A function ``(markers_mm, tensions_N) -> TendonProblem`` for live frames of ``dataset``'s robot.

    Every frame is set up exactly as ``crest estimate`` sets up a case: the robot and
    tracker noise from crest.toml, the linear density from it or from
    DIR/calibration.parquet, the registration prior from ``crest calibrate`` (when it
    ran) -- all read once, here.  ``markers_mm`` (D, 3): one marker per disk in
    ``disks_mm`` order, tracker frame [mm] (as in ``tracker.csv``); ``tensions_N`` (T,):
    crest.toml's tendon order.  Feed the problems to
    :func:`crest.estimation.track_tendon` (each warm-started from the last) or
    :func:`crest.estimation.fit_tendon`.  Bad frames raise
    :class:`crest.schemas.CrestInputError`.
    """
    import numpy as np

    from .pipeline.estimate_tendon import _problem
    from .schemas import CrestInputError

    cfg, rho, zeta = _tendon_setup(dataset, out)
    D, T = len(cfg.robot.disks), len(cfg.robot.tendons)

    def frame(markers_mm, tensions_N):
        P = np.asarray(markers_mm, dtype=float)
        tau = np.asarray(tensions_N, dtype=float).reshape(-1)
        if P.shape != (D, 3) or not np.all(np.isfinite(P)):
            raise CrestInputError(None, f"markers_mm must be finite, shape ({D}, 3) (one marker per disk), got shape {P.shape}", field="markers_mm")
        if tau.shape != (T,) or not np.all(np.isfinite(tau)) or np.any(tau < 0):
            raise CrestInputError(None, f"tensions_N must be {T} finite tension(s) >= 0 in crest.toml's tendon order, got {tau.tolist()}", field="tensions_N")
        return _problem(cfg, tau, P * 1e-3, rho, int(n_loads), zeta)

    return frame


def tendon_problems(dataset, out=None, *, n_loads=None) -> dict:
    """``{case: TendonProblem}`` of the ingested test cases, as ``crest estimate`` builds them.

    Runs ``crest ingest`` first when needed; ``n_loads`` overrides cases.csv / crest.toml.
    """
    from .pipeline.calibrate_tendon import case_registration
    from .pipeline.estimate_tendon import _problem, case_roles
    from .pipeline.ingest import ensure_ingested, read_ingested

    cfg, rho, _ = _tendon_setup(dataset, out)
    out_dir = ensure_ingested(dataset, out, log=lambda m: None)
    shapes, tensions = read_ingested(out_dir)
    priors = case_registration(cfg, out_dir, list(shapes))
    role, per_case = case_roles(dataset)
    return {
        c: _problem(cfg, tensions[c], shapes[c], rho, int(n_loads) if n_loads is not None else per_case.get(c, cfg.estimate.n_loads), *priors[c])
        for c in shapes
        if role.get(c, "test") != "calibration"
    }


def stiffness(dataset=None, out=None, *, verbose: bool = False, **options) -> pd.DataFrame:
    """``crest stiffness`` (kind pcr): the closed-loop stiffness experiment; returns ``stiffness_fit.parquet``.

    ``options``: the fields of :class:`crest.pipeline.stiffness.StiffnessOptions`.
    """
    from .pipeline.stiffness import StiffnessOptions, stiffness_experiment

    _points, fits, _failures = stiffness_experiment(dataset, out, StiffnessOptions(**options), log=_log(verbose, "crest.stiffness"))
    return fits


def report(dataset, out=None, *, verbose: bool = False) -> Path:
    """``crest report``: writes ``DIR/report/`` and returns the path of its ``index.html``."""
    # the footer names how the page was made (from a notebook, sys.argv is the kernel's)
    call = f"crest.api.report({str(dataset)!r}" + (f", out={str(out)!r})" if out is not None else ")")
    _stage("report", "report", dataset, out, {"command": call}, verbose)
    return output_dir(dataset, out) / "report" / "index.html"


def run(dataset, out=None, *, verbose: bool = False, **options) -> dict:
    """``crest run``: every stage that applies, in order; returns ``{table: DataFrame}`` of DIR's Parquet files."""
    from .engine import NORMAL, QUIET
    from .pipeline.run import run as run_all

    run_all(dataset, out, verbosity=NORMAL if verbose else QUIET, echo=print if verbose else (lambda m: None), **options)  # run() logs its messages itself
    d = output_dir(dataset, out)
    return {p.stem: pd.read_parquet(p) for p in sorted(d.glob("*.parquet"))}
