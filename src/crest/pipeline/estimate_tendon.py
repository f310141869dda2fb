"""``crest estimate`` for kind ``tendon-tracker``.

DIR/shapes.parquet + tensions.parquet (``crest ingest`` is run first if they are
missing or stale) -> DIR/estimates.parquet (contract columns; the load rows per
Gaussian, ``load = 0`` the resultant of the estimated loads) and DIR/fits.parquet
(the fitted backbone ``p(s)``, columns ``case, s_mm, x_mm, y_mm, z_mm``, s = 0 .. L
at most 0.5 mm apart, in the tracker frame of shapes.parquet: the model at the
estimate, registered by its fitted twist zeta).  A case whose fit does not converge
or is refused keeps its rows in both (``converged = false``) and gets a failure row
with the reason, as for rod-image data (no fits rows only when the model has no
static solution at the estimate).  The linear density comes from crest.toml, else
from DIR/calibration.parquet (:mod:`crest.pipeline.calibrate_tendon`).  Run through
the kind-agnostic :func:`crest.pipeline.estimate.estimate` (kind tendon-tracker's
entry in :mod:`crest.kinds`).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd

from ..schemas import CrestInputError
from ._cases import bad_n_loads, case_roles
from ..engine import NORMAL, Case, CaseFailed, CaseOutput, digest_bytes, run_stage
from ._tables import ESTIMATES_COLUMNS, FITS_COLUMNS, case_line
from .calibrate_tendon import RMS_FACTOR, case_registration, linear_density
from .ingest import ensure_ingested, read_ingested

ESTIMATE_COLUMNS = ESTIMATES_COLUMNS  # the contract columns, base moment included
TABLES = {"estimates": ESTIMATE_COLUMNS, "fits": FITS_COLUMNS}
#: largest spacing of the fitted backbone's points in fits.parquet [m] (contract: 0.5 mm)
FIT_SPACING = 0.5e-3
#: bump when the estimator's numbers change, so cached results are recomputed
#: (2: resultant/centre unknowns, grid starts, bounded centres; 3: the loads' base moment
#: mx/my/mz_Nmm on the load-0 row; 4: covariance over all m - n degrees of freedom, priors not scaled
#: by the residuals' level; 5: base-marker registered cases take their rigid fit's full 6 x 6 error
#: covariance as the registration prior, was the largest component's sigma on every component)
TENDON_ESTIMATOR_VERSION = 8  # 6: LM fixes a centre its step would carry across a bound and re-solves the others (tip loads no longer stop "cost flat" short); 7: the kernel's LDL^T 6x6 solve and the Broyden boundary-condition solve (issue 17): estimates move within the BC tolerance's noise (bench Tables 4.2-4.4 within noise); 8: a case with missing markers: sigmas from the residual level over the seen markers' dof (their zero rows counted 3 dof each, sigmas ~3-5 % low per missing marker); estimates and every all-seen case bitwise unchanged
#: ``--n-loads auto``: the largest K tried (a third load was never determined by the nine disks
#: of the bench robots: measured, tests/estimation/test_tendon_starts.py)
AUTO_MAX_K = 3


def _problem(cfg, tau, markers, rho, n_loads, zeta=(None, None), zeta_cov=None):
    from ..estimation import TendonProblem

    tr = cfg.tracker
    return TendonProblem(
        cfg.robot.robot(), tau, rho, markers, n_loads=n_loads, sigma=tr.sigma, registration=tr.registration,
        registration_angle=tr.registration_angle, zeta_prior=zeta[0], zeta_sigma=zeta[1], zeta_cov=zeta_cov,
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
    from ..estimation import register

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
    from ..estimation import fit_tendon, fit_tendon_auto

    case, cfg, tau, markers, rho, K, zeta, zeta_cov, solver = payload
    rows = []
    try:
        if K == "auto":  # K = 1 .. AUTO_MAX_K by BIC among the fits the data determine
            est, K, _ = fit_tendon_auto(lambda k: _problem(cfg, tau, markers, rho, k, zeta, zeta_cov), max_k=AUTO_MAX_K, solver=solver, max_iter=80)
            pb = _problem(cfg, tau, markers, rho, K, zeta, zeta_cov)
        else:
            pb = _problem(cfg, tau, markers, rho, K, zeta, zeta_cov)
            est = fit_tendon(pb, solver=solver, max_iter=80)
    except (ValueError, np.linalg.LinAlgError, FloatingPointError) as e:
        raise CaseFailed(f"estimation failed: {e}") from None
    dz = pb.Wz @ (pb.split(est.x[None])[1][0] - pb.zeta0)  # whitened by the prior
    limit = RMS_FACTOR * pb.sigma * np.sqrt(3)
    reason = None
    if not est.determined:
        reason = est.message  # "not determined by the data: ..." (issue 15)
    elif not est.converged:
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
    """Run the stage on the batch engine; returns its :class:`~crest.engine.StageResult`.

    Cached per case (its markers, tensions and K) and per setting (solver, density,
    registration prior, robot, tracker): a rerun recomputes only what changed; ``jobs``
    worker processes or a dask ``scheduler`` give identical results.
    """

    solver = solver or cfg.estimate.solver
    if solver not in ("ekf", "lm"):
        raise CrestInputError(None, f"--solver must be ekf or lm, got {solver!r}")
    out_dir = ensure_ingested(dataset, out, log=log)
    rho = linear_density(cfg, out_dir, dataset, log=log)
    shapes, tensions = read_ingested(out_dir, n_disks=len(cfg.robot.disks))
    # each case's registration prior: the calibrated one (base frame, or the pooled registration
    # of base-marker data), else its rigid fit's full error covariance
    priors = case_registration(cfg, out_dir, list(shapes))
    role, per_case_k = case_roles(dataset)
    bad_k = bad_n_loads(dataset) if n_loads is None else {}
    cases, failures = {}, []
    for case, markers in shapes.items():
        if role.get(case, "test") == "calibration":
            continue
        if case in bad_k:
            failures.append((case, bad_k[case]))
            continue
        K = n_loads if n_loads == "auto" else int(n_loads) if n_loads is not None else per_case_k.get(case, cfg.estimate.n_loads)
        if K != "auto" and K < 1:  # a test case needs a load to estimate: a failure row, never a dropped case
            where = f"--n-loads {n_loads}" if n_loads is not None else "cases.csv: field 'n_loads'"
            failures.append((case, f"{where}: a test case needs at least 1 load, got {K} (role = calibration cases have none)"))
            continue
        tau = tensions[case]
        zeta, zc = priors[case]
        zb = b"".join(b"-" if z is None else np.ascontiguousarray(z, dtype=float).tobytes() for z in (*zeta, zc))
        fp = digest_bytes(np.ascontiguousarray(markers).tobytes(), np.ascontiguousarray(tau).tobytes(), str(K), zb)
        cases[case] = Case(fp, (case, cfg, tau, markers, rho, K, zeta, zc, solver))
    settings = {
        "estimator": TENDON_ESTIMATOR_VERSION,
        "solver": solver,
        "linear_density": rho,
        "robot": dataclasses.asdict(cfg.robot),
        "tracker": dataclasses.asdict(cfg.tracker),
        # the tables each case produces: cases cached before fits.parquet existed are recomputed
        "tables": sorted(TABLES),
    }
    return run_stage(
        "estimate", out_dir, cases, estimate_tendon_case, tables=TABLES, settings=settings, failures=failures,
        force=force, jobs=jobs, scheduler=scheduler, verbosity=verbosity,
    )
