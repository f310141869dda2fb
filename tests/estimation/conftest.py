import numpy as np
import pytest

from crest.mechanics import PointLoads, Rod, solve_cantilever


def rod_of(L):
    return Rod.circular(L=L, diameter=1.4e-3, E=207e9, G=79e9)


def measured_shape(L, s_mm, F_N, n_points, sigma=2e-5, seed=0):
    """A centreline as crest simulate's true_shapes would give it, resampled and noised.

    Solved on the same fine grid as ``crest simulate`` (192 steps); i.i.d.
    Gaussian noise ``sigma`` [m] in the image plane (x, z); y stays 0 (planar).
    Returns ``(rod, q (N, 3) [m], s (N,) [m], |n0| [N])``.
    """
    rod = rod_of(L)
    s_l = np.asarray(s_mm, float) * 1e-3
    F = np.zeros((len(s_l), 3))
    F[:, 0] = F_N
    res = solve_cantilever(rod, [(PointLoads(s=s_l, F=F), np.zeros(0))], steps=192)
    assert res.converged[0]
    s = np.linspace(0.0, L, n_points)
    q = res.solution.positions_at(s)[0]
    q[:, 1] = 0.0
    rng = np.random.default_rng(seed)
    q[:, [0, 2]] += sigma * rng.standard_normal((n_points, 2))
    return rod, q, s, float(np.linalg.norm(res.n0[0]))


@pytest.fixture(scope="session")
def shape_factory():
    return measured_shape
