"""Independent reference shapes for the estimator's accuracy and coverage tests (issue 15).

Nothing here uses ``crest``'s solver: the static Cosserat rod (extensible and shearable, as
``crest.mechanics``: ``p' = R v``, ``R' = R [u]x``, ``n' = -f``, ``m' = -p' x n`` with
``v = Kse^-1 R^T n + e3``, ``u = Kbt^-1 R^T m``, world-frame ``n, m``) is integrated by
``scipy.integrate.solve_ivp`` (DOP853, ``rtol`` 1e-10, ``atol`` 1e-13 of the rod's scale), from
the free tip (``n = m = 0``) to the clamp, one piece between point loads, the force added at
each load (follower loads: a load is given in the rod's local frame where it acts, the load
model of eq. 3.7 that crest estimates; ``frame="world"`` instead takes it in the base frame,
fixed in direction, which needs one shooting loop on the tip orientation).  The curve is then
placed in the clamp's frame (base at the origin, tangent ``+z``).

Measurement errors (:func:`measure`): the *registration* of the base (offset and rotation of
the frame the points are expressed in), white noise, and a smooth error along the rod -- a
random low-order Fourier series in ``s`` (a segmentation that is off by the same amount over
many points, e.g. a blurred edge or a lens residual), neither of which the estimator's noise
model assumes.  Output as ``crest.estimation.fit_rod`` takes it: ``points`` (N, 3) [m], base
frame, base to tip, and their arc lengths ``s`` (N,) [m].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq
from scipy.spatial.transform import Rotation

SPRING_STEEL = dict(diameter=1.4e-3, E=207e9, G=79e9)


@dataclass(frozen=True)
class RefRod:
    """Material of a circular rod (SI), independent of ``crest.mechanics.Rod``."""

    L: float
    diameter: float = 1.4e-3
    E: float = 207e9
    G: float = 79e9
    #: Kirchhoff (no shear, no extension): the elastica's assumptions, for the exact comparison
    inextensible: bool = False

    @property
    def A(self):
        return np.pi * self.diameter**2 / 4

    @property
    def I(self):  # noqa: E743
        return np.pi * self.diameter**4 / 64

    @property
    def EI(self):
        return self.E * self.I

    def crest(self):
        """The same rod as ``crest.mechanics.Rod`` (for the estimator's input only)."""
        from crest.mechanics import Rod

        return Rod.circular(L=self.L, diameter=self.diameter, E=self.E, G=self.G)


def _hat(u):
    return np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])


def _rhs(rod: RefRod):
    GA, EA = rod.G * rod.A, rod.E * rod.A
    EI, GJ = rod.EI, rod.G * 2 * rod.I
    kse = np.zeros(3) if rod.inextensible else np.array([1 / GA, 1 / GA, 1 / EA])
    kbt = np.array([1 / EI, 1 / EI, 1 / GJ])

    def f(_s, y):
        R = y[3:12].reshape(3, 3)
        n, m = y[12:15], y[15:18]
        v = kse * (R.T @ n)
        v[2] += 1.0
        u = kbt * (R.T @ m)
        dp = R @ v
        dR = R @ _hat(u)
        return np.concatenate([dp, dR.ravel(), np.zeros(3), -np.cross(dp, n)])

    return f


def _integrate_from_tip(rod: RefRod, loads, R_tip=np.eye(3), rtol=1e-10, dense_s=None):
    """Tip-to-base solve; ``loads`` ``[(s, F (3,), frame)]``.  Returns ``(s_nodes, Y)`` dense on ``dense_s``."""
    L = rod.L
    f = _rhs(rod)
    y = np.zeros(18)
    y[3:12] = np.asarray(R_tip, float).ravel()
    knots = sorted({float(a) for a, _, _ in loads if 0 < a <= L} | {0.0, L}, reverse=True)
    dense_s = np.linspace(0, L, 3001) if dense_s is None else np.asarray(dense_s, float)
    Y = np.full((dense_s.size, 18), np.nan)
    for hi, lo in zip(knots[:-1], knots[1:]):
        # point forces at hi: n(hi-) = n(hi+) + F  (n' = -f)
        R = y[3:12].reshape(3, 3)
        for a, F, frame in loads:
            if abs(a - hi) < 1e-15:
                y[12:15] += (R @ np.asarray(F, float)) if frame == "local" else np.asarray(F, float)
        sel = (dense_s <= hi) & (dense_s >= lo)
        t_eval = dense_s[sel][::-1]
        sol = solve_ivp(f, (hi, lo), y, method="DOP853", rtol=rtol, atol=1e-13, t_eval=t_eval if t_eval.size else None)
        if not sol.success:
            raise RuntimeError(sol.message)
        if t_eval.size:
            Y[np.flatnonzero(sel)[::-1]] = sol.y.T
        y = sol.y[:, -1].copy()
    return y, Y


@dataclass
class RefShape:
    """A reference solution in the clamp frame: ``curve(s)`` (M, 3) [m], base wrench [N, N m]."""

    rod: RefRod
    s: np.ndarray
    p: np.ndarray  # (M, 3) on a fine grid
    R: np.ndarray  # (M, 3, 3)
    n0: np.ndarray
    m0: np.ndarray
    loads: list

    def curve(self, s):
        s = np.asarray(s, float)
        return np.stack([np.interp(s, self.s, self.p[:, i]) for i in range(3)], axis=1) if s.size else np.zeros((0, 3))


def solve_reference(rod: RefRod, loads, *, rtol=1e-10, n_grid=30001) -> RefShape:
    """Shape of a cantilever under point ``loads`` ``[(s [m], F (3,) [N]), ...]`` or ``(s, F, frame)``.

    ``frame`` ``"local"`` (default, follower: the force in the rod's frame where it acts) or
    ``"world"`` (fixed direction in the clamp's frame; solved by shooting on the tip rotation,
    planar x-z loads only).  The result is expressed in the clamp frame; its fine grid
    (``n_grid`` nodes, linear interpolation error ~ (L/n)^2 kappa / 8 < 1e-9 m) serves
    :meth:`RefShape.curve`.
    """
    L = rod.L
    loads = [(float(ld[0]), np.asarray(ld[1], float), ld[2] if len(ld) > 2 else "local") for ld in loads]
    grid = np.linspace(0, L, n_grid)
    world = [ld for ld in loads if ld[2] == "world"]
    if world:
        if any(abs(ld[1][1]) > 0 for ld in world) or any(ld[2] == "local" for ld in loads):
            raise NotImplementedError("fixed-direction loads: planar x-z, and no follower loads with them")

        # the integration frame is the clamp frame when the base comes out unrotated: start the
        # tip at a rotation phi about y and adjust phi until R(0) = I (the world forces are then
        # in the right frame)
        def base_angle(phi):
            Rt = Rotation.from_rotvec([0, phi, 0]).as_matrix()
            y0, _ = _integrate_from_tip(rod, world, R_tip=Rt, rtol=rtol, dense_s=np.array([0.0]))
            R0 = y0[3:12].reshape(3, 3)
            return np.arctan2(R0[0, 2], R0[2, 2])

        phi = brentq(base_angle, -np.pi / 2 + 1e-9, np.pi / 2 - 1e-9, xtol=1e-15, rtol=1e-15)
        Rt = Rotation.from_rotvec([0, phi, 0]).as_matrix()
        y0, Y = _integrate_from_tip(rod, world, R_tip=Rt, rtol=rtol, dense_s=grid)
    else:
        y0, Y = _integrate_from_tip(rod, loads, rtol=rtol, dense_s=grid)
    p0, R0 = y0[:3], y0[3:12].reshape(3, 3)
    p = (Y[:, :3] - p0) @ R0  # R0^T (p - p0)
    R = np.einsum("ji,mjk->mik", R0, Y[:, 3:12].reshape(-1, 3, 3))
    n0 = R0.T @ y0[12:15]
    m0 = R0.T @ y0[15:18]
    return RefShape(rod=rod, s=grid, p=p, R=R, n0=n0, m0=m0, loads=loads)


# --------------------------------------------------------------------------- measurement errors


def smooth_error(s, L, rms, rng, k_max=6, dims=2):
    """A random Fourier series in ``s`` with modes ``1..k_max`` (sin and cos, equal variance), RMS ``rms`` per coordinate.

    ``(N, dims)``.  Scaled so its *expected* mean square over the rod is ``rms^2``.
    """
    s = np.asarray(s, float)
    k = np.arange(1, k_max + 1)
    a = rng.standard_normal((2, k_max, dims)) * rms / np.sqrt(k_max)
    ph = np.pi * k[:, None] * s[None, :] / L
    return np.einsum("km,kd->md", np.sin(ph), a[0]) + np.einsum("km,kd->md", np.cos(ph), a[1])


def measure(shape: RefShape, n_points, *, noise=0.0, smooth=0.0, k_max=6, seed=0, planar=None, offset=(0.0, 0.0, 0.0), rot_deg=(0.0, 0.0, 0.0), s_from_points=False):
    """Points as crest's estimator takes them: ``(points (N, 3) [m], s (N,) [m])``.

    Points at ``n_points`` equally spaced material arc lengths over the rod, expressed in a
    frame registered with an error: ``q = Rerr q_true + offset`` (``rot_deg`` an x-y-z rotation
    vector in degrees, ``offset`` [m]).  Then white noise ``noise`` [m] RMS per coordinate and a
    smooth error ``smooth`` [m] RMS per coordinate (:func:`smooth_error`, modes up to ``k_max``).
    ``planar`` (default: the shape has ``y = 0`` and no out-of-plane error is asked) keeps
    ``y = 0`` and errs in x and z only -- one camera's view.  ``s_from_points``: the arc lengths
    as a segmentation gives them (cumulative chord length of the noisy points, scaled to ``L``
    when the tip is seen) instead of the material ones.
    """
    rng = np.random.default_rng(seed)
    L = shape.rod.L
    s = np.linspace(0.0, L, n_points)
    q = shape.curve(s)
    Rerr = Rotation.from_rotvec(np.deg2rad(rot_deg)).as_matrix()
    q = q @ Rerr.T + np.asarray(offset, float)
    if planar is None:
        planar = bool(np.all(np.abs(q[:, 1]) < 1e-12))
    cols = [0, 2] if planar else [0, 1, 2]
    if noise:
        q[:, cols] += noise * rng.standard_normal((n_points, len(cols)))
    if smooth:
        q[:, cols] += smooth_error(s, L, smooth, rng, k_max=k_max, dims=len(cols))
    if planar:
        q[:, 1] = 0.0
    if s_from_points:
        c = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(q, axis=0), axis=1))])
        s = c * (L / c[-1])
    return q, s


def truth(shape: RefShape):
    """``[(s [m], |F| [N]), ...]`` of the reference's loads, base to tip, and ``|n0|`` [N]."""
    lds = sorted((a, float(np.linalg.norm(F))) for a, F, _ in shape.loads)
    return lds, float(np.linalg.norm(shape.n0))


#: the issue's acceptance case: 300 mm spring-steel rod, 1 N at 173 mm, 134 points
ISSUE_ROD = RefRod(L=0.3)


def issue_planar(noise, seed, *, smooth=0.0, n_points=134, F=1.0, a=0.173):
    """The planar acceptance case of issue 15 with ``noise`` [m] white (and ``smooth``) error."""
    sh = _cached(("planar", F, a))
    q, s = measure(sh, n_points, noise=noise, smooth=smooth, seed=seed)
    return ISSUE_ROD.crest(), q, s, sh


def issue_3d(seed=0, noise=0.05e-3, n_points=134):
    """The 3-D registered case of issue 15: 1.0 N at 173 mm (local direction 30 deg out of the
    x-z plane), registration off by 0.5 mm and 1 deg, ``noise`` [m] per coordinate."""
    sh = _cached(("3d", 1.0, 0.173))
    q, s = measure(sh, n_points, noise=noise, seed=seed, planar=False, offset=(0.5e-3 / np.sqrt(2), 0.5e-3 / np.sqrt(2), 0.0), rot_deg=(1.0 / np.sqrt(2), 1.0 / np.sqrt(2), 0.0))
    return ISSUE_ROD.crest(), q, s, sh


_CACHE: dict = {}


def _cached(key):
    if key not in _CACHE:
        kind, F, a = key
        d = np.array([1.0, 0.0, 0.0]) if kind == "planar" else np.array([np.cos(np.pi / 6), np.sin(np.pi / 6), 0.0])
        _CACHE[key] = solve_reference(ISSUE_ROD, [(a, F * d)])
    return _CACHE[key]
