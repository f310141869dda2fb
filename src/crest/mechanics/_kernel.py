"""Compiled fixed-step RK4 kernel for the static Cosserat rod (eqs. 1.1-1.3).

State layout, per row ``y`` (length 18), all in the global (base) frame:

====== ======== =====================================
index  symbol   meaning
====== ======== =====================================
0:3    p        centreline position [m]
3:12   R        material orientation, row-major 3x3
12:15  n        internal force [N]
15:18  m        internal moment [N m]
====== ======== =====================================

The ODEs are those of the dissertation, eq. 1.1-1.3 with ``l = 0``::

    v  = Kse^-1 R^T n + v*        u = Kbt^-1 R^T m        (v* = e3, u* = 0)
    p' = R v                      R' = R u^
    n' = -f                       m' = -p' x n

``f = R f_l + f_g``: a distributed force given in the local (body) frame plus
one given in the global frame.  Point forces are jumps of ``n`` at grid nodes:
``n(s+) = n(s-) - (R F_l + F_g)``.

The kernel is compiled with numba (cached on disk).  A loop in plain numpy was
measured ~60x slower for one rod (see ``benchmarks/README.md``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

STATE_SIZE = 18


@njit(cache=True, fastmath=False, inline="always")
def _deriv(y, fl0, fl1, fl2, fg0, fg1, fg2, kse_inv, kbt_inv, dy):
    # R row-major
    r00 = y[3]
    r01 = y[4]
    r02 = y[5]
    r10 = y[6]
    r11 = y[7]
    r12 = y[8]
    r20 = y[9]
    r21 = y[10]
    r22 = y[11]
    n0 = y[12]
    n1 = y[13]
    n2 = y[14]
    m0 = y[15]
    m1 = y[16]
    m2 = y[17]
    # v = Kse^-1 R^T n + e3
    v0 = kse_inv[0] * (r00 * n0 + r10 * n1 + r20 * n2)
    v1 = kse_inv[1] * (r01 * n0 + r11 * n1 + r21 * n2)
    v2 = kse_inv[2] * (r02 * n0 + r12 * n1 + r22 * n2) + 1.0
    # u = Kbt^-1 R^T m
    u0 = kbt_inv[0] * (r00 * m0 + r10 * m1 + r20 * m2)
    u1 = kbt_inv[1] * (r01 * m0 + r11 * m1 + r21 * m2)
    u2 = kbt_inv[2] * (r02 * m0 + r12 * m1 + r22 * m2)
    # p' = R v
    dp0 = r00 * v0 + r01 * v1 + r02 * v2
    dp1 = r10 * v0 + r11 * v1 + r12 * v2
    dp2 = r20 * v0 + r21 * v1 + r22 * v2
    dy[0] = dp0
    dy[1] = dp1
    dy[2] = dp2
    # R' = R u^,  u^ = [[0,-u2,u1],[u2,0,-u0],[-u1,u0,0]]
    dy[3] = r01 * u2 - r02 * u1
    dy[4] = -r00 * u2 + r02 * u0
    dy[5] = r00 * u1 - r01 * u0
    dy[6] = r11 * u2 - r12 * u1
    dy[7] = -r10 * u2 + r12 * u0
    dy[8] = r10 * u1 - r11 * u0
    dy[9] = r21 * u2 - r22 * u1
    dy[10] = -r20 * u2 + r22 * u0
    dy[11] = r20 * u1 - r21 * u0
    # n' = -(R f_l + f_g)
    dy[12] = -(r00 * fl0 + r01 * fl1 + r02 * fl2 + fg0)
    dy[13] = -(r10 * fl0 + r11 * fl1 + r12 * fl2 + fg1)
    dy[14] = -(r20 * fl0 + r21 * fl1 + r22 * fl2 + fg2)
    # m' = -p' x n
    dy[15] = -(dp1 * n2 - dp2 * n1)
    dy[16] = -(dp2 * n0 - dp0 * n2)
    dy[17] = -(dp0 * n1 - dp1 * n0)


@njit(cache=True, inline="always")
def _jump(y, F):
    """Apply a point force ``F = [F_l (3), F_g (3)]`` at the current state."""
    for i in range(3):
        y[12 + i] -= y[3 + 3 * i] * F[0] + y[4 + 3 * i] * F[1] + y[5 + 3 * i] * F[2] + F[3 + i]


@njit(cache=True)
def integrate_rk4(y0, s, f_nodes, f_mid, F_nodes, has_jump, kse_inv, kbt_inv, out):
    """Classical RK4 over a per-row grid.

    y0       (B, 18)       state at ``s[:, 0]`` before any jump there
    s        (B, N+1)      grid; steps ``h = s[:, j+1] - s[:, j]`` (may be 0)
    f_nodes  (B, N+1, 6)   distributed force at nodes: [local xyz, global xyz]
    f_mid    (B, N, 6)     the same at step midpoints
    F_nodes  (B, N+1, 6)   point forces at nodes: [local xyz, global xyz]
    has_jump (N+1,)        bool: whether node j carries a point force (any row)
    out      (B, N+1, 18)  states at the nodes (after the node's jump)
    """
    B = y0.shape[0]
    N = s.shape[1] - 1
    k1 = np.empty(STATE_SIZE)
    k2 = np.empty(STATE_SIZE)
    k3 = np.empty(STATE_SIZE)
    k4 = np.empty(STATE_SIZE)
    y = np.empty(STATE_SIZE)
    yt = np.empty(STATE_SIZE)
    for b in range(B):
        for i in range(STATE_SIZE):
            y[i] = y0[b, i]
        if has_jump[0]:
            _jump(y, F_nodes[b, 0])
        for i in range(STATE_SIZE):
            out[b, 0, i] = y[i]
        for j in range(N):
            h = s[b, j + 1] - s[b, j]
            fa = f_nodes[b, j]
            fm = f_mid[b, j]
            fb = f_nodes[b, j + 1]
            _deriv(y, fa[0], fa[1], fa[2], fa[3], fa[4], fa[5], kse_inv, kbt_inv, k1)
            for i in range(STATE_SIZE):
                yt[i] = y[i] + 0.5 * h * k1[i]
            _deriv(yt, fm[0], fm[1], fm[2], fm[3], fm[4], fm[5], kse_inv, kbt_inv, k2)
            for i in range(STATE_SIZE):
                yt[i] = y[i] + 0.5 * h * k2[i]
            _deriv(yt, fm[0], fm[1], fm[2], fm[3], fm[4], fm[5], kse_inv, kbt_inv, k3)
            for i in range(STATE_SIZE):
                yt[i] = y[i] + h * k3[i]
            _deriv(yt, fb[0], fb[1], fb[2], fb[3], fb[4], fb[5], kse_inv, kbt_inv, k4)
            for i in range(STATE_SIZE):
                y[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            if has_jump[j + 1]:
                _jump(y, F_nodes[b, j + 1])
            for i in range(STATE_SIZE):
                out[b, j + 1, i] = y[i]
    return out
