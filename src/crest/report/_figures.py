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


def save_png(fig, path, dpi: int = DPI) -> tuple[int, int]:
    """Write ``fig`` as an 256-colour octree-palette PNG (~20 kB for a photo-backed case figure) and close it; returns (width, height) px."""
    from PIL import Image

    from ..pipeline._io import atomic_write_bytes

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    buf.seek(0)
    img = Image.open(buf).convert("RGB").quantize(colors=256, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE)
    out = io.BytesIO()
    img.save(out, format="PNG", optimize=True)
    atomic_write_bytes(path, out.getvalue())
    return img.size


def _curve_point(curve, s_mm):
    """Position (3,) [mm] on a sampled curve (M, 4: s, x, y, z) at arc length ``s_mm``."""
    return np.array([np.interp(s_mm, curve[:, 0], curve[:, k]) for k in (1, 2, 3)])


def _arrow_scale(loads: dict, length_mm: float, frac: float = 0.18) -> float:
    mags = [np.linalg.norm(r[["fx_N", "fy_N", "fz_N"]].to_numpy(float), axis=1).max() for r in loads.values() if len(r)]
    mags = [m for m in mags if np.isfinite(m) and m > 0]
    return frac * length_mm / max(mags) if mags else 0.0


def rod_case_figure(case: str, *, length_mm: float, points=None, fits=None, loads=None, distributions=None, truth=None, true_shape=None, image=None, to_px=None):
    """One rod case in the style of Fig. 3.7.

    ``points`` (N, 3) extracted centreline [mm, base frame]; ``fits`` {method: (M, 4)
    [s, x, y, z] mm} model curves; ``loads`` {method: estimates rows with load > 0};
    ``distributions`` {method: (M, 4) [s, fx, fy, fz] N/mm}; ``truth`` truth rows with
    load > 0; ``true_shape`` (M, 4) [s, x, y, z] mm; ``image`` (H, W, 3) RGB with
    ``to_px`` mapping base-frame mm (..., 3) to pixels (..., 2).  Without an image the
    plot is in the base frame (z right, x up), mm.
    """
    fits, loads, distributions = fits or {}, loads or {}, distributions or {}
    if image is not None and to_px is not None:
        def P(p):  # noqa: E306
            return to_px(np.asarray(p, float))
    else:
        def P(p):  # noqa: E306
            p = np.asarray(p, float)
            return np.stack([p[..., 2], p[..., 0]], axis=-1)
    fig, ax = _figure(figsize=(6.4, 3.6))
    everything = [P(c[:, 1:4]) for c in fits.values()]
    if points is not None and len(points):
        everything.append(P(points))
    if true_shape is not None and len(true_shape):
        everything.append(P(true_shape[:, 1:4]))
    allpts = np.concatenate(everything) if everything else np.zeros((1, 2))
    scale_px = np.linalg.norm(P([[0, 0, length_mm]]) - P([[0, 0, 0]]))
    pad = 0.08 * scale_px
    lo, hi = allpts.min(axis=0) - pad, allpts.max(axis=0) + pad
    if image is not None and to_px is not None:
        H, W = image.shape[:2]
        c0, r0 = int(max(lo[0] - pad, 0)), int(max(lo[1] - 2 * pad, 0))
        c1, r1 = int(min(hi[0] + pad, W)), int(min(hi[1] + 2 * pad, H))
        ax.imshow(image[r0:r1, c0:c1], extent=(c0 - 0.5, c1 - 0.5, r1 - 0.5, r0 - 0.5), interpolation="antialiased")
        ax.set_xlim(c0, c1)
        ax.set_ylim(r1, r0)
        ax.set_xlabel("image column [px]")
        ax.set_ylabel("row [px]")
    else:
        ax.set_xlabel("z [mm]")
        ax.set_ylabel("x [mm]")
        ax.set_aspect("equal", adjustable="datalim")
    if true_shape is not None and len(true_shape):
        q = P(true_shape[:, 1:4])
        ax.plot(q[:, 0], q[:, 1], color=TRUTH_COLOR, lw=0.8, ls=":", label="true shape")
    if points is not None and len(points):
        q = P(points[:: max(1, len(points) // 70)])  # at most ~70 markers: the curve stays visible
        ax.plot(q[:, 0], q[:, 1], "o", ms=2.2, mfc="none", mec="#ffcc00" if image is not None else "#555", mew=0.7, label="extracted points")
    arrow = _arrow_scale(loads, length_mm)
    ref_curve = next(iter(fits.values())) if fits else (true_shape if true_shape is not None else None)
    for meth in methods_of_dict(fits, loads):
        col = _color(meth)
        if meth in fits:
            q = P(fits[meth][:, 1:4])
            ax.plot(q[:, 0], q[:, 1], color=col, lw=1.3, label=f"{meth} model")
        curve = fits.get(meth, ref_curve)
        if meth in distributions and curve is not None:
            d = distributions[meth]
            idx = np.linspace(0, len(d) - 1, min(len(d), 40)).astype(int)
            fmax = np.abs(d[:, 1:4]).max()
            if fmax > 0:
                k = 0.12 * length_mm / fmax
                for i in idx:
                    base = _curve_point(curve, d[i, 0])
                    tail = base - k * d[i, 1:4]
                    a, b = P(tail), P(base)
                    ax.plot([a[0], b[0]], [a[1], b[1]], color=col, lw=0.7, alpha=0.8)
        if meth in loads and arrow > 0 and curve is not None:
            spread = meth in distributions  # a distribution is drawn as such; its peaks get a tick and a label
            for r in loads[meth].itertuples():
                if not np.isfinite(r.s_mm):
                    continue
                base = _curve_point(curve, r.s_mm)
                F = np.array([r.fx_N, r.fy_N, r.fz_N])
                a, b = P(base - arrow * F), P(base)
                if spread:
                    ax.plot(b[0], b[1], marker="|", ms=10, mew=2, color=col)
                    a = b + 0.35 * (a - b)
                else:
                    ax.annotate("", xy=b, xytext=a, arrowprops=dict(arrowstyle="-|>", color=col, lw=1.6, shrinkA=0, shrinkB=0))
                ax.text(a[0], a[1], f"{r.magnitude_N:.2f} N", color=col, fontsize=7, ha="center", va="center",
                        bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.75))
    if truth is not None and len(truth) and (true_shape is not None or ref_curve is not None):
        curve = true_shape if true_shape is not None else ref_curve
        for r in truth.itertuples():
            if np.isfinite(r.s_mm):
                q = P(_curve_point(curve, r.s_mm))
                ax.plot(q[0], q[1], marker="X", ms=8, color=TRUTH_COLOR, mec="white", mew=0.8, ls="none")
        ax.plot([], [], marker="X", color=TRUTH_COLOR, ls="none", label="true load location")
    ax.set_title(case, fontsize=10)
    ax.legend(fontsize=7, loc="best", framealpha=0.85)
    fig.tight_layout()
    return fig


def methods_of_dict(*dicts) -> list[str]:
    import pandas as pd

    names = list(dict.fromkeys(m for d in dicts for m in d))
    return methods_of(pd.DataFrame({"method": names})) if names else []


def tracker_case_figure(case: str, *, length_mm: float, points=None, fits=None, loads=None, truth=None, true_shape=None):
    """A tendon-robot case in 3D: tracked markers, model curve, estimated loads, true locations."""
    fits, loads = fits or {}, loads or {}
    import mpl_toolkits.mplot3d  # noqa: F401  (registers the 3d projection)

    fig = MplFigure(figsize=(5.6, 4.4))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(projection="3d")
    if true_shape is not None and len(true_shape):
        ax.plot(true_shape[:, 3], true_shape[:, 1], true_shape[:, 2], color=TRUTH_COLOR, lw=0.8, ls=":", label="true shape")
    if points is not None and len(points):
        ax.scatter(points[:, 2], points[:, 0], points[:, 1], s=14, color="#e69f00", depthshade=False, label="markers")
    arrow = _arrow_scale(loads, length_mm)
    ref_curve = next(iter(fits.values())) if fits else true_shape
    for meth in methods_of_dict(fits, loads):
        col = _color(meth)
        if meth in fits:
            c = fits[meth]
            ax.plot(c[:, 3], c[:, 1], c[:, 2], color=col, lw=1.4, label=f"{meth} model")
        curve = fits.get(meth, ref_curve)
        if meth in loads and curve is not None and arrow > 0:
            for r in loads[meth].itertuples():
                if not np.isfinite(r.s_mm):
                    continue
                b = _curve_point(curve, r.s_mm)
                F = arrow * np.array([r.fx_N, r.fy_N, r.fz_N])
                a = b - F
                ax.quiver(a[2], a[0], a[1], F[2], F[0], F[1], color=col, arrow_length_ratio=0.25, lw=1.5)
                ax.text(a[2], a[0], a[1], f"{r.magnitude_N:.2f} N", color=col, fontsize=7)
            ax.plot([], [], color=col, lw=1.5, label=f"{meth} loads")
    if truth is not None and len(truth):
        curve = true_shape if true_shape is not None else ref_curve
        if curve is not None:
            q = np.array([_curve_point(curve, s) for s in truth["s_mm"] if np.isfinite(s)])
            if len(q):
                ax.scatter(q[:, 2], q[:, 0], q[:, 1], marker="X", s=60, color=TRUTH_COLOR, depthshade=False, label="true load location")
    # equal scales on a cube around everything drawn (a planar case keeps its depth)
    pts = [a for a in (points, None if true_shape is None else true_shape[:, 1:4], *[c[:, 1:4] for c in fits.values()]) if a is not None and len(a)]
    if pts:
        P3 = np.concatenate(pts)
        lo, hi = P3.min(axis=0), P3.max(axis=0)
        c, r = 0.5 * (lo + hi), 0.55 * max(float((hi - lo).max()), 1e-3)
        ax.set_xlim(c[2] - r, c[2] + r)
        ax.set_ylim(c[0] - r, c[0] + r)
        ax.set_zlim(c[1] - r, c[1] + r)
        ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=22, azim=-58)
    ax.set_xlabel("z [mm]", fontsize=8)
    ax.set_ylabel("x [mm]", fontsize=8)
    ax.set_zlabel("y [mm]", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.set_title(case, fontsize=10)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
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
