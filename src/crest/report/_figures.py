"""Figures (matplotlib Agg canvases, no pyplot): per-case estimate plots in the style of Fig. 3.7, and the
mechanics figures of section 3.1.  Every function draws into a new figure and returns it;
:func:`save_png` writes it compactly and closes it.
"""

from __future__ import annotations

import io

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure as MplFigure

from .._files import atomic_write_bytes
from ._tables import methods_of

COLORS = {"fourier": "#1f77b4", "dirac": "#d62728", "gaussian": "#9467bd"}
TRUTH_COLOR = "#111111"
DPI = 80


def _color(method: str) -> str:
    return COLORS.get(method, "#2ca02c")


def _figure(nrows=1, ncols=1, *, figsize, **kw):
    """A figure on its own Agg canvas (no pyplot: no global state, no backend switch)."""
    fig = MplFigure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig, fig.subplots(nrows, ncols, **kw)


def png_bytes(fig, dpi: int = DPI) -> tuple[bytes, tuple[int, int]]:
    """``fig`` as a 256-colour octree-palette PNG (~20-60 kB for a case figure), and its (width, height) px; closes nothing."""
    from PIL import Image

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    buf.seek(0)
    img = Image.open(buf).convert("RGB").quantize(colors=256, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE)
    out = io.BytesIO()
    img.save(out, format="PNG", optimize=True)
    return out.getvalue(), img.size


def save_png(fig, path, dpi: int = DPI) -> tuple[int, int]:
    """Write ``fig`` as a compact PNG (:func:`png_bytes`) atomically (:func:`crest._files.atomic_write_bytes`:
    never a half-written PNG under its name) and close it; returns (width, height) px."""
    data, size = png_bytes(fig, dpi)
    atomic_write_bytes(path, data)
    return size


def _curve_point(curve, s_mm):
    """Position (3,) [mm] on a sampled curve (M, 4: s, x, y, z) at arc length ``s_mm``."""
    return np.array([np.interp(s_mm, curve[:, 0], curve[:, k]) for k in (1, 2, 3)])


def _arrow_scale(loads: dict, length_mm: float, frac: float = 0.18) -> float:
    mags = [np.linalg.norm(r[["fx_N", "fy_N", "fz_N"]].to_numpy(float), axis=1).max() for r in loads.values() if len(r)]
    mags = [m for m in mags if np.isfinite(m) and m > 0]
    return frac * length_mm / max(mags) if mags else 0.0


#: width of a case figure [in]: at :data:`DPI` 80, 960 px (readable at 100 % in the page's 1300 px column)
CASE_WIDTH_IN = 12.0
_LABEL_BOX = dict(boxstyle="round,pad=0.2", fc="white", ec="none", alpha=0.85)


def _case_figure(height_in, nrows=1, **kw):
    fig = MplFigure(figsize=(CASE_WIDTH_IN, height_in), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.subplots(nrows, 1, squeeze=False, **kw)[:, 0]


def _limits(P2, pad, min_span=0.0):
    """(lo, hi) of 2-D points (M, 2) padded by ``pad``, each axis at least ``min_span`` wide."""
    lo, hi = P2.min(axis=0) - pad, P2.max(axis=0) + pad
    c, half = 0.5 * (lo + hi), 0.5 * np.maximum(hi - lo, min_span)
    return c - half, c + half


def declutter(fig, texts, keep_out=()) -> None:
    """Move labels (matplotlib Text in data coordinates) apart until no two overlap.

    Greedy, in the order given: a label that overlaps one already placed, or a ``keep_out``
    artist (e.g. the legend), is moved up or down by its own height (1, -1, 2, -2, ...) until it
    is free.  Run on a drawn figure; the figure's layout engine is then switched off so the
    placement holds when it is saved (labels do not take part in the layout).
    """
    texts = [t for t in texts if t.get_visible()]
    if not texts:
        return
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    placed = [a.get_window_extent(r).padded(2) for a in keep_out]
    for t in texts:
        bb = t.get_window_extent(r).padded(2)
        x0, y0 = t.get_transform().transform(t.get_position())
        for k in range(41):
            dy = ((k + 1) // 2) * (1 if k % 2 else -1) * 1.05 * bb.height
            cand = bb.translated(0, dy)
            if not any(cand.overlaps(p) for p in placed):
                break
        t.set_position(t.get_transform().inverted().transform((x0, y0 + dy)))
        placed.append(cand)
    fig.set_layout_engine("none")


def _label(ax, xy, text, color):
    t = ax.text(xy[0], xy[1], text, color=color, fontsize=9, ha="center", va="center", bbox=_LABEL_BOX, zorder=6, clip_on=False)
    t.set_in_layout(False)
    return t


def _rectified(image, to_px, zlim, xlim, max_px=1400):
    """The photo resampled onto a regular base-frame grid [mm] over ``zlim`` x ``xlim`` (rows: x from top).

    ``to_px`` maps base-frame mm (..., 3) to pixel (column, row) of the image as taken, so
    any camera model (frontal scale, plane homography, lens distortion) lands in mm.
    """
    import cv2

    step = max((zlim[1] - zlim[0]) / max_px, (xlim[1] - xlim[0]) / max_px, 1e-6)
    z = np.arange(zlim[0], zlim[1], step)
    x = np.arange(xlim[1], xlim[0], -step)
    Z, X = np.meshgrid(z, x)
    flat = np.stack([X.ravel(), np.zeros(X.size), Z.ravel()], axis=-1)  # (N, 3): any camera model takes a list of points
    px = np.asarray(to_px(flat), dtype=np.float32).reshape(X.shape + (2,))
    img = np.ascontiguousarray(image)
    out = cv2.remap(img, np.ascontiguousarray(px[..., 0]), np.ascontiguousarray(px[..., 1]), interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=(255, 255, 255))
    return out, (z[0] - step / 2, z[-1] + step / 2, x[-1] - step / 2, x[0] + step / 2)


def _legend(fig, ax, ncol_max=6):
    h, lab = ax.get_legend_handles_labels()
    if not h:
        return None
    return fig.legend(h, lab, loc="outside lower center", ncol=min(len(h), ncol_max), fontsize=9, frameon=False)


def rod_case_figure(case: str, *, length_mm: float, points=None, fits=None, loads=None, distributions=None, truth=None, true_shape=None, image=None, to_px=None):
    """One rod case in the style of Fig. 3.7, in the base frame in mm (z right, x up, equal scales).

    ``points`` (N, 3) extracted centreline [mm, base frame]; ``fits`` {method: (M, 4)
    [s, x, y, z] mm} model curves; ``loads`` {method: estimates rows with load > 0};
    ``distributions`` {method: (M, 4) [s, fx, fy, fz] N/mm}; ``truth`` truth rows with
    load > 0; ``true_shape`` (M, 4) [s, x, y, z] mm; ``image`` (H, W, 3) RGB with
    ``to_px`` mapping base-frame mm (..., 3) to pixels (..., 2): the photo is drawn behind,
    resampled into the rod's plane in mm.  960 px wide at :data:`DPI`; the legend below
    the plot, the magnitude labels moved apart so none overlaps another.
    """
    fits, loads, distributions = fits or {}, loads or {}, distributions or {}

    def P(p):
        p = np.asarray(p, float)
        return np.stack([p[..., 2], p[..., 0]], axis=-1)

    everything = [P(c[:, 1:4]) for c in fits.values()]
    if points is not None and len(points):
        everything.append(P(points))
    if true_shape is not None and len(true_shape):
        everything.append(P(true_shape[:, 1:4]))
    everything.append(P(np.array([[0.0, 0.0, 0.0]])))  # the clamp
    allpts = np.concatenate(everything)
    L = length_mm if np.isfinite(length_mm) and length_mm > 0 else float(np.ptp(allpts[:, 0]) or 1.0)
    arrow = _arrow_scale(loads, L)
    # room for the arrows (drawn towards the curve from their tails) and labels
    tails = []
    ref_curve = next(iter(fits.values())) if fits else true_shape
    for meth, rows in loads.items():
        curve = fits.get(meth, ref_curve)
        if curve is None or arrow <= 0:
            continue
        for r in rows.itertuples():
            if np.isfinite(r.s_mm):
                tails.append(P(_curve_point(curve, r.s_mm) - arrow * np.array([r.fx_N, r.fy_N, r.fz_N])))
    if tails:
        allpts = np.concatenate([allpts, np.array(tails)])
    (z0, x0), (z1, x1) = _limits(allpts, 0.06 * L, 0.25 * L)
    axes_w = CASE_WIDTH_IN - 1.0
    height = float(np.clip(axes_w * (x1 - x0) / (z1 - z0) + 1.6, 3.6, 9.0))
    fig, (ax,) = _case_figure(height)
    if image is not None and to_px is not None:
        bg, extent = _rectified(image, to_px, (z0, z1), (x0, x1))
        ax.imshow(bg, extent=extent, origin="upper", interpolation="antialiased", zorder=0)
    ax.set_xlim(z0, z1)
    ax.set_ylim(x0, x1)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("z [mm] (along the base tangent)")
    ax.set_ylabel("x [mm]")
    ax.grid(alpha=0.25, lw=0.5)
    if true_shape is not None and len(true_shape):
        q = P(true_shape[:, 1:4])
        ax.plot(q[:, 0], q[:, 1], color=TRUTH_COLOR, lw=0.9, ls=":", label="true shape")
    if points is not None and len(points):
        q = P(points[:: max(1, len(points) // 90)])  # at most ~90 markers: the curve stays visible
        ax.plot(q[:, 0], q[:, 1], "o", ms=3.2, mfc="none", mec="#e69f00" if image is not None else "#555", mew=0.9, label="extracted points")
    labels = []
    for meth in methods_of_dict(fits, loads):
        col = _color(meth)
        if meth in fits:
            q = P(fits[meth][:, 1:4])
            ax.plot(q[:, 0], q[:, 1], color=col, lw=1.5, label=f"{meth} model")
        curve = fits.get(meth, ref_curve)
        if meth in distributions and curve is not None:
            d = distributions[meth]
            idx = np.linspace(0, len(d) - 1, min(len(d), 60)).astype(int)
            fmax = np.abs(d[:, 1:4]).max()
            if fmax > 0:
                k = 0.12 * L / fmax
                for i in idx:
                    base = _curve_point(curve, d[i, 0])
                    a, b = P(base - k * d[i, 1:4]), P(base)
                    ax.plot([a[0], b[0]], [a[1], b[1]], color=col, lw=0.7, alpha=0.8)
                ax.plot([], [], color=col, lw=0.7, label=f"{meth} distribution")
        if meth in loads and arrow > 0 and curve is not None:
            spread = meth in distributions  # a distribution is drawn as such; its peaks get a tick and a label
            for r in loads[meth].itertuples():
                if not np.isfinite(r.s_mm):
                    continue
                base = _curve_point(curve, r.s_mm)
                F = np.array([r.fx_N, r.fy_N, r.fz_N])
                a, b = P(base - arrow * F), P(base)
                if spread:
                    ax.plot(b[0], b[1], marker="|", ms=12, mew=2, color=col)
                    a = b + 0.35 * (a - b)
                else:
                    ax.annotate("", xy=b, xytext=a, arrowprops=dict(arrowstyle="-|>", color=col, lw=1.8, shrinkA=0, shrinkB=0))
                labels.append(_label(ax, a, f"{r.magnitude_N:.2f} N", col))
            if not spread:
                ax.plot([], [], color=col, lw=1.8, label=f"{meth} loads")
    if truth is not None and len(truth) and (true_shape is not None or ref_curve is not None):
        curve = true_shape if true_shape is not None else ref_curve
        for r in truth.itertuples():
            if np.isfinite(r.s_mm):
                q = P(_curve_point(curve, r.s_mm))
                ax.plot(q[0], q[1], marker="X", ms=9, color=TRUTH_COLOR, mec="white", mew=0.8, ls="none", zorder=5)
        ax.plot([], [], marker="X", color=TRUTH_COLOR, ls="none", label="true load location")
    ax.set_title(case, fontsize=11)
    leg = _legend(fig, ax)
    declutter(fig, labels, keep_out=[leg] if leg is not None else [])
    return fig


def methods_of_dict(*dicts) -> list[str]:
    import pandas as pd

    names = list(dict.fromkeys(m for d in dicts for m in d))
    return methods_of(pd.DataFrame({"method": names})) if names else []


#: the two views of a tendon-robot case: (vertical axis index, its name)
TRACKER_VIEWS = ((0, "x"), (1, "y"))


def tracker_case_figure(case: str, *, length_mm: float, points=None, fits=None, loads=None, truth=None, true_shape=None):
    """A tendon-robot case as two orthogonal projections in mm: x-z above y-z, equal scales, a shared z axis.

    Tracked markers, each method's model curve, the estimated loads (arrows, projected, labelled
    with the magnitude in the view where they show most), the true shape and load locations.
    960 px wide at :data:`DPI`; the legend below the plots; labels moved apart so none overlaps.
    """
    fits, loads = fits or {}, loads or {}
    arrow = _arrow_scale(loads, length_mm if np.isfinite(length_mm) else 100.0)
    ref_curve = next(iter(fits.values())) if fits else true_shape
    arrows = []  # (method, base (3,), F_scaled (3,), magnitude)
    for meth in methods_of_dict(fits, loads):
        curve = fits.get(meth, ref_curve)
        if meth in loads and curve is not None and arrow > 0:
            for r in loads[meth].itertuples():
                if np.isfinite(r.s_mm):
                    arrows.append((meth, _curve_point(curve, r.s_mm), arrow * np.array([r.fx_N, r.fy_N, r.fz_N]), r.magnitude_N))
    pts = [a for a in (points, None if true_shape is None else true_shape[:, 1:4], *[c[:, 1:4] for c in fits.values()]) if a is not None and len(a)]
    pts.append(np.zeros((1, 3)))
    pts += [np.stack([b, b - F]) for _, b, F, _ in arrows]
    P3 = np.concatenate(pts)
    L = length_mm if np.isfinite(length_mm) and length_mm > 0 else float(np.ptp(P3[:, 2]) or 1.0)
    pad = 0.05 * L
    zlo, zhi = P3[:, 2].min() - pad, P3[:, 2].max() + pad
    lims = {}
    for k, _ in TRACKER_VIEWS:
        c, half = 0.5 * (P3[:, k].min() + P3[:, k].max()), 0.5 * max(np.ptp(P3[:, k]) + 2 * pad, 0.15 * L)
        lims[k] = (c - half, c + half)
    spans = [lims[k][1] - lims[k][0] for k, _ in TRACKER_VIEWS]
    axes_w = CASE_WIDTH_IN - 1.0
    height = float(np.clip(axes_w * sum(spans) / (zhi - zlo) + 2.0, 4.0, 11.0))
    fig, axes = _case_figure(height, nrows=2, sharex=True, gridspec_kw={"height_ratios": spans})
    labels = []
    for ax, (k, name) in zip(axes, TRACKER_VIEWS):
        if true_shape is not None and len(true_shape):
            ax.plot(true_shape[:, 3], true_shape[:, 1 + k], color=TRUTH_COLOR, lw=0.9, ls=":", label="true shape")
        if points is not None and len(points):
            ax.plot(points[:, 2], points[:, k], "o", ms=5, color="#e69f00", mec="#7a5500", mew=0.6, ls="none", label="markers", zorder=4)
        for meth in methods_of_dict(fits, loads):
            if meth in fits:
                c = fits[meth]
                ax.plot(c[:, 3], c[:, 1 + k], color=_color(meth), lw=1.5, label=f"{meth} model")
        seen = set()
        for meth, b, F, mag in arrows:
            col = _color(meth)
            a = b - F
            if np.hypot(F[2], F[k]) > 1e-9 * L:
                ax.annotate("", xy=(b[2], b[k]), xytext=(a[2], a[k]), arrowprops=dict(arrowstyle="-|>", color=col, lw=1.8, shrinkA=0, shrinkB=0))
            # the label goes where the load shows most (the other view sees it end-on)
            other = TRACKER_VIEWS[1][0] if k == TRACKER_VIEWS[0][0] else TRACKER_VIEWS[0][0]
            if abs(F[k]) >= abs(F[other]):
                labels.append(_label(ax, (a[2], a[k]), f"{mag:.2f} N", col))
            if meth not in seen:
                ax.plot([], [], color=col, lw=1.8, label=f"{meth} loads")
                seen.add(meth)
        if truth is not None and len(truth):
            curve = true_shape if true_shape is not None else ref_curve
            if curve is not None:
                q = np.array([_curve_point(curve, s) for s in truth["s_mm"] if np.isfinite(s)])
                if len(q):
                    ax.plot(q[:, 2], q[:, k], marker="X", ms=9, color=TRUTH_COLOR, mec="white", mew=0.8, ls="none", label="true load location", zorder=5)
        ax.set_xlim(zlo, zhi)
        ax.set_ylim(*lims[k])
        ax.set_aspect("equal", adjustable="box")
        ax.set_ylabel(f"{name} [mm]")
        ax.grid(alpha=0.25, lw=0.5)
        ax.set_title(f"{case}: {name}-z view", fontsize=10)
    axes[-1].set_xlabel("z [mm] (along the base tangent)")
    leg = _legend(fig, axes[0])
    declutter(fig, labels, keep_out=[leg] if leg is not None else [])
    return fig


# ---------------------------------------------------------------- mechanics (section 3.1)


def fig_3_2(table):
    """RMS deflection vs harmonic N: eq. 3.4 (line) and the Cosserat model (markers)."""
    fig, ax = _figure(figsize=(5.2, 3.4))
    N = table["N"].to_numpy()
    Nf = np.linspace(N.min(), N.max(), 200)
    r0 = table["eq_3_4_rms_m"].iloc[0] * N.min() ** 4
    ax.semilogy(Nf, r0 / Nf**4, color="#444", lw=1.2, label="eq. 3.4 (Euler-Bernoulli)")
    ax.semilogy(N, table["model_rms_m"], "o", color=_color("fourier"), label="Cosserat rod, pinned ends")
    ax.set_xlabel("harmonic N (omega = N pi rad/m)")
    ax.set_ylabel("RMS deflection [m]")
    ax.set_title("Fig. 3.2: sine load A sin(N pi s), A = 16 pi^4 N/m", fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def fig_3_3(table, s, shapes, mu_mm):
    """Two loads, one with a sizeable axial part, that bend the rod alike."""
    fig, (a1, a2) = _figure(1, 2, figsize=(8.4, 3.2), gridspec_kw={"width_ratios": [1.5, 1]})
    for (Fa, p), ls in zip(shapes.items(), ["-", "--", "-.", ":", (0, (5, 1))]):
        row = table[table["Fa_N"] == Fa].iloc[0]
        a1.plot(p[:, 2] * 1e3, p[:, 0] * 1e3, ls=ls, lw=1.2, label=f"|F| = {row.magnitude_N:.3f} N at {row.angle_deg:.0f} deg")
    a1.axvline(mu_mm, color="#999", lw=0.6)
    a1.set_xlabel("z [mm]")
    a1.set_ylabel("x [mm]")
    a1.set_title("centrelines (load at the grey line)", fontsize=9)
    a1.legend(fontsize=7)
    a2.plot(table["angle_deg"], table["max_shape_diff_m"] * 1e3, "o-", color=_color("dirac"))
    a2.set_xlabel("load angle from the normal [deg]")
    a2.set_ylabel("max shape difference [mm]")
    a2.set_title("difference to the normal load", fontsize=9)
    a2.grid(alpha=0.3)
    fig.suptitle("Fig. 3.3: axial ambiguity (200 mm rod)", fontsize=10)
    fig.tight_layout()
    return fig


def fig_3_5_3_6(table, model: bool):
    """Sensitivities of a tip-deflection measurement vs load location, per load (eq. 3.6 / model)."""
    fig, axes = _figure(1, 2, figsize=(8.4, 3.3))
    cmap = matplotlib.colormaps["viridis"]
    Fs = sorted(table["F_N"].unique())
    for (ax, lin, mod, lab) in zip(axes, ("eq_3_6_dF_ddelta_N_per_m", "eq_3_6_dmu_ddelta"), ("model_dF_ddelta_N_per_m", "model_dmu_ddelta"), ("dF/d delta [N/m]", "d mu/d delta [-]")):
        for i, F in enumerate(Fs):
            g = table[table["F_N"] == F].sort_values("mu_m")
            c = cmap(i / max(len(Fs) - 1, 1))
            ax.semilogy(g["mu_m"], g[lin], color=c, lw=1.1, label=f"F = {F:g} N")
            if model:
                ax.semilogy(g["mu_m"], g[mod], "o", ms=4, mfc="none", color=c)
        if model:
            ax.plot([], [], color="#444", label="line: eq. 3.6")
            ax.plot([], [], "o", mfc="none", color="#444", label="circles: Cosserat")
        ax.set_xlabel("load location mu [m]")
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3, which="both")
    axes[1].legend(fontsize=6.5, ncol=1)
    fig.suptitle("Fig. 3.6: Cosserat model against eq. 3.6" if model else "Fig. 3.5: eq. 3.6, L = 1 m, EI = 1 N m^2", fontsize=10)
    fig.tight_layout()
    return fig
