"""The tendon estimator's LM reaches the minimum when a load centre sits on the tip bound.

Table 4.3, row 6 of the 1-DoF bench robot: 1.52 N at 25 cm and 0.72 N at the tip (40 cm),
out of plane, 0.2 mm marker and 0.05 N tension noise (noise seed 0) -- the case of
``benchmarks/bench_lm_core.py --problems tendon2`` (case 5, seed 0).  The second centre is
held on its bound while the coupled Gauss-Newton step points outward; clipping that step
made it one the local model does not predict, LM's damping grew ~1e6-fold on the rejected
steps and the stall test ("cost flat") stopped 0.19 (chi^2 / 2) above the minimum.  The
core now fixes such an unknown on the bound and re-solves the others
(``crest.estimation._solvers._bounded_step``).
"""

import numpy as np
import pytest
from scipy.optimize import least_squares

from crest.benches.tendon import TABLE_4_3, config_text, tension_1dof
from crest.estimation._tendon import GAIN_TOL, TendonProblem, estimate_case
from crest.mechanics import PointLoads, solve_tendon
from crest.schemas import parse_config
from crest.schemas._config import tomllib  # tomli on Python 3.10


def _tip_case(row=5, seed=0, sigma=0.2e-3, sigma_tau=0.05):
    cfg = parse_config(tomllib.loads(config_text("1dof")))
    robot, rho = cfg.robot.robot(), cfg.robot.linear_density
    stroke, loads, plane = TABLE_4_3[row]
    assert plane == "out" and max(c for _, c in loads) * 1e-2 == pytest.approx(robot.L)  # a load on the tip
    tau = tension_1dof(stroke)
    F = [[0.0, (1.0 if k == 0 else -1.0) * mag, 0.0] for k, (mag, _) in enumerate(loads)]
    bvp = solve_tendon(robot, [tau], rho, [(PointLoads(s=[c * 1e-2 for _, c in loads], F=F, frame="local"), np.zeros(0))])
    assert bvp.converged[0]
    rng = np.random.default_rng(seed)
    m = bvp.solution.disk_positions()[0]
    m = m + sigma * rng.standard_normal(m.shape)
    tau_m = tau + sigma_tau * rng.standard_normal()
    return TendonProblem(robot, [tau_m], rho, m, n_loads=2, sigma=sigma, sigma_tau=sigma_tau)


def _cost(pb, x):
    return 0.5 * float(np.sum(pb.residuals(np.asarray(x)[None])[0] ** 2))


def _polished(pb, x):
    """An independent polish to the minimum: scipy's trf (bounds [0, L] on the centres) from ``x``."""
    K, L = pb.n_loads, pb.robot.L
    lb, ub = np.full(pb.n, -np.inf), np.full(pb.n, np.inf)
    lb[2 * K : 3 * K], ub[2 * K : 3 * K] = 0.0, L
    res = least_squares(
        lambda v: pb.residuals(v[None])[0], np.clip(x, lb, ub), jac=lambda v: pb.linearize(v)[1],
        bounds=(lb, ub), method="trf", x_scale=pb.x_scale(), ftol=1e-12, xtol=1e-12, gtol=1e-12, max_nfev=100,
    )
    return min(_cost(pb, res.x), _cost(pb, x))


def test_lm_reaches_the_minimum_with_a_load_on_the_tip():
    pb = _tip_case()
    est = estimate_case(pb, solver="lm")
    c = _cost(pb, est.x)
    # before the fix: "cost flat (< 0.01 over 5 steps)" after 40 iterations, 0.19 above the
    # minimum; now the Gauss-Newton decrement test after 28
    assert est.iterations <= 35
    assert est.s[1] == pytest.approx(pb.robot.L, abs=1e-9)  # the tip load held on its bound
    assert c - _polished(pb, est.x) < GAIN_TOL
