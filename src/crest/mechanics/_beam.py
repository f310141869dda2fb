"""Closed-form Euler-Bernoulli results of section 3.1 (linear theory), SI units."""

from __future__ import annotations

import numpy as np


def cantilever_point_load_deflection(F, mu, L, EI):
    """Eq. 3.5: tip deflection [m] of a cantilever under a point load F [N] at mu [m]."""
    return F * (3 * L * mu**2 - mu**3) / (6 * EI)


def point_load_sensitivities(F, mu, L, EI):
    """Eq. 3.6: ``(dF/d delta, dmu/d delta)`` of a tip-deflection measurement."""
    dF = 6 * EI / (3 * L * mu**2 - mu**3)
    dmu = EI / (F * (L * mu - 0.5 * mu**2))
    return dF, dmu


def sine_load_rms(A, omega, EI):
    """Eq. 3.4: RMS deflection [m] under ``f = A sin(omega s)`` [N/m].

    This is the particular solution ``A sin(omega s) / (EI omega^4)`` (exact for a
    simply supported beam with ``omega = k pi / L``), whose RMS is
    ``A / (sqrt(2) EI omega^4)``.
    """
    return A / (np.sqrt(2.0) * EI * omega**4)
