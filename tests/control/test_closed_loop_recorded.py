"""The stiffness controller's closed loop is unchanged by the exact PCR Jacobian (issue 17).

Until issue 17 the controller's actuation Jacobian was central differences
(eps 1e-3 scaled, 72 rods): ~1e-5 relative from the exact one.  Eq. 2.8's
step and eq. 2.9's commanded pose use it; the loop integrates the stiffness
error away, so its results hardly feel that.  Recorded below: the noisy
closed loop (the pipeline's seeding, model E 5 % low) with the
central-difference Jacobian (commit e3c1ffd); the exact one reproduces the
tracker displacements and force estimates within 1e-6 relative (measured
1.8e-7 and 4.7e-9).
"""

import numpy as np
import pytest

from crest.control import (
    DISSERTATION_KD,
    SensorNoise,
    dissertation_series,
    run_series,
    stiffness_matrix,
)
from crest.mechanics import PCR

RECORDED = {
    "axial-nominal": {"d": [0.0, 0.005241271712520122, 0.009653271283767143], "Fhat": [0.9755028694986293, 3.478526393233036, 5.319299515046718]},
    "transverse-nominal": {"d": [0.0, 0.007258042442477584, 0.012049949760683373], "Fhat": [1.2780371429312432, 2.9569887831161914, 5.912258033221619]},
}


@pytest.mark.parametrize("js, name", [(0, "axial-nominal"), (2, "transverse-nominal")])
def test_noisy_closed_loop_as_recorded(js, name):
    model = PCR().with_E(0.95 * 207e9)
    ser = dissertation_series(model, axial_masses=(0.0, 0.3, 0.6), transverse_masses=(0.0, 0.3, 0.6))[js]
    assert ser.name == name
    rows = run_series(PCR(), model, ser, stiffness_matrix(DISSERTATION_KD[0]), noise=SensorNoise(), rng=np.random.default_rng([0, 0, js]), settle=8, average=5)
    for key, col in (("d", "displacement_m"), ("Fhat", "estimated_force_N")):
        got, want = np.array([r[col] for r in rows]), np.array(RECORDED[name][key])
        assert np.max(np.abs(got - want)) < 1e-6 * np.max(np.abs(want)), (key, got, want)
