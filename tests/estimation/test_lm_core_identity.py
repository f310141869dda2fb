"""The LM core's shared-work paths give the same bits as the one-at-a-time arithmetic they replace.

``_bounded_steps`` (all trial dampings in one call: one batched ``gesv``, one projection) against
``_bounded_step`` per damping and against the plain formula ``-(A_ff + mu I)^-1 g_f``;
``_decrement`` (the Gauss-Newton decrement taken from the bounded undamped step) against
:func:`gn_decrement`, which solves again.  Random systems, coupled and rank-deficient, with and
without a bound that stops the step, with unknowns held (not free).
"""

import numpy as np
import pytest

from crest.estimation._solvers import _bounded_step, _bounded_steps, _decrement, gn_decrement


class _UpperBound:
    """``u_0 <= hi`` as a scaled problem's ``project`` (rows)."""

    def __init__(self, hi):
        self.hi = hi

    def project(self, U):
        U = np.array(U, dtype=float)
        U[..., 0] = np.minimum(U[..., 0], self.hi)
        return U


class _Free:
    @staticmethod
    def project(U):
        return np.asarray(U, dtype=float)


def _system(rng, n, singular):
    J = rng.standard_normal((3 * n + 2, n)) * 10.0 ** rng.uniform(-3, 3, n)
    if singular:
        J[:, -1] = 0.5 * J[:, 0]
    return J.T @ J, J.T @ rng.standard_normal(J.shape[0]), rng.standard_normal(n)


def _bits(a):
    return np.asarray(a).tobytes()


@pytest.mark.parametrize("seed", range(40))
def test_batched_trials_equal_single_calls_bitwise(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 9))
    A, g, u = _system(rng, n, singular=seed % 3 == 0)
    free = np.ones(n, bool) if seed % 2 else rng.uniform(size=n) > 0.25
    S = _UpperBound(u[0] + rng.uniform(-0.5, 0.5)) if seed % 4 < 2 else _Free()
    mus = 0.3 * np.max(np.diag(A)) * np.array([1.0, 8.0, 1.0 / 8.0])
    H, fixed, Ms = _bounded_steps(S, u, A, g, free, mus)
    for i, mu in enumerate(mus):
        h, fx, M = _bounded_step(S, u, A, g, free, mu)
        assert _bits(H[i]) == _bits(h) and _bits(fixed[i]) == _bits(fx) and _bits(Ms[i]) == _bits(M)
        if not fx.any() and free.any():
            f = free
            ref = np.linalg.solve(A[np.ix_(f, f)] + mu * np.eye(int(f.sum())), -g[f])
            assert _bits(h[f]) == _bits(ref)
            assert not np.any(h[~f])


@pytest.mark.parametrize("seed", range(40))
def test_decrement_without_a_bound_is_gn_decrement(seed):
    rng = np.random.default_rng(100 + seed)
    n = int(rng.integers(1, 9))
    A, g, u = _system(rng, n, singular=seed % 2 == 0)
    free = np.ones(n, bool) if seed % 3 else rng.uniform(size=n) > 0.25
    assert _decrement(_Free, u, A, g, free) == gn_decrement(A, g, free)


def test_decrement_with_a_negative_zero_in_A_solves_again():
    A = np.array([[2.0, -0.0], [-0.0, 3.0]])
    g = np.array([1.0, -2.0])
    d = _decrement(_Free, np.zeros(2), A, g, np.ones(2, bool))
    assert d == gn_decrement(A, g) == pytest.approx(0.5 * (1.0 / 2.0 + 4.0 / 3.0), rel=1e-15)
