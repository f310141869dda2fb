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
#: registration unknowns with its Kabsch prior, not one shared registration)
TENDON_CALIBRATOR_VERSION = 2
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


def calibrate_tendon(dataset, out=None, *, log=print):
    """Fit the linear density over all role = calibration cases; returns ``(table, failures)``.

    Base-frame data: one registration shared by the poses (written as ``registration_*``,
    the prior of every test case).  Data registered case by case through base markers
    (DIR/registration.parquet): each pose has its own registration unknowns with its rigid
    fit's prior (:func:`case_registration_priors`); ``registration_*`` is then their mean.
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
