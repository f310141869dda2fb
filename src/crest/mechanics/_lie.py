"""Rotations and rigid motions: ``hat``, ``vee``, exponential and logarithm on SO(3) and SE(3).

Vectorised over leading axes.  A twist is ordered ``xi = [v, w]`` (translation
first, like a wrench ``[F, M]``); ``se3_log(g)`` of ``g = [[R, p], [0, 1]]`` is
the twist whose exponential is ``g``.
"""

from __future__ import annotations

import numpy as np


def hat(w) -> np.ndarray:
    """``(..., 3) -> (..., 3, 3)``: the skew matrix with ``hat(a) @ b == a x b``."""
    w = np.asarray(w, dtype=float)
    out = np.zeros(w.shape[:-1] + (3, 3))
    out[..., 0, 1] = -w[..., 2]
    out[..., 0, 2] = w[..., 1]
    out[..., 1, 0] = w[..., 2]
    out[..., 1, 2] = -w[..., 0]
    out[..., 2, 0] = -w[..., 1]
    out[..., 2, 1] = w[..., 0]
    return out


def vee(W) -> np.ndarray:
    """Inverse of :func:`hat` (takes the skew part)."""
    W = np.asarray(W, dtype=float)
    return 0.5 * np.stack([W[..., 2, 1] - W[..., 1, 2], W[..., 0, 2] - W[..., 2, 0], W[..., 1, 0] - W[..., 0, 1]], axis=-1)


def _coeffs(t):
    """``sin t / t`` and ``(1 - cos t) / t^2`` and ``(t - sin t) / t^3``, stable at 0."""
    small = t < 1e-4
    ts = np.where(small, 1.0, t)
    t2 = t * t
    a = np.where(small, 1 - t2 / 6 + t2 * t2 / 120, np.sin(ts) / ts)
    b = np.where(small, 0.5 - t2 / 24 + t2 * t2 / 720, (1 - np.cos(ts)) / ts**2)
    c = np.where(small, 1 / 6 - t2 / 120 + t2 * t2 / 5040, (ts - np.sin(ts)) / ts**3)
    return a, b, c


def so3_exp(w) -> np.ndarray:
    """Rodrigues: ``(..., 3) -> (..., 3, 3)``."""
    w = np.asarray(w, dtype=float)
    t = np.linalg.norm(w, axis=-1)
    a, b, _ = _coeffs(t)
    W = hat(w)
    return np.eye(3) + a[..., None, None] * W + b[..., None, None] * (W @ W)


def so3_log(R) -> np.ndarray:
    """``(..., 3, 3) -> (..., 3)``, angle in ``[0, pi]``; robust near 0 and pi (via a unit quaternion)."""
    R = np.asarray(R, dtype=float)
    tr = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    # Shepperd: pick the largest of 4 candidates for numerical safety
    cand = np.stack([tr, R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]], axis=-1)
    k = np.argmax(cand, axis=-1)
    d21 = R[..., 2, 1] - R[..., 1, 2]
    d02 = R[..., 0, 2] - R[..., 2, 0]
    d10 = R[..., 1, 0] - R[..., 0, 1]
    s01 = R[..., 0, 1] + R[..., 1, 0]
    s02 = R[..., 0, 2] + R[..., 2, 0]
    s12 = R[..., 1, 2] + R[..., 2, 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        r0 = np.sqrt(np.maximum(1 + tr, 0.0))
        r1 = np.sqrt(np.maximum(1 + 2 * R[..., 0, 0] - tr, 0.0))
        r2 = np.sqrt(np.maximum(1 + 2 * R[..., 1, 1] - tr, 0.0))
        r3 = np.sqrt(np.maximum(1 + 2 * R[..., 2, 2] - tr, 0.0))
        c0 = np.stack([r0 * r0, d21, d02, d10], axis=-1) / (2 * r0[..., None])
        c1 = np.stack([d21, r1 * r1, s01, s02], axis=-1) / (2 * r1[..., None])
        c2 = np.stack([d02, s01, r2 * r2, s12], axis=-1) / (2 * r2[..., None])
        c3 = np.stack([d10, s02, s12, r3 * r3], axis=-1) / (2 * r3[..., None])
    C = np.stack([c0, c1, c2, c3], axis=-2)
    q = np.take_along_axis(C, k[..., None, None], axis=-2)[..., 0, :]
    q = np.where(q[..., :1] < 0, -q, q)  # w >= 0: angle in [0, pi]
    sv = np.linalg.norm(q[..., 1:], axis=-1)
    ang = 2 * np.arctan2(sv, q[..., 0])
    small = sv < 1e-12
    f = np.where(small, 2.0 / np.maximum(q[..., 0], 1e-300), ang / np.where(small, 1.0, sv))
    return f[..., None] * q[..., 1:]


def so3_left_jacobian_inv(phi) -> np.ndarray:
    """``J_l^{-1}(phi)``: ``log(exp(a^) exp(phi^)) = phi + J_l^{-1}(phi) a + O(a^2)``."""
    phi = np.asarray(phi, dtype=float)
    t = np.linalg.norm(phi, axis=-1)
    small = t < 1e-4
    ts = np.where(small, 1.0, t)
    coef = np.where(small, 1 / 12 + t * t / 720, 1 / ts**2 - (1 + np.cos(ts)) / (2 * ts * np.sin(ts)))
    P = hat(phi)
    return np.eye(3) - 0.5 * P + coef[..., None, None] * (P @ P)


def se3(R, p) -> np.ndarray:
    """Homogeneous ``(..., 4, 4)`` from ``R (..., 3, 3)`` and ``p (..., 3)``."""
    R = np.asarray(R, dtype=float)
    g = np.zeros(R.shape[:-2] + (4, 4))
    g[..., :3, :3] = R
    g[..., :3, 3] = p
    g[..., 3, 3] = 1.0
    return g


def se3_exp(xi) -> np.ndarray:
    """``xi = [v, w] (..., 6) -> g (..., 4, 4)``."""
    xi = np.asarray(xi, dtype=float)
    v, w = xi[..., :3], xi[..., 3:]
    t = np.linalg.norm(w, axis=-1)
    _, b, c = _coeffs(t)
    W = hat(w)
    V = np.eye(3) + b[..., None, None] * W + c[..., None, None] * (W @ W)
    return se3(so3_exp(w), np.einsum("...ij,...j->...i", V, v))


def se3_log(g) -> np.ndarray:
    """``g (..., 4, 4) -> xi = [v, w] (..., 6)``, inverse of :func:`se3_exp`."""
    g = np.asarray(g, dtype=float)
    w = so3_log(g[..., :3, :3])
    t = np.linalg.norm(w, axis=-1)
    small = t < 1e-4
    ts = np.where(small, 1.0, t)
    coef = np.where(small, 1 / 12 + t * t / 720, 1 / ts**2 - (1 + np.cos(ts)) / (2 * ts * np.sin(ts)))
    W = hat(w)
    Vinv = np.eye(3) - 0.5 * W + coef[..., None, None] * (W @ W)
    return np.concatenate([np.einsum("...ij,...j->...i", Vinv, g[..., :3, 3]), w], axis=-1)


def se3_inv(g) -> np.ndarray:
    g = np.asarray(g, dtype=float)
    Rt = np.swapaxes(g[..., :3, :3], -1, -2)
    return se3(Rt, -np.einsum("...ij,...j->...i", Rt, g[..., :3, 3]))
