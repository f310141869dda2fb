"""The rod's last ~30 px over a dark pegboard hole (regression of the bench's single-16, seed 0).

Before the fix, the sections over the hole were kept although the hole's dark grey (the
direction of the specular stripe's colour) made the stripe read as background: coverage down to
-1 inside the rod, the edge on the hole side pulled ~0.8 px inward, centres off by up to 1.5 px;
the only clean section past the hole overlapped the tip and was dropped, so the spline's end
swung 4.6 px (0.97 mm) off at the tip.  The geometry here is the bench's: 0.21 mm/px, the 300 mm
rod, the hole's centre 1.5 px above the rod's axis, its right rim ~5 px before the tip.

The truth is straight (the bench case: no moment beyond the load at 270 mm), tilted by 4 deg so
that the rod's edges are not pixel rows; the distance of a point to it is exact.
"""

from __future__ import annotations

import numpy as np
import pytest

from crest.schemas import base_from_pixel
from vision._holes import straight_rod_hole_at_tip
from crest.vision import segment_rod

MM_PER_PX = 0.21
BASE = (100.0, 850.3)
L_MM, D_MM, TILT = 300.0, 1.4, np.deg2rad(4.0)
DIR = np.array([np.sin(TILT), np.cos(TILT)])  # base-frame (x, z) direction of the rod


@pytest.fixture(scope="module", params=[-1.5, 1.5], ids=["hole-above", "hole-below"])
def hole_image(request):
    # the hole's right rim 5 px before the tip (centre radius + 5 px back)
    return straight_rod_hole_at_tip(MM_PER_PX, BASE, L_MM, D_MM, DIR, 3.0 / MM_PER_PX + 5.0, request.param)


def test_tip_over_a_hole(hole_image):
    cam, img = hole_image
    k = 1.0 / MM_PER_PX
    shape = segment_rod(img, cam.base_px, 0.0, D_MM * k, L_MM * k)
    xz = (base_from_pixel(cam, shape.points) * 1e3)[:, [0, 2]]
    d = np.abs(xz @ np.array([DIR[1], -DIR[0]]))  # distance to the straight truth [mm]
    # tip: the brief's 1 mm bound is far off; 0.1 mm = 0.5 px (the straight continuation's
    # tilt, from a line fitted to ~48 px of centres, is ~0.002 rad -> 0.07 px over the 35 px gap)
    assert np.linalg.norm(xz[-1] - L_MM * DIR) < 0.1, xz[-1]
    assert d[-4:].max() < 0.1, d[-4:]
    # whole shape: the degraded-image bound (default render noise 3, light gradient)
    assert d.mean() < 0.06, d.mean()
    assert abs(shape.length * MM_PER_PX / L_MM - 1.0) < 0.005
