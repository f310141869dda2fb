"""Compiled rod integrations and Newton iteration of the PCR kinetostatics (issue 17).

The PCR's rods carry no distributed or point loads, so along each rod the
internal force ``n`` is constant.  The six rods are integrated in lock-step,
one SIMD lane each, with the rod kernel's RK4 arithmetic operation for
operation (:func:`crest.mechanics._kernel._deriv` at zero loads, in the same
order and without fused multiply-adds): the tips are bitwise those of
:func:`~crest.mechanics._kernel.integrate_rk4` (tested).

Sensitivities (forward mode).  With the loads zero the variational equations
of eqs. 1.1-1.3 are simplest in the global frame: a perturbation ``dR = theta^ R``
(``theta``: spatial rotation), ``dp``, ``dn`` (constant) and ``dm`` obey::

    theta' = R Kbt^-1 R^T (dm - theta x m)
    dp'    = theta x p' + R Kse^-1 R^T (dn - theta x n)
    dm'    = -(dp' x n + p' x dn)

and for a circular rod (``Kse = diag(GA, GA, EA)``, ``Kbt = diag(EI, EI, GJ)``)
``R K^-1 R^T x = k1 x + (k3 - k1) d3 (d3 . x)`` with ``d3 = R e3``: no matrix
products.  Six columns per rod (unit base force / moment components, global
frame) are integrated with the same RK4 stages as the state, the body-frame
kernel's scheme (``_kernel.tip_tangent_row``): a 4th-order discretization of
the variational equations, not the derivative of the discrete map (the RK4
stages leave SO(3), which ``theta`` cannot follow).  The two differ by the
integration error: up to 1e-6 relative per column at 48 steps under the
bench's 5 N, 8.1e-7 on the actuation Jacobian, 1.0e-7 at 96 steps
(tests/mechanics/test_pcr_sensitivities.py).  The exact derivative of the
discrete map would carry ``dR`` as nine numbers, about twice the work.

The unknowns, residual and scalings are those of ``_pcr._Problem`` (eqs.
2.3-2.5); :func:`evaluate` builds both from one integration of the six rods
(with their tangents), and :func:`newton` runs the whole damped Newton
iteration compiled.

Compile cost: ~43 s CPU on a fresh numba cache (each jitted level that calls
:func:`rod_tips` re-optimizes its inlined SIMD body); cached, under a second.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ._dense import lu_factor, lu_solve, lu_solve_columns
from ._kernel import STATE_SIZE

_CHORD_NORM = 0.1  # chord Jacobians (coarse grid) only below this max scaled residual
NCOL = 6  # tangent columns per rod: d / d [n0 (3), m0 (3)]
NTAN = 12  # tangent rows: theta (3), dp (3), dm (3), dn (3, constant)


# Workspace layout of :func:`rod_tips`: one flat array, each row of NB rod lanes (state) or
# NL = NCOL x NB lanes (tangents, lane ``c NB + b`` = column c of rod b), so that every loop
# is over contiguous lanes at constant offsets and compiles to SIMD code (a flat array is
# what lets LLVM prove the rows independent; measured 3-4x the per-rod scalar loop).
NB = 8  # rod lanes: the six rods and two idle ones
NL = NCOL * NB
_Y = 0  # state at the step start (18 rows)
_YT = 18 * NB  # state at the stage point
_KC = 36 * NB  # its derivative
_KA = 54 * NB  # RK4 combination k1 + 2 k2 + 2 k3 + k4
_T = 72 * NB  # tangents at the step start (12 rows: theta, dp, dm, dn)
_TT = _T + 12 * NL  # at the stage point (9 rows; dn is constant)
_TK = _TT + 9 * NL  # derivative
_TA = _TK + 9 * NL  # RK4 combination
_WORK = _TA + 9 * NL


@njit(cache=True, inline="always")
def _state_deriv(W, i0, i1, i2, j0, j1, j2):
    """``W[_KC] = y'`` at the stage point ``W[_YT]`` of every lane: ``_kernel._deriv``'s arithmetic, zero loads.

    ``n`` is constant (no loads) and read from ``W[_Y]``; ``n'`` is not stored.
    """
    for b in range(NB):
        r00 = W[_YT + 3 * NB + b]
        r01 = W[_YT + 4 * NB + b]
        r02 = W[_YT + 5 * NB + b]
        r10 = W[_YT + 6 * NB + b]
        r11 = W[_YT + 7 * NB + b]
        r12 = W[_YT + 8 * NB + b]
        r20 = W[_YT + 9 * NB + b]
        r21 = W[_YT + 10 * NB + b]
        r22 = W[_YT + 11 * NB + b]
        n0 = W[_Y + 12 * NB + b]
        n1 = W[_Y + 13 * NB + b]
        n2 = W[_Y + 14 * NB + b]
        m0 = W[_YT + 15 * NB + b]
        m1 = W[_YT + 16 * NB + b]
        m2 = W[_YT + 17 * NB + b]
        v0 = i0 * (r00 * n0 + r10 * n1 + r20 * n2)
        v1 = i1 * (r01 * n0 + r11 * n1 + r21 * n2)
        v2 = i2 * (r02 * n0 + r12 * n1 + r22 * n2) + 1.0
        u0 = j0 * (r00 * m0 + r10 * m1 + r20 * m2)
        u1 = j1 * (r01 * m0 + r11 * m1 + r21 * m2)
        u2 = j2 * (r02 * m0 + r12 * m1 + r22 * m2)
        dp0 = r00 * v0 + r01 * v1 + r02 * v2
        dp1 = r10 * v0 + r11 * v1 + r12 * v2
        dp2 = r20 * v0 + r21 * v1 + r22 * v2
        W[_KC + b] = dp0
        W[_KC + NB + b] = dp1
        W[_KC + 2 * NB + b] = dp2
        W[_KC + 3 * NB + b] = r01 * u2 - r02 * u1
        W[_KC + 4 * NB + b] = -r00 * u2 + r02 * u0
        W[_KC + 5 * NB + b] = r00 * u1 - r01 * u0
        W[_KC + 6 * NB + b] = r11 * u2 - r12 * u1
        W[_KC + 7 * NB + b] = -r10 * u2 + r12 * u0
        W[_KC + 8 * NB + b] = r10 * u1 - r11 * u0
        W[_KC + 9 * NB + b] = r21 * u2 - r22 * u1
        W[_KC + 10 * NB + b] = -r20 * u2 + r22 * u0
        W[_KC + 11 * NB + b] = r20 * u1 - r21 * u0
        W[_KC + 15 * NB + b] = -(dp1 * n2 - dp2 * n1)
        W[_KC + 16 * NB + b] = -(dp2 * n0 - dp0 * n2)
        W[_KC + 17 * NB + b] = -(dp0 * n1 - dp1 * n0)


@njit(cache=True, inline="always")
def _tangent_deriv(W, a1, a3, b1, b3):
    """``W[_TK] = d/ds`` of the tangent columns ``W[_TT]`` at the stage point ``W[_YT]`` (``W[_KC]`` its derivative)."""
    for c in range(NCOL):
        for b in range(NB):
            l = c * NB + b
            d0 = W[_YT + 5 * NB + b]
            d1 = W[_YT + 8 * NB + b]
            d2 = W[_YT + 11 * NB + b]
            n0 = W[_Y + 12 * NB + b]
            n1 = W[_Y + 13 * NB + b]
            n2 = W[_Y + 14 * NB + b]
            m0 = W[_YT + 15 * NB + b]
            m1 = W[_YT + 16 * NB + b]
            m2 = W[_YT + 17 * NB + b]
            q0 = W[_KC + b]
            q1 = W[_KC + NB + b]
            q2 = W[_KC + 2 * NB + b]
            t0 = W[_TT + l]
            t1 = W[_TT + NL + l]
            t2 = W[_TT + 2 * NL + l]
            e0 = W[_T + 9 * NL + l]
            e1 = W[_T + 10 * NL + l]
            e2 = W[_T + 11 * NL + l]
            x0 = W[_TT + 6 * NL + l] - (t1 * m2 - t2 * m1)
            x1 = W[_TT + 7 * NL + l] - (t2 * m0 - t0 * m2)
            x2 = W[_TT + 8 * NL + l] - (t0 * m1 - t1 * m0)
            g = (b3 - b1) * (d0 * x0 + d1 * x1 + d2 * x2)
            W[_TK + l] = b1 * x0 + g * d0
            W[_TK + NL + l] = b1 * x1 + g * d1
            W[_TK + 2 * NL + l] = b1 * x2 + g * d2
            z0 = e0 - (t1 * n2 - t2 * n1)
            z1 = e1 - (t2 * n0 - t0 * n2)
            z2 = e2 - (t0 * n1 - t1 * n0)
            g = (a3 - a1) * (d0 * z0 + d1 * z1 + d2 * z2)
            v0 = t1 * q2 - t2 * q1 + a1 * z0 + g * d0
            v1 = t2 * q0 - t0 * q2 + a1 * z1 + g * d1
            v2 = t0 * q1 - t1 * q0 + a1 * z2 + g * d2
            W[_TK + 3 * NL + l] = v0
            W[_TK + 4 * NL + l] = v1
            W[_TK + 5 * NL + l] = v2
            W[_TK + 6 * NL + l] = -(v1 * n2 - v2 * n1 + q1 * e2 - q2 * e1)
            W[_TK + 7 * NL + l] = -(v2 * n0 - v0 * n2 + q2 * e0 - q0 * e2)
            W[_TK + 8 * NL + l] = -(v0 * n1 - v1 * n0 + q0 * e1 - q1 * e0)


@njit(cache=True, inline="always")
def _combine(W, y, k, acc, stage, size, a, wk):
    """RK4 bookkeeping of one block of ``size`` entries after a stage's derivatives ``W[k]``: add them to
    the combination ``W[acc]`` (``wk`` 0: start it, weight 1; else weight ``wk``) and, unless ``a`` is 0
    (the last stage), form the next stage point ``W[stage] = W[y] + a W[k]``.
    """
    if wk == 0.0:
        for i in range(size):
            W[acc + i] = W[k + i]
    elif wk == 2.0:
        for i in range(size):
            W[acc + i] = W[acc + i] + 2.0 * W[k + i]
    else:
        for i in range(size):
            W[acc + i] = W[acc + i] + W[k + i]
    if a != 0.0:
        for i in range(size):
            W[stage + i] = W[y + i] + a * W[k + i]


@njit(cache=True, inline="always")
def _stage(W, a, wk, tangent):
    """:func:`_combine` for the state and (with ``tangent``) the tangent columns."""
    _combine(W, _Y, _KC, _KA, _YT, 18 * NB, a, wk)
    if tangent:
        _combine(W, _T, _TK, _TA, _TT, 9 * NL, a, wk)


@njit(cache=True)
def rod_tips(y0, s, kse_inv, kbt_inv, tips, D, tangent):
    """Integrate the six rods ``y0 (6, 18)`` over the grid ``s (N+1,)`` to their tips, in place.

    ``tips (6, 18)`` receives the tip states (bitwise :func:`~crest.mechanics._kernel.integrate_rk4`'s,
    up to the sign of a zero force component); with ``tangent``, ``D (6, 12, 6)``
    receives the tip sensitivities ``d [theta, p, m, n](L) / d [n0, m0]`` (global
    frame; ``theta`` the spatial rotation, ``dR = theta^ R``).  The rod must be
    circular (``kse_inv[0] == kse_inv[1]``, ``kbt_inv[0] == kbt_inv[1]``).
    """
    N = s.shape[0] - 1
    i0, i1, i2 = kse_inv[0], kse_inv[1], kse_inv[2]
    j0, j1, j2 = kbt_inv[0], kbt_inv[1], kbt_inv[2]
    W = np.empty(_WORK)
    for i in range(_WORK if tangent else _T):  # without tangents the tangent rows stay unused
        W[i] = 0.0
    for b in range(6):
        for i in range(18):
            W[_Y + i * NB + b] = y0[b, i]
    for b in range(NB):
        W[_Y + 3 * NB + b] = 1.0 if b >= 6 else W[_Y + 3 * NB + b]  # idle lanes: R = I, zero wrench
        W[_Y + 7 * NB + b] = 1.0 if b >= 6 else W[_Y + 7 * NB + b]
        W[_Y + 11 * NB + b] = 1.0 if b >= 6 else W[_Y + 11 * NB + b]
    for i in range(18 * NB):
        W[_YT + i] = W[_Y + i]
    if tangent:
        for b in range(NB):
            for c in range(3):
                W[_T + (9 + c) * NL + c * NB + b] = 1.0  # dn = e_c
                W[_T + (6 + c) * NL + (3 + c) * NB + b] = 1.0  # dm = e_c
        for i in range(9 * NL):
            W[_TT + i] = W[_T + i]
    for j in range(N):
        h = s[j + 1] - s[j]
        for stage in range(4):  # the stage point is in W[_YT], W[_TT]: the step's start at stage 0
            _state_deriv(W, i0, i1, i2, j0, j1, j2)
            if tangent:
                _tangent_deriv(W, i0, i2, j0, j2)
            a = 0.5 * h if stage < 2 else (h if stage == 2 else 0.0)  # to the next stage point
            _stage(W, a, 0.0 if stage == 0 else (2.0 if stage < 3 else 1.0), tangent)
        w = h / 6.0
        for i in range(12 * NB):
            W[_Y + i] += w * W[_KA + i]
        for i in range(15 * NB, 18 * NB):
            W[_Y + i] += w * W[_KA + i]
        for i in range(18 * NB):
            W[_YT + i] = W[_Y + i]
        if tangent:
            for i in range(9 * NL):
                W[_T + i] += w * W[_TA + i]
            for i in range(9 * NL):
                W[_TT + i] = W[_T + i]
    for b in range(6):
        for i in range(18):
            tips[b, i] = W[_Y + i * NB + b]
    if tangent:
        for b in range(6):
            for i in range(NTAN):
                for c in range(NCOL):
                    D[b, i, c] = W[_T + i * NL + c * NB + b]


# --- residual, Jacobian and Newton iteration (eqs. 2.3-2.5, scaled as in _pcr._Problem) ---------


@njit(cache=True)
def base_states(P0, w, y0):
    """``y0 (6, 18)``: rods clamped upright (``R = I``) at ``P0 (6, 3)`` with base wrenches ``w (6, 6)``."""
    for i in range(6):
        for a in range(STATE_SIZE):
            y0[i, a] = 0.0
        for a in range(3):
            y0[i, a] = P0[i, a]
            y0[i, 3 + 4 * a] = 1.0
        for a in range(6):
            y0[i, 12 + a] = w[i, a]


@njit(cache=True)
def _quadratic_in_hat(v, a, b, out):
    """``out (3, 3) = I + a v^ + b v^ v^``: Rodrigues' form, which both of the maps below take."""
    W = np.zeros((3, 3))
    W[0, 1] = -v[2]
    W[0, 2] = v[1]
    W[1, 0] = v[2]
    W[1, 2] = -v[0]
    W[2, 0] = -v[1]
    W[2, 1] = v[0]
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                acc += W[i, k] * W[k, j]
            out[i, j] = (1.0 if i == j else 0.0) + a * W[i, j] + b * acc


@njit(cache=True)
def so3_exp(v, out):
    """Rodrigues ``out (3, 3) = exp(v^)``, the coefficients of ``_lie._coeffs`` (series below 1e-4 rad)."""
    t2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
    t = np.sqrt(t2)
    if t < 1e-4:
        a = 1.0 - t2 / 6.0 + t2 * t2 / 120.0
        b = 0.5 - t2 / 24.0 + t2 * t2 / 720.0
    else:
        a = np.sin(t) / t
        b = (1.0 - np.cos(t)) / (t * t)
    _quadratic_in_hat(v, a, b, out)


@njit(cache=True)
def left_jacobian_inv(phi, out):
    """``out (3, 3) = J_l(phi)^-1 = I - phi^/2 + (1/t^2 - (1 + cos t) / (2 t sin t)) phi^2`` (``t = |phi|``)."""
    t2 = phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2]
    t = np.sqrt(t2)
    if t < 1e-3:
        c = 1.0 / 12.0 + t2 / 720.0 + t2 * t2 / 30240.0
    else:
        c = 1.0 / t2 - (1.0 + np.cos(t)) / (2.0 * t * np.sin(t))
    _quadratic_in_hat(phi, -0.5, c, out)


@njit(cache=True)
def plate_wrench(tips, p, out):
    """``out (6,)``: eq. 2.3's rod side at the tips ``(6, 18)``, ``[sum n_i(L), sum (p_i(L) - p) x n_i(L) + m_i(L)]``.

    The sums in the order of the numpy expression it replaced in ``_pcr``: bitwise equal.
    """
    for a in range(6):
        out[a] = 0.0
    for i in range(6):
        y = tips[i]
        d0 = y[0] - p[0]
        d1 = y[1] - p[1]
        d2 = y[2] - p[2]
        out[0] += y[12]
        out[1] += y[13]
        out[2] += y[14]
        out[3] += d1 * y[14] - d2 * y[13] + y[15]
        out[4] += d2 * y[12] - d0 * y[14] + y[16]
        out[5] += d0 * y[13] - d1 * y[12] + y[17]


@njit(cache=True)
def residual(tips, p, R, rp, L, Fc, fm, Fa, M, r, phi):
    """Scaled residual ``r`` (36 constraints, then 6 equilibrium rows if ``fm``) of eqs. 2.3-2.5.

    ``tips (6, 18)`` rod tips, ``(p, R)`` plate pose, ``rp (6, 3)`` plate points,
    ``Fa`` the applied force at ``p`` and ``M`` the moment (``fm`` only).
    ``phi (6, 3)`` receives ``log(R^T R_i(L))^v`` (the kernel ``_pcr._pieces_kernel``'s
    formula).  Returns False if a residual is not finite or an angle is beyond
    3 rad (outside the formula's range: the trial is rejected).
    """
    ok = True
    E = np.empty((3, 3))
    sf = np.empty(6)
    for i in range(6):
        y = tips[i]
        for a in range(3):
            r[6 * i + a] = (y[a] - p[a] - (R[a, 0] * rp[i, 0] + R[a, 1] * rp[i, 1] + R[a, 2] * rp[i, 2])) / L
        for a in range(3):
            for b in range(3):
                E[a, b] = R[0, a] * y[3 + b] + R[1, a] * y[6 + b] + R[2, a] * y[9 + b]
        v0 = 0.5 * (E[2, 1] - E[1, 2])
        v1 = 0.5 * (E[0, 2] - E[2, 0])
        v2 = 0.5 * (E[1, 0] - E[0, 1])
        sn = np.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
        cs = 0.5 * (E[0, 0] + E[1, 1] + E[2, 2] - 1.0)
        th = np.arctan2(sn, cs)
        if not th <= 3.0:
            ok = False
        f = 1.0 + th * th / 6.0 if sn < 1e-8 else th / sn
        phi[i, 0] = f * v0
        phi[i, 1] = f * v1
        phi[i, 2] = f * v2
        for a in range(3):
            r[6 * i + 3 + a] = phi[i, a]
    if fm:
        plate_wrench(tips, p, sf)
        for a in range(3):
            r[36 + a] = (sf[a] - Fa[a]) / Fc
            r[39 + a] = (sf[3 + a] - M[a]) / (Fc * L)
    n = 42 if fm else 36
    for k in range(n):
        if not np.isfinite(r[k]):
            ok = False
    return ok


@njit(cache=True)
def jacobian(tips, D, p, R, rp, phi, L, Fc, K_env, has_K, J):
    """The scaled Jacobian ``J (42, 42)`` of :func:`residual` (FK_{q,F,M} layout) in the unknowns.

    Columns: the six rods' base wrenches (scaled by ``[Fc, Fc, Fc, Fc L, Fc L, Fc L]``),
    then the plate pose ``[dp / L, dtheta]`` (``R <- R exp(dtheta^)``).  Rows as
    :func:`residual` with ``fm``.  ``D (6, 12, 6)``: the rods' tip sensitivities
    (:func:`rod_tips`).  ``K_env (3, 3)``: environment spring (if ``has_K``).
    """
    for a in range(42):
        for b in range(42):
            J[a, b] = 0.0
    Jl = np.empty((3, 3))
    psi = np.empty(3)
    ws = np.array([Fc, Fc, Fc, Fc * L, Fc * L, Fc * L])
    sn = np.zeros(3)
    for i in range(6):
        y = tips[i]
        left_jacobian_inv(phi[i], Jl)
        d0 = y[0] - p[0]
        d1 = y[1] - p[1]
        d2 = y[2] - p[2]
        n0 = y[12]
        n1 = y[13]
        n2 = y[14]
        sn[0] += n0
        sn[1] += n1
        sn[2] += n2
        for k in range(6):
            col = 6 * i + k
            s = ws[k]
            t0 = D[i, 0, k]
            t1 = D[i, 1, k]
            t2 = D[i, 2, k]
            for a in range(3):
                psi[a] = R[0, a] * t0 + R[1, a] * t1 + R[2, a] * t2
            for a in range(3):
                J[6 * i + a, col] = D[i, 3 + a, k] * s / L
                J[6 * i + 3 + a, col] = (Jl[a, 0] * psi[0] + Jl[a, 1] * psi[1] + Jl[a, 2] * psi[2]) * s
                J[36 + a, col] = D[i, 9 + a, k] * s / Fc
            q0 = D[i, 3, k]
            q1 = D[i, 4, k]
            q2 = D[i, 5, k]
            e0 = D[i, 9, k]
            e1 = D[i, 10, k]
            e2 = D[i, 11, k]
            sm = s / (Fc * L)
            J[39, col] = (q1 * n2 - q2 * n1 + d1 * e2 - d2 * e1 + D[i, 6, k]) * sm
            J[40, col] = (q2 * n0 - q0 * n2 + d2 * e0 - d0 * e2 + D[i, 7, k]) * sm
            J[41, col] = (q0 * n1 - q1 * n0 + d0 * e1 - d1 * e0 + D[i, 8, k]) * sm
        # plate pose columns: c_pos = (p_L - p - R r_i) / L, c_rot = log(R^T R_L)
        h0 = rp[i, 0]
        h1 = rp[i, 1]
        h2 = rp[i, 2]
        for a in range(3):
            J[6 * i + a, 36 + a] = -1.0
            # (R hat(r_i))[a, :] / L
            J[6 * i + a, 39] = (R[a, 1] * h2 - R[a, 2] * h1) / L
            J[6 * i + a, 40] = (R[a, 2] * h0 - R[a, 0] * h2) / L
            J[6 * i + a, 41] = (R[a, 0] * h1 - R[a, 1] * h0) / L
            for b in range(3):
                J[6 * i + 3 + a, 39 + b] = -Jl[a, b]
    if has_K:
        for a in range(3):
            for b in range(3):
                J[36 + a, 36 + b] = K_env[a, b] * L / Fc
    J[39, 37] = -sn[2] / Fc
    J[39, 38] = sn[1] / Fc
    J[40, 36] = sn[2] / Fc
    J[40, 38] = -sn[0] / Fc
    J[41, 36] = -sn[1] / Fc
    J[41, 37] = sn[0] / Fc


@njit(cache=True)
def evaluate(P0, s, kse_inv, kbt_inv, rp, L, Fc, fm, F, M, K_env, has_K, p_env, w, p, R, tangent, y0, tips, D, r, phi, J):
    """Rods at the base wrenches ``w``: tips, the scaled residual ``r`` and (with ``tangent``) ``J``.

    One integration of the six rods (with their tangent columns if
    ``tangent``).  Returns :func:`residual`'s flag.
    """
    base_states(P0, w, y0)
    rod_tips(y0, s, kse_inv, kbt_inv, tips, D, tangent)
    Fa = F.copy()
    if has_K:
        for a in range(3):
            for b in range(3):
                Fa[a] -= K_env[a, b] * (p[b] - p_env[b])
    ok = residual(tips, p, R, rp, L, Fc, fm, Fa, M, r, phi)
    if tangent:
        jacobian(tips, D, p, R, rp, phi, L, Fc, K_env, has_K, J)
    return ok


@njit(cache=True)
def _copy(src, dst):
    """``dst[:, :] = src`` for 2-D arrays (explicit loops compile faster than slice assignment)."""
    for i in range(src.shape[0]):
        for j in range(src.shape[1]):
            dst[i, j] = src[i, j]


@njit(cache=True)
def _lm_step(A, r, lam, dx):
    """Levenberg-Marquardt step ``dx = -(A^T A + lam diag(max(diag(A^T A), 1e-12)))^-1 A^T r``; False if singular."""
    n_res, n = A.shape
    JtJ = np.empty((n, n))
    g = np.empty(n)
    for a in range(n):
        acc = 0.0
        for k in range(n_res):
            acc -= A[k, a] * r[k]
        g[a] = acc
        for b in range(n):
            acc = 0.0
            for k in range(n_res):
                acc += A[k, a] * A[k, b]
            JtJ[a, b] = acc
    for a in range(n):
        JtJ[a, a] += lam * max(JtJ[a, a], 1e-12)
    pv = np.empty(n, dtype=np.int64)
    if not lu_factor(JtJ, pv):
        return False
    lu_solve(JtJ, pv, g, dx)
    return True


@njit(cache=True)
def _trial(w, p, R, dx, cols, L, Fc, fm, tau, wt, pt, Rt):
    """The iterate ``(wt, pt, Rt)`` a step ``dx`` in the free scaled unknowns ``cols`` leads to (``R exp(dtheta^)``)."""
    dxf = np.zeros(42)
    for b in range(cols.shape[0]):
        dxf[cols[b]] = dx[b]
    for i in range(6):
        for a in range(6):
            wt[i, a] = w[i, a] + dxf[6 * i + a] * (Fc if a < 3 else Fc * L)
        if not fm:
            wt[i, 2] = tau[i]
    for a in range(3):
        pt[a] = p[a] + dxf[36 + a] * L
    E = np.empty((3, 3))
    so3_exp(dxf[39:42], E)
    for a in range(3):
        for b in range(3):
            Rt[a, b] = R[a, 0] * E[0, b] + R[a, 1] * E[1, b] + R[a, 2] * E[2, b]


@njit(cache=True)
def newton(P0, s, kse_inv, kbt_inv, rp, L, Fc, fm, F, M, K_env, has_K, p_env, tau, cols, w, p, R, lam, tol, max_iter, J, jstate, rho, tips, s_jac, want_J):
    """Damped Newton on eqs. 2.3-2.5 from ``(w, p, R)`` (updated in place), the logic of ``_pcr._newton``.

    ``cols``: the free unknowns among the 42 (all in FK_{q,F,M}; without the
    known ``n_i(0)·e3 = tau_i`` in FK_{q,tau}, whose ``tau`` is then imposed).
    Trials integrate the rods alone, except one that the last contraction
    predicts to converge, which carries the tangents (so the solution comes
    with its exact Jacobian, on the grid ``s``).  The chord Jacobian is
    recomputed at the current point when an undamped step contracted the
    residual by less than ``rho`` (``rho = 0``: every step), when a step from an
    older Jacobian failed (before damping), or when there is none; its LU
    factorization serves every undamped step until then.  In the local phase
    (the step undamped, the residual below ``_CHORD_NORM``) it is a chord
    Jacobian, the rods with their tangents on the coarser grid ``s_jac`` (12
    steps for the default 48: a quarter of the cost, ~3e-4 relative from the
    exact one; the iteration counts stay as they were, the solutions within
    the tolerance: 4e-13 relative on the bench's warm solves); else, and after
    a chord Jacobian failed to contract a step, the exact one.
    With ``want_J``, a converged iteration ends with the exact Jacobian at its
    point (one more integration with the tangents if the last trial did not
    carry them).  ``J (42, 42)`` in/out, valid on entry if ``jstate > 0``.  Returns
    ``(norm, iterations, jstate)``: ``jstate`` 1 if ``J`` is the exact
    Jacobian at the returned point, 2 if a chord Jacobian of this call or an
    earlier iterate's, 0 if it is the one passed in (or none).
    """
    n_res = 42 if fm else 36
    n = cols.shape[0]
    y0 = np.empty((6, STATE_SIZE))
    D = np.empty((6, NTAN, NCOL))
    r = np.empty(42)
    rt = np.empty(42)
    mr = np.empty(n_res)
    phi = np.empty((6, 3))
    wt = np.empty((6, 6))
    pt = np.empty(3)
    Rt = np.empty((3, 3))
    Tt = np.empty((6, STATE_SIZE))
    Jt = np.empty((42, 42))
    A = np.empty((n_res, n))
    LU = np.empty((n, n))
    piv = np.empty(n, dtype=np.int64)
    dx = np.empty(n)
    if not fm:
        for i in range(6):
            w[i, 2] = tau[i]
    have = jstate > 0  # a Jacobian to step with
    fresh = False  # ... computed at the current point
    factored = False  # LU holds its factorization
    singular = False
    out = 0
    ok = evaluate(P0, s, kse_inv, kbt_inv, rp, L, Fc, fm, F, M, K_env, has_K, p_env, w, p, R, False, y0, tips, D, r, phi, J)
    cost = 0.0
    norm = 0.0
    for k in range(n_res):
        cost += r[k] * r[k]
        norm = max(norm, abs(r[k]))
    if not ok:
        norm = np.inf
    it = 0
    stalled = 0
    undamped = False
    ratio = 1.0  # last contraction of the max residual
    chord = False  # the next Jacobian may be a chord one (coarse grid)
    jkind = 0  # the Jacobian in use: 0 exact, 1 chord (untried), 2 chord that has contracted a step by rho
    while True:
        if norm <= tol:
            if not want_J or out == 1:
                break
            have = False  # converged without the exact Jacobian here: compute it (below), then stop
            chord = False
        elif it >= max_iter:
            break
        else:
            it += 1
        if not have:  # the Jacobian here (chord: on the coarse grid); tips and residual here are known (scratch Tt, rt)
            evaluate(P0, s_jac if chord else s, kse_inv, kbt_inv, rp, L, Fc, fm, F, M, K_env, has_K, p_env, w, p, R, True, y0, Tt, D, rt, phi, J)
            fresh = not chord  # a step from a chord Jacobian that fails retries with the exact one before damping
            jkind = 1 if chord else 0
            out = 2 if chord else 1
            have = True
            factored = False
        if norm <= tol:
            break
        if not factored:
            for a in range(n_res):
                for b in range(n):
                    A[a, b] = J[a, cols[b]]
            _copy(A, LU)
            singular = not lu_factor(LU, piv)
            factored = True
        accepted = False
        new_norm = norm
        with_J = False
        for attempt in range(16):
            if lam == 0.0:
                if singular:
                    lam = 1e-6
                    continue
                for a in range(n_res):
                    mr[a] = -r[a]
                lu_solve(LU, piv, mr, dx)
            else:
                if not _lm_step(A, r, lam, dx):
                    lam = max(10.0 * lam, 1e-4)
                    continue
            _trial(w, p, R, dx, cols, L, Fc, fm, tau, wt, pt, Rt)
            with_J = lam == 0.0 and attempt == 0 and ratio * norm <= tol
            okt = evaluate(P0, s, kse_inv, kbt_inv, rp, L, Fc, fm, F, M, K_env, has_K, p_env, wt, pt, Rt, with_J, y0, Tt, D, rt, phi, Jt)
            if not okt:
                lam = max(10.0 * lam, 1e-4)
                continue
            ct = 0.0
            tn = 0.0
            for k in range(n_res):
                ct += rt[k] * rt[k]
                tn = max(tn, abs(rt[k]))
            if ct < cost:
                _copy(wt, w)
                for a in range(3):
                    p[a] = pt[a]
                _copy(Rt, R)
                _copy(Tt, tips)
                for k in range(42):
                    r[k] = rt[k]
                cost = ct
                new_norm = tn
                undamped = lam == 0.0
                lam = 0.0 if lam < 1e-7 else lam / 10.0
                accepted = True
                break
            with_J = False
            if not fresh:
                break  # retry with the Jacobian at the current point before damping
            lam = max(10.0 * lam, 1e-6)
        if not accepted and not fresh:
            have = False
            chord = False
            continue
        if not accepted:
            break
        if with_J:  # the accepted trial carried its Jacobian
            _copy(Jt, J)
            fresh = True
            factored = False
            jkind = 0
            out = 1
        else:
            fresh = False
            if out == 1:
                out = 2  # the exact Jacobian is now an earlier iterate's
            if new_norm > tol and (new_norm > rho * norm or not undamped):
                have = False  # poor contraction: recompute at the new point
                # a chord Jacobian if the iteration is local: undamped, a small residual, and no untried
                # chord Jacobian just failed to contract (near-singular points need the exact one)
                chord = undamped and new_norm <= _CHORD_NORM and jkind != 1
            elif jkind == 1:
                jkind = 2
        ratio = new_norm / norm if norm > 0.0 else 0.0
        stalled = stalled + 1 if new_norm > 0.5 * norm else 0
        norm = new_norm
        if stalled >= 4 and norm < 1e3 * tol:
            break  # at the round-off floor
    return norm, it, out


# --- what the Python API does with a solution (sensing, linearization, stability) ---------------


@njit(cache=True)
def ift_rhs(tips, L, Fc, rhs):
    """``rhs (42, 12)``: the scaled residual's derivatives in ``[F, M]`` (columns 0-5) and the strokes (6-11).

    ``d r_eq / d [F, M] = -diag(1 / [Fc, Fc, Fc, Fc L, Fc L, Fc L])``; a stroke
    translates its rod along e3: ``1 / L`` in its tip-position row and
    ``e3 x n_i(L) / (Fc L)`` in the moment rows.
    """
    for a in range(42):
        for b in range(12):
            rhs[a, b] = 0.0
    FL = Fc * L
    for k in range(6):
        rhs[36 + k, k] = -(1.0 / (Fc if k < 3 else FL))
        rhs[6 * k + 2, 6 + k] = 1.0 / L
        rhs[39, 6 + k] = -tips[k, 13] / FL
        rhs[40, 6 + k] = tips[k, 12] / FL


@njit(cache=True)
def linearize(J, tips, R, L, Fc, C, Jq):
    """The implicit function theorem at a solution from its exact Jacobian ``J (42, 42)`` (FK_{q,F,M} layout).

    ``dx = -J^-1 (d r / d [F, M, q])`` (one LU factorization, :func:`ift_rhs`'s
    twelve columns) gives the plate compliance ``C (6, 6) = d [p, R dtheta] / d [F, M]``
    and the actuation Jacobian ``Jq (6, 6) = d [R^T p, dtheta] / d q``.
    Returns False if ``J`` is singular or a result is not finite.
    """
    A = J.copy()
    piv = np.empty(42, dtype=np.int64)
    if not lu_factor(A, piv):
        return False
    rhs = np.empty((42, 12))
    ift_rhs(tips, L, Fc, rhs)
    dx = np.empty((42, 12))
    lu_solve_columns(A, piv, rhs, dx, 36)  # the plate-pose rows 36-41 only
    for a in range(36, 42):
        for k in range(12):
            dx[a, k] = -dx[a, k]
    for a in range(3):
        for k in range(6):
            C[a, k] = dx[36 + a, k] * L
            C[3 + a, k] = R[a, 0] * dx[39, k] + R[a, 1] * dx[40, k] + R[a, 2] * dx[41, k]
            Jq[a, k] = (R[0, a] * dx[36, 6 + k] + R[1, a] * dx[37, 6 + k] + R[2, a] * dx[38, 6 + k]) * L
            Jq[3 + a, k] = dx[39 + a, 6 + k]
    for a in range(6):
        for k in range(6):
            if not (np.isfinite(C[a, k]) and np.isfinite(Jq[a, k])):
                return False
    return True


@njit(cache=True)
def positive_definite(C, L, scale):
    """Whether the plate compliance ``C (6, 6)`` is positive definite, in the congruent units
    ``D C D scale`` (``D = diag(1, 1, 1, L, L, L)``), symmetrized: a Cholesky factorization."""
    S = np.empty((6, 6))
    for i in range(6):
        di = 1.0 if i < 3 else L
        for j in range(6):
            dj = 1.0 if j < 3 else L
            S[i, j] = di * C[i, j] * dj * scale
    for i in range(6):
        for j in range(i):
            S[i, j] = 0.5 * (S[i, j] + S[j, i])
    for k in range(6):
        d = S[k, k]
        for m in range(k):
            d -= S[k, m] * S[k, m]
        if not d > 0.0:
            return False
        d = np.sqrt(d)
        S[k, k] = d
        for i in range(k + 1, 6):
            acc = S[i, k]
            for m in range(k):
                acc -= S[i, m] * S[k, m]
            S[i, k] = acc / d
    return True
