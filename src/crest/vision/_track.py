"""Sliding-window centroid tracker (dissertation ch. 3.2.1).

A window of pixels starts at the base and moves along the approximate tangent:
at each step the centroid of the rod pixels in the window is a shape point and
the window advances a fixed distance toward it, until the rod ends.  The
window is a rectangle aligned with the current tangent (``step`` long, two rod
widths across), so rod pixels near but not on the path do not pull it.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ._threshold import LazyMask


class SegmentError(ValueError):
    """The rod cannot be segmented in this image (the message says why, in one line)."""


@dataclass
class Track:
    """Coarse window centroids, pixel ``(column, row)``, base end first."""

    points: np.ndarray  # (M, 2) window centroids
    windows: np.ndarray  # (M, 2) centres of the windows that produced them
    end: str  # "tip" (rod ended inside the image) or "frame" (it ran off the image)
    frame_exit: np.ndarray | None = None  # (2,) last window centre when end == "frame"


def _window(mask: LazyMask, q, tau, half_len, half_wid):
    """Mask weight and centroid in the oriented window centred at ``q``.

    ``inside``: the window's axis (``q +- half_len tau``) lies in the image, so a
    rod running close to and along the border is still followed.

    The window is resampled on a grid aligned with ``tau`` (1 px, bilinear, so
    the weights are the mask's coverage of each sample) and its centroid taken
    from the image moments.
    """
    rx = abs(tau[0]) * half_len + abs(tau[1]) * half_wid
    ry = abs(tau[1]) * half_len + abs(tau[0]) * half_wid
    x0, y0 = int(np.floor(q[0] - rx)) - 1, int(np.floor(q[1] - ry)) - 1
    x1, y1 = int(np.ceil(q[0] + rx)) + 2, int(np.ceil(q[1] + ry)) + 2
    h, w = mask.shape
    ends = (q - half_len * tau, q + half_len * tau)
    inside = all(0.0 <= e[0] <= w - 1 and 0.0 <= e[1] <= h - 1 for e in ends)
    m, (ox, oy) = mask.crop(x0, y0, x1, y1)
    if m.size == 0:
        return 0.0, None, inside
    nu_ = int(np.floor(half_len)) * 2 + 1
    nt_ = int(np.floor(half_wid)) * 2 + 1
    # affine map window (i along, j across) -> crop pixel: p = q + (i - cu) tau + (j - ct) nu
    cu, ct = (nu_ - 1) / 2, (nt_ - 1) / 2
    nu = np.array([-tau[1], tau[0]])
    A = np.array(
        [
            [tau[0], nu[0], q[0] - ox - cu * tau[0] - ct * nu[0]],
            [tau[1], nu[1], q[1] - oy - cu * tau[1] - ct * nu[1]],
        ]
    )
    win = cv2.warpAffine(m, A, (nu_, nt_), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    mo = cv2.moments(win)
    if mo["m00"] <= 0:
        return 0.0, None, inside
    n = mo["m00"] / 255.0
    i, j = mo["m10"] / mo["m00"] - cu, mo["m01"] / mo["m00"] - ct
    return float(n), q + i * tau + j * nu, inside


def _reaches_border(mask: LazyMask, p, tau, reach, width_px) -> bool:
    """Whether the rod, followed from ``p`` along ``tau``, is still there where that line leaves the
    image: any mask pixel across the line (within a rod width) in the last pixel before the border."""
    h, w = mask.shape
    u = np.arange(0.0, reach + 1.0, 0.25)
    line = p[None, :] + u[:, None] * tau[None, :]
    ok = (line[:, 0] >= 0) & (line[:, 0] <= w - 1) & (line[:, 1] >= 0) & (line[:, 1] <= h - 1)
    if ok.all() or not ok[0]:
        return False
    last = line[np.argmin(ok) - 1]  # last point of the line inside the image
    nu = np.array([-tau[1], tau[0]])
    across = last[None, :] + np.arange(-width_px, width_px + 0.25, 0.5)[:, None] * nu[None, :]
    xs, ys = np.round(across[:, 0]).astype(int), np.round(across[:, 1]).astype(int)
    keep = (xs >= 0) & (xs < w) & (ys >= 0) & (ys < h)
    m, (ox, oy) = mask.crop(int(xs[keep].min()), int(ys[keep].min()), int(xs[keep].max()) + 1, int(ys[keep].max()) + 1)
    return bool(m[ys[keep] - oy, xs[keep] - ox].any())


def track_rod(
    mask: LazyMask,
    base_px,
    direction,
    width_px: float,
    step_px: float,
    max_length_px: float,
    max_gap_px: float | None = None,
) -> Track:
    """Follow the rod from ``base_px`` heading ``direction`` (unit (2,), image coordinates).

    ``width_px``: expected rod width; ``step_px``: window advance; the track is
    abandoned beyond ``max_length_px``.  Gaps in the mask (glare, a peg's
    shadow) up to ``max_gap_px`` (default 3 rod widths) are bridged along the
    current tangent.  Raises :class:`SegmentError` when no rod is at the base.
    """
    p = np.asarray(base_px, float)
    tau = np.asarray(direction, float) / np.linalg.norm(direction)
    half_len = 0.5 * step_px
    half_wid = max(width_px, 3.0)
    full = 2 * half_len * width_px  # mask pixels of a window fully on the rod
    gap = 3 * width_px if max_gap_px is None else max_gap_px
    q = p + (half_len + 1.0) * tau
    n, c, inside = _window(mask, q, tau, half_len, half_wid)
    if n < 0.5 * full:
        raise SegmentError(
            f"no rod at the base pixel ({p[0]:.1f}, {p[1]:.1f}): {n / full:.0%} of the first window is rod-coloured "
            "(check [camera] base_px, base_direction_deg and the [segment] HSV range)"
        )
    pts, wins = [c], [q]
    p = c
    max_steps = int(1.3 * max_length_px / step_px) + 5
    for _ in range(max_steps):
        q = p + step_px * tau
        n, c, inside = _window(mask, q, tau, half_len, half_wid)
        if not inside:
            if _reaches_border(mask, p, tau, step_px + half_len, width_px):
                return Track(np.array(pts), np.array(wins), "frame", q)
            return Track(np.array(pts), np.array(wins), "tip")
        if n < 0.5 * full:
            # a gap or the tip: look further along the tangent
            found = False
            k = 1
            while k * step_px <= gap + half_len:
                q2 = q + k * step_px * tau
                n2, c2, inside2 = _window(mask, q2, tau, half_len, half_wid)
                if not inside2:
                    break
                if n2 >= 0.5 * full:
                    q, n, c, found = q2, n2, c2, True
                    break
                k += 1
            if not found:
                return Track(np.array(pts), np.array(wins), "tip")
        d = c - p
        nd = np.linalg.norm(d)
        if nd < 0.25 * step_px:
            return Track(np.array(pts), np.array(wins), "tip")
        tau = d / nd
        pts.append(c)
        wins.append(q)
        p = c
    raise SegmentError(f"cannot follow the rod: the track is longer than 1.3 times the rod length ({max_length_px:.0f} px)")
