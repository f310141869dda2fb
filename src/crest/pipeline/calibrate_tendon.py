"""``crest calibrate`` for kind ``tendon-tracker``: the linear density and the registration.

The ``role = calibration`` cases of cases.csv (gravity-only poses) -> DIR/calibration.parquet
(``parameter, value, std, unit``: ``linear_density`` [kg/m] and the tracker-to-base
registration ``registration_*`` [rad, mm]), and what ``crest estimate`` reads back from it
(:func:`linear_density`, remade first when its inputs changed; :func:`registration_prior`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..schemas import CrestInputError, load_config
from ._cases import cases_table, has_calibration_cases
from .._files import atomic_write_parquet
from ..engine import record_failures
from ._tables import CALIBRATION_COLUMNS
from .ingest import ensure_ingested, read_ingested

#: bump when crest calibrate's numbers change, so calibration.parquet is remade (in its inputs
#: digest; 2: with base markers (registration.parquet) each calibration pose has its own
#: registration unknowns with its Kabsch prior, not one shared registration; 3: the poses crest
#: ingest pooled share one registration unknown with the pooled Kabsch prior)
TENDON_CALIBRATOR_VERSION = 3
#: a fit whose marker RMS exceeds this many times the nominal noise (x sqrt 3) is not accepted
RMS_FACTOR = 4.0


def calibration_digest(dataset, out_dir) -> str:
    """What a tendon calibration is made from -- calibration.parquet's ``inputs_digest``:
    crest.toml, the list of calibration cases and their ingested markers and tensions (so a
    removed or edited calibration case invalidates it, an edited test case does not)."""
    from ..engine import digest_frame, digest_inputs

    cases = cases_table(dataset)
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
    has_cal = dataset is not None and has_calibration_cases(dataset, cfg)
    if dataset is not None and (path.exists() or has_cal):
        from ..engine import parquet_inputs_digest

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
    Not so when crest ingest registered the cases through base markers
    (DIR/registration.parquet): then :func:`case_registration` gives each case's prior.
    """
    if (Path(out_dir) / "registration.parquet").exists():
        return None, None
    path = Path(out_dir) / "calibration.parquet"
    if not path.exists():
        return None, None
    return _calibrated_registration(pd.read_parquet(path).set_index("parameter"))


def _calibrated_registration(cal):
    """``(zeta0, sigma)`` of calibration.parquet's ``registration_*`` rows (indexed by parameter), with the drift."""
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
    from ..estimation._registration import registration_jtj

    cov = sigma**2 * np.linalg.inv(registration_jtj(points))
    if floor is not None:
        lo = np.array([floor[1] ** 2] * 3 + [floor[0] ** 2] * 3)
        cov = cov + np.diag(np.maximum(lo - np.diag(cov), 0.0))
    return cov


def _registration_table(cfg, out_dir):
    """DIR/registration.parquet indexed by case (base-marker data), else None."""
    path = Path(out_dir) / "registration.parquet"
    if not cfg.tracker.base_markers or not path.exists():
        return None
    reg = pd.read_parquet(path)
    reg.index = reg["case"].astype(str)
    if "registration" not in reg:  # written before pooling: every case on its own
        reg["registration"], reg["noise_mm"] = "own", np.nan
    return reg


def _pooled_cases(cfg, out_dir) -> set:
    """The cases ``crest ingest`` registered through the pooled (common) registration."""
    reg = _registration_table(cfg, out_dir)
    return set() if reg is None else set(reg.index[reg["registration"] == "pooled"])


def _seen_base_markers(out_dir, target) -> dict:
    """``{case: [base-marker names seen]}`` from DIR/markers.parquet."""
    seen = {}
    mpath = Path(out_dir) / "markers.parquet"
    if mpath.exists():
        mk = pd.read_parquet(mpath)
        mk = mk[(mk["kind"] == "base") & mk["seen"].astype(bool)]
        for case, g in mk.groupby(mk["case"].astype(str)):
            seen[case] = [str(n) for n in g["marker"] if str(n) in target]
    return seen


def registration_groups(cfg, out_dir, cases):
    """``(groups (C,) ints, covariances (G, 6, 6))`` of the cases' registration errors, or ``(None, None)``.

    Only for data that ``crest ingest`` registered through base markers
    (DIR/registration.parquet).  The cases it pooled (``registration = pooled``: one
    common registration, their base did not move) are group 0 and share one error, whose
    covariance is the Kabsch covariance through all their base markers (about ``1 / n`` of
    one case's), with the larger of [tracker] sigma_mm and the noise ingest measured on the
    base markers; every other case is its own group with its own rigid fit's covariance
    (the base markers it saw, [tracker] sigma_mm).  Both are floored by the base markers'
    survey.  When crest.toml overrides ``registration_mm`` / ``_deg``: a diagonal prior of
    the given sigmas for every group instead.
    """
    from ..schemas._tendon_config import BASE_REGISTRATION_FLOOR, base_registration_sigma

    reg = _registration_table(cfg, out_dir)
    if reg is None:
        return None, None
    tr = cfg.tracker
    target = dict(tr.base_markers)
    cases = [str(c) for c in cases]
    in_pool = set(reg.index[reg["registration"] == "pooled"])
    pooled = [c in in_pool for c in cases]
    groups, g = [], 1 if any(pooled) else 0
    for p in pooled:
        groups.append(0 if p else g)
        g += 0 if p else 1
    default = base_registration_sigma(tr.base_markers, tr.sigma)
    if not (np.isclose(tr.registration, default[0], rtol=1e-12) and np.isclose(tr.registration_angle, default[1], rtol=1e-12)):
        return np.array(groups), np.array([np.diag([tr.registration_angle**2] * 3 + [tr.registration**2] * 3) for _ in range(g)])
    seen = _seen_base_markers(out_dir, target)
    covs = []
    if any(pooled):
        pool = reg[reg["registration"] == "pooled"]
        pts = [target[n] for c in pool.index for n in (seen.get(c) or list(target))]
        noise = max(float(np.nanmax(pool["noise_mm"].to_numpy(float))) * 1e-3, tr.sigma)
        covs.append(kabsch_covariance(pts, noise, BASE_REGISTRATION_FLOOR))
    for c, p in zip(cases, pooled):
        if not p:
            covs.append(kabsch_covariance([target[n] for n in (seen.get(c) or list(target))], tr.sigma, BASE_REGISTRATION_FLOOR))
    return np.array(groups), np.array(covs)


def case_registration_priors(cfg, out_dir, cases):
    """``(C, 6, 6)`` prior covariances of each case's registration error, or ``None``.

    Only for data that ``crest ingest`` registered through base markers
    (DIR/registration.parquet): each case's group's covariance of
    :func:`registration_groups` (a pooled case: the common registration's; any other: its
    own Kabsch fit's, whose largest components are [tracker]'s default ``registration_mm``
    / ``_deg``).
    """
    groups, covs = registration_groups(cfg, out_dir, cases)
    return None if groups is None else covs[groups]


#: calibration.parquet's row saying how many calibration poses share the pooled registration
#: whose residual twist its ``registration_*`` rows give (base-marker data only)
POOLED_ROW = "registration_pooled_poses"


def case_registration(cfg, out_dir, cases) -> dict:
    """``{case: ((zeta_prior, zeta_sigma), zeta_cov)}``: the registration prior of each case
    for :class:`crest.estimation.TendonProblem`, as ``crest estimate`` sets it up.

    Base-frame data: the registration ``crest calibrate`` fitted (:func:`registration_prior`),
    shared by every case.  Base-marker data: a case with its own registration, its rigid
    fit's covariance (zero mean); a pooled case, the residual twist of the common
    registration that ``crest calibrate`` fitted over its pooled poses (the same unknown:
    calibration.parquet's ``registration_*``, with :data:`REGISTRATION_DRIFT`), or without
    such a calibration the pooled Kabsch covariance (:func:`registration_groups`).
    """
    groups, covs = registration_groups(cfg, out_dir, cases)
    if groups is None:
        zeta = registration_prior(out_dir)
        return {c: (zeta, None) for c in cases}
    pooled_cal = None
    path = Path(out_dir) / "calibration.parquet"
    if path.exists():
        cal = pd.read_parquet(path).set_index("parameter")
        if POOLED_ROW in cal.index and cal.loc[POOLED_ROW, "value"] > 0:
            pooled_cal = _calibrated_registration(cal)
    pooled = _pooled_cases(cfg, out_dir)
    return {c: (pooled_cal, None) if str(c) in pooled and pooled_cal is not None else ((None, None), covs[g]) for c, g in zip(cases, groups)}


def calibrate_tendon(dataset, out=None, *, log=print):
    """Fit the linear density over all role = calibration cases; returns ``(table, failures)``.

    Base-frame data: one registration shared by the poses (written as ``registration_*``,
    the prior of every test case).  Data registered case by case through base markers
    (DIR/registration.parquet): the poses ingest pooled (base not moved) share one
    registration unknown -- the common registration's residual error, with the pooled
    Kabsch prior (one shared unknown, not one per pose: the poses' registration errors are
    the same error) -- and every other pose has its own with its rigid fit's prior
    (:func:`registration_groups`).  ``registration_*`` is then the pooled unknown (row
    :data:`POOLED_ROW` > 0: the prior of the pooled test cases, :func:`case_registration`),
    or the mean of the poses' own when none was pooled.
    """
    from ..estimation import calibrate_density

    dataset = Path(dataset)
    cfg = load_config(dataset / "crest.toml")
    out_dir = ensure_ingested(dataset, out, log=log)
    shapes, tensions = read_ingested(out_dir, n_disks=len(cfg.robot.disks))
    cases = cases_table(dataset)
    cal = [str(c) for c, r in zip(cases["case"], cases["role"]) if r == "calibration"]
    if not cal:
        raise CrestInputError(dataset / "cases.csv", "no case has role = calibration (gravity-only poses)", field="role")
    failures = [(c, "calibration case not ingested (see the ingest failures)") for c in cal if c not in shapes]
    use = [c for c in cal if c in shapes]
    if not use:
        raise CrestInputError(dataset / "cases.csv", "none of the calibration cases could be ingested", field="role")
    tr = cfg.tracker
    groups, covs = registration_groups(cfg, out_dir, use)
    n_pooled = sum(c in _pooled_cases(cfg, out_dir) for c in use) if groups is not None else 0
    try:
        res = calibrate_density(
            cfg.robot.robot(), np.array([tensions[c] for c in use]), np.array([shapes[c] for c in use]), sigma=tr.sigma,
            registration=tr.registration, registration_angle=tr.registration_angle, case_registration=covs, registration_groups=groups,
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
    zeta, zeta_std = res.zeta, res.zeta_std
    if n_pooled:  # the pooled poses' shared unknown (group 0)
        first = int(np.argmin(groups))
        zeta, zeta_std = res.case_zeta[first], res.case_zeta_std[first]
    table = pd.DataFrame({
        "parameter": ["linear_density"] + names + ([POOLED_ROW] if groups is not None else []),
        "value": [res.rho] + list(zeta * scale) + ([float(n_pooled)] if groups is not None else []),
        "std": [res.rho_std] + list(zeta_std * scale) + ([0.0] if groups is not None else []),
        "unit": ["kg/m", "rad", "rad", "rad", "mm", "mm", "mm"] + (["poses"] if groups is not None else []),
    })
    for c, t in CALIBRATION_COLUMNS.items():
        table[c] = table[c].astype(t)
    made_by = calibration_digest(dataset, out_dir)  # linear_density compares it
    atomic_write_parquet(table, out_dir / "calibration.parquet", inputs_digest=made_by)
    record_failures(out_dir, "calibrate", failures, inputs_digest=made_by)
    log(f"calibrate: linear density {res.rho:.5f} +- {res.rho_std:.5f} kg/m from {len(use)} case(s), marker RMS {res.rms * 1e3:.3f} mm")
    return table, failures
