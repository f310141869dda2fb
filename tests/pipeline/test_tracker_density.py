"""crest calibrate on tracker-frame data with base markers (contract 2): the poses ingest pooled
(the base did not move) share one registration unknown with the pooled Kabsch prior; with
``[tracker] base_fixed = false`` each pose has its own with its own Kabsch prior (issue 13's
density acceptance)."""

import numpy as np
import pandas as pd
import pytest

from crest.pipeline.calibrate import calibrate
from crest.pipeline.ingest import ingest
from crest.benches.tendon import write_bench_inputs
from crest.schemas import load_config

quiet = dict(log=lambda m: None)
#: the contract's example layout: 3 base markers on a 30 mm circle
BASE_MARKERS = "base_markers_mm = { b1 = [30.0, 0.0, -5.0], b2 = [-15.0, 26.0, -5.0], b3 = [-15.0, -26.0, -5.0] }"
#: a seed on which one shared registration missed the density by SHARED_ERROR (benchmarks/bench_tendon.py --density-seeds)
SEED = 8
SHARED_ERROR = 0.0591


def _calibration_dataset(root, tracker=BASE_MARKERS, seed=SEED):
    """The 1-DoF bench's 7 gravity-only poses, contract 2, a disk marker at 0.0, tracker noise 0.2 mm."""
    from crest.pipeline.simulate_tendon import simulate_tendon

    loads = write_bench_inputs(root / "in", "1dof", only=[])
    toml = loads.with_name("crest.toml")
    t = toml.read_text().replace("contract = 1", "contract = 2").replace("disks_mm = [", "disks_mm = [0, ")
    toml.write_text(t + (f"\n[tracker]\n{tracker}\n" if tracker else ""))
    assert simulate_tendon(load_config(toml), loads, toml, root / "ds", seed=seed, **quiet) == []
    assert ingest(root / "ds", **quiet) == []
    return root / "ds", load_config(toml).robot.linear_density


def test_tracker_frame_density_within_one_percent(tmp_path):
    """Seed 8: one shared registration over per-pose registered data put the density +5.9 % off
    (each pose's 0.3 deg Kabsch error is its own); the pooled registration (one error, shared
    by the 7 poses, its prior 1/7 of one pose's covariance) as one shared unknown: asserted
    within 1 %."""
    ds, rho_true = _calibration_dataset(tmp_path)
    assert (pd.read_parquet(ds / "crest-out" / "registration.parquet").registration == "pooled").all()
    table, failures = calibrate(ds, **quiet)
    assert failures == []
    cal = table.set_index("parameter")
    assert cal.loc["registration_pooled_poses", "value"] == 7
    # crest estimate's prior of a pooled case: that calibrated shared registration, with the drift
    from crest.pipeline.calibrate_tendon import REGISTRATION_DRIFT, case_registration

    cases = sorted(pd.read_csv(ds / "cases.csv").case)
    priors = case_registration(load_config(ds / "crest.toml"), ds / "crest-out", cases)
    names = [f"registration_{a}" for a in ("rx", "ry", "rz", "tx", "ty", "tz")]
    scale = np.array([1, 1, 1, 1e-3, 1e-3, 1e-3])
    drift = np.array([REGISTRATION_DRIFT[0]] * 3 + [REGISTRATION_DRIFT[1]] * 3)
    for c in cases:
        (z0, sd), cov = priors[c]
        assert cov is None
        np.testing.assert_allclose(z0, cal.loc[names, "value"].to_numpy(float) * scale, rtol=1e-12)
        np.testing.assert_allclose(sd, np.hypot(cal.loc[names, "std"].to_numpy(float) * scale, drift), rtol=1e-12)
    err = cal.loc["linear_density", "value"] / rho_true - 1
    assert abs(err) < 0.01, f"density {100 * err:+.2f} % (one shared registration: {100 * SHARED_ERROR:+.2f} %)"
    assert 0 < cal.loc["linear_density", "std"] < 0.01 * rho_true
    assert np.all(np.isfinite(cal.filter(like="registration_", axis=0)[["value", "std"]].to_numpy()))


def test_case_registration_priors_follow_the_markers_seen(tmp_path):
    """With base_fixed = false the per-case prior is the Kabsch covariance of the base markers
    each case saw; its largest sigmas are [tracker]'s default registration_mm / _deg.  Pooled
    (the default; the simulated base does not move), the 7 poses share one registration whose
    covariance is 1/7 of that (sigma_mm = 0.2 is above the measured base-marker noise, and the
    survey floor is below these sigmas); none for base-frame data."""
    from crest.pipeline.calibrate_tendon import case_registration_priors, registration_groups
    from crest.schemas._tendon_config import BASE_REGISTRATION_FLOOR

    ds, _ = _calibration_dataset(tmp_path / "t", tracker=BASE_MARKERS + "\nbase_fixed = false")
    cfg = load_config(ds / "crest.toml")
    cases = sorted(pd.read_csv(ds / "cases.csv").case)
    S = case_registration_priors(cfg, ds / "crest-out", cases)
    assert S.shape == (len(cases), 6, 6) and np.allclose(S, S[0])
    sd = np.sqrt(np.diagonal(S[0]))
    assert sd[:3].max() == pytest.approx(cfg.tracker.registration_angle, rel=1e-9)
    assert sd[3:].max() == pytest.approx(cfg.tracker.registration, rel=1e-9)
    groups, _ = registration_groups(cfg, ds / "crest-out", cases)
    assert groups.tolist() == list(range(len(cases)))
    pooled, _ = _calibration_dataset(tmp_path / "p")
    reg = pd.read_parquet(pooled / "crest-out" / "registration.parquet")
    assert (reg.registration == "pooled").all() and reg.noise_mm.max() < 0.2
    groups, covs = registration_groups(load_config(pooled / "crest.toml"), pooled / "crest-out", cases)
    assert groups.tolist() == [0] * len(cases) and covs.shape == (1, 6, 6)
    # sigma^2 (J^T J)^-1 over the 7 x 3 base markers, J_i = [-q_i^, I], each component raised to the survey floor
    Q = np.array([p for _, p in cfg.tracker.base_markers] * len(cases))
    J = np.concatenate([np.hstack([-np.array([[0, -q[2], q[1]], [q[2], 0, -q[0]], [-q[1], q[0], 0]]), np.eye(3)]) for q in Q])
    expect = cfg.tracker.sigma**2 * np.linalg.inv(J.T @ J)
    floor = np.array([BASE_REGISTRATION_FLOOR[1] ** 2] * 3 + [BASE_REGISTRATION_FLOOR[0] ** 2] * 3)
    expect += np.diag(np.maximum(floor - np.diag(expect), 0.0))
    np.testing.assert_allclose(covs[0], expect, rtol=1e-9, atol=1e-9 * expect.max())  # atol: roundoff of the zero entries
    # the rotation sigmas (above the floor) are one pose's / sqrt(7)
    np.testing.assert_allclose(np.sqrt(np.diag(covs[0]))[:3], sd[:3] / np.sqrt(len(cases)), rtol=1e-9)
    base, _ = _calibration_dataset(tmp_path / "b", tracker="")
    assert case_registration_priors(load_config(base / "crest.toml"), base / "crest-out", cases) is None


def test_base_frame_calibration_is_unchanged(tmp_path):
    """Base-frame data (no base markers): no registration.parquet, one shared registration in
    calibrate (no pooled-poses row), and every case's prior is registration_prior's."""
    from crest.pipeline.calibrate_tendon import case_registration, registration_groups, registration_prior

    ds, _ = _calibration_dataset(tmp_path, tracker="")
    out = ds / "crest-out"
    assert not (out / "registration.parquet").exists()
    cfg = load_config(ds / "crest.toml")
    cases = sorted(pd.read_csv(ds / "cases.csv").case)
    assert registration_groups(cfg, out, cases) == (None, None)
    table, _ = calibrate(ds, **quiet)
    assert table.parameter.tolist() == ["linear_density"] + [f"registration_{a}" for a in ("rx", "ry", "rz", "tx", "ty", "tz")]
    z0, sd = registration_prior(out)
    for c, ((z, s), cov) in case_registration(cfg, out, cases).items():
        assert cov is None and np.array_equal(z, z0) and np.array_equal(s, sd)
