"""What the report of a rod-image dataset draws besides DIR's tables: each case's image
and the map from the base frame to its pixels (the overlays of the fitted centreline).

Kind rod-image's ``report_inputs`` in :mod:`crest.kinds` (called by
:func:`crest.pipeline.report.read_inputs`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..schemas import pixel_from_base
from ._images import IMAGE_EXTENSIONS


def image_path(folder: Path, case: str):
    """``folder/<case>.<ext>`` for the first image extension found (either case), or None."""
    for ext in IMAGE_EXTENSIONS:
        for p in (folder / f"{case}{ext}", folder / f"{case}{ext.upper()}"):
            if p.exists():
                return p
    return None


def add_images(inp, dataset, cfg, out_dir) -> None:
    """Set ``inp.to_px`` (base frame [mm] -> pixels) and ``inp.images`` (``{case: path}``,
    read when its figure is drawn) of a :class:`crest.report.ReportInputs` with estimates."""
    if inp.estimates is None or getattr(cfg, "camera", None) is None:
        return
    dataset = Path(dataset)
    cam = cfg.camera
    if cam.real:  # contract 2: through the calibrated camera (DIR/camera.yml)
        from .calibrate_camera import camera_model

        cam = camera_model(dataset, cfg, out_dir)[0]
    inp.to_px = lambda p_mm: pixel_from_base(cam, np.asarray(p_mm, float) * 1e-3)
    for case in dict.fromkeys(inp.estimates["case"].astype(str)):
        path = image_path(dataset / "images", case)
        if path is not None:
            inp.images[case] = path
