"""Sub-pixel cross-sections of the rod: coverage by colour unmixing, edges by the area method.

Along the normal of each section the image is sampled bilinearly.  Each sample
is unmixed as ``pixel = beta * background + gamma * paint`` (least squares in
BGR, the background measured just outside that side of the rod, ``paint`` the
rod's colour direction), so ``a = 1 - beta`` is the rod's *coverage* of the
sample whatever the shading of the paint.  Each edge is located by the area
method: across a zone that holds the whole transition, ``integral a dt`` is the
distance from the edge to the inner end of the zone.  This is exact for an
anti-aliased edge under any symmetric blur, uses every sample in the zone, and
the zone stays clear of the specular stripe in the middle of the rod.  The
centre is the midpoint of the two edges, the width their distance.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

DT = 0.25  # px, sample spacing along the normal


def sample(bgr: np.ndarray, pos_x: np.ndarray, pos_y: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``bgr`` at float pixel positions (any 2-D shape) -> (..., 3) float32."""
    img = bgr if bgr.ndim == 3 else bgr[..., None]
    out = cv2.remap(img, pos_x.astype(np.float32), pos_y.astype(np.float32), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    if out.ndim == 2:
        out = out[..., None]
    return out.astype(np.float32)


def profiles(bgr, centres, tangents, t, u) -> np.ndarray:
    """Colour profiles across the rod, (n, len(t), 3): samples at ``c + u tau + t nu`` averaged over ``u``."""
    nu = np.stack([-tangents[:, 1], tangents[:, 0]], axis=1)
    px = centres[:, None, None, 0] + u[None, :, None] * tangents[:, None, None, 0] + t[None, None, :] * nu[:, None, None, 0]
    py = centres[:, None, None, 1] + u[None, :, None] * tangents[:, None, None, 1] + t[None, None, :] * nu[:, None, None, 1]
    n = len(centres)
    s = sample(bgr, px.reshape(n * len(u), len(t)), py.reshape(n * len(u), len(t)))
    return s.reshape(n, len(u), len(t), -1).mean(axis=1)


def paint_direction(prof: np.ndarray, t: np.ndarray, half_width: float) -> np.ndarray:
    """Unit colour direction of the paint: mean of the most saturated interior samples."""
    inner = prof[:, np.abs(t) <= max(half_width - 1.5, 0.5)].reshape(-1, prof.shape[-1])
    mx, mn = inner.max(axis=1), inner.min(axis=1)
    sat = (mx - mn) / np.maximum(mx, 1.0)
    keep = inner[sat >= np.quantile(sat, 0.75)]
    v = keep / np.maximum(np.linalg.norm(keep, axis=1, keepdims=True), 1e-6)
    v = v.mean(axis=0)
    return v / np.linalg.norm(v)


def unmix_weights(bg: np.ndarray, paint: np.ndarray) -> np.ndarray:
    """Rows ``w`` (n, 3) with ``w . (beta bg + gamma paint) = beta`` (least squares in colour space).

    Closed form of the first row of ``pinv([bg, paint])`` for a unit ``paint``.
    """
    bp = bg @ paint
    bb = np.einsum("nc,nc->n", bg, bg)
    det = np.maximum(bb - bp**2, 1e-9 * np.maximum(bb, 1.0))
    return (bg - bp[:, None] * paint[None, :]) / det[:, None]


def coverage(prof: np.ndarray, t: np.ndarray, outer: float, paint: np.ndarray, outer_hi: float = np.inf) -> np.ndarray:
    """Rod coverage ``a`` (n, len(t)) of each profile sample (0 background, 1 rod).

    The background of each side is the mean of that side's samples with
    ``outer <= |t| <= outer_hi``.
    """
    left, right = (t <= -outer) & (t >= -outer_hi), (t >= outer) & (t <= outer_hi)
    wl = unmix_weights(prof[:, left].mean(axis=1), paint)
    wr = unmix_weights(prof[:, right].mean(axis=1), paint)
    side = (t > 0)[None, :, None]
    w = np.where(side, wr[:, None, :], wl[:, None, :])
    return 1.0 - np.einsum("ntc,ntc->nt", prof, w)


def grey_coverage(prof: np.ndarray, t: np.ndarray, outer: float, half_width: float) -> np.ndarray:
    """Rod coverage ``a`` (n, len(t)) of grey profiles, per side ``(I - background) / (rod - background)``.

    A grey image has no colour to tell the paint's shading from coverage.  Each side's background
    is the mean beyond ``outer``; its rod level the grey furthest from that background on that
    half of the section (the edge of a lit cylinder is its darkest part, and a specular stripe
    in the middle is not used), so the coverage rises from 0 to 1 across each edge.
    """
    g = prof.mean(axis=-1)
    left, right = t <= -outer, t >= outer
    bl, br = g[:, left].mean(axis=1), g[:, right].mean(axis=1)
    mid = np.abs(t) <= max(half_width - 1.5, 0.5)
    sgn = np.sign(np.median(g[:, mid], axis=1) - 0.5 * (bl + br))[:, None]  # -1: a dark rod
    hl, hr = (t < 0) & (t > -outer), (t > 0) & (t < outer)
    rl = bl + sgn[:, 0] * np.max(sgn * (g[:, hl] - bl[:, None]), axis=1)
    rr = br + sgn[:, 0] * np.max(sgn * (g[:, hr] - br[:, None]), axis=1)
    side = t[None, :] > 0
    bg = np.where(side, br[:, None], bl[:, None])
    den = np.where(side, rr[:, None], rl[:, None]) - bg
    return (g - bg) / np.where(np.abs(den) > 1e-6, den, 1e-6)


def _first_crossing(a: np.ndarray, t: np.ndarray, level: float) -> np.ndarray:
    """Per row, the first ``t`` where ``a`` rises through ``level`` (linear interpolation); NaN if none."""
    above = a >= level
    idx = np.argmax(above, axis=1)
    ok = above[np.arange(len(a)), idx] & (idx > 0)
    i = np.maximum(idx, 1)
    r = np.arange(len(a))
    a0, a1 = a[r, i - 1], a[r, i]
    frac = (level - a0) / np.where(a1 != a0, a1 - a0, 1.0)
    out = t[i - 1] + frac * (t[i] - t[i - 1])
    return np.where(ok, out, np.nan)


def _integral(a: np.ndarray, t: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``integral_lo^hi a dt`` per row of ``a`` sampled on the uniform grid ``t`` (piecewise linear)."""
    dt = t[1] - t[0]
    cum = np.concatenate([np.zeros((len(a), 1)), np.cumsum(0.5 * (a[:, 1:] + a[:, :-1]) * dt, axis=1)], axis=1)
    # the integral of the piecewise-linear interpolant up to x: cum[i] + part of cell i
    r = np.arange(len(a))

    def upto(x):
        f = np.clip((x - t[0]) / dt, 0.0, len(t) - 1 - 1e-9)
        i = f.astype(int)
        g = f - i
        a0, a1 = a[r, i], a[r, i + 1]
        return cum[r, i] + dt * (a0 * g + 0.5 * (a1 - a0) * g**2)

    return upto(hi) - upto(lo)


@dataclass
class Edges:
    left: np.ndarray  # (n,) edge positions along the normal [px] (NaN when not found)
    right: np.ndarray
    rise: float  # median 10-90 % rise distance of the edges [px]
    #: (n,) the larger |coverage| at the outer ends of the two integration zones: ~0 when the
    #: background measured beyond the zone is also what lies next to the edge (NaN when not found)
    outer: np.ndarray | None = None
    #: (n,) the smallest coverage over the inner halves of the two zones: well above 0 on the rod
    #: (the specular stripe dips it to ~0.5); negative when the background is a dark grey, the
    #: direction of the highlight's colour, which the unmixing then reads as background (NaN when not found)
    inner: np.ndarray | None = None

    @property
    def centre(self):
        return 0.5 * (self.left + self.right)

    @property
    def width(self):
        return self.right - self.left


def edges(a: np.ndarray, t: np.ndarray, half_width: float, zone: float | None = None) -> Edges:
    """Both edges of each coverage profile ``a`` (n, len(t)) by the area method.

    ``zone``: half-width of the integration zone around each edge [px]; by
    default from the measured edge rise (blur), at most up to the rod's middle.
    """
    tl = _first_crossing(a, t, 0.5)
    tr = -_first_crossing(a[:, ::-1], -t[::-1], 0.5)
    rise_l = _first_crossing(a, t, 0.9) - _first_crossing(a, t, 0.1)
    rise_r = _first_crossing(a[:, ::-1], -t[::-1], 0.9) - _first_crossing(a[:, ::-1], -t[::-1], 0.1)
    rises = np.concatenate([rise_l, rise_r])
    rises = rises[np.isfinite(rises)]
    rise = float(np.median(rises)) if rises.size else 1.0
    if zone is None:
        zone = float(np.clip(0.75 + 1.0 * rise, 1.5, max(half_width - 0.25, 1.5)))
    ok = np.isfinite(tl) & np.isfinite(tr)
    tl0, tr0 = np.where(ok, tl, 0.0), np.where(ok, tr, 0.0)
    el = (tl0 + zone) - _integral(a, t, tl0 - zone, tl0 + zone)
    er = (tr0 - zone) + _integral(a, t, tr0 - zone, tr0 + zone)
    el[~ok] = np.nan
    er[~ok] = np.nan
    r = np.arange(len(a))

    def at(x):
        f = np.clip((x - t[0]) / (t[1] - t[0]), 0.0, len(t) - 1 - 1e-9)
        i = f.astype(int)
        return a[r, i] + (f - i) * (a[r, i + 1] - a[r, i])

    outer = np.maximum(np.abs(at(tl0 - zone)), np.abs(at(tr0 + zone)))
    outer[~ok] = np.nan
    half = (t[None, :] >= tl0[:, None]) & (t[None, :] <= tl0[:, None] + zone)
    half |= (t[None, :] <= tr0[:, None]) & (t[None, :] >= tr0[:, None] - zone)
    inner = np.where(half, a, np.inf).min(axis=1)
    inner[~ok] = np.nan
    return Edges(el, er, rise, outer, inner)


def end_offset(a_axis: np.ndarray, u: np.ndarray, inside: float) -> float:
    """Where the along-axis coverage ``a_axis`` (len(u),) falls from 1 to 0: the area method.

    ``inside``: a ``u`` known to be on the rod; the profile must reach the
    background before the end of ``u``.  Returns ``inside + integral a du``.
    """
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (a_axis[1:] + a_axis[:-1]) * np.diff(u))])
    return float(inside + (cum[-1] - np.interp(inside, u, cum)))
