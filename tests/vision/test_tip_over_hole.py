"""The rod's end lies over a dark pegboard hole whose rim is ~1.3 px past the tip (the geometry of
the bench's 200 mm single-07, seed 0; that case end to end: test_bench_tip_hole.py).

Before the fix the tip was unmixed against the board measured 2.5-4 px past the end, so the hole
in the end's transition read as ~20 % rod: here the tip +0.067/+0.078 mm too far along the rod,
the length +0.08 mm (on the bench +0.12 mm, +0.06 %).  The geometry is the bench's: 0.2 mm/px,
the 200 mm rod, the hole's centre 13 px before the tip and 4.5 px beside the axis (radius 15 px).

The truth is straight (no moment past the bench's load at 167 mm), tilted by 4 deg so that the
rod's edges are not pixel rows; the distance of a point to it is exact.
"""

from __future__ import annotations

import numpy as np
import pytest

from crest.schemas import base_from_pixel
from crest.vision import segment_rod
from vision._holes import straight_rod_hole_at_tip

MM_PER_PX = 0.2
BASE = (100.0, 640.3)
L_MM, D_MM, TILT = 200.0, 1.4, np.deg2rad(4.0)
DIR = np.array([np.sin(TILT), np.cos(TILT)])  # base-frame (x, z) direction of the rod


@pytest.fixture(scope="module", params=[-4.5, 4.5], ids=["hole-above", "hole-below"])
def hole_image(request):
    # the hole's centre 13 px before the tip (radius 15 px: the rim 1.3 px past the tip on the axis)
    return straight_rod_hole_at_tip(MM_PER_PX, BASE, L_MM, D_MM, DIR, 13.0, request.param)


def test_tip_over_a_hole_with_its_rim_past_the_tip(hole_image):
    cam, img = hole_image
    k = 1.0 / MM_PER_PX
    shape = segment_rod(img, cam.base_px, 0.0, D_MM * k, L_MM * k)
    xz = (base_from_pixel(cam, shape.points) * 1e3)[:, [0, 2]]
    d = np.abs(xz @ np.array([DIR[1], -DIR[0]]))  # distance to the straight truth [mm]
    along = (xz[-1] - L_MM * DIR) @ DIR
    # the tip along the rod and the length: 0.04 mm = 0.2 px, about the worst tip error on a plain
    # board in the accuracy table (default noise: 0.023 mm mean, 0.046 mm worst); measured
    # -0.006/-0.014 mm (before the fix +0.078/+0.067 mm)
    assert abs(along) < 0.04, along
    assert abs(shape.length * MM_PER_PX - L_MM) < 0.04, shape.length * MM_PER_PX
    # the last 11 mm (4 points) across the rod: the degraded-image bound, 0.06 mm (measured
    # 0.040/0.045 mm: the renderer's ~0.02 mm offset of every point plus 0.02 mm by the rim)
    assert d[-4:].max() < 0.06, d[-4:]
    # whole shape: the degraded-image bound (default render noise 3, light gradient)
    assert d.mean() < 0.06, d.mean()
