"""A dark pegboard hole beside the rod right at the clamp exit (regression of the bench's double-04, seed 0).

Before the fix, no cross-section within ~26 px of the base was rod-like (the
first, wide pass measures the background inside the hole, and the hole's dark
grey is the direction of the specular highlight, so the coverage collapses),
the final cubic spline was extrapolated over that gap and point 0 landed 4.3 mm
(20 px) off the base.  The geometry here is the bench's: 0.21 mm/px, the
300 mm rod, the hole's rim 2 px beside the rod's edge over the first ~25 px.

The truth is a circular arc (radius 2 m: about the bench's base curvature), so
the distance of a point to it is exact: ``| |p - centre| - R |``.
"""

from __future__ import annotations

import numpy as np
import pytest

from crest.schemas import base_from_pixel
from crest.schemas._config import CameraConfig
from vision._holes import render_with_hole
from crest.vision import segment_rod

MM_PER_PX = 0.21
BASE = (100.0, 850.3)
L_MM, D_MM, R_MM = 300.0, 1.4, 2000.0


def _arc(s_mm):
    """Base-frame (x, 0, z) [m] of the arc bending toward +x (up on screen)."""
    th = s_mm / R_MM
    return np.stack([R_MM * (1 - np.cos(th)), 0 * th, R_MM * np.sin(th)], axis=1) * 1e-3


@pytest.fixture(scope="module", params=[0.0, 1.0, 2.0], ids=lambda g: f"gap{g:g}px")
def hole_image(request):
    gap = request.param
    cam = CameraConfig(mm_per_px=MM_PER_PX, base_px=BASE, base_direction_deg=0.0)
    rad = 3.0 / MM_PER_PX  # the renderer's default hole radius [px]
    half = 0.5 * D_MM / MM_PER_PX
    centre = (BASE[0] + 11.0, BASE[1] - half - gap - rad)  # over the first ~25 px, above the rod
    img = render_with_hole(cam, D_MM * 1e-3, _arc(np.arange(0.0, L_MM + 1e-9, 0.02)), centre, rad)
    return cam, img


def test_base_next_to_a_hole(hole_image):
    cam, img = hole_image
    k = 1.0 / MM_PER_PX
    shape = segment_rod(img, cam.base_px, 0.0, D_MM * k, L_MM * k)
    xz = (base_from_pixel(cam, shape.points) * 1e3)[:, [0, 2]]
    d = np.abs(np.hypot(xz[:, 0] - R_MM, xz[:, 1]) - R_MM)
    # base: 0.15 mm = 0.7 px (the brief's bound; the board case is ~0.02 mm, the straight continuation
    # over a 3 mm gap adds kappa g^2 / 2 ~ 0.002 mm plus its tangent error)
    assert np.linalg.norm(xz[0]) < 0.15, xz[:3]
    assert d[:4].max() < 0.15, d[:4]
    # whole shape: the degraded-image bound (default render noise 3, light gradient)
    assert d.mean() < 0.06, d.mean()
    # length within the 0.5 %
    assert abs(shape.length * MM_PER_PX / L_MM - 1.0) < 0.005
