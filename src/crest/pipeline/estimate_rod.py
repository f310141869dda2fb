"""``crest estimate`` for kind rod-image: shapes.parquet -> estimates, fits, distributions.

Reads ``DIR/shapes.parquet`` (running ``crest segment`` first when it is
missing or older than the images or ``crest.toml``), fits every case with
:func:`crest.estimation.estimate_rod` and writes, atomically:

* ``DIR/estimates.parquet`` -- load rows ``1..K`` and the base resultant (``load = 0``);
* ``DIR/fits.parquet`` -- the fitted model centreline (``case, s_mm, x_mm, y_mm, z_mm``, 0.5 mm apart);
* ``DIR/distribution.parquet`` -- distributed methods (fourier, gaussian): force per length
  on a 1 mm grid, base frame.

Cases run on the batch engine (:func:`crest.engine.run_stage`: per-case cache,
``--jobs``, dask).  A case that cannot be fitted never stops the others: it is recorded
in ``DIR/failures.parquet`` (stage ``estimate``); a fit that does not converge keeps its
rows with ``converged = false`` and gets a failure row with the reason.  Run through the
kind-agnostic :func:`crest.pipeline.estimate.estimate` (kind rod-image's entry in
:mod:`crest.kinds`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..schemas import CrestInputError
from ._cases import case_n_loads
from ..engine import output_dir
from ._tables import DISTRIBUTION_COLUMNS, ESTIMATES_COLUMNS, FITS_COLUMNS, case_line

#: fewest centreline points a fit accepts (the unknowns number up to ~50 for Fourier)
MIN_POINTS = 12
#: a measured shape may exceed the rod length by this fraction (extraction error) before it is refused
LENGTH_TOLERANCE = 0.03
#: bump when the estimator's numbers change, so cached results are recomputed
#: (2: Fourier peak magnitudes carry the series' model-discrepancy term; 3: dirac/gaussian
#: sigmas from the leverage-corrected sandwich; 4: the base moment mx/my/mz_Nmm on the load-0 row;
#: 5: Fourier weight in the data's noise units, 3-D group L1, peak-location sigma, undetermined fits
#: reported as converged = false with the reason; 6: Fourier peaks at the midpoint of the lobe and its
#: point-load refit, sigma sqrt(max(posterior, point-load bound)^2 + d^2 / 12); 7: the Fourier weight's
#: noise scale floored at 1 (data below 0.02 mm), the prior-fit covariance from an SVD of its rows and
#: the effective parameter count from its resolved part (sigma was 5e-147 m on 4 um data); 8: sigmas
#: include a smooth error along the rod fitted to the residuals (issue 15, _estimate._smooth_part); 9: the
#: smooth error's level and mode count at the posterior's maximum with a half-Cauchy prior (scale 10) on its
#: RMS over the white level's, not the REML maximum (_estimate.SMOOTH_PRIOR): sigmas only, a runaway level
#: extrapolated into the load's directions no longer refuses an accurate load; n_loads = "auto" can choose
#: another K through the sigmas' significance test)
ESTIMATOR_VERSION = 9


def _stale(shapes: Path, dataset: Path) -> bool:
    if not shapes.exists():
        return True
    t = shapes.stat().st_mtime
    deps = [dataset / "crest.toml"] + sorted((dataset / "images").glob("*")) if (dataset / "images").is_dir() else [dataset / "crest.toml"]
    if any(p.stat().st_mtime > t for p in deps if p.exists()):
        return True
    return _images_changed(shapes.parent, dataset)


def _images_changed(out_dir: Path, dataset: Path) -> bool:
    """Content, not mtime: whether the images differ from those ``crest segment`` last recorded in
    DIR's manifest (a case added or removed, an image replaced -- whatever its modification time).
    Shapes without a segment record (written by hand or by another tool) are taken as they are."""
    from ..engine import digest_paths, file_digest_memo, read_manifest
    from ._images import find_images

    entry = read_manifest(out_dir).get("stages", {}).get("segment")
    if not isinstance(entry, dict) or not isinstance(entry.get("cases"), dict):
        return False
    try:
        found, _ = find_images(dataset / "images")
    except CrestInputError:
        return True  # segment reports it
    recorded = {c: v.get("input") if isinstance(v, dict) else None for c, v in entry["cases"].items()}
    if {c for c, _ in found} != set(recorded):
        return True
    digests = digest_paths(dict(found), file_digest_memo(out_dir))
    return any(digests[c] != recorded[c] for c in recorded)


def read_shapes(path: Path) -> dict:
    """``shapes.parquet`` -> ``{case: (points (N, 3) [m], s (N,) [m])}``, validated column-wise."""
    try:
        df = pd.read_parquet(path)
    except Exception as e:  # pyarrow raises many types for a corrupt file
        raise CrestInputError(path, f"cannot read Parquet: {type(e).__name__}") from None
    for col in ("case", "point", "s_mm", "x_mm", "y_mm", "z_mm"):
        if col not in df.columns:
            raise CrestInputError(path, "missing column", field=col)
    out = {}
    for case, g in df.groupby("case", sort=False):
        g = g.sort_values("point")
        q = g[["x_mm", "y_mm", "z_mm"]].to_numpy(float) * 1e-3
        s = g["s_mm"].to_numpy(float) * 1e-3
        out[str(case)] = (q, s)
    return out


def check_shape(q, s, L):
    """Reason a shape cannot be fitted, or None."""
    if len(s) < MIN_POINTS:
        return f"too few centreline points ({len(s)}; at least {MIN_POINTS} needed)"
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(s))):
        bad = int(np.flatnonzero(~(np.all(np.isfinite(q), axis=1) & np.isfinite(s)))[0])
        return f"non-finite value at point {bad}"
    if np.any(np.diff(s) <= 0):
        return "arc length s_mm is not increasing from base to tip"
    if s[-1] > L * (1 + LENGTH_TOLERANCE):
        return f"shape is {s[-1] * 1e3:.1f} mm long, longer than the {L * 1e3:g} mm rod (wrong scale or rod length?)"
    return None


def fit_rows(case, fit, L):
    """Contract rows (estimates, fits, distribution) of one fitted case, in mm and N."""
    rows = []
    ok = bool(fit.converged)
    rms = fit.rms * 1e3
    n0, m0 = fit.n0, fit.m0 * 1e3  # the base wrench: internal n(0), m(0) at the clamp [N, N m -> N mm]
    rows.append(dict(case=case, method=fit.method, load=0, s_mm=np.nan, magnitude_N=float(np.linalg.norm(n0)), fx_N=n0[0], fy_N=n0[1], fz_N=n0[2], s_std_mm=np.nan, magnitude_std_N=fit.resultant_std, rms_mm=rms, converged=ok, mx_Nmm=m0[0], my_Nmm=m0[1], mz_Nmm=m0[2]))
    for k, ld in enumerate(fit.loads, start=1):
        rows.append(dict(case=case, method=fit.method, load=k, s_mm=ld.s * 1e3, magnitude_N=ld.magnitude, fx_N=ld.F[0], fy_N=ld.F[1], fz_N=ld.F[2], s_std_mm=ld.s_std * 1e3, magnitude_std_N=ld.magnitude_std, rms_mm=rms, converged=ok, mx_Nmm=np.nan, my_Nmm=np.nan, mz_Nmm=np.nan))
    s_fit = np.linspace(0.0, L, int(round(L / 0.5e-3)) + 1)
    c = fit.curve(s_fit) * 1e3
    fits = pd.DataFrame({"case": case, "s_mm": s_fit * 1e3, "x_mm": c[:, 0], "y_mm": c[:, 1], "z_mm": c[:, 2]})
    dist = None
    if fit.method in ("fourier", "gaussian"):
        s_d = np.linspace(0.0, L, int(round(L / 1e-3)) + 1)
        f = fit.distribution(s_d) * 1e-3  # N/m -> N/mm
        dist = pd.DataFrame({"case": case, "s_mm": s_d * 1e3, "fx_N_per_mm": f[:, 0], "fy_N_per_mm": f[:, 1], "fz_N_per_mm": f[:, 2]})
    return rows, fits, dist


def estimate_shape(payload):
    """Engine worker (top level, picklable): one case's contract rows, or :class:`CaseFailed`.

    ``payload = (case, q (N, 3) [m], s (N,) [m], rod, method, K, solver, fourier_terms)``.
    A fit that runs but does not converge keeps its rows (``converged = false``) and
    reports its reason as the case's failure.
    """
    from ..estimation import estimate_rod
    from ..engine import CaseFailed, CaseOutput

    case, q, s, rod, method, K, solver, terms = payload
    reason = check_shape(q, s, rod.L)
    if reason:
        raise CaseFailed(reason)
    try:
        fit = estimate_rod(rod, q, s, method=method, n_loads=K, solver=solver, fourier_terms=terms)
    except (np.linalg.LinAlgError, ValueError, FloatingPointError) as e:
        raise CaseFailed(f"fit failed: {e}") from None
    rows, fits, dist = fit_rows(case, fit, rod.L)
    tables = {"estimates": pd.DataFrame(rows, columns=list(ESTIMATES_COLUMNS)), "fits": fits}
    if dist is not None:
        tables["distribution"] = dist
    kk = f" (K = {fit.extra['auto_K']} by BIC)" if "auto_K" in fit.extra else ""
    loads = [(ld.magnitude, ld.magnitude_std, ld.s * 1e3, ld.s_std * 1e3) for ld in fit.loads]
    note = case_line(f"{method}{kk}", loads, np.linalg.norm(fit.n0), fit.resultant_std, np.linalg.norm(fit.m0) * 1e3, fit.rms * 1e3)
    return CaseOutput(tables=tables, failure=None if fit.converged else fit.message, note=note)


def estimate_rod_stage(cfg, dataset, out=None, *, method=None, n_loads=None, solver=None, fourier_terms=None, force=False, jobs=1, scheduler=None, verbosity=None, log=print):
    """The estimate stage of a rod-image dataset (``cfg``: its parsed crest.toml) on the batch
    engine; returns its :class:`~crest.engine.StageResult`.

    Cached per case (the case's shape rows and its K) and per setting (method,
    solver, Fourier terms, rod): a rerun recomputes only what changed.  ``jobs``
    worker processes or a dask ``scheduler`` give identical results.
    """
    from ..estimation import METHODS, SOLVERS
    from ..engine import NORMAL, Case, digest_bytes, run_stage

    verbosity = NORMAL if verbosity is None else verbosity
    dataset = Path(dataset)
    solver = solver or "lm"
    method = method or cfg.estimate.method
    if method not in METHODS:
        raise CrestInputError(None, f"--method must be one of {', '.join(METHODS)}, got {method!r}")
    if solver not in SOLVERS:
        raise CrestInputError(None, f"--solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
    terms = fourier_terms or cfg.estimate.fourier_terms
    out_dir = output_dir(dataset, out)
    shapes_path = out_dir / "shapes.parquet"
    if _stale(shapes_path, dataset):
        from .segment import segment

        if verbosity:
            log("estimate: shapes.parquet is missing or stale; running crest segment first")
        segment(dataset, out, jobs=jobs, scheduler=scheduler, verbosity=verbosity)
    shapes = read_shapes(shapes_path)
    per_case, bad_k = case_n_loads(dataset) if n_loads is None else ({}, {})
    rod = cfg.rod.rod()
    cases = {}
    for case, (q, s) in shapes.items():
        if case in bad_k:
            continue  # a failure row (below), not a dropped case
        K = n_loads if n_loads is not None else per_case.get(case, cfg.estimate.n_loads)
        fp = digest_bytes(np.ascontiguousarray(q).tobytes(), np.ascontiguousarray(s).tobytes(), str(K).encode())
        cases[case] = Case(fp, (case, q, s, rod, method, K, solver, terms))
    import dataclasses

    settings = {"method": method, "solver": solver, "fourier_terms": terms, "rod": dataclasses.asdict(cfg.rod), "estimator": ESTIMATOR_VERSION}
    return run_stage(
        "estimate",
        out_dir,
        cases,
        estimate_shape,
        tables={"estimates": ESTIMATES_COLUMNS, "fits": FITS_COLUMNS, "distribution": DISTRIBUTION_COLUMNS},
        settings=settings,
        optional=("distribution",),
        failures=[(c, r) for c, r in bad_k.items() if c in shapes],
        force=force,
        jobs=jobs,
        scheduler=scheduler,
        verbosity=verbosity,
    )
