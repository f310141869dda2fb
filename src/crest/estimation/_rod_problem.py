"""The shape-fitting problem of eqs. 3.1-3.3 / 4.1 for a cantilevered rod.

Formulation (and why)
---------------------
*Free-tip conditions eliminated exactly.*  With loads given in the rod's local
frame (eq. 3.7, no gravity), the static solution is equivariant under rigid
motions.  So the rod is integrated **from the tip** (``n(L) = m(L) = 0`` as the
initial condition, tip pose the identity) to the base, and the resulting curve
is placed rigidly so that its base has the registration pose ``(p0, R0)``.
Neither the base wrench nor the tip conditions are unknowns: ``n0, m0`` come
out of the integration, ``c(x) = 0`` holds to integration accuracy, and there
is no stiff penalty weight or inner shooting loop.  (Dissertation eq. 3.3's
``[n0, m0]`` and constraint ``c`` are thus replaced by an exact elimination; the
minimum is the same.)

*Registration.*  ``U = [p0 (3), R0]`` with ``R0 = Rx(alpha) Ry(beta)``: the base
rotation about the rod's own axis is an exact gauge against the direction of
local loads, so it is not an unknown.

*Arc lengths by variable projection.*  Instead of one unknown arc length per
point (eq. 3.12), each interior point's residual is its offset from the
*closest point* of the model curve (the per-point arc lengths are eliminated
exactly; since the offset is normal to the curve there, the Jacobian is the
normal-projected one).  The two end points keep full vector residuals at
``s = 0`` and at their measured arc length (the tip): without them the load
locations are not identifiable (estimation notes: sliding all loads along the
rod and the base against them gives the same curve).

*Planar data* (all ``y = 0``, as from one camera) is fitted in the x-z plane:
the out-of-plane unknowns are fixed at zero (they are exactly decoupled at a
planar solution) and an interior residual is the signed in-plane normal
distance; this halves the cost and makes the degrees of freedom of the
noise estimate exact.

Residuals are whitened by ``sigma_ref`` and unknowns scaled to order one
(forces by ``EI/L^2``; positions by 0.1 mm; angles by 1 mrad).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

from ..mechanics import DEFAULT_STEPS, Dirac, Fourier, Gaussian, Rod, integrate
from ..mechanics._loads import _D, Reversed, sigmoid_bound_inverse, sine_bound, sine_bound_inverse
from ..mechanics._rod import _hermite
from ._closest import closest_points
from ._problem import Problem

_Reversed = Reversed  # the loads seen from the tip (moved to crest.mechanics._loads: discretized compiled there)


def _rot_x(a):
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(np.shape(a) + (3, 3))
    R[..., 0, 0] = 1
    R[..., 1, 1], R[..., 1, 2], R[..., 2, 1], R[..., 2, 2] = c, -s, s, c
    return R


def _rot_y(b):
    c, s = np.cos(b), np.sin(b)
    R = np.zeros(np.shape(b) + (3, 3))
    R[..., 1, 1] = 1
    R[..., 0, 0], R[..., 0, 2], R[..., 2, 0], R[..., 2, 2] = c, s, -s, c
    return R


# --------------------------------------------------------------------------- loads


class LoadModel:
    """Adapter between a parameterization's ``gamma`` and the estimator.

    ``phys`` are the physical parameters the uncertainty is reported in
    (forces in N, locations and widths in m); the solver works on ``gamma``
    (bounded reparameterizations).  Subclasses define the maps.
    """

    load = None

    def y_mask(self):
        """Boolean mask over ``gamma``: out-of-plane (local y) amplitude entries."""
        raise NotImplementedError

    def scales(self, Fc, L):
        raise NotImplementedError

    def to_phys(self, gamma):
        return np.array(gamma, dtype=float)

    def from_phys(self, phys):
        return np.array(phys, dtype=float)

    def phys_steps(self, phys, L, Fc):
        """Signed FD steps in ``phys`` (one-sided inward at bounds); ``Fc = EI/L^2`` [N]."""
        raise NotImplementedError


class DiracModel(LoadModel):
    """K sliding point loads; ``phys = [a^x (K), a^y (K), mu (K)]``."""

    def __init__(self, L, K):
        self.load = Dirac(L, K=K)
        self.K, self.L = K, L

    def y_mask(self):
        m = np.zeros(3 * self.K, bool)
        m[self.K : 2 * self.K] = True
        return m

    def scales(self, Fc, L):
        return np.concatenate([np.full(2 * self.K, Fc), np.ones(self.K)])

    def to_phys(self, gamma):
        g = np.array(gamma, dtype=float)
        g[..., 2 * self.K :] = sine_bound(g[..., 2 * self.K :], self.L)
        return g

    def from_phys(self, phys):
        g = np.array(phys, dtype=float)
        g[..., 2 * self.K :] = sine_bound_inverse(g[..., 2 * self.K :], self.L)
        return g

    def phys_steps(self, phys, L, Fc):
        h = np.concatenate([np.full(2 * self.K, 1e-6 * Fc), np.full(self.K, 1e-7 * L)])
        mu = phys[2 * self.K :]
        h[2 * self.K :] *= np.where(mu + h[2 * self.K :] > L, -1.0, 1.0)
        return h


class GaussianModel(LoadModel):
    """K Gaussian loads; ``phys = [F^x (K), F^y (K), mu (K), w (K)]``.

    ``F`` is the force the Gaussian applies *on the rod*, ``a sqrt(2 pi) w`` (eq.
    4.5) times the fraction of the bell within ``[0, L]`` (a load centred at
    the tip puts half of its eq. 4.5 resultant on the rod).
    """

    def __init__(self, L, K, w_min=1e-3, w_max=0.05):
        self.load = Gaussian(L, K=K, w_min=w_min, w_max=w_max)
        self.K, self.L = K, L

    def y_mask(self):
        m = np.zeros(4 * self.K, bool)
        m[self.K : 2 * self.K] = True
        return m

    def scales(self, Fc, L):
        # amplitudes [N/m] of a ~5 mm wide load of force Fc
        return np.concatenate([np.full(2 * self.K, Fc / (np.sqrt(2 * np.pi) * 5e-3)), np.ones(2 * self.K)])

    def _on_rod(self, mu, w):
        from scipy.special import ndtr

        return np.sqrt(2 * np.pi) * w * (ndtr((self.L - mu) / w) - ndtr(-mu / w))

    def to_phys(self, gamma):
        g = np.atleast_2d(np.array(gamma, dtype=float))
        K = self.K
        w = self.load.width(g)
        mu = self.load.mu(g)
        out = g.copy()
        out[:, : 2 * K] = g[:, : 2 * K] * np.tile(self._on_rod(mu, w), 2)
        out[:, 2 * K : 3 * K] = mu
        out[:, 3 * K :] = w
        return out.reshape(np.shape(gamma))

    def from_phys(self, phys):
        p = np.atleast_2d(np.array(phys, dtype=float))
        K = self.K
        mu, w = p[:, 2 * K : 3 * K], p[:, 3 * K :]
        out = p.copy()
        out[:, : 2 * K] = p[:, : 2 * K] / np.tile(self._on_rod(mu, w), 2)
        out[:, 2 * K : 3 * K] = sigmoid_bound_inverse(mu, self.L, self.load.eps)
        lo, hi = self.load.w_min, self.load.w_max
        out[:, 3 * K :] = np.arctanh(np.clip(2.0 * (w - lo) / (hi - lo) - 1.0, -1 + 1e-15, 1 - 1e-15))
        return out.reshape(np.shape(phys))

    def centroid(self, mu, w):
        """Centroid [m] of a bell ``(mu, w)`` truncated to ``[0, L]`` and its gradient ``(d/dmu, d/dw)``."""
        from scipy.special import ndtr

        def c(m, ww):
            a, b = -m / ww, (self.L - m) / ww
            phi = lambda z: np.exp(-0.5 * z * z) / np.sqrt(2 * np.pi)
            Z = max(ndtr(b) - ndtr(a), 1e-300)
            return m + ww * (phi(a) - phi(b)) / Z

        h = 1e-9
        c0 = float(c(mu, w))
        return c0, np.array([(c(mu + h, w) - c(mu - h, w)) / (2 * h), (c(mu, w + h) - c(mu, w - h)) / (2 * h)])

    def unresolved(self, phys, sd, z=2.0):
        """Mask over ``phys``: widths less than ``z`` standard deviations above ``w_min``."""
        K = self.K
        m = np.zeros(4 * K, bool)
        m[3 * K :] = (np.asarray(phys)[3 * K :] - self.load.w_min) < z * np.asarray(sd)[3 * K :]
        return m

    def active_bounds(self, phys, rel=1.5):
        """Mask over ``phys``: widths within ``rel`` of ``w_min`` (at the bound)."""
        K = self.K
        m = np.zeros(4 * K, bool)
        m[3 * K :] = np.asarray(phys)[3 * K :] <= rel * self.load.w_min
        return m

    def phys_steps(self, phys, L, Fc):
        K = self.K
        h = np.concatenate([np.full(2 * K, 1e-6 * Fc), np.full(K, 1e-7 * L), np.full(K, 1e-8)])
        mu, w = phys[2 * K : 3 * K], phys[3 * K :]
        h[2 * K : 3 * K] *= np.where(mu + h[2 * K : 3 * K] >= L, -1.0, 1.0)
        h[3 * K :] *= np.where(w + h[3 * K :] >= self.load.w_max, -1.0, 1.0)
        return h


class FourierModel(LoadModel):
    """The eq. 3.8 series; ``phys = gamma`` (coefficients in N/m)."""

    def __init__(self, L, n_terms=21):
        self.load = Fourier(L, n_terms=n_terms)
        self.N, self.L = n_terms, L

    def y_mask(self):
        N = self.N
        m = np.zeros(self.load.n_params, bool)
        m[N + 1 : 2 * N + 2] = True
        m[3 * N + 2 :] = True
        return m

    def scales(self, Fc, L):
        return np.full(self.load.n_params, Fc / L)

    def phys_steps(self, phys, L, Fc):
        return np.full(self.load.n_params, 1e-6 * Fc / L)


def _unique_rows(A):
    """``(unique rows, inverse)`` of ``A`` (B, n) in order of first appearance: ``np.unique(axis=0)``
    without its sort of structured views (a quarter of a Fourier fit's time, issue 15)."""
    first: dict = {}
    inv = np.fromiter((first.setdefault(row.tobytes(), len(first)) for row in np.ascontiguousarray(A)), dtype=np.intp, count=len(A))
    keep = np.zeros(len(first), dtype=np.intp)
    keep[inv[::-1]] = np.arange(len(A))[::-1]
    return A[keep], inv


@intrinsic
def _fma(typingctx, a, b, c):
    """``a b + c`` rounded once (LLVM's fma: one instruction where the CPU has it)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        d = ir.DoubleType()
        return builder.call(builder.module.declare_intrinsic("llvm.fma", [d], ir.FunctionType(d, [d, d, d])), args)

    return sig, codegen


@njit(cache=True)
def _dot3(fused, a0, a1, a2, b0, b1, b2):
    """``a . b`` as numpy's matmul of (Q >= 2, 3) @ (3, 3) gives it: BLAS' fused chain or the plain sum."""
    if fused:
        return _fma(a2, b2, _fma(a1, b1, a0 * b0))
    return a0 * b0 + a1 * b1 + a2 * b2


@njit(cache=True)
def _mv3(fused, R, x0, x1, x2, i):
    """``(R x)_i`` as numpy's stacked (3, 3) @ (3, 1) gives it: OpenBLAS' gemv FMA order or the plain sum."""
    if fused:
        return _fma(R[i, 2], x2, _fma(R[i, 0], x0, R[i, 1] * x1))
    return R[i, 0] * x0 + R[i, 1] * x1 + R[i, 2] * x2


def _matmul_is_fused():
    """``(gemm, gemv)``: whether numpy's (Q, 3) @ (3, 3) product is ``fma(a2, b2, fma(a1, b1, a0 b0))`` and
    its (3, 3) @ (3, 1) product ``fma(a2, x2, fma(a0, x0, a1 x1))`` here (OpenBLAS' FMA kernels) rather
    than plain sums, so that :func:`_model_rows` reproduces numpy's arithmetic bitwise."""
    rng = np.random.default_rng(0)
    A, M, x = rng.standard_normal((64, 3)), rng.standard_normal((64, 3, 3)), rng.standard_normal((64, 3, 1))
    mm, mv = np.empty((64, 3)), np.empty((64, 3))
    _probe(A, M[0], M, x, mm, mv)
    return bool(np.array_equal(mm, A @ M[0])), bool(np.array_equal(mv, (M @ x)[:, :, 0]))


@njit(cache=True)
def _probe(A, M0, M, x, mm, mv):
    for k in range(A.shape[0]):
        for i in range(3):
            mm[k, i] = _dot3(True, A[k, 0], A[k, 1], A[k, 2], M0[0, i], M0[1, i], M0[2, i])
            mv[k, i] = _mv3(True, M[k], x[k, 0, 0], x[k, 1, 0], x[k, 2, 0], i)


@njit(cache=True)
def _curve_rows(L, s_rev, y_rev, inv, tip_x, kse_inv, s_f, p_f, dp_f, tip):
    """The flipped model curves of :meth:`RodShapeProblem.evaluate` (one compiled pass, issue 17).

    ``s_rev`` (U, N+1) / ``y_rev`` (U, N+1, 18): the U distinct integrations from the tip; row
    ``b`` of the B parameter rows uses ``inv[b]``.  Fills the forward grid ``s_f`` (B, N+1)
    ``= L - s'`` ascending, positions ``p_f`` and tangents ``dp_f = -p'`` (B, N+1, 3), and the
    tip point ``tip`` (U, 3) at reversed arc length ``tip_x`` (cubic Hermite,
    :meth:`RodSolution.positions_at`).  Bitwise the numpy arithmetic of :meth:`RodSolution.dp_ds`
    (its einsums: ``R^T n`` summed in order, ``R v`` as ``(0 + 2) + 1``).
    """
    U, N1 = s_rev.shape
    p_r = np.empty((U, N1, 3))
    dp_r = np.empty((U, N1, 3))
    for u in range(U):
        for j in range(N1):
            y = y_rev[u, j]
            v0 = kse_inv[0] * (y[3] * y[12] + y[6] * y[13] + y[9] * y[14])
            v1 = kse_inv[1] * (y[4] * y[12] + y[7] * y[13] + y[10] * y[14])
            v2 = kse_inv[2] * (y[5] * y[12] + y[8] * y[13] + y[11] * y[14]) + 1.0
            for i in range(3):
                p_r[u, j, i] = y[i]
                dp_r[u, j, i] = (y[3 + 3 * i] * v0 + y[5 + 3 * i] * v2) + y[4 + 3 * i] * v1
    sq = np.empty((U, 1))
    out = np.empty((U, 1, 3))
    for u in range(U):
        sq[u, 0] = tip_x
    _hermite(s_rev, p_r, dp_r, sq, out)
    for u in range(U):
        for i in range(3):
            tip[u, i] = out[u, 0, i]
    for b in range(inv.shape[0]):
        u = inv[b]
        for j in range(N1):
            s_f[b, N1 - 1 - j] = L - s_rev[u, j]
            for i in range(3):
                p_f[b, N1 - 1 - j, i] = p_r[u, j, i]
                dp_f[b, N1 - 1 - j, i] = -dp_r[u, j, i]


@njit(cache=True)
def _to_model(fused, interior, R_T, t_T, qm):
    """``qm[b, k] = R_T[b]^T (interior[k] - t_T[b])``: the points (Q, 3) [m] in each row's model frame,
    as numpy's ``(q - t) @ R_T`` gives it (``fused``: :func:`_matmul_is_fused`)."""
    for b in range(qm.shape[0]):
        R = R_T[b]
        for k in range(interior.shape[0]):
            x0 = interior[k, 0] - t_T[b, 0]
            x1 = interior[k, 1] - t_T[b, 1]
            x2 = interior[k, 2] - t_T[b, 2]
            for i in range(3):
                qm[b, k, i] = _dot3(fused, x0, x1, x2, R[0, i], R[1, i], R[2, i])


@njit(cache=True)
def _offset_rows(fused, R_T, d_out, t_out, planar, r):
    """The closest points' offsets ``d_out`` (B, Q, 3) (model frame) back in the world frame into
    ``r[b, :Q]`` (planar: the signed in-plane normal distance, from the tangents ``t_out``) or
    ``r[b, :3Q]`` [m] (not whitened), with numpy's ``d @ R_T^T`` products (``fused``)."""
    for b in range(d_out.shape[0]):
        R = R_T[b]
        for k in range(d_out.shape[1]):
            d = d_out[b, k]
            w0 = _dot3(fused, d[0], d[1], d[2], R[0, 0], R[0, 1], R[0, 2])
            w1 = _dot3(fused, d[0], d[1], d[2], R[1, 0], R[1, 1], R[1, 2])
            w2 = _dot3(fused, d[0], d[1], d[2], R[2, 0], R[2, 1], R[2, 2])
            if planar:
                tt = t_out[b, k]
                tw0 = _dot3(fused, tt[0], tt[1], tt[2], R[0, 0], R[0, 1], R[0, 2])
                tw2 = _dot3(fused, tt[0], tt[1], tt[2], R[2, 0], R[2, 1], R[2, 2])
                nrm = np.sqrt(tw2 * tw2 + tw0 * tw0)
                r[b, k] = w0 * (tw2 / nrm) + w2 * (-tw0 / nrm)
            else:
                r[b, 3 * k] = w0
                r[b, 3 * k + 1] = w1
                r[b, 3 * k + 2] = w2


@njit(cache=True)
def _frame_rows(mm, mv, y_rev, inv, reg, tip_m, q0, q_tip, planar, R_T, t_T, n0, m0, r):
    """The rigid placement of :meth:`RodShapeProblem.evaluate` (compiled): per row ``b`` the base
    rotation ``R0 = Rx(alpha) Ry(beta)`` and position from ``reg[b] = [p0 (3), alpha, beta]``, the
    model -> world motion ``R_T`` (B, 3, 3), ``t_T`` (B, 3) that puts the integration's end
    ``y_rev[inv[b], -1]`` (the base) there, the base wrench ``n0, m0`` (B, 3) in the world frame,
    and the base and tip anchors' offsets from ``q0``, ``q_tip`` into the last 4 (planar: x, z)
    or 6 columns of ``r``.  ``mm, mv``: numpy's gemm / gemv products are fused (:func:`_matmul_is_fused`).
    """
    Rx = np.zeros((3, 3))
    Ry = np.zeros((3, 3))
    R0 = np.empty((3, 3))
    Re = np.empty((3, 3))
    m = r.shape[1]
    for b in range(inv.shape[0]):
        ye = y_rev[inv[b], y_rev.shape[1] - 1]
        c = np.cos(reg[b, 3])
        s = np.sin(reg[b, 3])
        Rx[0, 0] = 1.0
        Rx[1, 1] = c
        Rx[1, 2] = -s
        Rx[2, 1] = s
        Rx[2, 2] = c
        c = np.cos(reg[b, 4])
        s = np.sin(reg[b, 4])
        Ry[1, 1] = 1.0
        Ry[0, 0] = c
        Ry[0, 2] = s
        Ry[2, 0] = -s
        Ry[2, 2] = c
        for i in range(3):
            for k in range(3):
                R0[i, k] = _dot3(mm, Rx[i, 0], Rx[i, 1], Rx[i, 2], Ry[0, k], Ry[1, k], Ry[2, k])
                Re[i, k] = ye[3 + 3 * i + k] * _D[k]  # base orientation in the model frame (R~ D)
        R = R_T[b]
        for i in range(3):
            for k in range(3):
                R[i, k] = _dot3(mm, R0[i, 0], R0[i, 1], R0[i, 2], Re[k, 0], Re[k, 1], Re[k, 2])
        for i in range(3):
            t_T[b, i] = reg[b, i] - _mv3(mv, R, ye[0], ye[1], ye[2], i)
            n0[b, i] = _mv3(mv, R, -ye[12], -ye[13], -ye[14], i)
            m0[b, i] = _mv3(mv, R, -ye[15], -ye[16], -ye[17], i)
        tm = tip_m[inv[b]]
        for i in range(3):
            base = reg[b, i] - q0[i]
            tip = (_mv3(mv, R, tm[0], tm[1], tm[2], i) + t_T[b, i]) - q_tip[i]
            if not planar:
                r[b, m - 6 + i] = base
                r[b, m - 3 + i] = tip
            elif i != 1:
                r[b, m - 4 + i // 2] = base
                r[b, m - 2 + i // 2] = tip


_FUSED = _matmul_is_fused()


# --------------------------------------------------------------------------- problem


@dataclass
class Evaluation:
    """Model quantities for B parameter rows (world = the data's base frame)."""

    r: np.ndarray  # (B, m) whitened residuals
    n0: np.ndarray  # (B, 3) base force [N]
    m0: np.ndarray  # (B, 3) base moment [N m]
    s_closest: np.ndarray  # (B, Q) arc length of each interior point's closest model point [m]
    solution: object  # the reversed RodSolution
    R_T: np.ndarray  # (B, 3, 3) model -> world rotation
    t_T: np.ndarray  # (B, 3) model -> world translation


#: the rod's convergence policy (whitened residuals, chi^2 / 2 units): stop when a full
#: Gauss-Newton step would gain less than DECREMENT_TOL (every unknown within ~1e-3 of its
#: standard deviation of the minimum) ...
DECREMENT_TOL = 1e-6
#: ... or after two steps that each gain less than COST_ATOL: Delta chi^2 = 2e-4 moves every
#: unknown by ~0.014 of its standard deviation, statistically nothing
COST_ATOL = 1e-4


class RodShapeProblem(Problem):
    """Fit ``load`` (a :class:`LoadModel`) to centreline ``points`` of a cantilever.

    ``points`` (N, 3) [m] in the base frame, ordered base to tip, with arc
    lengths ``s`` (N,) [m] (the first at the base, the last at the tip).
    Unknowns (full vector): ``[gamma, p0 (3), alpha, beta]``; ``free`` marks
    those being estimated (planar data fixes the out-of-plane ones at zero).
    Residuals: interior points' offsets from the model curve, then the base
    and tip points' full offsets, all divided by ``sigma_ref`` [m].
    """

    def __init__(self, rod: Rod, load: LoadModel, points, s, *, planar=None, sigma_ref=2e-5, steps=DEFAULT_STEPS, tip_s=None):
        self.rod, self.model, self.load = rod, load, load.load
        self.rev = _Reversed(self.load, rod.L)
        q = np.asarray(points, dtype=float)
        self.q = q
        self.s_data = np.asarray(s, dtype=float)
        self.planar = bool(np.all(np.abs(q[:, 1]) <= 1e-9)) if planar is None else bool(planar)
        self.sigma_ref = float(sigma_ref)
        self.steps = int(steps)
        self.tip_s = float(min(self.s_data[-1], rod.L) if tip_s is None else tip_s)
        L = rod.L
        self.Fc = rod.EI / L**2
        ng = self.load.n_params
        self.n_gamma = ng
        self.n_full = ng + 5
        free = np.ones(self.n_full, bool)
        if self.planar:
            free[:ng] = ~load.y_mask()
            free[ng + 1] = False  # p0 y
            free[ng + 3] = False  # alpha (about x)
        self.free = free
        self.scale_full = np.concatenate([load.scales(self.Fc, L), [1e-4, 1e-4, 1e-4, 1e-3, 1e-3]])
        self.interior = q[1:-1]
        self.s_interior = self.s_data[1:-1]
        nq = len(self.interior)
        self.m = nq + 4 if self.planar else 3 * nq + 6
        self.m_eff = nq + 4 if self.planar else 2 * nq + 6  # independent residual components
        self._last_s = None
        self.prior_tau = None
        self.m_data = self.m

    @property
    def n(self) -> int:
        """Number of free unknowns."""
        return int(self.free.sum())

    @property
    def n_data(self) -> int:
        """Measurement rows (the regularization rows after them have known sigmas)."""
        return self.m_data

    def x_scale(self) -> np.ndarray:
        """``(n,)`` typical size of each free unknown."""
        return self.scale_full[self.free]

    def solver_options(self, solver: str) -> dict:
        """The rod's policy: statistical stopping tests; the EKF's damping ``Q = 1e-2 I``; LM leaves
        the covariance to :func:`crest.estimation._estimate._uncertainty` (physical coordinates).

        LM is crest's own (backend "crest"), not scipy's trust region (``backend="trf"``): through
        fit_rod on the Tables 3.2/3.3 bench trf saved 20-25 % CPU on point loads inside the rod
        but not on one at the tip, never met its ``ftol`` on Gaussian loads (the width creeps to
        its bound: 1/24 converged, 13x CPU) and moved Fourier peaks by up to 1.2 sigma (no
        decrement test for the L1 reweightings) -- benchmarks/README.md, "LM core"."""
        if solver == "ekf":
            return {"Q": 1e-2, "decrement_tol": DECREMENT_TOL, "cost_atol": COST_ATOL}
        return {"decrement_tol": DECREMENT_TOL, "cost_atol": COST_ATOL, "covariance": False}

    def set_prior(self, tau):
        """Gaussian prior ``gamma ~ N(0, tau^2)`` on the free load parameters (Tikhonov rows ``gamma / tau``)."""
        self.prior_rows = np.flatnonzero(self.free[: self.n_gamma])
        self.prior_tau = np.broadcast_to(np.asarray(tau, dtype=float), (len(self.prior_rows),)).copy()
        self.prior_matrix = None
        self.m = self.m_data + len(self.prior_rows)

    def set_prior_matrix(self, M):
        """Regularization rows ``M @ gamma_free`` (whitened units), e.g. a weighted norm of the distribution."""
        self.prior_rows = np.flatnonzero(self.free[: self.n_gamma])
        self.prior_matrix = np.asarray(M, dtype=float)
        self.prior_tau = np.ones(len(self.prior_rows))
        self.m = self.m_data + self.prior_matrix.shape[0]

    # -- parameter vectors --------------------------------------------------------------
    def full(self, X):
        X = np.atleast_2d(X)
        F = np.zeros((X.shape[0], self.n_full))
        F[:, self.free] = X
        return F

    def free_part(self, F):
        return np.atleast_2d(F)[:, self.free]

    # -- model -----------------------------------------------------------------------------
    def _integrate(self, gammas):
        B = gammas.shape[0]
        y0 = np.zeros((B, 18))
        y0[:, 3:12] = np.eye(3).ravel()
        return integrate(self.rod, y0, [(self.rev, gammas)], self.steps)

    def evaluate(self, X) -> Evaluation:
        """Residuals and model quantities for parameter rows ``X`` (B, n) (free unknowns)."""
        F = self.full(X)
        B = F.shape[0]
        ng = self.n_gamma
        gam = F[:, :ng]
        # rows differing only in registration share one integration
        uniq, inv = _unique_rows(gam)
        sol = self._integrate(uniq)
        L = self.rod.L
        U, N1 = sol.s.shape
        nq = self.interior.shape[0]
        s_f, p_f, dp_f, tip_m = np.empty((B, N1)), np.empty((B, N1, 3)), np.empty((B, N1, 3)), np.empty((U, 3))
        _curve_rows(float(L), sol.s, sol.y, inv, float(L - self.tip_s), self.rod._inverses()[0], s_f, p_f, dp_f, tip_m)
        reg = np.ascontiguousarray(F[:, ng:])
        R_T, t_T, n0, m0 = np.empty((B, 3, 3)), np.empty((B, 3)), np.empty((B, 3)), np.empty((B, 3))
        r = np.empty((B, self.m_data))
        _frame_rows(_FUSED[0], _FUSED[1], sol.y, inv, reg, tip_m, self.q[0], self.q[-1], self.planar, R_T, t_T, n0, m0, r)
        guess = np.broadcast_to(self.s_interior if self._last_s is None else self._last_s, (B, nq)).copy()  # writable: one compiled signature
        # interior points: model frame, closest points, offsets back in the world frame (compiled;
        # closest_points called from here keeps the passes' cold compile short)
        fused = _FUSED[0] and nq >= 2
        qm, d_out, t_out, s_out = np.empty((B, nq, 3)), np.empty((B, nq, 3)), np.empty((B, nq, 3)), np.empty((B, nq))
        _to_model(fused, self.interior, R_T, t_T, qm)
        closest_points(s_f, p_f, dp_f, qm, guess, s_out, d_out, t_out)
        _offset_rows(fused, R_T, d_out, t_out, self.planar, r)
        if self.prior_tau is not None:
            if getattr(self, "prior_matrix", None) is not None:
                pr = F[:, self.prior_rows] @ self.prior_matrix.T
            else:
                pr = F[:, self.prior_rows] / self.prior_tau
            r = np.concatenate([r, pr * self.sigma_ref], axis=1)
        return Evaluation(r=r / self.sigma_ref, n0=n0, m0=m0, s_closest=s_out, solution=(sol, inv), R_T=R_T, t_T=t_T)

    def residuals(self, X):
        """Batched whitened residuals ``(B, n) -> (B, m)`` for the generic solvers."""
        ev = self.evaluate(X)
        return ev.r

    def warm(self, X):
        """Start the next closest-point searches from the solution at ``X`` (one row)."""
        ev = self.evaluate(np.atleast_2d(X))
        self._last_s = ev.s_closest[0].copy()

    # -- physical coordinates ----------------------------------------------------------------
    def phys_full(self, F):
        F = np.atleast_2d(F).copy()
        F[:, : self.n_gamma] = self.model.to_phys(F[:, : self.n_gamma])
        return F

    def full_from_phys(self, P):
        P = np.atleast_2d(P).copy()
        P[:, : self.n_gamma] = self.model.from_phys(P[:, : self.n_gamma])
        return P

    def phys_steps(self, P):
        P = np.ravel(P)
        h = self.model.phys_steps(P[: self.n_gamma], self.rod.L, self.Fc)
        return np.concatenate([h, [1e-8, 1e-8, 1e-8, 1e-7, 1e-7]])

    def smooth_basis(self, n_modes, slope=0.0):
        """``(m_data, n_coords (n_modes + 1))`` whitened data rows of a smooth error along the rod.

        The error model of :func:`crest.estimation._covariance.smooth_noise_levels`: every measured
        coordinate (x, z planar; x, y, z in 3-D) off by ``sum_k c_k cos(pi k s / L)``,
        ``k = 0..n_modes``, a smooth function of the arc length ``s`` (a segmentation off by the same
        amount over many points).  Column ``(coordinate, k)`` is the change of the residuals per
        unit coefficient [m] (divided by ``sigma_ref``): an interior point's normal offset moves by
        the error's part normal to the curve (the tangent from the data's central differences),
        the base and tip anchors by the whole error (residuals are model minus data: minus signs).
        ``slope``: mode ``k`` scaled by ``(1 + k)^(-slope / 2)`` (its variance by ``(1 + k)^-slope``:
        a spectrum falling with the order, as a blur's).
        """
        s, L = self.s_data, self.rod.L
        k = np.arange(n_modes + 1)
        return self.error_rows(np.cos(np.pi * k[None, :] * s[:, None] / L) * (1.0 + k) ** (-0.5 * slope))

    def error_rows(self, phi):
        """``(m_data, n_coords nk)``: whitened data rows of the errors ``phi[:, k]`` (N, nk) [m] at the
        points, each in every measured coordinate (columns coordinate-major; see :meth:`smooth_basis`)."""
        q, s = self.q, self.s_data
        t = np.gradient(q, s, axis=0)
        t /= np.linalg.norm(t, axis=1, keepdims=True)
        coords = [0, 2] if self.planar else [0, 1, 2]
        nc, nk = len(coords), phi.shape[1]
        if self.planar:
            nu = np.stack([t[1:-1, 2], -t[1:-1, 0]], axis=1)  # (Q, 2) in-plane normal
            interior = -nu[:, :, None] * phi[1:-1, None, :]  # (Q, coords, k)
        else:
            Pn = np.eye(3)[None] - t[1:-1, :, None] * t[1:-1, None, :]  # (Q, 3 row comps, 3 coords)
            interior = -(Pn[:, :, :, None] * phi[1:-1, None, None, :]).reshape(-1, nc, nk)
        ends = [-np.eye(nc)[:, :, None] * phi[j][None, None, :] for j in (0, -1)]  # (nc rows, nc, k)
        rows = np.concatenate([interior] + ends, axis=0).reshape(-1, nc * nk)
        return rows / self.sigma_ref

    def model_curve(self, x, s):
        """Fitted centreline at arc lengths ``s`` (M,) [m], world frame, (M, 3)."""
        ev = self.evaluate(np.atleast_2d(x))
        sol, inv = ev.solution
        pm = sol.positions_at(self.rod.L - np.asarray(s, dtype=float)[None, :])[inv[0]]
        return pm @ ev.R_T[0].T + ev.t_T[0]

    def load_vectors(self, x):
        """Dirac/Gaussian: ``(K, 3)`` world force of each load from the local amplitudes [N]."""
        ev = self.evaluate(np.atleast_2d(x))
        sol, inv = ev.solution
        F = self.full(x)[0]
        P = self.phys_full(F)[0]
        K = self.model.K
        mu = P[2 * K : 3 * K]
        Fl = np.stack([P[:K], P[K : 2 * K], np.zeros(K)], axis=1)
        s_rev = sol.s[inv[0]]
        out = np.empty((K, 3))
        for k in range(K):
            j = int(np.argmin(np.abs(s_rev - (self.rod.L - mu[k]))))
            Rk = sol.R[inv[0], j] * _D[None, :]
            out[k] = ev.R_T[0] @ (Rk @ Fl[k])
        return out
