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


# --- forward-mode sensitivities -------------------------------------------------
#
# The variational (tangent) equations of eqs. 1.1-1.3, in body-frame form: a
# perturbation of the state is ``dR = R theta^`` (theta: body-frame rotation),
# ``dn = R a``, ``dm = R b`` (``dp`` enters nothing and is not carried).  With
# ``n_b = R^T n``, ``m_b = R^T m`` and the loads independent of the state,
#
#     dv = Kse^-1 (n_b x theta + a)       du = Kbt^-1 (m_b x theta + b)
#     theta' = theta x u + du
#     a' = a x u - theta x f_l
#     b' = b x u - (theta x v + dv) x n_b - v x a
#
# and at a point force ``a(s+) = a(s-) - theta x F_l``.  Nine numbers per
# column, integrated with the same RK4 stages as the state: a consistent
# 4th-order discretization of the variational equations (it differs from the
# derivative of the discrete map by the integration error, ~1e-9 relative at
# the default steps; tests/mechanics/test_sensitivities.py checks it against
# central differences).

TANGENT_SIZE = 9


@njit(cache=True)
def _deriv_tangent(y, T, fl0, fl1, fl2, kse_inv, kbt_inv, dT):
    """``dT[c] = d/ds T[c]`` for every tangent column ``T[c] = [theta, a, b]`` at state ``y``."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = y[3], y[4], y[5], y[6], y[7], y[8], y[9], y[10], y[11]
    nb0 = r00 * y[12] + r10 * y[13] + r20 * y[14]
    nb1 = r01 * y[12] + r11 * y[13] + r21 * y[14]
    nb2 = r02 * y[12] + r12 * y[13] + r22 * y[14]
    mb0 = r00 * y[15] + r10 * y[16] + r20 * y[17]
    mb1 = r01 * y[15] + r11 * y[16] + r21 * y[17]
    mb2 = r02 * y[15] + r12 * y[16] + r22 * y[17]
    v0 = kse_inv[0] * nb0
    v1 = kse_inv[1] * nb1
    v2 = kse_inv[2] * nb2 + 1.0
    u0 = kbt_inv[0] * mb0
    u1 = kbt_inv[1] * mb1
    u2 = kbt_inv[2] * mb2
    for c in range(T.shape[0]):
        t0 = T[c, 0]
        t1 = T[c, 1]
        t2 = T[c, 2]
        a0 = T[c, 3]
        a1 = T[c, 4]
        a2 = T[c, 5]
        b0 = T[c, 6]
        b1 = T[c, 7]
        b2 = T[c, 8]
        dv0 = kse_inv[0] * (nb1 * t2 - nb2 * t1 + a0)
        dv1 = kse_inv[1] * (nb2 * t0 - nb0 * t2 + a1)
        dv2 = kse_inv[2] * (nb0 * t1 - nb1 * t0 + a2)
        du0 = kbt_inv[0] * (mb1 * t2 - mb2 * t1 + b0)
        du1 = kbt_inv[1] * (mb2 * t0 - mb0 * t2 + b1)
        du2 = kbt_inv[2] * (mb0 * t1 - mb1 * t0 + b2)
        w0 = t1 * v2 - t2 * v1 + dv0
        w1 = t2 * v0 - t0 * v2 + dv1
        w2 = t0 * v1 - t1 * v0 + dv2
        dT[c, 0] = t1 * u2 - t2 * u1 + du0
        dT[c, 1] = t2 * u0 - t0 * u2 + du1
        dT[c, 2] = t0 * u1 - t1 * u0 + du2
        dT[c, 3] = a1 * u2 - a2 * u1 - (t1 * fl2 - t2 * fl1)
        dT[c, 4] = a2 * u0 - a0 * u2 - (t2 * fl0 - t0 * fl2)
        dT[c, 5] = a0 * u1 - a1 * u0 - (t0 * fl1 - t1 * fl0)
        dT[c, 6] = b1 * u2 - b2 * u1 - (w1 * nb2 - w2 * nb1) - (v1 * a2 - v2 * a1)
        dT[c, 7] = b2 * u0 - b0 * u2 - (w2 * nb0 - w0 * nb2) - (v2 * a0 - v0 * a2)
        dT[c, 8] = b0 * u1 - b1 * u0 - (w0 * nb1 - w1 * nb0) - (v0 * a1 - v1 * a0)


@njit(cache=True)
def _jump_tangent(T, F):
    """``a -= theta x F_l`` at a point force ``F = [F_l, F_g]``."""
    for c in range(T.shape[0]):
        t0 = T[c, 0]
        t1 = T[c, 1]
        t2 = T[c, 2]
        T[c, 3] -= t1 * F[2] - t2 * F[1]
        T[c, 4] -= t2 * F[0] - t0 * F[2]
        T[c, 5] -= t0 * F[1] - t1 * F[0]


@njit(cache=True)
def _stage(y, a, k, out, T, K, Tout):
    """RK4 stage point: ``out = y + a k`` for the state and ``Tout = T + a K`` for the tangents."""
    for i in range(STATE_SIZE):
        out[i] = y[i] + a * k[i]
    for c in range(T.shape[0]):
        for i in range(TANGENT_SIZE):
            Tout[c, i] = T[c, i] + a * K[c, i]


@njit(cache=True)
def tip_tangent_row(y0, s, f_nodes, f_mid, F_nodes, has_jump, kse_inv, kbt_inv, y, T, work):
    """One row: integrate the state ``y0`` (18,) and the tangents ``T`` (C, 9) to the tip, in place.

    On return ``y`` holds the tip state (bitwise what :func:`integrate_rk4` gives
    there: the same arithmetic) and ``T`` the tip tangents ``[theta, a, b]``
    (body frame; ``dn = R a``, ``dm = R b``) of the columns ``T`` held on entry.
    ``work`` (5, 1, 18) is scratch.  ``C = 0`` integrates the state alone.
    """
    N = s.shape[0] - 1
    k1 = work[0, 0]
    k2 = work[1, 0]
    k3 = work[2, 0]
    k4 = work[3, 0]
    yt = work[4, 0]
    C = T.shape[0]
    K1 = np.empty((C, TANGENT_SIZE))
    K2 = np.empty((C, TANGENT_SIZE))
    K3 = np.empty((C, TANGENT_SIZE))
    K4 = np.empty((C, TANGENT_SIZE))
    Tt = np.empty((C, TANGENT_SIZE))
    for i in range(STATE_SIZE):
        y[i] = y0[i]
    if has_jump[0]:
        _jump_tangent(T, F_nodes[0])
        _jump(y, F_nodes[0])
    for j in range(N):
        h = s[j + 1] - s[j]
        fa = f_nodes[j]
        fm = f_mid[j]
        fb = f_nodes[j + 1]
        _deriv(y, fa[0], fa[1], fa[2], fa[3], fa[4], fa[5], kse_inv, kbt_inv, k1)
        _deriv_tangent(y, T, fa[0], fa[1], fa[2], kse_inv, kbt_inv, K1)
        _stage(y, 0.5 * h, k1, yt, T, K1, Tt)
        _deriv(yt, fm[0], fm[1], fm[2], fm[3], fm[4], fm[5], kse_inv, kbt_inv, k2)
        _deriv_tangent(yt, Tt, fm[0], fm[1], fm[2], kse_inv, kbt_inv, K2)
        _stage(y, 0.5 * h, k2, yt, T, K2, Tt)
        _deriv(yt, fm[0], fm[1], fm[2], fm[3], fm[4], fm[5], kse_inv, kbt_inv, k3)
        _deriv_tangent(yt, Tt, fm[0], fm[1], fm[2], kse_inv, kbt_inv, K3)
        _stage(y, h, k3, yt, T, K3, Tt)
        _deriv(yt, fb[0], fb[1], fb[2], fb[3], fb[4], fb[5], kse_inv, kbt_inv, k4)
        _deriv_tangent(yt, Tt, fb[0], fb[1], fb[2], kse_inv, kbt_inv, K4)
        w = h / 6.0
        for i in range(STATE_SIZE):
            y[i] += w * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        for c in range(C):
            for i in range(TANGENT_SIZE):
                T[c, i] += w * (K1[c, i] + 2.0 * K2[c, i] + 2.0 * K3[c, i] + K4[c, i])
        if has_jump[j + 1]:
            _jump_tangent(T, F_nodes[j + 1])
            _jump(y, F_nodes[j + 1])


@njit(cache=True)
def _wrench_seed(R, T):
    """Seed columns ``c = 0..5`` for a unit base force / moment component (global): ``a = R^T e_c`` or ``b = R^T e_c``."""
    for c in range(6):
        for i in range(TANGENT_SIZE):
            T[c, i] = 0.0
        o = 3 if c < 3 else 6
        k = c % 3
        for i in range(3):
            T[c, o + i] = R[3 * k + i]  # (R^T e_k)_i = R[k, i]


@njit(cache=True)
def wrench_sensitivity(y0, s, f_nodes, f_mid, F_nodes, has_jump, kse_inv, kbt_inv, tip, J):
    """Tip states ``tip`` (B, 18) and ``J`` (B, 6, 6) = d[n(L), m(L)] / d[n0, m0] (global frame)."""
    B = y0.shape[0]
    work = np.empty((5, 1, STATE_SIZE))
    T = np.empty((6, TANGENT_SIZE))
    for b in range(B):
        _wrench_seed(y0[b, 3:12], T)
        tip_tangent_row(y0[b], s[b], f_nodes[b], f_mid[b], F_nodes[b], has_jump, kse_inv, kbt_inv, tip[b], T, work)
        R = tip[b, 3:12]
        for c in range(6):
            for k in range(3):
                J[b, k, c] = R[3 * k] * T[c, 3] + R[3 * k + 1] * T[c, 4] + R[3 * k + 2] * T[c, 5]
                J[b, 3 + k, c] = R[3 * k] * T[c, 6] + R[3 * k + 1] * T[c, 7] + R[3 * k + 2] * T[c, 8]
