"""Stiffness control of a parallel continuum robot (dissertation ch. 2), SI units.

The law (eqs. 2.1-2.2), damped inverse kinetostatics (eqs. 2.8-2.9) and a
quasi-static closed-loop simulation with a "true" robot, an environment
(hanging mass or spring contact of any stiffness) and seeded sensor noise.

>>> import numpy as np
>>> from crest.mechanics import PCR, nominal_pose
>>> from crest.control import StiffnessController, HangingMass, SensorNoise, simulate_closed_loop
>>> robot = PCR()
>>> g_r = nominal_pose(robot)
>>> ctl = StiffnessController(robot, K_d=500.0, g_r=g_r)
>>> run = simulate_closed_loop(robot, ctl, HangingMass(0.2), np.zeros(6), 4, noise=SensorNoise.none())
>>> drop_mm = (g_r[2, 3] - run.p[-1, 2]) * 1e3   # 0.2 kg * 9.81 m/s^2 / 500 N/m = 3.92 mm
>>> print(f"{drop_mm:.4f}")
3.9227
"""

from ._experiment import (
    AXIAL,
    DISSERTATION_KD,
    TRANSVERSE,
    ModulusFit,
    Series,
    dissertation_series,
    expected_stiffness,
    experiment_poses,
    fit_stiffness,
    fit_youngs_modulus,
    model_deflections,
    run_series,
    simulate_calibration,
)
from ._law import commanded_pose, damped_step, stiffness_matrix, stiffness_target
from ._loop import (
    G_STANDARD,
    ClosedLoopResult,
    Estimate,
    HangingMass,
    SensorNoise,
    SpringEnvironment,
    StiffnessController,
    monotone_alpha,
    simulate_closed_loop,
)

__all__ = [
    "AXIAL",
    "DISSERTATION_KD",
    "TRANSVERSE",
    "ModulusFit",
    "Series",
    "dissertation_series",
    "expected_stiffness",
    "experiment_poses",
    "fit_stiffness",
    "fit_youngs_modulus",
    "model_deflections",
    "run_series",
    "simulate_calibration",
    "G_STANDARD",
    "ClosedLoopResult",
    "Estimate",
    "HangingMass",
    "SensorNoise",
    "SpringEnvironment",
    "StiffnessController",
    "commanded_pose",
    "damped_step",
    "monotone_alpha",
    "simulate_closed_loop",
    "stiffness_matrix",
    "stiffness_target",
]
