"""Start search and bounded centres of the tendon estimator (crest.estimation._tendon).

Noise-free markers of the 1-DoF bench robot (40 cm, tendon at 7 mm, 16 N) under one point
load: the estimator's Gaussian (width prior 5 mm) against a point load is the only model
mismatch, so the answers must be close to exact.
"""

from crest.schemas._config import tomllib  # tomli on Python 3.10

import numpy as np
import pytest

from crest.estimation._tendon import TendonProblem, estimate_case, grid_starts
from crest.mechanics import PointLoads, solve_tendon
from crest.benches.tendon import config_text
from crest.schemas import parse_config


def _problem(s, F, tau=16.0):
    cfg = parse_config(tomllib.loads(config_text("1dof")))
    robot, rho = cfg.robot.robot(), cfg.robot.linear_density
    bvp = solve_tendon(robot, [tau], rho, [(PointLoads(s=[s], F=[F], frame="local"), np.zeros(0))])
    assert bvp.converged[0]
    return TendonProblem(robot, [tau], rho, bvp.solution.disk_positions()[0], n_loads=1)


@pytest.mark.parametrize("s", [0.1, 0.25, 0.33])
def test_grid_start_lands_near_the_load(s):
    # the batched grid fit puts the best start within one grid cell (L/8 = 5 cm) of the load
    pb = _problem(s, [-2.0, 0.0, 0.0])
    starts = grid_starts(pb)
    mu0 = starts[0][1][2]
    assert abs(mu0 - s) < 0.05


def test_load_on_the_tip_converges_on_the_bound():
    # a load at s = L: the centre is held on its bound (with eta of eq. 4.4 it sat at
    # eta = inf and the solvers crept towards it); 0.8 N out of plane
    pb = _problem(0.4, [0.0, 0.8, 0.0])
    est = estimate_case(pb)
    assert est.converged and est.iterations <= 30
    assert est.s[0] == pytest.approx(0.4, abs=1e-9)  # on the bound exactly
    # magnitude: a 5 mm Gaussian truncated at the tip against a point load at the tip
    assert est.magnitude[0] == pytest.approx(0.8, rel=0.02)
    # noise-free data: what is left is the model mismatch -- a Gaussian held near its 5 mm
    # width prior, truncated at the tip, against a point load (measured 0.038 mm): a
    # quarter of the bench's 0.2 mm tracker noise at most
    assert est.rms < 0.05e-3


def test_two_loads_that_nearly_cancel():
    # double-in-02 of Table 4.3 without noise: 5.0 N at 30 cm and 2.9 N at 20 cm pushing
    # opposite ways (on the noisy bench the former fixed-spot multistart ended at 10.1 / 8.0 N)
    cfg = parse_config(tomllib.loads(config_text("1dof")))
    robot, rho = cfg.robot.robot(), cfg.robot.linear_density
    bvp = solve_tendon(robot, [16.0], rho, [(PointLoads(s=[0.2, 0.3], F=[[2.9, 0, 0], [-5.0, 0, 0]], frame="local"), np.zeros(0))])
    pb = TendonProblem(robot, [16.0], rho, bvp.solution.disk_positions()[0], n_loads=2)
    est = estimate_case(pb)
    o = np.argsort(est.s)
    assert est.s[o] == pytest.approx([0.2, 0.3], abs=3e-3)
    assert est.magnitude[o] == pytest.approx([2.9, 5.0], rel=0.03)


def test_the_number_of_loads_is_chosen_from_the_data():
    # issue 16: K selection is the shared core's (select_by_bic, as for rods): two loads of
    # Table 4.3 with 0.2 mm tracker noise -> K = 2; a third load is not determined (inf)
    from crest.estimation import fit_tendon_auto

    cfg = parse_config(tomllib.loads(config_text("1dof")))
    robot, rho = cfg.robot.robot(), cfg.robot.linear_density
    bvp = solve_tendon(robot, [16.0], rho, [(PointLoads(s=[0.2, 0.3], F=[[2.9, 0, 0], [-5.0, 0, 0]], frame="local"), np.zeros(0))])
    mk = bvp.solution.disk_positions()[0] + 2e-4 * np.random.default_rng(5).standard_normal((9, 3))
    est, K, scores = fit_tendon_auto(lambda k: TendonProblem(robot, [16.0], rho, mk, n_loads=k))
    assert K == 2 and est.converged
    assert scores[2] < scores[1] and scores[3] == np.inf
    assert est.s[np.argsort(est.s)] == pytest.approx([0.2, 0.3], abs=0.015)


def test_a_load_the_markers_cannot_see_is_flagged_not_reported():
    # "converged" means determined (issue 15): 0.02 N at 10 cm moves the markers by less than
    # their 0.2 mm noise; the fit says so instead of returning a confident number
    pb = _problem(0.1, [-0.02, 0.0, 0.0])
    pb.markers = pb.markers + 2e-4 * np.random.default_rng(0).standard_normal(pb.markers.shape)
    pb.__post_init__()
    est = estimate_case(pb)
    assert not est.converged and not est.determined
    assert "sigma" in est.reason and est.message.startswith("not determined by the data")


def test_missing_marker_sigma_as_without_its_disk():
    # a marker the tracker did not see (NaN row) adds no residual -- and no degree of freedom:
    # the fit and its reported sigmas equal those of the robot without that disk's marker
    # (its zero rows once counted 3 extra dof in the residual level s^2 = chi^2 / dof,
    # shrinking the sigmas by ~3 %). Noisy markers (0.2 mm, seeded): s^2 is the noise's.
    from dataclasses import replace

    from crest.mechanics._tendon import TendonRobot

    pb = _problem(0.25, [-2.0, 0.0, 0.0])
    mk = pb.markers + np.random.default_rng(3).normal(0.0, 0.2e-3, pb.markers.shape)
    k = 2  # a middle disk, no tendon ends there
    assert k not in set(pb.robot.end_disk)
    seen = mk.copy()
    seen[k] = np.nan
    a = estimate_case(replace(pb, markers=seen))
    r = pb.robot
    b = estimate_case(replace(pb, robot=TendonRobot(rod=r.rod, disks=tuple(np.delete(r.disks, k)), tendons=r.tendons, a_g=r.a_g), markers=np.delete(mk, k, axis=0)))
    # the two robots' grids differ by one knot: estimates agree to the integration's ~1e-6
    assert abs(a.s[0] - b.s[0]) < 1e-5 and abs(a.magnitude[0] - b.magnitude[0]) < 1e-4
    # sigmas to 0.2 % (the 3 dof of one missing marker moved them ~3 %)
    assert a.s_std[0] == pytest.approx(b.s_std[0], rel=2e-3)
    assert a.magnitude_std[0] == pytest.approx(b.magnitude_std[0], rel=2e-3)
