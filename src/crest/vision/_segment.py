"""Image of a painted rod -> ordered sub-pixel centreline points with arc lengths (pixel units)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._arc import chord_length, resample_even, smooth_curve
from ._profile import DT, coverage, edges, end_offset, grey_coverage, paint_direction, profiles, sample
from ._threshold import LazyMask, relative_grey
from ._track import SegmentError, Track, track_rod

#: the dissertation's window advance: N_p = 98 for 200 mm at 0.15 mm/px, 134 for 300 mm at ~0.164 mm/px
DEFAULT_STEP_PX = 13.75
SECTION_STEP = 3.0  # px between refined cross-sections
_PASS1_STEP = 12.0  # px between the first, rough cross-sections
_U = np.array([-1.0, 0.0, 1.0])  # px, along-tangent samples averaged per section
#: knot spacing of the final least-squares cubic spline [px].  A point load makes a jump in the
#: curvature's derivative; the spline's error there is ~ jump * h^3 / 100 ~ 1e-5 px for 1.5 N on the
#: 1.4 mm rod, and on a bend of radius R ~ 5 h^4 / (384 R^3) (< 0.01 px for R > 60 px).  Kept just
#: below the default point spacing (13.75 px) so that the errors of neighbouring output points stay
#: nearly independent, as the estimator's noise model assumes (24 px lowers the max error by a
#: third but correlates neighbours).
_KNOTS = 12.0


#: largest |coverage| accepted at the outer end of a pass-2 edge zone (see `Edges.outer`)
_OUTER_MAX = 0.3
#: smallest coverage accepted in the inner half of a pass-2 edge zone (see `Edges.inner`)
_INNER_MIN = 0.0
#: a pass-2 section whose width is more than _WIDTH_K robust standard deviations (at least
#: _WIDTH_FLOOR px) from the median is dropped (see `_width_consistent`).  Clean sections scatter by
#: 0.01 (noise-free, the renderer's 1/3-px edge quantisation) to 0.05 px (default noise) to 0.12 px
#: (noise 8); beside a peg or across a hole's rim one edge is off by 0.3 to 1.5 px.  The floor, 5 x
#: the default noise's scatter, bounds what is kept to a centre bias of 0.125 px (0.025 mm at the
#: bench's 0.2 mm/px)
_WIDTH_K = 5.0
_WIDTH_FLOOR = 0.25
#: [px] width of the ring of background around the rod's end whose chroma scatter weights the
#: tip's unmixing (see `_ring_scatter`)
_TIP_BG = 5.0
#: [grey levels^2] added to that scatter: background changes below ~5 grey levels of chroma (the
#: contrast `_tip` requires between rod and background) are treated as isotropic noise
_CHROMA_VAR = 25.0
#: [px] longest stretch from the base to the first rod-like section that the spline may extrapolate
#: (the first section is 2 to 5 px from the base; the spline extrapolates only when it is rod-like)
_BASE_GAP = 0.5 * _KNOTS
#: [px] longest stretch with no rod-like section before the tip that the spline may extrapolate or
#: bridge: sections past 2 px before the tip are dropped and they are SECTION_STEP apart, so the
#: last one is normally 2 to 5 px before it
_TIP_GAP = 2.0 + SECTION_STEP
#: [px] stretch of section centres (from the first) that fixes the clamped start across such a gap
_BASE_FIT = 4 * _KNOTS


class _ClampedStart:
    """``curve`` (a spline on ``[0, ...]``) preceded, for ``lam < 0``, by the clamped start
    ``base + u tau0 + (a + c u^2) nu0`` (``u = lam - l0``): the rod leaves the clamp along the
    base direction ``tau0``; its lateral offset ``a`` and curvature ``2 c`` are fitted to the
    section centres ``cen`` within ``_BASE_FIT`` px of the first one.

    Used across a gap at the base with no rod-like section (a dark hole touching the rod there),
    where an end of the spline would be extrapolated: a free cubic end swings off by pixels, its
    end tangent by ~1 px over 20 px.  The quadratic's neglected cubic term is ~ kappa' u^3 / 6.
    """

    def __init__(self, curve, base, tau0, l0, cen):
        self.curve, self.base, self.tau0, self.l0 = curve, base, tau0, l0
        self.nu0 = np.array([-tau0[1], tau0[0]])
        u = (cen - base) @ tau0
        sel = u <= u[0] + _BASE_FIT
        A = np.stack([np.ones(sel.sum()), u[sel] ** 2], axis=1)
        (self.a, self.c), *_ = np.linalg.lstsq(A, (cen[sel] - base) @ self.nu0, rcond=None)

    def __call__(self, lam, nu=0):
        lam = np.asarray(lam, float)
        inner = self.curve(np.maximum(lam, 0.0), nu)
        before = (lam < 0.0)[..., None]
        u = (np.minimum(lam, 0.0) - self.l0)[..., None]
        if nu == 0:
            start = self.base + u * self.tau0 + (self.a + self.c * u**2) * self.nu0
        elif nu == 1:
            start = self.tau0 + 2.0 * self.c * u * self.nu0
        else:
            raise ValueError("only the curve and its first derivative are needed")
        return np.where(before, start, inner)


class _FreeEnd:
    """``curve`` up to ``le`` (the section centre before a gap next to the tip), continued beyond
    it straight to the tip, along the principal direction of the centres ``cen`` (at chord
    positions ``lam``) from ``_BASE_FIT`` px before it on (including any past the gap).

    Used across a gap at the tip with no rod-like section (the rod's end over a dark hole), where
    the spline would be extrapolated and swing off by pixels (its end tangent alone is off by
    ~0.03 rad).  At a free tip the bending moment, hence the curvature, is 0 and stays 0 beyond
    the last point load; a curvature kappa over the fit tilts the line by ~ kappa _BASE_FIT / 2.
    """

    def __init__(self, curve, le, cen, lam):
        self.curve, self.le = curve, le
        w = cen[lam >= le - _BASE_FIT]
        _, _, vt = np.linalg.svd(w - w.mean(axis=0), full_matrices=False)
        d = vt[0] if vt[0] @ (w[-1] - w[0]) >= 0 else -vt[0]
        self.p, self.d = curve(self.le), d

    def __call__(self, lam, nu=0):
        lam = np.asarray(lam, float)
        inner = self.curve(np.minimum(lam, self.le), nu)
        after = (lam > self.le)[..., None]
        if nu == 0:
            end = self.p + (np.maximum(lam, self.le) - self.le)[..., None] * self.d
        elif nu == 1:
            end = np.broadcast_to(self.d, inner.shape)
        else:
            raise ValueError("only the curve and its first derivative are needed")
        return np.where(after, end, inner)


@dataclass
class RodShape:
    """Result of :func:`segment_rod`; positions are pixel ``(column, row)``."""

    points: np.ndarray  # (N, 2) evenly spaced in arc length, points[0] at the base, points[-1] at the tip
    s: np.ndarray  # (N,) arc length [px], s[0] = 0, s[-1] = length
    length: float  # recovered rod length [px]
    width: float  # mean rod width [px] over the valid cross-sections
    centres: np.ndarray  # (K, 2) refined cross-section centres (before smoothing)
    track: Track  # the sliding-window path
    rise: float  # median 10-90 % edge rise [px] (blur)
    mask: np.ndarray  # (H, W) uint8 HSV mask (only the tiles the tracker visited are filled)
    step: float  # the tracker's window advance [px]
    expected_width: float  # the rod width it was told [px]
    widths: np.ndarray | None = None  # (K,) widths [px] of the sections at `centres`
    threshold: tuple | None = None  # mode grey: the mask's (level, polarity, window, dilation) (see LazyMask)


def _sections(curve, lam0, lam1, step, beyond=0.0):
    """Section centres and unit tangents every ``step`` on ``curve`` from ``lam0`` to ``lam1``,
    continued straight along the end tangent for ``beyond`` px."""
    lam = np.arange(lam0, lam1 + beyond + 1e-9, step)
    inner = np.minimum(lam, lam1)
    c = curve(inner)
    d = curve(inner, 1)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    c = c + (lam - inner)[:, None] * d
    return lam, c, d


def _measure(bgr, c, tau, half_w, zone, paint=None):
    """Edges of the sections at ``c`` (n, 2) across ``tau``; ``zone=None``: first pass (wide, unknown blur).

    The first pass measures each side's background at the far ends of a wide
    profile; later passes, centred on the rod, just outside the edge's
    transition zone, so what lies behind the rod a few pixels further away
    (a pegboard hole, a peg) does not enter.
    """
    if zone is None:
        T = 2 * half_w + 2.75
        lo = T - 2.0
    else:
        lo = half_w + zone + 0.25
        T = lo + 1.5
    t = np.arange(-np.ceil(T / DT), np.ceil(T / DT) + 1) * DT
    prof = profiles(bgr, c, tau, t, _U)
    if isinstance(paint, str):  # "grey"
        a = grey_coverage(prof, t, lo, half_w)
        return edges(a, t, half_w, zone), paint
    if paint is None:
        paint = paint_direction(prof, t, half_w)
    a = coverage(prof, t, lo, paint)
    e = edges(a, t, half_w, zone)
    return e, paint


def _valid(e, width_px):
    w = e.width
    return np.isfinite(w) & (np.abs(w - width_px) <= 0.25 * width_px) & (np.abs(e.centre) <= 0.5 * width_px)


def _width_consistent(width, keep):
    """Sections (mask) whose width is within ``max(_WIDTH_K MAD, _WIDTH_FLOOR)`` of the median width
    of the ``keep`` ones (the MAD scaled to a standard deviation).

    The rod's diameter is constant, so a section whose edges are each measured right has the common
    width to within the noise; one edge biased by a background that changes between it and where
    the background is measured (a peg touching the rod, a hole's rim crossing the background zone
    obliquely) shows as a width off by the bias, which shifts the centre by half of it.
    """
    if keep.sum() < 4:
        return keep
    w = width[keep]
    med = float(np.median(w))
    mad = 1.4826 * float(np.median(np.abs(w - med)))
    return np.abs(width - med) <= max(_WIDTH_K * mad, _WIDTH_FLOOR)


def segment_rod(
    bgr: np.ndarray,
    base_px,
    direction_deg: float,
    width_px: float,
    length_px: float,
    hsv_low=(35, 60, 40),
    hsv_high=(90, 255, 255),
    spacing_px: float = DEFAULT_STEP_PX,
    step_px: float = DEFAULT_STEP_PX,
    mode: str = "hsv",
    polarity: str = "dark",
) -> RodShape:
    """Centreline of the rod in ``bgr`` (H, W, 3) uint8, from the base to the tip.

    ``base_px``: (column, row) of the clamped end; ``direction_deg``: on-screen
    direction of the base tangent, counter-clockwise from +column; ``width_px``
    and ``length_px``: the rod's expected diameter and length in pixels;
    ``spacing_px``: arc-length spacing of the output points; ``step_px``: the
    tracker's window advance; ``mode = "grey"``: the rod is the part darker
    (``polarity = "dark"``) or lighter than the board, thresholded halfway between
    the two as they are at the base.  Raises :class:`SegmentError` (one-line reason)
    when there is no rod at the base, the rod cannot be followed, or it runs
    off the image before its tip.
    """
    if bgr.ndim != 3 or bgr.shape[2] != 3 or bgr.dtype != np.uint8:
        raise SegmentError(f"expected an 8-bit colour image, got shape {bgr.shape} {bgr.dtype}")
    h, w = bgr.shape[:2]
    base = np.asarray(base_px, float)
    if not (0 <= base[0] <= w - 1 and 0 <= base[1] <= h - 1):
        raise SegmentError(f"the base pixel ({base[0]:g}, {base[1]:g}) is outside the {w}x{h} image")
    th = np.deg2rad(direction_deg)
    tau0 = np.array([np.cos(th), -np.sin(th)])
    half_w = 0.5 * width_px

    grey = _grey_level(bgr, base, tau0, width_px, step_px, polarity) if mode == "grey" else None
    mask = LazyMask(bgr, hsv_low, hsv_high, grey)
    tr = track_rod(mask, base, tau0, width_px, step_px, length_px)
    if tr.end == "frame":
        got = float(chord_length(np.vstack([base, tr.points]))[-1])
        raise SegmentError(
            f"the rod runs off the image near pixel ({tr.frame_exit[0]:.0f}, {tr.frame_exit[1]:.0f}) after {got:.0f} px "
            f"of {length_px:.0f} px: the tip is not visible"
        )
    coarse = np.vstack([base, tr.points])
    if len(coarse) < 4:
        raise SegmentError(f"cannot follow the rod: it ends {chord_length(coarse)[-1]:.0f} px from the base (expected {length_px:.0f} px)")

    # pass 1 (sparse): rough centres, the paint colour and the edge blur, along the coarse path
    lam = chord_length(coarse)
    end = lam[-1] + step_px
    ext = np.vstack([coarse, coarse[-1] + step_px * (coarse[-1] - coarse[-2]) / np.linalg.norm(coarse[-1] - coarse[-2])])
    curve = smooth_curve(ext, np.append(lam, end), 0.0, end, 2 * step_px)
    _, c, tau = _sections(curve, 2.0, end, _PASS1_STEP)
    e, paint = _measure(bgr, c, tau, half_w, None, "grey" if grey is not None else None)
    ok = _valid(e, width_px)
    zone = float(np.clip(0.75 + 1.0 * e.rise, 1.5, max(half_w - 0.25, 1.5)))
    if ok.sum() < 4:
        raise SegmentError("cannot follow the rod: its edges are not found along the track (is it the rod's colour and width?)")
    nu = np.stack([-tau[:, 1], tau[:, 0]], axis=1)
    cen = c[ok] + e.centre[ok][:, None] * nu[ok]
    half_m = 0.5 * float(np.median(e.width[ok]))  # measured: places the background zones of pass 2

    # pass 2 (dense): sections every SECTION_STEP along the rough centreline, backgrounds next to the edges
    lam = chord_length(cen)
    l0 = -float(np.dot(cen[0] - base, tau0))
    curve = smooth_curve(cen, lam, min(l0, 0.0), lam[-1], 3 * _PASS1_STEP)
    # start on the same grid, but as near the base as pass 1 allows: where pass 1 found no rod-like
    # section next to the clamp (a dark pegboard hole touching the rod there), pass 2, whose
    # backgrounds sit right next to the edges, still measures the rod
    first = lam[0] - SECTION_STEP * np.floor(max(lam[0] - (l0 + 2.0), 0.0) / SECTION_STEP)
    lam_s, c, tau = _sections(curve, first, lam[-1], SECTION_STEP, beyond=1.5 * _PASS1_STEP)
    e, _ = _measure(bgr, c, tau, half_m, zone, paint)
    # a section whose background changes between the edge and where it is measured (a dark hole or
    # a peg a pixel or two beside the rod) has a biased coverage: its edge zone does not end on 0
    # and one over a dark hole reads the specular stripe as background: negative coverage on the rod,
    # the edge on that side pulled ~0.8 px inward
    keep = _valid(e, width_px) & (e.outer <= _OUTER_MAX) & (e.inner >= _INNER_MIN)
    keep &= _width_consistent(e.width, keep)
    nu = np.stack([-tau[:, 1], tau[:, 0]], axis=1)
    cen = c[keep] + e.centre[keep][:, None] * nu[keep]
    if len(cen) < 4:
        raise SegmentError("cannot follow the rod: too few cross-sections are rod-like")
    width = float(np.mean(e.width[keep]))
    tip_u = _tip(bgr, mask, cen[-1], tau[keep][-1], half_m, e.rise, paint, 3 * step_px)
    lam = chord_length(cen)
    l0 = -float(np.dot(cen[0] - base, tau0))
    l1 = lam[-1] + tip_u
    # drop sections that overlap the tip (their along-window straddles the end)
    sel = lam <= l1 - 2.0
    # a gap with no rod-like section followed by less than a knot interval of sections before the
    # tip (the rod's end over a dark hole; or only the last section dropped, e.g. narrowed by a
    # blurred end): the spline's end, held by those few sections or none, would swing off by
    # pixels (1.1 px over 5.5 px: blur 2 px, the last section dropped); it stops at the gap and
    # the rod continues straight from there (see `_FreeEnd`)
    ls = lam[sel]
    nxt = np.append(ls[1:], l1)
    gaps = np.nonzero((nxt - ls > _TIP_GAP) & (l1 - nxt < _KNOTS))[0]
    le = float(ls[gaps[-1]]) if gaps.size else l1
    fit = sel & (lam <= le)
    if keep[0] and -l0 <= _BASE_GAP:
        curve = smooth_curve(cen[fit], lam[fit], l0, le, _KNOTS)
    else:
        # the section next to the clamp (2 to 5 px from it) is not rod-like (a dark hole touching the
        # rod there): a cubic extrapolated over the gap, its first knot interval held by two or three
        # sections, swings off (by 1.5 px over 5 px, bench 200 mm single-05 seed 1 once a second
        # section there was dropped); bridge it with the clamped start
        curve = _ClampedStart(smooth_curve(cen[fit], lam[fit], 0.0, le, _KNOTS), base, tau0, l0, cen[fit])
    if gaps.size:
        curve = _FreeEnd(curve, le, cen[sel], lam[sel])
    s, pts = resample_even(curve, l0, l1, spacing_px)
    return RodShape(points=pts, s=s, length=float(s[-1]), width=width, centres=cen, track=tr, rise=e.rise, mask=mask.mask, step=step_px, expected_width=width_px, widths=e.width[keep], threshold=grey)


def _grey_level(bgr, base, tau0, width_px, step_px, polarity):
    """``(level, polarity, window, close)`` of :class:`LazyMask`'s grey threshold: halfway between
    the rod's relative grey just past the base and the board's beside it (see `relative_grey`);
    ``close``: a closing that fills a glossy rod's specular stripe."""
    window = int(2 * round(1.5 * width_px) + 1)
    nu = np.array([-tau0[1], tau0[0]])
    u = np.arange(2.0, 2.0 + step_px, 1.0)[:, None]
    on = base[None, None, :] + u[:, :, None] * tau0 + (np.linspace(-0.3, 0.3, 7) * width_px)[None, :, None] * nu
    off = np.concatenate([base[None, None, :] + u[:, :, None] * tau0 + (sgn * np.linspace(1.5, 2.5, 5) * width_px)[None, :, None] * nu for sgn in (-1, 1)], axis=1)
    h, w = bgr.shape[:2]
    x0, y0 = int(max(min(on[..., 0].min(), off[..., 0].min()) - window, 0)), int(max(min(on[..., 1].min(), off[..., 1].min()) - window, 0))
    x1, y1 = int(min(max(on[..., 0].max(), off[..., 0].max()) + window + 1, w)), int(min(max(on[..., 1].max(), off[..., 1].max()) + window + 1, h))
    rel = relative_grey(bgr[y0:y1, x0:x1], window, polarity)  # near the base only
    vals = sample(rel, on[..., 0] - x0, on[..., 1] - y0).ravel()
    board = float(np.median(sample(rel, off[..., 0] - x0, off[..., 1] - y0)))
    # the polarity, on the grey itself (a specular stripe is a third of a glossy rod at most)
    g = bgr[y0:y1, x0:x1].mean(axis=2).astype(np.float32) if bgr.ndim == 3 else bgr[y0:y1, x0:x1].astype(np.float32)
    mid = float(np.median(sample(g, on[..., 0] - x0, on[..., 1] - y0)))
    side = float(np.median(sample(g, off[..., 0] - x0, off[..., 1] - y0)))
    if (polarity == "dark" and mid > 0.9 * side) or (polarity == "light" and mid < 1.1 * side):
        raise SegmentError(
            f"no rod at the base pixel ({base[0]:.1f}, {base[1]:.1f}): its grey is {mid / max(side, 1.0):.0%} of the board's beside it: "
            f"the rod is not {'darker' if polarity == 'dark' else 'lighter'} than the board by 10 % "
            "(check [camera] base_px, base_direction_deg and [segment] polarity)"
        )
    rod = float(np.quantile(vals, 0.25 if polarity == "dark" else 0.75))  # clear of a specular stripe
    # 60 % of the way to the board: the lit half of a shaded rod is nearly as light as the board
    return rod + 0.6 * (board - rod), polarity, window, int(2 * round(0.3 * width_px) + 1)


def _chroma(P):
    """Chromaticity (..., 2) of BGR colours (..., 3): greys map to 0; linear, so mixing stays linear."""
    return np.stack([P[..., 1] - 0.5 * (P[..., 0] + P[..., 2]), 0.8660254 * (P[..., 2] - P[..., 0])], axis=-1)


def _ring_scatter(bgr, c, tau, u0, half_w, z):
    """Covariance (2, 2) of the chroma of the background around the rod's end: samples 0.5 px apart
    from ``z + 1`` to ``z + 1 + _TIP_BG`` px from the rod (beyond the end at ``u0`` along ``tau``
    from ``c``, and beside its last 12 px), clear of its blurred outline."""
    r = z + 1.0 + _TIP_BG
    ug, tg = np.meshgrid(np.arange(u0 - 12.0, u0 + r + 1e-9, 0.5), np.arange(-half_w - r, half_w + r + 1e-9, 0.5), indexing="ij")
    dist = np.hypot(np.maximum(ug - u0, 0.0), np.maximum(np.abs(tg) - half_w, 0.0))
    ring = (dist >= z + 1.0) & (dist <= r)
    nu = np.array([-tau[1], tau[0]])
    px = c[0] + ug[ring] * tau[0] + tg[ring] * nu[0]
    py = c[1] + ug[ring] * tau[1] + tg[ring] * nu[1]
    return np.cov(_chroma(sample(bgr, px[None, :], py[None, :])[0]).T)


def _tip(bgr, mask: LazyMask, c, tau, half_w, rise, paint, reach):
    """Distance [px] from ``c`` along ``tau`` to the rod's end.

    The colour along the axis (averaged over the inner part of the section,
    so constant on the rod) is projected in the chromaticity plane, where
    greys, glare and shading drop out, onto the line from the background
    *beyond* the end to the rod's colour before it (weighted by the inverse
    chroma scatter of the background around the end, see `_ring_scatter`);
    that fraction is the rod's coverage, integrated across the end (area method).
    """
    u = np.arange(-8.0 - 2 * rise, reach + DT, DT)
    t = np.arange(-np.floor((half_w - 0.75) / DT), np.floor((half_w - 0.75) / DT) + 1) * DT
    cs = c[None, :] + u[:, None] * tau[None, :]
    lo, hi = np.floor(cs.min(axis=0) - half_w - 2).astype(int), np.ceil(cs.max(axis=0) + half_w + 2).astype(int)
    m, (ox, oy) = mask.crop(lo[0], lo[1], hi[0] + 1, hi[1] + 1)
    nu = np.array([-tau[1], tau[0]])
    px = cs[:, None, 0] + t[None, :] * nu[0]
    py = cs[:, None, 1] + t[None, :] * nu[1]
    M = sample(m, px - ox, py - oy)[..., 0].mean(axis=1) / 255.0
    P = sample(bgr, px, py).mean(axis=1)
    below = np.nonzero((M < 0.5) & (u > -2.0))[0]
    if below.size == 0:
        raise SegmentError(f"cannot locate the tip: the rod continues {reach:.0f} px past the end of the track")
    u0 = u[below[0]] - 0.5 * max(mask.close - 1, 0)  # a grey mask is dilated past the end
    z = 0.5 + rise  # the end's transition (anti-aliasing, blur) lies within u0 +- z
    far = (u >= u0 + z) & (u <= u0 + z + 1.5)
    near = (u >= u0 - z - 3.0) & (u <= u0 - z)
    if not far.any() or not near.any():
        raise SegmentError("cannot locate the tip of the rod")
    sel = (u >= u0 - z) & (u <= u0 + z)
    if isinstance(paint, str):  # grey: the plain projection of the grey level
        G = P.mean(axis=1)
        d = float(G[near].mean() - G[far].mean())
        if abs(d) < 5.0:
            raise SegmentError("cannot locate the tip: the rod and what lies beyond it have the same grey")
        return end_offset((G[sel] - G[far].mean()) / d, u[sel], u[sel][0])
    # chromaticity plane (greys, glare and shading-free): linear in the pixel, so mixing stays linear
    C = _chroma(P)
    cf, cn = C[far].mean(axis=0), C[near].mean(axis=0)
    d = cn - cf
    ref = float(d @ d)
    if not ref > 25.0:  # < 5 grey levels of chroma contrast
        raise SegmentError("cannot locate the tip: the rod and what lies beyond it have the same colour")
    # the background next to the end need not be uniform (the end over a dark hole whose rim is a
    # pixel or two past the tip: the far samples see the board, the end's transition the hole; plain
    # projection counts the hole as ~20 % rod).  Weight the projection by the inverse scatter of the
    # background's chroma in a ring around the end (generalised least squares): a colour change
    # along some direction then does not count as rod.  Changes below ~5 grey levels (and any
    # along or across d) leave it the plain projection onto d.
    W = np.linalg.inv(_ring_scatter(bgr, c, tau, u0, half_w, z) + _CHROMA_VAR * np.eye(2))
    f = (C - cf) @ (W @ d) / float(d @ W @ d)
    sel = (u >= u0 - z) & (u <= u0 + z)
    return end_offset(f[sel], u[sel], u[sel][0])
