"""Arc length of a smoothed centreline and resampling at even arc-length spacing."""

from __future__ import annotations

import numpy as np
from scipy.interpolate import make_lsq_spline


def chord_length(points: np.ndarray) -> np.ndarray:
    """Cumulative chord length (M,) of a polyline (M, D), starting at 0."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def smooth_curve(points: np.ndarray, lam: np.ndarray, lam0: float, lam1: float, knot_spacing: float):
    """Least-squares cubic B-spline ``r(lam)`` (D-valued) through noisy ``points`` (M, D) at ``lam``.

    The spline's domain is ``[lam0, lam1]`` (which may extend a little beyond
    the data, e.g. to the base and tip); interior knots every ``knot_spacing``.
    """
    span = lam1 - lam0
    n_int = max(int(np.floor(span / knot_spacing)) - 1, 0)
    inner = list(np.linspace(lam0, lam1, n_int + 2)[1:-1])
    # Schoenberg-Whitney: merge knot intervals that hold fewer than 2 data (gaps in the data)
    while inner:
        counts = np.histogram(lam, np.concatenate([[lam0], inner, [lam1]]))[0]
        bad = np.nonzero(counts < 2)[0]
        if bad.size == 0:
            break
        del inner[min(bad[0], len(inner) - 1)]
    knots = np.concatenate([[lam0] * 4, inner, [lam1] * 4])
    return make_lsq_spline(lam, points, knots, k=3)


def arc_table(curve, lam0: float, lam1: float, step: float = 2.0):
    """``(lam, s)`` on a fine grid: arc length ``s`` of ``curve`` from ``lam0`` (Gauss-Legendre per cell)."""
    n = max(int(np.ceil((lam1 - lam0) / step)), 1)
    grid = np.linspace(lam0, lam1, n + 1)
    xg, wg = np.polynomial.legendre.leggauss(4)
    h = np.diff(grid)
    mid = 0.5 * (grid[1:] + grid[:-1])
    q = mid[:, None] + 0.5 * h[:, None] * xg[None, :]
    speed = np.linalg.norm(curve(q.ravel(), 1), axis=-1).reshape(q.shape)
    ds = 0.5 * h * (speed * wg[None, :]).sum(axis=1)
    return grid, np.concatenate([[0.0], np.cumsum(ds)])


def resample_even(curve, lam0: float, lam1: float, spacing: float):
    """Points of ``curve`` evenly spaced in arc length from ``lam0`` to ``lam1``, both ends included.

    Returns ``(s, points)``: ``N = round(S / spacing) + 1`` points (at least 2),
    ``s`` from 0 to the arc length ``S`` in steps of ``S / (N - 1)``.
    """
    lam, s = arc_table(curve, lam0, lam1)
    total = s[-1]
    n = max(int(round(total / spacing)) + 1, 2)
    s_out = np.linspace(0.0, total, n)
    lam_out = np.interp(s_out, s, lam)
    lam_out[0], lam_out[-1] = lam0, lam1
    return s_out, curve(lam_out)
