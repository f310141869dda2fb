"""Image <-> base-frame mapping of the contract's camera convention.

On screen, ``z`` points along ``base_direction_deg`` (counter-clockwise from
+column, so 90 deg is up), ``x`` is ``z`` turned 90 deg counter-clockwise and
``y = z x x`` points toward the viewer.  Pixels are ``(column, row)`` with the
origin at the top-left corner (rows grow downward).  Positions are in metres.
"""

from __future__ import annotations

import numpy as np

from ._config import CameraConfig


def _axes(cam: CameraConfig):
    th = np.deg2rad(cam.base_direction_deg)
    dz = np.array([np.cos(th), -np.sin(th)])  # screen (col, row) direction of +z
    dx = np.array([-np.sin(th), -np.cos(th)])  # +z turned 90 deg CCW on screen
    return dx, dz


def pixel_from_base(cam: CameraConfig, p) -> np.ndarray:
    """``(..., 2)`` pixel (column, row) of base-frame points ``p`` (..., 3) [m]; ``y`` is ignored.

    ``cam``: the contract-1 frontal camera, or a contract-2 camera model
    (:class:`crest.vision._camera.PlaneCamera`, which maps through its lens and homography).
    """
    if hasattr(cam, "pixel_from_base"):
        return cam.pixel_from_base(p)
    p = np.asarray(p, dtype=float)
    dx, dz = _axes(cam)
    k = 1e3 / cam.mm_per_px
    return np.asarray(cam.base_px) + k * (p[..., 0:1] * dx + p[..., 2:3] * dz)


def base_from_pixel(cam: CameraConfig, px) -> np.ndarray:
    """``(..., 3)`` base-frame points [m] (``y = 0``) of pixels ``px`` (..., 2) (``cam`` as in :func:`pixel_from_base`)."""
    if hasattr(cam, "base_from_pixel"):
        return cam.base_from_pixel(px)
    q = (np.asarray(px, dtype=float) - np.asarray(cam.base_px)) * cam.mm_per_px * 1e-3
    dx, dz = _axes(cam)
    x = q @ dx
    z = q @ dz
    return np.stack([x, np.zeros_like(x), z], axis=-1)
