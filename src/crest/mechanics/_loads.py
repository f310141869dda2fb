"""Load parameterizations: small interchangeable objects mapping ``gamma`` to loads.

Every parameterization has

* ``n_params`` -- the length of its parameter vector ``gamma``;
* ``frame`` -- ``"local"`` (components in the body frame, eq. 3.7: normal to the
  rod when the z component is zero) or ``"global"`` (base frame);
* ``knots(gamma) -> (B, K)`` -- arc lengths [m] that must be integration-grid
  nodes (point-load locations; edges of narrow features);
* ``knot_forces(gamma) -> (B, K, 3)`` -- point forces [N] at those knots (zero
  where a knot only refines the grid);
* ``distributed(gamma, s) -> (B, M, 3)`` -- force per length [N/m] at the arc
  lengths ``s`` of shape ``(B, M)``.

``gamma`` is always batched, shape ``(B, n_params)``: row ``b`` is one
parameter set, so a finite-difference Jacobian is one call.

:class:`Dirac`, :class:`Gaussian`, :class:`PointLoads` and :class:`Gravity` (also
seen from the tip through :class:`Reversed`) are discretized by compiled code in
:func:`crest.mechanics._rod.discretize` without calling these methods; any other
object with them works through the general path.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

_EMPTY = np.empty((0,))


def _as_batch(gamma, n_params: int) -> np.ndarray:
    g = np.asarray(gamma, dtype=float)
    if g.ndim == 1:
        g = g[None, :]
    if g.shape[-1] != n_params:
        raise ValueError(f"expected {n_params} load parameters, got {g.shape[-1]}")
    return g


class _NoPointForces:
    """Mixin for purely distributed parameterizations."""

    def knots(self, gamma):
        g = _as_batch(gamma, self.n_params)
        return np.zeros((g.shape[0], 0))

    def knot_forces(self, gamma):
        g = _as_batch(gamma, self.n_params)
        return np.zeros((g.shape[0], 0, 3))


class _NoDistributed:
    """Mixin for purely point-force parameterizations."""

    def distributed(self, gamma, s):
        s = np.asarray(s, dtype=float)
        return np.zeros(s.shape + (3,))


@dataclass(frozen=True)
class Fourier(_NoPointForces):
    """Truncated Fourier series of eq. 3.8, normal to the rod (eq. 3.7).

    ``f^{x,l}(s) = a0^x + sum_k a_k^x sin(k pi s / L) + sum_k b_k^x cos(k pi s / L)``
    and likewise for ``y``.  ``gamma = [a^x (N+1), a^y (N+1), b^x (N), b^y (N)]``
    in N/m (``a^x`` includes ``a0^x``), so ``n_params = 2 (2N + 1)``.
    """

    L: float
    n_terms: int = 21
    frame: str = "local"

    @property
    def n_params(self) -> int:
        return 2 * (2 * self.n_terms + 1)

    def split(self, gamma):
        """``(a^x, a^y, b^x, b^y)`` with shapes ``(B, N+1), (B, N+1), (B, N), (B, N)``."""
        g = _as_batch(gamma, self.n_params)
        N = self.n_terms
        return g[:, : N + 1], g[:, N + 1 : 2 * N + 2], g[:, 2 * N + 2 : 3 * N + 2], g[:, 3 * N + 2 :]

    def basis(self, s):
        """``(..., 2N + 1)`` values of ``[1, sin(k pi s / L), cos(k pi s / L)]`` at ``s``."""
        s = np.asarray(s, dtype=float)
        phase = np.pi / self.L * s[..., None] * np.arange(1, self.n_terms + 1)
        return np.concatenate([np.ones(s.shape + (1,)), np.sin(phase), np.cos(phase)], axis=-1)

    def distributed(self, gamma, s):
        ax, ay, bx, by = self.split(gamma)
        s = np.asarray(s, dtype=float)
        cx = np.concatenate([ax, bx], axis=1)  # (B, 2N + 1), matching basis()
        cy = np.concatenate([ay, by], axis=1)
        if s.ndim == 2 and s.shape[0] > 1 and np.array_equal(s, np.broadcast_to(s[0], s.shape)):
            phi = self.basis(s[0])  # one grid for all rows (no knots): one basis
            fx, fy = cx @ phi.T, cy @ phi.T
        else:
            phi = self.basis(s)  # (B, M, 2N + 1)
            fx = np.einsum("bmk,bk->bm", phi, cx)
            fy = np.einsum("bmk,bk->bm", phi, cy)
        return np.stack([fx, fy, np.zeros_like(fx)], axis=-1)


def sine_bound(eta, L):
    """Eq. 3.11: ``mu = L/2 + L/2 sin(eta)`` maps any real ``eta`` into [0, L]."""
    return 0.5 * L * (1.0 + np.sin(eta))


def sine_bound_inverse(mu, L):
    """Inverse of :func:`sine_bound` on ``eta`` in [-pi/2, pi/2]."""
    return np.arcsin(np.clip(2.0 * np.asarray(mu) / L - 1.0, -1.0, 1.0))


def sigmoid_bound(eta, L, eps=1.0):
    """Eq. 4.4 scaled to the rod: ``mu = L/2 (1 + eta / sqrt(eps + eta^2))`` in (0, L)."""
    eta = np.asarray(eta, dtype=float)
    return 0.5 * L * (1.0 + eta / np.sqrt(eps + eta**2))


def sigmoid_bound_inverse(mu, L, eps=1.0):
    """Inverse of :func:`sigmoid_bound`."""
    x = np.clip(2.0 * np.asarray(mu, dtype=float) / L - 1.0, -1 + 1e-12, 1 - 1e-12)
    return x * np.sqrt(eps / (1.0 - x**2))


@dataclass(frozen=True)
class Dirac(_NoDistributed):
    """K sliding point loads (eqs. 3.9-3.11), normal to the rod.

    ``gamma = [a^x (K), a^y (K), eta (K)]``; ``a`` in N; the locations are
    ``mu_k = L/2 + L/2 sin(eta_k)`` (eq. 3.11), so they stay within [0, L].
    """

    L: float
    K: int = 1
    frame: str = "local"

    @property
    def n_params(self) -> int:
        return 3 * self.K

    def pack(self, ax, ay, mu):
        """Parameters from amplitudes [N] and locations [m] (each length K)."""
        return np.concatenate([np.ravel(ax), np.ravel(ay), sine_bound_inverse(np.ravel(mu), self.L)])

    def mu(self, gamma):
        g = _as_batch(gamma, self.n_params)
        return sine_bound(g[:, 2 * self.K :], self.L)

    def amplitudes(self, gamma):
        """``(B, K, 3)`` point forces in the local frame [N]."""
        g = _as_batch(gamma, self.n_params)
        K = self.K
        out = np.zeros((g.shape[0], K, 3))
        out[:, :, 0] = g[:, :K]
        out[:, :, 1] = g[:, K : 2 * K]
        return out

    def knots(self, gamma):
        return self.mu(gamma)

    def knot_forces(self, gamma):
        return self.amplitudes(gamma)


@dataclass(frozen=True)
class Gaussian:
    """K Gaussian loads (eqs. 4.3-4.5), normal to the rod, bounded centres and widths.

    ``f^{x,l}(s) = sum_k a_k^x exp(-sigma_k (s - mu_k)^2)`` with
    ``gamma = [a^x (K), a^y (K), eta (K), zeta (K)]``:

    * ``a`` in N/m;
    * centre ``mu_k = L/2 (1 + eta_k / sqrt(eps + eta_k^2))`` (eq. 4.4 scaled to [0, L]);
    * width (standard deviation) ``w_k = w_min + (w_max - w_min)(1 + tanh zeta_k)/2``
      [m], so ``sigma_k = 1 / (2 w_k^2)`` stays within bounds;
    * resultant ``|F_k| = sqrt(pi / sigma_k) |a_k|`` (eq. 4.5) for a load
      away from the ends.

    Knots at ``mu_k`` and ``mu_k +- 6 w_k`` (where the load has fallen to
    1.5e-8 of its peak) make the fixed-step grid resolve each peak however narrow.
    """

    L: float
    K: int = 1
    w_min: float = 1e-3
    w_max: float = 0.05
    eps: float = 1.0
    frame: str = "local"

    @property
    def n_params(self) -> int:
        return 4 * self.K

    def pack(self, ax, ay, mu, w):
        """Parameters from amplitudes [N/m], centres [m] and widths [m]."""
        w = np.clip(np.ravel(w), self.w_min * (1 + 1e-9), self.w_max * (1 - 1e-9))
        zeta = np.arctanh(2.0 * (w - self.w_min) / (self.w_max - self.w_min) - 1.0)
        return np.concatenate([np.ravel(ax), np.ravel(ay), sigmoid_bound_inverse(np.ravel(mu), self.L, self.eps), zeta])

    def mu(self, gamma):
        g = _as_batch(gamma, self.n_params)
        return sigmoid_bound(g[:, 2 * self.K : 3 * self.K], self.L, self.eps)

    def width(self, gamma):
        g = _as_batch(gamma, self.n_params)
        return self.w_min + (self.w_max - self.w_min) * 0.5 * (1.0 + np.tanh(g[:, 3 * self.K :]))

    def sigma(self, gamma):
        """Steepness ``sigma_k = 1/(2 w_k^2)`` [1/m^2] of eq. 4.3."""
        return 0.5 / self.width(gamma) ** 2

    def resultants(self, gamma):
        """``(B, K, 3)`` eq. 4.5 resultant of each Gaussian, local components [N]."""
        g = _as_batch(gamma, self.n_params)
        K = self.K
        scale = np.sqrt(np.pi / self.sigma(g))
        return np.stack([g[:, :K] * scale, g[:, K : 2 * K] * scale, np.zeros_like(scale)], axis=-1)

    def knots(self, gamma):
        mu, w = self.mu(gamma), self.width(gamma)
        return np.clip(np.concatenate([mu - 6 * w, mu, mu + 6 * w], axis=1), 0.0, self.L)

    def knot_forces(self, gamma):
        g = _as_batch(gamma, self.n_params)
        return np.zeros((g.shape[0], 3 * self.K, 3))

    def distributed(self, gamma, s):
        g = _as_batch(gamma, self.n_params)
        K = self.K
        mu, sig = self.mu(g), self.sigma(g)
        s = np.asarray(s, dtype=float)
        e = np.exp(-sig[:, None, :] * (s[..., None] - mu[:, None, :]) ** 2)  # (B, M, K)
        fx = np.einsum("bmk,bk->bm", e, g[:, :K])
        fy = np.einsum("bmk,bk->bm", e, g[:, K : 2 * K])
        return np.stack([fx, fy, np.zeros_like(fx)], axis=-1)


@dataclass(frozen=True)
class Gravity(_NoPointForces):
    """Uniform weight ``f_g = rho a_g`` (eq. 4.9) in the global frame; ``gamma = [rho]`` in kg/m."""

    a_g: tuple = (0.0, -9.81, 0.0)
    frame: str = "global"
    n_params: int = 1

    def distributed(self, gamma, s):
        g = _as_batch(gamma, 1)
        s = np.asarray(s, dtype=float)
        f = g[:, 0, None] * np.asarray(self.a_g, dtype=float)  # (B, 3)
        return np.broadcast_to(f[:, None, :], s.shape + (3,)).copy()


@dataclass(frozen=True)
class PointLoads(_NoDistributed):
    """Known point forces (no parameters): ``s`` (K,) [m], ``F`` (K, 3) [N] in ``frame``."""

    s: np.ndarray = field(default_factory=lambda: _EMPTY)
    F: np.ndarray = field(default_factory=lambda: np.empty((0, 3)))
    frame: str = "local"
    n_params: int = 0

    def knots(self, gamma):
        g = _as_batch(gamma, 0)
        return np.broadcast_to(np.asarray(self.s, dtype=float), (g.shape[0], len(self.s))).copy()

    def knot_forces(self, gamma):
        g = _as_batch(gamma, 0)
        F = np.asarray(self.F, dtype=float).reshape(-1, 3)
        return np.broadcast_to(F, (g.shape[0],) + F.shape).copy()


_D = np.array([1.0, -1.0, -1.0])  # diag of the frame flip between s and L - s


class Reversed:
    """A local-frame load parameterization seen from the tip: arc length ``L - s``, frame flipped by ``D = diag(1, -1, -1)``.

    Integrating the rod from the tip (the free-tip estimator) uses the loads this way.
    """

    def __init__(self, load, L):
        self.load, self.L = load, L
        self.frame = load.frame
        self.n_params = load.n_params

    def knots(self, gamma):
        return self.L - self.load.knots(gamma)

    def knot_forces(self, gamma):
        return self.load.knot_forces(gamma) * _D

    def distributed(self, gamma, s):
        return self.load.distributed(gamma, self.L - np.asarray(s)) * _D
