"""The independent reference generator of tests/_support/reference.py (issue 15) is right.

It must agree with the exact elastica (Bisshopp & Drucker) to integration accuracy, and with
crest's own solver only as a cross-check of two independent implementations.
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from _support.elastica import elastica_tip
from _support.reference import RefRod, issue_3d, measure, smooth_error, solve_reference


@pytest.mark.parametrize("alpha", [1.0, 10.0])
def test_fixed_direction_tip_load_matches_exact_elastica(alpha):
    rod = RefRod(L=0.2, inextensible=True)
    P = alpha * rod.EI / rod.L**2
    sh = solve_reference(rod, [(rod.L, [P, 0.0, 0.0], "world")])
    dv, dh = elastica_tip(alpha)
    assert sh.p[-1, 0] / rod.L == pytest.approx(dv, abs=1e-10)
    assert 1 - sh.p[-1, 2] / rod.L == pytest.approx(dh, abs=1e-10)
    assert sh.n0 == pytest.approx([P, 0.0, 0.0], abs=1e-9)  # a fixed-direction load: n0 = F


def test_follower_loads_in_3d_agree_with_crest_solver():
    from crest.mechanics import PointLoads, solve_cantilever

    rod = RefRod(L=0.2)
    loads = [(0.08, [2.0, 0.5, 0.0]), (0.17, [0.0, -0.7, 0.0])]
    sh = solve_reference(rod, loads)
    res = solve_cantilever(rod.crest(), [(PointLoads(s=np.array([a for a, _ in loads]), F=np.array([f for _, f in loads])), np.zeros(0))], steps=192)
    s = np.linspace(0, rod.L, 50)
    assert np.abs(res.solution.positions_at(s)[0] - sh.curve(s)).max() < 1e-9
    assert res.n0[0] == pytest.approx(sh.n0, abs=1e-8)
    assert np.ptp(sh.p[:, 1]) > 5e-3  # really out of plane


def test_measurement_errors():
    sh = solve_reference(RefRod(L=0.3), [(0.173, [1.0, 0.0, 0.0])])
    q0, s0 = measure(sh, 134)
    assert np.all(q0[:, 1] == 0) and s0[-1] == pytest.approx(0.3)
    # white + smooth error: the RMS asked for, y stays 0 (one camera)
    rms = []
    for seed in range(40):
        q, _ = measure(sh, 134, noise=0.1e-3, smooth=0.1e-3, seed=seed)
        assert np.all(q[:, 1] == 0)
        rms.append(np.sqrt(np.mean((q - q0)[:, [0, 2]] ** 2)))
    assert np.sqrt(np.mean(np.square(rms))) == pytest.approx(np.sqrt(2) * 0.1e-3, rel=0.15)
    # the smooth part is correlated along the rod: neighbours nearly equal
    e = smooth_error(s0, 0.3, 1e-4, np.random.default_rng(0), k_max=6)
    assert np.corrcoef(e[1:, 0], e[:-1, 0])[0, 1] > 0.95
    # registration: offset and rotation applied to the clean shape
    _, q, s, sh3 = issue_3d(noise=0.0)
    assert np.linalg.norm(q[0]) == pytest.approx(0.5e-3, rel=1e-9)
    qt = sh3.curve(s)
    rot, _ = Rotation.align_vectors(q - q[0], qt - qt[0])
    assert np.degrees(rot.magnitude()) == pytest.approx(1.0, abs=1e-9)
