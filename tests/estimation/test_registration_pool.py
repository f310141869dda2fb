"""pool_registrations: one common registration through every case's base markers (issue 13)."""

import numpy as np
import pytest

from crest.estimation._registration import kabsch, pool_registrations, registration_jtj, rotation, twist_between

#: the contract's example layout: 3 base markers on a 30 mm circle [m]
Q3 = np.array([[30.0, 0.0, -5.0], [-15.0, 26.0, -5.0], [-15.0, -26.0, -5.0]]) * 1e-3
SIGMA = 0.2e-3
R0 = rotation(np.radians([[25.0, -40.0, 110.0]]))[0]
T0 = np.array([0.85, 1.1, -0.42])


def _tracked(Q, rng, R=R0, t=T0):
    """``Q`` (base frame) as a tracker in the pose ``(R, t)`` of the base sees it, with noise SIGMA."""
    return (Q + rng.normal(0.0, SIGMA, Q.shape) - t) @ R  # R p + t = q + noise


def _error(fit):
    """The fit's error twist against the true registration (tracker -> base: ``p -> R0 p + T0``)."""
    from crest.estimation._registration import RigidFit

    return twist_between(fit, RigidFit(R=R0, t=T0, residuals=np.zeros(0)))


def test_pooled_error_follows_the_kabsch_covariance():
    """C = 12 cases x 3 base markers, 600 noise draws.  The pooled fit's error twist whitened by
    the Kabsch covariance sigma^2 (sum_c J_c^T J_c)^-1 (1/12 of one case's) has mean square 6
    (chi-square, 6 dof): a +-10 % band is 4 standard errors (sd of the mean sqrt(12 / 600) / 6 =
    2.4 %); each component's variance is within 25 % (4 standard errors, sqrt(2 / 600) = 5.8 %);
    one case's own fit has 12 times the variance (same band on the whitened mean)."""
    rng = np.random.default_rng(7)
    C, M = 12, 600
    A1 = registration_jtj(Q3)
    cov1 = SIGMA**2 * np.linalg.inv(A1)
    cov_pool = cov1 / C
    np.testing.assert_allclose(SIGMA**2 * np.linalg.inv(C * A1), cov_pool, rtol=1e-12)
    e_pool, e_own, w_pool, n_out = [], [], [], 0
    for _ in range(M):
        P = [_tracked(Q3, rng) for _ in range(C)]
        pool = pool_registrations(P, [Q3] * C)
        n_out += int(np.sum(~pool.pooled))
        d = _error(pool.fit)
        w_pool.append(d @ np.linalg.solve(SIGMA**2 * np.linalg.inv(pool.jtj), d))  # its own pooled set
        e_pool.append(d)
        e_own.append(_error(pool.own[0]))
    e_pool, e_own = np.array(e_pool), np.array(e_own)
    assert np.mean(w_pool) == pytest.approx(6.0, rel=0.10)
    assert np.mean(np.einsum("mi,ij,mj->m", e_own, np.linalg.inv(cov1), e_own)) == pytest.approx(6.0, rel=0.10)
    np.testing.assert_allclose(np.mean(e_pool**2, axis=0) / np.diag(cov_pool), 1.0, atol=0.25)
    np.testing.assert_allclose(np.mean(e_own**2, axis=0) / np.mean(e_pool**2, axis=0), C, rtol=0.35)  # ratio of two estimates: sqrt 2 x the band
    # false alarms: the test's level is 1e-3 per case; 7200 tests expect ~7 (Poisson: < 25 with
    # probability 1 - 1e-6), and never a dataset broken up
    assert n_out < 25


def test_noise_is_estimated_from_the_per_case_residuals():
    """sigma^2 = sum RSS / sum (3 n - 6): 40 cases x 4 markers (240 dof): within 15 % (the
    estimate's sd is sigma / sqrt(2 x 240) = 4.6 %, so 3 sd)."""
    rng = np.random.default_rng(3)
    Q4 = np.array([[100.0, 0.0, -5.0], [0.0, 100.0, -5.0], [-100.0, 0.0, -5.0], [0.0, -100.0, -5.0]]) * 1e-3
    pool = pool_registrations([_tracked(Q4, rng) for _ in range(40)], [Q4] * 40)
    assert pool.dof == 240 and pool.noise == pytest.approx(SIGMA, rel=0.15)
    assert pool.pooled.all()


def test_a_moved_base_is_set_aside():
    """One of 10 cases with its base moved by 1 deg and 3 mm: that case alone is not pooled, its
    deviation is the motion (within 5 sigma of one case's Kabsch error), the others pass."""
    rng = np.random.default_rng(11)
    Rm = rotation(np.radians([[0.6, -0.8, 0.0]]))[0]  # 1 deg about a horizontal axis
    tm = np.array([3e-3, 0.0, 0.0])
    P = [_tracked(Q3, rng) for _ in range(10)]
    P[4] = _tracked(Q3 @ Rm.T + tm, rng)  # the base (and its markers) moved in the base frame
    pool = pool_registrations(P, [Q3] * 10)
    assert pool.pooled.tolist() == [True] * 4 + [False] + [True] * 5
    assert pool.statistic[4] > 10 * pool.bound and np.all(pool.statistic[pool.pooled] <= pool.bound)
    sd = np.sqrt(np.diag(SIGMA**2 * np.linalg.inv(registration_jtj(Q3))))
    moved = twist_between(kabsch(Q3 @ Rm.T + tm, Q3), kabsch(Q3, Q3))  # the case's fit minus the others' (the motion undone)
    assert np.all(np.abs(pool.deviation[4] - moved) < 5 * sd * np.sqrt(1 + 1 / 9))
    assert np.degrees(np.linalg.norm(pool.deviation[4][:3])) == pytest.approx(1.0, abs=5 * np.degrees(sd[:3].max()))
    assert np.linalg.norm(pool.deviation[4][3:]) == pytest.approx(3e-3, abs=5 * sd[3:].max())


def test_fewer_than_two_cases_pool_nothing():
    rng = np.random.default_rng(0)
    one = pool_registrations([_tracked(Q3, rng)], [Q3])
    assert one.fit is None and not one.pooled.any()
    # two cases that disagree: neither is the common one
    Rm = rotation(np.radians([[0.0, 0.0, 3.0]]))[0]
    two = pool_registrations([_tracked(Q3, rng), _tracked(Q3 @ Rm.T + [0.01, 0, 0], rng)], [Q3, Q3])
    assert two.fit is None and not two.pooled.any()
