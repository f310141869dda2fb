"""Exact large-deflection elastica of a cantilever with a fixed-direction tip load.

Bisshopp, K. E. & Drucker, D. C. (1945), "Large deflection of cantilever beams",
Quarterly of Applied Mathematics 3(3), 272-275.  With alpha = P L^2 / EI and
tip slope theta0, p = sqrt((1 + sin theta0) / 2), sin(phi1) = 1 / (p sqrt 2):

    sqrt(alpha) = K(p) - F(p, phi1)
    delta_v / L = 1 - (2 / sqrt(alpha)) (E(p) - E(p, phi1))   (deflection along the load)
    delta_h / L = 1 - sqrt(2 sin(theta0) / alpha)              (shortening along the rod)
"""

import numpy as np
from scipy.optimize import brentq
from scipy.special import ellipe, ellipeinc, ellipk, ellipkinc

# The paper's table (5 digits), as quoted by the foundation issue.
BISSHOPP_DRUCKER = {1.0: (0.30172, 0.05643), 2.0: (0.49346, 0.16064), 5.0: (0.71379, 0.38763), 10.0: (0.81061, 0.55500)}


def elastica_tip(alpha: float):
    """(delta_v / L, delta_h / L) to ~1e-14."""

    def parts(th0):
        p = np.sqrt((1 + np.sin(th0)) / 2)
        m = p * p
        phi1 = np.arcsin(1 / (p * np.sqrt(2)))
        return m, phi1

    def eq(th0):
        m, phi1 = parts(th0)
        return ellipk(m) - ellipkinc(phi1, m) - np.sqrt(alpha)

    th0 = brentq(eq, 1e-12, np.pi / 2 - 1e-12, xtol=1e-15, rtol=1e-15)
    m, phi1 = parts(th0)
    dv = 1 - 2 / np.sqrt(alpha) * (ellipe(m) - ellipeinc(phi1, m))
    dh = 1 - np.sqrt(2 * np.sin(th0) / alpha)
    return dv, dh
