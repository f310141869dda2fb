"""The stiffness experiment of §2.3 in simulation, and the Young's-modulus calibration (no I/O).

Series (Fig. 2.5-2.6): axial loads (gravity along -z) in the nominal and the
4 cm y-translated pose, masses 0-0.6 kg by 0.1 kg; transverse loads (robot on
its side, gravity in the xy-plane at 195 deg from x) in those poses and a bent
pose, masses 0-0.6 kg by 0.05 kg.  The dissertation does not give the bent
pose numerically; here it is the nominal pose translated 3 cm along x and
tilted 15 deg about y.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

from ..mechanics import PCR, KinetostaticsError, forward_kinetostatics, inverse_kinetostatics, nominal_pose
from ..mechanics._lie import se3, so3_exp
from ._law import stiffness_matrix
from ._loop import G_STANDARD, HangingMass, SensorNoise, StiffnessController, simulate_closed_loop

TRANSVERSE = (math.cos(math.radians(195.0)), math.sin(math.radians(195.0)), 0.0)
AXIAL = (0.0, 0.0, -1.0)
AXIAL_MASSES = tuple(round(0.1 * i, 10) for i in range(7))
TRANSVERSE_MASSES = tuple(round(0.05 * i, 10) for i in range(13))
DISSERTATION_KD = (500.0, 200.0, 166.7)


@dataclass(frozen=True)
class Series:
    """One force-displacement series: a reference pose, a load direction, masses [kg]."""

    name: str  # e.g. "transverse-bent"
    load: str  # "axial" | "transverse"
    pose: str  # "nominal" | "translated" | "bent"
    g_r: np.ndarray  # (4, 4) reference pose
    direction: tuple  # unit vector of gravity, base frame
    masses: tuple


def experiment_poses(robot: PCR) -> dict:
    """The reference poses of Fig. 2.5 for ``robot``: nominal (q = 0), translated, bent."""
    g0 = nominal_pose(robot)
    p0 = g0[:3, 3]
    return {
        "nominal": g0,
        "translated": se3(np.eye(3), p0 + [0.0, 0.04, 0.0]),
        "bent": se3(so3_exp([0.0, math.radians(15.0), 0.0]), p0 + [0.03, 0.0, 0.0]),
    }


def dissertation_series(robot: PCR, *, axial_masses=AXIAL_MASSES, transverse_masses=TRANSVERSE_MASSES) -> list[Series]:
    """The five series of §2.3 with poses built from ``robot`` (the controller's model)."""
    poses = experiment_poses(robot)
    out = []
    for pose in ("nominal", "translated"):
        out.append(Series(f"axial-{pose}", "axial", pose, poses[pose], AXIAL, tuple(axial_masses)))
    for pose in ("nominal", "translated", "bent"):
        out.append(Series(f"transverse-{pose}", "transverse", pose, poses[pose], TRANSVERSE, tuple(transverse_masses)))
    return out


def run_series(
    true_robot: PCR,
    model: PCR,
    series: Series,
    K_d,
    *,
    beta: float = 1.0,
    alpha: float = 1.0,
    noise: SensorNoise = SensorNoise(),
    rng: np.random.Generator | None = None,
    settle: int = 8,
    average: int = 1,
) -> list[dict]:
    """Closed-loop force-displacement points of one series (SI).

    The controller (model ``model``) starts at the model's inverse
    kinetostatics of the reference pose; for each mass (in the order given,
    without resetting, as weights are added by hand) it runs ``settle``
    cycles, then ``average`` more whose tracker readings are averaged.
    Displacement is measured by the tracker from the zero-mass reading.
    """
    rng = np.random.default_rng(0) if rng is None else rng
    K = stiffness_matrix(K_d)
    ctl = StiffnessController(model, K, series.g_r, beta=beta, alpha=alpha)
    q = inverse_kinetostatics(model, series.g_r).q
    st = None
    rows = []
    p_ref = None
    for m in series.masses:
        env = HangingMass(float(m), series.direction)
        run = simulate_closed_loop(true_robot, ctl, env, q, settle + average, noise=noise, rng=rng, true_state=st)
        st, q = run.true_state, run.q_next
        p_s = run.p_s[-average:].mean(axis=0)
        if p_ref is None:
            p_ref = p_s
        d = p_s - p_ref
        F = env.force()
        step = float(np.max(np.abs(run.q[-1] - run.q[-2]))) if len(run.q) > 1 else math.nan
        rows.append(
            {
                "series": series.name,
                "load": series.load,
                "pose": series.pose,
                "mass_kg": float(m),
                "force_N": float(np.linalg.norm(F)),
                "fx_N": F[0],
                "fy_N": F[1],
                "fz_N": F[2],
                "dx_m": d[0],
                "dy_m": d[1],
                "dz_m": d[2],
                "displacement_m": float(np.linalg.norm(d)),
                "estimated_force_N": float(np.linalg.norm(run.F_hat[-average:].mean(axis=0))),
                "last_stroke_change_m": step,
            }
        )
    return rows


def expected_stiffness(K_d, direction) -> float:
    """Stiffness [N/m] a series along ``direction`` should show: ``1 / |K_d^-1 u|``."""
    u = np.asarray(direction, float)
    u = u / np.linalg.norm(u)
    return 1.0 / float(np.linalg.norm(np.linalg.solve(stiffness_matrix(K_d), u)))


def fit_stiffness(force, displacement) -> tuple[float, float]:
    """Least-squares line ``displacement = force / k + b``: ``(k, std_k)`` [N/m].

    ``std_k`` from the slope's standard error (NaN with fewer than 3 points).
    """
    F = np.asarray(force, float)
    d = np.asarray(displacement, float)
    A = np.stack([F, np.ones_like(F)], axis=1)
    coef, *_ = np.linalg.lstsq(A, d, rcond=None)
    c = coef[0]
    if len(F) > 2:
        res = d - A @ coef
        s2 = float(res @ res) / (len(F) - 2)
        cov = s2 * np.linalg.inv(A.T @ A)
        std_c = math.sqrt(max(cov[0, 0], 0.0))
    else:
        std_c = math.nan
    k = 1.0 / c
    return k, std_c / c**2


# ---------------------------------------------------------------------------
# calibration of E (§2.3: "least-squares calibration of E using fminbnd")


def model_deflections(robot: PCR, q, F, *, cache: dict | None = None) -> np.ndarray:
    """Plate deflections ``p(q, F) - p(q, 0)`` [m], ``(N, 3)``, for cases ``q (N, 6)``, ``F (N, 3)``.

    ``cache`` (dict) keeps solved states between calls for warm starts (keyed by case index).
    Raises :class:`KinetostaticsError` for a case the robot cannot hold.
    """
    q = np.atleast_2d(np.asarray(q, float))
    F = np.atleast_2d(np.asarray(F, float))
    cache = {} if cache is None else cache
    out = np.empty((len(q), 3))
    for i in range(len(q)):
        k0, k1 = ("free", i), ("load", i)
        s0 = forward_kinetostatics(robot, q[i], guess=cache.get(k0))
        s1 = forward_kinetostatics(robot, q[i], F[i], guess=cache.get(k1, s0))
        cache[k0], cache[k1] = s0, s1
        out[i] = s1.p - s0.p
    return out


@dataclass
class ModulusFit:
    E: float  # Pa
    std: float  # Pa, one sigma
    rms: float  # m, RMS deflection residual per component
    n_cases: int
    evaluations: int
    at_bound: bool


def fit_youngs_modulus(robot: PCR, q, F, d, bounds=(20e9, 400e9)) -> ModulusFit:
    """Young's modulus from known loads and measured plate deflections (bounded Brent, like ``fminbnd``).

    ``q (N, 6)`` strokes [m], ``F (N, 3)`` tip forces [N], ``d (N, 3)`` measured
    deflections from the unloaded pose at the same strokes [m].  Minimises
    ``sum |d_model(E) - d|^2``; ``std`` is the Gauss-Newton standard error
    ``s / |d d_model / dE|`` with ``s^2 = RSS / (3N - 1)``.
    """
    d = np.atleast_2d(np.asarray(d, float))
    lo, hi = float(bounds[0]), float(bounds[1])
    cache: dict = {}
    nfev = 0
    scale = 1e9

    def cost(x):
        nonlocal nfev
        nfev += 1
        try:
            r = model_deflections(robot.with_E(x * scale), q, F, cache=cache) - d
        except KinetostaticsError:
            return 1e6 * (1.0 + float(np.sum(d**2)))  # the model cannot hold the loads at this E
        return float(np.sum(r**2))

    res = minimize_scalar(cost, bounds=(lo / scale, hi / scale), method="bounded", options={"xatol": 1e-4})
    E = float(res.x) * scale
    r = model_deflections(robot.with_E(E), q, F, cache=cache) - d
    h = 1e-4 * E
    Jp = model_deflections(robot.with_E(E + h), q, F, cache=dict(cache))
    Jm = model_deflections(robot.with_E(E - h), q, F, cache=dict(cache))
    dd = ((Jp - Jm) / (2 * h)).ravel()
    n = r.size
    s2 = float(np.sum(r**2)) / max(n - 1, 1)
    std = math.sqrt(s2 / float(dd @ dd)) if dd @ dd > 0 else math.inf
    span = hi - lo
    at_bound = E - lo < 1e-3 * span or hi - E < 1e-3 * span
    return ModulusFit(E=E, std=std, rms=math.sqrt(float(np.mean(r**2))), n_cases=len(d), evaluations=nfev, at_bound=at_bound)


def simulate_calibration(
    true_robot: PCR,
    *,
    q=None,
    masses=TRANSVERSE_MASSES[1:],
    direction=TRANSVERSE,
    tracker_noise: float = 0.2e-3,
    readings: int = 1,
    rng: np.random.Generator | None = None,
    g: float = G_STANDARD,
):
    """Calibration measurements on ``true_robot``: known transverse weights, tracker deflections.

    ``q (P, 6)`` stroke sets (default: the nominal pose only); each mass is
    hung at each; the deflection is the difference of two tracker readings
    (loaded, unloaded), each the mean of ``readings`` samples with
    ``tracker_noise`` [m] one sigma.
    Returns ``q (N, 6), F (N, 3), d (N, 3)`` (SI).
    """
    rng = np.random.default_rng(0) if rng is None else rng
    Q = np.zeros((1, 6)) if q is None else np.atleast_2d(np.asarray(q, float))
    u = np.asarray(direction, float) / np.linalg.norm(direction)
    qs, Fs = [], []
    for qq in Q:
        for m in masses:
            qs.append(qq)
            Fs.append(float(m) * g * u)
    qs, Fs = np.array(qs), np.array(Fs)
    d = model_deflections(true_robot, qs, Fs)
    n = int(readings)
    d = d + tracker_noise / np.sqrt(n) * (rng.standard_normal(d.shape) - rng.standard_normal(d.shape))
    return qs, Fs, d
