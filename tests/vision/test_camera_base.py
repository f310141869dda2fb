"""Proposing the base pixel from the clamp (crest.vision._base) on the sample photos (JPEG, the
rod leaving its clamp at [camera] base_px): found to within a pixel wherever the configured
base pixel is put near it; nothing proposed where there is no rod."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from _support.sample import SAMPLE_DATA

from crest.schemas import load_config
from crest.vision._base import propose_base

DS = SAMPLE_DATA / "rod-200"


@pytest.mark.parametrize("case", ["single-01", "double-02"])
@pytest.mark.parametrize("shift", [(0.0, 0.0), (25.0, 0.0), (-15.0, 0.0), (40.0, -3.0), (-60.0, 2.0)])
def test_the_rod_end_at_the_clamp_is_found(case, shift):
    cfg = load_config(DS / "crest.toml")
    cam = cfg.camera
    img = cv2.imread(str(DS / "images" / f"{case}.jpg"))
    b = np.asarray(cam.base_px) + np.array(shift)  # base direction 0: along = +column
    p = propose_base(img, b, cam.base_direction_deg, cfg.rod.diameter * 1e3 / cam.mm_per_px, cfg.segment.hsv_low, cfg.segment.hsv_high)
    assert p is not None
    assert np.hypot(*(p.px - np.asarray(cam.base_px))) < 1.0, p
    assert p.along_px == pytest.approx(-shift[0], abs=1.0) and p.across_px == pytest.approx(-shift[1], abs=1.0)
    assert p.clamp_contrast < 0.8  # the clamp behind the end is darker than the board


def test_no_rod_no_proposal():
    cfg = load_config(DS / "crest.toml")
    img = np.full((1080, 1920, 3), 160, np.uint8)
    assert propose_base(img, (120.0, 540.0), 0.0, 9.3, cfg.segment.hsv_low, cfg.segment.hsv_high) is None
