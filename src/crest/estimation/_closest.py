"""Closest points on a batch of cubic-Hermite curves (compiled)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def _eval(s, p, dp, b, j, x, out_p, out_d1, out_d2):
    h = s[b, j + 1] - s[b, j]
    t = (x - s[b, j]) / h
    t2 = t * t
    h00 = (1 + 2 * t) * (1 - t) ** 2
    h10 = t * (1 - t) ** 2
    h01 = t2 * (3 - 2 * t)
    h11 = t2 * (t - 1)
    d00 = 6 * t2 - 6 * t
    d10 = 3 * t2 - 4 * t + 1
    d01 = -6 * t2 + 6 * t
    d11 = 3 * t2 - 2 * t
    e00 = 12 * t - 6
    e10 = 6 * t - 4
    e01 = -12 * t + 6
    e11 = 6 * t - 2
    for i in range(3):
        a0 = p[b, j, i]
        a1 = p[b, j + 1, i]
        m0 = h * dp[b, j, i]
        m1 = h * dp[b, j + 1, i]
        out_p[i] = h00 * a0 + h10 * m0 + h01 * a1 + h11 * m1
        out_d1[i] = (d00 * a0 + d10 * m0 + d01 * a1 + d11 * m1) / h
        out_d2[i] = (e00 * a0 + e10 * m0 + e01 * a1 + e11 * m1) / (h * h)


@njit(cache=True, inline="always")
def _segment(s, b, x):
    # last j with s[b, j] <= x, skipping zero-length steps, j <= N-1
    N1 = s.shape[1]
    lo = 0
    hi = N1 - 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if s[b, mid] <= x:
            lo = mid
        else:
            hi = mid
    j = lo
    while j < N1 - 2 and s[b, j + 1] - s[b, j] <= 0.0:
        j += 1
    while j > 0 and s[b, j + 1] - s[b, j] <= 0.0:
        j -= 1
    return j


@njit(cache=True)
def closest_points(s, p, dp, q, guess, s_out, d_out, t_out):
    """Project points ``q`` (B, Q, 3) onto curves (B rows of ``s`` (B, N+1) ascending,
    ``p``/``dp`` (B, N+1, 3)).  Newton on ``(p(x) - q) . p'(x) = 0`` from ``guess``
    (B, Q), clamped to ``[s[:, 0], s[:, -1]]``.  Writes the arc length ``s_out``,
    the vector ``d_out = p(x) - q`` and the unit tangent ``t_out`` there.
    """
    B, Q = guess.shape
    pp = np.empty(3)
    d1 = np.empty(3)
    d2 = np.empty(3)
    for b in range(B):
        s_lo = s[b, 0]
        s_hi = s[b, s.shape[1] - 1]
        for k in range(Q):
            x = min(max(guess[b, k], s_lo), s_hi)
            for _ in range(40):
                j = _segment(s, b, x)
                _eval(s, p, dp, b, j, x, pp, d1, d2)
                phi = 0.0
                dphi = 0.0
                for i in range(3):
                    r = pp[i] - q[b, k, i]
                    phi += r * d1[i]
                    dphi += d1[i] * d1[i] + r * d2[i]
                g = 0.0
                for i in range(3):
                    g += d1[i] * d1[i]
                if dphi <= 0.1 * g:
                    dphi = g
                dx = -phi / dphi
                lim = 0.02 * (s_hi - s_lo)
                if dx > lim:
                    dx = lim
                elif dx < -lim:
                    dx = -lim
                xn = min(max(x + dx, s_lo), s_hi)
                done = abs(xn - x) <= 1e-15 * (s_hi - s_lo) + 1e-300
                x = xn
                if done:
                    break
            j = _segment(s, b, x)
            _eval(s, p, dp, b, j, x, pp, d1, d2)
            nrm = np.sqrt(d1[0] ** 2 + d1[1] ** 2 + d1[2] ** 2)
            s_out[b, k] = x
            for i in range(3):
                d_out[b, k, i] = pp[i] - q[b, k, i]
                t_out[b, k, i] = d1[i] / nrm
