"""Kind ``rod-image``: a rod photographed against a board (contract 1; a real camera, contract 2).

Shapes from the images (``crest segment``), loads by :func:`crest.estimation.estimate_rod`
(dirac, gaussian or fourier), images simulated by :mod:`crest.pipeline.simulate_rod`, the
camera calibrated by :mod:`crest.pipeline.calibrate_camera` (contract 2), report figures
over the case images.
"""

from __future__ import annotations

from pathlib import Path

from ..schemas import CrestInputError
from ..schemas._config import parse_rod_image
from ._registry import RobotKind, Stage
from ._stages import ESTIMATE, REPORT, TOML

NAME = "rod-image"


def fit(rod, q, s, **options):
    """One case's centreline -> loads: :func:`crest.estimation.estimate_rod`."""
    from ..estimation import estimate_rod

    return estimate_rod(rod, q, s, **options)


def estimate(cfg, dataset, out=None, **options):
    """``crest estimate``: :func:`crest.pipeline.estimate_rod.estimate_rod_stage`."""
    from ..pipeline.estimate_rod import estimate_rod_stage

    return estimate_rod_stage(cfg, dataset, out, **options)


def simulate(cfg, loads_csv, config_path, out, *, tracker_noise_mm=None, tension_noise_N=None, **options):
    """``crest simulate``: :func:`crest.pipeline.simulate_rod.simulate_rod` (tracker options do not apply)."""
    from ..pipeline.simulate_rod import simulate_rod

    return simulate_rod(cfg, loads_csv, config_path, out, **options)


def calibrate(dataset, out=None, *, log=print):
    """``crest calibrate``: the camera (lens, plane board) of a contract-2 dataset."""
    from ..pipeline.calibrate_camera import calibrate_camera, needs_calibrating
    from ..schemas import load_config

    cfg = load_config(Path(dataset) / "crest.toml")
    if not needs_calibrating(dataset, cfg):
        raise CrestInputError(
            cfg.path,
            "crest calibrate has nothing to calibrate: this camera is frontal (mm_per_px); give [camera.plane] and "
            "calibration_images or intrinsics for a real camera (docs/own-data.md)",
            field="[camera]",
        )
    return calibrate_camera(dataset, out, log=log, force=True)


def camera_needs_calibrating(dataset: Path, cfg) -> bool:
    """True for a rod-image dataset whose ``[camera]`` has a lens or a plane board to measure (contract 2)."""
    cam = getattr(cfg, "camera", None)
    return bool(getattr(cam, "real", False))


def report_inputs(inp, dataset, cfg, out_dir) -> None:
    """The case images and the base-to-pixel map (:func:`crest.pipeline.report_rod.add_images`)."""
    from ..pipeline.report_rod import add_images

    add_images(inp, dataset, cfg, out_dir)


KIND = RobotKind(
    name=NAME,
    parse_config=parse_rod_image,
    shapes="segment",
    fit=fit,
    estimate=estimate,
    simulate=simulate,
    calibrate=calibrate,
    report_inputs=report_inputs,
    stages=(
        # contract-2 camera: lens and plane board -> DIR/camera.yml (cached by its own inputs digest)
        Stage("calibrate", "crest.pipeline.calibrate_camera", "calibrate_camera", applies=camera_needs_calibrating),
        Stage("segment", "crest.pipeline.segment", "segment", inputs=(TOML, "DATASET/images/*", "DIR/camera.yml"), outputs=("shapes.parquet", "segment/*"), options=("spacing_mm", "overlays")),
        ESTIMATE,
        REPORT,
    ),
)
