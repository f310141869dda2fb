"""Compiled fixed-step RK4 kernel for the tendon-driven robot of Rucker & Webster 2011.

State per row ``y`` (length 18), after the paper (eq. numbers of the TRO paper
are not used here; the form is that of the authors' reference code):

====== ======== =====================================================
index  symbol   meaning
====== ======== =====================================================
0:3    p        backbone position in the base frame [m]
3:12   R        material orientation, row-major 3x3
12:15  v        shear/extension strain (body frame), ``v* = e3``
15:18  u        curvature/twist (body frame) [1/m]
====== ======== =====================================================

For each tendon ``i`` with body-frame offset ``r_i`` and tension ``tau_i``,
active on the steps before its termination node::

    pb_i = u x r_i + v                    A_i = -tau_i (pb_i^)^2 / |pb_i|^3
    G_i  = -A_i r_i^                      a_i = A_i (u x pb_i)
    A = sum A_i,  G = sum G_i,  H = sum r_i^ G_i,  a = sum a_i,  b = sum r_i x a_i

    [[Kse + A, G], [G^T, Kbt + H]] [v'; u'] = [-u x nb - R^T f - a; -u x mb - v x nb - b]

with ``nb = Kse (v - e3)``, ``mb = Kbt u`` and ``f = R f_l + f_g`` (body-frame
plus base-frame distributed force).  At a tendon's termination node its pull
``Fb_i = -tau_i pb_i / |pb_i|`` (body frame, computed from the state just
proximal to the disk) and moment ``r_i x Fb_i`` are point loads on the
backbone: the internal wrench jumps ``nb <- nb - Fb_i``, ``mb <- mb - r_i x Fb_i``.
Other point forces are jumps ``n(s+) = n(s-) - (R F_l + F_g)`` as in the rod kernel.
A free tip then has ``nb(L+) = mb(L+) = 0``, which at the tip is the boundary
condition ``nb(L-) = sum Fb_i`` of the paper.
"""

from __future__ import annotations

import numpy as np
from numba import njit

STATE_SIZE = 18
MAX_TENDONS = 16
#: batches of at least this many rows are integrated on SIMD lanes (:func:`_integrate_lanes`)
LANES_MIN_ROWS = 2


@njit(cache=True, inline="always", error_model="numpy")
def _ldl6(e00, e10, e11, e20, e21, e22, e30, e31, e32, e33, e40, e41, e42, e43, e44, e50, e51, e52, e53, e54, e55, z0, z1, z2, z3, z4, z5):
    """The solution of the symmetric positive-definite 6x6 system with lower triangle ``e`` and right-hand side ``z``.

    Square-root-free LDL^T, unrolled on scalars, with one division per pivot (the
    multipliers use its reciprocal): ~2x faster than Cholesky loops over the 2-D array (the
    chain of 6 square roots and 33 divisions was the kernel's critical path); agrees with it
    to round-off (it is not bitwise the same).  On scalars, so that the lanes' kernel
    (:func:`_deriv_lanes`) runs it on SIMD registers.
    """
    q0 = 1.0 / (e00)
    l10 = e10 * q0
    l20 = e20 * q0
    l30 = e30 * q0
    l40 = e40 * q0
    l50 = e50 * q0
    q1 = 1.0 / (e11 - e10 * l10)
    e21 = e21 - e20 * l10
    l21 = e21 * q1
    e31 = e31 - e30 * l10
    l31 = e31 * q1
    e41 = e41 - e40 * l10
    l41 = e41 * q1
    e51 = e51 - e50 * l10
    l51 = e51 * q1
    q2 = 1.0 / (e22 - e20 * l20 - e21 * l21)
    e32 = e32 - e30 * l20 - e31 * l21
    l32 = e32 * q2
    e42 = e42 - e40 * l20 - e41 * l21
    l42 = e42 * q2
    e52 = e52 - e50 * l20 - e51 * l21
    l52 = e52 * q2
    q3 = 1.0 / (e33 - e30 * l30 - e31 * l31 - e32 * l32)
    e43 = e43 - e40 * l30 - e41 * l31 - e42 * l32
    l43 = e43 * q3
    e53 = e53 - e50 * l30 - e51 * l31 - e52 * l32
    l53 = e53 * q3
    q4 = 1.0 / (e44 - e40 * l40 - e41 * l41 - e42 * l42 - e43 * l43)
    e54 = e54 - e50 * l40 - e51 * l41 - e52 * l42 - e53 * l43
    l54 = e54 * q4
    q5 = 1.0 / (e55 - e50 * l50 - e51 * l51 - e52 * l52 - e53 * l53 - e54 * l54)
    z1 = z1 - l10 * z0
    z2 = z2 - l20 * z0 - l21 * z1
    z3 = z3 - l30 * z0 - l31 * z1 - l32 * z2
    z4 = z4 - l40 * z0 - l41 * z1 - l42 * z2 - l43 * z3
    z5 = z5 - l50 * z0 - l51 * z1 - l52 * z2 - l53 * z3 - l54 * z4
    z0 *= q0
    z1 *= q1
    z2 *= q2
    z3 *= q3
    z4 *= q4
    z5 *= q5
    z4 = z4 - l54 * z5
    z3 = z3 - l43 * z4 - l53 * z5
    z2 = z2 - l32 * z3 - l42 * z4 - l52 * z5
    z1 = z1 - l21 * z2 - l31 * z3 - l41 * z4 - l51 * z5
    z0 = z0 - l10 * z1 - l20 * z2 - l30 * z3 - l40 * z4 - l50 * z5
    return z0, z1, z2, z3, z4, z5


@njit(cache=True, inline="always", error_model="numpy")
def _solve6(K, rhs, out):
    """Solve the symmetric positive-definite 6x6 system ``K out = rhs`` (``K``: its lower triangle) by :func:`_ldl6`."""
    z0, z1, z2, z3, z4, z5 = _ldl6(
        K[0, 0], K[1, 0], K[1, 1], K[2, 0], K[2, 1], K[2, 2], K[3, 0], K[3, 1], K[3, 2], K[3, 3],
        K[4, 0], K[4, 1], K[4, 2], K[4, 3], K[4, 4], K[5, 0], K[5, 1], K[5, 2], K[5, 3], K[5, 4], K[5, 5],
        rhs[0], rhs[1], rhs[2], rhs[3], rhs[4], rhs[5],
    )
    out[0] = z0
    out[1] = z1
    out[2] = z2
    out[3] = z3
    out[4] = z4
    out[5] = z5


@njit(cache=True, inline="always", error_model="numpy")
def _tendon_terms(v0, v1, v2, u0, u1, u2, r0, r1, r2, tau):
    """One tendon's terms of the 6x6 system: ``A_i`` (``A00, A11, A22, A01, A02, A12``), ``G_i``
    (row-major) and ``a_i`` (exact zeros for ``tau = 0``, unless ``pb = u x r + v`` vanishes)."""
    # pb = u x r + v
    p0 = u1 * r2 - u2 * r1 + v0
    p1 = u2 * r0 - u0 * r2 + v1
    p2 = u0 * r1 - u1 * r0 + v2
    nrm2 = p0 * p0 + p1 * p1 + p2 * p2
    c = tau / (nrm2 * np.sqrt(nrm2))
    # A_i = -c (pb^)^2 = c (|pb|^2 I - pb pb^T)
    A00 = c * (nrm2 - p0 * p0)
    A11 = c * (nrm2 - p1 * p1)
    A22 = c * (nrm2 - p2 * p2)
    A01 = -c * p0 * p1
    A02 = -c * p0 * p2
    A12 = -c * p1 * p2
    # G_i = -A_i r^ ; r^ = [[0,-r2,r1],[r2,0,-r0],[-r1,r0,0]]
    G00 = -(A01 * r2 - A02 * r1)
    G01 = -(-A00 * r2 + A02 * r0)
    G02 = -(A00 * r1 - A01 * r0)
    G10 = -(A11 * r2 - A12 * r1)
    G11 = -(-A01 * r2 + A12 * r0)
    G12 = -(A01 * r1 - A11 * r0)
    G20 = -(A12 * r2 - A22 * r1)
    G21 = -(-A02 * r2 + A22 * r0)
    G22 = -(A02 * r1 - A12 * r0)
    # a_i = A_i (u x pb)
    w0 = u1 * p2 - u2 * p1
    w1 = u2 * p0 - u0 * p2
    w2 = u0 * p1 - u1 * p0
    ai0 = A00 * w0 + A01 * w1 + A02 * w2
    ai1 = A01 * w0 + A11 * w1 + A12 * w2
    ai2 = A02 * w0 + A12 * w1 + A22 * w2
    return A00, A11, A22, A01, A02, A12, G00, G01, G02, G10, G11, G12, G20, G21, G22, ai0, ai1, ai2


@njit(cache=True, inline="always", error_model="numpy")
def _rhs(v0, v1, v2, u0, u1, u2, fb0, fb1, fb2, a0, a1, a2, b0, b1, b2, kse0, kse1, kse2, kbt0, kbt1, kbt2):
    """The 6x6 system's right-hand side; ``fb`` the body-frame distributed force ``f_l + R^T f_g``."""
    nb0 = kse0 * v0
    nb1 = kse1 * v1
    nb2 = kse2 * (v2 - 1.0)
    mb0 = kbt0 * u0
    mb1 = kbt1 * u1
    mb2 = kbt2 * u2
    return (
        -(u1 * nb2 - u2 * nb1) - fb0 - a0,
        -(u2 * nb0 - u0 * nb2) - fb1 - a1,
        -(u0 * nb1 - u1 * nb0) - fb2 - a2,
        -(u1 * mb2 - u2 * mb1) - (v1 * nb2 - v2 * nb1) - b0,
        -(u2 * mb0 - u0 * mb2) - (v2 * nb0 - v0 * nb2) - b1,
        -(u0 * mb1 - u1 * mb0) - (v0 * nb1 - v1 * nb0) - b2,
    )


@njit(cache=True, inline="always", error_model="numpy")
def _deriv(y, f, tau, r, active, kse, kbt, K, rhs, sol, dy):
    R = y[3:12]
    v0, v1, v2 = y[12], y[13], y[14]
    u0, u1, u2 = y[15], y[16], y[17]
    for i in range(6):
        for j in range(6):
            K[i, j] = 0.0
    K[0, 0] = kse[0]
    K[1, 1] = kse[1]
    K[2, 2] = kse[2]
    K[3, 3] = kbt[0]
    K[4, 4] = kbt[1]
    K[5, 5] = kbt[2]
    a0 = a1 = a2 = 0.0
    b0 = b1 = b2 = 0.0
    for t in range(tau.shape[0]):
        if not active[t] or tau[t] == 0.0:
            continue
        r0, r1, r2 = r[t, 0], r[t, 1], r[t, 2]
        A00, A11, A22, A01, A02, A12, G00, G01, G02, G10, G11, G12, G20, G21, G22, ai0, ai1, ai2 = _tendon_terms(v0, v1, v2, u0, u1, u2, r0, r1, r2, tau[t])
        a0 += ai0
        a1 += ai1
        a2 += ai2
        b0 += r1 * ai2 - r2 * ai1
        b1 += r2 * ai0 - r0 * ai2
        b2 += r0 * ai1 - r1 * ai0
        # the lower triangle (what the solve reads)
        K[0, 0] += A00
        K[1, 0] += A01
        K[1, 1] += A11
        K[2, 0] += A02
        K[2, 1] += A12
        K[2, 2] += A22
        K[3, 0] += G00
        K[4, 0] += G01
        K[5, 0] += G02
        K[3, 1] += G10
        K[4, 1] += G11
        K[5, 1] += G12
        K[3, 2] += G20
        K[4, 2] += G21
        K[5, 2] += G22
        # H_i = r^ G_i
        K[3, 3] += -r2 * G10 + r1 * G20
        K[4, 3] += r2 * G00 - r0 * G20
        K[4, 4] += r2 * G01 - r0 * G21
        K[5, 3] += -r1 * G00 + r0 * G10
        K[5, 4] += -r1 * G01 + r0 * G11
        K[5, 5] += -r1 * G02 + r0 * G12
    # body-frame distributed force: f_l + R^T f_g
    fb0 = f[0] + R[0] * f[3] + R[3] * f[4] + R[6] * f[5]
    fb1 = f[1] + R[1] * f[3] + R[4] * f[4] + R[7] * f[5]
    fb2 = f[2] + R[2] * f[3] + R[5] * f[4] + R[8] * f[5]
    rhs[0], rhs[1], rhs[2], rhs[3], rhs[4], rhs[5] = _rhs(v0, v1, v2, u0, u1, u2, fb0, fb1, fb2, a0, a1, a2, b0, b1, b2, kse[0], kse[1], kse[2], kbt[0], kbt[1], kbt[2])
    _solve6(K, rhs, sol)
    # p' = R v
    dy[0] = R[0] * v0 + R[1] * v1 + R[2] * v2
    dy[1] = R[3] * v0 + R[4] * v1 + R[5] * v2
    dy[2] = R[6] * v0 + R[7] * v1 + R[8] * v2
    # R' = R u^
    for row in range(3):
        q0 = R[3 * row]
        q1 = R[3 * row + 1]
        q2 = R[3 * row + 2]
        dy[3 + 3 * row] = q1 * u2 - q2 * u1
        dy[4 + 3 * row] = -q0 * u2 + q2 * u0
        dy[5 + 3 * row] = q0 * u1 - q1 * u0
    for i in range(6):
        dy[12 + i] = sol[i]


@njit(cache=True, inline="always", error_model="numpy")
def _terminate(y, t, tau, r, kse, kbt):
    """Tendon ``t`` ends here: its pull and moment jump the backbone wrench."""
    r0, r1, r2 = r[t, 0], r[t, 1], r[t, 2]
    u0, u1, u2 = y[15], y[16], y[17]
    p0 = u1 * r2 - u2 * r1 + y[12]
    p1 = u2 * r0 - u0 * r2 + y[13]
    p2 = u0 * r1 - u1 * r0 + y[14]
    c = -tau[t] / np.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
    F0, F1, F2 = c * p0, c * p1, c * p2
    M0 = r1 * F2 - r2 * F1
    M1 = r2 * F0 - r0 * F2
    M2 = r0 * F1 - r1 * F0
    return F0, F1, F2, M0, M1, M2


@njit(cache=True, inline="always", error_model="numpy")
def _apply_body_wrench(y, F0, F1, F2, M0, M1, M2, kse, kbt):
    """``nb -= F``, ``mb -= M`` (body frame), expressed on ``v`` and ``u``."""
    y[12] -= F0 / kse[0]
    y[13] -= F1 / kse[1]
    y[14] -= F2 / kse[2]
    y[15] -= M0 / kbt[0]
    y[16] -= M1 / kbt[1]
    y[17] -= M2 / kbt[2]


@njit(cache=True, inline="always", error_model="numpy")
def _unit_pb(y, t, r):
    r0, r1, r2 = r[t, 0], r[t, 1], r[t, 2]
    u0, u1, u2 = y[15], y[16], y[17]
    p0 = u1 * r2 - u2 * r1 + y[12]
    p1 = u2 * r0 - u0 * r2 + y[13]
    p2 = u0 * r1 - u1 * r0 + y[14]
    c = 1.0 / np.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
    return c * p0, c * p1, c * p2


@njit(cache=True, error_model="numpy")
def _node_jumps(y, b, j, tau_b, r, end_node, F_nodes, has_jump, kse, kbt, tminus, ysave):
    """Point wrenches at node ``j``: tendon terminations, point forces, tendon kinks.

    A wrench jump changes ``v`` and ``u``, so every tendon that runs on past the
    node changes direction there (a kink); it then pulls on the disk with
    ``tau_i (t_i+ - t_i-)`` at the offset ``r_i``.  That force depends on the
    jump itself and is found by fixed-point iteration (contraction ratio
    ~ ``tau / (G A)``, so three passes reach round-off).  Without it the model
    would violate global equilibrium by ~``tau F / (G A)``.
    """
    T = tau_b.shape[0]
    F0 = F1 = F2 = M0 = M1 = M2 = 0.0
    any_jump = False
    # terminations first: their direction comes from the state proximal to the disk
    for t in range(T):
        if end_node[b, t] == j and tau_b[t] != 0.0:
            a0, a1, a2, c0, c1, c2 = _terminate(y, t, tau_b, r, kse, kbt)
            F0 += a0
            F1 += a1
            F2 += a2
            M0 += c0
            M1 += c1
            M2 += c2
            any_jump = True
    if has_jump[j]:
        Fn = F_nodes[b, j]
        # body-frame point force: F_l + R^T F_g
        F0 += Fn[0] + y[3] * Fn[3] + y[6] * Fn[4] + y[9] * Fn[5]
        F1 += Fn[1] + y[4] * Fn[3] + y[7] * Fn[4] + y[10] * Fn[5]
        F2 += Fn[2] + y[5] * Fn[3] + y[8] * Fn[4] + y[11] * Fn[5]
        any_jump = True
    if not any_jump:
        return
    for i in range(6):
        ysave[i] = y[12 + i]
    n_cont = 0
    for t in range(T):
        if end_node[b, t] > j and tau_b[t] != 0.0:
            q0, q1, q2 = _unit_pb(y, t, r)
            tminus[t, 0] = q0
            tminus[t, 1] = q1
            tminus[t, 2] = q2
            n_cont += 1
    _apply_body_wrench(y, F0, F1, F2, M0, M1, M2, kse, kbt)
    if n_cont == 0:
        return
    for _ in range(3):
        K0 = K1 = K2 = L0 = L1 = L2 = 0.0
        for t in range(T):
            if end_node[b, t] > j and tau_b[t] != 0.0:
                q0, q1, q2 = _unit_pb(y, t, r)
                k0 = tau_b[t] * (q0 - tminus[t, 0])
                k1 = tau_b[t] * (q1 - tminus[t, 1])
                k2 = tau_b[t] * (q2 - tminus[t, 2])
                K0 += k0
                K1 += k1
                K2 += k2
                L0 += r[t, 1] * k2 - r[t, 2] * k1
                L1 += r[t, 2] * k0 - r[t, 0] * k2
                L2 += r[t, 0] * k1 - r[t, 1] * k0
        for i in range(6):
            y[12 + i] = ysave[i]
        _apply_body_wrench(y, F0 + K0, F1 + K1, F2 + K2, M0 + L0, M1 + L1, M2 + L2, kse, kbt)


# Workspace of the lanes' kernel (:func:`_integrate_lanes`): one flat array, each row NB lanes (one
# robot row each), so that every loop is over contiguous lanes at constant offsets and compiles to
# SIMD code (as ``_pcr_kernel``'s: a flat array is what lets LLVM prove the rows independent).
NB = 4  # lanes: robot rows integrated together
_Y = 0  # state at the step start (18 rows)
_YT = 18 * NB  # state at the stage point
_KC = 36 * NB  # its derivative
_KA = 54 * NB  # RK4 combination k1 + 2 k2 + 2 k3 + k4
_F = 72 * NB  # distributed force at the stage point (6 rows)
_FA = 78 * NB  # ... at the step's start, midpoint and end
_FM = 84 * NB
_FB = 90 * NB
_KL = 96 * NB  # the 6x6 system's lower triangle (21 rows, row-major), then a (3) and b (3)
_H = 123 * NB  # step length
_TT = 124 * NB  # the tension of the tendon being added
_TA = 125 * NB  # tensions of the tendons active on the step (T rows; 0: inactive), the last block


@njit(cache=True, inline="always", error_model="numpy")
def _deriv_lanes(W, T, r, kse0, kse1, kse2, kbt0, kbt1, kbt2):
    """``W[_KC] = y'`` at ``W[_YT]`` under the force ``W[_F]`` for every lane: :func:`_deriv`'s arithmetic.

    An inactive tendon enters with tension 0, which adds exact zeros (the scalar kernel skips it).
    """
    for b in range(NB):
        for i in range(27):
            W[_KL + i * NB + b] = 0.0
        W[_KL + b] = kse0
        W[_KL + 2 * NB + b] = kse1
        W[_KL + 5 * NB + b] = kse2
        W[_KL + 9 * NB + b] = kbt0
        W[_KL + 14 * NB + b] = kbt1
        W[_KL + 20 * NB + b] = kbt2
    for t in range(T):
        r0, r1, r2 = r[t, 0], r[t, 1], r[t, 2]
        for b in range(NB):  # at a constant offset: the loop below then compiles to SIMD code
            W[_TT + b] = W[_TA + t * NB + b]
        for b in range(NB):
            A00, A11, A22, A01, A02, A12, G00, G01, G02, G10, G11, G12, G20, G21, G22, ai0, ai1, ai2 = _tendon_terms(
                W[_YT + 12 * NB + b], W[_YT + 13 * NB + b], W[_YT + 14 * NB + b],
                W[_YT + 15 * NB + b], W[_YT + 16 * NB + b], W[_YT + 17 * NB + b], r0, r1, r2, W[_TT + b],
            )
            W[_KL + 21 * NB + b] += ai0
            W[_KL + 22 * NB + b] += ai1
            W[_KL + 23 * NB + b] += ai2
            W[_KL + 24 * NB + b] += r1 * ai2 - r2 * ai1
            W[_KL + 25 * NB + b] += r2 * ai0 - r0 * ai2
            W[_KL + 26 * NB + b] += r0 * ai1 - r1 * ai0
            W[_KL + b] += A00
            W[_KL + NB + b] += A01
            W[_KL + 2 * NB + b] += A11
            W[_KL + 3 * NB + b] += A02
            W[_KL + 4 * NB + b] += A12
            W[_KL + 5 * NB + b] += A22
            W[_KL + 6 * NB + b] += G00
            W[_KL + 10 * NB + b] += G01
            W[_KL + 15 * NB + b] += G02
            W[_KL + 7 * NB + b] += G10
            W[_KL + 11 * NB + b] += G11
            W[_KL + 16 * NB + b] += G12
            W[_KL + 8 * NB + b] += G20
            W[_KL + 12 * NB + b] += G21
            W[_KL + 17 * NB + b] += G22
            W[_KL + 9 * NB + b] += -r2 * G10 + r1 * G20
            W[_KL + 13 * NB + b] += r2 * G00 - r0 * G20
            W[_KL + 14 * NB + b] += r2 * G01 - r0 * G21
            W[_KL + 18 * NB + b] += -r1 * G00 + r0 * G10
            W[_KL + 19 * NB + b] += -r1 * G01 + r0 * G11
            W[_KL + 20 * NB + b] += -r1 * G02 + r0 * G12
    for b in range(NB):
        R0 = W[_YT + 3 * NB + b]
        R1 = W[_YT + 4 * NB + b]
        R2 = W[_YT + 5 * NB + b]
        R3 = W[_YT + 6 * NB + b]
        R4 = W[_YT + 7 * NB + b]
        R5 = W[_YT + 8 * NB + b]
        R6 = W[_YT + 9 * NB + b]
        R7 = W[_YT + 10 * NB + b]
        R8 = W[_YT + 11 * NB + b]
        v0 = W[_YT + 12 * NB + b]
        v1 = W[_YT + 13 * NB + b]
        v2 = W[_YT + 14 * NB + b]
        u0 = W[_YT + 15 * NB + b]
        u1 = W[_YT + 16 * NB + b]
        u2 = W[_YT + 17 * NB + b]
        f3 = W[_F + 3 * NB + b]
        f4 = W[_F + 4 * NB + b]
        f5 = W[_F + 5 * NB + b]
        fb0 = W[_F + b] + R0 * f3 + R3 * f4 + R6 * f5
        fb1 = W[_F + NB + b] + R1 * f3 + R4 * f4 + R7 * f5
        fb2 = W[_F + 2 * NB + b] + R2 * f3 + R5 * f4 + R8 * f5
        z0, z1, z2, z3, z4, z5 = _rhs(
            v0, v1, v2, u0, u1, u2, fb0, fb1, fb2, W[_KL + 21 * NB + b], W[_KL + 22 * NB + b], W[_KL + 23 * NB + b],
            W[_KL + 24 * NB + b], W[_KL + 25 * NB + b], W[_KL + 26 * NB + b], kse0, kse1, kse2, kbt0, kbt1, kbt2,
        )
        z0, z1, z2, z3, z4, z5 = _ldl6(
            W[_KL + b], W[_KL + NB + b], W[_KL + 2 * NB + b], W[_KL + 3 * NB + b], W[_KL + 4 * NB + b], W[_KL + 5 * NB + b],
            W[_KL + 6 * NB + b], W[_KL + 7 * NB + b], W[_KL + 8 * NB + b], W[_KL + 9 * NB + b],
            W[_KL + 10 * NB + b], W[_KL + 11 * NB + b], W[_KL + 12 * NB + b], W[_KL + 13 * NB + b], W[_KL + 14 * NB + b],
            W[_KL + 15 * NB + b], W[_KL + 16 * NB + b], W[_KL + 17 * NB + b], W[_KL + 18 * NB + b], W[_KL + 19 * NB + b], W[_KL + 20 * NB + b],
            z0, z1, z2, z3, z4, z5,
        )
        # p' = R v, R' = R u^
        W[_KC + b] = R0 * v0 + R1 * v1 + R2 * v2
        W[_KC + NB + b] = R3 * v0 + R4 * v1 + R5 * v2
        W[_KC + 2 * NB + b] = R6 * v0 + R7 * v1 + R8 * v2
        W[_KC + 3 * NB + b] = R1 * u2 - R2 * u1
        W[_KC + 4 * NB + b] = -R0 * u2 + R2 * u0
        W[_KC + 5 * NB + b] = R0 * u1 - R1 * u0
        W[_KC + 6 * NB + b] = R4 * u2 - R5 * u1
        W[_KC + 7 * NB + b] = -R3 * u2 + R5 * u0
        W[_KC + 8 * NB + b] = R3 * u1 - R4 * u0
        W[_KC + 9 * NB + b] = R7 * u2 - R8 * u1
        W[_KC + 10 * NB + b] = -R6 * u2 + R8 * u0
        W[_KC + 11 * NB + b] = R6 * u1 - R7 * u0
        W[_KC + 12 * NB + b] = z0
        W[_KC + 13 * NB + b] = z1
        W[_KC + 14 * NB + b] = z2
        W[_KC + 15 * NB + b] = z3
        W[_KC + 16 * NB + b] = z4
        W[_KC + 17 * NB + b] = z5


@njit(cache=True, error_model="numpy")
def _integrate_lanes(rows, nrows, y0, s, f_nodes, f_mid, F_nodes, has_jump, tau, r, end_node, kse, kbt, out, W, y, tminus, ysave):
    """:func:`integrate_tendon_rk4` of the rows ``rows[:nrows]`` (``rows`` (NB,), the idle lanes repeat a row)
    on NB SIMD lanes: the same arithmetic, operation for operation, so the same numbers."""
    N = s.shape[1] - 1
    T = tau.shape[1]
    kse0, kse1, kse2 = kse[0], kse[1], kse[2]
    kbt0, kbt1, kbt2 = kbt[0], kbt[1], kbt[2]
    for b in range(NB):
        row = rows[b]
        for i in range(STATE_SIZE):
            y[i] = y0[row, i]
        _node_jumps(y, row, 0, tau[row], r, end_node, F_nodes, has_jump, kse, kbt, tminus, ysave)
        for i in range(STATE_SIZE):
            W[_Y + i * NB + b] = y[i]
            if b < nrows:
                out[row, 0, i] = y[i]
    for j in range(N):
        any_step = False
        for b in range(NB):
            row = rows[b]
            h = s[row, j + 1] - s[row, j]
            W[_H + b] = h
            any_step = any_step or h > 0.0
            for i in range(6):
                W[_FA + i * NB + b] = f_nodes[row, j, i]
                W[_FM + i * NB + b] = f_mid[row, j, i]
                W[_FB + i * NB + b] = f_nodes[row, j + 1, i]
            for t in range(T):
                W[_TA + t * NB + b] = tau[row, t] if j < end_node[row, t] else 0.0
        if any_step:
            for stage in range(4):
                fo = _FA if stage == 0 else (_FM if stage < 3 else _FB)
                for i in range(6 * NB):
                    W[_F + i] = W[fo + i]
                if stage == 0:
                    for i in range(18 * NB):
                        W[_YT + i] = W[_Y + i]
                _deriv_lanes(W, T, r, kse0, kse1, kse2, kbt0, kbt1, kbt2)
                if stage == 0:
                    for i in range(18 * NB):
                        W[_KA + i] = W[_KC + i]
                elif stage < 3:
                    for i in range(18 * NB):
                        W[_KA + i] = W[_KA + i] + 2.0 * W[_KC + i]
                else:
                    for i in range(18 * NB):
                        W[_KA + i] = W[_KA + i] + W[_KC + i]
                if stage < 3:
                    for i in range(18):
                        for b in range(NB):
                            a = 0.5 * W[_H + b] if stage < 2 else W[_H + b]
                            W[_YT + i * NB + b] = W[_Y + i * NB + b] + a * W[_KC + i * NB + b]
            for i in range(18):
                for b in range(NB):
                    h = W[_H + b]
                    yi = W[_Y + i * NB + b]
                    W[_Y + i * NB + b] = yi + h / 6.0 * W[_KA + i * NB + b] if h > 0.0 else yi
        for b in range(NB):
            row = rows[b]
            jump = has_jump[j + 1]
            for t in range(T):
                jump = jump or (end_node[row, t] == j + 1 and tau[row, t] != 0.0)
            if jump:
                for i in range(STATE_SIZE):
                    y[i] = W[_Y + i * NB + b]
                _node_jumps(y, row, j + 1, tau[row], r, end_node, F_nodes, has_jump, kse, kbt, tminus, ysave)
                for i in range(12, STATE_SIZE):
                    W[_Y + i * NB + b] = y[i]
            if b < nrows:
                for i in range(STATE_SIZE):
                    out[row, j + 1, i] = W[_Y + i * NB + b]


@njit(cache=True, error_model="numpy")
def integrate_tendon_rk4(y0, s, f_nodes, f_mid, F_nodes, has_jump, tau, r, end_node, kse, kbt, out):
    """Classical RK4 over a per-row grid for the tendon robot.

    y0        (B, 18)       ``[p, R, v, u]`` at ``s[:, 0]`` before any jump there
    s         (B, N+1)      grid (nondecreasing; zero-length steps allowed)
    f_nodes   (B, N+1, 6)   distributed force at nodes: [local xyz, global xyz] [N/m]
    f_mid     (B, N, 6)     the same at step midpoints
    F_nodes   (B, N+1, 6)   point forces at nodes [N]
    has_jump  (N+1,)        whether node j carries a point force (any row)
    tau       (B, T)        tendon tensions [N] (>= 0)
    r         (T, 3)        tendon offsets, body frame [m]
    end_node  (B, T)        node index of each tendon's termination disk
    out       (B, N+1, 18)  states at the nodes (after the node's jumps)
    """
    B = y0.shape[0]
    N = s.shape[1] - 1
    T = tau.shape[1]
    tminus = np.empty((max(T, 1), 3))
    ysave = np.empty(6)
    y = np.empty(STATE_SIZE)
    b0 = 0
    if B >= LANES_MIN_ROWS:
        # groups of NB rows on SIMD lanes; a last group of one row takes the scalar loop below
        W = np.zeros(_TA + max(T, 1) * NB)
        rows = np.empty(NB, dtype=np.int64)
        while B - b0 >= 2:
            n = min(NB, B - b0)
            for k in range(NB):
                rows[k] = b0 + min(k, n - 1)
            _integrate_lanes(rows, n, y0, s, f_nodes, f_mid, F_nodes, has_jump, tau, r, end_node, kse, kbt, out, W, y, tminus, ysave)
            b0 += n
    kc = np.empty(STATE_SIZE)
    acc = np.empty(STATE_SIZE)
    yt = np.empty(STATE_SIZE)
    K = np.empty((6, 6))
    rhs = np.empty(6)
    sol = np.empty(6)
    active = np.empty(max(T, 1), dtype=np.bool_)
    for b in range(b0, B):
        tau_b = tau[b]
        for i in range(STATE_SIZE):
            y[i] = y0[b, i]
        _node_jumps(y, b, 0, tau_b, r, end_node, F_nodes, has_jump, kse, kbt, tminus, ysave)
        for i in range(STATE_SIZE):
            out[b, 0, i] = y[i]
        for j in range(N):
            h = s[b, j + 1] - s[b, j]
            if h > 0.0:
                for t in range(T):
                    active[t] = j < end_node[b, t]
                # one derivative call site (numba inlines it: four were ~4x its compile time);
                # acc = k1 + 2 k2 + 2 k3 + k4 summed left to right, as the written-out formula
                for stage in range(4):
                    if stage == 0:
                        for i in range(STATE_SIZE):
                            yt[i] = y[i]
                    f = f_nodes[b, j] if stage == 0 else (f_mid[b, j] if stage < 3 else f_nodes[b, j + 1])
                    _deriv(yt, f, tau_b, r, active, kse, kbt, K, rhs, sol, kc)
                    for i in range(STATE_SIZE):
                        acc[i] = kc[i] if stage == 0 else acc[i] + (2.0 * kc[i] if stage < 3 else kc[i])
                    if stage < 3:
                        a = 0.5 * h if stage < 2 else h
                        for i in range(STATE_SIZE):
                            yt[i] = y[i] + a * kc[i]
                for i in range(STATE_SIZE):
                    y[i] += h / 6.0 * acc[i]
            _node_jumps(y, b, j + 1, tau_b, r, end_node, F_nodes, has_jump, kse, kbt, tminus, ysave)
            for i in range(STATE_SIZE):
                out[b, j + 1, i] = y[i]
    return out


@njit(cache=True, error_model="numpy")
def disk_nodes(s, disks, out):
    """``out[b, k]`` (B, D): the first node of row ``b`` at or past disk ``k``,
    ``np.searchsorted(s[b], disks, side="left")`` for every row (``disks`` increasing)."""
    M = s.shape[1]
    for b in range(s.shape[0]):
        j = 0
        for k in range(disks.shape[0]):
            while j < M and s[b, j] < disks[k]:
                j += 1
            out[b, k] = j


@njit(cache=True, error_model="numpy")
def gaussian_grid(disks, gamma, K, L, eps, w_min, w_max, fg, steps, s, f_nodes, f_mid):
    """The estimator's load discretization in one compiled pass: grid and Gaussian + gravity forces.

    ``gamma`` (B, 4 K): :class:`crest.mechanics.Gaussian` parameters ``[a^x, a^y, eta, zeta]``
    (centre ``mu = L/2 (1 + eta / sqrt(eps + eta^2))``, width ``w = w_min + (w_max - w_min)
    (1 + tanh zeta) / 2``, ``sigma = 1 / (2 w^2)``; eq. 4.3-4.4).  Per row: the knots (``disks``
    (D,) and each load's ``mu - 6 w, mu, mu + 6 w`` clipped to [0, L], sorted) with ``steps``
    equal RK4 steps between consecutive knots (as :func:`crest.mechanics._rod.build_grid`);
    at every node and step midpoint the local force ``sum_k a_k exp(-sigma_k (s - mu_k)^2)`` in
    columns 0-1 and the global weight ``fg[b]`` (3,) [N/m] in columns 3-5.  Fills ``s``
    (B, N+1), ``f_nodes`` (B, N+1, 6), ``f_mid`` (B, N, 6) (zeroed by the caller); a row equal to
    the one before it (same ``gamma`` and ``fg``) is copied.  Returns False if a parameter or
    force is not finite.
    """
    B = s.shape[0]
    D = disks.shape[0]
    N = s.shape[1] - 1
    ks = np.empty(D + 3 * K + 2)
    mu = np.empty(K)
    sig = np.empty(K)
    for b in range(B):
        if b > 0:
            # rows that differ only in what is not discretized (e.g. the base-wrench columns of a
            # batched Jacobian) share the previous row's grid and forces
            same = fg[b, 0] == fg[b - 1, 0] and fg[b, 1] == fg[b - 1, 1] and fg[b, 2] == fg[b - 1, 2]
            for i in range(4 * K):
                same = same and gamma[b, i] == gamma[b - 1, i]
            if same:
                s[b] = s[b - 1]
                f_nodes[b] = f_nodes[b - 1]
                f_mid[b] = f_mid[b - 1]
                continue
        ks[0] = 0.0
        for i in range(D):
            ks[1 + i] = disks[i]
        for k in range(K):
            eta = gamma[b, 2 * K + k]
            m = 0.5 * L * (1.0 + eta / np.sqrt(eps + eta**2))
            w = w_min + (w_max - w_min) * 0.5 * (1.0 + np.tanh(gamma[b, 3 * K + k]))
            if not (np.isfinite(m) and np.isfinite(w) and np.isfinite(gamma[b, k]) and np.isfinite(gamma[b, K + k])):
                return False
            mu[k] = m
            sig[k] = 0.5 / w**2
            ks[1 + D + k] = min(max(m - 6 * w, 0.0), L)
            ks[1 + D + K + k] = min(max(m, 0.0), L)
            ks[1 + D + 2 * K + k] = min(max(m + 6 * w, 0.0), L)
        ks[1 : D + 3 * K + 1] = np.sort(ks[1 : D + 3 * K + 1])
        ks[D + 3 * K + 1] = L
        for i in range(D + 3 * K + 1):
            e0 = ks[i]
            de = ks[i + 1] - e0
            for t in range(steps):
                s[b, i * steps + t] = e0 + de * (t / steps)
        s[b, N] = L
        for j in range(2 * N + 1):
            h = j // 2
            x = s[b, h] if j % 2 == 0 else 0.5 * (s[b, h + 1] + s[b, h])
            fx = 0.0
            fy = 0.0
            for k in range(K):
                d = x - mu[k]
                e = np.exp(-sig[k] * d**2)
                fx += e * gamma[b, k]
                fy += e * gamma[b, K + k]
            if not (np.isfinite(fx) and np.isfinite(fy)):
                return False
            if j % 2 == 0:
                f_nodes[b, h, 0] = fx
                f_nodes[b, h, 1] = fy
                f_nodes[b, h, 3] = fg[b, 0]
                f_nodes[b, h, 4] = fg[b, 1]
                f_nodes[b, h, 5] = fg[b, 2]
            else:
                f_mid[b, h, 0] = fx
                f_mid[b, h, 1] = fy
                f_mid[b, h, 3] = fg[b, 0]
                f_mid[b, h, 4] = fg[b, 1]
                f_mid[b, h, 5] = fg[b, 2]
    return True


@njit(cache=True, error_model="numpy")
def integrate_gaussian(alpha, gamma, K, L, eps, w_min, w_max, fg, steps, disks, tau, r, end_disk, kse, kbt):
    """The estimator's integration in one compiled call: the tensions' check, :func:`gaussian_grid`,
    :func:`disk_nodes`, the base state for ``R0 = I``, ``p0 = 0``, :func:`integrate_tendon_rk4`,
    the tip wrench and the disk positions.

    ``alpha`` (B, 6) base wrenches [N, N m]; ``gamma``, ``K`` ... ``steps`` as in
    :func:`gaussian_grid`; ``disks`` (D,); ``tau`` (B, T); ``end_disk`` (T,) termination disk of
    each tendon.  Returns ``(status, s (B, N+1), states (B, N+1, 18), disk_node (B, D), tip (B, 6),
    disk_p (B, D, 3))``: ``status`` 0, 1 when a load parameter or force is not finite, 2 when a
    tension is negative or not finite (nothing integrated then); ``tip`` the body-frame
    ``[nb(L+), mb(L+)]`` (:attr:`crest.mechanics._tendon.TendonSolution.tip_wrench`), ``disk_p``
    the states' positions at ``disk_node``.  The same numbers as the separate calls and numpy
    expressions (one Python dispatch and no numpy temporaries instead of ~50).
    """
    B = alpha.shape[0]
    D = disks.shape[0]
    T = end_disk.shape[0]
    N = (D + 3 * K + 1) * steps
    s = np.empty((B, N + 1))
    f_nodes = np.zeros((B, N + 1, 6))
    f_mid = np.zeros((B, N, 6))
    out = np.empty((B, N + 1, STATE_SIZE))
    disk_node = np.empty((B, D), dtype=np.int64)
    tip = np.empty((B, 6))
    disk_p = np.empty((B, D, 3))
    for b in range(B):
        for t in range(T):
            if not (tau[b, t] >= 0.0 and tau[b, t] < np.inf):
                return 2, s, out, disk_node, tip, disk_p
    if not gaussian_grid(disks, gamma, K, L, eps, w_min, w_max, fg, steps, s, f_nodes, f_mid):
        return 1, s, out, disk_node, tip, disk_p
    disk_nodes(s, disks, disk_node)
    end_node = np.empty((B, T), dtype=np.int64)
    y0 = np.zeros((B, STATE_SIZE))
    for b in range(B):
        for t in range(T):
            end_node[b, t] = disk_node[b, end_disk[t]]
        y0[b, 3] = 1.0
        y0[b, 7] = 1.0
        y0[b, 11] = 1.0
        for i in range(3):
            y0[b, 12 + i] = alpha[b, i] / kse[i] + (1.0 if i == 2 else 0.0)
            y0[b, 15 + i] = alpha[b, 3 + i] / kbt[i]
    # no point forces: the kernel reads F_nodes only at nodes with has_jump
    integrate_tendon_rk4(y0, s, f_nodes, f_mid, np.zeros((1, 1, 6)), np.zeros(N + 1, dtype=np.bool_), tau, r, end_node, kse, kbt, out)
    for b in range(B):
        for i in range(3):
            tip[b, i] = kse[i] * (out[b, N, 12 + i] - (1.0 if i == 2 else 0.0))
            tip[b, 3 + i] = kbt[i] * out[b, N, 15 + i]
        for k in range(D):
            for i in range(3):
                disk_p[b, k, i] = out[b, disk_node[b, k], i]
    return 0, s, out, disk_node, tip, disk_p
