"""Kind ``pcr``: a six-rod Stewart-Gough parallel continuum robot (docs/pcr.md).

No shapes to estimate loads from: the kind calibrates Young's modulus from
``calibration.csv`` (:mod:`crest.pipeline.calibrate_pcr`) and runs the stiffness-control
experiment (``crest stiffness``, :mod:`crest.pipeline.stiffness`).
"""

from __future__ import annotations

from pathlib import Path

from ..schemas._pcr_config import parse_pcr
from ._registry import RobotKind, Stage
from ._stages import TOML

NAME = "pcr"


def calibrate(dataset, out=None, *, log=print):
    """``crest calibrate``: :func:`crest.pipeline.calibrate_pcr.calibrate_pcr`."""
    from ..pipeline.calibrate_pcr import calibrate_pcr

    return calibrate_pcr(dataset, out, log=log)


def has_calibration_csv(dataset, cfg) -> bool:
    """Whether the dataset has its ``calibration.csv``."""
    return (Path(dataset) / "calibration.csv").exists()


KIND = RobotKind(
    name=NAME,
    parse_config=parse_pcr,
    calibrate=calibrate,
    stages=(
        Stage(  # Young's modulus from calibration.csv (docs/pcr.md)
            "calibrate", "crest.pipeline.calibrate", "calibrate", applies=has_calibration_csv,
            inputs=(TOML, "DATASET/calibration.csv"), outputs=("calibration.parquet",),
        ),
    ),
)
