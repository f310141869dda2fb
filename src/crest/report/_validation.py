"""Known-solution checks of section 3.1 (Figs. 3.2, 3.3, 3.5, 3.6), computed with the Cosserat model.

Each function returns a tidy :class:`pandas.DataFrame` (SI units, column names say
the unit) that the report tabulates and plots beside the linear theory of
section 3.1 (:mod:`crest.mechanics._beam`).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.optimize import brentq

from ..mechanics import Dirac, Fourier, PointLoads, Rod, base_state, integrate, point_load_sensitivities, sine_load_rms, solve_cantilever

_NONE = np.zeros(0)


def unit_rod() -> Rod:
    """L = 1 m, EI = 1 N m^2 (the beam of Figs. 3.2, 3.5, 3.6), nearly inextensible and unshearable."""
    r = (4 / (np.pi * 1e10)) ** 0.25  # I = 1e-10 m^4 with E = 1e10 Pa
    return Rod.circular(L=1.0, diameter=2 * r, E=1e10, G=1e10 / 2.6)


def simply_supported_sine(rod: Rod, A: float, k: int, steps: int = 192, n_eval: int = 801):
    """Cosserat rod pinned at both ends under ``f = A sin(k pi s / L)`` [N/m] normal to it.

    Shooting on the base angle and base shear so that ``x(L) = 0`` and ``m(L) = 0``
    (``m(0) = 0`` by construction).  Returns ``(s, x)``: arc lengths (n_eval,) [m]
    and deflections (n_eval,) [m].
    """
    L = rod.L
    four = Fourier(L, n_terms=max(k, 1))
    g = np.zeros(four.n_params)
    g[k] = A  # a_k^x multiplies sin(k pi s / L)
    s = np.linspace(0.0, L, n_eval)

    def shoot(x):
        th, nx = x
        R0 = np.array([[np.cos(th), 0, np.sin(th)], [0, 1, 0], [-np.sin(th), 0, np.cos(th)]])
        sol = integrate(rod, base_state([nx, 0, 0], [0, 0, 0], R0=R0), [(four, g)], steps)
        return sol, np.array([sol.p[0, -1, 0], sol.m[0, -1, 1]])

    def res(x):
        return shoot(x)[1] * [1 / L, L / rod.EI]

    # the problem is nearly linear: a secant Jacobian at zero (steps sized by linear
    # theory: base slope ~ A/(EI w^3), shear ~ A/w) and chord iterations solve it
    om = k * np.pi / L
    h = np.array([A / (rod.EI * om**3), A / om])
    r0 = res([0.0, 0.0])
    J = np.stack([(res([h[0], 0.0]) - r0) / h[0], (res([0.0, h[1]]) - r0) / h[1]], axis=1)
    x = -np.linalg.solve(J, r0)
    for _ in range(3):  # chord iterations remove the (tiny) nonlinear remainder
        x = x - np.linalg.solve(J, res(x))
    sol, _ = shoot(x)
    return s, sol.positions_at(s)[0, :, 0]


def rms(s, d) -> float:
    """RMS of ``d`` over the rod, ``sqrt(1/L int d^2 ds)`` (trapezoid rule)."""
    return float(np.sqrt(np.trapezoid(d**2, s) / (s[-1] - s[0])))


def sine_rms_table(rod: Rod | None = None, harmonics=range(1, 9), A_published: float = 16 * np.pi**4, slope: float = 1e-4) -> pd.DataFrame:
    """Fig. 3.2: RMS deflection under ``A sin(N pi s / L)`` for N in ``harmonics``.

    eq. 3.4 is linear Euler-Bernoulli theory.  The model is solved at an amplitude that
    keeps the largest slope at ``slope`` rad (geometric nonlinearity ~ slope^2, 1e-8) and
    scaled linearly to ``A_published`` (the figure's ``16 pi^4`` N/m would bend a real rod
    far past the linear range).  What remains of the difference is the rod's shear
    compliance, ``timoshenko_shear = EI omega^2 / (G A)`` (Timoshenko beam, exact for
    pinned ends), which Euler-Bernoulli theory leaves out.
    """
    rod = rod or unit_rod()
    rows = []
    for k in harmonics:
        om = k * np.pi / rod.L
        A = slope * rod.EI * om**3  # delta_max = A / (EI om^4), slope_max = delta_max om
        s, d = simply_supported_sine(rod, A, k)
        model = rms(s, d) * A_published / A
        theory = float(sine_load_rms(A_published, om, rod.EI))
        rows.append({"N": k, "omega_rad_per_m": om, "eq_3_4_rms_m": theory, "model_rms_m": model, "rel_diff": model / theory - 1.0,
                     "timoshenko_shear": rod.EI * om**2 / (rod.G * rod.A)})
    return pd.DataFrame(rows)


def axial_ambiguity_table(rod: Rod, mu: float = 0.1, F_ref: float = 1.0, axial=(0.0, 0.1, 0.2, 0.35, 0.5), n_eval: int = 201):
    """Fig. 3.3: a normal load and loads with an axial part that bend the rod alike.

    For each axial component ``Fa`` [N] at ``mu`` [m], the normal component ``Fn`` is
    chosen so the tip deflection equals that of ``F_ref`` purely normal.  Returns
    ``(table, shapes)``: the table has ``Fa_N, Fn_N, magnitude_N, angle_deg,
    max_shape_diff_m`` and ``shapes`` maps ``Fa`` to the (n_eval, 3) centreline [m].
    """
    s = np.linspace(0.0, rod.L, n_eval)

    def shape(Fn, Fa):
        res = solve_cantilever(rod, [(PointLoads(s=np.array([mu]), F=np.array([[Fn, 0.0, Fa]])), _NONE)])
        if not res.converged[0]:
            raise RuntimeError(f"shooting did not converge for Fn={Fn}, Fa={Fa}")
        return res.solution.positions_at(s)[0]

    ref = shape(F_ref, 0.0)
    rows, shapes = [], {}
    for Fa in axial:
        Fn = F_ref if Fa == 0 else brentq(lambda f: shape(f, Fa)[-1, 0] - ref[-1, 0], 0.5 * F_ref, 2.0 * F_ref, xtol=1e-12)
        p = shape(Fn, Fa)
        shapes[Fa] = p
        rows.append({
            "Fa_N": Fa, "Fn_N": Fn, "magnitude_N": float(np.hypot(Fn, Fa)),
            "angle_deg": float(np.degrees(np.arctan2(Fa, Fn))),
            "max_shape_diff_m": float(np.linalg.norm(p - ref, axis=1).max()),
        })
    return pd.DataFrame(rows), s, shapes


def tip_sensitivities(rod: Rod, F, mu, hF: float = 1e-4, hmu: float = 1e-4):
    """``(dF/d delta, dmu/d delta)`` of the Cosserat rod's tip deflection (Figs. 3.5, 3.6).

    Central differences of the tip deflection ``delta`` (the tip's x) under one normal
    point load ``F`` [N] at ``mu`` [m]; ``F`` and ``mu`` broadcast; one batched shooting
    solve for all of them.  Returns two arrays in N/m and m/m.
    """
    F, mu = np.broadcast_arrays(np.asarray(F, float), np.asarray(mu, float))
    shp = F.shape
    F, mu = F.ravel(), mu.ravel()
    d = Dirac(rod.L, K=1)
    Fs = np.stack([F + hF, F - hF, F, F], axis=1).ravel()
    ms = np.stack([mu, mu, np.minimum(mu + hmu, rod.L), mu - hmu], axis=1).ravel()
    gam = np.stack([d.pack([f], [0.0], [m]) for f, m in zip(Fs, ms)])
    res = solve_cantilever(rod, [(d, gam)])
    if not res.converged.all():
        raise RuntimeError("shooting did not converge for some sensitivity case")
    tip = res.solution.p[:, -1, 0].reshape(-1, 4)
    ddF = (tip[:, 0] - tip[:, 1]) / (2 * hF)
    ddmu = (tip[:, 2] - tip[:, 3]) / (ms.reshape(-1, 4)[:, 2] - ms.reshape(-1, 4)[:, 3])
    return (1.0 / ddF).reshape(shp), (1.0 / ddmu).reshape(shp)


def sensitivity_table(rod: Rod | None = None, forces=(0.01, 0.5, 1.0, 2.0), mus=(0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.999)) -> pd.DataFrame:
    """Figs. 3.5/3.6: eq. 3.6 beside the Cosserat model over a grid of loads and locations."""
    rod = rod or unit_rod()
    Fg, Mg = np.meshgrid(np.asarray(forces, float), np.asarray(mus, float), indexing="ij")
    dF, dmu = tip_sensitivities(rod, Fg, Mg)
    lin_F, lin_mu = point_load_sensitivities(Fg, Mg, rod.L, rod.EI)
    return pd.DataFrame({
        "F_N": Fg.ravel(), "mu_m": Mg.ravel(),
        "eq_3_6_dF_ddelta_N_per_m": lin_F.ravel(), "model_dF_ddelta_N_per_m": dF.ravel(),
        "eq_3_6_dmu_ddelta": lin_mu.ravel(), "model_dmu_ddelta": dmu.ravel(),
        "ratio_dF": (dF / lin_F).ravel(), "ratio_dmu": (dmu / lin_mu).ravel(),
    })
