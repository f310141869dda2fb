"""Renders with one extra dark pegboard hole placed by the test (shared by the hole regressions)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import crest.synth._render as render
from crest.schemas import pixel_from_base
from crest.schemas._config import CameraConfig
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


def straight_rod_hole_at_tip(mm_per_px, base_px, length_mm, diameter_mm, direction, back_px, aside_px):
    """``(cam, img)``: a straight rod along ``direction`` (base-frame (x, z) unit vector) with a hole
    (the renderer's default radius) centred ``back_px`` before the tip along the rod and
    ``aside_px`` beside its axis; the camera looks along the base direction 0 deg."""
    cam = CameraConfig(mm_per_px=mm_per_px, base_px=base_px, base_direction_deg=0.0)
    rad = 3.0 / mm_per_px  # the renderer's default hole radius [px]
    s = np.arange(0.0, length_mm + 1e-9, 0.02)
    xyz = np.stack([s * direction[0], 0 * s, s * direction[1]], axis=1) * 1e-3
    tip = pixel_from_base(cam, xyz[-1:])[0]
    tau = (tip - pixel_from_base(cam, xyz[:1])[0]) / (length_mm / mm_per_px)
    nu = np.array([-tau[1], tau[0]])
    centre = tip - back_px * tau + aside_px * nu
    return cam, render_with_hole(cam, diameter_mm * 1e-3, xyz, centre, rad)
