"""The compiled load discretization (issue 17, item 2) against the loads' own methods, bitwise.

``discretize`` and ``integrate`` build Dirac and Gaussian loads (also seen from the tip,
:class:`crest.mechanics._loads.Reversed`) from their parameters in compiled code; the
reference is the same load behind a plain wrapper, which takes the general path (the
parameterization's ``knots`` / ``knot_forces`` / ``distributed``).
"""

import numpy as np
import pytest

from crest.mechanics import Dirac, Gaussian, Gravity, PointLoads, Rod, base_state, integrate
from crest.mechanics._loads import Reversed
from crest.mechanics._rod import discretize

ROD = Rod.circular(L=0.3, diameter=1.4e-3, E=207e9, G=79e9)
L = ROD.L


class _Plain:
    """``load`` with the same methods but not its type: discretized by the general path."""

    def __init__(self, load):
        self.load, self.frame, self.n_params = load, load.frame, load.n_params

    def knots(self, g):
        return self.load.knots(g)

    def knot_forces(self, g):
        return self.load.knot_forces(g)

    def distributed(self, g, s):
        return self.load.distributed(g, s)


def _plain(ld):
    return Reversed(_Plain(ld.load), ld.L) if isinstance(ld, Reversed) else _Plain(ld)


def _cases():
    rng = np.random.default_rng(3)
    d1, d2 = Dirac(L, K=1), Dirac(L, K=2)
    g1, g2 = Gaussian(L, K=1), Gaussian(L, K=2)
    dirac1 = np.stack([d1.pack([a], [b], [m]) for a, b, m in zip(rng.normal(0, 2, 4), rng.normal(0, 1, 4), rng.uniform(0, L, 4))])
    dirac2 = d2.pack([1.5, -0.7], [0.3, 0.0], [0.08, 0.3])  # one at the tip
    gauss1 = np.stack([g1.pack([a], [b], [m], [w]) for a, b, m, w in zip(rng.normal(0, 300, 4), rng.normal(0, 100, 4), rng.uniform(0, L, 4), rng.uniform(2e-3, 4e-2, 4))])
    gauss2 = g2.pack([200.0, -90.0], [10.0, 0.0], [0.002, 0.2], [0.01, 0.004])  # one clipped at the base
    yield [(d1, dirac1)]
    yield [(d2, dirac2)]
    yield [(g1, gauss1)]
    yield [(g2, gauss2)]
    yield [(Reversed(d1, L), dirac1)]
    yield [(Reversed(g2, L), gauss2)]
    yield [(d2, dirac2), (g1, gauss1), (Dirac(L, K=1, frame="global"), dirac1)]
    yield [(Reversed(d1, L), dirac1), (Reversed(g1, L), gauss1)]


@pytest.mark.parametrize("loads", list(_cases()))
def test_discretize_compiled_equals_methods(loads):
    B = 4
    a = discretize(ROD, loads, B, 12)
    b = discretize(ROD, [(_plain(ld), g) for ld, g in loads], B, 12)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert np.any(a.F_nodes) or np.any(a.f_nodes)


@pytest.mark.parametrize("loads", list(_cases()))
def test_integrate_fast_paths_equal_run(loads):
    B = 4
    y0 = base_state(np.tile([0.3, -0.1, 0.0], (B, 1)), np.tile([0.0, 0.05, 0.01], (B, 1)))
    fast = integrate(ROD, y0, loads, 12)
    ref = discretize(ROD, [(_plain(ld), g) for ld, g in loads], B, 12).run(ROD, y0)
    np.testing.assert_array_equal(fast.s, ref.s)
    np.testing.assert_array_equal(fast.y, ref.y)
    # a single row broadcast against B base states, and one row alone, are the same arithmetic
    one = integrate(ROD, y0[:1], [(ld, np.atleast_2d(g)[:1]) for ld, g in loads], 12)
    np.testing.assert_array_equal(one.y[0], fast.y[0])


def test_point_loads_and_mixtures_take_the_general_path_unchanged():
    pl = PointLoads(s=np.array([0.1, 0.3]), F=np.array([[1.0, 0, 0], [0, -0.5, 0]]))
    loads = [(pl, np.zeros(0)), (Dirac(L, 1), Dirac(L, 1).pack([0.5], [0.0], [0.2])), (Gravity(), np.array([0.01]))]
    y0 = base_state([0.5, 0, 0], [0, 0.1, 0])
    a = integrate(ROD, y0, loads, 8)
    b = discretize(ROD, [(_plain(ld), g) for ld, g in loads], 1, 8).run(ROD, y0)
    np.testing.assert_array_equal(a.y, b.y)
    c = integrate(ROD, y0, loads[:2], 8)  # point forces only: one compiled call
    d = discretize(ROD, [(_plain(ld), g) for ld, g in loads[:2]], 1, 8).run(ROD, y0)
    np.testing.assert_array_equal(c.y, d.y)


def test_bad_parameters_raise():
    d1 = Dirac(L, 1)
    y0 = base_state([0, 0, 0], [0, 0, 0])
    with pytest.raises(ValueError, match="expected 3 load parameters"):
        integrate(ROD, y0, [(d1, np.zeros(4))])
    with pytest.raises(ValueError, match="for 3 rods"):
        integrate(ROD, np.repeat(y0, 3, axis=0), [(d1, np.zeros((2, 3)))])
    with pytest.raises(ValueError, match="within"):
        integrate(ROD, y0, [(d1, np.array([1.0, 0.0, np.nan]))])
    with pytest.raises(ValueError, match="non-finite"):
        integrate(ROD, y0, [(Reversed(d1, L), np.array([np.inf, 0.0, 0.1]))])
    with pytest.raises(ValueError, match="within"):
        discretize(ROD, [(Gaussian(L, 1), np.array([1.0, 0.0, np.nan, 0.0]))], 1)
    with pytest.raises(ValueError, match="non-finite"):
        discretize(ROD, [(Gaussian(L, 1), np.array([np.inf, 0.0, 0.0, 0.0]))], 1)
