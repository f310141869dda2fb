"""Where the rod leaves its clamp in an image: a proposal for ``[camera] base_px``.  No I/O here.

The rod's mask (the segmenter's HSV box) is searched in a window around the configured base
pixel; the rod-like connected component nearest to it is the rod.  Along the configured base
direction ``tau``, the rod's end on the clamp's side is the first position ``u`` (from behind)
at which the mask spans at least half the rod's width across; the proposal is that position,
centred across the rod (the median of the mask there, over two rod widths past the end).  The
mask is binary per pixel, so the proposal is good to about a pixel: it is meant to catch a base
pixel several pixels off (inside the rod, in the clamp, beside the rod), not to replace a
base pixel set on the image.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ._threshold import LazyMask


@dataclass(frozen=True)
class BaseProposal:
    px: np.ndarray  # (2,) proposed base pixel (column, row)
    offset_px: float  # distance from the configured base pixel [px]
    along_px: float  # signed: + the proposal lies ahead of the configured pixel (towards the tip)
    across_px: float  # signed, across the rod: along (-tau_row, tau_col), the base direction turned 90 deg clockwise on screen
    clamp_contrast: float  # grey behind the end / grey of the board beside it (< 1: a darker clamp)


def propose_base(bgr, base_px, direction_deg: float, width_px: float, hsv_low, hsv_high, reach_px: float | None = None) -> BaseProposal | None:
    """The rod's end on the clamp's side near ``base_px`` in ``bgr`` (H, W, 3) uint8; None when no rod is found.

    ``direction_deg``: the on-screen base direction (counter-clockwise from +column), ``width_px``
    the rod's expected width; the search window reaches ``reach_px`` (default ``max(100, 8 width)``)
    from ``base_px``.
    """
    base = np.asarray(base_px, float)
    reach = float(reach_px or max(100.0, 8.0 * width_px))
    x0, y0 = int(np.floor(base[0] - reach)), int(np.floor(base[1] - reach))
    x1, y1 = int(np.ceil(base[0] + reach)) + 1, int(np.ceil(base[1] + reach)) + 1
    m, (ox, oy) = LazyMask(bgr, hsv_low, hsv_high).crop(x0, y0, x1, y1)
    if m.size == 0:
        return None
    n, lab, stats, _ = cv2.connectedComponentsWithStats((m > 127).astype(np.uint8), connectivity=8)
    th = np.deg2rad(direction_deg)
    tau = np.array([np.cos(th), -np.sin(th)])
    nu = np.array([-tau[1], tau[0]])
    best, best_d = None, np.inf
    for k in range(1, n):
        if stats[k, cv2.CC_STAT_AREA] < 3.0 * width_px**2:  # smaller than a few rod widths of rod
            continue
        ys, xs = np.nonzero(lab == k)
        p = np.stack([xs + ox, ys + oy], axis=1).astype(float)
        d = float(np.min(np.linalg.norm(p - base, axis=1)))
        if d < best_d:
            best, best_d = p, d
    if best is None:
        return None
    rel = best - base
    u, t = rel @ tau, rel @ nu
    # across-rod position: the median over the rod's first stretch, used to count pixels near the axis
    order = np.sort(u)
    u_lo = order[0]
    near = (u >= u_lo) & (u <= u_lo + 4.0 * width_px)
    t_c = float(np.median(t[near]))
    on_axis = np.abs(t - t_c) <= width_px
    bins = np.arange(np.floor(u_lo), np.floor(u_lo) + 4.0 * width_px + 1.0)
    counts = np.array([np.count_nonzero(on_axis & (u >= b) & (u < b + 1.0)) for b in bins])
    full = np.nonzero(counts >= 0.5 * width_px)[0]
    if full.size == 0:
        return None
    u_end = float(bins[full[0]])  # the first pixel on the rod at least half covered: the end
    past = on_axis & (u >= u_end) & (u <= u_end + 2.0 * width_px)
    t_c = float(np.median(t[past]))
    px = base + u_end * tau + t_c * nu
    h, w = bgr.shape[:2]
    if not (3.0 <= px[0] <= w - 4.0 and 3.0 <= px[1] <= h - 4.0):  # the rod runs off the image: no end there
        return None
    grey = bgr.mean(axis=2) if bgr.ndim == 3 else bgr

    def mean_grey(pts):
        pts = np.round(pts).astype(int)
        ok = (pts[:, 0] >= 0) & (pts[:, 1] >= 0) & (pts[:, 0] < grey.shape[1]) & (pts[:, 1] < grey.shape[0])
        return float(np.mean(grey[pts[ok, 1], pts[ok, 0]])) if ok.any() else np.nan

    behind = mean_grey(px + np.arange(-12.0, -3.0)[:, None] * tau)
    beside = mean_grey(px + 3.0 * width_px * nu + np.arange(3.0, 12.0)[:, None] * tau)
    return BaseProposal(px=px, offset_px=float(np.hypot(u_end, t_c)), along_px=u_end, across_px=t_c, clamp_contrast=behind / beside if beside > 0 else np.nan)
