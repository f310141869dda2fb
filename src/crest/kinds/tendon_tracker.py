"""Kind ``tendon-tracker``: a tendon-driven robot whose disks a motion tracker follows.

Shapes from the tracker's markers (``crest ingest``), loads by
:func:`crest.estimation.fit_tendon` (Gaussians, eq. 4.1), datasets simulated by
:mod:`crest.pipeline.simulate_tendon`, the linear density and registration calibrated by
:mod:`crest.pipeline.calibrate_tendon` from the gravity-only poses.
"""

from __future__ import annotations

from ..schemas._tendon_config import parse_tendon_tracker
from ._registry import RobotKind, Stage
from ._stages import CASES, ESTIMATE, REPORT, TOML

NAME = "tendon-tracker"


def fit(problem, **options):
    """One case's markers and tensions (a :class:`crest.estimation.TendonProblem`) -> loads:
    :func:`crest.estimation.fit_tendon`."""
    from ..estimation import fit_tendon

    return fit_tendon(problem, **options)


def estimate(cfg, dataset, out=None, *, method=None, fourier_terms=None, **options):
    """``crest estimate``: :func:`crest.pipeline.estimate_tendon.estimate_tendon` (Gaussian
    loads only: ``method`` and ``fourier_terms`` do not apply)."""
    from ..pipeline.estimate_tendon import estimate_tendon

    return estimate_tendon(cfg, dataset, out, **options)


def simulate(cfg, loads_csv, config_path, out, *, options=None, **kw):
    """``crest simulate``: :func:`crest.pipeline.simulate_tendon.simulate_tendon` (no images:
    the render ``options`` do not apply)."""
    from ..pipeline.simulate_tendon import simulate_tendon

    return simulate_tendon(cfg, loads_csv, config_path, out, **kw)


def calibrate(dataset, out=None, *, log=print):
    """``crest calibrate``: :func:`crest.pipeline.calibrate_tendon.calibrate_tendon`."""
    from ..pipeline.calibrate_tendon import calibrate_tendon

    return calibrate_tendon(dataset, out, log=log)


def has_calibration_cases(dataset, cfg) -> bool:
    """Whether cases.csv has a ``role = calibration`` case (:func:`crest.pipeline._cases.has_calibration_cases`)."""
    from ..pipeline._cases import has_calibration_cases as has

    return has(dataset, cfg)


KIND = RobotKind(
    name=NAME,
    parse_config=parse_tendon_tracker,
    shapes="ingest",
    fit=fit,
    estimate=estimate,
    simulate=simulate,
    calibrate=calibrate,
    stages=(
        Stage(
            "ingest", "crest.pipeline.ingest", "ingest",
            inputs=(TOML, CASES, "DATASET/tracker.csv", "DATASET/tracker/*.csv", "DATASET/tensions.csv"),
            outputs=("shapes.parquet", "tensions.parquet", "registration.parquet", "markers.parquet"),
        ),
        Stage(
            "calibrate", "crest.pipeline.calibrate", "calibrate", applies=has_calibration_cases,
            inputs=(TOML, CASES, "DIR/shapes.parquet", "DIR/tensions.parquet"), outputs=("calibration.parquet",),
        ),
        ESTIMATE,
        REPORT,
    ),
)
