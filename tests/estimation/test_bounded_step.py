"""The LM core's bounded step (``crest.estimation._solvers._bounded_step``) on a toy quadratic.

Cost ``c(u) = 1/2 (u - u*)^T A (u - u*)`` with strongly coupled unknowns (``A`` off-diagonal 0.9 of
the diagonal) and the bound ``u_0 <= 1`` while the unconstrained minimum ``u* = (2, -1)`` lies
beyond it.  Worked by hand: on the face ``u_0 = 1`` the minimum is at ``u_1 = -1 - A_10 (1 - 2) / A_11
= -0.1`` with cost 0.19, whereas clipping the Gauss-Newton step gives ``(1, -1)`` at cost 1.0.
"""

import numpy as np

from crest.estimation._solvers import _bounded_step, _decrement, gn_decrement

A = np.array([[2.0, 1.8], [1.8, 2.0]])
U_STAR = np.array([2.0, -1.0])


class _Box:
    """The scaled problem's ``project`` for the bound ``u_0 <= 1``."""

    @staticmethod
    def project(u):
        u = np.array(u, dtype=float)
        u[..., 0] = np.minimum(u[..., 0], 1.0)
        return u


def cost(u):
    d = np.asarray(u) - U_STAR
    return 0.5 * d @ A @ d


def test_fixes_the_bound_and_minimises_on_the_face():
    u = np.zeros(2)
    g = A @ (u - U_STAR)
    h, fixed, M = _bounded_step(_Box, u, A, g, np.ones(2, bool), 0.0)
    np.testing.assert_array_equal(fixed, [True, False])
    np.testing.assert_allclose(u + h, [1.0, -0.1], rtol=0, atol=1e-12)
    assert abs(cost(u + h) - 0.19) < 1e-12
    # the clipped Gauss-Newton step the model does not predict is 5x worse
    assert abs(cost(_Box.project(u + np.linalg.solve(A, -g))) - 1.0) < 1e-12
    np.testing.assert_allclose(M, A[1:, 1:])


def test_decrement_is_the_bounded_steps_cost_reduction():
    u = np.zeros(2)
    g = A @ (u - U_STAR)
    # exact on a quadratic: c(0) - c(face minimum) = 1.4 - 0.19
    assert abs(_decrement(_Box, u, A, g, np.ones(2, bool)) - 1.21) < 1e-12


def test_damped_face_step_solves_the_damped_model_given_the_fixed_move():
    u = np.array([0.5, 0.0])
    g = A @ (u - U_STAR)
    mu = 0.3
    h, fixed, _ = _bounded_step(_Box, u, A, g, np.ones(2, bool), mu)
    assert fixed[0] and not fixed[1]
    assert h[0] == 0.5  # onto the bound
    # (A_11 + mu) h_1 = -(g_1 + A_10 h_0)
    assert abs((A[1, 1] + mu) * h[1] + g[1] + A[1, 0] * h[0]) < 1e-12


def test_inactive_bound_is_the_plain_gauss_newton_step():
    u = np.zeros(2)
    target = np.array([0.5, -1.0])  # inside the bound
    g = A @ (u - target)
    h, fixed, _ = _bounded_step(_Box, u, A, g, np.ones(2, bool), 0.0)
    assert not fixed.any()
    np.testing.assert_allclose(u + h, target, rtol=0, atol=1e-12)
    assert abs(_decrement(_Box, u, A, g, np.ones(2, bool)) - gn_decrement(A, g, np.ones(2, bool))) < 1e-15


def test_unknowns_held_out_of_the_step_do_not_move():
    u = np.zeros(2)
    g = A @ (u - U_STAR)
    free = np.array([False, True])
    h, fixed, _ = _bounded_step(_Box, u, A, g, free, 0.0)
    assert h[0] == 0.0 and not fixed.any()
    # minimum over u_1 alone: A_11 h_1 = -g_1
    assert abs(h[1] + g[1] / A[1, 1]) < 1e-12
