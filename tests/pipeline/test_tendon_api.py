"""crest.api's tendon entry points set problems up exactly as ``crest estimate`` does."""


import numpy as np
import pandas as pd
import pytest

import crest.api
from crest.estimation import fit_tendon, track_tendon
from crest.schemas import CrestInputError
from _support.sample import copy_sample

SAMPLE = "sample_data/tendon-1dof"


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    d = tmp_path_factory.mktemp("api") / "tendon-1dof"
    copy_sample(SAMPLE, d)
    crest.api.calibrate(d)
    return d


def test_problems_reproduce_crest_estimate(ds):
    est = crest.api.estimate(ds).query("load > 0").set_index(["case", "load"])
    problems = crest.api.tendon_problems(ds)
    assert set(problems) == set(est.index.get_level_values("case"))  # test cases only, no calibration poses
    for case in ("single-in-02", "double-in-01"):
        e = fit_tendon(problems[case])
        o = np.argsort(e.s)
        # the same computation on the same inputs: equal to round-off
        assert np.allclose(e.s[o] * 1e3, est.loc[case, "s_mm"].to_numpy(), rtol=0, atol=1e-9)
        assert np.allclose(e.magnitude[o], est.loc[case, "magnitude_N"].to_numpy(), rtol=0, atol=1e-12)


def test_frames_from_raw_tracker_rows(ds):
    problems = crest.api.tendon_problems(ds)
    frame = crest.api.tendon_frames(ds)
    tr = pd.read_csv(ds / "tracker.csv").query("case == 'single-in-02'").sort_values("marker")
    tau = pd.read_csv(ds / "tensions.csv").query("case == 'single-in-02'").tension_N.to_numpy()
    pb = frame(tr[["x_mm", "y_mm", "z_mm"]].to_numpy(), tau)
    ref = problems["single-in-02"]
    assert np.allclose(pb.markers, ref.markers, rtol=0, atol=1e-15) and np.array_equal(pb.tau, ref.tau)
    assert pb.rho == ref.rho and np.array_equal(pb.zeta0, ref.zeta0) and np.array_equal(pb.zsig, ref.zsig)
    # tracking a repeated frame stays on the cold-start answer (within a tenth of a sigma)
    cold = fit_tendon(problems["single-in-02"])
    for e in track_tendon(frame(tr[["x_mm", "y_mm", "z_mm"]].to_numpy(), tau) for _ in range(3)):
        assert abs(e.s[0] - cold.s[0]) < 0.1 * cold.s_std[0]


def test_bad_frames_name_the_field(ds):
    frame = crest.api.tendon_frames(ds)
    with pytest.raises(CrestInputError, match="markers_mm"):
        frame(np.zeros((8, 3)), [2.0])
    with pytest.raises(CrestInputError, match="markers_mm"):
        frame(np.full((9, 3), np.nan), [2.0])
    with pytest.raises(CrestInputError, match="tensions_N"):
        frame(np.zeros((9, 3)), [-1.0])
    with pytest.raises(CrestInputError, match="kind"):
        crest.api.tendon_frames("sample_data/rod-200")
