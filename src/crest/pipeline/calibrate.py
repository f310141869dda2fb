"""``crest calibrate``: kind-specific calibration -> DIR/calibration.parquet (``parameter, value, std, unit``).

Each kind registers ``CALIBRATORS[kind] = function(dataset, out=None, *, log=print) -> (table, failures)``.
"""

from __future__ import annotations

from pathlib import Path

from ..schemas import CrestInputError, load_config


def _tendon(dataset, out=None, *, log=print):
    from .estimate_tendon import calibrate_tendon

    return calibrate_tendon(dataset, out, log=log)


def _pcr(dataset, out=None, *, log=print):
    from .calibrate_pcr import calibrate_pcr

    return calibrate_pcr(dataset, out, log=log)


def _rod_image(dataset, out=None, *, log=print):
    from .calibrate_camera import calibrate_camera, needs_calibrating

    cfg = load_config(Path(dataset) / "crest.toml")
    if not needs_calibrating(dataset, cfg):
        raise CrestInputError(
            cfg.path,
            "crest calibrate has nothing to calibrate: this camera is frontal (mm_per_px); give [camera.plane] and "
            "calibration_images or intrinsics for a real camera (docs/own-data.md)",
            field="[camera]",
        )
    return calibrate_camera(dataset, out, log=log, force=True)


#: kind -> calibrator
CALIBRATORS = {"tendon-tracker": _tendon, "pcr": _pcr, "rod-image": _rod_image}


def calibrate(dataset, out=None, *, log=print):
    """Run the calibrator of the dataset's kind; returns ``(table, [(case, reason)])``."""
    cfg = load_config(Path(dataset) / "crest.toml")
    if cfg.kind not in CALIBRATORS:
        raise CrestInputError(cfg.path, f"crest calibrate has nothing to calibrate for kind {cfg.kind!r} (kinds: {', '.join(CALIBRATORS)})", field="[dataset] kind")
    return CALIBRATORS[cfg.kind](dataset, out, log=log)
