"""The rod estimator's compiled model evaluation (issue 17) against the numpy code it replaced.

``RodShapeProblem.evaluate`` flips the tip-to-base integration, places it at the registration
pose, projects the points and assembles the residuals in compiled passes that reproduce
numpy's summation orders (einsum, and OpenBLAS' gemm / gemv FMA chains where the import-time
probe finds them), so residuals, base wrench and closest points are bitwise the reference's.
"""

import numpy as np
import pytest

from crest.estimation._rod_problem import _D, _FUSED, DiracModel, FourierModel, GaussianModel, RodShapeProblem, _rot_x, _rot_y, _unique_rows
from crest.estimation._closest import closest_points
from crest.mechanics import Dirac, Rod, solve_cantilever

ROD = Rod.circular(L=0.3, diameter=1.4e-3, E=207e9, G=79e9)


def _reference(P, X):
    """The numpy ``evaluate`` of before issue 17 (residuals, n0, m0, closest arc lengths, R_T, t_T)."""
    F = P.full(X)
    B, ng = F.shape[0], P.n_gamma
    uniq, inv = _unique_rows(F[:, :ng])
    sol = P._integrate(uniq)
    L = P.rod.L
    s_f = np.ascontiguousarray((L - sol.s)[:, ::-1])
    p_f = np.ascontiguousarray(sol.p[:, ::-1])
    dp_f = np.ascontiguousarray(-sol.dp_ds()[:, ::-1])
    R_end = sol.R[:, -1] * _D[None, None, :]
    p0 = F[:, ng : ng + 3]
    R0 = _rot_x(F[:, ng + 3]) @ _rot_y(F[:, ng + 4])
    R_T = R0 @ np.transpose(R_end[inv], (0, 2, 1))
    t_T = p0 - (R_T @ sol.p[:, -1][inv][:, :, None])[:, :, 0]
    qm = (P.interior[None, :, :] - t_T[:, None, :]) @ R_T
    nq = qm.shape[1]
    guess = np.broadcast_to(P.s_interior, (B, nq)).copy()
    s_out, d_out, t_out = np.empty((B, nq)), np.empty((B, nq, 3)), np.empty((B, nq, 3))
    closest_points(s_f[inv], p_f[inv], dp_f[inv], np.ascontiguousarray(qm), guess, s_out, d_out, t_out)
    RtT = np.transpose(R_T, (0, 2, 1))
    d_w = d_out @ RtT
    tip_m = sol.positions_at(np.full((uniq.shape[0], 1), L - P.tip_s))[:, 0]
    tip_r = (R_T @ tip_m[inv][:, :, None])[:, :, 0] + t_T - P.q[-1]
    base_r = p0 - P.q[0]
    if P.planar:
        t_w = t_out @ RtT
        nu = np.stack([t_w[..., 2], -t_w[..., 0]], axis=-1)
        nu /= np.linalg.norm(nu, axis=-1, keepdims=True)
        r = np.concatenate([d_w[..., 0] * nu[..., 0] + d_w[..., 2] * nu[..., 1], base_r[:, [0, 2]], tip_r[:, [0, 2]]], axis=1)
    else:
        r = np.concatenate([d_w.reshape(B, -1), base_r, tip_r], axis=1)
    n0 = (R_T @ -sol.n[:, -1][inv][:, :, None])[:, :, 0]
    m0 = (R_T @ -sol.m[:, -1][inv][:, :, None])[:, :, 0]
    return r / P.sigma_ref, n0, m0, s_out, R_T, t_T


def _shape(planar, n=60):
    d = Dirac(ROD.L, 1)
    sol = solve_cantilever(ROD, [(d, d.pack([1.2], [0.4 * (not planar)], [0.17]))]).solution
    s = np.linspace(0.0, ROD.L, n)
    q = sol.positions_at(s)[0] + 2e-5 * np.random.default_rng(5).standard_normal((n, 3))
    if planar:
        q[:, 1] = 0.0
    return q, s


@pytest.mark.parametrize("planar", [True, False])
@pytest.mark.parametrize("model", [DiracModel(ROD.L, 1), DiracModel(ROD.L, 2), GaussianModel(ROD.L, 1), FourierModel(ROD.L, 5)], ids=lambda m: type(m).__name__ + str(m.load.n_params))
def test_evaluate_equals_numpy_reference(model, planar):
    q, s = _shape(planar)
    P = RodShapeProblem(ROD, model, q, s)
    rng = np.random.default_rng(2)
    X = rng.standard_normal((7, P.n)) * P.x_scale() * 3
    X[3] = X[2]
    X[4] = X[2]
    X[4, -1] += 1e-3  # rows sharing an integration
    for rows in (X[:1], X):
        got = P.evaluate(rows)
        ref = _reference(P, rows)
        for a, b in zip((got.r, got.n0, got.m0, got.s_closest, got.R_T, got.t_T), ref):
            if all(_FUSED):
                np.testing.assert_array_equal(a, b)
            else:  # a BLAS whose small products this module does not reproduce: round-off only
                np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * np.max(np.abs(b)))
