"""The generic solvers on problems with known solutions."""

import numpy as np
import pytest

from crest.estimation import (
    FunctionProblem,
    fd_jacobian,
    gauss_newton_covariance,
    iterated_ekf,
    levenberg_marquardt,
    solve,
)


def _linear_problem(seed, m=60, sigma=0.3):
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, m)
    A = np.stack([np.ones(m), t, t**2], axis=1)
    x_true = np.array([1.0, -2.0, 0.5])
    y = A @ x_true + sigma * rng.standard_normal(m)
    return A, y, x_true, sigma


def test_fd_jacobian_is_one_batched_call_and_exact_for_linear():
    A, y, _, _ = _linear_problem(0)
    calls = []

    def fun(X):
        calls.append(X.shape[0])
        return X @ A.T - y

    r0, J = fd_jacobian(fun, np.array([0.3, 0.2, -1.0]), step=1e-3)
    assert calls == [4]  # base point + 3 perturbations in one call
    # forward differences are exact for a linear map up to rounding (|r| ~ 1, h = 1e-3)
    np.testing.assert_allclose(J, A, atol=1e-9)


@pytest.mark.parametrize("solver", ["lm", "ekf"])
def test_linear_least_squares_solution_and_covariance(solver):
    A, y, _, sigma = _linear_problem(1)
    fun = lambda X: (X @ A.T - y) / sigma  # whitened
    x_ls = np.linalg.lstsq(A, y, rcond=None)[0]
    if solver == "lm":
        res = levenberg_marquardt(fun, np.zeros(3), x_scale=[1.0, 1.0, 1.0])
    else:
        res = iterated_ekf(fun, np.zeros(3), Sigma0=1e8 * np.eye(3), Q=1e-2 * np.eye(3))
    assert res.converged
    # the exact linear LS solution; tolerance far below the 1-sigma (~0.1) of x
    np.testing.assert_allclose(res.x, x_ls, atol=1e-6)
    r = A @ x_ls - y
    s2 = r @ r / (len(y) - 3)
    cov_exact = s2 * np.linalg.inv(A.T @ A)
    # covariance: the textbook s^2 (A^T A)^-1; the EKF's 1e8 prior perturbs it by ~1e-8 relative
    np.testing.assert_allclose(res.cov, cov_exact, rtol=1e-5)
    # sigma is in whitened units: ~1 when the nominal noise is right
    assert res.sigma == pytest.approx(np.sqrt(s2) / sigma, rel=1e-9)


def test_gauss_newton_covariance_is_calibrated():
    """Over many noise draws, x_hat scatters with the predicted covariance."""
    A, _, x_true, sigma = _linear_problem(0)
    covs, xs = [], []
    for seed in range(400):
        rng = np.random.default_rng(seed + 100)
        y = A @ x_true + sigma * rng.standard_normal(len(A))
        x = np.linalg.lstsq(A, y, rcond=None)[0]
        cov, _ = gauss_newton_covariance(A, A @ x - y)
        xs.append(x)
        covs.append(cov)
    xs = np.array(xs)
    emp = np.cov(xs.T)
    pred = np.mean(covs, axis=0)
    # 400 samples: the sample variance has relative std sqrt(2/399) ~ 7 %; allow 3 sigma
    np.testing.assert_allclose(np.diag(emp), np.diag(pred), rtol=0.21)
    z = (xs - x_true) / np.sqrt(np.array([np.diag(c) for c in covs]))
    inside = np.mean(np.abs(z) < 1.0)
    assert 0.62 < inside < 0.74  # 68.3 % +- 3 binomial sigma (~2.3 % for 1200 draws)


def _exp_problem():
    t = np.linspace(0, 4, 50)
    x_true = np.array([2.0, -1.3, 0.4])
    rng = np.random.default_rng(5)
    y = x_true[0] * np.exp(x_true[1] * t) + x_true[2] + 0.01 * rng.standard_normal(t.size)
    fun = lambda X: (X[:, :1] * np.exp(X[:, 1:2] * t) + X[:, 2:3] - y) / 0.01
    return fun, x_true


def test_lm_and_ekf_agree_on_a_nonlinear_fit():
    fun, x_true = _exp_problem()
    lm = levenberg_marquardt(fun, np.array([1.0, -0.5, 0.0]))
    ekf = iterated_ekf(fun, np.array([1.0, -0.5, 0.0]), Q=1e-1 * np.eye(3))
    assert lm.converged and ekf.converged
    sd = np.sqrt(np.diag(lm.cov))
    # both find the same least-squares minimum (a stationary point of the same cost)
    np.testing.assert_allclose(ekf.x, lm.x, atol=1e-4 * sd.max() + 1e-9)
    np.testing.assert_allclose(np.sqrt(np.diag(ekf.cov)), sd, rtol=1e-3)
    # and the truth is within 4 sigma of it
    assert np.all(np.abs(lm.x - x_true) < 4 * sd)


def test_lm_reports_non_convergence():
    fun, _ = _exp_problem()
    res = levenberg_marquardt(fun, np.array([1.0, -0.5, 0.0]), max_iter=2)
    assert not res.converged
    assert "no convergence after 2 iterations" in res.message


def test_ekf_step_into_a_region_without_a_solution_is_damped():
    # exp(x) = e, started far left: the first filter step (Gauss-Newton-like, ~50) lands
    # where the "model" has no solution (non-finite residuals beyond x = 5); the filter must
    # shrink the step (Q as damping) instead of propagating NaN into the next Jacobian
    def fun(X):
        X = np.atleast_2d(X)
        r = np.exp(np.minimum(X, 5.0)) - np.e
        return np.where(X > 5.0, np.inf, r)

    res = iterated_ekf(fun, np.array([-3.0]), Q=1e-2 * np.eye(1), max_iter=200)
    assert np.all(np.isfinite(res.x))
    assert abs(res.x[0] - 1.0) < 1e-4  # the root, to the filter's step tolerance


def test_trf_backend_reaches_the_lm_minimum():
    # scipy's trust region as the core's LM backend: same minimum and covariance, rows counted
    fun, _ = _exp_problem()
    P = FunctionProblem(fun, 3, x_scale=[1.0, 0.5, 0.2])
    x0 = np.array([1.0, -0.5, 0.0])
    lm = solve(P, x0, "lm")
    trf = solve(P, x0, "lm", backend="trf", decrement_tol=1e-6)  # crest's LM-only tests are dropped
    assert trf.converged and trf.message.startswith("trf:")
    sd = np.sqrt(np.diag(lm.cov))
    np.testing.assert_allclose(trf.x, lm.x, atol=1e-4 * sd.max())
    np.testing.assert_allclose(np.sqrt(np.diag(trf.cov)), sd, rtol=1e-3)
    assert trf.cost == pytest.approx(lm.cost, rel=1e-8)
    # every Jacobian is n rows (scipy's last residual re-used) plus one row per residual call
    assert P.n * trf.iterations <= trf.n_rows <= (P.n + 1) * trf.iterations + 40
    res = solve(P, x0, "lm", backend="trf", max_iter=2)
    assert not res.converged and "no convergence" in res.message


def test_trf_backend_refuses_bounded_problems_and_the_ekf():
    fun, _ = _exp_problem()
    P = FunctionProblem(fun, 3, lower=[-5.0, -5.0, -5.0])
    with pytest.raises(TypeError, match="bounds"):
        solve(P, np.zeros(3), "lm", backend="trf")
    with pytest.raises(ValueError, match="backend"):
        solve(FunctionProblem(fun, 3), np.zeros(3), "ekf", backend="trf")
