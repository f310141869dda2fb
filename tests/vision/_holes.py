"""Renders with one extra dark pegboard hole placed by the test (shared by the hole regressions)."""

from __future__ import annotations

import cv2
import pytest

import crest.synth._render as render
from crest.synth import RenderOptions, render_rod_image


def render_with_hole(cam, diameter_m, xyz, centre_px, radius_px, seed=3):
    """``render_rod_image`` (default options) with a hole of ``radius_px`` at ``centre_px`` behind the rod."""
    original = render._background

    def with_hole(cam_, opt, rng):
        img = original(cam_, opt, rng)
        shift = 1 << render._SHIFT
        c = tuple(int(round(v * shift)) for v in centre_px)
        cv2.circle(img, c, int(round(radius_px * shift)), render.HOLE_BGR.tolist(), -1, cv2.LINE_AA, render._SHIFT)
        return img

    mp = pytest.MonkeyPatch()
    mp.setattr(render, "_background", with_hole)
    try:
        return render_rod_image(cam, diameter_m, xyz, options=RenderOptions(), seed=seed)
    finally:
        mp.undo()
