"""The camera model (crest.vision._camera): lens round trip, plane homography, calibration from
simulated chessboards (crest.synth._camera_sim renders them through a known camera)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from crest.schemas import base_from_pixel, pixel_from_base
from crest.schemas._config import CameraConfig
from crest.synth import RenderOptions
from crest.synth._camera_sim import make_rig
from crest.vision._camera import (
    Lens,
    PlaneCamera,
    board_points,
    calibrate_lens,
    find_chessboard,
    frontal_homography,
    plane_homography,
    plane_tilt_deg,
)

K = np.array([[2600.0, 0.0, 955.0], [0.0, 2610.0, 545.0], [0.0, 0.0, 1.0]])
LENSES = {
    "barrel": [-0.15, 0.02, 0.001, -0.0005, 0.0],
    "pincushion": [0.1, -0.01, -0.0008, 0.0006],
    "rational": [-0.3, 0.08, 0.0005, 0.0002, 0.01, -0.1, 0.02, 0.001],
    "thin prism": [-0.1, 0.01, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.001, -0.0005, 0.0008, 0.0002],
    "none": [0.0, 0.0, 0.0, 0.0, 0.0],
}
# a small frame keeps the renders fast: 0.3 mm/px over 800 x 450 px
SMALL = (800, 450)
FRONTAL = CameraConfig(mm_per_px=0.3, base_px=(60.0, 225.0), base_direction_deg=0.0)


def _grid(w=1920, h=1080, step=7.0):
    return np.stack(np.meshgrid(np.arange(0.0, w, step), np.arange(0.0, h, step)), axis=-1).reshape(-1, 2)


@pytest.mark.parametrize("name", list(LENSES))
def test_lens_round_trip_and_opencv(name):
    lens = Lens(K, np.array(LENSES[name]))
    px = _grid()
    back = lens.pixel_from_ideal(lens.ideal_from_pixel(px))
    assert np.abs(back - px).max() < 1e-9
    P = np.concatenate([np.random.default_rng(1).uniform(-0.35, 0.35, (500, 2)), np.ones((500, 1))], axis=1) * 0.4
    ref, _ = cv2.projectPoints(P, np.zeros(3), np.zeros(3), K, lens.dist)
    np.testing.assert_allclose(lens.project(P), ref.reshape(-1, 2), atol=1e-6)  # cv2 computes in float32 parts
    xy = lens.normalized(lens.project(P))
    np.testing.assert_allclose(xy, P[:, :2] / P[:, 2:], atol=1e-12)


def test_frontal_plane_camera_is_the_contract_1_mapping():
    cam = CameraConfig(mm_per_px=0.15, base_px=(120.0, 540.0), base_direction_deg=30.0)
    model = PlaneCamera(Lens.ideal(), frontal_homography(0.15), cam.base_px, cam.base_direction_deg)
    px = _grid(step=97.0)
    np.testing.assert_allclose(model.base_from_pixel(px), base_from_pixel(cam, px), atol=1e-15)
    p = base_from_pixel(cam, px)
    np.testing.assert_allclose(model.pixel_from_base(p), pixel_from_base(cam, p), atol=1e-7)  # through H^-1
    assert model.mm_per_px_at(cam.base_px) == pytest.approx(0.15, rel=1e-9)
    assert model.anisotropy_at(cam.base_px) < 1e-9


def _rig(tilt, dist, views=6):
    return make_rig(FRONTAL, 0.3, 1000.0, tilt, dist + [0.0] * (5 - len(dist)), views=views, inner=(9, 6), square_mm=8.0, size=SMALL)


def _plane(rig):
    rig.plane_square_mm = 12.0  # 120 x 84 mm: 60 % of the 200 mm rod
    Rb, tb = rig.plane_board_pose(np.array([0.0, 0.0, 0.1]))
    img = rig.render_board(Rb, tb, RenderOptions(), seed=3, square_mm=12.0)
    corners = find_chessboard(img, rig.inner)
    assert corners is not None
    return img, corners


def test_homography_scale_error_below_0_1_percent_on_a_simulated_plane_board():
    rig = _rig((4.0, -7.0), [-0.15, 0.02, 0.0, 0.0])
    _, corners = _plane(rig)
    fit = plane_homography(rig.lens, corners, rig.inner, 12.0)
    assert fit.rms_px < 0.1
    cam = PlaneCamera(rig.lens, fit.H, tuple(rig.pixel_from_base(np.zeros(3))), 0.0)
    # true plane points (base frame) over the rod's region, seen through the true camera
    z, x = np.meshgrid(np.linspace(0.0, 0.2, 9), np.linspace(-0.04, 0.04, 5))
    P = np.stack([x.ravel(), np.zeros(x.size), z.ravel()], axis=1)
    q = cam.plane_from_pixel(rig.pixel_from_base(P))
    i, j = np.triu_indices(len(P), 1)
    d_true = np.linalg.norm(P[i] - P[j], axis=1) * 1e3
    d_meas = np.linalg.norm(q[i] - q[j], axis=1)
    far = d_true > 20.0
    assert np.abs(d_meas[far] / d_true[far] - 1).max() < 1e-3


def test_calibrate_from_simulated_views_and_plane_tilt():
    dist = [-0.12, 0.0, 0.0005, -0.0003]
    rig = _rig((3.0, 6.0), dist)
    views = [rig.render_board(R, t, RenderOptions(), seed=10 + k) for k, (R, t) in enumerate(rig.view_poses(0))]
    corners = [find_chessboard(v, rig.inner) for v in views]
    assert all(c is not None for c in corners) and len(corners) == 6
    fit = calibrate_lens(corners, rig.inner, SMALL)
    assert fit.rms_px < 0.15 and fit.n_corners == 6 * 54
    assert fit.lens.K[0, 0] == pytest.approx(1000.0, rel=0.01)
    assert fit.lens.dist[0] == pytest.approx(-0.12, abs=0.015)
    _, pc = _plane(rig)
    H = plane_homography(fit.lens, pc, rig.inner, 12.0).H
    # the calibrated lens and the plane's homography map the image like the true camera (what
    # segmentation needs): distances between plane points over the board within 0.08 px (0.3 mm/px;
    # six views of a small image: 0.014 mm measured)
    cam = PlaneCamera(fit.lens, H, tuple(rig.pixel_from_base(np.zeros(3))), 0.0)
    z, x = np.meshgrid(np.linspace(0.05, 0.15, 6), np.linspace(-0.03, 0.03, 4))
    P = np.stack([x.ravel(), np.zeros(x.size), z.ravel()], axis=1)
    q = cam.plane_from_pixel(rig.pixel_from_base(P))
    d = np.linalg.norm(q[:, None] - q[None], axis=2) - np.linalg.norm(P[:, None] - P[None], axis=2) * 1e3
    assert np.abs(d).max() < 0.08 * 0.3
    true_tilt = np.degrees(np.arccos(np.cos(np.radians(3.0)) * np.cos(np.radians(6.0))))
    assert plane_tilt_deg(H, fit.lens.K) == pytest.approx(true_tilt, abs=0.3)


def test_tilt_without_intrinsics_from_the_homography_alone():
    rig = _rig((0.0, 8.0), [0.0])
    _, corners = _plane(rig)
    H = plane_homography(Lens.ideal(), corners, rig.inner, 12.0).H
    assert plane_tilt_deg(H, None, SMALL) == pytest.approx(8.0, abs=0.5)
    flat = _rig((0.0, 0.0), [0.0])
    _, corners = _plane(flat)
    assert plane_tilt_deg(plane_homography(Lens.ideal(), corners, flat.inner, 12.0).H, None, SMALL) < 0.5


def test_board_points_order_is_opencvs():
    b = board_points((3, 2), 10.0)
    assert b.tolist() == [[0, 0], [10, 0], [20, 0], [0, 10], [10, 10], [20, 10]]
