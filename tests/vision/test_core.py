"""Known solutions for the vision building blocks: arc length, resampling, edges of a rendered band."""

from __future__ import annotations

import numpy as np
import pytest

from crest.vision import chord_length, coverage, edges, resample_even, smooth_curve
from crest.vision._profile import DT, paint_direction, profiles


def test_arc_length_of_a_circle():
    # a quarter circle of radius 300 px from noisy-free samples every 3 px: arc length = pi/2 * R
    R = 300.0
    phi = np.linspace(0, np.pi / 2, 158)
    p = np.stack([R * np.cos(phi), R * np.sin(phi)], axis=1)
    lam = chord_length(p)
    curve = smooth_curve(p, lam, 0.0, lam[-1], 12.0)
    s, q = resample_even(curve, 0.0, lam[-1], 10.0)
    # cubic B-spline with 12 px knots on R = 300 px: relative error ~ (h/R)^4 / 384 ~ 1e-8; 1e-6 R is generous
    assert s[-1] == pytest.approx(np.pi / 2 * R, abs=1e-6 * R)
    assert len(s) == round(s[-1] / 10.0) + 1
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), R, atol=1e-4)
    np.testing.assert_allclose(q[0], p[0], atol=1e-6)
    np.testing.assert_allclose(q[-1], p[-1], atol=1e-6)
    np.testing.assert_allclose(np.diff(s), s[-1] / (len(s) - 1), rtol=1e-12)


def test_smoothing_spline_reduces_noise_and_extends_to_the_ends():
    rng = np.random.default_rng(1)
    x = np.arange(2.0, 400.0, 3.0)
    p = np.stack([x, 0.001 * x**2 + rng.normal(0, 0.2, x.size)], axis=1)
    curve = smooth_curve(p, x, 0.0, 402.0, 12.0)  # parameter = x here
    err = curve(x)[:, 1] - 0.001 * x**2
    # 4 samples per knot interval, 4 coefficients per 12 px: noise reduced ~ sqrt(4/... ) -> well below 0.2
    assert np.std(err) < 0.12
    assert abs(curve(0.0)[1]) < 0.3  # extrapolation to the base over 2 px stays on the parabola


def _band_image(offset, angle_deg, width=9.33, shade=True):
    """An anti-aliased straight band (16x16 supersampled) of known centre line, with a cylinder-like
    asymmetric shading and a specular stripe, on a board-coloured background."""
    H, W, S = 80, 120, 16
    th = np.deg2rad(angle_deg)
    tau = np.array([np.cos(th), -np.sin(th)])
    nu = np.array([-tau[1], tau[0]])
    c0 = np.array([60.0, 40.0]) + offset * nu
    ys, xs = np.mgrid[0:H * S, 0:W * S]
    qx, qy = (xs + 0.5) / S - 0.5, (ys + 0.5) / S - 0.5
    cross = (qx - c0[0]) * nu[0] + (qy - c0[1]) * nu[1]
    inside = np.abs(cross) <= width / 2
    c = np.clip(cross / (width / 2), -1, 1)
    lam = np.clip(0.35 * c + 0.94 * np.sqrt(1 - c**2), 0, 1) if shade else np.ones_like(c)
    spec = np.clip(0.2 * c + 0.98 * np.sqrt(1 - c**2), 0, 1) ** 30 if shade else np.zeros_like(c)
    paint = np.array([45.0, 165.0, 60.0])
    col = paint * (0.38 + 0.62 * lam[..., None]) + 0.45 * spec[..., None] * (255 - paint)
    board = np.array([110.0, 150.0, 190.0])
    img = np.where(inside[..., None], col, board)
    img = img.reshape(H, S, W, S, 3).mean(axis=(1, 3))
    return np.clip(np.round(img), 0, 255).astype(np.uint8), c0, tau


@pytest.mark.parametrize("offset", [0.0, 0.25, 0.5, 0.37])
@pytest.mark.parametrize("angle", [0.0, 17.0, 45.0])
def test_edges_of_a_shaded_band(offset, angle):
    img, c0, tau = _band_image(offset, angle)
    # sections along the band, centred on the nominal (offset-free) line
    u = np.arange(-20.0, 21.0, 3.0)
    centres = c0[None, :] - offset * np.array([-tau[1], tau[0]])[None, :] + u[:, None] * tau[None, :]
    tangents = np.broadcast_to(tau, centres.shape).copy()
    half = 9.33 / 2
    lo = half + 2.5
    t = np.arange(-np.ceil((lo + 1.5) / DT), np.ceil((lo + 1.5) / DT) + 1) * DT
    prof = profiles(img, centres, tangents, t, np.array([-1.0, 0.0, 1.0]))
    a = coverage(prof, t, lo, paint_direction(prof, t, half))
    e = edges(a, t, half)
    # the shading is asymmetric (a greenness-weighted centroid is off by 0.3 px here); coverage is not.
    # 0.05 px (0.0075 mm at 0.15 mm/px): the specular stripe's tail (~8 grey levels of white 2.6 px
    # from the middle) reaches the inner end of the bright edge's zone; plus bilinear sampling of
    # pixel-area coverage on oblique edges and uint8 rounding
    np.testing.assert_allclose(e.centre, offset, atol=0.05)
    np.testing.assert_allclose(e.width, 9.33, atol=0.06)


def test_unmixing_recovers_coverage_whatever_the_shading():
    from crest.vision._profile import unmix_weights

    rng = np.random.default_rng(3)
    bg = rng.uniform(20, 230, (50, 3))
    paint = np.array([45.0, 165.0, 60.0])
    paint /= np.linalg.norm(paint)
    beta, gamma = rng.uniform(0, 1, 50), rng.uniform(10, 250, 50)  # gamma: any shading of the paint
    px = beta[:, None] * bg + gamma[:, None] * paint[None, :]
    w = unmix_weights(bg, paint)
    np.testing.assert_allclose(np.einsum("nc,nc->n", w, px), beta, atol=1e-9)  # exact algebra


def test_lazy_mask_equals_the_full_frame_mask():
    from crest.vision import LazyMask, clean_mask, hsv_mask

    rng = np.random.default_rng(0)
    # about half of the pixels in the HSV box, at random: the morphology has work everywhere
    green = rng.uniform(0, 1, (300, 410)) < 0.5
    img = np.where(green[..., None], np.array([45, 165, 60], np.uint8), np.array([110, 150, 190], np.uint8))
    img[100:140, 50:400] = (45, 165, 60)
    full = clean_mask(hsv_mask(img, (35, 60, 40), (90, 255, 255)))
    lazy = LazyMask(img, (35, 60, 40), (90, 255, 255))
    m, (ox, oy) = lazy.crop(30, 90, 380, 290)
    assert (ox, oy) == (30, 90)
    # the 4-px apron makes each tile's 3x3 opening + closing identical to the full frame's
    np.testing.assert_array_equal(m, full[90:290, 30:380])
