"""crest's tendon solver against the independent reference of ``tests/_support/tendon_reference.py``.

The reference (composite-wrench form of Rucker & Webster 2011, scipy DOP853 at rtol 1e-10,
shooting on the tip rotation) shares no code with ``crest.mechanics._tendon_kernel`` (fixed-step
RK4, explicit derivatives, shooting on the base wrench).  Tolerances from the RK4 step count:
the kernel's error falls 16x per halving of the step (4th order; measured 15-20x from 4 to 8
steps per knot interval on these cases), so with the estimator's ``TENDON_STEPS = 8`` (steps of
~5 mm on the bench robots) the disks agree to <= 2.1e-8 m (measured; 4 steps: <= 4e-7 m) and with
the simulator's 4x finer grid (``TRUTH_STEPS``, 256x smaller RK4 error) to <= 4.6e-9 m, the
floor of the two tolerances (the reference's rtol 1e-10 and the kernel's shooting tolerance).
Asserted: 1e-7 m at 8 steps, 1e-8 m at 32 steps -- well below the 0.05 mm of the best tracker.
The estimator's own load model, a narrow Gaussian (w = 6 mm, knots 6 w apart), is the hardest
for the fixed grid: 7.1e-7 m at 8 steps (4.8e-8 at 16, 3.1e-9 at 32: 15x per halving), asserted
< 2e-6 m and < 1e-8 m at 32 steps.
"""

import numpy as np
import pytest
import tomllib
from _support.tendon_reference import (
    RefLoads,
    constant_curvature_tip,
    solve_tendon_reference,
)
from scipy.spatial.transform import Rotation

from crest.benches.tendon import config_text
from crest.mechanics import Gaussian, PointLoads, Tendon, TendonRobot, solve_tendon
from crest.mechanics._tendon import TENDON_STEPS
from crest.pipeline.simulate_tendon import TRUTH_STEPS
from crest.schemas import parse_config


def bench_robot(name):
    """The bench's 1-DoF or 2-DoF robot and its linear density, from crest's bench config."""
    cfg = parse_config(tomllib.loads(config_text(name)), "crest.toml")
    return cfg.robot.robot(), cfg.robot.linear_density


def _crest_disks(robot, tau, rho, points=(), gaussian=None, steps=TENDON_STEPS):
    loads = []
    if points:
        loads.append((PointLoads(s=np.array([a for a, _ in points]), F=np.array([F for _, F in points], float), frame="local"), np.zeros(0)))
    if gaussian is not None:
        g = Gaussian(robot.L, len(gaussian))
        ax, ay, mu, w = (np.array(c, float) for c in zip(*gaussian))
        loads.append((g, g.pack(ax, ay, mu, w)))
    res = solve_tendon(robot, tau, rho, loads, steps=steps)
    assert res.converged[0]
    return res.solution.disk_positions()[0], Rotation.from_matrix(res.solution.R[0, -1]).as_rotvec()


CASES = {
    # Table 4.3's largest stroke (14.5 cm -> 33.4 N: curled ~100 deg), two out-of-plane loads (one at the tip)
    "1dof-two-loads": ("1dof", [33.4], [(0.4, (0.0, 0.8, 0.0)), (0.25, (0.0, -0.4, 0.0))]),
    # the second tendon ends mid-robot (disk 5) and the first kinks there; two loads in and out of plane
    "2dof-two-loads": ("2dof", [20.0, 2.0], [(0.21, (-2.87, 0.0, 0.0)), (0.52, (0.0, 0.49, 0.0))]),
    "2dof-one-load": ("2dof", [10.0, 8.0], [(0.21, (0.0, 1.59, 0.0))]),
}


@pytest.fixture(scope="module")
def references():
    out = {}
    for key, (name, tau, pts) in CASES.items():
        robot, rho = bench_robot(name)
        # crest's tip rotation only starts the shooting (it saves ~1/3 of the integrations);
        # the reference's own base condition R(0) = I is met to 1e-10 rad regardless
        _, guess = _crest_disks(robot, tau, rho, pts, steps=TRUTH_STEPS)
        out[key] = solve_tendon_reference(robot, tau, rho, RefLoads(points=tuple(pts)), guess=guess)
    return out


@pytest.mark.parametrize("key", sorted(CASES))
def test_disks_agree_with_reference(references, key):
    name, tau, pts = CASES[key]
    robot, rho = bench_robot(name)
    ref = references[key]
    assert ref.residual < 1e-10
    e8 = np.max(np.linalg.norm(_crest_disks(robot, tau, rho, pts, steps=TENDON_STEPS)[0] - ref.disks, axis=1))
    e32 = np.max(np.linalg.norm(_crest_disks(robot, tau, rho, pts, steps=TRUTH_STEPS)[0] - ref.disks, axis=1))
    e4 = np.max(np.linalg.norm(_crest_disks(robot, tau, rho, pts, steps=4)[0] - ref.disks, axis=1))
    assert e8 < 1e-7, f"estimator grid: {e8:.2e} m"
    assert e32 < 1e-8, f"simulator grid: {e32:.2e} m"
    # the difference is crest's RK4 error: 4th order from 4 to 8 steps (16x; measured 15-20x)
    assert e4 > 8 * e8, (e4, e8)
    # and the loads matter: without them the disks are millimetres away
    assert np.max(np.linalg.norm(_crest_disks(robot, tau, rho, steps=TRUTH_STEPS)[0] - ref.disks, axis=1)) > 1e-3


def test_gaussian_load_agrees():
    # the estimator's load model: a local Gaussian (eq. 4.3) on the 1-DoF robot with gravity
    robot, rho = bench_robot("1dof")
    gauss = [(40.0, -15.0, 0.23, 0.006)]  # ax, ay [N/m], mu [m], w [m]: ~0.6 N
    crest32, guess = _crest_disks(robot, [20.0], rho, gaussian=gauss, steps=TRUTH_STEPS)
    ref = solve_tendon_reference(robot, [20.0], rho, RefLoads(gaussians=tuple(gauss)), guess=guess)
    e8 = np.max(np.linalg.norm(_crest_disks(robot, [20.0], rho, gaussian=gauss)[0] - ref.disks, axis=1))
    e32 = np.max(np.linalg.norm(crest32 - ref.disks, axis=1))
    assert e8 < 2e-6 and e32 < 1e-8, (e8, e32)
    assert e8 > 64 * e32  # RK4 (256x for 4x the steps): the difference is crest's step, not the model


def test_zero_load_limit_is_constant_curvature():
    # the 1-DoF robot without gravity or loads, its tendon ending at the tip: an exact arc
    robot, _ = bench_robot("1dof")
    robot = TendonRobot(robot.rod, robot.disks, robot.tendons, a_g=(0.0, 0.0, 0.0))
    ref = solve_tendon_reference(robot, [12.0])  # straight start: no crest input at all
    tip = constant_curvature_tip(robot, 12.0)
    assert np.linalg.norm(tip) > 0.3 and tip[0] > 0.1  # a large bend (~110 deg)
    np.testing.assert_allclose(ref.p[-1], tip, atol=1e-10)
    np.testing.assert_allclose(_crest_disks(robot, [12.0], 0.0)[0][-1], tip, atol=1e-9)
    # a tendon at 90 deg bends the robot toward +y; the 2-DoF robot's short tendon slack
    r2, _ = bench_robot("2dof")
    one = TendonRobot(r2.rod, r2.disks, (Tendon(r2.tendons[0].offset, np.pi / 2, r2.L),), a_g=(0.0, 0.0, 0.0))
    np.testing.assert_allclose(solve_tendon_reference(one, [15.0]).p[-1], constant_curvature_tip(one, 15.0), atol=1e-10)
