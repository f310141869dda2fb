"""A third "robot" built from the estimation interface alone and fitted by the shared core (issue 16).

The toy: a horizontal cantilever carrying an unknown tip mass ``m`` [kg] under gravity,
observed as the deflections ``x(s_i)`` of a few centreline points with 0.05 mm noise.  Its
whole adapter is the class below (residuals, scales; the Jacobian, bounds, covariance and
both solvers come from the core).  The data are made by Euler-Bernoulli's closed form
``w(s) = m g s^2 (3 L - s) / (6 EI)`` -- not by crest's solver -- at a 2 mm tip deflection,
where the large-deflection model crest integrates differs from it by ~(w'/2)^2 ~ 3e-5
relative: far below the noise, so the fit must recover ``m`` within its sigma.
"""

import numpy as np
import pytest

from crest.estimation import Problem, solve
from crest.mechanics import PointLoads, Rod, solve_cantilever

G = 9.81


class TipMassRod(Problem):
    n, n_data = 1, None

    def __init__(self, rod, s, x_meas, sigma):
        self.rod, self.s, self.x_meas, self.sigma = rod, np.asarray(s), np.asarray(x_meas), sigma

    def x_scale(self):
        return np.array([1e-3])  # kg

    def residuals(self, X):
        out = []
        for (m,) in np.atleast_2d(X):
            tip = PointLoads(s=np.array([self.rod.L]), F=np.array([[m * G, 0.0, 0.0]]), frame="global")
            p = solve_cantilever(self.rod, [(tip, np.zeros(0))]).solution.positions_at(self.s)[0]
            out.append((p[:, 0] - self.x_meas) / self.sigma)
        return np.array(out)


@pytest.mark.parametrize("solver", ["lm", "ekf"])
def test_tip_mass_from_euler_bernoulli_data(solver):
    rod = Rod.circular(L=0.3, diameter=1.4e-3, E=207e9, G=79e9)
    m_true, sigma = 1e-3, 5e-5  # kg, m
    P = m_true * G
    s = np.linspace(0.03, 0.3, 10)
    w = P * s**2 * (3 * rod.L - s) / (6 * rod.EI)
    assert 1.5e-3 < w[-1] < 3e-3  # small deflection: Euler-Bernoulli is exact to ~3e-5 here
    x_meas = w + sigma * np.random.default_rng(0).standard_normal(s.size)
    fit = solve(TipMassRod(rod, s, x_meas, sigma), np.array([0.0]), solver)
    m_hat, m_std = fit.x[0], float(np.sqrt(fit.cov[0, 0]))
    assert fit.converged
    # the Cramer-Rao bound of this linear-in-m problem, sigma / |dw/dm| over the points
    crb = sigma / np.linalg.norm(w / m_true)
    # the core's sigma is that bound rescaled by the residuals' own level (chi^2 / dof); the
    # model's own Euler-Bernoulli mismatch (2e-3 sigma at the tip) and the FD Jacobian ~1e-6
    assert m_std == pytest.approx(fit.sigma * crb, rel=1e-3)
    assert abs(m_hat - m_true) < 3 * crb
