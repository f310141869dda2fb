"""The tendon robot's fast paths (issue 17): compiled 6x6 solve, disk-node search, the Broyden
boundary-condition solve and the estimator's solution cache give the answers of the plain methods."""

import numpy as np
import pytest

from crest.estimation._tendon import TendonProblem, _broyden
from crest.mechanics import Gaussian, PointLoads, Rod, Tendon, TendonRobot, integrate_tendon, solve_tendon
from crest.mechanics._tendon import straight_guess
from crest.mechanics._tendon_kernel import _solve6, disk_nodes


@pytest.fixture(scope="module")
def robot():
    """The 1-DoF bench robot's build: 40 cm, 1.4 mm spring steel, one tendon at 7 mm, gravity."""
    rod = Rod.circular(L=0.4, diameter=1.4e-3, E=207e9, G=79e9)
    return TendonRobot(rod, tuple(0.4 * k / 9 for k in range(1, 10)), (Tendon(7e-3, 0.0, 0.4),))


def test_solve6_matches_lapack_on_kernel_like_systems():
    # diag(Kse, Kbt) plus tendon terms M^T A M: the kernel's conditioning (~1e7)
    rng = np.random.default_rng(3)
    for _ in range(50):
        D = np.diag(np.concatenate([rng.uniform(1e5, 4e5, 3), rng.uniform(0.02, 0.05, 3)]))
        K = D.copy()
        for _t in range(rng.integers(0, 4)):
            p = rng.normal(size=3)
            r = rng.normal(scale=7e-3, size=3)
            A = rng.uniform(1, 20) * (p @ p * np.eye(3) - np.outer(p, p))
            rx = np.array([[0, -r[2], r[1]], [r[2], 0, -r[0]], [-r[1], r[0], 0]])
            M = np.hstack([np.eye(3), -rx])
            K += M.T @ A @ M
        rhs = rng.normal(size=6) * np.array([1e2, 1e2, 1e2, 1e-2, 1e-2, 1e-2])
        out = np.empty(6)
        _solve6(K.copy(), rhs, out)
        ref = np.linalg.solve(K, rhs)
        # forward error of a backward-stable solve: cond(K) eps relative, in the K-norm
        err = np.sqrt((out - ref) @ K @ (out - ref) / (ref @ K @ ref))
        assert err < 1e-12


def test_disk_nodes_is_searchsorted_left():
    rng = np.random.default_rng(0)
    disks = np.sort(rng.uniform(0, 1, 7))
    s = np.sort(np.concatenate([rng.uniform(0, 1, (4, 30)), np.repeat(disks[None, [1, 4]], 4, axis=0)], axis=1), axis=1)
    s[:, 5] = s[:, 6]  # a zero-length step
    out = np.empty((4, disks.size), dtype=np.int64)
    disk_nodes(s, disks, out)
    for b in range(4):
        np.testing.assert_array_equal(out[b], np.searchsorted(s[b], disks, side="left"))


def test_broyden_update_satisfies_the_secant_condition():
    rng = np.random.default_rng(1)
    H = rng.normal(size=(3, 6, 6)) + 5 * np.eye(6)
    s, y = rng.normal(size=(3, 6)), rng.normal(size=(3, 6))
    H1 = _broyden(H, s, y)
    np.testing.assert_allclose(np.einsum("bij,bj->bi", H1, y), s, rtol=1e-12, atol=1e-12)
    # the update is rank one
    assert np.all(np.linalg.matrix_rank(H1 - H) == 1)


def _problem(robot, tau=12.0):
    return TendonProblem(robot, [tau], 0.03, np.zeros((9, 3)), n_loads=1)


def test_broyden_bc_solve_agrees_with_damped_newton(robot):
    # trial-like solves (as the solvers' steps: loads, centres and tensions moved from the last
    # linearization, the base wrench predicted to first order, the shared chord Jacobian from
    # there): the Broyden iteration reaches the free-tip condition and the base wrench of
    # solve_tendon's damped Newton
    pb = _problem(robot)
    x = pb.start([0.25])
    x[0] = -1.0
    pb.linearize(x)
    X = np.repeat(x[None], 4, axis=0)
    X[:, 0] += [-0.2, 0.1, 0.2, -0.1]  # N
    X[:, 2] += [0.01, -0.02, 0.0, 0.03]  # m
    X[:, -1] += [0.0, 0.1, -0.1, 0.05]  # N
    sol, alpha, ok = pb.solve_alpha(*pb.split(X)[::2], alpha_init=pb._predict_alpha(X))
    assert np.all(ok)
    G, _, T = pb.split(X)
    sc = np.array([robot.rod.EI / robot.L**2] * 3 + [robot.rod.EI / robot.L] * 3)
    assert np.max(np.abs(sol.tip_wrench / sc)) < 1e-8
    ref = solve_tendon(robot, T, 0.03, [(pb.gauss, G)])
    assert np.all(ref.converged)
    np.testing.assert_allclose(alpha * sc, ref.alpha, rtol=0, atol=1e-8 * np.max(np.abs(ref.alpha)))


def test_model_cache_is_the_solution_at_that_point(robot):
    pb = _problem(robot)
    x = pb.start([0.3])
    x[0] = -0.8
    sol, P, alpha, ok = pb.model(x[None])  # solved, then cached
    sol2, P2, alpha2, ok2 = pb.model(x[None])  # the cache
    assert sol2 is sol and ok2[0]
    np.testing.assert_array_equal(P2, P)
    g, _, tau = pb.split(x[None])
    fresh = integrate_tendon(robot, alpha * np.array([robot.rod.EI / robot.L**2] * 3 + [robot.rod.EI / robot.L] * 3), tau, 0.03, [(pb.gauss, g)])
    np.testing.assert_array_equal(fresh.disk_positions(), sol.disk_positions())
    # another point is solved, not served from the cache
    y = x.copy()
    y[0] = -0.9
    sol3, *_ = pb.model(y[None])
    assert sol3 is not sol
    assert np.max(np.abs(sol3.disk_positions() - sol.disk_positions())) > 1e-6


def test_model_path_equals_the_general_integration(robot):
    # integrate_tendon's array path (the estimator's calls) against the general path (the same
    # loads given as lists/broadcast scalars), bitwise: states, tip wrench, disk positions
    from crest.mechanics import Gaussian

    g = Gaussian(robot.L, 2, w_min=2e-3, w_max=0.03)
    rng = np.random.default_rng(4)
    B = 5
    gam = np.array([g.pack([-0.5, 0.3], [0.1, -0.2], [0.12 + 0.01 * b, 0.3], [0.005, 0.008]) for b in range(B)])
    alpha = np.array([[0.05, -0.3, -12.0, 0.05, 0.01, 0.0]]) + rng.normal(0, 1e-2, (B, 6))
    tau = np.full((B, 1), 12.0)
    fast = integrate_tendon(robot, alpha, tau, np.full(B, 0.03), [(g, gam)])
    assert fast.tip is not None  # the model path was taken
    lists = integrate_tendon(robot, alpha.tolist(), [12.0], 0.03, [(g, gam.tolist())])
    # p0 given: the general path (numpy base state, separate discretization and kernel calls)
    slow = integrate_tendon(robot, alpha, tau, 0.03, [(g, gam)], p0=np.zeros(3))
    assert slow.tip is None
    for other in (lists, slow):
        np.testing.assert_array_equal(fast.y, other.y)
        np.testing.assert_array_equal(fast.disk_node, other.disk_node)
    np.testing.assert_array_equal(fast.tip_wrench, slow.tip_wrench)  # derived from y there
    np.testing.assert_array_equal(fast.disk_positions(), slow.disk_positions())
    with pytest.raises(ValueError, match="tensions"):
        integrate_tendon(robot, alpha, np.full((B, 1), -1.0), np.full(B, 0.03), [(g, gam)])
    with pytest.raises(ValueError, match="tensions"):
        integrate_tendon(robot, alpha, np.full((B, 1), np.nan), np.full(B, 0.03), [(g, gam)])


def test_linearization_with_the_rows_own_robots_is_the_full_one(robot):
    # linearize_rows given each row's own disk positions and tip wrench (not integrated again)
    # returns bitwise what the full integration of all B (7 + f) robots returns
    pb = _problem(robot)
    X = np.array([pb.start([m]) for m in (0.1, 0.25, 0.35)])
    X[:, 0] = [-0.8, 0.5, -1.2]
    sol, alpha, ok = pb.solve_alpha(*pb.split(X)[::2], rescue=True)
    assert np.all(ok)
    full = pb.linearize_rows(X, alpha)
    base = pb.linearize_rows(X, alpha, base=(sol.disk_positions(), sol.tip_wrench / pb._sc))
    for a, b in zip(full, base):
        np.testing.assert_array_equal(a, b)


def test_lean_cross_and_trapezoid_are_numpys():
    from crest.mechanics._tendon import _cross, _trapezoid

    rng = np.random.default_rng(5)
    a, b = rng.normal(size=(3, 40, 3)), rng.normal(size=(3, 40, 3))
    a[0, :5] = -0.0
    np.testing.assert_array_equal(_cross(a, b), np.cross(a, b))
    np.testing.assert_array_equal(np.signbit(_cross(a, b)), np.signbit(np.cross(a, b)))
    np.testing.assert_array_equal(_cross(a[:, 0], b[0, 0]), np.cross(a[:, 0], b[0, 0]))
    s = np.sort(rng.random((3, 40)), axis=1)
    np.testing.assert_array_equal(_trapezoid(a, s), np.trapezoid(a, s[..., None], axis=1))


def test_lanes_kernel_rows_equal_the_scalar_kernel_bitwise():
    # batches of >= 2 rows run on SIMD lanes (groups of NB, the last group partly idle), single
    # rows on the scalar loop: the same arithmetic, so every row of a 7-row batch (4 + 3 lanes)
    # equals its own single-row integration bitwise -- three tendons ending at different disks,
    # one of them slack (tension 0: an exact-zero term on the lanes), point forces (the general
    # path's node jumps), Gaussian loads clipped at the tip (zero-length steps), gravity
    rod = Rod.circular(L=0.4, diameter=1.4e-3, E=207e9, G=79e9)
    disks = tuple(0.4 * k / 9 for k in range(1, 10))
    robot = TendonRobot(rod, disks, (Tendon(7e-3, 0.0, 0.4), Tendon(7e-3, 2.1, disks[4]), Tendon(5e-3, 4.2, disks[6])))
    g = Gaussian(0.4, 1, w_min=2e-3, w_max=0.04)
    rng = np.random.default_rng(5)
    B = 7
    gam = np.array([g.pack([rng.normal(0, 20)], [rng.normal(0, 20)], [rng.uniform(0.05, 0.4)], [rng.uniform(0.003, 0.03)]) for _ in range(B)])
    gam[2] = g.pack([-15.0], [3.0], [0.399], [0.02])  # mostly past the tip: clipped knots
    tau = rng.uniform(2.0, 12.0, (B, 3))
    tau[3, 1] = 0.0
    alpha = straight_guess(robot, tau, np.full(B, 0.03)) + rng.normal(0, 0.05, (B, 6))
    pts = PointLoads(s=np.array([0.13, 0.4]), F=np.array([[0.2, -0.1, 0.0], [0.0, 0.3, 0.05]]), frame="global")
    for loads in ([(g, gam)], [(g, gam), (pts, np.zeros((B, 0)))]):
        both = integrate_tendon(robot, alpha, tau, 0.03, loads)
        assert np.all(np.isfinite(both.y))
        for b in range(B):
            one = integrate_tendon(robot, alpha[b : b + 1], tau[b : b + 1], 0.03, [(ld, x[b : b + 1]) for ld, x in loads])
            np.testing.assert_array_equal(both.y[b], one.y[0])
            np.testing.assert_array_equal(both.s[b], one.s[0])


def test_integrate_live_rows_equals_integrating_every_row(robot):
    # the boundary-condition solve integrates only the rows still iterating; the others keep
    # their last integration, which is the same robot: every array equals a full integration
    pb = _problem(robot)
    X = np.repeat(pb.start([0.25])[None], 5, axis=0)
    X[:, 0] += [-0.4, 0.1, 0.3, -0.2, 0.0]
    gamma, _, tau = pb.split(X)
    rho = pb._rho(None, 5)
    alpha = np.repeat(solve_tendon(robot, pb.tau, pb.rho).alpha / pb._sc, 5, axis=0)
    sol, c = pb._integrate(alpha, gamma, tau, rho)
    live = np.array([True, False, True, True, False])
    alpha2 = alpha + 1e-3 * live[:, None]
    part, c_part = pb._integrate_live(sol, c, alpha2, gamma, tau, rho, live)
    full, c_full = pb._integrate(alpha2, gamma, tau, rho)
    np.testing.assert_array_equal(c_part, c_full)
    for name in ("s", "y", "disk_node", "tip", "disk_p"):
        np.testing.assert_array_equal(getattr(part, name), getattr(full, name))
    assert not np.array_equal(c_full[0], c[0])  # the live rows did move
