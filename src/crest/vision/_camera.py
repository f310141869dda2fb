"""A real camera: pinhole with OpenCV lens distortion, and the rod plane's homography.  No I/O here.

Pixels are ``(column, row)`` of the image *as taken* (distorted).  The lens maps
them to *ideal* pixels (those of a distortion-free pinhole with the same camera
matrix ``K``); the plane homography ``H`` maps ideal pixels to millimetres on a
chessboard lying in the rod's plane.  :class:`PlaneCamera` adds the contract's
base frame (``base_px`` and the on-screen ``base_direction_deg``, as in contract
1) and maps image pixels to base-frame points and back.

The distortion model is OpenCV's (``k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4]]]``):
radial (rational), tangential and thin prism.  Undistortion is Newton's method on
the analytic Jacobian, exact to ~1e-12 px (``cv2.undistortPoints``' fixed point
with its default 5 iterations is off by up to 0.1 px at the corners of a
k1 = -0.15 lens).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: distortion vector lengths OpenCV writes (4, 5, 8, 12; the 14-term tilted sensor is not supported)
DIST_LENGTHS = (0, 4, 5, 8, 12)


def _pad(dist) -> np.ndarray:
    d = np.zeros(12)
    v = np.asarray(dist, float).ravel()
    d[: v.size] = v
    return d


def distort_normalized(x, y, dist, jacobian: bool = False):
    """OpenCV's lens model on normalized coordinates ``(x, y)``: ``(xd, yd)`` [, their 2x2 Jacobian]."""
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = _pad(dist)
    r2 = x * x + y * y
    num = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    den = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6))
    R = num / den
    xd = x * R + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) + r2 * (s1 + s2 * r2)
    yd = y * R + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y + r2 * (s3 + s4 * r2)
    if not jacobian:
        return xd, yd
    dnum = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    dden = k4 + r2 * (2.0 * k5 + 3.0 * k6 * r2)
    dR = (dnum * den - num * dden) / (den * den)  # d R / d r2
    px_ = s1 + 2.0 * s2 * r2
    py_ = s3 + 2.0 * s4 * r2
    a = R + 2.0 * x * x * dR + 2.0 * p1 * y + 6.0 * p2 * x + 2.0 * x * px_
    b = 2.0 * x * y * dR + 2.0 * p1 * x + 2.0 * p2 * y + 2.0 * y * px_
    c = 2.0 * x * y * dR + 2.0 * p1 * x + 2.0 * p2 * y + 2.0 * x * py_
    d = R + 2.0 * y * y * dR + 6.0 * p1 * y + 2.0 * p2 * x + 2.0 * y * py_
    return xd, yd, (a, b, c, d)


def undistort_normalized(xd, yd, dist, iterations: int = 30, tol: float = 1e-15):
    """Inverse of :func:`distort_normalized` (Newton's method, vectorised)."""
    xd, yd = np.asarray(xd, float), np.asarray(yd, float)
    if not np.any(_pad(dist)):
        return xd.copy(), yd.copy()
    x, y = xd.copy(), yd.copy()
    for _ in range(iterations):
        fx, fy, (a, b, c, d) = distort_normalized(x, y, dist, jacobian=True)
        ex, ey = fx - xd, fy - yd
        det = a * d - b * c
        det = np.where(np.abs(det) > 1e-12, det, 1e-12)
        dx = (d * ex - b * ey) / det
        dy = (a * ey - c * ex) / det
        x -= dx
        y -= dy
        if float(np.max(np.abs(dx) + np.abs(dy), initial=0.0)) < tol:
            break
    return x, y


@dataclass(frozen=True)
class Lens:
    """Camera matrix ``K`` (3, 3) and OpenCV distortion coefficients ``dist``."""

    K: np.ndarray
    dist: np.ndarray

    @classmethod
    def ideal(cls) -> "Lens":
        """No distortion: ideal pixels are the image's pixels."""
        return cls(np.eye(3), np.zeros(5))

    @property
    def distortion_free(self) -> bool:
        return not np.any(self.dist)

    def normalized(self, px):
        """Image pixels (..., 2) -> undistorted normalized coordinates (..., 2) (the ray ``(x, y, 1)``)."""
        px = np.asarray(px, float)
        K = self.K
        yd = (px[..., 1] - K[1, 2]) / K[1, 1]
        xd = (px[..., 0] - K[0, 2] - K[0, 1] * yd) / K[0, 0]
        x, y = undistort_normalized(xd, yd, self.dist)
        return np.stack([x, y], axis=-1)

    def pixel_of_normalized(self, xy):
        """Normalized coordinates (..., 2) -> image pixels (..., 2), through the lens."""
        xy = np.asarray(xy, float)
        xd, yd = distort_normalized(xy[..., 0], xy[..., 1], self.dist)
        K = self.K
        return np.stack([K[0, 0] * xd + K[0, 1] * yd + K[0, 2], K[1, 1] * yd + K[1, 2]], axis=-1)

    def project(self, P):
        """Camera-frame points (..., 3) (``z`` forward) -> image pixels (..., 2)."""
        P = np.asarray(P, float)
        return self.pixel_of_normalized(P[..., :2] / P[..., 2:3])

    def ideal_from_pixel(self, px):
        """Image pixels -> ideal (distortion-free) pixels with the same ``K``."""
        if self.distortion_free:
            return np.asarray(px, float).copy()
        xy = self.normalized(px)
        K = self.K
        return np.stack([K[0, 0] * xy[..., 0] + K[0, 1] * xy[..., 1] + K[0, 2], K[1, 1] * xy[..., 1] + K[1, 2]], axis=-1)

    def pixel_from_ideal(self, q):
        """Ideal pixels -> image pixels."""
        if self.distortion_free:
            return np.asarray(q, float).copy()
        q = np.asarray(q, float)
        K = self.K
        y = (q[..., 1] - K[1, 2]) / K[1, 1]
        x = (q[..., 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
        return self.pixel_of_normalized(np.stack([x, y], axis=-1))


def apply_homography(H, pts):
    """``H`` (3, 3) applied to points (..., 2)."""
    pts = np.asarray(pts, float)
    w = pts[..., 0:1] * H[2, 0] + pts[..., 1:2] * H[2, 1] + H[2, 2]
    x = pts[..., 0:1] * H[0, 0] + pts[..., 1:2] * H[0, 1] + H[0, 2]
    y = pts[..., 0:1] * H[1, 0] + pts[..., 1:2] * H[1, 1] + H[1, 2]
    return np.concatenate([x / w, y / w], axis=-1)


def board_points(inner, square: float = 1.0) -> np.ndarray:
    """Chessboard inner corners (N, 2) in OpenCV's order (row by row) for ``inner = (per row, per column)``."""
    cols, rows = int(inner[0]), int(inner[1])
    j, i = np.mgrid[0:rows, 0:cols]
    return np.stack([i.ravel(), j.ravel()], axis=1).astype(float) * square


@dataclass(frozen=True)
class PlaneCamera:
    """Image pixels <-> the base frame, through a lens and the rod plane's homography.

    ``H`` maps ideal pixels to millimetres on the plane board; ``base_px`` and
    ``base_direction_deg`` are the contract's (in the image as taken).  The base
    frame: origin at the plane point of ``base_px``; ``z`` the plane direction
    of a step from ``base_px`` along ``base_direction_deg`` on screen; ``x`` the
    in-plane perpendicular on the side of the on-screen ``z`` turned 90 deg
    counter-clockwise; ``y = z x x``.
    """

    lens: Lens
    H: np.ndarray
    base_px: tuple
    base_direction_deg: float

    def __post_init__(self):
        Hinv = np.linalg.inv(self.H)
        object.__setattr__(self, "_Hinv", Hinv / Hinv[2, 2])
        b = np.asarray(self.base_px, float)
        th = np.deg2rad(self.base_direction_deg)
        dz = np.array([np.cos(th), -np.sin(th)])
        dx = np.array([-np.sin(th), -np.cos(th)])
        J = self.jacobian(b)
        ez = J @ dz
        ez /= np.linalg.norm(ez)
        ex = np.array([-ez[1], ez[0]])
        if ex @ (J @ dx) < 0:
            ex = -ex
        object.__setattr__(self, "_origin", self.plane_from_pixel(b))
        object.__setattr__(self, "_ex", ex)
        object.__setattr__(self, "_ez", ez)

    def plane_from_pixel(self, px):
        """Image pixels (..., 2) -> board millimetres (..., 2)."""
        return apply_homography(self.H, self.lens.ideal_from_pixel(px))

    def pixel_from_plane(self, q):
        """Board millimetres (..., 2) -> image pixels (..., 2)."""
        return self.lens.pixel_from_ideal(apply_homography(self._Hinv, q))

    def jacobian(self, px, h: float = 1e-3) -> np.ndarray:
        """``d(board mm) / d(image px)`` (2, 2) at one pixel (central differences)."""
        p = np.asarray(px, float)
        d = np.array([[h, 0.0], [-h, 0.0], [0.0, h], [0.0, -h]])
        q = self.plane_from_pixel(p[None, :] + d)
        return np.stack([(q[0] - q[1]) / (2 * h), (q[2] - q[3]) / (2 * h)], axis=1)

    def mm_per_px_at(self, px) -> float:
        """Local scale [mm/px] at an image pixel: the square root of the area ratio."""
        return float(np.sqrt(abs(np.linalg.det(self.jacobian(px)))))

    def anisotropy_at(self, px) -> float:
        """``1 - s_min / s_max`` of the local scale at ``px`` (0: the same mm/px in every direction)."""
        s = np.linalg.svd(self.jacobian(px), compute_uv=False)
        return float(1.0 - s[1] / s[0])

    def base_from_pixel(self, px) -> np.ndarray:
        """``(..., 3)`` base-frame points [m] (``y = 0``) of image pixels ``px`` (..., 2)."""
        q = self.plane_from_pixel(px) - self._origin
        x, z = q @ self._ex, q @ self._ez
        return np.stack([x, np.zeros_like(x), z], axis=-1) * 1e-3

    def pixel_from_base(self, p) -> np.ndarray:
        """``(..., 2)`` image pixels of base-frame points ``p`` (..., 3) [m]; ``y`` is ignored."""
        p = np.asarray(p, float) * 1e3
        q = self._origin + p[..., 0:1] * self._ex + p[..., 2:3] * self._ez
        return self.pixel_from_plane(q)


def frontal_homography(mm_per_px: float) -> np.ndarray:
    """``H`` of a frontal camera of scale ``mm_per_px`` (board axes along the screen's, rows down)."""
    return np.diag([mm_per_px, mm_per_px, 1.0])


# -- chessboards --------------------------------------------------------------------------------

#: at most this many pixels on the long side are searched for the board (then refined at full size)
_FIND_SIZE = 1000


def find_chessboard(grey: np.ndarray, inner):
    """Inner corners (N, 2) of a chessboard in an 8-bit grey image, sub-pixel; None when not found.

    The board is searched in a copy at most ``_FIND_SIZE`` px wide (``cv2.findChessboardCorners``
    is slow and no better on a large image), then every corner is refined on the full image
    (``cv2.cornerSubPix``, its window a third of the smallest square).
    """
    if grey.ndim == 3:
        grey = cv2.cvtColor(grey, cv2.COLOR_BGR2GRAY)
    h, w = grey.shape
    f = min(1.0, _FIND_SIZE / max(h, w))
    small = cv2.resize(grey, (round(w * f), round(h * f)), interpolation=cv2.INTER_AREA) if f < 1.0 else grey
    size = (int(inner[0]), int(inner[1]))
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    ok, c = cv2.findChessboardCorners(small, size, flags=flags)
    if not ok or c is None:
        return None
    c = c.reshape(-1, 2).astype(np.float64)
    c = (c + 0.5) / f - 0.5  # pixel centres of the small image -> full image
    g = c.reshape(size[1], size[0], 2)
    d = min(np.min(np.linalg.norm(np.diff(g, axis=1), axis=2)), np.min(np.linalg.norm(np.diff(g, axis=0), axis=2)))
    win = int(np.clip(d / 3.0, 2, 15))
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
    ref = cv2.cornerSubPix(grey, c.astype(np.float32).reshape(-1, 1, 2), (win, win), (-1, -1), crit)
    return ref.reshape(-1, 2).astype(np.float64)


@dataclass
class LensFit:
    lens: Lens
    rms_px: float  # reprojection RMS over all views
    view_rms_px: np.ndarray  # per view
    n_views: int
    n_corners: int
    std: np.ndarray | None = None  # 1-sigma of fx fy cx cy k1 k2 p1 p2 k3 ... (cv2.calibrateCameraExtended)
    n_skipped: int = 0  # views without a found board (left out)


def calibrate_lens(corners: list, inner, image_size, fix_k3: bool = True) -> LensFit:
    """``cv2.calibrateCamera`` from chessboard views (their corners (N, 2) each); unit squares.

    The square size does not matter for the lens (each view has its own pose).  ``k3`` is fixed
    at 0 by default: ten views do not determine it and a free ``k3`` trades off against ``k1, k2``.
    """
    obj = np.zeros((len(board_points(inner)), 3), np.float32)
    obj[:, :2] = board_points(inner)
    objs = [obj] * len(corners)
    imgs = [np.asarray(c, np.float32).reshape(-1, 1, 2) for c in corners]
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    rms, K, dist, rvecs, tvecs, std, _, _ = cv2.calibrateCameraExtended(objs, imgs, tuple(int(v) for v in image_size), None, None, flags=flags)
    per = []
    for o, c, r, t in zip(objs, imgs, rvecs, tvecs):
        p, _ = cv2.projectPoints(o, r, t, K, dist)
        per.append(float(np.sqrt(np.mean(np.sum((p.reshape(-1, 2) - c.reshape(-1, 2)) ** 2, axis=1)))))
    n = sum(len(c) for c in corners)
    return LensFit(Lens(np.asarray(K, float), np.asarray(dist, float).ravel()), float(rms), np.array(per), len(corners), n, np.asarray(std, float).ravel())


@dataclass
class PlaneFit:
    H: np.ndarray  # ideal px -> board mm
    rms_mm: float  # corner residual in the plane
    rms_px: float  # corner residual in the image (reprojected through H^-1 and the lens)
    n_corners: int


def plane_homography(lens: Lens, corners, inner, square_mm: float) -> PlaneFit:
    """Homography from ideal pixels to the board's millimetres, least squares over every corner."""
    corners = np.asarray(corners, float)
    ideal = lens.ideal_from_pixel(corners)
    mm = board_points(inner, square_mm)
    H, _ = cv2.findHomography(ideal, mm, 0)
    if H is None:
        raise ValueError("the plane board's corners do not determine a homography")
    H = H / H[2, 2]
    res_mm = apply_homography(H, ideal) - mm
    Hinv = np.linalg.inv(H)
    back = lens.pixel_from_ideal(apply_homography(Hinv / Hinv[2, 2], mm))
    res_px = back - corners
    return PlaneFit(
        H=H,
        rms_mm=float(np.sqrt(np.mean(np.sum(res_mm**2, axis=1)))),
        rms_px=float(np.sqrt(np.mean(np.sum(res_px**2, axis=1)))),
        n_corners=len(corners),
    )


def plane_tilt_deg(H, K=None, image_size=None) -> float:
    """Angle [deg] between the rod plane's normal and the optical axis, from ``H`` (ideal px -> mm).

    ``H^-1 = K [r1 r2 t]`` up to scale.  With ``K`` unknown (no lens given) the principal point is
    taken at the image centre and the pixels square, and the focal length follows from
    ``r1 . r2 = 0`` and ``|r1| = |r2|`` (least squares); a frontal plane gives 0.
    """
    G = np.linalg.inv(np.asarray(H, float))
    if K is None:
        w, h = image_size
        T = np.array([[1.0, 0.0, -(w - 1) / 2], [0.0, 1.0, -(h - 1) / 2], [0.0, 0.0, 1.0]])
        g = T @ G
        g1, g2 = g[:, 0], g[:, 1]
        a = np.array([g1[2] * g2[2], g2[2] ** 2 - g1[2] ** 2])  # coefficients of f^2
        rhs = np.array([-(g1[0] * g2[0] + g1[1] * g2[1]), g1[0] ** 2 + g1[1] ** 2 - g2[0] ** 2 - g2[1] ** 2])
        scale2 = max(g1[0] ** 2 + g1[1] ** 2, g2[0] ** 2 + g2[1] ** 2)
        if float(a @ a) * scale2 < 1e-18 * float(rhs @ rhs + 1e-300):
            return 0.0
        f2 = float(a @ rhs / (a @ a))
        if not f2 > 0:
            return 0.0
        Kinv = np.diag([1 / np.sqrt(f2), 1 / np.sqrt(f2), 1.0])
        r = Kinv @ g
    else:
        r = np.linalg.inv(np.asarray(K, float)) @ G
    r1, r2 = r[:, 0] / np.linalg.norm(r[:, 0]), r[:, 1] / np.linalg.norm(r[:, 1])
    n = np.cross(r1, r2)
    return float(np.degrees(np.arccos(np.clip(abs(n[2]) / np.linalg.norm(n), 0.0, 1.0))))
