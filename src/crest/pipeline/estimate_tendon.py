"""``crest estimate`` and ``crest calibrate`` for kind ``tendon-tracker``.

estimate: DIR/shapes.parquet + tensions.parquet (``crest ingest`` is run first
if they are missing or stale) -> DIR/estimates.parquet (contract columns; the
load rows per Gaussian, ``load = 0`` the resultant of the estimated loads) and
DIR/fits.parquet (the fitted backbone ``p(s)``, columns ``case, s_mm, x_mm, y_mm,
z_mm``, s = 0 .. L at most 0.5 mm apart, in the tracker frame of shapes.parquet:
the model at the estimate, registered by its fitted twist zeta).  A case whose
fit does not converge or is refused keeps its rows in both (``converged = false``)
and gets a failure row with the reason, as for rod-image data (no fits rows only
when the model has no static solution at the estimate).
The linear density comes from crest.toml, else from DIR/calibration.parquet
(``crest calibrate``).  calibrate: the ``role = calibration`` cases of
cases.csv -> DIR/calibration.parquet (``parameter, value, std, unit``).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd

from ..schemas import CrestInputError, load_config, n_loads_column, read_csv
from ._io import atomic_write_parquet, record_failures
from ._runner import NORMAL, Case, CaseFailed, CaseOutput, digest_bytes, run_stage
from .estimate import ESTIMATES_COLUMNS, FITS_COLUMNS, case_line
from .ingest import ensure_ingested, read_ingested

ESTIMATE_COLUMNS = ESTIMATES_COLUMNS  # the contract columns, base moment included
CALIBRATION_COLUMNS = {"parameter": "string", "value": "float64", "std": "float64", "unit": "string"}
TABLES = {"estimates": ESTIMATE_COLUMNS, "fits": FITS_COLUMNS}
#: largest spacing of the fitted backbone's points in fits.parquet [m] (contract: 0.5 mm)
FIT_SPACING = 0.5e-3
#: bump when the estimator's numbers change, so cached results are recomputed
#: (2: resultant/centre unknowns, grid starts, bounded centres; 3: the loads' base moment
#: mx/my/mz_Nmm on the load-0 row; 4: covariance over all m - n degrees of freedom, priors not scaled
#: by the residuals' level)
TENDON_ESTIMATOR_VERSION = 4
#: bump when crest calibrate's numbers change, so calibration.parquet is remade (in its inputs
#: digest; 2: with base markers (registration.parquet) each calibration pose has its own
#: registration unknowns with its Kabsch prior, not one shared registration)
TENDON_CALIBRATOR_VERSION = 2
#: a fit whose marker RMS exceeds this many times the nominal noise (x sqrt 3) is not accepted
RMS_FACTOR = 4.0


def _cases_table(dataset) -> pd.DataFrame:
    path = Path(dataset) / "cases.csv"
    if not path.exists():
        return pd.DataFrame({"case": pd.Series(dtype="string"), "role": pd.Series(dtype="string")})
    df = read_csv(path, {"case": "str"}, what="cases file")
    if "role" not in df:
        df["role"] = "test"
    df["role"] = df["role"].fillna("test").replace("", "test")
    bad = df[~df["role"].isin(["test", "calibration"])]
    if len(bad):
        raise CrestInputError(path, f"role must be test or calibration, got {bad['role'].iloc[0]!r}", case=str(bad["case"].iloc[0]), field="role")
    return df


def case_roles(dataset) -> tuple[dict, dict]:
    """``({case: role}, {case: n_loads})`` from DATASET/cases.csv (either may be empty)."""
    cases = _cases_table(dataset)
    role = dict(zip(cases["case"].astype(str), cases["role"].astype(str)))
    per_case_k, _ = n_loads_column(cases, Path(dataset) / "cases.csv", auto=False)  # bad ones: bad_n_loads
    return role, per_case_k


def bad_n_loads(dataset) -> dict:
    """``{case: reason}`` for the cases.csv ``n_loads`` values that are not an integer 0..10:
    each fails its own case in ``crest estimate`` (never a dropped case nor a whole-stage error)."""
    return n_loads_column(_cases_table(dataset), Path(dataset) / "cases.csv", auto=False)[1]


def calibration_digest(dataset, out_dir) -> str:
    """What a tendon calibration is made from -- calibration.parquet's ``inputs_digest``:
    crest.toml, the list of calibration cases and their ingested markers and tensions (so a
    removed or edited calibration case invalidates it, an edited test case does not)."""
    from ._runner import digest_frame, digest_inputs

    cases = _cases_table(dataset)
    cal = sorted(str(c) for c, r in zip(cases["case"], cases["role"]) if r == "calibration")
    rows = {}
    for name in ("shapes", "tensions"):
        try:
            df = pd.read_parquet(Path(out_dir) / f"{name}.parquet")
        except Exception:  # missing or unreadable: nothing ingested to calibrate from
            rows[name] = "missing"
            continue
        rows[name] = digest_frame(df[df["case"].astype(str).isin(cal)].reset_index(drop=True))
    return digest_inputs(dataset, ("crest.toml",), {"calibrator": TENDON_CALIBRATOR_VERSION, "calibration_cases": cal, **rows})


def linear_density(cfg, out_dir, dataset=None, *, log=print) -> float:
    """The config's linear density, else DIR/calibration.parquet's; else a clear error.

    With ``dataset``, a calibration.parquet that was not made from the dataset's current
    calibration inputs (:func:`calibration_digest`; e.g. a calibration case was removed) is
    remade first, as ``crest run`` would, when the dataset has calibration cases.
    """
    if cfg.robot.linear_density is not None:
        return cfg.robot.linear_density
    path = Path(out_dir) / "calibration.parquet"
    from .run import has_calibration_cases

    has_cal = dataset is not None and has_calibration_cases(dataset, cfg)
    if dataset is not None and (path.exists() or has_cal):
        from ._io import parquet_inputs_digest

        if parquet_inputs_digest(path) != calibration_digest(dataset, out_dir):
            if not has_cal:
                raise CrestInputError(path, "was made from other inputs and the dataset has no calibration case to remake it: run crest calibrate on the right dataset or give [robot] linear_density_kg_per_m")
            log("calibrate: calibration.parquet is missing or not made from the current calibration cases; calibrating")
            calibrate_tendon(dataset, out_dir, log=log)
    if path.exists():
        cal = pd.read_parquet(path)
        row = cal[cal["parameter"] == "linear_density"]
        if len(row):
            return float(row["value"].iloc[0])
    raise CrestInputError(cfg.path, "not given and no calibration.parquet in DIR: run crest calibrate first", field="[robot] linear_density_kg_per_m")


#: registration drift allowed on top of the calibrated registration's own sigma (1 sigma)
REGISTRATION_DRIFT = (np.radians(0.02), 0.1e-3)  # rad, m


def registration_prior(out_dir):
    """``(zeta0, sigma)`` from DIR/calibration.parquet, or ``(None, None)``.

    The tracker and the robot's base do not move between the calibration poses and
    the test cases of a dataset, so the registration fitted by ``crest calibrate``
    is the prior of every case's (eq. 4.1) twist: its sigma plus a small drift.
    Not so when crest ingest registered each case through its base markers
    (DIR/registration.parquet): each case's registration error is its own, and its
    prior is that rigid fit's error ([tracker] registration_mm / _deg defaults).
    """
    if (Path(out_dir) / "registration.parquet").exists():
        return None, None
    path = Path(out_dir) / "calibration.parquet"
    if not path.exists():
        return None, None
    cal = pd.read_parquet(path).set_index("parameter")
    names = [f"registration_{a}" for a in ("rx", "ry", "rz", "tx", "ty", "tz")]
    if not all(n in cal.index for n in names):
        return None, None
    scale = np.array([1, 1, 1, 1e-3, 1e-3, 1e-3])  # file units rad, mm
    z0 = cal.loc[names, "value"].to_numpy(float) * scale
    sd = cal.loc[names, "std"].to_numpy(float) * scale
    drift = np.array([REGISTRATION_DRIFT[0]] * 3 + [REGISTRATION_DRIFT[1]] * 3)
    return z0, np.sqrt(sd**2 + drift**2)


def kabsch_covariance(points, sigma, floor=None) -> np.ndarray:
    """``(6, 6)`` covariance of a rigid registration's error ``[omega rad, t m]`` at the base
    origin, fitted by least squares through ``points`` (N, 3) [m, base frame] each measured
    with isotropic noise ``sigma`` [m]: ``sigma^2 (J^T J)^-1``, ``J_i = [-q_i^, I]`` (the
    full matrix of :func:`crest.estimation._registration.registration_sigma`), each
    component's sigma raised to at least ``floor = (translation, rotation)`` (the base
    markers' survey; as :func:`crest.schemas._tendon_config.base_registration_sigma`)."""
    Q = np.asarray(points, dtype=float)
    J = np.zeros((3 * len(Q), 6))
    for i, q in enumerate(Q):
        J[3 * i : 3 * i + 3, :3] = -np.array([[0.0, -q[2], q[1]], [q[2], 0.0, -q[0]], [-q[1], q[0], 0.0]])
        J[3 * i : 3 * i + 3, 3:] = np.eye(3)
    cov = sigma**2 * np.linalg.inv(J.T @ J)
    if floor is not None:
        lo = np.array([floor[1] ** 2] * 3 + [floor[0] ** 2] * 3)
        cov = cov + np.diag(np.maximum(lo - np.diag(cov), 0.0))
    return cov


def case_registration_priors(cfg, out_dir, cases):
    """``(C, 6, 6)`` prior covariances of each case's own registration error, or ``None``.

    Only for data that ``crest ingest`` registered case by case through base markers
    (DIR/registration.parquet): each case's Kabsch fit through the base markers it saw
    (markers.parquet), with the tracker noise and the survey floor -- the matrix whose
    largest components are [tracker]'s default ``registration_mm`` / ``_deg``.  When
    crest.toml overrides those, a diagonal prior of the given sigmas instead.
    """
    from ..schemas._tendon_config import BASE_REGISTRATION_FLOOR, base_registration_sigma

    out_dir = Path(out_dir)
    tr = cfg.tracker
    if not tr.base_markers or not (out_dir / "registration.parquet").exists():
        return None
    default = base_registration_sigma(tr.base_markers, tr.sigma)
    if not (np.isclose(tr.registration, default[0], rtol=1e-12) and np.isclose(tr.registration_angle, default[1], rtol=1e-12)):
        return np.array([np.diag([tr.registration_angle**2] * 3 + [tr.registration**2] * 3) for _ in cases])
    target = dict(tr.base_markers)
    seen = {}
    mpath = out_dir / "markers.parquet"
    if mpath.exists():
        mk = pd.read_parquet(mpath)
        mk = mk[(mk["kind"] == "base") & mk["seen"].astype(bool)]
        for case, g in mk.groupby(mk["case"].astype(str)):
            seen[case] = [str(n) for n in g["marker"] if str(n) in target]
    out = []
    for c in cases:
        names = seen.get(str(c)) or list(target)
        out.append(kabsch_covariance([target[n] for n in names], tr.sigma, BASE_REGISTRATION_FLOOR))
    return np.array(out)


def _problem(cfg, tau, markers, rho, n_loads, zeta=(None, None)):
    from ..estimation._tendon import TendonProblem

    tr = cfg.tracker
    return TendonProblem(
        cfg.robot.robot(), tau, rho, markers, n_loads=n_loads, sigma=tr.sigma, registration=tr.registration,
        registration_angle=tr.registration_angle, zeta_prior=zeta[0], zeta_sigma=zeta[1],
    )


def fitted_backbone(problem, x, spacing: float = FIT_SPACING):
    """The model's backbone at the unknowns ``x`` (n,), in the tracker frame.

    Returns ``(s (Q,) [m], p (Q, 3) [m])``, s from 0 to L at most ``spacing`` apart:
    the static solution of ``x``'s loads and tensions sampled by its Hermite
    interpolant, mapped by the fitted registration twist zeta (eq. 4.1), so the
    curve passes through the registered disk positions the markers are fitted to.
    Returns ``None`` when the model has no static solution at ``x`` or the curve is
    not finite.
    """
    from ..estimation._tendon import register

    x = np.asarray(x, dtype=float)
    if not np.all(np.isfinite(x)):
        return None
    sol, _, _, ok = problem.model(x[None])
    if not bool(np.all(ok)):
        return None
    L = float(problem.robot.L)
    s = np.linspace(0.0, L, int(np.ceil(L / spacing - 1e-9)) + 1)
    zeta = problem.split(x[None])[1]
    p = register(sol.positions_at(s), zeta)[0]
    return (s, p) if np.all(np.isfinite(p)) else None


def estimate_tendon_case(payload) -> CaseOutput:
    """Engine worker (top level): one case's Gaussian loads and fitted backbone.

    Tables ``estimates`` (K load rows + the resultant, ``load = 0``) and ``fits``
    (:func:`fitted_backbone` in mm); a fit that is not accepted keeps both with
    ``converged = false`` and reports why as the case's failure.
    """
    from ..estimation._tendon import estimate_case

    case, cfg, tau, markers, rho, K, zeta, solver = payload
    rows = []
    try:
        pb = _problem(cfg, tau, markers, rho, K, zeta)
        est = estimate_case(pb, solver=solver, max_iter=80)
    except (ValueError, np.linalg.LinAlgError, FloatingPointError) as e:
        raise CaseFailed(f"estimation failed: {e}") from None
    dz = (pb.split(est.x[None])[1][0] - pb.zeta0) / pb.zsig
    limit = RMS_FACTOR * pb.sigma * np.sqrt(3)
    reason = None
    if not est.converged:
        reason = f"did not converge ({est.message})"
    elif est.rms > limit:
        reason = f"marker RMS {est.rms * 1e3:.2f} mm exceeds {limit * 1e3:.2f} mm: the model cannot explain the shape (tracker frame far from the base frame, wrong tensions or density?)"
    elif np.max(np.abs(dz)) > 5:
        reason = f"registration {np.max(np.abs(dz)):.1f} sigma away from its prior (tracker frame far from the base frame)"
    try:
        curve = fitted_backbone(pb, est.x)
    except (ValueError, np.linalg.LinAlgError, FloatingPointError):
        curve = None
    if curve is None:
        reason = (reason + "; " if reason else "") + "no static solution of the model at the estimate (no fitted backbone)"
    ok = reason is None
    order = np.argsort(est.s)
    for k, j in enumerate(order, start=1):
        F = est.force[j]
        rows.append((case, "gaussian", k, est.s[j] * 1e3, est.magnitude[j], *F, est.s_std[j] * 1e3, est.magnitude_std[j], est.rms * 1e3, ok, np.nan, np.nan, np.nan))
    R = est.resultant
    M = est.moment * 1e3 if est.moment is not None else np.full(3, np.nan)  # N m -> N mm
    rows.append((case, "gaussian", 0, np.nan, float(np.linalg.norm(R)), *R, np.nan, est.resultant_std, est.rms * 1e3, ok, *M))
    tables = {"estimates": pd.DataFrame(rows, columns=list(ESTIMATE_COLUMNS))}
    if curve is not None:
        s, p = curve[0] * 1e3, curve[1] * 1e3
        tables["fits"] = pd.DataFrame({"case": case, "s_mm": s, "x_mm": p[:, 0], "y_mm": p[:, 1], "z_mm": p[:, 2]})
    loads = [(est.magnitude[j], est.magnitude_std[j], est.s[j] * 1e3, est.s_std[j] * 1e3) for j in order]
    note = case_line("gaussian", loads, np.linalg.norm(R), est.resultant_std, np.linalg.norm(M), est.rms * 1e3)
    return CaseOutput(tables=tables, failure=reason, note=note)


def estimate_tendon(cfg, dataset, out=None, *, n_loads=None, solver=None, log=print, force=False, jobs=1, scheduler=None, verbosity=NORMAL):
    """Run the stage on the batch engine; returns its :class:`~crest.pipeline._runner.StageResult`.

    Cached per case (its markers, tensions and K) and per setting (solver, density,
    registration prior, robot, tracker): a rerun recomputes only what changed; ``jobs``
    worker processes or a dask ``scheduler`` give identical results.
    """

    solver = solver or cfg.estimate.solver
    if solver not in ("ekf", "lm"):
        raise CrestInputError(None, f"--solver must be ekf or lm, got {solver!r}")
    if n_loads == "auto":
        raise CrestInputError(None, "--n-loads auto is not available for kind tendon-tracker; give a number")
    out_dir = ensure_ingested(dataset, out, log=log)
    rho = linear_density(cfg, out_dir, dataset, log=log)
    zeta = registration_prior(out_dir)
    shapes, tensions = read_ingested(out_dir, n_disks=len(cfg.robot.disks))
    role, per_case_k = case_roles(dataset)
    bad_k = bad_n_loads(dataset) if n_loads is None else {}
    cases, failures = {}, []
    for case, markers in shapes.items():
        if role.get(case, "test") == "calibration":
            continue
        if case in bad_k:
            failures.append((case, bad_k[case]))
            continue
        K = int(n_loads) if n_loads is not None else per_case_k.get(case, cfg.estimate.n_loads)
        if K < 1:  # a test case needs a load to estimate: a failure row, never a dropped case
            where = f"--n-loads {n_loads}" if n_loads is not None else "cases.csv: field 'n_loads'"
            failures.append((case, f"{where}: a test case needs at least 1 load, got {K} (role = calibration cases have none)"))
            continue
        tau = tensions[case]
        fp = digest_bytes(np.ascontiguousarray(markers).tobytes(), np.ascontiguousarray(tau).tobytes(), str(K))
        cases[case] = Case(fp, (case, cfg, tau, markers, rho, K, zeta, solver))
    settings = {
        "estimator": TENDON_ESTIMATOR_VERSION,
        "solver": solver,
        "linear_density": rho,
        "registration_prior": [None if z is None else np.asarray(z).tolist() for z in zeta],
        "robot": dataclasses.asdict(cfg.robot),
        "tracker": dataclasses.asdict(cfg.tracker),
        # the tables each case produces: cases cached before fits.parquet existed are recomputed
        "tables": sorted(TABLES),
    }
    return run_stage(
        "estimate", out_dir, cases, estimate_tendon_case, tables=TABLES, settings=settings, failures=failures,
        force=force, jobs=jobs, scheduler=scheduler, verbosity=verbosity,
    )


def calibrate_tendon(dataset, out=None, *, log=print):
    """Fit the linear density over all role = calibration cases; returns ``(table, failures)``.

    Base-frame data: one registration shared by the poses (written as ``registration_*``,
    the prior of every test case).  Data registered case by case through base markers
    (DIR/registration.parquet): each pose has its own registration unknowns with its rigid
    fit's prior (:func:`case_registration_priors`); ``registration_*`` is then their mean.
    """
    from ..estimation._tendon import calibrate_density

    dataset = Path(dataset)
    cfg = load_config(dataset / "crest.toml")
    out_dir = ensure_ingested(dataset, out, log=log)
    shapes, tensions = read_ingested(out_dir, n_disks=len(cfg.robot.disks))
    cases = _cases_table(dataset)
    cal = [str(c) for c, r in zip(cases["case"], cases["role"]) if r == "calibration"]
    if not cal:
        raise CrestInputError(dataset / "cases.csv", "no case has role = calibration (gravity-only poses)", field="role")
    failures = [(c, "calibration case not ingested (see the ingest failures)") for c in cal if c not in shapes]
    use = [c for c in cal if c in shapes]
    if not use:
        raise CrestInputError(dataset / "cases.csv", "none of the calibration cases could be ingested", field="role")
    tr = cfg.tracker
    try:
        res = calibrate_density(
            cfg.robot.robot(), np.array([tensions[c] for c in use]), np.array([shapes[c] for c in use]), sigma=tr.sigma,
            registration=tr.registration, registration_angle=tr.registration_angle, case_registration=case_registration_priors(cfg, out_dir, use),
        )
    except (np.linalg.LinAlgError, FloatingPointError, ValueError) as e:
        # e.g. poses that gravity barely bends (a straight robot along gravity): the shapes
        # carry no information on the density and the normal equations are singular
        raise CrestInputError(dataset / "cases.csv", f"the {len(use)} calibration pose(s) do not determine the linear density ({e}); use poses that gravity bends visibly, or give [robot] linear_density_kg_per_m", field="role") from None
    limit = RMS_FACTOR * tr.sigma * np.sqrt(3)  # as for one estimated case
    if res.rms > limit:  # never a confident density from poses the model cannot explain
        raise CrestInputError(dataset / "cases.csv", f"the model cannot explain the {len(use)} calibration pose(s): marker RMS {res.rms * 1e3:.2f} mm exceeds {limit * 1e3:.2f} mm (wrong tensions, tracker frame or robot geometry, or poses gravity does not bend?); nothing calibrated", field="role")
    if not res.converged:
        failures.append(("*", f"density fit did not converge (marker RMS {res.rms * 1e3:.2f} mm)"))
    names = [f"registration_{a}" for a in ("rx", "ry", "rz", "tx", "ty", "tz")]
    scale = np.array([1, 1, 1, 1e3, 1e3, 1e3])  # rad, m -> mm
    table = pd.DataFrame({
        "parameter": ["linear_density"] + names,
        "value": [res.rho] + list(res.zeta * scale),
        "std": [res.rho_std] + list(res.zeta_std * scale),
        "unit": ["kg/m", "rad", "rad", "rad", "mm", "mm", "mm"],
    })
    for c, t in CALIBRATION_COLUMNS.items():
        table[c] = table[c].astype(t)
    made_by = calibration_digest(dataset, out_dir)  # linear_density compares it
    atomic_write_parquet(table, out_dir / "calibration.parquet", inputs_digest=made_by)
    record_failures(out_dir, "calibrate", failures, inputs_digest=made_by)
    log(f"calibrate: linear density {res.rho:.5f} +- {res.rho_std:.5f} kg/m from {len(use)} case(s), marker RMS {res.rms * 1e3:.3f} mm")
    return table, failures
