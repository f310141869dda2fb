"""Photo-like renders of a green-painted rod on a pegboard (for ``crest simulate``).

The rod is drawn analytically: each pixel near the centreline is split into
3x3 sub-samples whose distance to the (densely sampled) true centreline decides
coverage, so the edge is anti-aliased and the rod is exactly the true diameter
wide.  Shading follows a cylinder lit from one side with a soft specular
stripe; the scene has a pegboard with holes, the clamp, white pegs touching
the rod where they push, uneven lighting and sensor noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from ..schemas import CameraConfig, pixel_from_base

WIDTH, HEIGHT = 1920, 1080
PAINT_BGR = np.array([45.0, 165.0, 60.0])
BOARD_BGR = np.array([110.0, 150.0, 190.0])
HOLE_BGR = np.array([38.0, 40.0, 45.0])
PEG_BGR = np.array([215.0, 218.0, 222.0])
CLAMP_BGR = np.array([70.0, 70.0, 75.0])
_SHIFT = 4  # cv2 fixed-point sub-pixel bits


@dataclass(frozen=True)
class RenderOptions:
    """Image degradations.  Defaults look like a decent lab photo."""

    noise: float = 3.0  # sensor noise, grey levels (1 sigma)
    blur_px: float = 0.0  # Gaussian blur sigma [px] (focus)
    light_gradient: float = 0.35  # peak-to-peak relative illumination change across the frame
    hole_pitch_mm: float = 25.4
    hole_radius_mm: float = 3.0
    peg_radius_mm: float = 3.2
    distractor: bool = False  # a green object well away from the rod
    jpeg_quality: int | None = None  # None = lossless PNG
    glints: int = 0  # specular gaps: near-white glare patches across the rod (0 = none)
    glint_px: float = 4.0  # length of each glare patch along the rod [px]
    supersample: int = 3  # rod coverage from n x n sub-samples per pixel (3: edges quantised to 1/3 px)


def _fp(pt):
    return tuple(int(round(v * (1 << _SHIFT))) for v in pt)


def _background(cam: CameraConfig, opt: RenderOptions, rng) -> np.ndarray:
    img = np.empty((HEIGHT, WIDTH, 3), np.float32)
    img[:] = BOARD_BGR
    # low-frequency texture of the board
    tex = cv2.resize(rng.normal(0, 1, (HEIGHT // 40 + 2, WIDTH // 40 + 2)).astype(np.float32), (WIDTH, HEIGHT), interpolation=cv2.INTER_CUBIC)
    img *= (1.0 + 0.03 * tex)[..., None]
    pitch = opt.hole_pitch_mm / cam.mm_per_px
    rad = opt.hole_radius_mm / cam.mm_per_px
    ox, oy = rng.uniform(0, pitch, 2)
    for cy in np.arange(oy, HEIGHT + pitch, pitch):
        for cx in np.arange(ox, WIDTH + pitch, pitch):
            cv2.circle(img, _fp((cx, cy)), int(round(rad * (1 << _SHIFT))), HOLE_BGR.tolist(), -1, cv2.LINE_AA, _SHIFT)
    return img


def _clamp(img, cam: CameraConfig):
    corners_m = np.array([[-8, 0, -30], [8, 0, -30], [8, 0, -0.0], [-8, 0, -0.0]]) * 1e-3
    px = pixel_from_base(cam, corners_m)
    cv2.fillConvexPoly(img, np.array([_fp(p) for p in px], np.int32), CLAMP_BGR.tolist(), cv2.LINE_AA, _SHIFT)


def _disc(img, centre_px, radius_px, colour):
    cv2.circle(img, _fp(centre_px), int(round(radius_px * (1 << _SHIFT))), (colour * 0.8).tolist(), -1, cv2.LINE_AA, _SHIFT)
    cv2.circle(img, _fp(centre_px), int(round(0.85 * radius_px * (1 << _SHIFT))), colour.tolist(), -1, cv2.LINE_AA, _SHIFT)


def _rod(img, cam: CameraConfig, centre_px: np.ndarray, radius_px: float, ss: int = 3):
    """Composite the anti-aliased, shaded rod whose centreline is ``centre_px`` (M, 2); ``ss`` x ``ss`` sub-samples per pixel."""
    band = np.zeros((HEIGHT, WIDTH), np.uint8)
    pts = np.round(centre_px * (1 << _SHIFT)).astype(np.int32)
    cv2.polylines(band, [pts], False, 255, int(np.ceil(2 * radius_px + 6)), cv2.LINE_8, _SHIFT)
    rows, cols = np.nonzero(band)
    if rows.size == 0:
        return
    tree = cKDTree(centre_px)
    sub = (np.arange(ss) + 0.5) / ss - 0.5
    su, sv = np.meshgrid(sub, sub)
    # pixel (col, row) covers [col-0.5, col+0.5]; sub-sample positions
    qx = cols[:, None] + su.ravel()[None, :]
    qy = rows[:, None] + sv.ravel()[None, :]
    q = np.stack([qx.ravel(), qy.ravel()], axis=1)
    d, i = tree.query(q)
    tang = np.gradient(centre_px, axis=0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    rel = q - centre_px[i]
    along = np.einsum("ij,ij->i", rel, tang[i])
    cross = rel[:, 0] * tang[i, 1] - rel[:, 1] * tang[i, 0]
    last = len(centre_px) - 1
    outside_end = ((i == 0) & (along < 0)) | ((i == last) & (along > 0))
    inside = (np.abs(cross) <= radius_px) & ~outside_end
    composite_rod(img, rows, cols, inside, np.clip(cross / radius_px, -1, 1), ss)


def composite_rod(img, rows, cols, inside, c, ss: int):
    """Blend the shaded rod into ``img`` at pixels ``(rows, cols)``: ``inside`` (n ss^2,) says which
    of each pixel's ``ss`` x ``ss`` sub-samples are on the rod, ``c`` (n ss^2,) their position across
    it (-1 to 1, for the cylinder's shading and specular stripe)."""
    nz = np.sqrt(1 - c**2)
    light = np.array([0.35, 0.94])
    lam = np.clip(c * light[0] + nz * light[1], 0, 1)
    spec = np.clip(c * 0.2 + nz * 0.98, 0, 1) ** 30
    col = PAINT_BGR[None, :] * (0.38 + 0.62 * lam[:, None]) + 0.45 * spec[:, None] * (255 - PAINT_BGR[None, :])
    inside = inside.reshape(-1, ss * ss)
    cov = inside.mean(axis=1)
    colr = (col.reshape(-1, ss * ss, 3) * inside[..., None]).sum(axis=1) / np.maximum(inside.sum(axis=1), 1)[:, None]
    sel = cov > 0
    r, cc = rows[sel], cols[sel]
    a = cov[sel, None].astype(np.float32)
    img[r, cc] = img[r, cc] * (1 - a) + colr[sel].astype(np.float32) * a


def _glints(img, centre_px: np.ndarray, width_px: float, opt: RenderOptions, rng):
    """Near-white glare patches ``opt.glint_px`` long across the rod (specular gaps in the paint)."""
    m = len(centre_px)
    for j in rng.uniform(0.1, 0.9, opt.glints):
        i = int(j * (m - 1))
        t = centre_px[min(i + 1, m - 1)] - centre_px[max(i - 1, 0)]
        t = t / np.linalg.norm(t)
        n = np.array([-t[1], t[0]])
        c = centre_px[i]
        a, b = 0.5 * opt.glint_px * t, 0.5 * width_px * n
        quad = [c - a - b, c + a - b, c + a + b, c - a + b]
        cv2.fillConvexPoly(img, np.array([_fp(q) for q in quad], np.int32), (240.0, 242.0, 245.0), cv2.LINE_AA, _SHIFT)


def render_rod_image(
    cam: CameraConfig,
    diameter: float,
    centreline: np.ndarray,
    pegs: list[tuple[np.ndarray, float]] = (),
    options: RenderOptions = RenderOptions(),
    seed: int = 0,
) -> np.ndarray:
    """BGR uint8 image (1080, 1920, 3) of a rod.

    ``centreline``: (M, 3) base-frame points [m], spaced well below a pixel
    (e.g. 0.02 mm); ``pegs``: (centre (3,) [m], radius [m]) discs.
    """
    rng = np.random.default_rng(seed)
    img = _background(cam, options, rng)
    _clamp(img, cam)
    k = 1e3 / cam.mm_per_px
    for centre, radius in pegs:
        _disc(img, pixel_from_base(cam, centre), radius * k, PEG_BGR)
    if options.distractor:
        # a green marker cap in the top-right quarter, far from a base at the left
        _disc(img, np.array([0.85 * WIDTH, 0.2 * HEIGHT]), 40.0, PAINT_BGR)
    _rod(img, cam, pixel_from_base(cam, centreline), 0.5 * diameter * k, options.supersample)
    if options.glints > 0:
        _glints(img, pixel_from_base(cam, centreline), diameter * k, options, rng)
    return finish(img, options, rng)


def finish(img, options: RenderOptions, rng) -> np.ndarray:
    """Uneven lighting, blur and sensor noise of ``options`` on a float image; 8-bit result."""
    HEIGHT, WIDTH = img.shape[:2]
    # uneven lighting: a linear gradient plus vignette
    xx = np.arange(WIDTH, dtype=np.float32)[None, :]
    yy = np.arange(HEIGHT, dtype=np.float32)[:, None]
    g = options.light_gradient
    illum = ((1.0 - g / 2) + g * (xx / WIDTH * 0.7)) + g * (1 - yy / HEIGHT) * 0.3
    illum *= 1.0 - 0.15 * (((xx - WIDTH / 2) ** 2 + (yy - HEIGHT / 2) ** 2) / (WIDTH / 2) ** 2)
    img *= illum[..., None]
    if options.blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), options.blur_px)
    if options.noise > 0:
        img += rng.normal(0.0, options.noise, img.shape).astype(np.float32)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def encode_image(img: np.ndarray, options: RenderOptions) -> tuple[bytes, str]:
    """``(bytes, extension)``: PNG, or JPEG at ``options.jpeg_quality``."""
    if options.jpeg_quality is not None:
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(options.jpeg_quality)])
        ext = ".jpg"
    else:
        ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 3])
        ext = ".png"
    if not ok:
        raise RuntimeError("image encoding failed")
    return buf.tobytes(), ext
