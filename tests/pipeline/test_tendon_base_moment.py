"""The contract-2 base moment of a tendon-robot case: the loads' part of m(0), by global equilibrium.

The ``load = 0`` row of a tendon case is the wrench of the *estimated loads* at the base: their
resultant (``fx/fy/fz_N``, as before) and their moment about the base origin (``mx/my/mz_Nmm``),
base frame. The backbone's own base wrench ``[n(0), m(0)]`` (the model's ``alpha``) is that
plus the wrench of gravity and of the tendons' pull; this checks that on the fitted model.
"""

import numpy as np
import pytest

import crest.api
from crest.estimation import fit_tendon
from crest.estimation._tendon import loads_wrench
from crest.mechanics._tendon import applied_resultant, solve_tendon, wrench_scale
from _support.sample import copy_sample


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    d = tmp_path_factory.mktemp("moment") / "tendon-1dof"
    copy_sample("tendon-1dof", d)
    crest.api.calibrate(d)
    return d


@pytest.mark.parametrize("case", ["double-in-01", "single-out-07"])
def test_base_moment_balances_loads_gravity_and_tendons(ds, case):
    pb = crest.api.tendon_problems(ds)[case]
    est = fit_tendon(pb)
    np.testing.assert_array_equal(est.moment, loads_wrench(pb, est.x)[3:])
    sol, _, alpha_s, ok = pb.model(est.x[None])
    assert ok[0]
    alpha = alpha_s[0] * wrench_scale(pb.robot)  # the model's [n(0) N, m(0) N m], base frame
    gamma, _, tau = pb.split(est.x[None])
    loads = pb._loads(gamma)
    # An independent account of every load on the fitted robot, on a 16x finer grid (128 RK4
    # steps per knot interval): the Gaussians' p x f and gravity by the trapezoid rule (2nd
    # order where the step changes: ~6e-4 N mm left at 128 steps, measured by halving), the
    # tendons' pull exactly.
    fine = solve_tendon(pb.robot, tau, pb.rho, loads, steps=128)
    assert fine.converged[0]
    M_loads = applied_resultant(fine.solution, 0.0 * tau, 0.0, loads)[0]
    M_rest = applied_resultant(fine.solution, tau, pb.rho, ())[0]  # gravity + tendons
    # Global equilibrium: the model's m(0) balances the loads, gravity and the tendons.  The
    # model is RK4 with 8 steps per interval (m(0) moves 1e-3 N mm from 8 to 16 steps), the
    # reference is good to ~1e-3 N mm: 2e-5 of the ~200 N mm moments is the bound (the
    # Gaussians integrated on the estimator's own grid miss by 0.14 N mm, 8e-4: it fails).
    tol = 2e-5 * np.linalg.norm(alpha[3:])
    np.testing.assert_allclose(alpha[3:], M_loads[3:] + M_rest[3:], rtol=0, atol=tol)
    np.testing.assert_allclose(alpha[:3], M_loads[:3] + M_rest[:3], rtol=0, atol=2e-5 * np.linalg.norm(alpha[:3]))
    # ... and the reported moment is the loads' part of it
    np.testing.assert_allclose(est.moment, M_loads[3:], rtol=0, atol=tol)
    # the base moment is not the loads' alone: gravity's part is of the loads' size (~100 N mm
    # on this 400 mm robot; on double-in-01 the tendon's offset pull, +112 N mm, nearly cancels it)
    M_grav = applied_resultant(fine.solution, 0.0 * tau, pb.rho, ())[0]
    assert np.linalg.norm(M_grav[3:]) > 0.3 * np.linalg.norm(est.moment)
    # The reported resultant (each Gaussian's magnitude along its direction at its centre) is
    # the loads' force of the same wrench up to the turn of the load direction over its width
    # (curvature ~3/m x 5 mm: 1.5 % at most); the moment is that of point loads at the
    # centres up to the same width effect.
    np.testing.assert_allclose(est.resultant, M_loads[:3], rtol=0, atol=0.015 * np.linalg.norm(est.resultant))
    p = sol.positions_at(est.s[None])[0]
    point = sum(np.cross(p[k], est.force[k]) for k in range(len(est.s)))
    np.testing.assert_allclose(est.moment, point, rtol=0, atol=0.015 * np.linalg.norm(est.moment))


def test_parquet_row_carries_the_moment_in_N_mm(ds):
    est = crest.api.estimate(ds)
    base = est[est["load"] == 0].set_index("case")
    assert est.loc[est["load"] > 0, ["mx_Nmm", "my_Nmm", "mz_Nmm"]].isna().all().all()
    assert base[["mx_Nmm", "my_Nmm", "mz_Nmm"]].notna().all().all()
    pb = crest.api.tendon_problems(ds)["single-in-04"]
    e = fit_tendon(pb)
    # the same computation on the same inputs (test_tendon_api): equal to round-off
    np.testing.assert_allclose(base.loc["single-in-04", ["mx_Nmm", "my_Nmm", "mz_Nmm"]].to_numpy(float), e.moment * 1e3, rtol=1e-9, atol=1e-9)
    # an in-plane case (loads along x, backbone in x-z): the moment is about y, |m| ~ F * arm
    m = base.loc["single-in-04", ["mx_Nmm", "my_Nmm", "mz_Nmm"]].to_numpy(float)
    assert abs(m[1]) > 0.99 * np.linalg.norm(m)
